"""Contacts of a packing, coordination, rattler removal, n_L and n_S (docs/design.md "Observables").

A contact is a pair with overlap xi = r_i + r_j - |r_ij| > 0, r_ij the minimum-image
separation in a periodic cubic box of edge `box` (the engine's overlap rule). Pairs are
listed once with i < j, sorted by (i, j).

Rattlers: a particle is removed when it has fewer than `RATTLER_MIN_CONTACTS` = 4 (= d + 1
in three dimensions, frictionless) contacts among the particles that remain; removal is
repeated until no such particle is left, and a removed particle's contacts no longer
count. The particles that remain form the rigid backbone. The rattler count includes
every removed particle, contactless ones too, so that `rattlers = N - backbone size`
(below jamming every particle is a rattler).
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import cKDTree

from granjam.params import LARGE, SMALL, species_from_radius

#: a particle needs at least this many backbone contacts not to be a rattler (d + 1, d = 3)
RATTLER_MIN_CONTACTS = 4

#: keys of `contact_summary`, in a fixed order (all values are floats)
SUMMARY_KEYS = (
    "z", "overlap_mean", "overlap_max", "contacts_LL", "contacts_SS", "contacts_LS",
    "n_L", "n_S", "n_L_nr", "n_S_nr", "rattlers",
)

def wrap_positions(pos: np.ndarray, box: float) -> np.ndarray:
    """Map positions into the periodic box [0, box).

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) particle centres in r_L, anywhere.
    box : float
        Edge of the cubic periodic box in r_L.

    Returns
    -------
    numpy.ndarray
        (N, 3) float64 copy of `pos` in [0, box) (np.mod; the round-off case == box is sent to 0).
    """
    wrapped = np.mod(np.asarray(pos, dtype=np.float64), box)
    wrapped[wrapped >= box] = 0.0
    return wrapped


def _validate_packing(pos, radius, box):
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos: expected shape (N, 3), got {pos.shape}")
    if radius.shape != (pos.shape[0],):
        raise ValueError(f"radius: expected shape ({pos.shape[0]},), got {radius.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("pos: contains non-finite values")
    if radius.size and not (np.all(np.isfinite(radius)) and radius.min() > 0.0):
        raise ValueError("radius: must be finite and > 0")
    box = float(box)
    if not (np.isfinite(box) and box > 0.0):
        raise ValueError(f"box: must be finite and > 0, got {box}")
    if radius.size and box <= 4.0 * radius.max():
        raise ValueError(
            f"box: edge {box:.4g} must exceed twice the largest contact distance 2 r_max = "
            f"{2.0 * radius.max():.4g} for the minimum image to be unique"
        )
    return pos, radius, box


@numba.njit(cache=True, nogil=True)
def _overlaps_kernel(pos, radius, box, cand_i, cand_j, out_overlap):
    """Minimum-image overlap of each candidate pair into out_overlap; returns nothing."""
    inv_box = 1.0 / box
    for k in range(cand_i.shape[0]):
        i = cand_i[k]
        j = cand_j[k]
        dist_sq = 0.0
        for a in range(3):
            d = pos[j, a] - pos[i, a]
            d -= box * np.rint(d * inv_box)
            dist_sq += d * d
        out_overlap[k] = radius[i] + radius[j] - np.sqrt(dist_sq)


def pair_overlaps(pos, radius, box, pair_i, pair_j) -> np.ndarray:
    """Overlap xi = r_i + r_j - |r_ij| (minimum image) of the given pairs.

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) particle centres in r_L, anywhere (wrapped into the box internally).
    radius : numpy.ndarray
        (N,) radii in r_L.
    box : float
        Edge of the cubic periodic box in r_L.
    pair_i, pair_j : numpy.ndarray
        (M,) integer particle indices of the pairs.

    Returns
    -------
    numpy.ndarray
        (M,) float64 overlaps in r_L; negative for pairs that do not touch (the gap).
    """
    pos = wrap_positions(pos, box)
    out = np.empty(len(pair_i), dtype=np.float64)
    _overlaps_kernel(pos, np.ascontiguousarray(radius, dtype=np.float64), float(box),
                     np.ascontiguousarray(pair_i, dtype=np.int64), np.ascontiguousarray(pair_j, dtype=np.int64), out)
    return out


def find_contacts(pos, radius, box):
    """Every overlapping pair of a periodic packing.

    Candidates come from scipy cKDTree searches per pair of species
    (`params.species_from_radius`; LL within 2 r_L, SS within twice the largest small
    radius, LS as a cross query); the overlap rule itself is applied exactly to every
    candidate, so any radii (polydisperse too) work.

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L, anywhere (wrapped into the box internally).
    radius : numpy.ndarray
        (N,) float64 radii in r_L.
    box : float
        Edge of the cubic periodic box in r_L (> 4 r_max).

    Returns
    -------
    pair_i, pair_j : numpy.ndarray
        (M,) int64 particle indices of the contacts, i < j, sorted by (i, j).
    overlap : numpy.ndarray
        (M,) float64 overlap xi = r_i + r_j - |r_ij| > 0 of each contact in r_L (minimum image).

    Raises
    ------
    ValueError
        For arrays of the wrong shape, non-finite values, non-positive radii or a box too small.
    """
    pos, radius, box = _validate_packing(pos, radius, box)
    n = pos.shape[0]
    empty = (np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.float64))
    if n < 2:
        return empty
    wrapped = wrap_positions(pos, box)
    species = species_from_radius(radius)
    groups = [g for g in (np.flatnonzero(species == LARGE), np.flatnonzero(species == SMALL)) if g.size]
    trees = [cKDTree(wrapped[g], boxsize=box) for g in groups]
    cand_i, cand_j = [], []
    for a, ga in enumerate(groups):
        for b in range(a, len(groups)):
            gb = groups[b]
            cut = radius[ga].max() + radius[gb].max()
            cut = cut * (1.0 + 1e-9) + 1e-12  # candidates only; the exact test follows
            if a == b:
                if ga.size < 2:
                    continue
                pairs = trees[a].query_pairs(cut, output_type="ndarray")
                if pairs.size:
                    cand_i.append(ga[pairs[:, 0]])
                    cand_j.append(ga[pairs[:, 1]])
            else:
                sparse = trees[a].sparse_distance_matrix(trees[b], cut, output_type="ndarray")
                if sparse.size:
                    cand_i.append(ga[sparse["i"]])
                    cand_j.append(gb[sparse["j"]])
    if not cand_i:
        return empty
    ci = np.concatenate(cand_i).astype(np.int64)
    cj = np.concatenate(cand_j).astype(np.int64)
    lo = np.minimum(ci, cj)
    hi = np.maximum(ci, cj)
    overlap = np.empty(lo.size, dtype=np.float64)
    _overlaps_kernel(wrapped, radius, box, lo, hi, overlap)
    keep = overlap > 0.0
    lo, hi, overlap = lo[keep], hi[keep], overlap[keep]
    order = np.lexsort((hi, lo))
    return lo[order], hi[order], overlap[order]


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True, nogil=True)
def _build_adjacency(n, pair_i, pair_j, degree, offsets, neighbours):
    """CSR adjacency of the contact graph: degree (n,), offsets (n+1,), neighbours (2M,)."""
    for k in range(n):
        degree[k] = 0
    for k in range(pair_i.shape[0]):
        degree[pair_i[k]] += 1
        degree[pair_j[k]] += 1
    offsets[0] = 0
    for k in range(n):
        offsets[k + 1] = offsets[k] + degree[k]
    fill = offsets[:n].copy()
    for k in range(pair_i.shape[0]):
        i = pair_i[k]
        j = pair_j[k]
        neighbours[fill[i]] = j
        fill[i] += 1
        neighbours[fill[j]] = i
        fill[j] += 1


@numba.njit(cache=True, nogil=True)
def _remove_rattlers(degree, offsets, neighbours, min_contacts, alive, stack):
    """Remove rattlers iteratively on the CSR graph; alive (n,) bool out; returns the count removed.

    degree is modified in place: on return it holds each survivor's backbone contacts.
    """
    n = degree.shape[0]
    top = 0
    for k in range(n):
        alive[k] = True
        if degree[k] < min_contacts:
            alive[k] = False
            stack[top] = k
            top += 1
    removed = top
    while top > 0:
        top -= 1
        k = stack[top]
        for p in range(offsets[k], offsets[k + 1]):
            j = neighbours[p]
            if alive[j]:
                degree[j] -= 1
                if degree[j] < min_contacts:
                    alive[j] = False
                    stack[top] = j
                    top += 1
                    removed += 1
    return removed


@numba.njit(cache=True, nogil=True)
def _summary_kernel(pair_i, pair_j, overlap, species, min_contacts, out):
    """Fill out (11,) in SUMMARY_KEYS order; returns the rattler count."""
    n = species.shape[0]
    m = pair_i.shape[0]
    degree = np.empty(n, np.int64)
    offsets = np.empty(n + 1, np.int64)
    neighbours = np.empty(2 * m, np.int64)
    _build_adjacency(n, pair_i, pair_j, degree, offsets, neighbours)
    count_ll = 0
    count_ss = 0
    count_ls = 0
    sum_overlap = 0.0
    max_overlap = 0.0
    for k in range(m):
        si = species[pair_i[k]]
        sj = species[pair_j[k]]
        if si == sj:
            if si == 0:
                count_ll += 1
            else:
                count_ss += 1
        else:
            count_ls += 1
        sum_overlap += overlap[k]
        if overlap[k] > max_overlap:
            max_overlap = overlap[k]
    contact_l = 0
    contact_s = 0
    for k in range(n):
        if degree[k] > 0:
            if species[k] == 0:
                contact_l += 1
            else:
                contact_s += 1
    alive = np.empty(n, np.bool_)
    stack = np.empty(n, np.int64)
    removed = _remove_rattlers(degree, offsets, neighbours, min_contacts, alive, stack)
    alive_l = 0
    alive_s = 0
    for k in range(n):
        if alive[k]:
            if species[k] == 0:
                alive_l += 1
            else:
                alive_s += 1
    inv_n = 1.0 / n if n > 0 else 0.0
    out[0] = 2.0 * m * inv_n
    out[1] = sum_overlap / m if m > 0 else 0.0
    out[2] = max_overlap
    out[3] = count_ll
    out[4] = count_ss
    out[5] = count_ls
    out[6] = contact_l * inv_n
    out[7] = contact_s * inv_n
    out[8] = alive_l * inv_n
    out[9] = alive_s * inv_n
    out[10] = removed
    return removed


def validate_pairs(pair_i, pair_j, n):
    """Check contact pairs and return them as contiguous int64 arrays.

    Parameters
    ----------
    pair_i, pair_j : array_like
        (M,) integer particle indices of the pairs.
    n : int
        Particle number N: every index must lie in [0, n).

    Returns
    -------
    pair_i, pair_j : numpy.ndarray
        (M,) contiguous int64 copies (or views) of the inputs.

    Raises
    ------
    ValueError
        Naming pair_i, pair_j when the shapes differ, an index is outside [0, n) or a
        particle is paired with itself.
    """
    pair_i = np.ascontiguousarray(pair_i, dtype=np.int64)
    pair_j = np.ascontiguousarray(pair_j, dtype=np.int64)
    if pair_i.ndim != 1 or pair_i.shape != pair_j.shape:
        raise ValueError(f"pair_i, pair_j: expected equal 1-d shapes, got {pair_i.shape} and {pair_j.shape}")
    if pair_i.size:
        lo = min(pair_i.min(), pair_j.min())
        hi = max(pair_i.max(), pair_j.max())
        if lo < 0 or hi >= n:
            raise ValueError(f"pair_i, pair_j: indices must be in [0, {n}), got [{lo}, {hi}]")
        if np.any(pair_i == pair_j):
            raise ValueError("pair_i, pair_j: a particle cannot be in contact with itself")
    return pair_i, pair_j


def validate_species(species, n=None):
    """Check a species array and return it as a contiguous int8 array.

    Parameters
    ----------
    species : array_like
        (N,) species codes, LARGE (0) or SMALL (1).
    n : int, optional
        Expected particle number N; any length when None.

    Returns
    -------
    numpy.ndarray
        (N,) contiguous int8 species.

    Raises
    ------
    ValueError
        Naming species for another shape or for values other than 0 and 1.
    """
    species = np.ascontiguousarray(species, dtype=np.int8)
    if species.ndim != 1 or (n is not None and species.shape[0] != n):
        raise ValueError(f"species: expected shape ({n if n is not None else 'N'},), got {species.shape}")
    if species.size and not np.all((species == LARGE) | (species == SMALL)):
        raise ValueError(f"species: values must be {LARGE} (large) or {SMALL} (small)")
    return species


def contact_summary(pair_i, pair_j, overlap, species) -> dict:
    """Per-sample contact observables of one packing (paper section 3).

    Parameters
    ----------
    pair_i, pair_j : numpy.ndarray
        (M,) int64 contact pairs (`find_contacts`).
    overlap : numpy.ndarray
        (M,) float64 overlaps in r_L.
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small; N = len(species) is the particle number.

    Returns
    -------
    dict
        Floats keyed by SUMMARY_KEYS: z, the mean coordination 2M/N (every contact);
        overlap_mean, overlap_max in r_L (0 without contacts); contacts_LL, contacts_SS,
        contacts_LS, the pair counts per configuration; n_L, n_S, the fraction of all N
        particles that are large / small with at least one contact (n_L = N^c_L / N);
        n_L_nr, n_S_nr, the same for the backbone left after iterative rattler removal
        (module docstring); rattlers, the particles removed, contactless ones included.

    Raises
    ------
    ValueError
        For pairs out of range or of unequal shape, or species other than 0 and 1.
    """
    species = validate_species(species)
    pair_i, pair_j = validate_pairs(pair_i, pair_j, species.shape[0])
    overlap = np.ascontiguousarray(overlap, dtype=np.float64)
    if overlap.shape != pair_i.shape:
        raise ValueError(f"overlap: expected shape {pair_i.shape}, got {overlap.shape}")
    out = np.zeros(len(SUMMARY_KEYS), np.float64)
    _summary_kernel(pair_i, pair_j, overlap, species, RATTLER_MIN_CONTACTS, out)
    return {key: float(value) for key, value in zip(SUMMARY_KEYS, out)}


def contacts_per_particle(pair_i, pair_j, n: int) -> np.ndarray:
    """Count the contacts of each particle.

    Parameters
    ----------
    pair_i, pair_j : numpy.ndarray
        (M,) int64 contact pairs (`find_contacts`).
    n : int
        Particle number N.

    Returns
    -------
    numpy.ndarray
        (n,) int64 number of contacts of each particle (its coordination number).
    """
    pair_i, pair_j = validate_pairs(pair_i, pair_j, n)
    return np.bincount(pair_i, minlength=n) + np.bincount(pair_j, minlength=n)


def backbone(pair_i, pair_j, n: int, min_contacts: int = RATTLER_MIN_CONTACTS):
    """Rigid backbone after iterative rattler removal.

    Particles with fewer than min_contacts contacts are removed, and so on, until every
    remaining particle has at least min_contacts contacts with the others remaining.

    Parameters
    ----------
    pair_i, pair_j : numpy.ndarray
        (M,) int64 contact pairs.
    n : int
        Particle number N.
    min_contacts : int
        Fewest contacts of a particle of the backbone (4, RATTLER_MIN_CONTACTS: d + 1 in 3D).

    Returns
    -------
    alive : numpy.ndarray
        (n,) bool, True for non-rattlers.
    backbone_contacts : numpy.ndarray
        (n,) int64, each non-rattler's contacts with other non-rattlers (0 for rattlers).
    """
    pair_i, pair_j = validate_pairs(pair_i, pair_j, n)
    degree = np.empty(n, np.int64)
    offsets = np.empty(n + 1, np.int64)
    neighbours = np.empty(2 * pair_i.size, np.int64)
    _build_adjacency(n, pair_i, pair_j, degree, offsets, neighbours)
    alive = np.empty(n, np.bool_)
    stack = np.empty(n, np.int64)
    _remove_rattlers(degree, offsets, neighbours, int(min_contacts), alive, stack)
    return alive, np.where(alive, degree, 0)


__all__ = [
    "RATTLER_MIN_CONTACTS", "SUMMARY_KEYS", "wrap_positions", "pair_overlaps", "find_contacts",
    "validate_pairs", "validate_species",
    "contact_summary", "contacts_per_particle", "backbone",
]
