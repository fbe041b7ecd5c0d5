"""Partial structure factors S_LL, S_SS, S_LS and total S(q) (paper eq. 2).

    S_nu,beta(q) = (1/N) Re[rho_nu(q) rho_beta(-q)],  rho_nu(q) = sum_{i in nu} exp(i q . r_i),

with q = (2 pi / box) n, n a non-zero integer vector (the periodic reciprocal lattice),
and S = S_LL + S_SS + 2 S_LS = |rho(q)|^2 / N. Values are averaged over shells of |q|.
For an ideal gas S -> 1, S_LL -> N_L/N, S_SS -> N_S/N and S_LS -> 0.

Sampling: shell k holds the lattice vectors with |n| in [(k - 1/2) w, (k + 1/2) w),
w = shell_width / (2 pi / box) (default one reciprocal spacing). Because S(q) = S(-q) only
one vector of each +-n pair is used. Shells with at most `max_vectors_per_shell` such
vectors are used whole; larger shells are sampled uniformly without replacement (fixed
seed), which bounds the cost at about N * n_shells * max_vectors_per_shell phase
products. Each rho(q) is built from per-particle tables exp(2 pi i n x / box) for
|n| <= n_max, so no trigonometric call is made per (particle, vector).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from granjam.analysis.contacts import _validate_species, wrap_positions


@dataclass(frozen=True)
class StructureFactors:
    """Shell-averaged structure factors: q (n_shells,) in 1/r_L (mean |q| of the vectors
    used), s_ll, s_ss, s_ls, s (total), each (n_shells,); n_vectors (n_shells,) int64."""

    q: np.ndarray
    s_ll: np.ndarray
    s_ss: np.ndarray
    s_ls: np.ndarray
    s: np.ndarray
    n_vectors: np.ndarray


@numba.njit(cache=True, nogil=True)
def _rho_kernel(pos, box, species, vectors, n_max, rho_re, rho_im, table_re, table_im):
    """Accumulate rho_s(q) for every integer vector into rho_re/im (K, 2), zeroed on entry.

    table_re/im (3, n_max + 1): work arrays for one particle's exp(2 pi i n x_a / box).
    """
    n = pos.shape[0]
    n_vec = vectors.shape[0]
    two_pi_over_box = 2.0 * np.pi / box
    for i in range(n):
        s = species[i]
        for a in range(3):
            theta = two_pi_over_box * pos[i, a]
            c = np.cos(theta)
            sn = np.sin(theta)
            table_re[a, 0] = 1.0
            table_im[a, 0] = 0.0
            for p in range(1, n_max + 1):
                table_re[a, p] = table_re[a, p - 1] * c - table_im[a, p - 1] * sn
                table_im[a, p] = table_re[a, p - 1] * sn + table_im[a, p - 1] * c
        for k in range(n_vec):
            re = 1.0
            im = 0.0
            for a in range(3):
                m = vectors[k, a]
                if m >= 0:
                    tr = table_re[a, m]
                    ti = table_im[a, m]
                else:
                    tr = table_re[a, -m]
                    ti = -table_im[a, -m]
                re, im = re * tr - im * ti, re * ti + im * tr
            rho_re[k, s] += re
            rho_im[k, s] += im


def structure_factor_vectors(pos, box, species, vectors) -> np.ndarray:
    """S_LL, S_SS, S_LS, S (paper eq. 2) at q = 2 pi n / box for integer vectors n.

    pos : (N, 3) float64, length in r_L; species : (N,) int8; vectors : (K, 3) integers.
    Returns (K, 4) float64, columns (S_LL, S_SS, S_LS, S).
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos: expected shape (N, 3), got {pos.shape}")
    species = _validate_species(species, pos.shape[0])
    vectors = np.ascontiguousarray(vectors, dtype=np.int64).reshape(-1, 3)
    box = float(box)
    if not (np.isfinite(box) and box > 0.0):
        raise ValueError(f"box: must be finite and > 0, got {box}")
    n = pos.shape[0]
    n_max = int(np.abs(vectors).max()) if vectors.size else 0
    rho_re = np.zeros((vectors.shape[0], 2))
    rho_im = np.zeros((vectors.shape[0], 2))
    _rho_kernel(wrap_positions(pos, box), box, species.astype(np.int64), vectors, n_max, rho_re, rho_im,
                np.empty((3, n_max + 1)), np.empty((3, n_max + 1)))
    out = np.empty((vectors.shape[0], 4))
    out[:, 0] = (rho_re[:, 0] ** 2 + rho_im[:, 0] ** 2) / n
    out[:, 1] = (rho_re[:, 1] ** 2 + rho_im[:, 1] ** 2) / n
    out[:, 2] = (rho_re[:, 0] * rho_re[:, 1] + rho_im[:, 0] * rho_im[:, 1]) / n
    out[:, 3] = out[:, 0] + out[:, 1] + 2.0 * out[:, 2]
    return out


