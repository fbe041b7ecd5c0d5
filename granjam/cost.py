"""Cost model of a protocol run: steps per phase times a measured cost per particle-step
(docs/design.md "Jamming diagram: bounds, cost model, refinement").

Pure arithmetic on RunParams, no simulation: `estimate_run(params)` gives the steps of
each phase exactly as `granjam.protocol` will take them (the relaxation's length is the
one estimated quantity), and the core-seconds, CPU time of the one thread a run takes:

    core_s = particle_steps * seconds_per_particle_step(delta) + samples * N * SAMPLE_S

with the per-particle-step CPU cost interpolated (linearly in delta) in a table measured on
this project's 2-core machine with both cores busy (CALIBRATION), and the per-sample
analysis cost (contacts, statistics, Q~l, kept configurations) per particle, both the
CPU time (not wall time: other jobs on the machine do not count) that
studies/calibration/cpu_cost_calibration.py measured (the package data file
granjam/data/cpu_cost.json). A sweep whose Numba cache is cold pays the
compilation once more (COMPILE_S, `compile_s`).

Phases are modelled per protocol (PHASE_MODELS): "dynamic" (compress, relax, load,
unload), "quasistatic" (compress; then 1 + 2 x grid intervals + bisection points
minimisations, each of a measured mean number of FIRE steps) and "quasistatic_unload"
(compress, the dynamic load, then 2 + grid intervals + bisection points minimisations). FIRE's steps depend on the
packing far more than a dynamic step does (30 000 per minimisation at delta = 0.15,
X_S = 0.15, 4 000 at delta = 0.73), so the quasi-static model counts them from a measured
table, QS_FIRE_STEPS, per (delta, X_S) at fire_force_tol 1e-6 (scaled to a run's own
tolerance by a measured ratio, fire_step_ratio), prices them at their own measured CPU cost per
particle-step (QS_CALIBRATION, QS_SAMPLE_S), and refuses (CostModelError) parameters far
from every measured row rather than guess.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import calibration as _calibration
from .params import RunParams
from .protocol.schedule import Schedule

#: the CPU-time costs measured by studies/calibration/cpu_cost_calibration.py, read from the
#: package data file granjam/data/cpu_cost.json (granjam.calibration); another machine has
#: other figures: rerun the calibration there
_CPU_COST = _calibration.values("cpu_cost")

#: CPU seconds per particle-step of the dynamic protocol by size ratio: (delta, s), the median
#: over two X_S of runs of the default sweep's settings (N = 500; CPU time of the run's
#: thread less its analysis, over particle-steps; both cores of the 2-core machine busy, N =
#: 2000 within 5 %); interpolated linearly in delta
CALIBRATION: tuple[tuple[float, float], ...] = tuple(tuple(row) for row in _CPU_COST["calibration"])

#: analysis at one grid sample (contacts, contact statistics, Q~l, energies, kept
#: configurations), CPU seconds per particle and sample (2 x (grid intervals + 1) samples a run)
SAMPLE_S: float = _CPU_COST["sample_s"]

#: CPU seconds per particle-step of the quasi-static protocols by size ratio: (delta, s), FIRE
#: steps with the dynamic compression (and loading) around them, analysis apart, N = 1000;
#: linear in delta
QS_CALIBRATION: tuple[tuple[float, float], ...] = tuple(tuple(row) for row in _CPU_COST["qs_calibration"])

#: analysis of a quasi-static run, CPU seconds per particle and sample (2 x (grid intervals + 1)
#: grid samples + the bisection points)
QS_SAMPLE_S: float = _CPU_COST["qs_sample_s"]

#: CPU seconds of compiling the kernels once with a cold cache (python -m sweeps.kernels, the
#: process included): those of the dynamic protocol, and those the quasi-static protocols add (FIRE)
COMPILE_S: dict[str, float] = dict(_CPU_COST["compile_s"])

#: relaxation time (dimensionless) assumed by the estimate, capped by relax_max_time:
#: the pre-scan's median (11 ... 1091 over its 52 runs, compression at 1e-2 to phi 0.55);
#: 65 at delta = 0.15, N = 3000 with the default compression (cost_breakdown.json)
RELAX_TIME = 300.0

#: share of unloading intervals run slowly with adaptive unloading (adaptive_speedup > 1);
#: measured 47 of 289 (0.16) at delta = 0.15, X_S = 0.1 (cost_breakdown.json)
NEAR_FRACTION = 0.2


class CostModelError(ValueError):
    """No cost model for these parameters (e.g. a protocol without a phase model).
    `uncalibrated` is (protocol, delta, x_s) when the reason is a missing row of
    QS_FIRE_STEPS, so that a spec's many such runs can be named on one line."""

    def __init__(self, message: str, uncalibrated: tuple | None = None):
        super().__init__(message)
        self.uncalibrated = uncalibrated


