"""Verlet neighbour lists built through species-aware (two-level) cell grids.

At extreme size ratio (delta = 0.15) a single grid sized for the large particles holds
hundreds of small ones per cell. Each species therefore gets its own grid, with cells
just wider than that species' own cut-off (2 r + skin):

- same-species pairs: each particle scans the 27 cells around it in its own grid;
- large-small pairs: each large particle scans the cells of the *small* grid that lie
  within r_L + r_S + skin of it (a culled cube of cells), so no large cell ever has to
  hold small particles.

The list is a half list in CSR form (`start[i]:start[i+1]` indexes `neighbors`), every
pair once, holding all pairs closer than r_i + r_j + skin. Before each build, particles
are wrapped into the box and re-ordered along a fine cell grid so that neighbours sit
near each other in memory.

All kernels are `njit(nogil)` and never raise: they report overflow of the fixed-size
output through their return value, and the Python caller reallocates.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

#: return codes of the list builder
LIST_OK = 0
LIST_OVERFLOW = 1


@nb.njit(cache=True, nogil=True)
def _cells_per_side(box, min_width, cap):
    n = int(math.floor(box / min_width))
    if n < 3:
        # fewer than 3 cells per side would visit a cell twice through the periodic
        # stencil; one cell holding everything is correct (all pairs are examined)
        return 1
    return min(n, cap)


@nb.njit(cache=True, nogil=True)
def _bin_species(pos, species, which, box, n_side, cell_start, cell_items, cell_of):
    """Counting sort of the particles of one species into an n_side^3 grid.

    Fills cell_start (n_side^3 + 1) and cell_items (particle indices, grouped by cell).
    cell_of (N,) receives each particle's cell (or -1 for other species).
    """
    n_cells = n_side * n_side * n_side
    for c in range(n_cells + 1):
        cell_start[c] = 0
    scale = n_side / box
    n = pos.shape[0]
    for i in range(n):
        if species[i] != which:
            cell_of[i] = -1
            continue
        cx = min(int(pos[i, 0] * scale), n_side - 1)
        cy = min(int(pos[i, 1] * scale), n_side - 1)
        cz = min(int(pos[i, 2] * scale), n_side - 1)
        c = (cx * n_side + cy) * n_side + cz
        cell_of[i] = c
        cell_start[c + 1] += 1
    for c in range(n_cells):
        cell_start[c + 1] += cell_start[c]
    # second pass places items; cell_start[c] is used as a moving cursor then restored
    for i in range(n):
        c = cell_of[i]
        if c >= 0:
            cell_items[cell_start[c]] = i
            cell_start[c] += 1
    for c in range(n_cells, 0, -1):
        cell_start[c] = cell_start[c - 1]
    cell_start[0] = 0


@nb.njit(cache=True, nogil=True)
def wrap_and_sort(pos, box, sort_width, keys, order, counts):
    """Wrap pos into [0, box) and return a permutation sorting particles by fine cell.

    pos : (N, 3) float64, modified in place (wrapped)
    keys, order : (N,) int64 work / output; order[k] = old index of new particle k
    counts : (>= n_side^3 + 1,) int64 work array; n_side = floor(box / sort_width)
    """
    n = pos.shape[0]
    n_side = max(1, int(math.floor(box / sort_width)))
    while n_side * n_side * n_side + 1 > counts.shape[0]:
        n_side -= 1
    scale = n_side / box
    for i in range(n):
        for d in range(3):
            x = pos[i, d] - box * math.floor(pos[i, d] / box)
            if x >= box:  # floor rounding at the top edge
                x = 0.0
            pos[i, d] = x
    n_cells = n_side * n_side * n_side
    for c in range(n_cells + 1):
        counts[c] = 0
    for i in range(n):
        cx = min(int(pos[i, 0] * scale), n_side - 1)
        cy = min(int(pos[i, 1] * scale), n_side - 1)
        cz = min(int(pos[i, 2] * scale), n_side - 1)
        keys[i] = (cx * n_side + cy) * n_side + cz
        counts[keys[i] + 1] += 1
    for c in range(n_cells):
        counts[c + 1] += counts[c]
    for i in range(n):
        order[counts[keys[i]]] = i
        counts[keys[i]] += 1


@nb.njit(cache=True, nogil=True)
def _scan(i, pos, radius, box, inv_box, n_side, cell_start, cell_items, reach, skin, only_above,
          neighbors, count):
    """Append to `neighbors` every j of one grid within r_i + r_j + skin of particle i.

    Cells are visited over the cube of half-width ceil(reach / cell) around i's cell,
    skipping cells whose nearest point is farther than reach; with only_above, j > i.
    Returns the new count, or -1 when `neighbors` is full.
    """
    capacity = neighbors.shape[0]
    xi = pos[i, 0]
    yi = pos[i, 1]
    zi = pos[i, 2]
    ri = radius[i]
    width = box / n_side
    half = int(math.ceil(reach / width))
    if 2 * half + 1 > n_side:
        lo = 0
        hi = n_side - 1
        full = True
    else:
        lo = -half
        hi = half
        full = False
    cx = min(int(xi * n_side * inv_box), n_side - 1)
    cy = min(int(yi * n_side * inv_box), n_side - 1)
    cz = min(int(zi * n_side * inv_box), n_side - 1)
    reach_cells_sq = (reach / width) ** 2
    for a in range(lo, hi + 1):
        if full:
            gx = a
            da = 0
        else:
            gx = (cx + a) % n_side
            da = max(abs(a) - 1, 0)
        for b in range(lo, hi + 1):
            if full:
                gy = b
                db = 0
            else:
                gy = (cy + b) % n_side
                db = max(abs(b) - 1, 0)
            for c in range(lo, hi + 1):
                if full:
                    gz = c
                    dc = 0
                else:
                    gz = (cz + c) % n_side
                    dc = max(abs(c) - 1, 0)
                if da * da + db * db + dc * dc > reach_cells_sq:
                    continue
                cell = (gx * n_side + gy) * n_side + gz
                for k in range(cell_start[cell], cell_start[cell + 1]):
                    j = cell_items[k]
                    if only_above and j <= i:
                        continue
                    dx = xi - pos[j, 0]
                    dy = yi - pos[j, 1]
                    dz = zi - pos[j, 2]
                    dx -= box * np.rint(dx * inv_box)
                    dy -= box * np.rint(dy * inv_box)
                    dz -= box * np.rint(dz * inv_box)
                    cut = ri + radius[j] + skin
                    if dx * dx + dy * dy + dz * dz < cut * cut:
                        if count >= capacity:
                            return -1
                        neighbors[count] = j
                        count += 1
    return count


@nb.njit(cache=True, nogil=True)
def build_list(pos, radius, species, box, skin, r_large, r_small,
               start, neighbors, cell_start_l, cell_items_l, cell_start_s, cell_items_s, cell_of):
    """Build the half Verlet list of all pairs with |r_ij| < r_i + r_j + skin.

    pos : (N, 3) float64 in [0, box); radius (N,); species (N,) int8 (0 large, 1 small)
    start : (N + 1,) int64 output; neighbors : (capacity,) int64 output
    cell_* : work arrays; cell_start_* must hold cap^3 + 1 entries for the cap used below.
    Returns (status, pair count).
    """
    n = pos.shape[0]
    inv_box = 1.0 / box
    cap_l = int(round((cell_start_l.shape[0] - 1) ** (1.0 / 3.0)))
    cap_s = int(round((cell_start_s.shape[0] - 1) ** (1.0 / 3.0)))
    side_l = _cells_per_side(box, 2.0 * r_large + skin, cap_l)
    side_s = _cells_per_side(box, 2.0 * r_small + skin, cap_s)
    _bin_species(pos, species, 0, box, side_l, cell_start_l, cell_items_l, cell_of)
    _bin_species(pos, species, 1, box, side_s, cell_start_s, cell_items_s, cell_of)
    count = 0
    reach_ll = 2.0 * r_large + skin
    reach_ss = 2.0 * r_small + skin
    reach_ls = r_large + r_small + skin
    for i in range(n):
        start[i] = count
        if species[i] == 0:
            count = _scan(i, pos, radius, box, inv_box, side_l, cell_start_l, cell_items_l,
                          reach_ll, skin, True, neighbors, count)
            if count < 0:
                return LIST_OVERFLOW, 0
            count = _scan(i, pos, radius, box, inv_box, side_s, cell_start_s, cell_items_s,
                          reach_ls, skin, False, neighbors, count)
        else:
            count = _scan(i, pos, radius, box, inv_box, side_s, cell_start_s, cell_items_s,
                          reach_ss, skin, True, neighbors, count)
        if count < 0:
            return LIST_OVERFLOW, 0
    start[n] = count
    return LIST_OK, count


def grid_capacity(box_max: float, r_large: float, r_small: float, skin: float) -> tuple[int, int]:
    """Cells per side to allocate for the large and small grids up to box edge box_max."""
    side_l = max(1, int(math.floor(box_max / (2.0 * r_large + skin))))
    side_s = max(1, int(math.floor(box_max / (2.0 * r_small + skin))))
    # cap the small grid: beyond ~2M cells the bookkeeping costs more than it saves
    return min(side_l, 128), min(side_s, 128)
