"""The dry run's estimate against this machine's CPU time, on a tiny spec of two runs.

`granjam.cost.estimate_run` gives CPU seconds on the machine its calibration
(granjam/data/cpu_cost.json) was measured on; on another machine the ratio moves with the
machine's speed, which is why it is a figure here and not an assertion in the test suite.
Each round runs both runs of the spec in this process (CPU time, so that other load on the
machine does not count); the kernels compile in a warm-up run outside the timing.
"""

from __future__ import annotations

import time

import pytest

from granjam.cost import estimate_run
from granjam.params import RunParams
from granjam.protocol import run_protocol
from sweeps.spec import parse_spec

SPEC = """\
[sweep]
name = "tiny-cost"
[grid]
delta = [0.3, 0.73]
x_s = [0.3]
seeds = 1
[run]
n = 500
rate_compress = 1e-2
rate_load = 1e-3
rate_unload = 1e-4
phi_step = 0.002
"""
ROUNDS = 3


@pytest.mark.benchmark(group="cost")
def test_estimate_against_cpu_time(benchmark, figures):
    points = list(parse_spec(SPEC, "tiny-cost.toml").points())
    run_protocol(RunParams(n=100, delta=0.73, x_s=0.3, phi_0=0.6, phi_max=0.64, phi_step=0.01, rate_compress=1e-2,
                           rate_load=1e-2, relax_max_time=5.0))
    estimated = sum(estimate_run(point.params).core_s for point in points)
    cpu_s: list[float] = []

    def runs():
        t0 = time.process_time()
        for point in points:
            run_protocol(point.params)
        cpu_s.append(time.process_time() - t0)

    benchmark.pedantic(runs, rounds=ROUNDS, iterations=1)
    measured = sorted(cpu_s)[len(cpu_s) // 2]
    figures("estimated_core_s", estimated, "s")
    figures("measured_cpu_s", measured, "s")
    figures("estimate_over_cpu", estimated / measured, "")
