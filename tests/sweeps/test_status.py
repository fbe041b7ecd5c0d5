"""`python -m sweeps.status` on a copy of a real store with done, running, failed, damaged and missing runs."""

import datetime as dt
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

import sweeps
from sweeps import store
from sweeps.status import main, sweep_status

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def mixed_store(faulty_store, tmp_path):
    """The shared store (seeds 0, 2 done, seed 1 failed at x_s 0.1 and 0.3), copied and then changed so that
    x_s = 0.1: done, failed, missing (interrupted: a running.json of a dead process on this host);
    x_s = 0.3: done, running (this process, half way), damaged (a status written by another tool)."""
    source, _ = faulty_store
    path = tmp_path / "mixed.zarr"
    shutil.copytree(source, path)
    rid = lambda x_s, seed: sweeps.find_run_id(path, 0.73, x_s, seed)  # noqa: E731
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    store.status_path(path, rid(0.1, 2)).unlink()
    store.write_json_atomic(store.running_path(path, rid(0.1, 2)),
                            {"pid": dead.pid, "host": socket.gethostname(), "started": "2026-01-01T00:00:00+00:00"})
    store.status_path(path, rid(0.3, 1)).unlink()
    started = (dt.datetime.now(dt.UTC) - dt.timedelta(seconds=30)).isoformat(timespec="seconds")
    store.write_json_atomic(store.running_path(path, rid(0.3, 1)), {
        "pid": os.getpid(), "host": socket.gethostname(), "started": started, "phase": "unload", "phi": 0.6512,
        "fraction": 0.5, "updated": started, "last_checkpoint": "2026-12-16T12:00:00+00:00"})
    record = store.read_status(path, rid(0.3, 2))
    store.write_json_atomic(store.status_path(path, rid(0.3, 2)),
                            {**record, "status": "damaged", "reason": "checksum mismatch"})
    walls = {x: store.read_status(path, rid(x, 0))["wall_s"] for x in (0.1, 0.3)}
    return path, rid, walls


def _counts(done=0, running=0, checkpointed=0, failed=0, damaged=0, missing=0):
    return {"done": done, "running": running, "checkpointed": checkpointed, "failed": failed, "damaged": damaged,
            "missing": missing}


def _so_far(path, run_id, now):
    """Seconds since a running run's attempt started (its running.json)."""
    started = dt.datetime.fromisoformat(json.loads(store.running_path(path, run_id).read_text())["started"])
    return (now - started).total_seconds()


def test_status_counts_every_kind_of_run(mixed_store):
    path, rid, walls = mixed_store
    now = dt.datetime.now(dt.UTC)
    status = sweep_status(path, now=now)
    assert status.counts[(0.73, 0.1)] == _counts(done=1, failed=1, missing=1)
    assert status.counts[(0.73, 0.3)] == _counts(done=1, running=1, damaged=1)
    assert status.totals == _counts(done=2, running=1, failed=1, damaged=1, missing=1)
    interrupted = [r.run_id for r in status.runs if r.note == "interrupted"]
    assert interrupted == [rid(0.1, 2)]
    # remaining, on 1 worker: the running (0.73, 0.3) run, half done after 30 s, needs the larger of half a done run of
    # its cell and its own pace (30 s more); then a whole (0.73, 0.1) run from the done run of that cell
    so_far = _so_far(path, rid(0.3, 1), now)
    assert status.remaining_s == pytest.approx(max(0.5 * walls[0.3], so_far) + walls[0.1])
    assert status.elapsed_s is not None and status.elapsed_s >= 30


