"""The SLURM launcher: worker lifetime from the job's wall time, in dask-jobqueue's generated job script."""

import re

import pytest

from cluster import slurm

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
