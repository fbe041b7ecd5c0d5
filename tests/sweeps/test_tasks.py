"""sweeps.tasks.execute_run outside Dask, in a fresh process: compile time apart from wall_s; worker-loss count."""

import json
import os
import subprocess
import sys
from pathlib import Path

from sweeps import store
from sweeps.spec import parse_spec
from sweeps.tasks import RunTask, execute_run, worker_losses

ROOT = Path(__file__).resolve().parents[2]
SPEC = """\
[grid]
delta = [0.73]
x_s = [0.3]
seeds = 2
[run]
n = 100
rate_compress = 1e-2
rate_load = 1e-2
phi_step = 0.01
relax_max_time = 20.0
"""

TWO_RUNS = """
import json, sys
from sweeps import store
from sweeps.spec import parse_spec
from sweeps.tasks import RunTask, execute_run
spec = parse_spec(open(sys.argv[1]).read())
path = sys.argv[2]
cells = store.prepare_store(path, spec, ["n_L"])
out = []
for p in spec.points():
    task = RunTask(store=path, run_id=p.run_id, params=p.params.to_dict(), cell=cells[p.key], phi_step=spec.phi_step)
    out.append(execute_run(task))
print(json.dumps([{k: r[k] for k in ("status", "wall_s", "cpu_s", "compile_s", "steps")} for r in out]))
"""


def test_compile_time_is_recorded_apart_from_wall_s_and_cpu_s_on_a_fresh_process(tmp_path):
    spec_file = tmp_path / "s.toml"
    spec_file.write_text(SPEC)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cli = subprocess.run(
        [sys.executable, "-c", TWO_RUNS, str(spec_file), str(tmp_path / "s.zarr")],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert cli.returncode == 0, cli.stderr
    first, second = json.loads(cli.stdout.strip().splitlines()[-1])
    assert first["status"] == second["status"] == "done"
    # the first run in a process loads (or compiles) every kernel; the second one finds them loaded
    assert first["compile_s"] > 0.2 and second["compile_s"] < 0.05 * first["compile_s"]
    # wall_s is compute only: two equal-cost runs (same n, steps within 20 %) have comparable wall_s
    assert abs(first["steps"] - second["steps"]) < 0.2 * second["steps"]
    assert first["wall_s"] < 3 * second["wall_s"] + 0.5
    # cpu_s: the CPU time of the run's thread, compilation apart as for wall_s: never above its wall time
    for run in (first, second):
        assert 0 < run["cpu_s"] <= run["wall_s"] * 1.05
    assert first["cpu_s"] < 3 * second["cpu_s"] + 0.5


def test_a_run_queued_on_a_lost_worker_has_lost_nothing_and_a_started_one_counts(tmp_path):
    spec = parse_spec(SPEC)
    path = tmp_path / "s.zarr"
    cells = store.prepare_store(path, spec, ["n_L"])
    point = spec.points()[0]
    task = RunTask(
        store=str(path),
        run_id=point.run_id,
        params=point.params.to_dict(),
        cell=cells[point.key],
        phi_step=0.01,
        invocation="inv1",
        max_worker_losses=0,
    )
    assert worker_losses(task) == 0  # never started: no running.json
    # an attempt of this invocation started and its process died (its running.json is left)
    store.write_json_atomic(store.running_path(path, point.run_id), {"pid": 1, "invocation": "inv1", "attempt": 1})
    assert worker_losses(task) == 1
    record = execute_run(task)
    assert (
        record["status"] == "failed"
        and record["reason"] == "worker lost 1 time(s) while running it (max_worker_losses = 0)"
    )
    assert store.read_status(path, point.run_id)["status"] == "failed"
    # an attempt left by an earlier invocation does not count against a new one: a rerun redoes the run
    store.write_json_atomic(store.running_path(path, point.run_id), {"pid": 1, "invocation": "inv1", "attempt": 1})
    rerun = RunTask(**{**task.__dict__, "invocation": "inv2"})
    assert worker_losses(rerun) == 0
    assert execute_run(rerun)["status"] == "done"
    assert not store.running_path(path, point.run_id).exists()


def test_losses_up_to_the_limit_run(tmp_path):
    spec = parse_spec(SPEC)
    path = tmp_path / "s.zarr"
    cells = store.prepare_store(path, spec, ["n_L"])
    point = spec.points()[1]
    task = RunTask(
        store=str(path),
        run_id=point.run_id,
        params=point.params.to_dict(),
        cell=cells[point.key],
        phi_step=0.01,
        invocation="inv1",
        max_worker_losses=1,
    )
    store.write_json_atomic(store.running_path(path, point.run_id), {"pid": 1, "invocation": "inv1", "attempt": 1})
    assert execute_run(task)["status"] == "done"
