"""Overhead and scaling of the sweep service (a benchmark, not a test).

    python -m studies.bench_service                 # defaults below, ~2 minutes on 2 cores
    python -m studies.bench_service --runs 4 --n 400 --rate-load 1e-4

1. per-run overhead: K equal runs (same delta, x_s; seeds 0..K-1) run bare in this process,
   then as a sweep on a LocalCluster of one worker (scheduling + store writes + status);
   overhead per run = (sweep wall - sum of bare walls) / K, and, robust to a load that
   changes between the two phases on a shared machine, (sweep wall - sum of the
   protocol's wall times inside the worker) / K. The same with tiny runs gives the fixed
   cost alone. Targets: < 0.5 s per run and < 2 % of a 1-minute run.
2. throughput: the same K runs on 2 workers versus 1 (target >= 1.8x), with the fraction
   of time the service keeps both workers busy and the mean run wall time in each case
   (a longer run wall on 2 workers means CPU contention from outside the service).
Cluster start-up and Numba compilation are excluded (workers are warmed first).
Results are printed and written to studies/results/bench_service.json.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from granjam.params import RunParams
from granjam.protocol import run_protocol
from sweeps.run import WORKER_ENV, run_sweep
from sweeps.spec import parse_spec

SPEC = """\
[sweep]
name = "bench"
checkpoint_interval_s = {checkpoint}
[grid]
delta = [{delta}]
x_s = [{x_s}]
seeds = {runs}
[run]
n = {n}
rate_compress = 1e-2
rate_load = {rate_load}
phi_step = 0.005
relax_max_time = 20.0
"""


def warm(client) -> None:
    from cluster.warmup import warm_up as warmup

    client.run(warmup)


def sweep_wall(spec, workers: int, root: Path) -> tuple[float, list[dict]]:
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, env=dict(WORKER_ENV),
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers)
        warm(client)
        store = root / f"w{workers}-{time.monotonic_ns()}.zarr"
        t0 = time.perf_counter()
        report = run_sweep(spec, store=store, client=client, progress=False)
        wall = time.perf_counter() - t0
    reasons = [r.get("reason") for r in report.records.values() if r and r.get("status") != "done"]
    assert report.ok, f"benchmark sweep failed: {reasons}"
    return wall, [report.records[p.run_id] for p in spec.points()]


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=4, help="equal runs per measurement (even)")
    parser.add_argument("--n", type=int, default=400)
    parser.add_argument("--delta", type=float, default=0.5)
    parser.add_argument("--x-s", type=float, default=0.3)
    parser.add_argument("--rate-load", type=float, default=1e-4)
    parser.add_argument("--tiny-runs", type=int, default=8)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_service.json"))
    args = parser.parse_args(argv)

    fmt = dict(delta=args.delta, x_s=args.x_s, checkpoint=60.0)
    spec = parse_spec(SPEC.format(runs=args.runs, n=args.n, rate_load=args.rate_load, **fmt))
    tiny = parse_spec(SPEC.format(runs=args.tiny_runs, n=100, rate_load=1e-2, **fmt))
    root = Path(tempfile.mkdtemp(prefix="bench_service_"))
    load_start = os.getloadavg()
    try:
        run_protocol(tiny.points()[0].params)  # compile in this process
        bare = {}
        for name, s in (("tiny", tiny), ("equal", spec)):
            walls = []
            for p in s.points():
                t0 = time.perf_counter()
                run_protocol(RunParams.from_dict(p.params.to_dict()))
                walls.append(time.perf_counter() - t0)
            bare[name] = walls
        tiny_wall, tiny_records = sweep_wall(tiny, 1, root)
        one_wall, records = sweep_wall(spec, 1, root)
        two_wall, two_records = sweep_wall(spec, 2, root)
    finally:
        shutil.rmtree(root, ignore_errors=True)

    k = len(spec)
    out = {
        "command": "python -m studies.bench_service " + " ".join(argv if argv is not None else sys.argv[1:]),
        "load_average_at_start": load_start,
        "run": {"n": args.n, "delta": args.delta, "x_s": args.x_s, "rate_load": args.rate_load, "runs": k},
        "bare_run_s": sum(bare["equal"]) / k,
        "tiny_bare_run_s": sum(bare["tiny"]) / len(tiny),
        "overhead_per_run_s": (one_wall - sum(bare["equal"])) / k,
        "tiny_overhead_per_run_s": (tiny_wall - sum(bare["tiny"])) / len(tiny),
        # the same, against the protocol's own wall time inside the worker (insensitive to load changes
        # between the bare and the service phase on a shared machine)
        "overhead_per_run_vs_worker_protocol_s": (one_wall - sum(r["wall_s"] for r in records)) / k,
        "tiny_overhead_per_run_vs_worker_protocol_s": (tiny_wall - sum(r["wall_s"] for r in tiny_records)) / len(tiny),
        "store_write_s_mean": sum(r["write_s"] for r in records) / k,
        "sweep_1_worker_s": one_wall,
        "sweep_2_workers_s": two_wall,
        "speedup_2_vs_1": one_wall / two_wall,
        # how busy the service keeps the 2 workers (sum of run walls / (2 x sweep wall)): separates
        # the service's scheduling from CPU contention by other processes on a shared machine
        "busy_fraction_2_workers": sum(r["wall_s"] for r in two_records) / (2 * two_wall),
        "mean_run_wall_1_worker_s": sum(r["wall_s"] for r in records) / k,
        "mean_run_wall_2_workers_s": sum(r["wall_s"] for r in two_records) / k,
    }
    out["load_average_1min"] = os.getloadavg()[0]  # at the end; other jobs on a shared machine compete
    out["cpus"] = os.cpu_count()
    out["overhead_fraction_of_1min_run"] = (
        max(out["overhead_per_run_vs_worker_protocol_s"], out["tiny_overhead_per_run_vs_worker_protocol_s"]) / 60.0
    )
    print(json.dumps(out, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()