@dataclass(frozen=True)
class RunEstimate:
    """Estimated cost of one run: steps per phase, grid samples, particle-steps, core-seconds."""

    steps: dict
    samples: int
    particle_steps: int
    core_s: float

    @property
    def total_steps(self) -> int:
        return int(sum(self.steps.values()))


def grid_intervals(params: RunParams) -> tuple[float, int]:
    """(first grid point, grid intervals) of the run's phi grid (granjam.protocol.schedule.Schedule)."""
    schedule = Schedule.of(params)
    return float(schedule.phi[0]), schedule.intervals


def compress_steps(params: RunParams) -> int:
    """Steps of the compression from phi_ini to the first grid point (both protocols; Schedule.compress_steps)."""
    return Schedule.of(params).compress_steps


def dynamic_phase_steps(params: RunParams) -> dict:
    """{phase: steps} of the dynamic protocol: the run's Schedule, its relaxation estimated
    (RELAX_TIME) and its unloading at the mean rate of NEAR_FRACTION slow intervals."""
    s = Schedule.of(params)
    relax_chunks = max(1, math.ceil(min(RELAX_TIME, params.relax_max_time) / (s.chunk_steps * params.dt)))
    if params.adaptive_speedup > 1.0:
        unload_steps = s.intervals * (NEAR_FRACTION * s.unload_steps + (1.0 - NEAR_FRACTION) * s.fast_steps)
    else:
        unload_steps = s.intervals * s.unload_steps
    return {"compress": s.compress_steps, "relax": relax_chunks * s.chunk_steps, "load": s.intervals * s.load_steps,
            "unload": int(round(unload_steps))}


#: quasi-static runs measured: (protocol, delta, x_s, n, mean FIRE steps per minimisation,
#: mean bisection points per run, worker wall seconds per particle-step, runs), read from the
#: package data file granjam/data/qs_cost_table.json, which studies/calibration/qs_cost_table.py
#: writes from the calibration's runs (the issue 9 study's, the calibration specs
#: sweeps/specs/qs_cost_calibration*.toml, the diagram pieces at every delta of the
#: one-protocol diagram and the onset study's N = 6000 runs).
#: The estimate takes the counts (FIRE steps per minimisation, bisection points) and prices the
#: steps at their CPU cost (QS_CALIBRATION); the wall seconds per particle-step (the runs' wall
#: time over their particle-steps, analysis included, both cores of the 2-core machine busy) are
#: kept for the record.
_QS_TABLE = _calibration.values("qs_cost_table")
QS_FIRE_STEPS: tuple[tuple, ...] = tuple(tuple(row) for row in _QS_TABLE["table"])

#: beyond the N a point was measured at, FIRE steps per minimisation grow with N as
#: N ** QS_N_EXPONENT: the mean over the pairs of rows of QS_FIRE_STEPS at one
#: (protocol, delta, x_s) and two N ("n_exponent" of granjam/data/qs_cost_table.json;
#: the slowest relaxation modes of a larger packing are slower)
QS_N_EXPONENT: float = _QS_TABLE["n_exponent"]

