"""Functions that Dask workers execute (top level, so that they pickle by reference).

`execute_run` is one task of a sweep: it runs the protocol for one (delta, x_s, seed),
saves checkpoints beside the store, resumes from the last one when retried, and writes the
run's data itself — series chunks, then configurations, then the status file last — so a
finished run is durable even if the coordinator dies.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import socket
import time
import traceback
from dataclasses import dataclass

from numba.core.event import TimingListener, install_listener

from sweeps import store as _store

#: the protocol entry point a task calls (tests may name another with the same signature)
DEFAULT_RUNNER = "granjam.protocol:run_protocol"
PROGRESS_TOPIC = "granjam-sweep-progress"
PROGRESS_INTERVAL_S = 1.0
#: wall seconds between updates of runs/<run_id>/running.json (read by python -m sweeps.status)
RUNNING_INTERVAL_S = 10.0
#: how often a running task looks for its coordinator's stop request (STORE/stop-<invocation>)
STOP_POLL_S = 0.5


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one run (plain data, cheap to pickle)."""

    store: str
    run_id: str
    params: dict  # resolved RunParams.to_dict()
    cell: tuple[int, int, int]  # chunk index (delta, x_s, seed) in the store
    phi_step: float
    checkpoint_interval_s: float = 120.0
    runner: str = DEFAULT_RUNNER
    invocation: str = ""  # token of the coordinator's invocation (worker-loss count, stop requests)
    max_worker_losses: int = 3  # attempts of this invocation lost with their worker before the run is failed


class _CompileClock(TimingListener):
    """Wall seconds (`duration`, as TimingListener) and CPU seconds of this thread (`cpu_s`)
    spent inside Numba's compiler lock: compiling kernels or loading them from the cache."""

    cpu_s = 0.0

    def on_start(self, event):
        if self._depth == 0:
            self._cpu_start = time.thread_time()
        super().on_start(event)

    def on_end(self, event):
        super().on_end(event)
        if self._depth == 0:
            self.cpu_s += time.thread_time() - self._cpu_start


def _resolve(runner: str):
    module, _, name = runner.partition(":")
    return getattr(importlib.import_module(module), name)


def _log_event(msg: dict) -> None:
    try:
        from distributed import get_worker

        get_worker().log_event(PROGRESS_TOPIC, msg)
    except (ImportError, ValueError):
        pass  # not inside a dask worker


def _failure_reason(err: BaseException) -> str:
    reason = f"{type(err).__name__}: {err}"
    extra = [f"{name}={getattr(err, name)!r}" for name in ("phase", "step", "phi")
             if getattr(err, name, None) is not None]
    return reason + (f" ({', '.join(extra)})" if extra else "")


class _Attempt:
    """One attempt of a run on this worker: its running.json, progress events, checkpoints and
    the coordinator's stop requests (the callbacks run_protocol is given)."""

    def __init__(self, task: RunTask, host: str, pid: int, attempt: int):
        self.task = task
        self.resume = None  # the checkpoint (granjam.protocol.checkpoint.Checkpoint) the run goes on from
        self.checkpoints_written = 0
        self.running = {"pid": pid, "host": host, "started": _store.now_iso(), "phase": None, "phi": None,
                        "fraction": 0.0, "updated": _store.now_iso(), "last_checkpoint": None,
                        "invocation": task.invocation, "attempt": attempt}
        self._event_t = 0.0
        self._written_t = time.monotonic()
        self._stop_file = _store.stop_path(task.store, task.invocation)
        self._asked_t, self._stopping = 0.0, False
        _store.write_json_atomic(_store.running_path(task.store, task.run_id), self.running)
        _log_event({"run_id": task.run_id, "event": "start", "fraction": 0.0})

    def write_running(self) -> None:
        try:
            _store.write_json_atomic(_store.running_path(self.task.store, self.task.run_id), self.running)
        except OSError:
            pass  # only the status display misses an update

    def checkpoint(self, state: dict) -> None:
        _store.save_checkpoint(self.task.store, self.task.run_id, state)
        self.checkpoints_written += 1
        self.running.update(last_checkpoint=_store.now_iso(), updated=_store.now_iso())
        self.write_running()

    def progress(self, phase, phi, fraction) -> None:
        now = time.monotonic()
        if now - self._event_t >= PROGRESS_INTERVAL_S:
            self._event_t = now
            _log_event({"run_id": self.task.run_id, "event": "progress", "phase": phase, "phi": float(phi),
                        "fraction": float(fraction)})
        self.running.update(phase=phase, phi=float(phi), fraction=float(fraction))
        if now - self._written_t >= RUNNING_INTERVAL_S:
            self._written_t = now
            self.running["updated"] = _store.now_iso()
            self.write_running()

    def stop(self) -> bool:
        """Whether the coordinator asked to stop (a look at the store's stop file at most every STOP_POLL_S)."""
        now = time.monotonic()
        if not self._stopping and now - self._asked_t >= STOP_POLL_S:
            self._asked_t, self._stopping = now, self._stop_file.exists()
        return self._stopping

    def end(self, status: str) -> None:
        _store.running_path(self.task.store, self.task.run_id).unlink(missing_ok=True)
        _log_event({"run_id": self.task.run_id, "event": "end", "status": status})


