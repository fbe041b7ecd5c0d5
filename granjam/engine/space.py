"""Periodic cubic box: the minimum-image displacement used inside the kernels."""

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def nearest_image(d, box, half_box):
    """Minimum image of one displacement component d, valid for |d| < 1.5 box.

    Kernels keep positions wrapped into [0, box) at every list build and particles move
    less than a skin between builds, so one conditional shift suffices; it is cheaper
    than box * rint(d / box) in the inner loops.
    """
    if d > half_box:
        return d - box
    if d < -half_box:
        return d + box
    return d


@nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def pair_displacement(pos, i, j, box, inv_box):
    """Minimum-image r_i - r_j of rows i, j of pos (N, 3) in a cubic box of edge `box`."""
    dx = pos[i, 0] - pos[j, 0]
    dy = pos[i, 1] - pos[j, 1]
    dz = pos[i, 2] - pos[j, 2]
    dx -= box * np.rint(dx * inv_box)
    dy -= box * np.rint(dy * inv_box)
    dz -= box * np.rint(dz * inv_box)
    return dx, dy, dz
