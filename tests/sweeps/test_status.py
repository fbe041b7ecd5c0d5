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
    started = (dt.datetime.now(dt.timezone.utc) - dt.timedelta(seconds=30)).isoformat(timespec="seconds")
    store.write_json_atomic(store.running_path(path, rid(0.3, 1)), {
        "pid": os.getpid(), "host": socket.gethostname(), "started": started, "phase": "unload", "phi": 0.6512,
        "fraction": 0.5, "updated": started, "last_checkpoint": "2026-12-16T12:00:00+00:00"})
    record = store.read_status(path, rid(0.3, 2))
    store.write_json_atomic(store.status_path(path, rid(0.3, 2)), {**record, "status": "damaged", "reason": "checksum mismatch"})
    walls = {x: store.read_status(path, rid(x, 0))["wall_s"] for x in (0.1, 0.3)}
    return path, rid, walls


def test_status_counts_every_kind_of_run(mixed_store):
    path, rid, walls = mixed_store
    status = sweep_status(path)
    assert status.counts[(0.73, 0.1)] == {"done": 1, "running": 0, "failed": 1, "damaged": 0, "missing": 1}
    assert status.counts[(0.73, 0.3)] == {"done": 1, "running": 1, "failed": 0, "damaged": 1, "missing": 0}
    assert status.totals == {"done": 2, "running": 1, "failed": 1, "damaged": 1, "missing": 1}
    interrupted = [r.run_id for r in status.runs if r.note == "interrupted"]
    assert interrupted == [rid(0.1, 2)]
    # remaining: half of a (0.73, 0.3) run plus a whole (0.73, 0.1) run, from the done runs of the same cells, on 1 worker
    assert status.remaining_s == pytest.approx(0.5 * walls[0.3] + walls[0.1])
    assert status.elapsed_s is not None and status.elapsed_s >= 30


def test_status_cli_prints_the_table_and_the_running_runs(mixed_store, capsys):
    path, rid, _ = mixed_store
    assert main([str(path)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    header = next(line for line in lines if line.split()[:2] == ["delta", "x_s"])
    assert header.split() == ["delta", "x_s", "done", "running", "failed", "damaged", "missing", "total"]
    assert next(line for line in lines if line.split()[:2] == ["0.73", "0.1"]).split() == ["0.73", "0.1", "1", "0", "1", "0", "1", "3"]
    assert next(line for line in lines if line.split()[:2] == ["0.73", "0.3"]).split() == ["0.73", "0.3", "1", "1", "0", "1", "0", "3"]
    running = next(line for line in lines if line.startswith(rid(0.3, 1)))
    assert "unload" in running and "0.6512" in running and "50%" in running and "2026-12-16T12:00:00+00:00" in running
    assert "checksum mismatch" in text and "injected failure for the test" in text and rid(0.1, 2) in text
    assert "estimated remaining 0:" in text
    assert lines[-1] == "2 done, 1 running, 1 failed, 1 damaged, 1 missing of 6 runs"
    assert main([str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["totals"]["damaged"] == 1 and data["running"][0]["phase"] == "unload"


def test_status_of_a_finished_sweep_and_of_what_is_not_a_store(faulty_store, tmp_path):
    path, _ = faulty_store
    status = sweep_status(path)
    assert status.totals == {"done": 4, "running": 0, "failed": 2, "damaged": 0, "missing": 0}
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
    assert sweep_status(path).counts[(0.73, 0.1)] == {"done": 1, "running": 1, "failed": 0, "damaged": 0, "missing": 1}


def test_runs_of_a_cell_without_a_done_run_are_estimated_by_the_cost_model(mixed_store, faulty_store):
    """Not by the other cells' done runs: x_s = 0.1 loses its one done run, so its two runs left
    (missing, interrupted) count for granjam.cost's estimate; x_s = 0.3 keeps its done run's wall."""
    from granjam.cost import estimate_run

    path, rid, walls = mixed_store
    _, spec = faulty_store
    store.status_path(path, rid(0.1, 0)).unlink()
    model = {p.seed: estimate_run(p.params).core_s for p in spec.points() if p.x_s == 0.1}
    status = sweep_status(path)
    assert status.remaining_s == pytest.approx(0.5 * walls[0.3] + model[0] + model[2])
    assert any("cost model (granjam.cost) for 2 run(s)" in note for note in status.notes)