def execute_run(task: RunTask) -> dict:
    """Run one sweep point end to end and return its status record (also written to the store).

    Exceptions of the protocol (SimulationError, ParameterError, anything else) are caught
    and recorded as status "failed" with the reason; only the loss of the process (worker
    death) makes the scheduler retry the task, which then resumes from its checkpoint.

    Parameters
    ----------
    task : RunTask
        The run and its store.

    Returns
    -------
    dict
        The run's status record (sweeps.store.RunStatus.to_dict; "not started" and
        "interrupted" records are returned only, not written).
    """
    from granjam.protocol import RunInterrupted

    t_start = time.time()
    host, pid = socket.gethostname(), os.getpid()
    base = {"run_id": task.run_id, "delta": task.params["delta"], "x_s": task.params["x_s"],
            "seed": task.params["seed"], "params": task.params, "host": host, "pid": pid}
    if _store.stop_path(task.store, task.invocation).exists():  # the coordinator was interrupted before it started
        return {**base, "status": "not started", "reason": "the sweep was interrupted"}
    losses = worker_losses(task)
    if losses > task.max_worker_losses:
        record = _write_status(task, {**base, "status": "failed", "worker_losses": losses, "started": _dt_iso(t_start),
                                      "finished": _store.now_iso(), "reason": f"worker lost {losses} time(s) while "
                                      f"running it (max_worker_losses = {task.max_worker_losses})"})
        _store.running_path(task.store, task.run_id).unlink(missing_ok=True)
        return record
    attempt = _Attempt(task, host, pid, losses + 1)
    notes: list[str] = []  # checkpoints set aside (written into the run's status record)
    attempt.resume = usable_checkpoint(task, notes)
    compiling = _CompileClock()
    cpu_start = time.thread_time()  # for a runner whose stats carry no cpu_s
    try:
        result = _run(task, attempt, notes, compiling)
    except RunInterrupted as err:  # the coordinator was interrupted: its last checkpoint stays, no status
        attempt.end("interrupted")
        return {**base, "status": "interrupted", "reason": str(err), "checkpoints_written": attempt.checkpoints_written}
    except Exception as err:  # noqa: BLE001 - every failure of a run is recorded, the sweep goes on
        if _store.is_storage_error(err):  # a checkpoint the disk refused: the sweep's storage failed, not the run
            raise  # (sweeps.run stops the sweep with exit code 5; the last checkpoint written stays)
        record = _write_status(task, {**base, "status": "failed", "reason": _failure_reason(err),
                                      "traceback": traceback.format_exc(limit=8), "resumed": attempt.resume is not None,
                                      **({"notes": notes} if notes else {}), "started": _dt_iso(t_start),
                                      "finished": _store.now_iso()})
        attempt.end("failed")
        return record
    record = _store_result(task, result, {**base, **_cost_fields(result.stats, compiling, cpu_start)},
                           resumed=attempt.resume is not None, notes=notes, checkpoints=attempt.checkpoints_written,
                           started=_dt_iso(t_start))
    _store.remove_checkpoint(task.store, task.run_id)
    attempt.end("done")
    return record


