"""`python -m sweeps.run [SPEC] [--store PATH] [--workers N] [--scheduler ADDRESS] [--order ORDER]`: run a sweep.

The coordinator (this process) validates the spec, takes the store's lock, writes or
extends the store template, submits one Dask task per run that is not done yet (longest
estimated first unless --order says otherwise), shows
progress while the results come in and prints a summary. Workers write each run's data
themselves (sweeps.tasks.execute_run). Exit code 0 only if every run of the spec is done;
a write that the filesystem refuses (disk full, read-only, permission denied: a storage
error) stops the sweep as an interrupt does, with exit code 5.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from granjam.cost import RUN_ORDERS, CostModelError, estimate_run, run_order
from granjam.protocol import SERIES_VARS
from granjam.provenance import add_version_argument, code_version
from sweeps import attributes as _attributes
from sweeps import store as _store
from sweeps.spec import SpecError, SweepSpec, load_spec
from sweeps.tasks import DEFAULT_RUNNER, PROGRESS_TOPIC, RunTask, execute_run, probe_series_variables

#: environment of LocalCluster workers: one single-threaded process per core
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: series the protocol returns (granjam.protocol.SERIES_VARS), used only if probing a new store fails
CONTRACT_VARIABLES = list(SERIES_VARS)


@dataclass
class SweepReport:
    """Outcome of one invocation: records of all the spec's runs and what this invocation did."""

    store: Path
    total: int
    records: dict  # run_id -> status record (None when missing)
    computed: list = field(default_factory=list)  # run ids submitted by this invocation
    skipped: list = field(default_factory=list)  # run ids already done
    damaged: dict = field(default_factory=dict)  # run id -> problems of done runs found damaged (recomputed)
    elapsed_s: float = 0.0
    warm_up: object = None  # sweeps.kernels.WarmUp of the kernel warm-up before the workers started, if any

    @property
    def done(self) -> int:
        return sum(1 for r in self.records.values() if r and r.get("status") == "done")

    @property
    def failed(self) -> int:
        return sum(1 for r in self.records.values() if r and r.get("status") == "failed")

    @property
    def ok(self) -> bool:
        return self.done == self.total


# --------------------------------------------------------------------------- progress display


