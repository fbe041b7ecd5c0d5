"""Run a sweep on a SLURM cluster with dask-jobqueue (example; adapt queue, account, memory).

    pip install -e '.[slurm]'          # dask-jobqueue
    python -m cluster.slurm my_study.toml --store /scratch/$USER/my_study.zarr --jobs 64

Each SLURM job is one single-threaded Dask worker (one core); the coordinator (this
process, e.g. on the login node or in a small job of its own) submits one task per run.
The store must be on a file system that every node mounts. A job that hits its wall time
or is pre-empted costs only the part of its run since the last checkpoint: the task is
retried on another worker and resumes from PATH/checkpoints/<run_id>.npz. Workers retire
before the wall time on their own (`worker_lifetime`: walltime minus max(10 min, 5 %)).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from granjam.provenance import add_version_argument

#: a worker retires this long before its job's wall time: max(MIN_MARGIN_S, MARGIN_FRACTION * walltime)
MIN_MARGIN_S = 600
MARGIN_FRACTION = 0.05
#: workers' lifetimes are spread by +/- this much, so that they do not all retire at once
STAGGER_S = 240
#: the shortest lifetime worth a job
MIN_LIFETIME_S = 300

_WALLTIME = re.compile(r"^(?:(?P<days>\d+)-)?(?P<rest>\d+(?::\d+){0,2})$")


def walltime_seconds(walltime: str) -> int:
    """SLURM --time in seconds: MM, MM:SS, HH:MM:SS, D-HH, D-HH:MM or D-HH:MM:SS."""
    match = _WALLTIME.match(str(walltime).strip())
    if not match:
        raise ValueError(f"--walltime: not a SLURM time (MM, HH:MM:SS, D-HH:MM:SS, ...), got {walltime!r}")
    parts = [int(x) for x in match["rest"].split(":")]
    if match["days"] is not None:
        days = int(match["days"])
        hours, minutes, seconds = (parts + [0, 0])[:3]
        return ((days * 24 + hours) * 60 + minutes) * 60 + seconds
    if len(parts) == 1:
        return parts[0] * 60
    if len(parts) == 2:
        return parts[0] * 60 + parts[1]
    return (parts[0] * 60 + parts[1]) * 60 + parts[2]


def worker_lifetime(walltime: str) -> tuple[int, int]:
    """(lifetime, stagger) in seconds of a worker in a job of this wall time.

    lifetime = walltime - max(10 min, 5 % of walltime); the worker retires at lifetime
    +/- stagger (4 min, less when the lifetime is short), so it always retires at least
    6 minutes (the margin minus the stagger) before SLURM kills the job, leaving time for
    the prologue (Numba warm-up) and a graceful close. Its running run resumes elsewhere
    from its checkpoint. Raises ValueError for a wall time too short for a worker.
    """
    total = walltime_seconds(walltime)
    lifetime = total - max(MIN_MARGIN_S, int(round(MARGIN_FRACTION * total)))
    if lifetime < MIN_LIFETIME_S:
        raise ValueError(f"--walltime: {walltime} leaves a worker less than {MIN_LIFETIME_S // 60} minutes "
                         f"after the {MIN_MARGIN_S // 60}-minute margin; give at least 00:15:00")
    return lifetime, min(STAGGER_S, lifetime // 4)


def slurm_cluster_options(queue: str | None, account: str | None, walltime: str, memory: str) -> dict:
    """Keyword arguments of dask_jobqueue.SLURMCluster: one single-threaded worker per job, lifetime from walltime."""
    lifetime, stagger = worker_lifetime(walltime)
    return dict(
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
        worker_extra_args=["--lifetime", f"{lifetime}s", "--lifetime-stagger", f"{stagger}s"],
        scheduler_options={"dashboard_address": ":8787"},
    )


def make_slurm_client(jobs: int, queue: str | None, account: str | None, walltime: str, memory: str):
    from dask_jobqueue import SLURMCluster  # the slurm extra: pip install -e '.[slurm]'
    from distributed import Client

    cluster = SLURMCluster(**slurm_cluster_options(queue, account, walltime, memory))
    cluster.adapt(minimum_jobs=1, maximum_jobs=jobs)
    return Client(cluster)


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(
        prog="python -m cluster.slurm",
        description="Run a sweep on SLURM through dask-jobqueue: one single-threaded worker per job, scaled "
        "between 1 and --jobs jobs; the coordinator runs here. Exit codes as python -m sweeps.run.",
    )
    parser.add_argument("spec", help="sweep spec (TOML), validated before any job is queued")
    parser.add_argument("--store", help="store path (default: [sweep] store of the spec); must be on a file system "
                        "every job sees")
    parser.add_argument("--jobs", type=int, default=16, help="maximum number of SLURM jobs (workers); default 16")
    parser.add_argument("--queue", help="SLURM partition (sbatch -p); default: the cluster's default")
    parser.add_argument("--account", help="SLURM account (sbatch -A); default: none")
    parser.add_argument("--walltime", default="24:00:00",
                        help="job wall time [D-]HH:MM:SS (default 24:00:00); workers retire 10 min or 5 %% before it")
    parser.add_argument("--memory", default="4GB", help="memory per job (default 4GB)")
    add_version_argument(parser)
    return parser


def main(argv=None) -> int:
    """The CLI; exit codes as python -m sweeps.run: 0 all runs done, 1 some runs failed, 2 bad input, 3 store
    conflict, 5 storage error, 130 interrupted; every failure is one line on standard error."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.jobs < 1:
        return _refuse("invalid arguments", f"--jobs: must be >= 1, got {args.jobs}")
    try:
        worker_lifetime(args.walltime)
    except ValueError as err:
        return _refuse("invalid arguments", str(err))

    from sweeps.spec import SpecError, load_spec

    try:
        spec = load_spec(args.spec)  # validated before any job is queued
    except SpecError as err:
        return _refuse("invalid spec", str(err))
    try:
        import dask_jobqueue  # noqa: F401 - the slurm extra, checked before the store is touched
    except ImportError:
        return _refuse("bad input", "cluster.slurm needs dask-jobqueue: pip install -e '.[slurm]'")
    return _sweep(spec, args)


