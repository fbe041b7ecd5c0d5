"""Local contact orientational order Q~_l (paper eq. 3, docs/design.md "Observables").

Per particle i and degree l, with the contacts j of i as neighbours and r^_ij the
minimum-image unit vector from i to j,

    q_l(i) = sqrt( 4 pi / (2l + 1) * sum_m | (1 / N_c^i) sum_j Y_lm(r^_ij) |^2 ),

and q_l(i) = 0 when i has no (qualifying) contact. The packing value is
Q~_l = (1/N) sum_i q_l(i), N the total particle count. A partial configuration "AB" lets
i run over species A and counts only its contacts with species B (N_c^i counts only
those); the 1/N stays. So "SL" is a small centre with its large contacts and "LS" a large
centre with its small ones; "all" uses every contact of every particle. A configuration
whose species is absent from the packing (LL, LS, SL without large particles; SS, LS, SL
without small ones) is NaN.

Kernel: every contact is evaluated once (Y_lm(-r^) = (-1)^l Y_lm(r^)); only m >= 0 is
accumulated (|Q_l,-m| = |Q_lm| for real directions); Y_lm is built from the associated
Legendre recurrence on z times (x + i y)^m, without trigonometric calls, in float64.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from granjam.analysis.contacts import validate_pairs, validate_species
from granjam.engine.space import pair_displacement
from granjam.params import LARGE, SMALL

#: partial configurations of the Q~_l table, in row order
CONFIGS = ("all", "LL", "SS", "LS", "SL")
#: degrees l of the Q~_l table, in column order
ELLS = (3, 4, 6, 8)

#: q_l of perfect lattices with only the nearest shell as neighbours, in float64 from the
#: definition (tests/naive.py, scipy.special.sph_harm_y, on granjam.analysis.lattices);
#: they agree with Steinhardt, Nelson & Ronchetti, Phys. Rev. B 28, 784 (1983), Table I,
#: and with freud's float32 constant PERFECT_FCC_Q6 = 0.57452416 to 1e-7
PERFECT_FCC_Q4 = 0.1909406541
PERFECT_FCC_Q6 = 0.5745242597
PERFECT_FCC_Q8 = 0.4039145611
PERFECT_HCP_Q4 = 0.0972222222
PERFECT_HCP_Q6 = 0.4847616852
PERFECT_HCP_Q8 = 0.3169924482
PERFECT_BCC8_Q4 = 0.5091750772
PERFECT_BCC8_Q6 = 0.6285393611
PERFECT_BCC8_Q8 = 0.2127615795
PERFECT_SC_Q4 = 0.7637626158
PERFECT_SC_Q6 = 0.3535533906
PERFECT_SC_Q8 = 0.7180703308

# per-particle neighbour classes of the accumulators: all contacts, large ones, small ones
NEIGHBOURS_ALL = 0
NEIGHBOURS_LARGE = 1
NEIGHBOURS_SMALL = 2


def _lm_layout(ells):
    """Offsets of each l's m = 0..l block in the flat accumulator and the m-norms."""
    ells = np.asarray(ells, dtype=np.int64)
    offsets = np.zeros(ells.size + 1, np.int64)
    offsets[1:] = np.cumsum(ells + 1)
    norm = np.empty(offsets[-1], np.float64)  # sqrt((l - m)! / (l + m)!)
    weight = np.empty(offsets[-1], np.float64)  # 1 for m = 0, 2 for m > 0 (the -m twin)
    for a, ell in enumerate(ells):
        for m in range(ell + 1):
            norm[offsets[a] + m] = math.sqrt(math.factorial(ell - m) / math.factorial(ell + m))
            weight[offsets[a] + m] = 1.0 if m == 0 else 2.0
    return ells, offsets, norm, weight