class Progress:
    """Live counts of a sweep (done / running / failed of total, elapsed, ETA).

    Fed by the workers' progress events (topic PROGRESS_TOPIC) and by completed futures.
    On a terminal it is a rich live panel; otherwise a line every `interval_s`.

    expected : [(run_id, seconds)] of the runs to do in submission order, the cost model's
    core-seconds (None for a run without one); workers : how many run at once. The ETA is
    the wall time of the runs left on the workers (granjam.cost.makespan_s): a running run
    counts for what it still needs (sweeps.estimate.run_remaining_s), a queued one for its
    expected seconds, both scaled by the measured speed (wall time of the runs finished so
    far over their estimate) once one has finished. Without any cost model it extrapolates
    the elapsed time over the progress made.
    """

    def __init__(self, total: int, already_done: int, console=None, enabled: bool = True, interval_s: float = 10.0,
                 expected=None, workers: int = 1):
        from rich.console import Console

        self.total = total
        self.done = already_done
        self.done_before = already_done
        self.failed = 0
        self.fractions: dict[str, float] = {}
        self.t0 = time.monotonic()
        known = [s for _, s in (expected or []) if s is not None]
        fill = sum(known) / len(known) if known else None  # a run without a cost model: the mean of those with one
        self.expected = {rid: (s if s is not None else fill) for rid, s in (expected or [])} if known else {}
        self.queue = [rid for rid, _ in (expected or [])]
        self.workers = max(1, int(workers))
        self.started: dict[str, float] = {}
        self.ended: set[str] = set()
        self.measured_s = self.modelled_s = 0.0
        self.console = console or Console(stderr=True)
        self.enabled = enabled
        self.interval_s = interval_s
        self._live = None
        self._stop = threading.Event()
        self._thread = None
        self._lock = threading.Lock()

    def on_event(self, event) -> None:
        _, msg = event
        with self._lock:
            if msg.get("event") == "end":
                self.fractions.pop(msg["run_id"], None)
            elif msg["run_id"] not in self.ended:
                self.started.setdefault(msg["run_id"], time.monotonic())
                self.fractions[msg["run_id"]] = float(msg.get("fraction", 0.0))

    def finished(self, run_id: str, status: str, record: dict | None = None) -> None:
        """A run's task ended with `status`; `record` (its status record) gives its wall time."""
        with self._lock:
            self.fractions.pop(run_id, None)
            self.ended.add(run_id)
            if status == "done":
                self.done += 1
            else:
                self.failed += 1
            wall = (record or {}).get("wall_s")
            if status == "done" and isinstance(wall, (int, float)) and self.expected.get(run_id):
                self.measured_s += float(wall)
                self.modelled_s += self.expected[run_id]

    def eta_s(self) -> float:
        """Wall seconds until the runs left are done (class docstring); NaN when nothing tells yet."""
        from granjam.cost import makespan_s
        from sweeps.estimate import run_remaining_s

        now = time.monotonic()
        with self._lock:
            fractions = dict(self.fractions)
            ended = set(self.ended)
            partial = sum(fractions.values())
            finished_now = self.done - self.done_before + self.failed + partial
            speed = self.measured_s / self.modelled_s if self.modelled_s > 0 else 1.0
        if not self.expected:
            elapsed = now - self.t0
            remaining = self.total - self.done - self.failed - partial
            return elapsed / finished_now * remaining if finished_now > 0.05 else float("nan")
        busy = [run_remaining_s(self.expected[rid] * speed, f, now - self.started.get(rid, now))
                for rid, f in fractions.items() if rid in self.expected]
        queued = [self.expected[rid] * speed for rid in self.queue if rid not in ended and rid not in fractions]
        return makespan_s(queued, max(self.workers, len(busy)), "grid", busy=busy)

    def line(self) -> str:
        with self._lock:
            running = len(self.fractions)
        elapsed = time.monotonic() - self.t0
        eta = self.eta_s()
        eta_s = "--" if eta != eta else _hms(eta)
        return f"runs: {self.done} done, {running} running, {self.failed} failed of {self.total}  elapsed {_hms(elapsed)}  ETA {eta_s}"

    def __rich__(self):
        from rich.progress_bar import ProgressBar
        from rich.table import Table

        grid = Table.grid(padding=(0, 1))
        grid.add_row(ProgressBar(total=max(self.total, 1), completed=self.done + self.failed, width=40), self.line())
        return grid

    def __enter__(self):
        if not self.enabled:
            return self
        if self.console.is_terminal:
            from rich.live import Live

            self._live = Live(self, console=self.console, refresh_per_second=2, transient=False)
            self._live.__enter__()
        else:
            self._thread = threading.Thread(target=self._ticker, daemon=True)
            self._thread.start()
        return self

    def _ticker(self):
        while not self._stop.wait(self.interval_s):
            self.console.print(self.line(), highlight=False, markup=False)

    def __exit__(self, *exc):
        self._stop.set()
        if self._live is not None:
            self._live.__exit__(*exc)
        elif self.enabled:
            self.console.print(self.line(), highlight=False, markup=False)