def _refuse(label: str, message: str) -> int:
    """One line `label: message` on standard error; exit code 2 (bad input)."""
    print(f"{label}: {message}", file=sys.stderr)
    return 2


def _sweep(spec, args) -> int:
    """The sweep of `spec` on SLURM workers, its summary, and one line and exit code for what stops it."""
    from rich.console import Console

    from sweeps import store as _store
    from sweeps.progress import summary_table
    from sweeps.run import SweepInterrupted, SweepStorageError, check_store, run_sweep
    from sweeps.signals import sigterm_stops

    try:
        check_store(Path(args.store if args.store is not None else spec.store), spec)  # before any job is queued
        with sigterm_stops(), make_slurm_client(args.jobs, args.queue, args.account, args.walltime,
                                                args.memory) as client:
            if spec.x_s_refine is not None:
                from sweeps.refine import run_refined

                spec, report = run_refined(spec, run_sweep, store=args.store, client=client)
            else:
                report = run_sweep(spec, store=args.store, client=client)
    except _store.StorePathError as err:
        print(f"bad input: {err}", file=sys.stderr)
        return 2
    except _store.StoreError as err:
        print(f"refused: {err}", file=sys.stderr)
        return 3
    except SweepStorageError as stop:
        print(f"storage error: {stop}; {stop.report.done}/{stop.report.total} runs done and kept; make the store "
              "writable, then run the same command again to resume", file=sys.stderr)
        return 5
    except (SweepInterrupted, KeyboardInterrupt):
        print("interrupted: finished runs are kept in the store and the lock is released; run the same command "
              "again to resume", file=sys.stderr)
        return 130
    table, failures = summary_table(spec, report)
    Console().print(table)
    if failures is not None:
        Console().print(failures)
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
