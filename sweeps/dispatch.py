"""The compute loop of a sweep: one Dask task per run to do, the results as they come in,
and the stop on an interrupt or a refused write.

sweeps.run.run_sweep decides what to run and on which cluster; compute() submits the runs
(sweeps.tasks.execute_run on the workers, which write each run's data themselves), feeds
the progress display and records what each task returned. On a stop request the running
runs are asked to checkpoint (STORE/stop-<token>) and given STOP_GRACE_S to do so.
"""

from __future__ import annotations

import logging
import uuid

from granjam.cost import CostModelError, estimate_run
from sweeps import store as _store
from sweeps.dask_cluster import worker_count
from sweeps.progress import Progress
from sweeps.signals import STOPPING
from sweeps.tasks import PROGRESS_TOPIC, RunTask, execute_run

#: seconds an interrupted sweep waits for its running runs to checkpoint and stop
STOP_GRACE_S = 30.0


class SweepStorageError(Exception):
    """A write of the sweep was refused by the filesystem (exit code 5): the coordinator's or a
    worker's (sweeps.store.STORAGE_ERRNOS). The sweep stopped as on an interrupt: runs done
    before are kept, running ones were asked to checkpoint. `report` (a sweeps.run.SweepReport)
    holds what was done."""

    def __init__(self, report, message: str, checkpointed: int, unsettled: int):
        self.report, self.checkpointed, self.unsettled = report, checkpointed, unsettled
        super().__init__(message)


class SweepInterrupted(Exception):
    """The sweep was interrupted (SIGINT); `report` (a sweeps.run.SweepReport) holds what was done
    and what was checkpointed."""

    def __init__(self, report, checkpointed: int, unsettled: int):
        self.report, self.checkpointed, self.unsettled = report, checkpointed, unsettled
        super().__init__("interrupted")


def expected_costs(todo: list) -> list:
    """[(run_id, estimated core-seconds or None)] of these runs (granjam.cost.estimate_run)."""
    out = []
    for p in todo:
        try:
            out.append((p.run_id, estimate_run(p.params).core_s))
        except CostModelError:
            out.append((p.run_id, None))
    return out


def compute(spec, path, todo, cells, client, runner, report, progress, console) -> None:
    """Submit one task per run, handle results as they complete, update the display.

    On KeyboardInterrupt: ask the running tasks to checkpoint and stop (STORE/stop-<token>),
    wait up to STOP_GRACE_S for them, cancel the rest and raise SweepInterrupted.

    Parameters
    ----------
    spec : sweeps.spec.SweepSpec
        The sweep (its phi_step, checkpoint interval and worker-loss allowance go to every task).
    path : pathlib.Path
        The store, prepared and locked by the caller.
    todo : list of sweeps.spec.RunPoint
        The runs to do, in submission order.
    cells : dict
        RunPoint.key -> the run's cell in the store (sweeps.store.prepare_store).
    client : distributed.Client
        Where the tasks run.
    runner : str
        "module:function" that runs one protocol.
    report : sweeps.run.SweepReport
        Filled in place: the records of the runs as they end and the run ids submitted.
    progress : bool
        Show the live progress display.
    console : rich.console.Console or None
        Where the display goes.

    Raises
    ------
    SweepInterrupted
        On KeyboardInterrupt, once the running runs have checkpointed (or STOP_GRACE_S passed).
    SweepStorageError
        When a run's write was refused by the filesystem.
    """
    from distributed import as_completed
    from distributed.client import FutureCancelledError

    display = Progress(report.total, report.total - len(todo), console=console, enabled=progress,
                       expected=expected_costs(todo), workers=worker_count(client))
    link = getattr(client, "dashboard_link", None)
    if link:  # at start, whether or not progress is shown
        display.console.print(f"dask dashboard: {link}", highlight=False, markup=False)
    if progress:
        display.console.print(f"from another terminal: python -m sweeps.status {path}", highlight=False, markup=False,
                              soft_wrap=True)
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
        # as_completed finds its event loop through the current client: this one, whether or not
        # it is the process's default (a caller's client may not be)
        with display, client.as_current():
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
                STOPPING.set()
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
        _store.write_run_coordinates(path, cell, run_id)
    except Exception as err:  # noqa: BLE001 - the run's data is safe; the next sweep on the store refreshes the copy
        logging.getLogger(__name__).warning("per-run coordinates of run %s not updated (%s: %s)", run_id,
                                            type(err).__name__, err)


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
        "run_id": point.run_id, "delta": point.delta, "x_s": point.x_s, "seed": point.seed,
        "params": point.params.to_dict(), "status": "failed", "reason": reason, "finished": _store.now_iso(),
    }
    existing = _store.read_status(path, point.run_id)
    if existing and existing.get("status") == "done":
        return existing  # the worker wrote it before the task was lost
    _store.write_json_atomic(_store.status_path(path, point.run_id), record)
    return record


__all__ = ["STOP_GRACE_S", "SweepInterrupted", "SweepStorageError", "compute", "expected_costs"]