def _hms(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def summary_table(spec: SweepSpec, report: SweepReport):
    """A rich Table per (delta, x_s): runs done/failed/missing, mean wall time, particle-steps/s; then failures."""
    from rich.table import Table
    from rich.text import Text

    table = Table(title=Text(f"sweep {spec.name!r}: {report.done}/{report.total} done, {report.failed} failed  (store {report.store})"))
    for col in ("delta", "x_s", "done", "failed", "missing", "mean wall [s]", "particle-steps/s"):
        table.add_column(col, justify="right")
    failures = []
    by_point = {}
    for point in spec.points():
        by_point.setdefault((point.delta, point.x_s), []).append(report.records.get(point.run_id))
    for (delta, x_s), records in by_point.items():
        done = [r for r in records if r and r.get("status") == "done"]
        failed = [r for r in records if r and r.get("status") == "failed"]
        failures += failed
        wall = sum(r.get("wall_s") or 0.0 for r in done)
        psteps = sum(r.get("particle_steps") or 0 for r in done)
        table.add_row(
            f"{delta:g}", f"{x_s:g}", str(len(done)), str(len(failed)), str(len(records) - len(done) - len(failed)),
            f"{wall / len(done):.1f}" if done else "-", f"{psteps / wall:.3g}" if wall > 0 else "-",
        )
    fail_table = None
    if failures:
        fail_table = Table(title="failed runs")
        for col in ("run_id", "delta", "x_s", "seed", "reason"):
            fail_table.add_column(col)
        for r in failures:
            fail_table.add_row(r["run_id"], f"{r['delta']:g}", f"{r['x_s']:g}", str(r["seed"]), Text(r.get("reason", "")))
    return table, fail_table


# --------------------------------------------------------------------------- coordinator


def make_local_cluster(workers: int | None = None):
    """LocalCluster of `workers` (default: one per core) single-threaded worker processes."""
    from distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")  # it takes another port and says which below
    # CRITICAL: the sweep says itself what went wrong (summary, status.json, one line and an exit
    # code); a worker's "Compute Failed" lines for a task that raised (a refused write) would not be one line
    return LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, env=dict(WORKER_ENV),
        dashboard_address=":8787", silence_logs=logging.CRITICAL,
    )


#: seconds to wait for a scheduler (--scheduler) to answer before exit code 4
CONNECT_TIMEOUT_S = 10.0
#: seconds an interrupted sweep waits for its running runs to checkpoint and stop
STOP_GRACE_S = 30.0
#: Dask's own retry allowance is this much above max_worker_losses, so the count that
#: decides is the sweep's (attempts that started, sweeps.tasks.worker_losses)
DASK_RETRY_SLACK = 10


class ClusterUnreachable(RuntimeError):
    """The Dask scheduler named with --scheduler did not answer (exit code 4)."""


class SweepStorageError(Exception):
    """A write of the sweep was refused by the filesystem (exit code 5): the coordinator's or a
    worker's (sweeps.store.STORAGE_ERRNOS). The sweep stopped as on an interrupt: runs done
    before are kept, running ones were asked to checkpoint. `report` holds what was done."""

    def __init__(self, report: "SweepReport", message: str, checkpointed: int, unsettled: int):
        self.report, self.checkpointed, self.unsettled = report, checkpointed, unsettled
        super().__init__(message)


class SweepInterrupted(Exception):
    """The sweep was interrupted (SIGINT); `report` holds what was done and what was checkpointed."""

    def __init__(self, report: "SweepReport", checkpointed: int, unsettled: int):
        self.report, self.checkpointed, self.unsettled = report, checkpointed, unsettled
        super().__init__("interrupted")


def connect(scheduler: str, timeout_s: float = CONNECT_TIMEOUT_S, workers: int | None = None):
    """A distributed.Client of the scheduler at `scheduler`; ClusterUnreachable after timeout_s."""
    from distributed import Client

    try:
        client = Client(scheduler, timeout=timeout_s)
    except ValueError as err:
        raise ValueError(f"--scheduler {scheduler}: not a scheduler address ({err}); e.g. tcp://127.0.0.1:8786") from None
    except (OSError, TimeoutError) as err:
        raise ClusterUnreachable(f"scheduler {scheduler}: no answer within {timeout_s:g} s ({type(err).__name__}: {err}); "
                                 "start it or name another with --scheduler") from None
    if workers:
        try:
            client.wait_for_workers(workers, timeout=max(timeout_s, 60.0))
        except TimeoutError:
            have = len(client.scheduler_info().get("workers", {}))
            client.close()
            raise ClusterUnreachable(f"scheduler {scheduler}: {have} worker(s) after {max(timeout_s, 60.0):g} s, --workers asked for {workers}") from None
    return client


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
                    with dask.config.set({"distributed.scheduler.allowed-failures": allowed}), _sigint_ignored():
                        own_cluster = make_local_cluster(workers)  # its worker processes inherit SIGINT ignored
                    own_client = client = _client_of(own_cluster)
                _compute(spec, path, _in_order(todo, order), cells, client, runner, report, progress, console)
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
    report.elapsed_s = time.monotonic() - t0
    return report


