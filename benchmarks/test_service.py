"""A tiny sweep through the sweep service (sweeps.run_sweep) on a LocalCluster of one worker.

Each round runs the same 2 runs (N = 100, a short phi range) into a fresh store: scheduling,
the runs, the store writes and the status records. Figures: seconds per run, and the
service's overhead per run (round wall time less the protocol's own wall time inside the
worker, over the runs), which the study studies/bench_service.py measures at full size.
The cluster starts and the worker compiles (a warm-up round) outside the timing.
"""

from __future__ import annotations

import itertools
import logging
import statistics

import pytest

import sweeps

RUNS = 2
ROUNDS = 3
SPEC = f"""\
[sweep]
name = "bench"
checkpoint_interval_s = 60.0
[grid]
delta = [0.5]
x_s = [0.3]
seeds = {RUNS}
[run]
n = 100
phi_0 = 0.6
phi_max = 0.68
rate_compress = 1e-2
rate_load = 1e-2
phi_step = 0.01
relax_max_time = 10.0
"""


def _value(record, name: str):
    """A field of a run's status record (a dict or a record object)."""
    return record[name] if isinstance(record, dict) else getattr(record, name)


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    env = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, env=env, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.wait_for_workers(1)
        yield client


@pytest.mark.benchmark(group="service")
def test_tiny_sweep(benchmark, figures, client, tmp_path):
    spec = sweeps.parse_spec(SPEC, "bench.toml")
    counter = itertools.count()
    reports = []

    def sweep():
        report = sweeps.run_sweep(spec, store=tmp_path / f"round-{next(counter)}.zarr", client=client, progress=False)
        reports.append(report)
        return report

    report = benchmark.pedantic(sweep, rounds=ROUNDS, iterations=1, warmup_rounds=1)
    assert report.done == RUNS, [r for r in report.records.values()]
    median = figures.median_s()
    if median:
        timed = reports[-ROUNDS:]  # the warm-up round came first
        protocol_s = statistics.median(sum(_value(r, "wall_s") for r in rep.records.values()) for rep in timed)
        figures("seconds_per_run", median / RUNS, "s")
        figures("overhead_per_run_s", (median - protocol_s) / RUNS, "s")