#: how far (in delta, and in x_s beyond the measured ends) a quasi-static estimate may
#: reach from the rows of QS_FIRE_STEPS
QS_REACH_DELTA = 0.05
QS_REACH_X_S = 0.05

#: FIRE steps of a quasi-static run at a looser fire_force_tol over those at the tolerance
#: every row of QS_FIRE_STEPS was measured at (QS_REFERENCE_FORCE_TOL, 1e-6): rows
#: (force_tol, n, ratio, seeds), read from granjam/data/fire_tolerance.json, which
#: studies/calibration/fire_tolerance.py derives from the path-dependence study's ensembles
#: (one scene, delta 0.15 and X_S 0.2, at two N; `fire_step_ratio` applies it to every scene)
_TOL_TABLE = _calibration.values("fire_tolerance")
QS_REFERENCE_FORCE_TOL: float = _TOL_TABLE["reference_force_tol"]
QS_FORCE_TOL_RATIOS: tuple[tuple, ...] = tuple(tuple(row) for row in _TOL_TABLE["table"])


def points_text(points) -> str:
    """(delta, x_s) pairs as one group per delta: "delta 0.15 at x_s 0.05, 0.1; delta 1 at x_s 0"
    ("none" when empty; a pair given twice is named once)."""
    by_delta: dict[float, set] = {}
    for delta, x_s in points:
        by_delta.setdefault(delta, set()).add(x_s)
    return "; ".join(f"delta {d:g} at x_s {', '.join(f'{x:g}' for x in sorted(xs))}"
                     for d, xs in sorted(by_delta.items())) or "none"


def measured_points(protocol: str) -> str:
    """The (delta, x_s) points of QS_FIRE_STEPS for `protocol` (points_text)."""
    return points_text((r[1], r[2]) for r in QS_FIRE_STEPS if r[0] == protocol)


def _row_at_n(group, n: int) -> tuple[float, float]:
    """(FIRE steps per minimisation, bisection points) at N = n
    from the rows of one (protocol, delta, x_s), one row per measured N: between two
    measured N a power law through both (log-log interpolation, so each pair of N keeps its
    own exponent); beyond the measured N the nearest row, its FIRE steps scaled by
    (n / n_row) ** QS_N_EXPONENT."""
    group = sorted(group, key=lambda r: r[3])
    if n <= group[0][3] or n >= group[-1][3]:
        r = group[0] if n <= group[0][3] else group[-1]
        return r[4] * (n / r[3]) ** QS_N_EXPONENT, float(r[5])
    log_n = np.log([r[3] for r in group])
    return (float(np.exp(np.interp(np.log(n), log_n, np.log([r[4] for r in group])))),
            float(np.interp(np.log(n), log_n, [r[5] for r in group])))


def _quasistatic_row(params: RunParams) -> tuple[float, float]:
    """(FIRE steps per minimisation, bisection points) for params:
    the rows of its protocol and the nearest measured delta, at each measured x_s taken to
    params.n by `_row_at_n`, linear in x_s between them."""
    rows = [r for r in QS_FIRE_STEPS if r[0] == params.protocol and abs(r[1] - params.delta) <= QS_REACH_DELTA]
    if rows:
        nearest = min(abs(r[1] - params.delta) for r in rows)
        rows = sorted((r for r in rows if abs(r[1] - params.delta) == nearest), key=lambda r: r[2])
    if not rows or not rows[0][2] - QS_REACH_X_S <= params.x_s <= rows[-1][2] + QS_REACH_X_S:
        raise CostModelError(f"protocol: no {params.protocol} calibration near delta = {params.delta:g}, "
                             f"x_s = {params.x_s:g} (measured: {measured_points(params.protocol)}; "
                             "studies/calibration/qs_cost_table.py adds rows)",
                             uncalibrated=(params.protocol, params.delta, params.x_s))
    by_x_s: dict[float, list] = {}
    for r in rows:
        by_x_s.setdefault(r[2], []).append(r)
    x, columns = [], ([], [])
    for x_s, group in sorted(by_x_s.items()):
        x.append(x_s)
        for column, value in zip(columns, _row_at_n(group, params.n)):
            column.append(value)
    return tuple(float(np.interp(params.x_s, x, column)) for column in columns)