def _run(task: RunTask, attempt: _Attempt, notes: list[str], compiling: _CompileClock):
    """The runner's result, from attempt.resume; restarted from the beginning (attempt.resume None)
    when the checkpoint turns out not to be this run's ("resume: ..." from granjam.protocol)."""
    from granjam.params import RunParams

    run_protocol = _resolve(task.runner)
    params = RunParams.from_dict(task.params)
    while True:
        try:
            with install_listener("numba:compiler_lock", compiling):
                result = run_protocol(params, progress=attempt.progress, checkpoint=attempt.checkpoint,
                                      checkpoint_interval_s=task.checkpoint_interval_s, resume=attempt.resume,
                                      stop=attempt.stop)
            return result
        except ValueError as err:
            if attempt.resume is None or not str(err).startswith("resume:"):
                raise
            notes.append(_set_aside(task, str(err).removeprefix("resume:").strip()))
            attempt.resume = None


def _cost_fields(stats: dict, compiling: _CompileClock, cpu_start: float) -> dict:
    """The record's cost and bookkeeping fields from the run's stats, compilation apart."""
    cpu_end = time.thread_time()
    stats = dict(stats)
    compile_s = compiling.duration if compiling.done else 0.0
    if stats.get("wall_s") is not None:
        stats["wall_s"] = max(0.0, stats["wall_s"] - compile_s)  # compute time only: compile_s is apart
    # CPU seconds of the run's own thread: a task runs on one thread, the worker's others are Dask's (comm,
    # heartbeats, profiler), which process_time would add; earlier attempts are counted through the
    # checkpoint (granjam.protocol's cpu_s); compilation is apart as for wall_s
    cpu_s = stats.get("cpu_s")
    stats["cpu_s"] = max(0.0, float(cpu_end - cpu_start if cpu_s is None else cpu_s) - compiling.cpu_s)
    return {
        **{k: stats.get(k) for k in ("steps", "dt", "wall_s", "cpu_s", "particle_steps", "rebuilds", "code_version",
                                     "n_large", "n_small", "x_s_realised")},
        # quasi-static runs: the minimiser's counts (studies/calibration/qs_cost_table.py calibrates granjam.cost
        # on them) and its longest minimisation, where a run's time often goes
        **{k: stats[k] for k in ("minimizations", "fire_steps", "bisection_points", "fire_steps_longest",
                                 "phi_longest_minimization") if k in stats},
        "compile_s": compile_s,
    }


def _store_result(task: RunTask, result, fields: dict, resumed: bool, notes: list[str], checkpoints: int,
                  started: str) -> dict:
    """Write a finished run's series, configurations and fine series, then its status record (last:
    the run is done); returns the record."""
    from granjam.params import RunParams

    t_io = time.perf_counter()
    missing = _store.write_run_series(task.store, task.cell, result.series, task.phi_step)
    _store.write_configurations(task.store, task.run_id, result.configs)
    _store.write_fine_series(task.store, task.run_id, getattr(result, "fine", None))
    record = {
        **fields,
        "status": "done",
        "reason": "",
        "resumed": resumed,
        **({"notes": notes} if notes else {}),
        "checkpoints_written": checkpoints,
        "unstored_variables": missing,
        "configurations": [f"{c.branch}/{c.label}@{c.phi:.4f}" for c in result.configs],
        # does the unloading branch start jammed and end unjammed?
        "bracket": _bracket(RunParams.from_dict(task.params), result.series),
        "write_s": None,
        "started": started,
        "finished": _store.now_iso(),
    }
    stored = [name for name in result.series.data_vars if name not in missing]
    # {file: [size, crc32]}
    record["files"] = _store.digests(task.store, _store.run_files(task.store, task.run_id, task.cell, stored))
    record["write_s"] = time.perf_counter() - t_io
    return _write_status(task, record)