def check_store(path: Path, spec: SweepSpec, probe: bool = False) -> dict | None:
    """What a sweep refuses before it takes the store's lock, also with --dry-run; leaves nothing.

    Returns the store's attributes (None: no store there yet). Raises StorePathError (a
    file, under a file, not writable, unreadable zarr.json) and StoreError (not a sweep
    store, parameters that contradict the store's). probe (the dry run, which takes no
    lock): a store that does not exist yet must be creatable where the lock would create
    it; a folder is made there and removed at once.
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
    costs = [cost for _, cost in _expected(todo)]
    return [todo[i] for i in run_order(costs, order)]


def _expected(todo: list) -> list:
    """[(run_id, estimated core-seconds or None)] of these runs (granjam.cost.estimate_run)."""
    out = []
    for p in todo:
        try:
            out.append((p.run_id, estimate_run(p.params).core_s))
        except CostModelError:
            out.append((p.run_id, None))
    return out


#: protocol sets whose kernels this process has warmed up already (a refined sweep runs several rounds)
_WARMED: set = set()
#: seconds after which the warm-up subprocess is given up (the workers then compile for themselves)
WARM_UP_TIMEOUT_S = 1800.0


def warm_up_once(protocols, console=None):
    """Compile or load the Numba kernels of these protocols once, before a LocalCluster starts
    (sweeps.kernels.warm_up_kernels, in one subprocess with WORKER_ENV), and print one line
    on `console` (default: standard output, as the estimate line, so that standard error
    ends with the one message line): how long it took and whether it compiled. Skipped
    (None) when this process did it already; a failed warm-up is named on that line and the
    sweep goes on (each worker then compiles for itself). Returns the WarmUp, or None."""
    from rich.console import Console

    from sweeps.kernels import warm_up_kernels

    key = frozenset(protocols)
    if key in _WARMED:
        return None
    console = console or Console()
    try:
        warm = warm_up_kernels(key, env=WORKER_ENV, timeout_s=WARM_UP_TIMEOUT_S)
    except (RuntimeError, OSError, ValueError, subprocess.TimeoutExpired) as err:
        _say(console, "kernel warm-up failed", "bold yellow", f"{err}; each worker compiles the kernels itself")
        return None
    _WARMED.add(key)
    console.print(warm.line(), highlight=False, markup=False, soft_wrap=True)
    return warm


def _worker_count(client) -> int:
    """Threads of the client's workers (one run each), at least 1."""
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # noqa: BLE001 - only the ETA uses it
        return 1


def _client_of(cluster):
    from distributed import Client

    return Client(cluster)


#: set once a stop was requested (Ctrl-C or SIGTERM): a later SIGTERM does not cut the checkpointing short
_STOPPING = threading.Event()


class _sigterm_stops:
    """SIGTERM stops the CLI's sweep as a first Ctrl-C does (running runs checkpoint, exit
    130), main thread only. Why: a sweep started in the background by a script inherits
    SIGINT ignored, and batch schedulers send SIGTERM before they kill. A SIGTERM that
    arrives while a stop is under way is ignored (a second Ctrl-C still stops the wait)."""

    def __enter__(self):
        self.saved = None
        _STOPPING.clear()
        if threading.current_thread() is threading.main_thread():
            self.saved = signal.signal(signal.SIGTERM, self._handle)
        return self

    @staticmethod
    def _handle(signum, frame):
        if not _STOPPING.is_set():
            _STOPPING.set()
            raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self.saved is not None:
            signal.signal(signal.SIGTERM, self.saved)