def test_status_cli_prints_the_table_and_the_running_runs(mixed_store, capsys):
    path, rid, _ = mixed_store
    assert main([str(path)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    header = next(line for line in lines if line.split()[:2] == ["delta", "x_s"])
    columns = ["done", "running", "checkpointed", "failed", "damaged", "missing"]
    assert header.split() == ["delta", "x_s", *columns, "total"]
    row = lambda x_s: next(line for line in lines if line.split()[:2] == ["0.73", x_s]).split()  # noqa: E731
    assert row("0.1") == ["0.73", "0.1", "1", "0", "0", "1", "0", "1", "3"]
    assert row("0.3") == ["0.73", "0.3", "1", "1", "0", "0", "1", "0", "3"]
    running = next(line for line in lines if line.startswith(rid(0.3, 1)))
    assert "unload" in running and "0.6512" in running and "50%" in running and "2026-12-16T12:00:00+00:00" in running
    assert "checksum mismatch" in text and "injected failure for the test" in text and rid(0.1, 2) in text
    assert "estimated remaining 0:" in text
    assert lines[-1] == "2 done, 1 running, 0 checkpointed, 1 failed, 1 damaged, 1 missing of 6 runs"
    assert main([str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["totals"]["damaged"] == 1 and data["running"][0]["phase"] == "unload"


def test_status_of_a_finished_sweep_and_of_what_is_not_a_store(faulty_store, tmp_path):
    path, _ = faulty_store
    status = sweep_status(path)
    assert status.totals == _counts(done=4, failed=2)
    assert status.remaining_s == 0.0 and status.elapsed_s > 0
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cli = subprocess.run([sys.executable, "-m", "sweeps.status", str(tmp_path / "nothing.zarr")], env=env,
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 2 and "not a granjam sweep store" in cli.stderr and "Traceback" not in cli.stderr


def test_a_failed_run_that_a_later_sweep_reruns_counts_as_running(mixed_store):
    path, rid, _ = mixed_store
    failed = rid(0.1, 1)
    record = store.read_status(path, failed)
    assert record["status"] == "failed"
    finished = dt.datetime.fromisoformat(record["finished"])
    # a running.json of a dead process, or one older than the failure, leaves it failed
    store.write_json_atomic(store.running_path(path, failed), {
        "pid": os.getpid(), "host": socket.gethostname(), "started": (finished - dt.timedelta(seconds=5)).isoformat()})
    assert next(r for r in sweep_status(path).runs if r.run_id == failed).status == "failed"
    store.write_json_atomic(store.running_path(path, failed), {
        "pid": os.getpid(), "host": socket.gethostname(), "started": (finished + dt.timedelta(seconds=5)).isoformat(),
        "phase": "load", "phi": 0.61, "fraction": 0.2})
    state = next(r for r in sweep_status(path).runs if r.run_id == failed)
    assert state.status == "running" and state.note == "rerun of a failed run"
    assert sweep_status(path).counts[(0.73, 0.1)] == _counts(done=1, running=1, missing=1)


def test_runs_of_a_cell_without_a_done_run_are_estimated_by_the_cost_model(mixed_store, faulty_store):
    """Not by the other cells' done runs: x_s = 0.1 loses its one done run, so its two runs left
    (missing, interrupted) count for granjam.cost's estimate; x_s = 0.3 keeps its done run's wall."""
    from granjam.cost import estimate_run

    path, rid, walls = mixed_store
    _, spec = faulty_store
    store.status_path(path, rid(0.1, 0)).unlink()
    model = {p.seed: estimate_run(p.params).core_s for p in spec.points() if p.x_s == 0.1}
    now = dt.datetime.now(dt.UTC)
    status = sweep_status(path, now=now)
    running = max(0.5 * walls[0.3], _so_far(path, rid(0.3, 1), now))  # as in test_status_counts_every_kind_of_run
    assert status.remaining_s == pytest.approx(running + model[0] + model[2])
    assert any("cost model (granjam.cost) for 2 run(s)" in note for note in status.notes)


def _real_checkpoint(path, spec, run_id):
    """Write run `run_id`'s own checkpoint as a stopped sweep leaves it: the protocol stopped at its first
    boundary (stop() True) and wrote its state there (sweeps.store.save_checkpoint)."""
    from granjam.protocol import RunInterrupted, run_protocol

    point = next(p for p in spec.points() if p.run_id == run_id)
    with pytest.raises(RunInterrupted):
        run_protocol(point.params, checkpoint=lambda state: store.save_checkpoint(path, run_id, state),
                     checkpoint_interval_s=0.0, stop=lambda: True)
    assert store.checkpoint_path(path, run_id).exists()


def test_runs_stopped_at_a_checkpoint_are_checkpointed_not_missing(mixed_store, faulty_store, capsys):
    """A run interrupted by Ctrl-C leaves its checkpoint and no running.json; one whose sweep was killed leaves a
    running.json of a dead process too. Both resume from the checkpoint: "checkpointed". The dead one without a
    checkpoint stays missing (interrupted)."""
    path, rid, _ = mixed_store
    _, spec = faulty_store
    stopped, killed = rid(0.1, 0), rid(0.1, 2)  # a done run made not done; the dead process's run of the fixture
    store.status_path(path, stopped).unlink()
    _real_checkpoint(path, spec, stopped)
    status = sweep_status(path)
    states = {r.run_id: r for r in status.runs}
    assert states[stopped].status == "checkpointed"
    assert states[killed].status == "missing" and states[killed].note == "interrupted"
    _real_checkpoint(path, spec, killed)  # the killed run had checkpointed before its process died
    status = sweep_status(path)
    assert {r.run_id: r.status for r in status.runs}[killed] == "checkpointed"
    assert status.counts[(0.73, 0.1)] == _counts(checkpointed=2, failed=1)
    assert main([str(path)]) == 0
    text = capsys.readouterr().out
    assert "checkpointed (stopped at their last checkpoint; the next sweep resumes them there): " in text
    assert stopped in text and killed in text and "interrupted before a checkpoint" not in text
    assert text.splitlines()[-1] == "1 done, 1 running, 2 checkpointed, 1 failed, 1 damaged, 0 missing of 6 runs"


def test_a_running_run_past_its_estimate_still_needs_time_at_its_own_pace(mixed_store):
    """At 12 % of its phases after 600 s, with done runs of its cell that took a few seconds, a running run
    needs 600 / 0.12 x 0.88 s more, not 0: the remaining time never drops below it."""
    path, rid, walls = mixed_store
    now = dt.datetime.now(dt.UTC)
    started = (now - dt.timedelta(seconds=600)).isoformat()
    store.write_json_atomic(store.running_path(path, rid(0.3, 1)), {
        "pid": os.getpid(), "host": socket.gethostname(), "started": started, "phase": "relax", "phi": 0.55,
        "fraction": 0.12, "updated": started, "last_checkpoint": None})
    assert walls[0.3] < 600  # the done run of its cell was far quicker
    status = sweep_status(path, now=now)
    own_pace = 600 / 0.12 * 0.88
    assert status.remaining_s == pytest.approx(own_pace + walls[0.1])  # then the missing run, on the one worker
    assert status.remaining_s > 600
    assert any("1 running run(s) slower than expected: counted at their own pace" in note for note in status.notes)


def test_with_nothing_running_the_status_gives_one_answer(mixed_store, capsys):
    """No run running, runs left: no "unknown" beside a number, one line with the runs and core-hours left
    (CPU time of the done runs of their cells)."""
    path, rid, _ = mixed_store
    store.running_path(path, rid(0.3, 1)).unlink()  # the running run's worker is gone: it is missing now
    status = sweep_status(path)
    assert status.remaining_s is None and status.left_runs == 2
    cpu = {x: store.read_status(path, rid(x, 0))["cpu_s"] for x in (0.1, 0.3)}
    assert status.left_core_s == pytest.approx(cpu[0.1] + cpu[0.3])  # one missing run per cell
    assert main([str(path)]) == 0
    text = capsys.readouterr().out
    line = next(line for line in text.splitlines() if line.startswith("elapsed "))
    assert f"nothing is running: 2 run(s) left, about {status.left_core_s / 3600:.3g} core-hours (CPU time)" in line
    assert "unknown" not in text
    assert main([str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["remaining_s"] is None and data["left_runs"] == 2
    assert data["left_core_s"] == pytest.approx(status.left_core_s)
