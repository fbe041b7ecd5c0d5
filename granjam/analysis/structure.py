"""Partial structure factors S_LL, S_SS, S_LS and total S(q) (paper eq. 2).

    S_nu,beta(q) = (1/N) Re[rho_nu(q) rho_beta(-q)],  rho_nu(q) = sum_{i in nu} exp(i q . r_i),

with q = (2 pi / box) n, n a non-zero integer vector (the periodic reciprocal lattice),
and S = S_LL + S_SS + 2 S_LS = |rho(q)|^2 / N. Values are averaged over shells of |q|:
shell k holds the vectors with |n| in [(k + 1/2) w, (k + 3/2) w), w = shell_width /
(2 pi / box) (default one reciprocal spacing). For an ideal gas S -> 1, S_LL -> N_L/N,
S_SS -> N_S/N and S_LS -> 0. Because S(q) = S(-q), one vector of each +-n pair is used
(the half space nx > 0, or nx = 0 and ny > 0, or nx = ny = 0 and nz > 0).

Exact (default): every vector of every shell. With the per-particle tables
exp(i 2 pi n x_a / box), n = 0 .. n_max, for each axis a, and for each nx >= 0,

    rho_nu(nx, +-ny, +-nz) = sum_{i in nu} e_x(nx) (c_y(ny) +- i s_y(ny)) (c_z(nz) +- i s_z(nz)),

the eight real sums of (cos/sin x) (cos/sin y) (cos/sin z) over the particles of a species
for all ny, nz >= 0 are one real matrix product (4 (m + 1), N_nu) x (N_nu, 2 (m + 1)),
m the largest |ny|, |nz| in the shell range at this nx; the four sign combinations then
give every vector of the plane.
That is 2 real multiply-adds per (vector, particle), done by BLAS (DGEMM): 0.6 s of one
core at N = 6000, q r_L <= 15 (docs/design.md, "Structure factor"). Memory: about
80 N (n_max + 1) bytes.

Subsample (max_vectors_per_shell = M): shells with more than M half-space vectors are
sampled uniformly without replacement (fixed seed), at a cost ~ N * n_shells * M. In a
disordered packing the |rho(q)|^2 of different vectors are nearly independent and about
exponentially distributed around S(q), so a shell mean over M of its V vectors has a
relative standard error of about sqrt((1 - M / V) / M): 7 % per shell at M = 192. On a
jammed N = 6000 packing (delta = 0.73, X_S = 0.4, phi = 0.66) M = 192 is off the exact
total S(q) by a median 5.8 % and at most 19 % per shell over q r_L in [3, 15]
(studies/results/analysis.json); use it only where N is too large for the exact sum.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from granjam.analysis.contacts import validate_species, wrap_positions
from granjam.params import LARGE


@dataclass(frozen=True)
class StructureFactors:
    """Shell-averaged structure factors of one packing (paper eq. 2), one value per shell of |q|.

    Attributes
    ----------
    q : numpy.ndarray
        (n_shells,) float64 wave number in 1/r_L: the mean |q| of the vectors used.
    s_ll, s_ss, s_ls : numpy.ndarray
        (n_shells,) float64 partial structure factors S_LL, S_SS, S_LS, normalised by all N.
    s : numpy.ndarray
        (n_shells,) float64 total S = S_LL + S_SS + 2 S_LS.
    n_vectors : numpy.ndarray
        (n_shells,) int64 half-space wave vectors averaged per shell (all of them by default).
    """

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
    """S_LL, S_SS, S_LS and S (paper eq. 2) at q = 2 pi n / box for given integer vectors n.

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    box : float
        Edge of the cubic periodic box in r_L.
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    vectors : numpy.ndarray
        (K, 3) integer vectors n (reshaped to (K, 3)).

    Returns
    -------
    numpy.ndarray
        (K, 4) float64, columns (S_LL, S_SS, S_LS, S), each normalised by all N.

    Raises
    ------
    ValueError
        For arrays of the wrong shape or a bad box.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos: expected shape (N, 3), got {pos.shape}")
    species = validate_species(species, pos.shape[0])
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
    """One vector of each +-n pair: nx > 0, or nx = 0 and ny > 0, or nx = ny = 0 and nz > 0."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    return (x > 0) | ((x == 0) & (y > 0)) | ((x == 0) & (y == 0) & (z > 0))


def _shell_grid(box, q_max, shell_width):
    """Return (unit, width, n_shells): 2 pi / box, the shell width in |n| units, the number of shells."""
    box = float(box)
    if not (np.isfinite(box) and box > 0.0):
        raise ValueError(f"box: must be finite and > 0, got {box}")
    unit = 2.0 * math.pi / box
    if shell_width is None:
        shell_width = unit
    if not (np.isfinite(shell_width) and shell_width > 0.0):
        raise ValueError(f"shell_width: must be finite and > 0, got {shell_width}")
    if not (np.isfinite(q_max) and q_max > 0.0):
        raise ValueError(f"q_max: must be finite and > 0, got {q_max}")
    return unit, shell_width / unit, int(math.floor(q_max / shell_width + 1e-9))


def _check_max_vectors(max_vectors_per_shell):
    if max_vectors_per_shell is None:
        return None
    if int(max_vectors_per_shell) != max_vectors_per_shell or int(max_vectors_per_shell) < 1:
        raise ValueError("max_vectors_per_shell: must be None (every vector) or an integer >= 1, "
                         f"got {max_vectors_per_shell}")
    return int(max_vectors_per_shell)


def reciprocal_shells(box, q_max=15.0, shell_width=None, max_vectors_per_shell=None, seed=0):
    """Integer wave vectors n of the shells of |q| up to q_max, one of each +-n pair.

    Shell k (from 0) is centred on |q| = (k + 1) shell_width, q = 2 pi n / box.

    Parameters
    ----------
    box : float
        Edge of the cubic periodic box in r_L.
    q_max : float
        Largest wave number in 1/r_L.
    shell_width : float or None
        Width of a shell in 1/r_L; None: one reciprocal spacing 2 pi / box.
    max_vectors_per_shell : int or None
        None: every vector; else at most that many per shell, drawn uniformly without
        replacement (see the module docstring).
    seed : int
        Seed of that draw.

    Returns
    -------
    vectors : numpy.ndarray
        (K, 3) int64 integer vectors n.
    shells : numpy.ndarray
        (K,) int64 shell index of each vector.
    """
    unit, width, n_shells = _shell_grid(box, q_max, shell_width)
    m_max = _check_max_vectors(max_vectors_per_shell)
    rng = np.random.default_rng(seed)
    all_vectors, all_shells = [], []
    for k in range(n_shells):
        lo, hi = (k + 0.5) * width, (k + 1.5) * width
        r = int(math.ceil(hi))
        if m_max is None or 2.0 * math.pi * hi * hi * width <= 4 * m_max:  # whole shell (small, or all asked)
            axis = np.arange(-r, r + 1)
            grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
            norm = np.sqrt((grid**2).sum(axis=1))
            cand = grid[(norm >= lo) & (norm < hi) & _half_space(grid)]
            if m_max is not None and len(cand) > m_max:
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


@numba.njit(cache=True, nogil=True)
def _fill_xy(table_x, table_y, nx, m, out):
    """out[i, 4 ny + 2 t + c] = (cos, sin)_t(2 pi ny y_i / box) * (cos, sin)_c(2 pi nx x_i / box), ny = 0..m.

    table_x, table_y : (N, n_max + 1, 2) cos/sin tables; out : (N, 4 (m + 1)) float64.
    """
    for i in range(table_x.shape[0]):
        cx = table_x[i, nx, 0]
        sx = table_x[i, nx, 1]
        for ny in range(m + 1):
            cy = table_y[i, ny, 0]
            sy = table_y[i, ny, 1]
            out[i, 4 * ny] = cy * cx
            out[i, 4 * ny + 1] = cy * sx
            out[i, 4 * ny + 2] = sy * cx
            out[i, 4 * ny + 3] = sy * sx


@numba.njit(cache=True, nogil=True)
def _shell_sums_plane(g_large, g_small, nx, m, width, n_shells, n_total, sums, counts):
    """Add S_LL, S_SS, S_LS, S and |n| of every half-space vector (nx, ny, nz) into its shell.

    |ny|, |nz| <= m; sums (n_shells, 5) float64, counts (n_shells,) int64.

    g_large, g_small : (4 (m + 1), 2 (m + 1)) float64, row 4 ny + 2 t + c, column 2 nz + u,
    the sum over a species' particles of trig_t(y) trig_c(x) trig_u(z) (trig_0 = cos,
    trig_1 = sin) at (nx, ny, nz >= 0).
    """
    hi_max = (n_shells + 0.5) * width
    for ny in range(m + 1):
        for nz in range(m + 1):
            norm_sq = nx * nx + ny * ny + nz * nz
            if norm_sq == 0:
                continue
            norm = math.sqrt(norm_sq)
            if norm < 0.5 * width or norm >= hi_max:
                continue
            k = int(norm / width - 0.5)
            if k > 0 and norm < (k + 0.5) * width:
                k -= 1
            elif norm >= (k + 1.5) * width:
                k += 1
            if k < 0 or k >= n_shells:
                continue
            r0 = 4 * ny
            c0 = 2 * nz
            for sy in (1, -1):
                if sy == -1 and ny == 0:
                    continue
                for sz in (1, -1):
                    if sz == -1 and nz == 0:
                        continue
                    if nx == 0 and (sy * ny < 0 or (ny == 0 and sz * nz < 0)):
                        continue  # the other half space
                    re_l = (g_large[r0, c0] - sz * g_large[r0 + 1, c0 + 1] - sy * g_large[r0 + 3, c0]
                            - sy * sz * g_large[r0 + 2, c0 + 1])
                    im_l = (g_large[r0 + 1, c0] + sz * g_large[r0, c0 + 1] + sy * g_large[r0 + 2, c0]
                            - sy * sz * g_large[r0 + 3, c0 + 1])
                    re_s = (g_small[r0, c0] - sz * g_small[r0 + 1, c0 + 1] - sy * g_small[r0 + 3, c0]
                            - sy * sz * g_small[r0 + 2, c0 + 1])
                    im_s = (g_small[r0 + 1, c0] + sz * g_small[r0, c0 + 1] + sy * g_small[r0 + 2, c0]
                            - sy * sz * g_small[r0 + 3, c0 + 1])
                    s_ll = (re_l * re_l + im_l * im_l) / n_total
                    s_ss = (re_s * re_s + im_s * im_s) / n_total
                    s_ls = (re_l * re_s + im_l * im_s) / n_total
                    sums[k, 0] += s_ll
                    sums[k, 1] += s_ss
                    sums[k, 2] += s_ls
                    sums[k, 3] += s_ll + s_ss + 2.0 * s_ls
                    sums[k, 4] += norm
                    counts[k] += 1


@numba.njit(cache=True, nogil=True)
def _trig_table_kernel(theta, out):
    """Fill out[i, n] = (cos, sin)(n theta_i), n = 0 .. out.shape[1] - 1.

    Angle addition from n - 1, restarted from a direct cos/sin every 16 orders (round-off
    below 1e-14).
    """
    for i in range(theta.shape[0]):
        c1 = math.cos(theta[i])
        s1 = math.sin(theta[i])
        c = 1.0
        sn = 0.0
        for n in range(out.shape[1]):
            if n % 16 == 0:
                c = math.cos(n * theta[i])
                sn = math.sin(n * theta[i])
            else:
                c, sn = c * c1 - sn * s1, sn * c1 + c * s1
            out[i, n, 0] = c
            out[i, n, 1] = sn


def _trig_tables(theta, n_max):
    """(N, n_max + 1, 2) cos, sin of n theta_i, n = 0..n_max."""
    out = np.empty((theta.shape[0], n_max + 1, 2))
    _trig_table_kernel(np.ascontiguousarray(theta, dtype=np.float64), out)
    return out


def _exact_shell_sums(pos, box, species, width, n_shells):
    """Shell sums (n_shells, 5) and counts (n_shells,) over every half-space vector (module docstring)."""
    n = pos.shape[0]
    sums = np.zeros((n_shells, 5))
    counts = np.zeros(n_shells, np.int64)
    if n == 0 or n_shells == 0:
        return sums, counts
    hi_max = (n_shells + 0.5) * width
    n_max = int(math.ceil(hi_max))
    order = np.argsort(species, kind="stable")  # large first, then small
    n_large = int(np.count_nonzero(species == LARGE))
    theta = (2.0 * math.pi / box) * wrap_positions(pos[order], box)
    table_x = _trig_tables(theta[:, 0], n_max)
    table_y = _trig_tables(theta[:, 1], n_max)
    table_z = _trig_tables(theta[:, 2], n_max).reshape(n, 2 * (n_max + 1))  # column 2 nz + u
    xy = np.empty(n * 4 * (n_max + 1))
    g_large = np.empty(4 * (n_max + 1) * 2 * (n_max + 1))
    g_small = np.empty_like(g_large)
    for nx in range(n_max + 1):
        rest = hi_max * hi_max - nx * nx
        if rest <= 0.0:
            break
        m = min(n_max, int(math.floor(math.sqrt(rest))))
        rows, cols = 4 * (m + 1), 2 * (m + 1)
        lhs = xy[: n * rows].reshape(n, rows)
        _fill_xy(table_x, table_y, nx, m, lhs)
        rhs = table_z[:, :cols]
        gl = g_large[: rows * cols].reshape(rows, cols)
        gs = g_small[: rows * cols].reshape(rows, cols)
        np.matmul(lhs[:n_large].T, rhs[:n_large], out=gl)
        np.matmul(lhs[n_large:].T, rhs[n_large:], out=gs)
        _shell_sums_plane(gl, gs, nx, m, width, n_shells, n, sums, counts)
    return sums, counts


def structure_factors(pos, box, species, q_max=15.0, shell_width=None, max_vectors_per_shell=None,
                      seed=0) -> StructureFactors:
    """Shell-averaged partial and total structure factors (paper eq. 2) up to q_max.

    Default (max_vectors_per_shell None): the exact mean over every wave vector of each
    shell. max_vectors_per_shell = M: a random subsample of at most M vectors per shell,
    relative error about sqrt((1 - M / V) / M) per shell of V vectors in a disordered
    packing (7 % at M = 192); see the module docstring. Shells without vectors are left out.

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    box : float
        Edge of the cubic periodic box in r_L.
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    q_max : float
        Largest wave number in 1/r_L.
    shell_width : float or None
        Width of a shell of |q| in 1/r_L; None: one reciprocal spacing 2 pi / box.
    max_vectors_per_shell : int or None
        None: every vector (exact); M: at most M vectors per shell, sampled.
    seed : int
        Seed of the subsample (used only with max_vectors_per_shell).

    Returns
    -------
    StructureFactors
        q, s_ll, s_ss, s_ls, s and n_vectors per shell.

    Raises
    ------
    ValueError
        For arrays of the wrong shape, non-finite positions or invalid shell settings.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos: expected shape (N, 3), got {pos.shape}")
    species = validate_species(species, pos.shape[0])
    if not np.all(np.isfinite(pos)):
        raise ValueError("pos: must be finite")
    unit, width, n_shells = _shell_grid(box, q_max, shell_width)
    m_max = _check_max_vectors(max_vectors_per_shell)
    box = float(box)
    if m_max is None:
        sums, counts = _exact_shell_sums(pos, box, species, width, n_shells)
        sums[:, 4] *= unit
    else:
        vectors, shells = reciprocal_shells(box, q_max, shell_width, m_max, seed)
        values = structure_factor_vectors(pos, box, species, vectors)
        q_abs = unit * np.sqrt((vectors.astype(np.float64) ** 2).sum(axis=1))
        columns = np.column_stack([values[:, 0], values[:, 1], values[:, 2], values[:, 3], q_abs])
        counts = np.bincount(shells, minlength=n_shells).astype(np.int64)
        sums = np.stack([np.bincount(shells, weights=c, minlength=n_shells) for c in columns.T], axis=1)
    used = counts > 0
    mean = sums[used] / counts[used, None]
    return StructureFactors(q=mean[:, 4], s_ll=mean[:, 0], s_ss=mean[:, 1], s_ls=mean[:, 2], s=mean[:, 3],
                            n_vectors=counts[used])


__all__ = ["StructureFactors", "structure_factor_vectors", "reciprocal_shells", "structure_factors"]
