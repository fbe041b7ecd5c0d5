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
benchmarks/cpu_cost_calibration.py measured (benchmarks/results/cpu_cost_calibration.json;
tests/test_cost.py checks the copies). A sweep whose Numba cache is cold pays the
compilation once more (COMPILE_S, `compile_s`).

Phases are modelled per protocol (PHASE_MODELS): "dynamic" (compress, relax, load,
unload), "quasistatic" (compress; then 1 + 2 x grid intervals + bisection points
minimisations, each of a measured mean number of FIRE steps) and "quasistatic_unload"
(compress, the dynamic load, then 2 + grid intervals + bisection points minimisations). FIRE's steps depend on the
packing far more than a dynamic step does (30 000 per minimisation at delta = 0.15,
X_S = 0.15, 4 000 at delta = 0.73), so the quasi-static model counts them from a measured
table, QS_FIRE_STEPS, per (delta, X_S), prices them at their own measured CPU cost per
particle-step (QS_CALIBRATION, QS_SAMPLE_S), and refuses (CostModelError) parameters far
from every measured row rather than guess.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import RunParams

#: steps of one compression or relaxation chunk (granjam.protocol.CHUNK_STEPS)
CHUNK_STEPS = 2000

#: CPU seconds per particle-step of the dynamic protocol by size ratio: (delta, s), the median
#: over two X_S of runs of the default sweep's settings (N = 500; CPU time of the run's
#: thread less its analysis, over particle-steps; both cores of the 2-core machine busy, N =
#: 2000 within 5 %): "calibration" of benchmarks/results/cpu_cost_calibration.json;
#: interpolated linearly in delta. Another machine has other figures: rerun the benchmark there
CALIBRATION: tuple[tuple[float, float], ...] = (
    (0.15, 9.93e-08), (0.2, 1e-07), (0.25, 1.19e-07), (0.3, 1.27e-07), (0.41, 1.46e-07),
    (0.5, 1.61e-07), (0.73, 1.86e-07), (1.0, 1.54e-07),
)

#: analysis at one grid sample (contacts, contact statistics, Q~l, energies, kept
#: configurations), CPU seconds per particle and sample (2 x (grid intervals + 1) samples a
#: run): "sample_s" of benchmarks/results/cpu_cost_calibration.json
SAMPLE_S = 5.14e-06

#: CPU seconds per particle-step of the quasi-static protocols by size ratio: (delta, s), FIRE
#: steps with the dynamic compression (and loading) around them, analysis apart, N = 1000:
#: "qs_calibration" of benchmarks/results/cpu_cost_calibration.json; linear in delta
QS_CALIBRATION: tuple[tuple[float, float], ...] = (
    (0.22, 1.27e-07), (0.3, 1.25e-07), (0.73, 1.54e-07), (1.0, 1.33e-07),
)

#: analysis of a quasi-static run, CPU seconds per particle and sample (2 x (grid intervals + 1)
#: grid samples + the bisection points): "qs_sample_s" of benchmarks/results/cpu_cost_calibration.json
QS_SAMPLE_S = 4.18e-06

#: CPU seconds of compiling the kernels once with a cold cache (python -m sweeps.kernels, the
#: process included): those of the dynamic protocol, and those the quasi-static protocols add
#: (FIRE): "compile_s" of benchmarks/results/cpu_cost_calibration.json
COMPILE_S = {"dynamic": 60.0, "quasistatic": 16.2}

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
    """(first grid point, grid intervals) of the phi grid k * phi_step in [phi_0, phi_max]."""
    k0 = math.ceil(params.phi_0 / params.phi_step - 1e-9)
    k1 = math.floor(params.phi_max / params.phi_step + 1e-9)
    return k0 * params.phi_step, k1 - k0


def _per_sample(params: RunParams, rate: float) -> int:
    return max(1, int(round(params.phi_step / (rate * params.dt))))


def compress_steps(params: RunParams) -> int:
    """Steps of the compression from phi_ini to the first grid point (both protocols)."""
    phi_first, _ = grid_intervals(params)
    return max(1, int(round((phi_first - params.phi_ini) / (params.rate_compress * params.dt))))