@numba.njit(cache=True, nogil=True)
def _accumulate_harmonics(pos, box, species, pair_i, pair_j, ells, offsets, norm, lmax,
                          acc_re, acc_im, counts, legendre, power_re, power_im):
    """Sum Y_lm(r^_ij) (up to the constant sqrt((2l+1)/4pi)) per particle and neighbour species.

    acc_re, acc_im : (N, 2, n_lm) zeroed on entry; [i, s, :] sums over i's contacts of species s.
    counts : (N, 2) int64 zeroed on entry. legendre (lmax+1, lmax+1), power_re/im (lmax+1,):
    work arrays. Returns the number of pairs skipped for zero separation.
    """
    inv_box = 1.0 / box
    skipped = 0
    n_ells = ells.shape[0]
    for k in range(pair_i.shape[0]):
        i = pair_i[k]
        j = pair_j[k]
        dx, dy, dz = pair_displacement(pos, j, i, box, inv_box)  # bond from i to j
        r = np.sqrt(dx * dx + dy * dy + dz * dz)
        if r == 0.0:
            skipped += 1
            continue
        x = dx / r
        y = dy / r
        z = dz / r
        # (x + i y)^m = sin^m(theta) e^{i m phi}
        power_re[0] = 1.0
        power_im[0] = 0.0
        for m in range(1, lmax + 1):
            power_re[m] = power_re[m - 1] * x - power_im[m - 1] * y
            power_im[m] = power_re[m - 1] * y + power_im[m - 1] * x
        # reduced associated Legendre P_l^m(z) / sin^m(theta) (Condon-Shortley sign
        # dropped: a constant phase per m does not change |Q_lm|)
        pmm = 1.0
        for m in range(lmax + 1):
            if m > 0:
                pmm *= 2.0 * m - 1.0
            legendre[m, m] = pmm
            if m < lmax:
                legendre[m + 1, m] = z * (2.0 * m + 1.0) * pmm
            for ell in range(m + 2, lmax + 1):
                legendre[ell, m] = ((2.0 * ell - 1.0) * z * legendre[ell - 1, m]
                                    - (ell + m - 1.0) * legendre[ell - 2, m]) / (ell - m)
        si = species[i]
        sj = species[j]
        counts[i, sj] += 1
        counts[j, si] += 1
        for a in range(n_ells):
            ell = ells[a]
            parity = 1.0 if ell % 2 == 0 else -1.0
            base = offsets[a]
            for m in range(ell + 1):
                c = norm[base + m] * legendre[ell, m]
                yr = c * power_re[m]
                yi = c * power_im[m]
                acc_re[i, sj, base + m] += yr
                acc_im[i, sj, base + m] += yi
                acc_re[j, si, base + m] += parity * yr
                acc_im[j, si, base + m] += parity * yi
    return skipped


@numba.njit(cache=True, nogil=True)
def _particle_q_kernel(acc_re, acc_im, counts, offsets, weight, out):
    """q_l per particle from the accumulators; out (N, 3, n_ells): all, large, small neighbours."""
    n = acc_re.shape[0]
    n_ells = offsets.shape[0] - 1
    for i in range(n):
        n_large = counts[i, 0]
        n_small = counts[i, 1]
        n_all = n_large + n_small
        for a in range(n_ells):
            s_all = 0.0
            s_large = 0.0
            s_small = 0.0
            for p in range(offsets[a], offsets[a + 1]):
                w = weight[p]
                r0 = acc_re[i, 0, p]
                i0 = acc_im[i, 0, p]
                r1 = acc_re[i, 1, p]
                i1 = acc_im[i, 1, p]
                s_large += w * (r0 * r0 + i0 * i0)
                s_small += w * (r1 * r1 + i1 * i1)
                ra = r0 + r1
                ia = i0 + i1
                s_all += w * (ra * ra + ia * ia)
            out[i, 0, a] = np.sqrt(s_all) / n_all if n_all > 0 else 0.0
            out[i, 1, a] = np.sqrt(s_large) / n_large if n_large > 0 else 0.0
            out[i, 2, a] = np.sqrt(s_small) / n_small if n_small > 0 else 0.0


