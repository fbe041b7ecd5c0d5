"""The compression protocol of one (delta, x_s, seed) run (paper section 2, docs/design.md "Protocol").

random placement at phi_ini (overlaps, random velocities) -> isotropic compression to
phi_0 -> relaxation at fixed box until the kinetic energy has decayed -> loading to
phi_max -> unloading (10x slower by default) back to phi_0; or, quasi-statically, affine
steps and FIRE minimisations in place of the relaxation and the ramps.

Observables are sampled on the fixed grid phi = k * phi_step on both branches. Between
samples the engine runs whole ramps inside Numba; Python only samples, checks and
checkpoints.

Modules: `schedule` (the grid and the steps of every phase), `skeleton` (what every
protocol shares: placement, compression, sampling, boundaries), `dynamic` and
`quasistatic` (the protocols), `checkpoint` (the typed checkpoint and its dict layout),
`results` (RunResult, Configuration, the errors and the variable names).
"""

from __future__ import annotations

from ..params import RunParams
from .checkpoint import Checkpoint
from .dynamic import UNJAMMED_FRACTION, DynamicRun
from .quasistatic import STOP_CHECK_FIRE_STEPS, QuasistaticRun, QuasistaticUnloadRun
from .results import (
    BRANCHES,
    FINE_VARS,
    PHASES,
    Q_VARS,
    SERIES_VARS,
    SUMMARY_VARS,
    Configuration,
    RunInterrupted,
    RunResult,
    SimulationError,
)
from .schedule import CHUNK_STEPS, Schedule
from .skeleton import RUNAWAY_FACTOR, Run, engine_model

#: the run class of each protocol name (RunParams.protocol)
PROTOCOLS = {"dynamic": DynamicRun, "quasistatic": QuasistaticRun, "quasistatic_unload": QuasistaticUnloadRun}

#: the shared skeleton, under the name studies patch its analysis methods by
_Run = Run


def run_protocol(params: RunParams, progress=None, checkpoint=None, checkpoint_interval_s: float = 300.0,
                 resume: dict | Checkpoint | None = None, stop=None) -> RunResult:
    """Run the full protocol for `params` and return its series and kept configurations.

    The protocol (paper section 2; docs/design.md "Protocol" and "Quasi-static protocol"):
    random placement at phi_ini, compression to phi_0, then loading to phi_max and unloading
    back to phi_0, with the observables sampled on the grid phi = k phi_step. A run resumed
    from one of its checkpoints (`resume`) returns bit for bit what the uninterrupted run
    returns (stats aside).

    Parameters
    ----------
    params : RunParams
        The run's parameters; params.protocol picks the protocol (PROTOCOLS).
    progress : callable or None
        progress(phase, phi, fraction), called at every boundary and, in quasi-static runs,
        every STOP_CHECK_FIRE_STEPS FIRE steps of a minimisation.
    checkpoint : callable or None
        checkpoint(state), called with a dict of numpy arrays (Checkpoint.to_dict) at a
        boundary once checkpoint_interval_s of wall time has passed since the last one
        (quasi-static runs: also inside a minimisation, every STOP_CHECK_FIRE_STEPS FIRE steps).
    checkpoint_interval_s : float
        Least wall-clock seconds between two checkpoints, >= 0.
    resume : dict, Checkpoint or None
        A state that checkpoint was given (or a Checkpoint), to continue from.
    stop : callable or None
        stop(), asked at every boundary and every STOP_CHECK_FIRE_STEPS steps of a
        minimisation; True makes the run write a checkpoint (when checkpoint is given) and
        raise RunInterrupted.

    Returns
    -------
    RunResult
        The series, the kept configurations, the cost and the fine series.

    Raises
    ------
    SimulationError
        When the run becomes unstable (non-finite values, runaway kinetic energy, an
        overlap beyond overlap_limit) or a minimisation exceeds fire_max_steps; it names
        the phase, the step and phi.
    RunInterrupted
        When stop() returned True.
    ValueError
        "resume: ..." when `resume` is a checkpoint of another run.
    """
    if not isinstance(params, RunParams):
        raise TypeError(f"params: expected RunParams, got {type(params).__name__}")
    if checkpoint_interval_s < 0:
        raise ValueError(f"checkpoint_interval_s: must be >= 0, got {checkpoint_interval_s}")
    job = PROTOCOLS[params.protocol](params, progress, checkpoint, checkpoint_interval_s, stop)
    if resume is None:
        job.start()
    else:
        job.restore(resume if isinstance(resume, Checkpoint) else Checkpoint.from_dict(resume))
    job.run_all()
    return job.result()


__all__ = ["run_protocol", "RunResult", "Configuration", "SimulationError", "RunInterrupted", "Checkpoint",
           "Schedule", "engine_model", "PHASES", "BRANCHES", "SUMMARY_VARS", "Q_VARS", "SERIES_VARS", "FINE_VARS",
           "CHUNK_STEPS", "STOP_CHECK_FIRE_STEPS", "RUNAWAY_FACTOR", "UNJAMMED_FRACTION", "PROTOCOLS", "Run",
           "DynamicRun", "QuasistaticRun", "QuasistaticUnloadRun"]
