"""Periodic cubic box: the minimum-image displacement used inside the kernels."""

import numba as nb


@nb.njit(cache=True, nogil=True, inline="always")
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
