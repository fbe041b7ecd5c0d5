"""The store's grid: where a (delta, x_s, seed) value and a phi value sit on its coordinates.

Grid values are canonical (sweeps.spec.canonical_grid_value: rounded to GRID_DECIMALS), so
one rounding comparison finds a value on any coordinate the store wrote; the phi
coordinate is granjam.protocol.schedule's grid, the one every run samples.
"""

from __future__ import annotations

import numpy as np

from sweeps.spec import GRID_DECIMALS

# granjam.protocol.schedule is imported where it is used: importing the package
# granjam.protocol loads the engine and the analysis (scipy), which a reader of a store
# does not need (and whose imports add warning filters: importing the store leaves them alone)


def grid_index(values, value) -> int:
    """Index of the coordinate equal to `value` once both are canonical, or -1.

    Parameters
    ----------
    values : array_like, shape (n,)
        A store coordinate (delta, x_s or seed), canonical grid values.
    value : float
        The value to find.

    Returns
    -------
    int
        The first index i with round(values[i], GRID_DECIMALS) == round(value, GRID_DECIMALS), or -1.
    """
    rounded = np.round(np.asarray(values, dtype=np.float64), GRID_DECIMALS)
    hits = np.flatnonzero(rounded == round(float(value), GRID_DECIMALS))
    return int(hits[0]) if hits.size else -1


def cell_key(delta, x_s, seed) -> tuple:
    """(delta, x_s, seed) in canonical form: a key that equal grid points share."""
    return (round(float(delta), GRID_DECIMALS), round(float(x_s), GRID_DECIMALS), int(seed))


def phi_grid(k_lo: int, k_hi: int, phi_step: float) -> np.ndarray:
    """The store's phi coordinate: k * phi_step for k in [k_lo, k_hi] (granjam.protocol.schedule.phi_grid).

    Parameters
    ----------
    k_lo, k_hi : int
        First and last grid index (inclusive).
    phi_step : float
        Grid spacing in packing fraction.

    Returns
    -------
    numpy.ndarray, shape (k_hi - k_lo + 1,), float64
        Packing fractions, rounded to 10 decimals (granjam.protocol.schedule.PHI_DECIMALS).
    """
    from granjam.protocol.schedule import phi_grid as schedule_phi_grid

    return schedule_phi_grid(k_lo, k_hi, phi_step)


def spec_phi_range(points, phi_step: float) -> tuple[int, int]:
    """(k_lo, k_hi) such that every run's own grid k * phi_step lies in the store grid.

    Parameters
    ----------
    points : iterable of sweeps.spec.RunPoint
        The runs (their params.phi_0 and params.phi_max).
    phi_step : float
        Grid spacing.

    Returns
    -------
    tuple of int
        The union of the runs' covering ranges (granjam.protocol.schedule.covering_indices).
    """
    from granjam.protocol.schedule import covering_indices

    ranges = [covering_indices(p.params.phi_0, p.params.phi_max, phi_step) for p in points]
    return min(lo for lo, _ in ranges), max(hi for _, hi in ranges)
