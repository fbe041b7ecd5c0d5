"""The dry run's estimate against this machine's CPU time, on two small runs (N = 500).

`granjam.cost.estimate_run` gives CPU seconds on the machine its calibration
(granjam/data/cpu_cost.json) was measured on; on another machine the ratio moves with the
machine's speed, which is why it is a figure here and not an assertion in the test suite.
Each round runs both runs in this process (CPU time, so that other load on the
machine does not count); the kernels compile in a warm-up run outside the timing.
"""

from __future__ import annotations

import statistics
import time

import pytest

from granjam.cost import estimate_run
from granjam.params import RunParams
from granjam.protocol import run_protocol

#: the two runs of tests/test_cost.py's tiny spec (the spec's defaults are RunParams' own)
RUNS = tuple(
    RunParams(n=500, delta=delta, x_s=0.3, rate_compress=1e-2, rate_load=1e-3, rate_unload=1e-4, phi_step=0.002)
    for delta in (0.3, 0.73)
)
ROUNDS = 3


@pytest.mark.benchmark(group="cost")
def test_estimate_against_cpu_time(benchmark, figures):
    run_protocol(RunParams(n=100, delta=0.73, x_s=0.3, phi_0=0.6, phi_max=0.64, phi_step=0.01, rate_compress=1e-2,
                           rate_load=1e-2, relax_max_time=5.0))  # compile outside the timing
    estimated = sum(estimate_run(params).core_s for params in RUNS)
    cpu_s: list[float] = []

    def runs():
        t0 = time.process_time()
        for params in RUNS:
            run_protocol(params)
        cpu_s.append(time.process_time() - t0)

    benchmark.pedantic(runs, rounds=ROUNDS, iterations=1)
    measured = statistics.median(cpu_s)
    figures("estimated_core_s", estimated, "s")
    figures("measured_cpu_s", measured, "s")
    figures("estimate_over_cpu", estimated / measured, "")
