"""What a protocol run returns and raises: RunResult, Configuration, the errors, the variable names.

Shared by every protocol (granjam.protocol.dynamic, granjam.protocol.quasistatic), the
checkpoint format (granjam.protocol.checkpoint) and the sweep store, which lays out its
arrays by SERIES_VARS and FINE_VARS.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..analysis.order import CONFIGS, ELLS
from ..params import RunParams

#: the phases of a run, in order (a checkpoint's "phase" indexes this)
PHASES = ("compress", "relax", "load", "unload")
#: the branches of the series, in order (its "branch" coordinate)
BRANCHES = ("load", "unload")
#: scalar observables sampled at every grid point of both branches
SUMMARY_VARS = ("pressure", "kinetic_energy", "z", "overlap_mean", "overlap_max", "contacts_LL", "contacts_SS",
                "contacts_LS", "n_L", "n_S", "n_L_nr", "n_S_nr", "rattlers")
#: the bond-orientational order parameters q~_l per contact class (paper eq. 3)
Q_VARS = tuple(f"q_{c}{ell}" for c in CONFIGS for ell in ELLS)
#: every variable of a run's series
SERIES_VARS = SUMMARY_VARS + Q_VARS
#: the unloading contact observables at every grid point and sub-sample (the run's `fine` series)
FINE_VARS = ("phi", "pressure", "z", "n_L", "n_S", "n_L_nr", "n_S_nr")


class SimulationError(RuntimeError):
    """The run became unstable; says in which phase, at which step and phi."""

    def __init__(self, phase: str, step: int, phi: float, reason: str):
        self.phase, self.step, self.phi, self.reason = phase, step, phi, reason
        super().__init__(f"{reason} in phase {phase!r} at step {step}, phi = {phi:.6f}")


class RunInterrupted(RuntimeError):
    """The caller asked the run to stop (run_protocol's `stop`). A checkpoint was written
    first (at a boundary, or inside a minimisation: `where` says which) when the run has a
    checkpoint callback; the run resumes from its last checkpoint."""

    def __init__(self, phase: str, step: int, phi: float, where: str = "at a boundary"):
        self.phase, self.step, self.phi, self.where = phase, step, phi, where
        super().__init__(f"stopped on request in phase {phase!r} at step {step}, phi = {phi:.6f}, {where}")


@dataclass(frozen=True)
class Configuration:
    """A kept packing; arrays in particle-id order, positions wrapped into [0, box).

    Attributes
    ----------
    label : str
        "phi_max", "coarse", "jump_L", "below_jump_L", "jump_S" or "below_jump_S".
    branch : str
        "load" or "unload".
    phi : float
        Packing fraction.
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    radius : numpy.ndarray
        (N,) float64 radii in r_L (1 large, delta small).
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    box : float
        Edge of the cubic periodic box in r_L.
    q6 : numpy.ndarray
        (N,) float64 per-particle q_6 over all contacts (paper eq. 3 before the average).
    """

    label: str  # "phi_max", "coarse", "jump_L", "below_jump_L", "jump_S", "below_jump_S"
    branch: str
    phi: float
    pos: np.ndarray  # (N, 3) float64
    radius: np.ndarray  # (N,) float64
    species: np.ndarray  # (N,) int8
    box: float
    q6: np.ndarray  # (N,) float64, per-particle q_6 over all contacts

    def relabelled(self, label: str) -> Configuration:
        """The same packing under another label."""
        return dataclasses.replace(self, label=label)


@dataclass(frozen=True)
class RunResult:
    """What one run of the protocol returns.

    Attributes
    ----------
    params : RunParams
        The run's resolved parameters.
    series : xarray.Dataset
        The scalar series (SERIES_VARS) over (branch, phi), phi on the grid k phi_step.
    configs : list of Configuration
        The kept configurations.
    stats : dict
        Cost and bookkeeping: steps, dt, wall_s, cpu_s (CPU seconds of the calling thread),
        particle_steps, rebuilds, code_version, ..., n_large, n_small and x_s_realised, the
        X_S of the rounded counts.
    fine : xarray.Dataset or None
        The unloading contact observables at every grid point and sub-sample, over dim
        "sample" in the order sampled (phi decreasing).
    """

    params: RunParams
    series: object
    configs: list
    stats: dict
    fine: object = None


def datasets(params: RunParams, grid: np.ndarray, series: dict, fine: dict, fine_resolution: float,
             stats: dict, version: str):
    """The (series, fine) xarray Datasets of a finished run.

    Parameters
    ----------
    params : RunParams
        The run's parameters (attributes of the series).
    grid : numpy.ndarray, shape (P,)
        The run's phi grid.
    series : dict
        {SERIES_VARS name: (2, P) float64 array}, branch 0 loading, 1 unloading.
    fine : dict
        {FINE_VARS name: list of float}, in the order sampled.
    fine_resolution : float
        The finest phi spacing of the fine series (its "resolution" attribute).
    stats : dict
        The run's stats (x_s_realised is copied into the series attributes).
    version : str
        granjam.provenance.code_version().

    Returns
    -------
    tuple of xarray.Dataset
        The series over (branch, phi) and the fine series over "sample".
    """
    import xarray as xr

    n_large, n_small = params.counts
    data = {v: (("branch", "phi"), series[v]) for v in SERIES_VARS}
    ds = xr.Dataset(data, coords={"branch": list(BRANCHES), "phi": grid})
    ds.attrs.update({k: v for k, v in params.to_dict().items()})
    ds.attrs.update({"dt": params.dt, "code_version": version, "n_large": n_large, "n_small": n_small,
                     "x_s_realised": stats["x_s_realised"]})
    fine_ds = xr.Dataset({v: ("sample", np.array(fine[v])) for v in FINE_VARS[1:]},
                         coords={"phi": ("sample", np.array(fine["phi"]))})
    fine_ds.attrs["resolution"] = fine_resolution
    return ds, fine_ds