class _sigint_ignored:
    """SIGINT ignored inside (main thread only): processes started here inherit it, so a
    Ctrl-C to the whole process group reaches the coordinator alone, which stops them."""

    def __enter__(self):
        self.saved = None
        if threading.current_thread() is threading.main_thread():
            self.saved = signal.signal(signal.SIGINT, signal.SIG_IGN)
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            signal.signal(signal.SIGINT, self.saved)


def _compute(spec, path, todo, cells, client, runner, report, progress, console) -> None:
    """Submit one task per run, handle results as they complete, update the display.

    On KeyboardInterrupt: ask the running tasks to checkpoint and stop (STORE/stop-<token>),
    wait up to STOP_GRACE_S for them, cancel the rest and raise SweepInterrupted.
    """
    from distributed import as_completed
    from distributed.client import FutureCancelledError

    display = Progress(report.total, report.total - len(todo), console=console, enabled=progress,
                       expected=_expected(todo), workers=_worker_count(client))
    link = getattr(client, "dashboard_link", None)
    if link:  # at start, whether or not progress is shown
        display.console.print(f"dask dashboard: {link}", highlight=False, markup=False)
    if progress:
        display.console.print(f"from another terminal: python -m sweeps.status {path}", highlight=False, markup=False, soft_wrap=True)
    client.subscribe_topic(PROGRESS_TOPIC, display.on_event)
    invocation = uuid.uuid4().hex[:12]
    futures, submitted = {}, []
    for rank, p in enumerate(todo):
        task = RunTask(
            store=str(path.resolve()), run_id=p.run_id, params=p.params.to_dict(), cell=cells[p.key],
            phi_step=spec.phi_step, checkpoint_interval_s=spec.checkpoint_interval_s, runner=runner,
            invocation=invocation, max_worker_losses=spec.max_worker_losses,
        )
        # a fresh key per invocation: a result still held from an earlier one is never reused
        # Dask runs higher priorities first; submission order alone is only a tie-break
        future = client.submit(execute_run, task, key=f"granjam-run-{p.run_id}-{invocation}", retries=0,
                               priority=len(todo) - rank)
        futures[future.key] = p
        submitted.append(future)
        report.computed.append(p.run_id)
    pending = set(submitted)
    stop_file = _store.stop_path(path, invocation)
    try:
        with display:
            try:
                for future in as_completed(submitted, raise_errors=False):
                    pending.discard(future)
                    p = futures[future.key]
                    try:
                        record = _collect(future, p, path, FutureCancelledError)
                    except OSError as err:
                        if not _store.is_storage_error(err):
                            raise
                        _storage_stop(err, p, stop_file, pending, futures, path, report, client)
                    report.records[p.run_id] = record
                    _record_coordinates(path, cells[p.key], p.run_id)
                    display.finished(p.run_id, record.get("status", "failed"), record)
            except KeyboardInterrupt:
                _STOPPING.set()
                stop_file.touch()
                checkpointed, unsettled = _settle(pending, futures, path, report, client)
                raise SweepInterrupted(report, checkpointed, unsettled) from None
    finally:
        try:
            stop_file.unlink(missing_ok=True)
        except OSError:  # a read-only store (EROFS even for a missing file): there is none to remove
            pass
        try:
            client.unsubscribe_topic(PROGRESS_TOPIC)
        except Exception:  # noqa: BLE001 - the client may be gone already
            pass


def _storage_stop(err: OSError, point, stop_file, pending, futures, path, report, client):
    """A write of run `point` (its worker's, or the coordinator's record of it) was refused:
    the storage of the sweep failed, not the run. Every other run would meet the same disk, so
    the sweep stops as on an interrupt (running runs checkpoint where they still can, queued
    ones do not start) and raises SweepStorageError; a rerun once the store is writable resumes."""
    error = _store.StorageError(err, path)
    try:
        _store.running_path(path, point.run_id).unlink(missing_ok=True)  # its attempt is over
        stop_file.touch()
    except OSError:  # a read-only store: the running tasks are cancelled, their last checkpoints stay
        pass
    checkpointed, unsettled = _settle(pending, futures, path, report, client)
    where = f"run {point.run_id} (delta={point.delta:g}, x_s={point.x_s:g}, seed={point.seed})"
    raise SweepStorageError(report, f"{error} while storing {where}", checkpointed, unsettled) from None


