"""`python -m sweeps.status STORE [--json]`: where a sweep stands, from another terminal, while it runs or after
(docs/design.md, "Packings, status and provenance").

Reads only files: the store's run list, each run's status.json (its status string, read
generically: done, failed, damaged or whatever a later tool writes), running.json (a
worker is on the run: phase, phi, fraction, last checkpoint; updated every
sweeps.tasks.RUNNING_INTERVAL_S) and sweep.lock.json (the lock holder and its start time).
A run without a status whose last state is its checkpoint (checkpoints/<run_id>.npz, no
running.json or one left by a dead process on this host: a sweep stopped by Ctrl-C or
killed) is "checkpointed": the next sweep resumes it there. A running.json left by a dead
process without a checkpoint counts as missing ("interrupted"). The remaining time is never
below what the running runs still need (sweeps.estimate.run_remaining_s), and is one answer:
a time, or, with nothing running, the runs and core-hours (CPU time) left.
Where open_results reports a run status other than done / failed / missing (e.g. a
damaged run), that status is used. Exit 0; 2 when STORE is not a sweep store.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path

from granjam.provenance import add_version_argument
from sweeps.estimate import hms
from sweeps.lock import StoreError, owner_alive, owner_path
from sweeps.store import RunStatus, StudyStore

#: statuses always shown as columns, in this order; any other status found gets a column too
STATUS_COLUMNS = ("done", "running", "checkpointed", "failed", "damaged", "missing")
#: statuses of the runs left to do (their cost enters the remaining time)
LEFT = ("running", "checkpointed", "missing")


@dataclass
class RunState:
    """One run of the store as the status command sees it."""

    run_id: str
    delta: float
    x_s: float
    seed: int
    status: str
    record: RunStatus | None = None  # status.json, validated; None: none, or not a run record
    running: dict | None = None  # running.json
    note: str = ""


@dataclass
class SweepStatus:
    """Counts per (delta, x_s) and overall, the running runs, elapsed and remaining time."""

    store: Path
    runs: list[RunState]
    columns: list[str]
    counts: dict[tuple[float, float], dict[str, int]]
    totals: dict[str, int]
    elapsed_s: float | None
    remaining_s: float | None
    coordinator: dict | None
    notes: list[str] = field(default_factory=list)
    left_runs: int = 0  # runs running, checkpointed or missing
    left_core_s: float | None = None  # their CPU seconds (core-hours x 3600) still to spend; None: unknown


def _parse_time(text) -> _dt.datetime | None:
    try:
        value = _dt.datetime.fromisoformat(str(text))
    except (TypeError, ValueError):
        return None
    return value if value.tzinfo else value.replace(tzinfo=_dt.UTC)


def _read_json(file: Path) -> dict | None:
    try:
        return json.loads(file.read_text())
    except (OSError, ValueError):
        return None


def _pid_alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError, TypeError, ValueError):
        return True
    return True


def _dataset_statuses(store: StudyStore) -> dict[str, str]:
    """{run_id: status} from open_results where it reports more than done / failed / missing."""
    try:
        ds = store.open_results()
    except Exception:  # noqa: BLE001 - a store being written may not open; the files suffice
        return {}
    out = {}
    for rid, status in zip(ds.run_id.values.ravel(), ds.status.values.ravel()):
        if rid and str(status) not in ("done", "failed", "missing"):
            out[str(rid)] = str(status)
    return out


def _retrying(record: RunStatus, running: dict | None, dead: bool) -> bool:
    """A run whose last attempt did not finish it (failed, say) is running again: a live
    running.json started after that attempt finished (a later sweep reruns it)."""
    if running is None or dead or record.done:
        return False
    started, finished = _parse_time(running.get("started")), _parse_time(record.finished)
    return started is not None and finished is not None and started > finished


def sweep_status(store_path, now: _dt.datetime | None = None) -> SweepStatus:
    """Read where the sweep of store_path stands (module docstring); StoreError if it is not a store.

    One StudyStore serves the whole reading: the store's metadata and each run's status.json
    are read once, by open_results and the run list alike.
    """
    path = Path(store_path)
    store = StudyStore(path)
    info = store.info
    if info is None:
        raise StoreError(f"{path} is not a granjam sweep store (no {path / 'zarr.json'})")
    now = now or _dt.datetime.now(_dt.UTC)
    host = socket.gethostname()
    from_dataset = _dataset_statuses(store)
    runs = []
    for rid, (delta, x_s, seed) in info.get("runs", {}).items():
        record = store.status(rid)
        running = _read_json(store.running_path(rid))
        state = RunState(rid, float(delta), float(x_s), int(seed), "missing", record, running)
        dead = running is not None and running.get("host") == host and not _pid_alive(running.get("pid"))
        if record is not None and not _retrying(record, running, dead):
            state.status = record.status
        elif running is not None and not dead:
            state.status = "running"
            if record is not None:
                state.note = f"rerun of a {record.status} run"
        elif store.checkpoint_path(rid).exists():
            state.status = "checkpointed"  # stopped at its checkpoint (Ctrl-C, a killed sweep): resumes there
        elif dead:
            state.note = "interrupted"
        if rid in from_dataset:
            state.status = from_dataset[rid]
        runs.append(state)
    columns = list(STATUS_COLUMNS) + sorted({r.status for r in runs} - set(STATUS_COLUMNS))
    counts: dict[tuple[float, float], dict[str, int]] = {}
    for r in sorted(runs, key=lambda r: (r.delta, r.x_s, r.seed)):
        cell = counts.setdefault((r.delta, r.x_s), dict.fromkeys(columns, 0))
        cell[r.status] += 1
    totals = {c: sum(cell[c] for cell in counts.values()) for c in columns}
    coordinator = _read_json(owner_path(path))  # the lock holder's record; None once it ended
    if coordinator is not None and not owner_alive(coordinator):
        coordinator = None  # left by a killed coordinator: its lock is gone with it
    elapsed = _elapsed(runs, coordinator, now)
    left = _remaining(runs, now, _modelled_core_s(info, runs))
    return SweepStatus(path, runs, columns, counts, totals, elapsed, left.wall_s, coordinator, list(left.notes),
                       left_runs=left.runs, left_core_s=left.core_s)


def _elapsed(runs, coordinator, now) -> float | None:
    """Since the coordinator's start while it holds the lock, else from the first run start to the last finish
    (or now)."""
    if coordinator and _parse_time(coordinator.get("started")):
        return (now - _parse_time(coordinator["started"])).total_seconds()
    starts = [_parse_time(r.record.started if r.record is not None else (r.running or {}).get("started")) for r in runs]
    starts = [t for t in starts if t is not None]
    if not starts:
        return None
    if any(r.status == "running" for r in runs):
        end = now
    else:
        ends = [_parse_time(r.record.finished) for r in runs if r.record is not None]
        ends = [t for t in ends if t is not None]
        end = max(ends) if ends else now
    return max(0.0, (end - min(starts)).total_seconds())


def _modelled_core_s(info: dict, runs) -> dict[str, float]:
    """{run_id: core-seconds} from the cost model (granjam.cost.estimate_run) for the runs left
    whose parameters the store's shared run parameters give (same run id); refinement points
    with overrides, and runs outside the model, are left out."""
    from granjam.cost import estimate_run
    from granjam.params import RunParams
    from sweeps.spec import run_id

    out = {}
    for r in runs:
        if r.status not in LEFT:
            continue
        try:
            params = RunParams.from_dict({**info.get("run_params", {}), "delta": r.delta, "x_s": r.x_s, "seed": r.seed})
            if run_id(params) == r.run_id:
                out[r.run_id] = float(estimate_run(params).core_s)
        except Exception:  # noqa: BLE001 - no model for this run: the other estimates stand in
            continue
    return out


@dataclass(frozen=True)
class Remaining:
    """The runs left (running, checkpointed, missing) and what they need.

    wall_s: seconds until they are done on the workers now running (None: no estimate for
    some run, or nothing running); core_s: their CPU seconds still to spend (None: no
    estimate for some run); runs: how many; notes: where the figures come from.
    """

    wall_s: float | None
    core_s: float | None
    runs: int
    notes: tuple[str, ...] = ()


def _mean(values) -> float:
    return sum(values) / len(values)


def _remaining(runs, now, modelled: dict | None = None) -> Remaining:
    """What the runs left need (Remaining).

    A run's expected wall time is the mean wall_s of the done runs of its (delta, x_s),
    else the cost model's core-seconds for it (`modelled`: {run_id: core_s}), else the mean
    wall_s of all done runs, else the mean projected total (time so far / fraction) of the
    running runs past 1 %; its CPU time likewise from the done runs' cpu_s (their wall_s for
    runs recorded before cpu_s). A running run counts for what it still needs
    (sweeps.estimate.run_remaining_s: never less than its unfinished share or its
    expectation less its time so far, and at its own pace once past 5 %, so never 0 short
    of its end); the others are queued behind the running workers (granjam.cost.makespan_s).
    A checkpointed run counts whole (its checkpoint's progress is not read).
    """
    from granjam.cost import makespan_s
    from sweeps.estimate import run_remaining_s

    modelled = modelled or {}
    wall_by_cell: dict[tuple[float, float], list[float]] = {}
    cpu_by_cell: dict[tuple[float, float], list[float]] = {}
    wall_for_cpu = 0  # done runs recorded before cpu_s: their wall time stands in
    for r in runs:
        wall = r.record.wall_s if r.record is not None else None
        if r.status == "done" and wall:
            wall_by_cell.setdefault((r.delta, r.x_s), []).append(wall)
            cpu = r.record.cpu_s
            wall_for_cpu += cpu is None
            cpu_by_cell.setdefault((r.delta, r.x_s), []).append(wall if cpu is None else cpu)
    overall_wall = [w for ws in wall_by_cell.values() for w in ws]
    overall_cpu = [c for cs in cpu_by_cell.values() for c in cs]
    left = [r for r in runs if r.status in LEFT]
    if not left:
        return Remaining(0.0, 0.0, 0)
    fraction, so_far = {}, {}
    for r in left:
        if r.status == "running":
            fraction[r.run_id] = min(max(float((r.running or {}).get("fraction") or 0.0), 0.0), 1.0)
            started = _parse_time((r.running or {}).get("started"))
            so_far[r.run_id] = max(0.0, (now - started).total_seconds()) if started is not None else 0.0
    projected = [so_far[rid] / f for rid, f in fraction.items() if f > 0.01]
    busy, queued, cpu_left = [], [], 0.0
    unknown = from_model = slower = 0
    for r in left:
        cell = (r.delta, r.x_s)
        if cell in wall_by_cell:
            wall, cpu = _mean(wall_by_cell[cell]), _mean(cpu_by_cell[cell])
        elif r.run_id in modelled:
            wall = cpu = modelled[r.run_id]
            from_model += 1
        elif overall_wall:
            wall, cpu = _mean(overall_wall), _mean(overall_cpu)
        elif projected:
            wall = cpu = _mean(projected)
        else:
            unknown += 1
            continue
        if r.status == "running":
            need = run_remaining_s(wall, fraction[r.run_id], so_far[r.run_id])
            slower += need > max(wall * (1.0 - fraction[r.run_id]), wall - so_far[r.run_id]) + 1e-9
            busy.append(need)
            cpu_left += cpu * (1.0 - fraction[r.run_id])
        else:
            queued.append(wall)
            cpu_left += cpu
    notes = []
    if from_model:
        notes.append(f"estimate from the cost model (granjam.cost) for {from_model} run(s) of (delta, x_s) cells "
                     "without a done run")
    if slower:
        notes.append(f"{slower} running run(s) slower than expected: counted at their own pace")
    if not overall_wall and projected and from_model < len(left):
        notes.append("estimate from the running runs' progress so far (no done run yet)")
    if unknown:
        notes.append(f"no estimate yet for {unknown} run(s): no done run, no cost model and no running run past 1 %")
        return Remaining(None, None, len(left), tuple(notes))
    if wall_for_cpu and not busy:
        notes.append(f"core-hours from the wall time of {wall_for_cpu} done run(s) recorded before cpu_s")
    wall = makespan_s(queued, len(busy), busy=busy) if busy else None
    return Remaining(wall, cpu_left, len(left), tuple(notes))


def _aligned(header, rows) -> list[str]:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    line = lambda cells: "  ".join(str(c).rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return [line(header)] + [line(r) for r in rows]


def format_status(status: SweepStatus) -> str:
    """The text `python -m sweeps.status` prints."""
    cols = status.columns
    out = [f"store {status.store}"]
    if status.coordinator:
        c = status.coordinator
        out.append(f"sweep running: coordinator pid {c.get('pid')} on {c.get('host')} since {c.get('started')}")
    rows = [[f"{d:g}", f"{x:g}"] + [cell[c] for c in cols] + [sum(cell.values())]
            for (d, x), cell in status.counts.items()]
    rows.append(["all", ""] + [status.totals[c] for c in cols] + [sum(status.totals.values())])
    out += [""] + _aligned(["delta", "x_s"] + cols + ["total"], rows)
    running = [r for r in status.runs if r.status == "running"]
    if running:
        out += ["", "running runs:"]
        rows = []
        for r in sorted(running, key=lambda r: (r.delta, r.x_s, r.seed)):
            info = r.running or {}
            phi = info.get("phi")
            rows.append([r.run_id, f"{r.delta:g}", f"{r.x_s:g}", r.seed, f"{info.get('host')}:{info.get('pid')}",
                         info.get("phase") or "starting", f"{phi:.4f}" if isinstance(phi, (int, float)) else "-",
                         f"{100 * float(info.get('fraction') or 0):.0f}%", info.get("last_checkpoint") or "none yet",
                         info.get("updated") or "-"])
        header = ["run_id", "delta", "x_s", "seed", "worker", "phase", "phi", "done", "last checkpoint", "updated"]
        out += _aligned(header, rows)
    checkpointed = [r for r in status.runs if r.status == "checkpointed"]
    if checkpointed:
        out += ["", f"checkpointed (stopped at their last checkpoint; the next sweep resumes them there): "
                    f"{', '.join(r.run_id for r in checkpointed)}"]
    interrupted = [r for r in status.runs if r.note == "interrupted"]
    if interrupted:
        out += ["", f"interrupted before a checkpoint (counted as missing; they start again): "
                    f"{', '.join(r.run_id for r in interrupted)}"]
    failed = [r for r in status.runs if r.status not in ("done", "running", "checkpointed", "missing")]
    if failed:
        out += ["", "not done:"]
        out += [f"  {r.run_id} (delta {r.delta:g}, x_s {r.x_s:g}, seed {r.seed}) {r.status}: "
                f"{_reason(r.record)}".rstrip() for r in failed]
    out += ["", f"elapsed {hms(status.elapsed_s)}, {remaining_text(status)}"]
    out += status.notes
    t = status.totals
    out.append(", ".join(f"{t[c]} {c}" for c in cols) + f" of {sum(t.values())} runs")
    return "\n".join(out)


def _reason(record: RunStatus | None):
    """The record's reason as status.json holds it ("" where it has none; a null reads None)."""
    return record.reason if record is not None and "reason" in record.record else ""


def remaining_text(status: SweepStatus) -> str:
    """The one answer on the time left: "estimated remaining H:MM:SS"; with nothing running, the
    runs and core-hours (CPU time) left; "estimated remaining unknown" (the notes say why)."""
    if status.remaining_s is not None:
        return f"estimated remaining {hms(status.remaining_s)}"
    if status.left_runs and status.left_core_s is not None:
        return (f"nothing is running: {status.left_runs} run(s) left, about {status.left_core_s / 3600:.3g} "
                "core-hours (CPU time); run the sweep's spec again to complete them")
    return "estimated remaining unknown"


def to_json(status: SweepStatus) -> dict:
    """A JSON-friendly summary: totals, per-cell counts, running runs, elapsed_s, remaining_s (wall
    seconds; null when unknown or nothing runs), left_runs and left_core_s (CPU seconds still to spend)."""
    return {
        "store": str(status.store), "totals": status.totals,
        "cells": [{"delta": d, "x_s": x, **cell} for (d, x), cell in status.counts.items()],
        "running": [{"run_id": r.run_id, "delta": r.delta, "x_s": r.x_s, "seed": r.seed, **(r.running or {})}
                    for r in status.runs if r.status == "running"],
        "elapsed_s": status.elapsed_s, "remaining_s": status.remaining_s, "left_runs": status.left_runs,
        "left_core_s": status.left_core_s, "notes": status.notes,
    }


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(prog="python -m sweeps.status",
                                     description="Counts of done, running, checkpointed, failed, damaged and missing "
                                     "runs of a store per (delta, x_s); the running runs' phase, phi and last "
                                     "checkpoint; elapsed and estimated remaining time.")
    parser.add_argument("store", help="the study store")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    add_version_argument(parser)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = sweep_status(args.store)
    except StoreError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(to_json(status)) if args.json else format_status(status))
    return 0


if __name__ == "__main__":
    sys.exit(main())
