"""`python -m sweeps.run [SPEC] [--store PATH] [--workers N] [--scheduler ADDRESS] [--order ORDER]`: run a sweep.

The coordinator (this process) validates the spec, takes the store's lock, writes or
extends the store template, submits one Dask task per run that is not done yet (longest
estimated first unless --order says otherwise), shows progress while the results come in
and prints a summary. Workers write each run's data themselves (sweeps.tasks.execute_run).
Exit code 0 only if every run of the spec is done; a write that the filesystem refuses
(disk full, read-only, permission denied: a storage error) stops the sweep as an interrupt
does, with exit code 5.

This module decides what to run (run_sweep) and is the command line; the compute loop is
sweeps.dispatch, the cluster sweeps.dask_cluster, the display sweeps.progress and the
signal handling sweeps.signals.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from granjam.cost import RUN_ORDERS, run_order
from granjam.protocol import SERIES_VARS
from granjam.provenance import add_version_argument, code_version
from sweeps import store as _store
from sweeps.dask_cluster import (
    CONNECT_TIMEOUT_S,
    WARM_UP_TIMEOUT_S,
    WORKER_ENV,
    ClusterUnreachable,
    client_of,
    connect,
    make_local_cluster,
    warm_up_once,
)
from sweeps.dispatch import STOP_GRACE_S, SweepInterrupted, SweepStorageError, compute, expected_costs
from sweeps.estimate import hms
from sweeps.progress import Progress, cpu_text, say, summary_table
from sweeps.signals import sigint_ignored, sigterm_stops
from sweeps.spec import SpecError, SweepSpec, load_spec
from sweeps.tasks import DEFAULT_RUNNER, probe_series_variables

#: series the protocol returns (granjam.protocol.SERIES_VARS), used only if probing a new store fails
CONTRACT_VARIABLES = list(SERIES_VARS)


@dataclass
class SweepReport:
    """Outcome of one invocation: records of all the spec's runs and what this invocation did.

    Parameters
    ----------
    store : pathlib.Path
        The store.
    total : int
        Runs of the spec.
    records : dict
        run_id -> its status record (None when missing).
    computed : list of str
        Run ids submitted by this invocation.
    skipped : list of str
        Run ids already done.
    damaged : dict
        run_id -> problems of done runs found damaged (and recomputed).
    elapsed_s : float
        Wall seconds of the invocation.
    warm_up : sweeps.kernels.WarmUp or None
        The kernel warm-up before the workers started, if any.
    """

    store: Path
    total: int
    records: dict
    computed: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    damaged: dict = field(default_factory=dict)
    elapsed_s: float = 0.0
    warm_up: object = None

    @property
    def done(self) -> int:
        return sum(1 for r in self.records.values() if r and r.get("status") == "done")

    @property
    def failed(self) -> int:
        return sum(1 for r in self.records.values() if r and r.get("status") == "failed")

    @property
    def ok(self) -> bool:
        return self.done == self.total


# --------------------------------------------------------------------------- coordinator

#: Dask's own retry allowance is this much above max_worker_losses, so the count that
#: decides is the sweep's (attempts that started, sweeps.tasks.worker_losses)
DASK_RETRY_SLACK = 10


def run_sweep(
    spec: SweepSpec,
    store: str | os.PathLike | None = None,
    client=None,
    scheduler: str | None = None,
    workers: int | None = None,
    runner: str = DEFAULT_RUNNER,
    progress: bool = True,
    console=None,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    verify: bool = False,
    order: str = "longest",
) -> SweepReport:
    """Run every run of `spec` that the store does not hold as done; return the report.

    Everything that can be refused is refused before the store is touched. Done runs are
    checked first (sizes, series chunks' crc32; with verify every file's crc32); damaged ones are recomputed. The
    runs to do are submitted in `order` of their estimated cost (granjam.cost.run_order);
    the order changes no result. SIGINT raises SweepInterrupted once running runs have
    checkpointed and the lock is released. Without a client (its own LocalCluster) and with
    the default runner, the kernels are compiled or loaded once before the workers start
    (warm_up_once, one line on standard output; report.warm_up says how).

    Parameters
    ----------
    spec : SweepSpec
        The validated sweep (`sweeps.load_spec`, `sweeps.parse_spec`).
    store : str or os.PathLike or None
        The store path; None: the spec's [sweep] store.
    client : distributed.Client or None
        A client to run the tasks on; None: one is made for `scheduler`, or for a new
        LocalCluster of `workers` processes.
    scheduler : str or None
        Address of a running Dask scheduler, e.g. "tcp://127.0.0.1:8786".
    workers : int or None
        LocalCluster worker processes (default: one per core); with scheduler: wait for this many.
    runner : str
        "module:function" that runs one protocol (default granjam.protocol:run_protocol).
    progress : bool
        Show the live progress display.
    console : rich.console.Console or None
        Where progress and messages go (default: stderr).
    connect_timeout_s : float
        Seconds to wait for the scheduler to answer.
    verify : bool
        Also check the crc32 of every file of every done run.
    order : str
        Submission order: "longest" first, "cheapest" first or "grid" (the spec's order).

    Returns
    -------
    SweepReport
        The records of all the spec's runs, the run ids computed and skipped, the damaged
        runs found and the elapsed time.

    Raises
    ------
    StorePathError
        For a bad store path or unreadable store files.
    StoreError
        When the store holds runs of contradicting parameters or is locked by another coordinator.
    ClusterUnreachable
        When the scheduler does not answer within connect_timeout_s.
    SweepInterrupted
        On SIGINT, after the running runs have checkpointed.
    SweepStorageError
        When a worker's write is refused (disk full, read-only, permission denied), after
        the running runs were asked to checkpoint; an OSError of a refused write of the
        coordinator itself (sweeps.store.is_storage_error) is raised as it is.
    ValueError
        For an unknown order.
    """
    import dask
    import distributed  # noqa: F401 - loads its config defaults before dask.config.set below

    if order not in RUN_ORDERS:
        raise ValueError(f"order: must be one of {', '.join(RUN_ORDERS)}, got {order!r}")
    path = Path(store if store is not None else spec.store)
    info = check_store(path, spec)  # refuse before taking the lock or starting anything
    t0 = time.monotonic()
    points = spec.points()
    own_client = own_cluster = None
    if client is None and scheduler:
        own_client = client = connect(scheduler, connect_timeout_s, workers)
    try:
        with _store.StoreLock(path):
            try:
                variables = probe_series_variables(points[0].params.to_dict(), runner)
            except Exception as err:  # noqa: BLE001 - fall back to what the store has, or the documented list
                logging.getLogger(__name__).warning("probing the series variables failed (%s)", err)
                variables = info["series_variables"] if info is not None else CONTRACT_VARIABLES
            cells = _store.prepare_store(path, spec, variables, code_version())
            records = {p.run_id: _store.read_status(path, p.run_id) for p in points}
            damaged = {}
            for p in points:  # a done run is done only while its files are intact (store.check_run_files)
                record = records[p.run_id]
                if record and record.get("status") == "done":
                    problems = _store.check_run_files(path, record, verify)
                    if problems:
                        records[p.run_id] = _store.mark_damaged(path, record, problems)
                        damaged[p.run_id] = problems
            todo = [p for p in points if not (records[p.run_id] and records[p.run_id].get("status") == "done")]
            todo_ids = {p.run_id for p in todo}
            stored_variables = _store.read_store_info(path)["series_variables"]
            for p in todo:  # what an earlier attempt left (partial or damaged chunks) is never read back
                _store.clear_run_data(path, p.run_id, cells[p.key], stored_variables)
            report = SweepReport(store=path, total=len(points), records=records, damaged=damaged,
                                 skipped=[p.run_id for p in points if p.run_id not in todo_ids])
            if todo:
                if client is None:
                    if runner == DEFAULT_RUNNER:  # before the workers: they load from the cache what this compiles
                        report.warm_up = warm_up_once({p.params.protocol for p in todo})
                    allowed = spec.max_worker_losses + DASK_RETRY_SLACK
                    with dask.config.set({"distributed.scheduler.allowed-failures": allowed}), sigint_ignored():
                        own_cluster = make_local_cluster(workers)  # its worker processes inherit SIGINT ignored
                    own_client = client = client_of(own_cluster)
                compute(spec, path, _in_order(todo, order), cells, client, runner, report, progress, console)
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
    report.elapsed_s = time.monotonic() - t0
    return report


def check_store(path: Path, spec: SweepSpec, probe: bool = False) -> dict | None:
    """What a sweep refuses before it takes the store's lock, also with --dry-run; leaves nothing.

    Parameters
    ----------
    path : pathlib.Path
        The store.
    spec : SweepSpec
        The sweep that would write into it.
    probe : bool
        The dry run, which takes no lock: a store that does not exist yet must be creatable
        where the lock would create it; a folder is made there and removed at once.

    Returns
    -------
    dict or None
        The store's attributes; None: no store there yet.

    Raises
    ------
    StorePathError
        A file, under a file, not writable, an unreadable zarr.json.
    StoreError
        Not a sweep store, or parameters that contradict the store's.
    """
    _store.check_store_path(path)
    if probe and not path.exists():
        parent = next(p for p in path.parents if p.exists())
        try:
            os.rmdir(tempfile.mkdtemp(dir=parent, prefix=".granjam-dry-run-"))
        except OSError as err:  # what the lock would meet: StoreLock says the same
            raise _store.StorePathError(f"store {path}: cannot be created or locked ({err.strerror or err}); "
                                        "name another --store") from None
    info = _store.read_store_info(path)
    if info is not None:
        _store.check_compatible(info, spec)
    return info


def _in_order(todo: list, order: str) -> list:
    """The runs to do in submission order (granjam.cost.run_order on their estimated core-seconds)."""
    costs = [cost for _, cost in expected_costs(todo)]
    return [todo[i] for i in run_order(costs, order)]


# --------------------------------------------------------------------------- CLI


def _estimate(spec, args, console) -> bool:
    """Print the cost estimate (sweeps/estimate.py): per run and in total with --dry-run
    (then True: nothing else is done), one line at the start of a real sweep."""
    from rich.console import Console

    from sweeps.estimate import estimate_spec, run_table, summary_line

    est = estimate_spec(spec, args.workers or os.cpu_count() or 1, store=args.store, order=args.order,
                        local=not args.scheduler)
    if args.dry_run:
        out = Console(width=None if console.is_terminal else 160)
        out.print(run_table(est))
        out.print(summary_line(est), highlight=False, soft_wrap=True)
        return True
    Console().print(summary_line(est), highlight=False, soft_wrap=True)  # stdout: stderr ends with one message line
    return False


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.run",
        description="Run a granjam sweep: one Dask task per (delta, x_s, seed) not yet done in the store; "
        "re-running resumes, a larger grid extends the store. Exit codes: 0 all runs done, 1 some runs failed, "
        "2 bad input, 3 store conflict, 4 cluster unreachable, 5 storage error (a write refused: disk full, "
        "read-only, permission denied), 130 interrupted.",
    )
    parser.add_argument("spec", nargs="?", help="sweep spec (TOML); default: the embedded sweeps/default.toml")
    parser.add_argument("--store", help="store path (default: [sweep] store of the spec)")
    parser.add_argument("--workers", type=int,
                        help="LocalCluster worker processes (default: one per core); with --scheduler: wait for "
                        "this many")
    parser.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://127.0.0.1:8786")
    parser.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S,
                        help=f"seconds to wait for --scheduler to answer (default {CONNECT_TIMEOUT_S:g}); "
                        "then exit code 4")
    parser.add_argument("--verify", action="store_true", help="check the crc32 of every file of every done run (sizes, "
                        "and the crc32 of the series chunks, are always checked)")
    parser.add_argument("--order", choices=RUN_ORDERS, default="longest",
                        help="submission order of the runs by estimated cost: longest first (default: the shortest "
                        "wall time), cheapest first (whole results earliest, for a study run in pieces) or grid "
                        "(the spec's order)")
    parser.add_argument("--no-progress", action="store_true", help="no live progress display")
    parser.add_argument("--no-report", action="store_true",
                        help="do not write the report (python -m sweeps.report) at the end")
    parser.add_argument("--dry-run", action="store_true", help="validate the spec, print each run's estimated steps "
                        "and core-seconds, the total and the wall time for the workers; create nothing")
    parser.add_argument("--force", action="store_true",
                        help="lift the spec limits (particles, seeds, runs, samples per run, estimated core-hours: "
                        "sweeps.spec.SpecLimits, [sweep] limits) for a sweep larger than any study asks; "
                        "every other check stays")
    parser.add_argument("--runner", default=DEFAULT_RUNNER, help=argparse.SUPPRESS)
    add_version_argument(parser)
    return parser


def main(argv=None) -> int:
    """The CLI; exit codes: 0 all runs done, 1 some runs failed, 2 bad input, 3 store conflict,
    4 cluster unreachable, 5 storage error, 130 interrupted (docs/guide/running.md "Exit codes")."""
    parser = build_parser()
    args = parser.parse_args(argv)
    from rich.console import Console

    console = Console(stderr=True)
    try:
        with sigterm_stops():
            return _main(args, console)
    except KeyboardInterrupt:  # before or after the compute loop (the loop itself raises SweepInterrupted)
        say(console, "interrupted", "bold yellow", "finished runs are kept in the store and the lock is released; "
            "run the same command again to resume")
        return 130


def _main(args, console) -> int:
    try:
        spec = load_spec(args.spec, enforce_limits=not args.force)
    except SpecError as err:
        say(console, "invalid spec", "bold red", str(err))
        return 2
    if args.workers is not None and args.workers < 1:
        say(console, "error", "bold red", f"--workers: must be >= 1, got {args.workers}")
        return 2
    if not args.connect_timeout > 0:
        say(console, "error", "bold red", f"--connect-timeout: must be > 0 seconds, got {args.connect_timeout}")
        return 2
    for note in spec.notes:
        say(console, "note", "bold", note)
    store_path = Path(args.store if args.store is not None else spec.store)
    try:
        if args.dry_run:
            check_store(store_path, spec, probe=True)  # refused as the real sweep would refuse it (exit 2, 3)
        if _estimate(spec, args, console):
            return 0
        sweep_kwargs = dict(store=args.store, scheduler=args.scheduler, workers=args.workers, runner=args.runner,
                            progress=not args.no_progress, console=console, connect_timeout_s=args.connect_timeout,
                            verify=args.verify, order=args.order)
        if spec.x_s_refine is not None:
            from sweeps.refine import run_refined

            spec, report = run_refined(spec, run_sweep, **sweep_kwargs)
        else:
            report = run_sweep(spec, **sweep_kwargs)
    except _store.StorePathError as err:
        say(console, "bad input", "bold red", str(err))
        return 2
    except ValueError as err:  # a malformed --scheduler address
        say(console, "error", "bold red", str(err))
        return 2
    except _store.StoreError as err:
        say(console, "refused", "bold red", str(err))
        return 3
    except ClusterUnreachable as err:
        say(console, "cluster unreachable", "bold red", str(err))
        return 4
    except SweepStorageError as stop:
        say(console, "storage error", "bold red",
            f"{stop}; {stop.report.done}/{stop.report.total} runs done and kept, {stop.checkpointed} running run(s) "
            f"checkpointed, lock released; free space or make the store writable, then run the same command again "
            f"to resume (store {stop.report.store})")
        return 5
    except _store.StorageError as err:  # the store's lock file refused (sweeps.lock): nothing was written yet
        say(console, "storage error", "bold red", f"{err}; the runs already stored are kept; free space or make the "
            "store writable, then run the same command again")
        return 5
    except OSError as err:  # a refused write of the coordinator: the template, a status record, the refinement record
        if not _store.is_storage_error(err):
            raise
        say(console, "storage error", "bold red", f"{_store.StorageError(err, store_path)}; the runs already stored "
            "are kept; free space or make the store writable, then run the same command again")
        return 5
    except SweepInterrupted as stop:
        done = stop.report.done
        busy = f", {stop.unsettled} still running (they resume from their last checkpoint)" if stop.unsettled else ""
        say(console, "interrupted", "bold yellow",
            f"{done}/{stop.report.total} runs done and kept, {stop.checkpointed} running run(s) checkpointed{busy}, "
            f"lock released; run the same command again to resume (store {stop.report.store})")
        return 130
    from rich.console import Console

    table, failures = summary_table(spec, report)
    out = Console()
    out.print(table)
    if failures is not None:
        out.print(failures)
    for rid, problems in report.damaged.items():
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        say(console, "damaged", "bold yellow", f"{problems[0]}{more}; run {rid} recomputed")
    of_them = f" ({len(report.damaged)} of them damaged)" if report.damaged else ""
    out.print(f"{len(report.computed)} run(s) computed{of_them}, {len(report.skipped)} already done, "
              f"in {hms(report.elapsed_s)}{cpu_text(report)}", highlight=False, markup=False, soft_wrap=True)
    if not args.no_report:
        from sweeps.report import write_report

        try:
            index = write_report(report.store)
            out.print(f"report: {index}", highlight=False, markup=False, soft_wrap=True)
        except Exception as err:  # noqa: BLE001 - the sweep's data is safe; say why the report is missing
            say(console, "report not written", "bold yellow", f"{type(err).__name__}: {err}")
    return 0 if report.ok else 1


__all__ = ["CONNECT_TIMEOUT_S", "CONTRACT_VARIABLES", "DASK_RETRY_SLACK", "STOP_GRACE_S", "WARM_UP_TIMEOUT_S",
           "WORKER_ENV", "ClusterUnreachable", "Progress", "SweepInterrupted", "SweepReport", "SweepStorageError",
           "build_parser", "check_store", "connect", "main", "make_local_cluster", "run_sweep", "summary_table",
           "warm_up_once"]


if __name__ == "__main__":
    sys.exit(main())
