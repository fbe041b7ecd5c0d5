"""Run a sweep on a SLURM cluster with dask-jobqueue (example; adapt queue, account, memory).

    pip install dask-jobqueue
    python -m cluster.slurm my_study.toml --store /scratch/$USER/my_study.zarr --jobs 64

Each SLURM job is one single-threaded Dask worker (one core); the coordinator (this
process, e.g. on the login node or in a small job of its own) submits one task per run.
The store must be on a file system that every node mounts. A job that hits its wall time
or is pre-empted costs only the part of its run since the last checkpoint: the task is
retried on another worker and resumes from PATH/checkpoints/<run_id>.npz.
"""

from __future__ import annotations

import argparse
import sys


def make_slurm_client(jobs: int, queue: str | None, account: str | None, walltime: str, memory: str):
    from dask_jobqueue import SLURMCluster  # not a granjam dependency: pip install dask-jobqueue
    from distributed import Client

    cluster = SLURMCluster(
        cores=1,
        processes=1,
        memory=memory,
        walltime=walltime,
        queue=queue,
        account=account,
        job_script_prologue=[
            "export NUMBA_NUM_THREADS=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1",
            "python -m cluster.warmup",  # fill the Numba cache before the worker starts
        ],
        # retire workers before SLURM kills them; their runs resume elsewhere from checkpoints
        worker_extra_args=["--lifetime", "55m" if walltime.startswith("01:") else "23h", "--lifetime-stagger", "4m"],
        scheduler_options={"dashboard_address": ":8787"},
    )
    cluster.adapt(minimum_jobs=1, maximum_jobs=jobs)
    return Client(cluster)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cluster.slurm")
    parser.add_argument("spec")
    parser.add_argument("--store")
    parser.add_argument("--jobs", type=int, default=16, help="maximum number of SLURM jobs (workers)")
    parser.add_argument("--queue")
    parser.add_argument("--account")
    parser.add_argument("--walltime", default="24:00:00")
    parser.add_argument("--memory", default="4GB")
    args = parser.parse_args(argv)

    from sweeps.run import summary_table, run_sweep
    from sweeps.spec import load_spec

    spec = load_spec(args.spec)  # validated before any job is queued
    with make_slurm_client(args.jobs, args.queue, args.account, args.walltime, args.memory) as client:
        report = run_sweep(spec, store=args.store, client=client)
    from rich.console import Console

    table, failures = summary_table(spec, report)
    Console().print(table)
    if failures is not None:
        Console().print(failures)
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