def fire_step_ratio(params: RunParams) -> float:
    """FIRE steps of a quasi-static run at params.fire_force_tol over those at QS_REFERENCE_FORCE_TOL.

    Parameters
    ----------
    params : RunParams
        A quasi-static run; its fire_force_tol and n are read.

    Returns
    -------
    float
        1 at the reference tolerance. Above it, a power law in the tolerance (log-log) through
        1 at the reference and the ratio of each measured tolerance (QS_FORCE_TOL_RATIOS),
        that ratio taken at params.n linearly in log N between the measured N (the nearest
        measured N beyond them).

    Raises
    ------
    CostModelError
        Naming fire_force_tol, below the reference or above the loosest measured tolerance.
    """
    tol, reference = params.fire_force_tol, QS_REFERENCE_FORCE_TOL
    if math.isclose(tol, reference, rel_tol=1e-9):
        return 1.0
    measured = sorted({row[0] for row in QS_FORCE_TOL_RATIOS})
    if not reference < tol <= measured[-1] * (1.0 + 1e-9):
        raise CostModelError(f"fire_force_tol: no FIRE-step calibration at {tol:g} (measured from {reference:g} to "
                             f"{measured[-1]:g}; studies/calibration/fire_tolerance.py adds rows)")
    log_ratio = [0.0]
    for t in measured:
        rows = sorted((row for row in QS_FORCE_TOL_RATIOS if row[0] == t), key=lambda row: row[1])
        log_ratio.append(float(np.interp(np.log(params.n), np.log([r[1] for r in rows]), np.log([r[2] for r in rows]))))
    return float(np.exp(np.interp(np.log(tol), np.log([reference, *measured]), log_ratio)))


def minimisations(params: RunParams, bisections: float = 0.0) -> float:
    """Minimisations of a quasi-static run: one at phi_0, one per grid point unloading and
    one per bisection point; "quasistatic" adds one per grid point loading,
    "quasistatic_unload" one at phi_max (its loading is dynamic)."""
    _, intervals = grid_intervals(params)
    loading = intervals if params.protocol == "quasistatic" else 1
    return 1 + loading + intervals + bisections


def quasistatic_phase_steps(params: RunParams) -> dict:
    """{phase: steps} of the quasi-static protocols: the compression (exact), the dynamic
    loading of "quasistatic_unload" (exact), then `minimisations` of the measured mean FIRE
    steps each (QS_FIRE_STEPS), scaled to the run's tolerance (`fire_step_ratio`)."""
    fire_per_minimisation, bisections = _quasistatic_row(params)
    steps = {"compress": compress_steps(params)}
    if params.protocol == "quasistatic_unload":
        _, intervals = grid_intervals(params)
        steps["load"] = intervals * Schedule.of(params).load_steps
    steps["minimise"] = int(round(minimisations(params, bisections) * fire_per_minimisation * fire_step_ratio(params)))
    return steps


#: protocol name -> function(params) -> {phase: steps}
PHASE_MODELS = {"dynamic": dynamic_phase_steps, "quasistatic": quasistatic_phase_steps,
                "quasistatic_unload": quasistatic_phase_steps}


def seconds_per_particle_step(delta: float, protocol: str = "dynamic") -> float:
    """Measured CPU seconds per particle-step at size ratio delta, linear in delta between the
    measured ones (CALIBRATION; QS_CALIBRATION for the quasi-static protocols)."""
    table = np.array(CALIBRATION if protocol == "dynamic" else QS_CALIBRATION)
    return float(np.interp(delta, table[:, 0], table[:, 1]))