def _record_coordinates(path, cell, run_id: str) -> None:
    """Copy a finished run's status.json (the truth) into the store's per-run coordinates."""
    try:
        _attributes.write_run_coordinates(path, cell, run_id)
    except Exception as err:  # noqa: BLE001 - the run's data is safe; the next sweep on the store refreshes the copy
        logging.getLogger(__name__).warning("per-run coordinates of run %s not updated (%s: %s)", run_id, type(err).__name__, err)


def _settle(pending, futures, path, report, client) -> tuple[int, int]:
    """After a stop request: collect what the running tasks return within STOP_GRACE_S
    (done runs are kept, interrupted ones have checkpointed), cancel the others.
    Returns (checkpointed, unsettled): runs that stopped at a checkpoint, runs still busy."""
    from distributed import wait

    checkpointed = 0
    try:
        wait(list(pending), timeout=STOP_GRACE_S)
    except (TimeoutError, KeyboardInterrupt):  # a second Ctrl-C: stop waiting
        pass
    unsettled = 0
    for future in list(pending):
        p = futures[future.key]
        if future.status == "finished":
            record = future.result()
            if record.get("status") == "interrupted":
                checkpointed += 1
            elif record.get("status") in ("done", "failed"):
                report.records[p.run_id] = record
        elif future.status == "pending" and _store.running_path(path, p.run_id).exists():
            unsettled += 1
    client.cancel(list(pending), force=True)
    return checkpointed, unsettled


def _collect(future, point, path, cancelled_error) -> dict:
    """The status record of a finished future; a lost task (worker died too often) is recorded as failed."""
    if future.status == "finished":
        return future.result()
    try:
        err = future.exception()
    except cancelled_error as exc:
        err = exc
    if _store.is_storage_error(err):  # the worker could not write the run (sweeps.tasks): a storage error
        raise err
    reason = f"{type(err).__name__}: {err}"
    if type(err).__name__ == "KilledWorker":
        reason = f"worker lost too many times while running it ({err})"
    record = {
        "run_id": point.run_id, "delta": point.delta, "x_s": point.x_s, "seed": point.seed, "params": point.params.to_dict(),
        "status": "failed", "reason": reason, "finished": _store.now_iso(),
    }
    existing = _store.read_status(path, point.run_id)
    if existing and existing.get("status") == "done":
        return existing  # the worker wrote it before the task was lost
    _store.write_json_atomic(_store.status_path(path, point.run_id), record)
    return record


# --------------------------------------------------------------------------- CLI


def _say(console, label: str, style: str, message: str) -> None:
    """One line: a styled label, then the message as plain text (no rich markup: "[grid]" stays)."""
    from rich.text import Text

    console.print(Text.assemble((label + ":", style), " ", message), highlight=False, soft_wrap=True)


