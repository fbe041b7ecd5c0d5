"""Slow, obviously correct reference implementations for the analysis kernels.

Each follows the definition literally (all pairs, scipy.special.sph_harm_y, explicit sums
over every m from -l to l, explicit Fourier sums); the tests assert that the fast
kernels in granjam.analysis equal them.
"""

from __future__ import annotations

import numpy as np
from scipy.special import sph_harm_y


def min_image(d, box):
    return d - box * np.rint(d / box)


def contacts_brute_force(pos, radius, box):
    """All pairs i < j with overlap r_i + r_j - |r_ij| > 0 (minimum image), sorted by (i, j)."""
    pos = np.mod(np.asarray(pos, np.float64), box)
    pos[pos >= box] = 0.0
    pair_i, pair_j, overlap = [], [], []
    n = len(pos)
    for i in range(n):
        for j in range(i + 1, n):
            d = min_image(pos[j] - pos[i], box)
            xi = radius[i] + radius[j] - np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            if xi > 0.0:
                pair_i.append(i)
                pair_j.append(j)
                overlap.append(xi)
    return np.array(pair_i, np.int64), np.array(pair_j, np.int64), np.array(overlap, np.float64)


def summary_naive(pair_i, pair_j, overlap, species, min_contacts=4):
    """contact_summary by sets: neighbour sets, repeated sweeps removing < min_contacts."""
    n = len(species)
    neighbours = [set() for _ in range(n)]
    for i, j in zip(pair_i, pair_j):
        neighbours[i].add(j)
        neighbours[j].add(i)
    has_contact = np.array([len(s) > 0 for s in neighbours])
    alive = set(range(n))
    changed = True
    while changed:
        changed = False
        for k in sorted(alive):
            if len(neighbours[k] & alive) < min_contacts:
                alive.discard(k)
                changed = True
    alive_mask = np.zeros(n, bool)
    alive_mask[list(alive)] = True
    large = np.asarray(species) == 0
    kinds = [tuple(sorted((species[i], species[j]))) for i, j in zip(pair_i, pair_j)]
    return {
        "z": 2.0 * len(pair_i) / n,
        "overlap_mean": float(np.mean(overlap)) if len(overlap) else 0.0,
        "overlap_max": float(np.max(overlap)) if len(overlap) else 0.0,
        "contacts_LL": float(kinds.count((0, 0))),
        "contacts_SS": float(kinds.count((1, 1))),
        "contacts_LS": float(kinds.count((0, 1))),
        "n_L": float(np.sum(has_contact & large)) / n,
        "n_S": float(np.sum(has_contact & ~large)) / n,
        "n_L_nr": float(np.sum(alive_mask & large)) / n,
        "n_S_nr": float(np.sum(alive_mask & ~large)) / n,
        "rattlers": float(n - alive_mask.sum()),
    }


def ylm(ell, m, vec):
    """Y_lm of the direction of vec (scipy convention; theta polar from z, phi azimuth from x)."""
    x, y, z = vec / np.linalg.norm(vec)
    theta = np.arccos(np.clip(z, -1.0, 1.0))
    phi = np.mod(np.arctan2(y, x), 2.0 * np.pi)
    return complex(sph_harm_y(ell, m, theta, phi))


def q_particle_naive(pos, box, species, pair_i, pair_j, ell, centre, neighbour_species=None):
    """q_l of one particle (paper eq. 3) from its contacts, optionally only those of one species."""
    bonds = []
    for i, j in zip(pair_i, pair_j):
        for a, b in ((i, j), (j, i)):
            if a == centre and (neighbour_species is None or species[b] == neighbour_species):
                bonds.append(min_image(np.asarray(pos[b], float) - np.asarray(pos[a], float), box))
    if not bonds:
        return 0.0
    total = 0.0
    for m in range(-ell, ell + 1):
        mean = sum(ylm(ell, m, v) for v in bonds) / len(bonds)
        total += abs(mean) ** 2
    return float(np.sqrt(4.0 * np.pi / (2 * ell + 1) * total))


def q_tilde_naive(pos, box, species, pair_i, pair_j, ell, config):
    """Q~_l (paper eq. 3) of one configuration in ("all", "LL", "SS", "LS", "SL")."""
    n = len(species)
    code = {"L": 0, "S": 1}
    total = 0.0
    for i in range(n):
        if config == "all":
            total += q_particle_naive(pos, box, species, pair_i, pair_j, ell, i)
        elif species[i] == code[config[0]]:
            total += q_particle_naive(pos, box, species, pair_i, pair_j, ell, i, code[config[1]])
    return total / n


def structure_factor_naive(pos, box, species, q_vectors):
    """S_LL, S_SS, S_LS, S per q-vector (paper eq. 2) by explicit cos/sin double sums."""
    pos = np.asarray(pos, float)
    n = len(pos)
    out = np.zeros((len(q_vectors), 4))
    for k, q in enumerate(q_vectors):
        phase = pos @ q
        c, s = np.cos(phase), np.sin(phase)
        parts = {}
        for a in (0, 1):
            sel = species == a
            parts[a] = (c[sel].sum(), s[sel].sum())
        s_ll = (parts[0][0] ** 2 + parts[0][1] ** 2) / n
        s_ss = (parts[1][0] ** 2 + parts[1][1] ** 2) / n
        s_ls = (parts[0][0] * parts[1][0] + parts[0][1] * parts[1][1]) / n
        out[k] = (s_ll, s_ss, s_ls, s_ll + s_ss + 2 * s_ls)
    return out


def structure_factor_shells_naive(pos, box, species, q_max, shell_width=None):
    """Shell means of S_LL, S_SS, S_LS, S over every integer vector n != 0 (both n and -n)
    with |n| in [(k + 1/2) w, (k + 3/2) w), w = shell_width / (2 pi / box), k = 0 .. n_shells - 1.

    Returns (q (K,), values (K, 4), counts (K,)) for the K non-empty shells; counts are over
    the whole space (twice the half-space counts).
    """
    unit = 2.0 * np.pi / box
    shell_width = unit if shell_width is None else shell_width
    width = shell_width / unit
    n_shells = int(np.floor(q_max / shell_width + 1e-9))
    r = int(np.ceil((n_shells + 0.5) * width))
    axis = np.arange(-r, r + 1)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    norm = np.sqrt((grid**2).sum(axis=1))
    shell = np.floor(norm / width - 0.5).astype(np.int64)
    keep = (norm > 0) & (norm >= 0.5 * width) & (shell < n_shells)
    grid, norm, shell = grid[keep], norm[keep], shell[keep]
    values = structure_factor_naive(pos, box, species, unit * grid.astype(float))
    q, out, counts = [], [], []
    for k in range(n_shells):
        sel = shell == k
        if sel.any():
            q.append(unit * norm[sel].mean())
            out.append(values[sel].mean(axis=0))
            counts.append(int(sel.sum()))
    return np.array(q), np.array(out), np.array(counts)