def _half_space(v):
    """One vector of each +-n pair: nz > 0, or nz = 0 and ny > 0, or nz = ny = 0 and nx > 0."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    return (z > 0) | ((z == 0) & (y > 0)) | ((z == 0) & (y == 0) & (x > 0))


def reciprocal_shells(box, q_max=15.0, shell_width=None, max_vectors_per_shell=192, seed=0):
    """Integer vectors n (K, 3) int64 and their shell index (K,) int64, shells up to q_max.

    Shell k (from 0) is centred on |q| = (k + 1) shell_width; see the module docstring for
    the half-space and the bounded sampling.
    """
    box = float(box)
    unit = 2.0 * math.pi / box
    if shell_width is None:
        shell_width = unit
    if not shell_width > 0.0:
        raise ValueError(f"shell_width: must be > 0, got {shell_width}")
    if not q_max > 0.0:
        raise ValueError(f"q_max: must be > 0, got {q_max}")
    if int(max_vectors_per_shell) < 1:
        raise ValueError(f"max_vectors_per_shell: must be >= 1, got {max_vectors_per_shell}")
    m_max = int(max_vectors_per_shell)
    width = shell_width / unit  # shell width in |n| units
    n_shells = int(math.floor(q_max / shell_width + 1e-9))
    rng = np.random.default_rng(seed)
    all_vectors, all_shells = [], []
    for k in range(n_shells):
        lo, hi = (k + 0.5) * width, (k + 1.5) * width
        r = int(math.ceil(hi))
        if 2.0 * math.pi * hi * hi * width <= 4 * m_max:  # expected half-shell size is small
            axis = np.arange(-r, r + 1)
            grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
            norm = np.sqrt((grid**2).sum(axis=1))
            cand = grid[(norm >= lo) & (norm < hi) & _half_space(grid)]
            if len(cand) > m_max:
                cand = cand[rng.choice(len(cand), m_max, replace=False)]
        else:  # rejection sampling in the cube of half-edge r, de-duplicated
            chosen = np.empty((0, 3), np.int64)
            for _ in range(200):
                draw = rng.integers(-r, r + 1, size=(8 * m_max * max(1, int(r / width)), 3))
                norm = np.sqrt((draw.astype(np.float64) ** 2).sum(axis=1))
                draw = draw[(norm >= lo) & (norm < hi) & _half_space(draw)]
                chosen = np.unique(np.concatenate([chosen, draw]), axis=0)
                if len(chosen) >= m_max:
                    break
            cand = chosen[rng.choice(len(chosen), min(m_max, len(chosen)), replace=False)]
        if len(cand):
            all_vectors.append(cand.astype(np.int64))
            all_shells.append(np.full(len(cand), k, np.int64))
    if not all_vectors:
        return np.empty((0, 3), np.int64), np.empty(0, np.int64)
    return np.concatenate(all_vectors), np.concatenate(all_shells)


def structure_factors(pos, box, species, q_max=15.0, shell_width=None, max_vectors_per_shell=192, seed=0) -> StructureFactors:
    """Shell-averaged partial and total structure factors (paper eq. 2) up to q_max (1/r_L).

    pos : (N, 3) float64, length in r_L; box : cubic box edge in r_L; species : (N,) int8.
    Default q_max = 15 (q r_L = 15), shells one reciprocal spacing 2 pi / box wide, at most
    max_vectors_per_shell vectors per shell (module docstring).
    """
    vectors, shells = reciprocal_shells(box, q_max, shell_width, max_vectors_per_shell, seed)
    values = structure_factor_vectors(pos, box, species, vectors)
    q_abs = 2.0 * math.pi / float(box) * np.sqrt((vectors.astype(np.float64) ** 2).sum(axis=1))
    used = np.unique(shells)
    count = np.bincount(shells, minlength=used.max() + 1 if used.size else 0)[used]

    def shell_mean(x):
        return np.bincount(shells, weights=x, minlength=used.max() + 1 if used.size else 0)[used] / count

    return StructureFactors(
        q=shell_mean(q_abs), s_ll=shell_mean(values[:, 0]), s_ss=shell_mean(values[:, 1]),
        s_ls=shell_mean(values[:, 2]), s=shell_mean(values[:, 3]), n_vectors=count.astype(np.int64),
    )


__all__ = ["StructureFactors", "structure_factor_vectors", "reciprocal_shells", "structure_factors"]
