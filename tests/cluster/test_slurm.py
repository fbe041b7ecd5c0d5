"""The SLURM launcher: worker lifetime from the job's wall time, in dask-jobqueue's generated job script."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from cluster import slurm

ROOT = Path(__file__).resolve().parents[2]

# walltime -> (seconds, lifetime in seconds by the documented rule: walltime - max(10 min, 5 %))
CASES = {
    "01:00:00": (3600, 3600 - 600),
    "02:00:00": (7200, 7200 - 600),
    "12:00:00": (43200, 43200 - 2160),
    "24:00:00": (86400, 86400 - 4320),
}


@pytest.mark.parametrize("walltime", sorted(CASES))
def test_job_script_carries_a_lifetime_that_ends_before_the_walltime(walltime):
    jobqueue = pytest.importorskip("dask_jobqueue", reason="dask-jobqueue is not installed (pip install -e '.[test]')")
    seconds, expected = CASES[walltime]
    options = slurm.slurm_cluster_options(queue="normal", account="proj", walltime=walltime, memory="4GB")
    options["scheduler_options"] = {"dashboard_address": ":0"}  # any free port in tests
    with jobqueue.SLURMCluster(**options) as cluster:
        script = cluster.job_script()
    assert re.search(rf"^#SBATCH -t {walltime}$", script, re.M)
    lifetime = int(re.search(r"--lifetime (\d+)s", script).group(1))
    stagger = int(re.search(r"--lifetime-stagger (\d+)s", script).group(1))
    assert lifetime == expected
    # the latest a worker retires leaves at least 6 minutes for the prologue and a graceful close
    assert lifetime + stagger <= seconds - 360
    assert lifetime - stagger > 0.9 * seconds - 600  # and it does not retire far too early (old rule: 23h of 24h)
    assert "--cpus-per-task=1" in script and "python -m cluster.warmup" in script


@pytest.mark.parametrize("walltime, seconds", [
    ("30", 1800), ("90:30", 5430), ("1:00:00", 3600), ("2-00", 172800), ("1-12:30", 131400), ("3-04:05:06", 273906),
])
def test_walltime_formats_of_slurm(walltime, seconds):
    assert slurm.walltime_seconds(walltime) == seconds


def test_lifetime_for_long_and_short_walltimes():
    assert slurm.worker_lifetime("7-00:00:00") == (7 * 86400 - 30240, 240)  # 5 % of a week
    lifetime, stagger = slurm.worker_lifetime("00:15:00")
    assert (lifetime, stagger) == (300, 75) and lifetime + stagger <= 900 - 360
    for bad in ("00:14:59", "10", "abc", "1:2:3:4", ""):
        with pytest.raises(ValueError, match="--walltime"):
            slurm.worker_lifetime(bad)


def test_cli_refuses_a_bad_walltime_before_anything(tmp_path, capsys):
    assert slurm.main([str(tmp_path / "absent.toml"), "--walltime", "00:05:00"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--walltime" in err[0] and "00:15:00" in err[0]


BAD_SPEC = '[grid]\ndelta = "x"\nx_s = [0.3]\n'
GOOD_SPEC = "[grid]\ndelta = [0.5]\nx_s = [0.3]\n\n[run]\nn = 100\n"


def _one_line(text):
    lines = [line for line in text.splitlines() if line.strip()]
    assert "Traceback" not in text and len(lines) == 1, text
    return lines[0]


@pytest.mark.parametrize("case", ["bad value", "missing file", "not utf-8", "no jobs", "store is a file"])
def test_cli_refuses_bad_input_in_one_line_with_exit_2_before_any_job(tmp_path, capsys, monkeypatch, case):
    monkeypatch.setattr(slurm, "make_slurm_client", lambda *a, **k: pytest.fail("a job was queued"))
    spec = tmp_path / "spec.toml"
    spec.write_text(GOOD_SPEC)
    args, expected = [str(spec)], None
    if case == "bad value":
        spec.write_text(BAD_SPEC)
        expected = "invalid spec: " + f"{spec}:2: grid.delta: must be a non-empty list of numbers"
    elif case == "missing file":
        args, expected = [str(tmp_path / "absent.toml")], "invalid spec: "
    elif case == "not utf-8":
        spec.write_bytes(b"[grid]\ndelta = [0.5]\nx_s = [0.3]\n# \xff\n")
        expected = "invalid spec: "
    elif case == "no jobs":
        args, expected = [str(spec), "--jobs", "0"], "invalid arguments: --jobs: must be >= 1, got 0"
    else:
        (tmp_path / "afile").write_text("")
        args, expected = [str(spec), "--store", str(tmp_path / "afile")], "bad input: store "
    assert slurm.main(args) == 2
    assert _one_line(capsys.readouterr().err).startswith(expected)


def test_python_m_cluster_slurm_with_a_bad_spec_is_one_line_and_exit_2(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text(BAD_SPEC)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "cluster.slurm", str(spec)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2, done.stderr
    assert _one_line(done.stderr).startswith(f"invalid spec: {spec}:2: grid.delta:")
    assert not list(tmp_path.glob("*.zarr")) and not (tmp_path / "results").exists()


def test_python_m_cluster_warmup_refuses_an_unknown_argument_with_usage_and_exit_2(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "cluster.warmup", "--walltime", "1"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "unrecognized arguments: --walltime 1" in done.stderr