@numba.njit(cache=True, nogil=True)
def _table_kernel(q, species, table):
    """Q~_l table (5, n_ells) in CONFIGS order from per-particle q (N, 3, n_ells)."""
    n = q.shape[0]
    for c in range(table.shape[0]):
        for a in range(table.shape[1]):
            table[c, a] = 0.0
    for i in range(n):
        large = species[i] == 0
        for a in range(q.shape[2]):
            table[0, a] += q[i, 0, a]
            if large:
                table[1, a] += q[i, 1, a]  # LL
                table[3, a] += q[i, 2, a]  # LS: large centre, small contacts
            else:
                table[2, a] += q[i, 2, a]  # SS
                table[4, a] += q[i, 1, a]  # SL: small centre, large contacts
    if n > 0:
        for c in range(table.shape[0]):
            for a in range(table.shape[1]):
                table[c, a] /= n


#: rows of the table that need each species: without large particles LL, LS and SL are
#: undefined, without small ones SS, LS and SL
_ROWS_NEEDING = {LARGE: (1, 3, 4), SMALL: (2, 3, 4)}


def _absent_species_to_nan(table: np.ndarray, species: np.ndarray) -> np.ndarray:
    """Set the rows of configurations whose species is absent from the packing to NaN.

    0 would read as "no order"; a configuration that cannot occur has no value.
    """
    for code, rows in _ROWS_NEEDING.items():
        if not np.any(species == code):
            table[list(rows), :] = np.nan
    return table


def _validate_ells(ells):
    ells = tuple(int(e) for e in ells)
    if not ells or min(ells) < 0 or max(ells) > 30:
        raise ValueError(f"ells: degrees must be integers in [0, 30], got {ells}")
    return ells


def particle_q(pos, box, species, pair_i, pair_j, ells=ELLS) -> np.ndarray:
    """Per-particle q_l (paper eq. 3 before the 1/N sum) for three neighbour classes.

    q_l(i) = sqrt(4 pi / (2l + 1) sum_m |(1 / N_c^i) sum_j Y_lm(r^_ij)|^2) over the contacts j
    of i of each class (module docstring).

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    box : float
        Edge of the cubic periodic box in r_L.
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    pair_i, pair_j : numpy.ndarray
        (M,) int64 contact pairs (`granjam.analysis.contacts.find_contacts`).
    ells : tuple of int
        Degrees l, each in [0, 30].

    Returns
    -------
    numpy.ndarray
        (N, 3, len(ells)) float64: [:, 0] over all contacts, [:, 1] over the large
        contacts only, [:, 2] over the small contacts only; 0 where the particle has no
        such contact.

    Raises
    ------
    ValueError
        For arrays of the wrong shape, degrees out of range, a bad box or coincident contacts.
    """
    ells = _validate_ells(ells)
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos: expected shape (N, 3), got {pos.shape}")
    n = pos.shape[0]
    species = validate_species(species, n)
    pair_i, pair_j = validate_pairs(pair_i, pair_j, n)
    box = float(box)
    if not (np.isfinite(box) and box > 0.0):
        raise ValueError(f"box: must be finite and > 0, got {box}")
    ells_arr, offsets, norm, weight = _lm_layout(ells)
    lmax = int(max(ells))
    n_lm = int(offsets[-1])
    acc_re = np.zeros((n, 2, n_lm), np.float64)
    acc_im = np.zeros((n, 2, n_lm), np.float64)
    counts = np.zeros((n, 2), np.int64)
    legendre = np.zeros((lmax + 1, lmax + 1), np.float64)
    power_re = np.empty(lmax + 1, np.float64)
    power_im = np.empty(lmax + 1, np.float64)
    species64 = species.astype(np.int64)
    skipped = _accumulate_harmonics(pos, box, species64, pair_i, pair_j, ells_arr, offsets, norm, lmax,
                                    acc_re, acc_im, counts, legendre, power_re, power_im)
    if skipped:
        raise ValueError(f"pos: {skipped} contact pair(s) have zero separation; their direction is undefined")
    out = np.empty((n, 3, len(ells)), np.float64)
    _particle_q_kernel(acc_re, acc_im, counts, offsets, weight, out)
    return out


