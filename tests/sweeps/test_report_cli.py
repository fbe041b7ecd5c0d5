"""`python -m sweeps.report`: a write the filesystem refuses is one line and exit code 5, never a traceback."""

import subprocess
import sys
from pathlib import Path

import pytest
from storage_faults import in_private_mounts, private_mounts_work, subprocess_env

import sweeps
from sweeps.run import run_sweep

SPEC = """\
[sweep]
name = "readonly"

[grid]
delta = [0.5]
x_s = [0.05, 0.4]
seeds = 2

[run]
n = 400
phi_0 = 0.6
phi_max = 0.8
phi_step = 0.002
"""


@pytest.fixture(scope="module")
def synthetic_store(tmp_path_factory, dask_client):
    """A done store of synthetic runs (tests/sweeps/synthetic_jamming.py)."""
    path = tmp_path_factory.mktemp("report_cli") / "s.zarr"
    spec = sweeps.parse_spec(SPEC, "readonly.toml")
    assert run_sweep(spec, store=path, client=dask_client, runner="synthetic_jamming:run_protocol", progress=False).ok
    return path


def _files(path: Path) -> dict:
    return {p: p.read_bytes() for p in path.rglob("*") if p.is_file()}


def _one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err and len(lines) == 1, err
    return lines[0]


@pytest.mark.skipif(not private_mounts_work(),
                    reason="needs unshare and mount (a read-only bind mount in a private mount namespace)")
def test_the_report_of_a_read_only_store_is_exit_5_naming_where_it_could_not_write(synthetic_store, tmp_path):
    """The store bind-mounted read-only (in a mount namespace of the test's own; root ignores chmod)."""
    out = tmp_path / "out"
    before = _files(synthetic_store)
    script = (f"mount --bind {synthetic_store} {synthetic_store} && mount -o remount,bind,ro {synthetic_store} "
              "|| exit 99\n"
              f"{sys.executable} -m sweeps.report {synthetic_store} --out {out} 2> {tmp_path / 'err'}; "
              f"echo $? > {tmp_path / 'rc'}")
    done = in_private_mounts(script, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "rc").read_text().strip() == "5", (tmp_path / "err").read_text()
    line = _one_line((tmp_path / "err").read_text())
    assert line.startswith(f"storage error: cannot write {synthetic_store / 'reductions'}")
    assert "Read-only file system (EROFS); the report stores its reductions in the store: make it writable" in line
    assert not out.exists() and _files(synthetic_store) == before


@pytest.mark.parametrize("target, code, where, message", [
    # the reductions stored back into the store (a read-only store)
    ("sweeps.reductions:write_reductions", "EROFS", "reductions", "Read-only file system (EROFS)"),
    # the report folder's first file (a full disk)
    ("sweeps.report.build:write_csvs", "ENOSPC", "out", "No space left on device (ENOSPC)"),
])
def test_a_refused_report_write_is_one_line_and_exit_5(synthetic_store, tmp_path, target, code, where, message):
    """storage_faults refuses one write of the report (as a full disk does, naming no file):
    the line names the folder being written."""
    out = tmp_path / "out"
    cli = subprocess.run([sys.executable, "-m", "storage_faults", target, code, "sweeps.report", str(synthetic_store),
                          "--out", str(out)], env=subprocess_env(), capture_output=True, text=True, timeout=300)
    assert cli.returncode == 5, cli.stderr
    folder = synthetic_store / "reductions" if where == "reductions" else out
    line = _one_line(cli.stderr)
    assert line.startswith(f"storage error: cannot write {folder}: {message}; ")
    hint = "make it writable (or report on a copy)" if where == "reductions" else "free space or name another --out"
    assert line.endswith(f"{hint}, then run it again")
    if where == "reductions":
        assert not out.exists()  # refused before the report folder is made
