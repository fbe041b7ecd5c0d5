"""Verlet neighbour lists built through species-aware (two-level) cell grids.

At extreme size ratio (delta = 0.15) a single grid sized for the large particles holds
hundreds of small ones per cell. Each species therefore gets its own grid, with cells
just wider than that species' own cut-off (2 r + skin):

- same-species pairs: each particle scans the 27 cells around it in its own grid;
- large-small pairs: at extreme size ratio each large particle scans the cells of the
  *small* grid that lie within r_L + r_S + skin of it (a culled cube of cells), so no
  large cell ever has to hold small particles; near delta = 1, where that cube is
  larger than 27 coarse cells' worth of work, each small particle scans the large grid
  instead (the builder picks the side with fewer candidates).

The list is a half list, every pair once, stored flat (pair k is (owner[k], neighbors[k])),
holding all pairs closer than r_i + r_j + skin, in two parts (docs/design.md "Verlet
list"): *direct* pairs from the front of the arrays, whose plain difference r_i - r_j is
the minimum image and stays so until the next build, and *image* pairs (those across the
box's faces, ~9 % of them at N = 6000) from the back, which need the periodic shift. The
force pass then skips the shift (three roundings, multiplies and subtractions) for
nine pairs in ten. Before each build, particles are wrapped into the box and re-ordered
along a fine cell grid so that neighbours sit near each other in memory.

Why a direct pair stays direct: at the build every component of its difference is below
L/2 - skin, and until the next build the list rule of `integrate.run_steps` keeps the
peculiar motion of any two particles below skin L / L_build, while the affine box change
scales the difference and L alike; so the difference stays below L / 2, where it is its
own minimum image.

All kernels are `njit(nogil, error_model="numpy")` and never raise (a zero division gives
inf/NaN, which the caller detects): they report overflow of the fixed-size
output through their return value, and the Python caller reallocates.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .space import nearest_image

#: return codes of the list builder
LIST_OK = 0
LIST_OVERFLOW = 1


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _cells_per_side(box, min_width, cap):
    n = int(math.floor(box / min_width))
    if n < 3:
        # fewer than 3 cells per side would visit a cell twice through the periodic
        # stencil; one cell holding everything is correct (all pairs are examined)
        return 1
    return min(n, cap)


@nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _cell_coordinate(x, scale, n_side):
    """Cell index of coordinate x, clamped so that no value can address outside the grid."""
    c = int(x * scale) if x == x else 0
    return min(max(c, 0), n_side - 1)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _bin_species(pos, species, which, box, n_side, cell_start, cell_items, cell_of):
    """Counting-sort the particles of one species into an n_side^3 grid.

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
        cx = _cell_coordinate(pos[i, 0], scale, n_side)
        cy = _cell_coordinate(pos[i, 1], scale, n_side)
        cz = _cell_coordinate(pos[i, 2], scale, n_side)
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


@nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _shifted(x, shift, box):
    """Return x + shift wrapped into [0, box), for x in [0, box): x itself, exactly, when shift is 0."""
    y = x + shift
    if y >= box:
        y -= box
    return y