def q_tilde(pos, box, species, pair_i, pair_j, ells=ELLS):
    """Partial local contact orientational order Q~_l (paper eq. 3) and per-particle q_6.

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    box : float
        Edge of the cubic periodic box in r_L.
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    pair_i, pair_j : numpy.ndarray
        (M,) int64 contact pairs (`granjam.analysis.contacts.find_contacts`).
    ells : tuple of int
        Degrees l of the table's columns (default ELLS = (3, 4, 6, 8)).

    Returns
    -------
    table : numpy.ndarray
        (5, len(ells)) float64, rows CONFIGS = ("all", "LL", "SS", "LS", "SL"), columns
        ells, each Q~_l = (1/N) sum_i q_l(i) with N the total particle count. Rows of a
        configuration whose species is absent (LL, LS, SL without large particles; SS, LS,
        SL without small ones) are NaN: undefined, not "no order".
    q6 : numpy.ndarray
        (N,) float64, q_6(i) over all contacts of each particle (0 without contacts).

    Raises
    ------
    ValueError
        As `particle_q`.
    """
    ells = _validate_ells(ells)
    work_ells = ells if 6 in ells else ells + (6,)
    q = particle_q(pos, box, species, pair_i, pair_j, work_ells)
    table_full = np.empty((len(CONFIGS), len(work_ells)), np.float64)
    species = np.ascontiguousarray(species, dtype=np.int8)
    _table_kernel(q, species, table_full)
    _absent_species_to_nan(table_full, species)
    q6 = np.ascontiguousarray(q[:, NEIGHBOURS_ALL, work_ells.index(6)])
    return np.ascontiguousarray(table_full[:, : len(ells)]), q6


def q_tilde_dict(table, ells=ELLS) -> dict:
    """Convert a `q_tilde` table to nested dicts (JSON friendly).

    Parameters
    ----------
    table : numpy.ndarray
        (5, len(ells)) Q~_l table of `q_tilde`, rows CONFIGS.
    ells : tuple of int
        Degrees l of the table's columns.

    Returns
    -------
    dict
        {config: {str(l): Q~_l}}, NaN as None.
    """
    value = lambda x: float(x) if math.isfinite(x) else None  # noqa: E731
    return {c: {str(ell): value(table[r, a]) for a, ell in enumerate(ells)} for r, c in enumerate(CONFIGS)}


@dataclass(frozen=True)
class Q6Histograms:
    """Distributions P(Q~6) of the large and the small particles (`q6_histograms`).

    Attributes
    ----------
    edges : numpy.ndarray
        (bins + 1,) float64 bin edges in Q~6.
    large, small : numpy.ndarray
        (bins,) float64 probability densities, each integrating to 1; NaN when the species
        has no particle counted.
    n_large, n_small : int
        Particles counted per species.
    """

    edges: np.ndarray
    large: np.ndarray
    small: np.ndarray
    n_large: int
    n_small: int