def compile_s(protocols) -> float:
    """CPU seconds of compiling, with a cold cache, the kernels runs of these protocols use (COMPILE_S)."""
    protocols = set(protocols)
    if not protocols:
        return 0.0
    return COMPILE_S["dynamic"] + (COMPILE_S["quasistatic"] if protocols - {"dynamic"} else 0.0)


def estimate_run(params: RunParams) -> RunEstimate:
    """Estimated steps per phase and core-seconds of one protocol run of `params`."""
    protocol = getattr(params, "protocol", "dynamic")
    model = PHASE_MODELS.get(protocol)
    if model is None:
        raise CostModelError(f"protocol: no cost model for {protocol!r} (known: {', '.join(PHASE_MODELS)})")
    steps = model(params)
    _, intervals = grid_intervals(params)
    samples = 2 * (intervals + 1)
    particle_steps = int(sum(steps.values())) * params.n
    if protocol == "dynamic":
        core_s = particle_steps * seconds_per_particle_step(params.delta) + samples * params.n * SAMPLE_S
    else:  # a quasi-static run also analyses every bisection point
        samples += int(round(_quasistatic_row(params)[1]))
        core_s = particle_steps * seconds_per_particle_step(params.delta, protocol) + samples * params.n * QS_SAMPLE_S
    return RunEstimate(steps=steps, samples=samples, particle_steps=particle_steps, core_s=core_s)


#: the orders a sweep can submit its runs in (python -m sweeps.run --order)
RUN_ORDERS = ("longest", "cheapest", "grid")


def run_order(costs, order: str = "longest") -> list[int]:
    """Indices of runs with these estimated core-seconds in the order they are submitted:
    "longest" first (the shortest wall time on several workers), "cheapest" first (whole
    results earliest, for a study stopped and resumed), or "grid" (as given). A run without
    an estimate (None) counts as the most expensive: first for "longest", last for
    "cheapest". Ties keep the given order."""
    if order not in RUN_ORDERS:
        raise ValueError(f"order: must be one of {', '.join(RUN_ORDERS)}, got {order!r}")
    index = list(range(len(costs)))
    if order == "grid":
        return index
    key = [math.inf if c is None else float(c) for c in costs]
    return sorted(index, key=lambda i: -key[i] if order == "longest" else key[i])


def makespan_s(costs, workers: int, order: str = "longest", busy=()) -> float:
    """Wall time of running jobs of these core-seconds on `workers` single-core workers,
    submitted in `order` (run_order), each to the worker that frees up first (what a Dask
    scheduler does with one task per run).

    busy : seconds until each of the workers already busy is free (the runs under way);
    more than `workers` of them raise ValueError.
    """
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers}")
    busy = [float(b) for b in busy]
    if len(busy) > workers:
        raise ValueError(f"busy: {len(busy)} busy workers of {workers}")
    loads = busy + [0.0] * (workers - len(busy))
    for i in run_order(costs, order):
        k = loads.index(min(loads))
        loads[k] += costs[i]
    return max(loads) if loads else 0.0


__all__ = ["CALIBRATION", "SAMPLE_S", "QS_CALIBRATION", "QS_SAMPLE_S", "COMPILE_S", "RELAX_TIME", "NEAR_FRACTION",
           "QS_FIRE_STEPS", "QS_N_EXPONENT", "QS_REFERENCE_FORCE_TOL", "QS_FORCE_TOL_RATIOS", "fire_step_ratio",
           "QS_REACH_DELTA", "QS_REACH_X_S", "CostModelError", "RunEstimate",
           "measured_points", "points_text", "PHASE_MODELS", "grid_intervals", "compress_steps", "minimisations",
           "dynamic_phase_steps", "quasistatic_phase_steps", "seconds_per_particle_step", "compile_s", "estimate_run",
           "RUN_ORDERS", "run_order", "makespan_s"]