def dynamic_phase_steps(params: RunParams) -> dict:
    """{phase: steps} of the dynamic protocol (granjam.protocol._Run's step counts)."""
    dt = params.dt
    _, intervals = grid_intervals(params)
    compress = compress_steps(params)
    relax_chunks = max(1, math.ceil(min(RELAX_TIME, params.relax_max_time) / (CHUNK_STEPS * dt)))
    load = _per_sample(params, params.rate_load)
    refine = params.refine
    unload = refine * max(1, int(round(_per_sample(params, params.rate_unload) / refine)))
    fast = refine * max(1, int(round(unload / params.adaptive_speedup / refine)))
    if params.adaptive_speedup > 1.0:
        unload_steps = intervals * (NEAR_FRACTION * unload + (1.0 - NEAR_FRACTION) * fast)
    else:
        unload_steps = intervals * unload
    return {"compress": compress, "relax": relax_chunks * CHUNK_STEPS, "load": intervals * load,
            "unload": int(round(unload_steps))}


#: quasi-static runs measured: (protocol, delta, x_s, n, mean FIRE steps per minimisation,
#: mean bisection points per run, worker wall seconds per particle-step, runs), a copy of the
#: "table" of benchmarks/results/qs_cost_table.json (`python benchmarks/qs_cost_table.py
#: --base /work/stores --store STORE ...`, which keeps the runs already in that file and adds
#: those of the stores: the issue 9 study's, the calibration specs
#: sweeps/specs/qs_cost_calibration*.toml and the diagram pieces at delta 0.15, 0.2 (17 runs), 0.22, 0.25, 0.3;
#: tests/test_cost.py checks the copy). The estimate takes the counts (FIRE steps per
#: minimisation, bisection points) and prices the steps at their CPU cost (QS_CALIBRATION); the
#: wall seconds per particle-step (the runs' wall time over their particle-steps, analysis
#: included, both cores of the 2-core machine busy) are kept for the record.
QS_FIRE_STEPS: tuple[tuple, ...] = (
    ('quasistatic', 0.15, 0.05, 3000, 2564, 0, 4.39e-08, 3),
    ('quasistatic', 0.15, 0.1, 3000, 7430, 0, 5.71e-08, 3),
    ('quasistatic', 0.15, 0.15, 3000, 30373, 36, 6.42e-08, 3),
    ('quasistatic', 0.15, 0.2, 3000, 19101, 9, 7.38e-08, 3),
    ('quasistatic', 0.15, 0.25, 3000, 15209, 4, 8.06e-08, 3),
    ('quasistatic', 0.15, 0.3, 3000, 5288, 4, 8.13e-08, 3),
    ('quasistatic', 0.15, 0.4, 3000, 9440, 4, 7.72e-08, 3),
    ('quasistatic', 0.73, 0.4, 2000, 4311, 4, 7.35e-08, 3),
    ('quasistatic', 1.0, 0.0, 2000, 2948, 0, 1.54e-07, 3),
    ('quasistatic_unload', 0.15, 0.05, 2000, 1409, 76, 3.35e-08, 3),
    ('quasistatic_unload', 0.15, 0.05, 3000, 1768, 81, 5.82e-08, 3),
    ('quasistatic_unload', 0.15, 0.05, 6000, 2819, 37, 7.21e-08, 3),
    ('quasistatic_unload', 0.15, 0.0625, 2000, 1690, 76, 2.9e-08, 3),
    ('quasistatic_unload', 0.15, 0.075, 2000, 1676, 47, 3.75e-08, 3),
    ('quasistatic_unload', 0.15, 0.1, 2000, 4965, 99, 4.65e-08, 3),
    ('quasistatic_unload', 0.15, 0.1, 3000, 7254, 83, 7.64e-08, 3),
    ('quasistatic_unload', 0.15, 0.1, 6000, 10539, 67, 6.55e-08, 3),
    ('quasistatic_unload', 0.15, 0.15, 2000, 34057, 75, 5.36e-08, 3),
    ('quasistatic_unload', 0.15, 0.15, 3000, 37976, 57, 8.2e-08, 3),
    ('quasistatic_unload', 0.15, 0.2, 2000, 13743, 28, 6.09e-08, 3),
    ('quasistatic_unload', 0.15, 0.2, 3000, 27990, 15, 7.72e-08, 3),
    ('quasistatic_unload', 0.15, 0.2125, 2000, 11329, 16, 3.73e-08, 3),
    ('quasistatic_unload', 0.15, 0.225, 2000, 29455, 7, 3.93e-08, 3),
    ('quasistatic_unload', 0.15, 0.25, 2000, 8982, 4, 5.02e-08, 3),
    ('quasistatic_unload', 0.15, 0.25, 3000, 25453, 4, 5.94e-08, 3),
    ('quasistatic_unload', 0.15, 0.25, 6000, 41108, 4, 9.51e-08, 3),
    ('quasistatic_unload', 0.15, 0.3, 2000, 8030, 4, 4.68e-08, 3),
    ('quasistatic_unload', 0.15, 0.3, 3000, 5864, 4, 5.42e-08, 3),
    ('quasistatic_unload', 0.15, 0.3, 6000, 21803, 4, 6.89e-08, 3),
    ('quasistatic_unload', 0.15, 0.35, 2000, 4581, 4, 4.95e-08, 3),
    ('quasistatic_unload', 0.15, 0.4, 2000, 5073, 4, 5.77e-08, 3),
    ('quasistatic_unload', 0.15, 0.4, 3000, 11571, 4, 5e-08, 3),
    ('quasistatic_unload', 0.15, 0.4, 6000, 13694, 4, 7.19e-08, 3),
    ('quasistatic_unload', 0.15, 0.45, 2000, 3493, 4, 4.68e-08, 3),
    ('quasistatic_unload', 0.2, 0.05, 2000, 1486, 88, 5.54e-08, 1),
    ('quasistatic_unload', 0.2, 0.1, 1000, 1099, 12, 1.03e-07, 1),
    ('quasistatic_unload', 0.2, 0.15, 2000, 6751, 74, 4.73e-08, 2),
    ('quasistatic_unload', 0.2, 0.2, 1000, 19251, 20, 9.92e-08, 1),
    ('quasistatic_unload', 0.2, 0.2, 2000, 68270, 30, 5.03e-08, 2),
    ('quasistatic_unload', 0.2, 0.25, 2000, 9885, 4, 4.81e-08, 3),
    ('quasistatic_unload', 0.2, 0.3, 1000, 5049, 4, 1.17e-07, 1),
    ('quasistatic_unload', 0.2, 0.3, 2000, 6813, 4, 4.58e-08, 3),
    ('quasistatic_unload', 0.2, 0.35, 2000, 5312, 4, 5.5e-08, 3),
    ('quasistatic_unload', 0.2, 0.4, 2000, 9754, 4, 5.75e-08, 3),
    ('quasistatic_unload', 0.2, 0.5, 1000, 1634, 4, 1.13e-07, 1),
    ('quasistatic_unload', 0.2, 0.7, 1500, 1713, 4, 9.26e-08, 1),
    ('quasistatic_unload', 0.2, 0.9, 1500, 2443, 4, 9.26e-08, 1),
    ('quasistatic_unload', 0.22, 0.05, 2000, 1515, 65, 4.12e-08, 3),
    ('quasistatic_unload', 0.22, 0.1, 2000, 1990, 24, 4.5e-08, 3),
    ('quasistatic_unload', 0.22, 0.1125, 2000, 2354, 27, 5.05e-08, 3),
    ('quasistatic_unload', 0.22, 0.125, 2000, 3234, 37, 4.1e-08, 3),
    ('quasistatic_unload', 0.22, 0.15, 2000, 5124, 52, 5.48e-08, 3),
    ('quasistatic_unload', 0.22, 0.2, 2000, 41277, 55, 5.22e-08, 3),
    ('quasistatic_unload', 0.22, 0.2125, 2000, 88790, 27, 5.07e-08, 3),
    ('quasistatic_unload', 0.22, 0.225, 2000, 42543, 19, 3.83e-08, 3),
    ('quasistatic_unload', 0.22, 0.25, 2000, 8804, 5, 6.38e-08, 3),
    ('quasistatic_unload', 0.22, 0.3, 2000, 7545, 4, 5.93e-08, 3),
    ('quasistatic_unload', 0.22, 0.35, 2000, 7767, 4, 4.15e-08, 3),
    ('quasistatic_unload', 0.22, 0.4, 2000, 4090, 4, 4.49e-08, 3),
    ('quasistatic_unload', 0.22, 0.45, 2000, 3936, 4, 4.49e-08, 3),
    ('quasistatic_unload', 0.22, 0.5, 2000, 2723, 4, 4.35e-08, 3),
    ('quasistatic_unload', 0.22, 0.55, 2000, 2353, 4, 4.54e-08, 3),
    ('quasistatic_unload', 0.22, 0.6, 2000, 2337, 4, 5.34e-08, 3),
    ('quasistatic_unload', 0.22, 0.65, 2000, 3248, 4, 4.16e-08, 3),
    ('quasistatic_unload', 0.22, 0.7, 2000, 1996, 4, 4.09e-08, 3),
    ('quasistatic_unload', 0.22, 0.75, 2000, 2793, 4, 4.42e-08, 3),
    ('quasistatic_unload', 0.22, 0.8, 2000, 1847, 4, 4.32e-08, 3),
    ('quasistatic_unload', 0.22, 0.85, 2000, 2392, 4, 4.65e-08, 3),
    ('quasistatic_unload', 0.22, 0.9, 2000, 2083, 4, 4.43e-08, 3),
    ('quasistatic_unload', 0.25, 0.05, 2000, 1397, 57, 5.72e-08, 3),
    ('quasistatic_unload', 0.25, 0.075, 2000, 1467, 15, 1.05e-07, 3),
    ('quasistatic_unload', 0.25, 0.0875, 2000, 1537, 19, 6.17e-08, 3),
    ('quasistatic_unload', 0.25, 0.1, 1000, 1177, 24, 1.11e-07, 1),
    ('quasistatic_unload', 0.25, 0.1, 2000, 2065, 13, 5.35e-08, 3),
    ('quasistatic_unload', 0.25, 0.15, 2000, 4210, 37, 5.46e-08, 3),
    ('quasistatic_unload', 0.25, 0.2, 1000, 10662, 40, 1.46e-07, 1),
    ('quasistatic_unload', 0.25, 0.2, 2000, 47504, 27, 4.79e-08, 3),
    ('quasistatic_unload', 0.25, 0.2125, 2000, 26008, 25, 5.65e-08, 3),
    ('quasistatic_unload', 0.25, 0.225, 2000, 23034, 16, 6.35e-08, 3),
    ('quasistatic_unload', 0.25, 0.25, 2000, 13065, 8, 5.16e-08, 3),
    ('quasistatic_unload', 0.25, 0.3, 1000, 3329, 4, 1.63e-07, 1),
    ('quasistatic_unload', 0.25, 0.3, 2000, 13153, 4, 4.7e-08, 3),
    ('quasistatic_unload', 0.25, 0.35, 2000, 8210, 4, 5.1e-08, 3),
    ('quasistatic_unload', 0.25, 0.4, 2000, 7644, 4, 4.97e-08, 3),
    ('quasistatic_unload', 0.25, 0.45, 2000, 3069, 4, 5.39e-08, 3),
    ('quasistatic_unload', 0.25, 0.5, 1000, 2435, 4, 1.33e-07, 1),
    ('quasistatic_unload', 0.25, 0.5, 2000, 2502, 4, 5.7e-08, 3),
    ('quasistatic_unload', 0.25, 0.55, 2000, 3900, 4, 5.13e-08, 3),
    ('quasistatic_unload', 0.25, 0.6, 2000, 2254, 4, 5.59e-08, 3),
    ('quasistatic_unload', 0.25, 0.65, 2000, 2702, 4, 5.89e-08, 3),
    ('quasistatic_unload', 0.25, 0.7, 1500, 3363, 4, 9.3e-08, 1),
    ('quasistatic_unload', 0.25, 0.7, 2000, 2664, 4, 5.95e-08, 3),
    ('quasistatic_unload', 0.25, 0.75, 2000, 2198, 4, 5.5e-08, 3),
    ('quasistatic_unload', 0.25, 0.8, 2000, 2023, 4, 5.52e-08, 3),
    ('quasistatic_unload', 0.25, 0.85, 2000, 2433, 4, 5.03e-08, 3),
    ('quasistatic_unload', 0.25, 0.9, 1500, 1659, 4, 9.74e-08, 1),
    ('quasistatic_unload', 0.25, 0.9, 2000, 1912, 4, 5.6e-08, 3),
    ('quasistatic_unload', 0.3, 0.05, 2000, 1348, 31, 5.36e-08, 3),
    ('quasistatic_unload', 0.3, 0.1, 2000, 1500, 15, 5.11e-08, 3),
    ('quasistatic_unload', 0.3, 0.1125, 2000, 1907, 12, 4.45e-08, 3),
    ('quasistatic_unload', 0.3, 0.125, 2000, 2496, 9, 4.47e-08, 3),
    ('quasistatic_unload', 0.3, 0.15, 2000, 4518, 23, 4.74e-08, 3),
    ('quasistatic_unload', 0.3, 0.175, 2000, 7557, 24, 4.36e-08, 3),
    ('quasistatic_unload', 0.3, 0.1875, 2000, 9896, 29, 4.43e-08, 3),
    ('quasistatic_unload', 0.3, 0.2, 2000, 11896, 17, 5.25e-08, 3),
    ('quasistatic_unload', 0.3, 0.25, 2000, 7443, 13, 4.38e-08, 3),
    ('quasistatic_unload', 0.3, 0.3, 2000, 6414, 4, 4.31e-08, 3),
    ('quasistatic_unload', 0.3, 0.35, 2000, 4716, 4, 4.7e-08, 3),
    ('quasistatic_unload', 0.3, 0.4, 2000, 4357, 4, 4.72e-08, 3),
    ('quasistatic_unload', 0.3, 0.45, 2000, 2515, 4, 5.06e-08, 3),
    ('quasistatic_unload', 0.3, 0.5, 2000, 3255, 4, 4.29e-08, 3),
    ('quasistatic_unload', 0.3, 0.55, 2000, 2635, 4, 4.72e-08, 3),
    ('quasistatic_unload', 0.3, 0.6, 2000, 1984, 4, 6.11e-08, 3),
    ('quasistatic_unload', 0.3, 0.65, 2000, 2044, 4, 4.52e-08, 3),
    ('quasistatic_unload', 0.3, 0.7, 2000, 1841, 4, 5.25e-08, 3),
    ('quasistatic_unload', 0.3, 0.75, 2000, 1980, 4, 5.11e-08, 3),
    ('quasistatic_unload', 0.3, 0.8, 2000, 2163, 4, 5.33e-08, 3),
    ('quasistatic_unload', 0.3, 0.85, 2000, 2172, 4, 5.45e-08, 3),
    ('quasistatic_unload', 0.3, 0.9, 2000, 4071, 4, 4.95e-08, 3),
    ('quasistatic_unload', 0.73, 0.4, 1000, 1211, 4, 1.08e-07, 3),
    ('quasistatic_unload', 0.73, 0.4, 2000, 1807, 4, 1.05e-07, 3),
    ('quasistatic_unload', 1.0, 0.0, 1000, 1261, 4, 9.03e-08, 3),
    ('quasistatic_unload', 1.0, 0.0, 2000, 2414, 4, 7.98e-08, 3),
)

