"""The schedule of one run: its phi grid and the steps of every phase (docs/design.md "Protocol").

One `Schedule` is computed from a `RunParams`; the protocols run it, the cost model
(granjam.cost) prices it, and the sweep store (sweeps.store) lays out its phi coordinate
with the same `phi_grid` formula, so the three cannot disagree on a run's samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import RunParams

#: steps of one compression or relaxation chunk (a checkpoint boundary)
CHUNK_STEPS = 2000

#: decimals of every phi grid value: k * phi_step rounded, so that grids built from
#: different (k_first, k_last) agree value for value
PHI_DECIMALS = 10

#: slack of the grid snapping: phi_0 = 0.6 with phi_step 0.002 is grid point 300, not 301
_SNAP = 1e-9


def phi_grid(k_first: int, k_last: int, phi_step: float) -> np.ndarray:
    """The grid phi = k * phi_step for k in [k_first, k_last].

    Parameters
    ----------
    k_first, k_last : int
        First and last grid index (inclusive).
    phi_step : float
        Grid spacing in packing fraction.

    Returns
    -------
    numpy.ndarray, shape (k_last - k_first + 1,), float64
        Packing fractions, rounded to `PHI_DECIMALS` decimals.
    """
    return np.round(np.arange(k_first, k_last + 1) * phi_step, PHI_DECIMALS)


def grid_indices(phi_0: float, phi_max: float, phi_step: float) -> tuple[int, int]:
    """(k_first, k_last): the grid points inside [phi_0, phi_max], both ends snapped inward."""
    return math.ceil(phi_0 / phi_step - _SNAP), math.floor(phi_max / phi_step + _SNAP)


def covering_indices(phi_0: float, phi_max: float, phi_step: float) -> tuple[int, int]:
    """(k_lo, k_hi): the smallest grid range holding [phi_0, phi_max], both ends snapped outward.

    A store's phi coordinate covers every run's own grid (`grid_indices`) with it.
    """
    return math.floor(phi_0 / phi_step + _SNAP), math.ceil(phi_max / phi_step - _SNAP)


def steps_per_sample(phi_step: float, rate: float, dt: float) -> int:
    """Time steps between two grid points at `rate` (packing fraction per unit time), at least 1."""
    return max(1, int(round(phi_step / (rate * dt))))


@dataclass(frozen=True)
class Schedule:
    """The phi grid and the step counts of one run.

    Attributes
    ----------
    phi_step : float
        Grid spacing.
    k_first, k_last : int
        First and last grid index: the run samples phi = k * phi_step, k_first <= k <= k_last.
    compress_steps : int
        Time steps of the compression from phi_ini to the first grid point.
    relax_chunks_max : int
        Most relaxation chunks of `CHUNK_STEPS` steps (relax_max_time reached; the dynamic
        protocol stops earlier once the kinetic energy per particle is below relax_ke).
    load_steps : int
        Time steps per grid interval while loading at rate_load (dynamic loading).
    unload_steps : int
        Time steps per grid interval while unloading at rate_unload, a multiple of refine.
    fast_steps : int
        Time steps per grid interval away from transitions (rate_unload x adaptive_speedup),
        a multiple of refine.
    chunk_steps : int
        `CHUNK_STEPS`.
    """

    phi_step: float
    k_first: int
    k_last: int
    compress_steps: int
    relax_chunks_max: int
    load_steps: int
    unload_steps: int
    fast_steps: int
    chunk_steps: int = CHUNK_STEPS

    @classmethod
    def of(cls, params: RunParams) -> Schedule:
        """The schedule of `params` (both protocols: the quasi-static ones use the grid,
        compress_steps and, for quasistatic_unload, load_steps)."""
        k_first, k_last = grid_indices(params.phi_0, params.phi_max, params.phi_step)
        first_phi = float(phi_grid(k_first, k_first, params.phi_step)[0])
        compress = max(1, int(round((first_phi - params.phi_ini) / (params.rate_compress * params.dt))))
        refine = params.refine
        unload = refine * max(1, int(round(steps_per_sample(params.phi_step, params.rate_unload, params.dt) / refine)))
        fast = refine * max(1, int(round(unload / params.adaptive_speedup / refine)))
        return cls(
            phi_step=params.phi_step,
            k_first=k_first,
            k_last=k_last,
            compress_steps=compress,
            relax_chunks_max=int(math.ceil(params.relax_max_time / (CHUNK_STEPS * params.dt))),
            load_steps=steps_per_sample(params.phi_step, params.rate_load, params.dt),
            unload_steps=unload,
            fast_steps=fast,
        )

    @property
    def phi(self) -> np.ndarray:
        """The run's grid, shape (intervals + 1,)."""
        return phi_grid(self.k_first, self.k_last, self.phi_step)

    @property
    def intervals(self) -> int:
        """Grid intervals of one branch (k_last - k_first)."""
        return self.k_last - self.k_first
