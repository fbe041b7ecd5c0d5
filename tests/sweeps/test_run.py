"""sweeps.run's coordinator: kernels compiled once before the workers start, CPU time per run."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import xarray as xr

from sweeps import store

ROOT = Path(__file__).resolve().parents[2]

SPEC = """\
[sweep]
name = "first-run"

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


# --------------------------------------------------------------------------- a first run on a fresh clone


def _env(cache: Path) -> dict:
    path = os.pathsep.join([str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    return {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": path}


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    """`python -m sweeps.run` with an empty Numba cache (a fresh clone), then on a second store with the cache
    that run filled, and a dry-run after both: (folder, first, second, dry-run) completed processes."""
    base = tmp_path_factory.mktemp("first_run")
    cache = base / "numba-cache"
    cache.mkdir()
    spec = base / "first.toml"
    spec.write_text(SPEC)

    def sweep(*args):  # standard error into standard output: one stream, in the order written
        return subprocess.run([sys.executable, "-m", "sweeps.run", str(spec), "--workers", "2", "--no-report", *args],
                              cwd=base, env=_env(cache), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              timeout=1500, check=False)

    first = sweep("--store", str(base / "first.zarr"))
    second = sweep("--store", str(base / "second.zarr"))
    dry = sweep("--store", str(base / "third.zarr"), "--dry-run")
    return base, first, second, dry


@pytest.mark.slow
def test_a_cold_cache_is_compiled_once_by_the_coordinator_before_any_run_starts(first_run):
    base, first, _, _ = first_run
    assert first.returncode == 0, first.stdout
    lines = first.stdout.splitlines()
    estimate = [i for i, line in enumerate(lines) if line.startswith("estimate: ")]
    assert "compiling the kernels once (the Numba cache is cold)" in lines[estimate[0]]
    compiled = [i for i, line in enumerate(lines) if line.startswith("compiled the kernels in ")]
    assert len(compiled) == 1, first.stdout
    later = [i for i, line in enumerate(lines) if line.startswith(("from another terminal", "runs: "))]
    assert estimate[0] < compiled[0] and later and compiled[0] < min(later)  # before the workers got any run
    seconds = float(re.match(r"compiled the kernels in (\d+) s", lines[compiled[0]]).group(1))
    records = store.run_records(base / "first.zarr")
    assert len(records) == 2
    for record in records.values():
        # each worker loaded the kernels the coordinator compiled: a small part of that compilation
        assert record["status"] == "done"
        assert record["compile_s"] < max(5.0, seconds / 4), (record["compile_s"], seconds)
    assert "CPU-s compiling the kernels)" in first.stdout  # the final line counts the compilation's CPU time


@pytest.mark.slow
def test_every_run_records_its_cpu_time_in_status_json_and_the_stores_coordinates(first_run):
    base, first, _, _ = first_run
    assert first.returncode == 0, first.stdout
    path = base / "first.zarr"
    records = store.run_records(path)
    for record in records.values():
        assert 0 < record["cpu_s"] <= record["wall_s"] * 1.05, record
    ds = store.open_results(path)
    plain = xr.open_zarr(str(path), consolidated=True, zarr_format=3)  # the coordinator's copy, for any reader
    for record in records.values():
        where = {"delta": record["delta"], "x_s": record["x_s"], "seed": record["seed"]}
        assert float(ds.cpu_s.sel(**where)) == record["cpu_s"]
        assert float(plain.cpu_s.sel(**where)) == record["cpu_s"]
    assert plain.cpu_s.attrs["units"] == "s"


@pytest.mark.slow
def test_a_warm_cache_is_loaded_and_the_estimates_count_no_compilation(first_run):
    _, _, second, dry = first_run
    assert second.returncode == 0, second.stdout
    assert re.search(r"^kernels loaded from the cache in \d+ s$", second.stdout, re.MULTILINE), second.stdout
    assert "compiled the kernels" not in second.stdout and "compiling the kernels" not in second.stdout
    assert dry.returncode == 0 and "compiling the kernels" not in dry.stdout and "core-hours (CPU time)" in dry.stdout