def _write_status(task: RunTask, record: dict) -> dict:
    """Validate a status record (sweeps.store.RunStatus), write it as the run's status.json, return it."""
    status = _store.RunStatus.from_dict(record, task.run_id)
    out = status.to_dict()
    _store.write_json_atomic(_store.status_path(task.store, task.run_id), out)
    return out


def usable_checkpoint(task: RunTask, notes: list[str]):
    """The run's checkpoint to resume from (granjam.protocol.checkpoint.Checkpoint), or None:
    none, or set aside (unreadable, or checkpoint.problem), then with a note in `notes`."""
    from granjam.protocol.checkpoint import Checkpoint, problem

    file = _store.checkpoint_path(task.store, task.run_id)
    if not file.exists():
        return None
    saved = _store.load_checkpoint(task.store, task.run_id)
    why = "not a readable .npz archive" if saved is None else problem(saved)
    if not why:
        try:
            return Checkpoint.from_dict(saved)
        except (KeyError, TypeError, ValueError, IndexError) as err:
            why = f"not a checkpoint of this layout ({type(err).__name__}: {err})"
    notes.append(_set_aside(task, why))
    return None


def _set_aside(task: RunTask, problem: str) -> str:
    """Set the run's checkpoint aside (sweeps.store.reject_checkpoint), log a warning, return the note."""
    moved = _store.reject_checkpoint(task.store, task.run_id)
    where = f"set aside as {moved.name}" if moved is not None else "gone already"
    note = f"checkpoint {_store.checkpoint_path(task.store, task.run_id).name} rejected ({problem}); {where}, " \
           "the run restarted from the beginning"
    logging.getLogger(__name__).warning("run %s: %s", task.run_id, note)
    return note


def worker_losses(task: RunTask) -> int:
    """Attempts of this run in this invocation that started and lost their worker.

    Each attempt writes runs/<run_id>/running.json with its number and removes it when it
    ends; one still there from the same invocation is an attempt whose process died. A
    run queued on a worker that died never wrote one, so it has lost nothing.
    """
    try:
        previous = json.loads(_store.running_path(task.store, task.run_id).read_text())
    except (OSError, ValueError):
        return 0
    if not isinstance(previous, dict) or previous.get("invocation") != task.invocation:
        return 0
    return int(previous.get("attempt", 0))


def _bracket(params, series) -> dict:
    """granjam.analysis.jamming.bracket_check of the run's unloading branch."""
    from granjam.analysis.jamming import bracket_check

    try:
        unload = series.sel(branch="unload")
        n_large, n_small = params.counts
        return bracket_check(unload.phi.values, unload["n_L"].values, unload["n_S"].values,
                             n_large / params.n, n_small / params.n)
    except (KeyError, ValueError) as err:  # a runner without n_L / n_S
        return {"brackets": None, "reason": f"not checked: {type(err).__name__}: {err}"}


def _dt_iso(t: float) -> str:
    import datetime as dt

    return dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="seconds")


def probe_series_variables(params: dict, runner: str = DEFAULT_RUNNER) -> list[str]:
    """Names of the scalar series the protocol returns, from a tiny run (new stores only).

    Uses the list the protocol module declares (SERIES_VARS) when it has one.
    """
    from granjam.params import RunParams

    module, _, _ = runner.partition(":")
    declared = getattr(importlib.import_module(module), "SERIES_VARS", None)
    if declared:
        return list(declared)
    p = RunParams.from_dict(params)
    small = p.replace(phi_step=max(p.phi_step, (p.phi_max - p.phi_0) / 4))
    result = _resolve(runner)(small)
    return [name for name in result.series.data_vars]


def worker_environment() -> dict:
    """Settings a worker reports (used by tests and the summary)."""
    import numba

    return {"pid": os.getpid(), "host": socket.gethostname(), "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "omp": os.environ.get("OMP_NUM_THREADS")}


__all__ = ["RunTask", "execute_run", "probe_series_variables", "DEFAULT_RUNNER", "PROGRESS_TOPIC"]