def _cpu_text(report: SweepReport) -> str:
    """", X core-hours of CPU (...)": the CPU time of the runs this invocation computed (cpu_s) and of its
    kernel compilation; "" when it computed none."""
    done = [report.records.get(rid) or {} for rid in report.computed]
    done = [r for r in done if r.get("status") == "done"]
    warm = report.warm_up
    compiled = warm.cpu_s if warm is not None and warm.cold else 0.0
    if not done and not compiled:
        return ""
    cpu = sum(float(r.get("cpu_s") if r.get("cpu_s") is not None else r.get("wall_s") or 0.0) for r in done)
    parts = [f"{len(done)} run(s)"] + ([f"{compiled:.0f} CPU-s compiling the kernels"] if compiled else [])
    return f"; {(cpu + compiled) / 3600:.3g} core-hours of CPU ({', '.join(parts)})"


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
    parser.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core); with --scheduler: wait for this many")
    parser.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://127.0.0.1:8786")
    parser.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S,
                        help=f"seconds to wait for --scheduler to answer (default {CONNECT_TIMEOUT_S:g}); then exit code 4")
    parser.add_argument("--verify", action="store_true", help="check the crc32 of every file of every done run (sizes, "
                        "and the crc32 of the series chunks, are always checked)")
    parser.add_argument("--order", choices=RUN_ORDERS, default="longest",
                        help="submission order of the runs by estimated cost: longest first (default: the shortest wall time), "
                        "cheapest first (whole results earliest, for a study run in pieces) or grid (the spec's order)")
    parser.add_argument("--no-progress", action="store_true", help="no live progress display")
    parser.add_argument("--no-report", action="store_true", help="do not write the report (python -m sweeps.report) at the end")
    parser.add_argument("--dry-run", action="store_true", help="validate the spec, print each run's estimated steps and "
                        "core-seconds, the total and the wall time for the workers; create nothing")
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
        with _sigterm_stops():
            return _main(args, console)
    except KeyboardInterrupt:  # before or after the compute loop (the loop itself raises SweepInterrupted)
        _say(console, "interrupted", "bold yellow", "finished runs are kept in the store and the lock is released; "
             "run the same command again to resume")
        return 130


def _main(args, console) -> int:
    try:
        spec = load_spec(args.spec, enforce_limits=not args.force)
    except SpecError as err:
        _say(console, "invalid spec", "bold red", str(err))
        return 2
    if args.workers is not None and args.workers < 1:
        _say(console, "error", "bold red", f"--workers: must be >= 1, got {args.workers}")
        return 2
    if not args.connect_timeout > 0:
        _say(console, "error", "bold red", f"--connect-timeout: must be > 0 seconds, got {args.connect_timeout}")
        return 2
    for note in spec.notes:
        _say(console, "note", "bold", note)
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
        _say(console, "bad input", "bold red", str(err))
        return 2
    except ValueError as err:  # a malformed --scheduler address
        _say(console, "error", "bold red", str(err))
        return 2
    except _store.StoreError as err:
        _say(console, "refused", "bold red", str(err))
        return 3
    except ClusterUnreachable as err:
        _say(console, "cluster unreachable", "bold red", str(err))
        return 4
    except SweepStorageError as stop:
        _say(console, "storage error", "bold red",
             f"{stop}; {stop.report.done}/{stop.report.total} runs done and kept, {stop.checkpointed} running run(s) "
             f"checkpointed, lock released; free space or make the store writable, then run the same command again "
             f"to resume (store {stop.report.store})")
        return 5
    except OSError as err:  # a refused write of the coordinator: the template, a status record, the refinement record
        if not _store.is_storage_error(err):
            raise
        _say(console, "storage error", "bold red", f"{_store.StorageError(err, store_path)}; the runs already stored "
             "are kept; free space or make the store writable, then run the same command again")
        return 5
    except SweepInterrupted as stop:
        done = stop.report.done
        busy = f", {stop.unsettled} still running (they resume from their last checkpoint)" if stop.unsettled else ""
        _say(console, "interrupted", "bold yellow",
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
        _say(console, "damaged", "bold yellow", f"{problems[0]}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else "")
             + f"; run {rid} recomputed")
    of_them = f" ({len(report.damaged)} of them damaged)" if report.damaged else ""
    out.print(f"{len(report.computed)} run(s) computed{of_them}, {len(report.skipped)} already done, "
              f"in {_hms(report.elapsed_s)}{_cpu_text(report)}", highlight=False, markup=False, soft_wrap=True)
    if not args.no_report:
        from sweeps.report import write_report

        try:
            index = write_report(report.store)
            out.print(f"report: {index}", highlight=False, markup=False, soft_wrap=True)
        except Exception as err:  # noqa: BLE001 - the sweep's data is safe; say why the report is missing
            _say(console, "report not written", "bold yellow", f"{type(err).__name__}: {err}")
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
