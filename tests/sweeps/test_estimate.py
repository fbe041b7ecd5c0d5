"""sweeps.estimate: a running run's remaining time, and the dry-run's count of the compilation on a cold cache."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from granjam.cost import compile_s, estimate_run, makespan_s
from sweeps.estimate import PACE_FRACTION, estimate_spec, run_remaining_s, summary_line
from sweeps.spec import parse_spec

ROOT = Path(__file__).resolve().parents[2]

SPEC = """\
[sweep]
name = "estimate"
store = "estimate.zarr"

[grid]
delta = [0.3, 0.73]
x_s = [0.3]
seeds = 2

[run]
n = 500
rate_compress = 1e-2
rate_load = 1e-3
rate_unload = 1e-4
phi_step = 0.002
"""


def test_a_running_run_needs_its_unfinished_share_its_estimate_less_its_time_or_its_own_pace():
    # on schedule: the unfinished share and the estimate less the time so far agree
    assert run_remaining_s(100.0, 0.5, 50.0) == pytest.approx(50.0)
    # ahead of its fraction: the estimate less its time so far is the larger
    assert run_remaining_s(100.0, 0.5, 20.0) == pytest.approx(80.0)
    # past its estimate at 12 %: at its own pace, never 0
    assert run_remaining_s(100.0, 0.12, 600.0) == pytest.approx(600.0 / 0.12 * 0.88)
    # before PACE_FRACTION its pace says too little: the unfinished share stands
    early = PACE_FRACTION / 2
    assert run_remaining_s(100.0, early, 600.0) == pytest.approx(100.0 * (1 - early))
    assert run_remaining_s(100.0, 1.0, 600.0) == 0.0


def _dry_run(tmp_path, env):
    spec = tmp_path / "estimate.toml"
    spec.write_text(SPEC)
    done = subprocess.run([sys.executable, "-m", "sweeps.run", str(spec), "--dry-run", "--workers", "2"], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    return " ".join(done.stdout.split())


def test_the_dry_run_counts_one_compilation_when_the_numba_cache_is_cold(tmp_path):
    """A fresh NUMBA_CACHE_DIR holds no kernel: the estimate adds one compilation to the core-hours and to the
    wall time, and says why; nothing is compiled or created by the dry-run itself."""
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = _dry_run(tmp_path, env)
    spec = parse_spec(SPEC, "estimate.toml")
    runs = [estimate_run(p.params).core_s for p in spec.points()]
    compiling = compile_s({"dynamic"})
    core_hours = (sum(runs) + compiling) / 3600
    wall = round(makespan_s(runs, 2) + compiling)
    assert f"{core_hours:.2f} core-hours (CPU time)" in out
    assert f"wall {wall // 3600}:{wall // 60 % 60:02d}:{wall % 60:02d} on 2 worker(s)" in out
    assert "of it compiling the kernels once (the Numba cache is cold)" in out
    assert not [f for f in cache.rglob("*") if f.is_file()]  # nothing compiled (numba makes its empty folders)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["estimate.toml", "numba-cache"]  # nothing created


def test_a_scheduler_clusters_compilation_is_the_workers_own():
    spec = parse_spec(SPEC, "estimate.toml")
    est = estimate_spec(spec, workers=2, store="absent.zarr", local=False)
    assert est.cache == "remote" and est.compile_s == 0.0
    assert est.core_s == pytest.approx(sum(estimate_run(p.params).core_s for p in spec.points()))
    assert "the workers' own compilation not counted (python -m cluster.warmup warms them)" in summary_line(est)


def test_the_estimate_names_the_runs_that_resume_from_a_checkpoint(tmp_path):
    """A run with a checkpoint in the store is still to compute, counted whole, and the line says how many."""
    from sweeps import store as _store

    spec = parse_spec(SPEC, "estimate.toml")
    path = tmp_path / "estimate.zarr"
    fresh = estimate_spec(spec, workers=2, store=path, local=False)
    resumed = spec.points()[1].run_id
    _store.checkpoint_path(path, resumed).parent.mkdir(parents=True)
    _store.checkpoint_path(path, resumed).write_bytes(b"")
    est = estimate_spec(spec, workers=2, store=path, local=False)
    assert fresh.resuming == 0 and "resume" not in summary_line(fresh)
    assert est.resuming == 1 and est.core_s == fresh.core_s
    assert "; 1 of them resume from a checkpoint (counted whole)" in summary_line(est)