@nb.njit(cache=True, nogil=True, error_model="numpy")
def wrap_and_sort(pos, box, sort_width, shift_x, shift_y, shift_z, keys, order, counts):
    """Wrap pos into [0, box) and return a permutation sorting particles by fine cell.

    pos : (N, 3) float64, modified in place (wrapped)
    shift_x, shift_y, shift_z : origin of the sort grid in r_L, each in [0, box): a particle
        at x falls in the cell of x + shift (wrapped). All 0 for the default order; another
        origin re-orders the arrays (and so every floating-point sum over particles) while
        keeping the sort's locality (RunParams.order_seed).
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
        cx = _cell_coordinate(_shifted(pos[i, 0], shift_x, box), scale, n_side)
        cy = _cell_coordinate(_shifted(pos[i, 1], shift_y, box), scale, n_side)
        cz = _cell_coordinate(_shifted(pos[i, 2], shift_z, box), scale, n_side)
        keys[i] = (cx * n_side + cy) * n_side + cz
        counts[keys[i] + 1] += 1
    for c in range(n_cells):
        counts[c + 1] += counts[c]
    for i in range(n):
        order[counts[keys[i]]] = i
        counts[keys[i]] += 1


@nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _wrap_cell(g, n_side):
    if g < 0:
        return g + n_side
    if g >= n_side:
        return g - n_side
    return g


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _stencil(box, n_side, reach, same_species):
    """Cell offsets (K, 3) to visit from a particle's cell, and whether each is the own cell.

    The cube of half-width ceil(reach / cell) is culled to the cells whose nearest point
    can lie within reach. For same-species scans only half of it is kept (offsets after
    (0, 0, 0) in lexicographic order; the own cell with j > i), so every pair of cells is
    met once. When the cube would wrap onto itself every cell is visited once instead
    (offsets are then absolute cell coordinates, flagged by the second return value).
    """
    width = box / n_side
    half = int(math.ceil(reach / width))
    if 2 * half + 1 > n_side:
        out = np.empty((n_side * n_side * n_side, 3), np.int64)
        k = 0
        for a in range(n_side):
            for b in range(n_side):
                for c in range(n_side):
                    out[k, 0] = a
                    out[k, 1] = b
                    out[k, 2] = c
                    k += 1
        return out, True
    reach_cells_sq = (reach / width) ** 2
    side = 2 * half + 1
    out = np.empty((side * side * side, 3), np.int64)
    k = 0
    for a in range(-half, half + 1):
        da = max(abs(a) - 1, 0)
        for b in range(-half, half + 1):
            db = max(abs(b) - 1, 0)
            for c in range(-half, half + 1):
                dc = max(abs(c) - 1, 0)
                if da * da + db * db + dc * dc > reach_cells_sq:
                    continue
                if same_species and (a < 0 or (a == 0 and (b < 0 or (b == 0 and c < 0)))):
                    continue
                out[k, 0] = a
                out[k, 1] = b
                out[k, 2] = c
                k += 1
    return out[:k], False


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _scan(i, pos, radius, box, n_side, cell_start, cell_items, stencil, absolute, only_above, skin,
          owner, neighbors, count, back):
    """List every j of one grid within r_i + r_j + skin of particle i.

    Direct pairs go to slot `count` onwards, image pairs to slot `back` downwards (module
    docstring). stencil : cell offsets from `_stencil`; with only_above, j > i is required
    in the own cell (or everywhere for an absolute stencil). Returns the new (count, back),
    or count = -1 when the arrays are full.
    """
    half_box = 0.5 * box
    direct_limit = half_box - skin
    xi = pos[i, 0]
    yi = pos[i, 1]
    zi = pos[i, 2]
    ri = radius[i]
    scale = n_side / box
    cx = _cell_coordinate(xi, scale, n_side)
    cy = _cell_coordinate(yi, scale, n_side)
    cz = _cell_coordinate(zi, scale, n_side)
    for s in range(stencil.shape[0]):
        if absolute:
            gx = stencil[s, 0]
            gy = stencil[s, 1]
            gz = stencil[s, 2]
            check_order = only_above
        else:
            gx = _wrap_cell(cx + stencil[s, 0], n_side)
            gy = _wrap_cell(cy + stencil[s, 1], n_side)
            gz = _wrap_cell(cz + stencil[s, 2], n_side)
            check_order = only_above and stencil[s, 0] == 0 and stencil[s, 1] == 0 and stencil[s, 2] == 0
        cell = (gx * n_side + gy) * n_side + gz
        for k in range(cell_start[cell], cell_start[cell + 1]):
            j = cell_items[k]
            if check_order and j <= i:
                continue
            raw_x = xi - pos[j, 0]
            raw_y = yi - pos[j, 1]
            raw_z = zi - pos[j, 2]
            dx = nearest_image(raw_x, box, half_box)
            dy = nearest_image(raw_y, box, half_box)
            dz = nearest_image(raw_z, box, half_box)
            cut = ri + radius[j] + skin
            if dx * dx + dy * dy + dz * dz < cut * cut:
                if count > back:
                    return -1, back
                if abs(raw_x) < direct_limit and abs(raw_y) < direct_limit and abs(raw_z) < direct_limit:
                    owner[count] = i
                    neighbors[count] = j
                    count += 1
                else:
                    owner[back] = i
                    neighbors[back] = j
                    back -= 1
    return count, back


@nb.njit(cache=True, nogil=True, error_model="numpy")
def build_list(pos, radius, species, box, skin, r_large, r_small,
               owner, neighbors, cell_start_l, cell_items_l, cell_start_s, cell_items_s, cell_of):
    """Build the half Verlet list of all pairs with |r_ij| < r_i + r_j + skin.

    pos : (N, 3) float64 in [0, box); radius (N,); species (N,) int8 (0 large, 1 small)
    owner, neighbors : (capacity,) int64 outputs, pair k = (owner[k], neighbors[k]): the
    direct pairs are k < n_direct, the image pairs k >= capacity - n_image (module docstring)
    cell_* : work arrays; cell_start_* must hold cap^3 + 1 entries for the cap used below.
    Returns (status, n_direct, n_image).
    """
    n = pos.shape[0]
    cap_l = int(round((cell_start_l.shape[0] - 1) ** (1.0 / 3.0)))
    cap_s = int(round((cell_start_s.shape[0] - 1) ** (1.0 / 3.0)))
    side_l = _cells_per_side(box, 2.0 * r_large + skin, cap_l)
    side_s = _cells_per_side(box, 2.0 * r_small + skin, cap_s)
    _bin_species(pos, species, 0, box, side_l, cell_start_l, cell_items_l, cell_of)
    _bin_species(pos, species, 1, box, side_s, cell_start_s, cell_items_s, cell_of)
    n_large = cell_start_l[side_l**3]
    n_small = cell_start_s[side_s**3]
    reach_ls = r_large + r_small + skin
    stencil_ll, abs_ll = _stencil(box, side_l, 2.0 * r_large + skin, True)
    stencil_ss, abs_ss = _stencil(box, side_s, 2.0 * r_small + skin, True)
    stencil_ls, abs_ls = _stencil(box, side_s, reach_ls, False)  # large centre, small grid
    stencil_sl, abs_sl = _stencil(box, side_l, reach_ls, False)  # small centre, large grid
    # large-small pairs are found from whichever side examines fewer candidates: at
    # extreme size ratio the few large particles scan the fine grid, near delta = 1 the
    # small particles scan the 27 coarse cells
    from_large = (n_large * stencil_ls.shape[0] * (n_small / side_s**3)
                  <= n_small * stencil_sl.shape[0] * (n_large / side_l**3))
    capacity = neighbors.shape[0]
    count = 0
    back = capacity - 1
    for i in range(n):
        if species[i] == 0:
            count, back = _scan(i, pos, radius, box, side_l, cell_start_l, cell_items_l, stencil_ll, abs_ll, True,
                                skin, owner, neighbors, count, back)
            if count >= 0 and n_small > 0 and from_large:
                count, back = _scan(i, pos, radius, box, side_s, cell_start_s, cell_items_s, stencil_ls, abs_ls,
                                    False, skin, owner, neighbors, count, back)
        else:
            count, back = _scan(i, pos, radius, box, side_s, cell_start_s, cell_items_s, stencil_ss, abs_ss, True,
                                skin, owner, neighbors, count, back)
            if count >= 0 and n_large > 0 and not from_large:
                count, back = _scan(i, pos, radius, box, side_l, cell_start_l, cell_items_l, stencil_sl, abs_sl,
                                    False, skin, owner, neighbors, count, back)
        if count < 0:
            return LIST_OVERFLOW, 0, 0
    return LIST_OK, count, capacity - 1 - back


def grid_capacity(box_max: float, r_large: float, r_small: float, skin: float) -> tuple[int, int]:
    """Cells per side to allocate for the large and small grids up to box edge box_max."""
    side_l = max(1, int(math.floor(box_max / (2.0 * r_large + skin))))
    side_s = max(1, int(math.floor(box_max / (2.0 * r_small + skin))))
    # cap the small grid: beyond ~2M cells the bookkeeping costs more than it saves
    return min(side_l, 128), min(side_s, 128)