def q6_histograms(q6, species, bins=50, value_range=(0.0, 1.0), contacts=None) -> Q6Histograms:
    """Frequency distributions P(Q~6) of large and small particles (paper section 5.1).

    Particles without a contact are left out (their q_6 = 0 is a convention, not a
    structure): those with contacts == 0 when `contacts` is given, else those with q6 == 0.

    Parameters
    ----------
    q6 : numpy.ndarray
        (N,) float64 per-particle q_6 (the second result of `q_tilde`).
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    bins : int
        Number of bins.
    value_range : tuple of float
        (low, high) range of the bins in Q~6.
    contacts : numpy.ndarray, optional
        (N,) contacts per particle (`contacts.contacts_per_particle`).

    Returns
    -------
    Q6Histograms
        Bin edges, the two densities and the particle counts.
    """
    q6 = np.asarray(q6, dtype=np.float64)
    species = validate_species(species, q6.shape[0])
    keep = (np.asarray(contacts) > 0) if contacts is not None else (q6 > 0.0)
    edges = np.histogram_bin_edges(q6, bins=bins, range=value_range)

    def density(sel):
        if not sel.any():
            return np.full(len(edges) - 1, np.nan)
        return np.histogram(q6[sel], bins=edges, density=True)[0]

    sel_l = keep & (species == 0)
    sel_s = keep & (species == 1)
    return Q6Histograms(edges, density(sel_l), density(sel_s), int(sel_l.sum()), int(sel_s.sum()))


class Steinhardt:
    """Contact Steinhardt order q_l (paper eq. 3) as a freud-like class.

    `Steinhardt(ells).compute(pos, box, species, pair_i, pair_j)` returns the object; read
    the results after it (reading before raises RuntimeError). Particles without contacts
    get q_l = 0 (the paper's policy); table rows of a species absent from the packing are NaN.

    Parameters
    ----------
    ells : tuple of int
        Degrees l, each in [0, 30] (default ELLS = (3, 4, 6, 8)).
    """

    def __init__(self, ells=ELLS):
        self.ells = _validate_ells(ells)
        self._partial = None
        self._table = None

    def compute(self, pos, box, species, pair_i, pair_j) -> Steinhardt:
        """Compute q_l of every particle and the Q~_l table of one packing.

        Parameters
        ----------
        pos : numpy.ndarray
            (N, 3) float64 particle centres in r_L.
        box : float
            Edge of the cubic periodic box in r_L.
        species : numpy.ndarray
            (N,) int8, 0 large and 1 small.
        pair_i, pair_j : numpy.ndarray
            (M,) int64 contact pairs (`granjam.analysis.contacts.find_contacts`).

        Returns
        -------
        Steinhardt
            self, with the results set.
        """
        self._partial = particle_q(pos, box, species, pair_i, pair_j, self.ells)
        table = np.empty((len(CONFIGS), len(self.ells)), np.float64)
        species = np.ascontiguousarray(species, dtype=np.int8)
        _table_kernel(self._partial, species, table)
        _absent_species_to_nan(table, species)
        self._table = table
        return self

    def _need(self):
        if self._partial is None:
            raise RuntimeError("Steinhardt: call compute() before reading results")

    @property
    def particle_order(self) -> np.ndarray:
        """(N, len(ells)) float64 q_l of each particle over all its contacts."""
        self._need()
        return self._partial[:, NEIGHBOURS_ALL, :]

    @property
    def partial(self) -> np.ndarray:
        """(N, 3, len(ells)) float64 q_l over all, the large and the small contacts, as `particle_q`."""
        self._need()
        return self._partial

    @property
    def q_tilde(self) -> np.ndarray:
        """(5, len(ells)) float64 Q~_l table, rows CONFIGS, as `q_tilde`."""
        self._need()
        return self._table


__all__ = [
    "CONFIGS", "ELLS", "PERFECT_FCC_Q4", "PERFECT_FCC_Q6", "PERFECT_FCC_Q8", "PERFECT_HCP_Q4",
    "PERFECT_HCP_Q6", "PERFECT_HCP_Q8", "PERFECT_BCC8_Q4", "PERFECT_BCC8_Q6", "PERFECT_BCC8_Q8",
    "PERFECT_SC_Q4", "PERFECT_SC_Q6", "PERFECT_SC_Q8", "particle_q", "q_tilde", "q_tilde_dict",
    "Steinhardt", "Q6Histograms", "q6_histograms",
]
