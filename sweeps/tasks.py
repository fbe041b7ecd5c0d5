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

import numpy as np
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
    extra = [f"{name}={getattr(err, name)!r}" for name in ("phase", "step", "phi") if getattr(err, name, None) is not None]
    return reason + (f" ({', '.join(extra)})" if extra else "")


def execute_run(task: RunTask) -> dict:
    """Run one sweep point end to end and return its status record (also written to the store).

    Exceptions of the protocol (SimulationError, ParameterError, anything else) are caught
    and recorded as status "failed" with the reason; only the loss of the process (worker
    death) makes the scheduler retry the task, which then resumes from its checkpoint.
    """
    from granjam.params import RunParams
    from granjam.protocol import RunInterrupted

    t_start = time.time()
    host, pid = socket.gethostname(), os.getpid()
    base = {"run_id": task.run_id, "delta": task.params["delta"], "x_s": task.params["x_s"], "seed": task.params["seed"], "params": task.params, "host": host, "pid": pid}
    if _store.stop_path(task.store, task.invocation).exists():  # the coordinator was interrupted before this run started
        return {**base, "status": "not started", "reason": "the sweep was interrupted"}
    losses = worker_losses(task)
    if losses > task.max_worker_losses:
        record = {**base, "status": "failed", "worker_losses": losses, "started": _dt_iso(t_start), "finished": _store.now_iso(),
                  "reason": f"worker lost {losses} time(s) while running it (max_worker_losses = {task.max_worker_losses})"}
        _store.write_json_atomic(_store.status_path(task.store, task.run_id), record)
        _store.running_path(task.store, task.run_id).unlink(missing_ok=True)
        return record
    running = {"pid": pid, "host": host, "started": _store.now_iso(), "phase": None, "phi": None, "fraction": 0.0,
               "updated": _store.now_iso(), "last_checkpoint": None, "invocation": task.invocation, "attempt": losses + 1}
    _store.write_json_atomic(_store.running_path(task.store, task.run_id), running)
    _log_event({"run_id": task.run_id, "event": "start", "fraction": 0.0})

    notes: list[str] = []  # checkpoints set aside (written into the run's status record)
    resume = usable_checkpoint(task, notes)
    checkpoints = {"n": 0}

    def checkpoint(state):
        _store.save_checkpoint(task.store, task.run_id, state)
        checkpoints["n"] += 1
        running.update(last_checkpoint=_store.now_iso(), updated=_store.now_iso())
        _write_running()

    last = {"t": 0.0, "written": time.monotonic()}

    def _write_running():
        try:
            _store.write_json_atomic(_store.running_path(task.store, task.run_id), running)
        except OSError:
            pass  # only the status display misses an update

    def progress(phase, phi, fraction):
        now = time.monotonic()
        if now - last["t"] >= PROGRESS_INTERVAL_S:
            last["t"] = now
            _log_event({"run_id": task.run_id, "event": "progress", "phase": phase, "phi": float(phi), "fraction": float(fraction)})
        running.update(phase=phase, phi=float(phi), fraction=float(fraction))
        if now - last["written"] >= RUNNING_INTERVAL_S:
            last["written"] = now
            running["updated"] = _store.now_iso()
            _write_running()

    stop_file = _store.stop_path(task.store, task.invocation)
    asked = {"t": 0.0, "stop": False}

    def stop():  # a look at the store's stop file at most every STOP_POLL_S
        now = time.monotonic()
        if not asked["stop"] and now - asked["t"] >= STOP_POLL_S:
            asked["t"], asked["stop"] = now, stop_file.exists()
        return asked["stop"]

    compiling = _CompileClock()
    try:
        run_protocol = _resolve(task.runner)
        params = RunParams.from_dict(task.params)
        cpu_start = time.thread_time()  # for a runner whose stats carry no cpu_s
        while True:
            try:
                with install_listener("numba:compiler_lock", compiling):
                    result = run_protocol(params, progress=progress, checkpoint=checkpoint,
                                          checkpoint_interval_s=task.checkpoint_interval_s, resume=resume, stop=stop)
                break
            except ValueError as err:  # "resume: ...": the checkpoint is not this run's (granjam.protocol)
                if resume is None or not str(err).startswith("resume:"):
                    raise
                notes.append(_set_aside(task, str(err).removeprefix("resume:").strip()))
                resume = None
    except RunInterrupted as err:  # the coordinator was interrupted: its last checkpoint stays, no status
        _store.running_path(task.store, task.run_id).unlink(missing_ok=True)
        _log_event({"run_id": task.run_id, "event": "end", "status": "interrupted"})
        return {**base, "status": "interrupted", "reason": str(err), "checkpoints_written": checkpoints["n"]}
    except Exception as err:  # noqa: BLE001 - every failure of a run is recorded, the sweep goes on
        if _store.is_storage_error(err):  # a checkpoint the disk refused: the sweep's storage failed, not the run
            raise  # (sweeps.run stops the sweep with exit code 5; the last checkpoint written stays)
        record = {
            **base,
            "status": "failed",
            "reason": _failure_reason(err),
            "traceback": traceback.format_exc(limit=8),
            "resumed": resume is not None,
            **({"notes": notes} if notes else {}),
            "started": _dt_iso(t_start),
            "finished": _store.now_iso(),
        }
        _store.write_json_atomic(_store.status_path(task.store, task.run_id), record)
        _store.running_path(task.store, task.run_id).unlink(missing_ok=True)
        _log_event({"run_id": task.run_id, "event": "end", "status": "failed"})
        return record

    cpu_end = time.thread_time()
    t_io = time.perf_counter()
    missing = _store.write_run_series(task.store, task.cell, result.series, task.phi_step)
    _store.write_configurations(task.store, task.run_id, result.configs)
    _store.write_fine_series(task.store, task.run_id, getattr(result, "fine", None))
    stats = dict(result.stats)
    compile_s = compiling.duration if compiling.done else 0.0
    if stats.get("wall_s") is not None:
        stats["wall_s"] = max(0.0, stats["wall_s"] - compile_s)  # compute time only: compile_s is apart
    # CPU seconds of the run's own thread: a task runs on one thread, the worker's others are Dask's (comm,
    # heartbeats, profiler), which process_time would add; earlier attempts are counted through the
    # checkpoint (granjam.protocol's cpu_s); compilation is apart as for wall_s
    cpu_s = stats.get("cpu_s")
    stats["cpu_s"] = max(0.0, float(cpu_end - cpu_start if cpu_s is None else cpu_s) - compiling.cpu_s)
    bracket = _bracket(params, result.series)
    record = {
        **base,
        **{k: stats.get(k) for k in ("steps", "dt", "wall_s", "cpu_s", "particle_steps", "rebuilds", "code_version",
                                     "n_large", "n_small", "x_s_realised")},
        # quasi-static runs: the minimiser's counts (benchmarks/qs_cost_table.py calibrates granjam.cost on them)
        # and its longest minimisation, where a run's time often goes
        **{k: stats[k] for k in ("minimizations", "fire_steps", "bisection_points", "fire_steps_longest",
                                 "phi_longest_minimization") if k in stats},
        "compile_s": compile_s,
        "status": "done",
        "reason": "",
        "resumed": resume is not None,
        **({"notes": notes} if notes else {}),
        "checkpoints_written": checkpoints["n"],
        "unstored_variables": missing,
        "configurations": [f"{c.branch}/{c.label}@{c.phi:.4f}" for c in result.configs],
        "bracket": bracket,  # does the unloading branch start jammed and end unjammed?
        "write_s": None,
        "started": _dt_iso(t_start),
        "finished": _store.now_iso(),
    }
    stored = [name for name in result.series.data_vars if name not in missing]
    record["files"] = _store.digests(task.store, _store.run_files(task.store, task.run_id, task.cell, stored))  # {file: [size, crc32]}
    record["write_s"] = time.perf_counter() - t_io
    _store.write_json_atomic(_store.status_path(task.store, task.run_id), record)  # last: the run is done
    _store.remove_checkpoint(task.store, task.run_id)
    _store.running_path(task.store, task.run_id).unlink(missing_ok=True)
    _log_event({"run_id": task.run_id, "event": "end", "status": "done"})
    return record