#: beyond the N a point was measured at, FIRE steps per minimisation grow with N as
#: N ** QS_N_EXPONENT: the mean over the pairs of rows of QS_FIRE_STEPS at one
#: (protocol, delta, x_s) and two N ("n_exponent" of benchmarks/results/qs_cost_table.json;
#: the slowest relaxation modes of a larger packing are slower)
QS_N_EXPONENT = 0.9

#: how far (in delta, and in x_s beyond the measured ends) a quasi-static estimate may
#: reach from the rows of QS_FIRE_STEPS
QS_REACH_DELTA = 0.05
QS_REACH_X_S = 0.05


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
                             "benchmarks/qs_cost_table.py adds rows)",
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
    steps each (QS_FIRE_STEPS)."""
    fire_per_minimisation, bisections = _quasistatic_row(params)
    steps = {"compress": compress_steps(params)}
    if params.protocol == "quasistatic_unload":
        _, intervals = grid_intervals(params)
        steps["load"] = intervals * _per_sample(params, params.rate_load)
    steps["minimise"] = int(round(minimisations(params, bisections) * fire_per_minimisation))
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
           "QS_FIRE_STEPS", "QS_N_EXPONENT", "QS_REACH_DELTA", "QS_REACH_X_S", "CostModelError", "RunEstimate",
           "measured_points", "points_text", "PHASE_MODELS", "grid_intervals", "compress_steps", "minimisations",
           "dynamic_phase_steps", "quasistatic_phase_steps", "seconds_per_particle_step", "compile_s", "estimate_run",
           "RUN_ORDERS", "run_order", "makespan_s"]