#: what granjam.protocol's from_checkpoint reads from every checkpoint (older ones included)
CHECKPOINT_KEYS = ("params", "pos", "vel", "force", "radius", "species", "ids", "box_state", "counters", "phase",
                   "segment", "relax_time", "energy_in", "best_drop", "wall_s", "slow_intervals", "n_configs")
#: what it reads per kept configuration (config<c>/<name>, and previous/<name> where previous_fractions is)
CONFIG_KEYS = ("label", "branch", "phi", "box", "pos", "radius", "species", "q6")
#: arrays of a checkpoint whose every value must be finite (a NaN or inf state cannot go on)
FINITE_KEYS = ("pos", "vel", "force", "radius", "box_state")


def checkpoint_problem(saved: dict) -> str:
    """Why a checkpoint (dict of arrays, granjam.protocol's format) cannot resume a run; "" when it can.

    Checks the keys from_checkpoint reads (series/<v>, fine/<v> of the protocol's variables,
    each kept configuration) and that the state (positions, velocities, forces, radii, box)
    is finite. Whether it is this run's checkpoint (its parameters) is from_checkpoint's own
    check, which raises ValueError("resume: ...").
    """
    from granjam.protocol import FINE_VARS, SERIES_VARS

    keys = list(CHECKPOINT_KEYS) + [f"series/{v}" for v in SERIES_VARS] + [f"fine/{v}" for v in FINE_VARS]
    try:
        keys += [f"config{c}/{name}" for c in range(int(saved["n_configs"])) for name in CONFIG_KEYS]
    except (KeyError, TypeError, ValueError):
        pass  # n_configs itself is missing or not a number: named below
    if "previous_fractions" in saved:
        keys += [f"previous/{name}" for name in CONFIG_KEYS]
    if any(k.startswith("inside/") for k in saved):  # written inside a minimisation (quasi-static runs)
        keys += ["inside/finished", "inside/now/fire_params", "inside/now/fire_count"]
        try:
            keys += [f"inside/{i}/steps" for i in range(int(saved["inside/finished"]))]
        except (KeyError, TypeError, ValueError):
            pass
    missing = [k for k in keys if k not in saved]
    if missing:
        return f"misses {len(missing)} key(s): {', '.join(missing[:6])}{', ...' if len(missing) > 6 else ''}"
    for name in FINITE_KEYS:
        try:
            values = np.asarray(saved[name], dtype=np.float64)
        except (TypeError, ValueError):
            return f"{name} is not numeric"
        if not np.isfinite(values).all():
            return f"{name} holds {int(np.size(values) - np.isfinite(values).sum())} NaN or inf value(s)"
    return ""


def usable_checkpoint(task: RunTask, notes: list[str]) -> dict | None:
    """The run's checkpoint to resume from, or None: none, or set aside (unreadable, or
    checkpoint_problem), then with a note in `notes`."""
    file = _store.checkpoint_path(task.store, task.run_id)
    if not file.exists():
        return None
    saved = _store.load_checkpoint(task.store, task.run_id)
    problem = "not a readable .npz archive" if saved is None else checkpoint_problem(saved)
    if not problem:
        return saved
    notes.append(_set_aside(task, problem))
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

    return dt.datetime.fromtimestamp(t, dt.timezone.utc).isoformat(timespec="seconds")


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

    return {"pid": os.getpid(), "host": socket.gethostname(), "numba_threads": numba.config.NUMBA_NUM_THREADS, "omp": os.environ.get("OMP_NUM_THREADS")}


__all__ = ["RunTask", "execute_run", "probe_series_variables", "DEFAULT_RUNNER", "PROGRESS_TOPIC"]
