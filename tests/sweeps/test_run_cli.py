"""`python -m sweeps.run` error paths: exit codes 2, 3, 4 and 130, one readable line each, nothing created first."""

import glob
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from storage_faults import in_private_mounts, private_mounts_work, subprocess_env

from sweeps import lock, store
from sweeps.run import SweepReport, SweepStorageError, main, run_sweep, summary_table
from sweeps.spec import parse_spec

ROOT = Path(__file__).resolve().parents[2]

SPEC = """\
[sweep]
name = "cli"
checkpoint_interval_s = 0.2

[grid]
delta = [0.5]
x_s = [0.3]
seeds = {seeds}

[run]
n = {n}
rate_compress = 1e-2
rate_load = {rate_load}
phi_step = 0.01
relax_max_time = 20.0
"""


def spec_file(tmp_path, seeds=1, n=100, rate_load="1e-2"):
    path = tmp_path / "cli.toml"
    path.write_text(SPEC.format(seeds=seeds, n=n, rate_load=rate_load))
    return path


def one_line(text):
    """The CLI's message: exactly one line, no traceback."""
    lines = [line for line in text.splitlines() if line.strip() and not line.startswith("dask dashboard: ")]
    assert "Traceback" not in text and len(lines) == 1, text
    return lines[0]


@pytest.mark.parametrize("case", ["file", "under_file", "not_creatable"])
def test_an_unusable_store_path_is_bad_input_exit_2(tmp_path, capsys, case):
    (tmp_path / "afile").write_text("x")
    target, expected = {
        "file": (tmp_path / "afile", "is a file, not a store directory"),
        "under_file": (
            tmp_path / "afile" / "s.zarr",
            f"lies under the file {tmp_path / 'afile'}, which is not a directory",
        ),
        "not_creatable": (Path("/sys/granjam-test.zarr"), "cannot be created or locked"),
    }[case]
    assert main([str(spec_file(tmp_path)), "--store", str(target), "--no-progress", "--no-report"]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"bad input: store {target}: ") and expected in line
    assert not Path("/sys/granjam-test.zarr").exists()


def test_a_store_with_a_corrupt_zarr_json_is_bad_input_exit_2(tmp_path, capsys):
    path = tmp_path / "s.zarr"
    store.prepare_store(path, parse_spec(spec_file(tmp_path).read_text()), ["n_L"])
    meta = path / "zarr.json"
    meta.write_text(meta.read_text()[:40])
    before = sorted(p.name for p in path.iterdir())
    assert main([str(spec_file(tmp_path)), "--store", str(path), "--no-progress", "--no-report"]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"bad input: store {path}: cannot read {meta} (JSONDecodeError")
    assert sorted(p.name for p in path.iterdir()) == before  # not even the lock file was made


def test_an_unreachable_scheduler_is_exit_4_before_anything_is_created(tmp_path, capsys):
    path = tmp_path / "s.zarr"
    t0 = time.monotonic()
    assert (
        main(
            [
                str(spec_file(tmp_path)),
                "--store",
                str(path),
                "--scheduler",
                "tcp://127.0.0.1:1",
                "--connect-timeout",
                "1",
                "--no-progress",
                "--no-report",
            ]
        )
        == 4
    )
    assert time.monotonic() - t0 < 20
    line = one_line(capsys.readouterr().err)
    assert line.startswith("cluster unreachable: scheduler tcp://127.0.0.1:1: no answer within 1 s")
    assert not path.exists()


def test_a_locked_store_and_another_study_are_conflicts_exit_3(tmp_path, capsys, dask_cluster):
    path = tmp_path / "s.zarr"
    address = dask_cluster.scheduler_address
    with lock.StoreLock(path):
        assert (
            main(
                [str(spec_file(tmp_path)), "--store", str(path), "--scheduler", address, "--no-progress", "--no-report"]
            )
            == 3
        )
        line = one_line(capsys.readouterr().err)
        assert line.startswith(f"refused: store {path} is being written by another sweep (pid {os.getpid()} on ")
    store.prepare_store(path, parse_spec(spec_file(tmp_path).read_text()), ["n_L"])
    assert main([str(spec_file(tmp_path, rate_load="2e-2")), "--store", str(path), "--no-progress", "--no-report"]) == 3
    line = one_line(capsys.readouterr().err)
    assert "refused: the spec's run parameters contradict the store's (rate_load: store 0.01 vs spec 0.02)" in line


def test_messages_keep_their_bracketed_words(tmp_path, capsys):
    """rich markup is off: "[grid]", "[sweep]", "[run]" are printed as written."""
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nname = "x"\n')
    assert main([str(bad)]) == 2
    assert (
        one_line(capsys.readouterr().err)
        == f"invalid spec: {bad}: grid: missing [grid] table with delta, x_s and seeds"
    )
    bad.write_text('[grid]\ndelta = [0.5]\nx_s = [0.3]\n[run]\ndelta = 0.4\n')
    assert main([str(bad)]) == 2
    assert "run.delta: is set by the grid ([grid] delta), not in [run]" in one_line(capsys.readouterr().err)
    # a failed run's reason in the summary keeps its brackets too
    from rich.console import Console

    spec = parse_spec(spec_file(tmp_path).read_text())
    point = spec.points()[0]
    record = {
        "run_id": point.run_id,
        "delta": 0.5,
        "x_s": 0.3,
        "seed": 0,
        "status": "failed",
        "reason": "bad [run] value [bold]x[/]",
    }
    table, failures = summary_table(spec, SweepReport(store=tmp_path, total=1, records={point.run_id: record}))
    console = Console(record=True, width=200)
    console.print(failures)
    assert "bad [run] value [bold]x[/]" in console.export_text()


# --------------------------------------------------------------------------- fuzz: bad specs are refused with exit 2


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value == math.inf else "-inf" if value == -math.inf else repr(value))
        )
    if isinstance(value, (int,)):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    return "[" + ", ".join(_toml_value(v) for v in value) + "]"


def _toml(tables: dict) -> str:
    return "".join(
        f"[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in body.items()) for name, body in tables.items()
    )


junk = st.one_of(st.text(max_size=4), st.booleans(), st.lists(st.text(max_size=2), max_size=2))
bad_delta = st.one_of(st.floats(max_value=0.0), st.floats(min_value=1.0, exclude_min=True), st.just(math.nan), junk)
bad_x_s = st.one_of(
    st.floats(max_value=0.0, exclude_max=True), st.floats(min_value=1.0, exclude_min=True), st.just(math.nan), junk
)
near_duplicates = st.floats(min_value=0.05, max_value=0.9).map(lambda v: [v, v + 1e-12])
key_name = st.from_regex(r"[a-z][a-z_]{0,8}", fullmatch=True)
MUTATIONS = st.one_of(
    st.tuples(st.just("table"), key_name.filter(lambda k: k not in ("sweep", "grid", "run"))),
    st.tuples(st.sampled_from(["sweep", "grid", "run"]), key_name.map(lambda k: "zz_" + k), junk),
    st.tuples(
        st.just("sweep"), st.just("checkpoint_interval_s"), st.one_of(st.floats(max_value=0.0), st.just(math.inf), junk)
    ),
    st.tuples(
        st.just("sweep"), st.just("max_worker_losses"), st.one_of(st.integers(max_value=-1), st.floats(), st.booleans())
    ),
    st.tuples(
        st.just("grid"), st.just("delta"), st.one_of(bad_delta.map(lambda v: [0.5, v]), st.just([]), near_duplicates)
    ),
    st.tuples(st.just("grid"), st.just("x_s"), st.one_of(bad_x_s.map(lambda v: [v]), near_duplicates)),
    st.tuples(
        st.just("grid"),
        st.just("seeds"),
        st.one_of(
            st.integers(max_value=0),
            st.just([0, 0]),
            st.lists(st.integers(max_value=-1), min_size=1, max_size=2),
            st.booleans(),
            st.floats(),
        ),
    ),
    st.tuples(
        st.just("run"),
        st.sampled_from(["n", "rate_load", "phi_step", "rate_compress"]),
        st.one_of(st.integers(max_value=0), st.floats(max_value=0.0), junk),
    ),
    st.tuples(st.just("run"), st.sampled_from(["delta", "x_s", "seed"]), st.floats(0.1, 0.9)),
    st.tuples(st.just("drop"), st.sampled_from(["grid"])),
    st.tuples(st.just("text"), st.sampled_from(["[grid\n", "delta = = 1\n", "[grid]\ndelta = [0.5,\n", "\x00"])),
)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(mutation=MUTATIONS)
def test_fuzzed_bad_specs_are_refused_with_exit_2_before_any_store_exists(mutation, capsys):
    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "never.zarr"
        tables = {"sweep": {"name": "fuzz", "store": str(target)}, "grid": {"delta": [0.5], "x_s": [0.3], "seeds": 1},
                  "run": {"n": 100, "phi_step": 0.01}}
        kind = mutation[0]
        if kind == "table":
            tables[mutation[1]] = {"a": 1}
        elif kind == "drop":
            del tables[mutation[1]]
        elif kind != "text":
            tables[kind][mutation[1]] = mutation[2]
        text = _toml(tables) + (mutation[1] if kind == "text" else "")
        path = Path(tmp) / "fuzz.toml"
        path.write_text(text)
        assert main([str(path), "--no-progress", "--no-report"]) == 2, text
        line = one_line(capsys.readouterr().err)
        assert line.startswith(f"invalid spec: {path}")
        assert not target.exists()


# --------------------------------------------------------------------------- SIGINT with real processes


def _env():
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.slow
@pytest.mark.parametrize("how", ["sigint_to_group", "sigterm_twice_to_coordinator"])
def test_a_stop_signal_checkpoints_running_runs_and_exits_130(tmp_path, dask_client, how):
    """Ctrl-C as a terminal sends it (SIGINT to every process of the group, LocalCluster
    workers included), or `kill PID` to a sweep started in the background by a script
    (SIGTERM to the coordinator alone, which the shell started with SIGINT ignored); the
    second SIGTERM, while the running runs checkpoint, does not cut that short."""
    path = tmp_path / "s.zarr"
    spec = spec_file(tmp_path, seeds=3, n=200, rate_load="5e-4")
    cli = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sweeps.run",
            str(spec),
            "--store",
            str(path),
            "--workers",
            "2",
            "--no-progress",
            "--no-report",
        ],
        env=_env(),
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_ignore_sigint if how.startswith("sigterm") else None,
    )
    try:
        t0 = time.monotonic()
        while not glob.glob(str(path / "checkpoints" / "*.npz")):
            assert cli.poll() is None and time.monotonic() - t0 < 240, "no run checkpointed"
            time.sleep(0.05)
        if how == "sigint_to_group":
            os.killpg(cli.pid, signal.SIGINT)
        else:
            cli.send_signal(signal.SIGTERM)
            time.sleep(0.3)
            if cli.poll() is None:
                cli.send_signal(signal.SIGTERM)
        out, err = cli.communicate(timeout=120)
    finally:
        if cli.poll() is None:
            os.killpg(cli.pid, signal.SIGKILL)
    assert cli.returncode == 130, err
    line = one_line(err)
    assert (
        line.startswith("interrupted: ")
        and "running run(s) checkpointed, lock released; run the same command again to resume" in line
    )
    checkpointed = int(line.split(" running run(s) checkpointed")[0].rsplit(" ", 1)[-1])
    points = parse_spec(spec.read_text()).points()
    assert checkpointed >= 1
    assert len(glob.glob(str(path / "checkpoints" / "*.npz"))) >= checkpointed
    assert not any(store.running_path(path, p.run_id).exists() for p in points)  # every running run stopped
    assert not any(store.read_status(path, p.run_id) for p in points if store.checkpoint_path(path, p.run_id).exists())
    with lock.StoreLock(path) as held:  # released
        assert held.held
    again = run_sweep(parse_spec(spec.read_text()), store=path, client=dask_client, progress=False)
    assert again.ok
    assert sum(bool(store.read_status(path, p.run_id).get("resumed")) for p in points) >= checkpointed


def test_the_local_clusters_own_retry_allowance_is_above_max_worker_losses(tmp_path, monkeypatch):
    """With max_worker_losses = 0 Dask must not fail a queued run itself: the sweep's count decides (sweeps.tasks)."""
    import dask

    from sweeps import run as sweep_run

    seen = {}

    class Stop(Exception):
        pass

    def fake_cluster(workers=None):
        seen["allowed"] = dask.config.get("distributed.scheduler.allowed-failures")
        raise Stop

    monkeypatch.setattr(sweep_run, "make_local_cluster", fake_cluster)
    spec = parse_spec(
        SPEC.format(seeds=1, n=100, rate_load="1e-2").replace(
            "checkpoint_interval_s = 0.2", "checkpoint_interval_s = 0.2\nmax_worker_losses = 0"
        )
    )
    with pytest.raises(Stop):
        run_sweep(spec, store=tmp_path / "s.zarr", progress=False)
    assert seen["allowed"] == 0 + sweep_run.DASK_RETRY_SLACK > 0
    with lock.StoreLock(tmp_path / "s.zarr") as held:  # the lock was released on the way out
        assert held.held


# --------------------------------------------------------------------------- spec limits: exit 2, nothing created


@pytest.mark.parametrize("old, new", [
    ("n = 100", "n = 1000000000"),  # RunParams' radii alone: 7.45 GiB
    ("seeds = 1", "seeds = 100000000"),
    ("phi_step = 0.01", "phi_step = 1e-12"),  # a phi axis of 10^11 samples
])
def test_a_spec_above_its_limits_is_exit_2_before_the_store_exists(tmp_path, capsys, old, new):
    path = tmp_path / "s.zarr"
    spec = tmp_path / "big.toml"
    spec.write_text(SPEC.format(seeds=1, n=100, rate_load="1e-2").replace(old, new))
    for dry in ([], ["--dry-run"]):
        assert main([str(spec), "--store", str(path), "--no-progress", "--no-report", *dry]) == 2
        line = one_line(capsys.readouterr().err)
        assert line.startswith(f"invalid spec: {spec}:") and "above the limit of" in line and "--force" in line
        assert not path.exists()


def test_force_lifts_the_limits_and_a_spec_key_raises_one(tmp_path, capsys):
    spec = tmp_path / "limited.toml"
    text = SPEC.format(seeds=1, n=100, rate_load="1e-2")
    spec.write_text(text.replace('name = "cli"', 'name = "cli"\nlimits = {particles = 50}'))
    assert main([str(spec), "--dry-run"]) == 2
    assert "run.n: 100 particles, above the limit of 50 particles ([sweep] limits)" in one_line(capsys.readouterr().err)
    assert main([str(spec), "--dry-run", "--force", "--store", str(tmp_path / "s.zarr")]) == 0
    out = capsys.readouterr().out
    assert "estimate: 1 run(s) to compute" in out and not (tmp_path / "s.zarr").exists()


# --------------------------------------------------------------------------- --dry-run refuses as the real run does


@pytest.mark.parametrize("case", ["file", "under_file", "not_creatable", "corrupt", "other_study"])
def test_a_dry_run_refuses_a_store_as_the_real_run_does_and_creates_nothing(tmp_path, capsys, case):
    (tmp_path / "afile").write_text("x")
    spec = spec_file(tmp_path)
    target = {"file": tmp_path / "afile", "under_file": tmp_path / "afile" / "s.zarr",
              "not_creatable": Path("/sys/granjam-test.zarr"), "corrupt": tmp_path / "c.zarr",
              "other_study": tmp_path / "o.zarr"}[case]
    if case in ("corrupt", "other_study"):
        store.prepare_store(target, parse_spec(spec_file(tmp_path, rate_load="2e-2").read_text()), ["n_L"])
        if case == "corrupt":
            (target / "zarr.json").write_text((target / "zarr.json").read_text()[:40])
    spec = spec_file(tmp_path)
    before = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    codes, lines = [], []
    for dry in (["--dry-run"], []):  # the real run is refused before any cluster starts
        codes.append(main([str(spec), "--store", str(target), "--no-progress", "--no-report", *dry]))
        lines.append(one_line(capsys.readouterr().err))
        assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == before
    assert codes[0] == codes[1] == (3 if case == "other_study" else 2), lines
    assert lines[0] == lines[1]
    assert not Path("/sys/granjam-test.zarr").exists()


def test_a_dry_run_of_a_good_store_path_leaves_nothing(tmp_path, capsys):
    target = tmp_path / "new" / "s.zarr"
    assert main([str(spec_file(tmp_path)), "--store", str(target), "--dry-run"]) == 0
    assert list(tmp_path.iterdir()) == [tmp_path / "cli.toml"]


# --------------------------------------------------------------------------- storage errors: exit 5, the data stays


def _ending(err: str) -> str:
    """The last line a CLI wrote to stderr; there is no traceback and no worker log of the failure."""
    assert "Traceback" not in err and "Compute Failed" not in err, err
    return [line for line in err.splitlines() if line.strip()][-1]


def _intact(path, record) -> bool:
    return record["status"] == "done" and store.check_run_files(path, record, verify=True) == []


def test_a_refused_worker_write_stops_the_sweep_and_a_rerun_resumes(tmp_path, dask_client):
    """A checkpoint, then a run's data, refused with ENOSPC on a worker (storage_faults): each
    stops the sweep (SweepStorageError, exit code 5 in the CLI), not a failed run; what was
    written before stays intact, nothing half-written reads as data, and the rerun resumes."""
    # a checkpoint at every sample (grid point): the second is refused however fast the run is
    text = SPEC.format(seeds=2, n=100, rate_load="1e-2")
    text = text.replace("checkpoint_interval_s = 0.2", "checkpoint_interval_s = 1e-6")
    spec = parse_spec(text)
    path = tmp_path / "s.zarr"
    seed = {p.seed: p for p in spec.points()}
    faulty = seed[1]
    where = f"while storing run {faulty.run_id} (delta=0.5, x_s=0.3, seed=1)"
    with pytest.raises(SweepStorageError) as info:
        run_sweep(spec, store=path, client=dask_client, runner="storage_faults:checkpoint_refused", progress=False)
    assert str(info.value) == f"cannot write {path}: No space left on device (ENOSPC) {where}"
    assert store.read_status(path, faulty.run_id) is None  # not a failed run: no status at all
    assert store.checkpoint_path(path, faulty.run_id).exists()  # the checkpoint written before the refused one
    assert not store.running_path(path, faulty.run_id).exists()
    other = store.read_status(path, seed[0].run_id)
    assert other is None or _intact(path, other)  # done (intact) or stopped at its checkpoint
    with lock.StoreLock(path) as held:
        assert held.held

    # the run resumes from that checkpoint, computes to its end, and its configurations are refused
    with pytest.raises(SweepStorageError, match=re.escape(f"No space left on device (ENOSPC) {where}")):
        run_sweep(spec, store=path, client=dask_client, runner="storage_faults:configurations_refused", progress=False)
    assert store.read_status(path, faulty.run_id) is None
    assert any(store.cell_chunk_dir(path, "n_L", (0, 0, 1)).iterdir())  # its series chunks were written...
    ds = store.open_results(path)
    assert ds.status.sel(seed=1).item() == "missing" and ds.n_L.sel(seed=1).isnull().all()  # ...and are not data
    done_before = {p.run_id for p in spec.points() if (store.read_status(path, p.run_id) or {}).get("status") == "done"}
    assert all(_intact(path, store.read_status(path, rid)) for rid in done_before)

    again = run_sweep(spec, store=path, client=dask_client, progress=False)
    assert again.ok and set(again.skipped) == done_before
    assert store.read_status(path, faulty.run_id)["resumed"] is True
    assert all(_intact(path, store.read_status(path, p.run_id)) for p in spec.points())


@pytest.mark.slow
def test_the_cli_ends_a_refused_worker_write_with_one_line_and_exit_5(tmp_path):
    path = tmp_path / "s.zarr"
    cli = subprocess.run([sys.executable, "-m", "sweeps.run", str(spec_file(tmp_path, seeds=2)), "--store", str(path),
                          "--workers", "1", "--order", "grid", "--runner", "storage_faults:configurations_refused",
                          "--no-progress", "--no-report"], env=subprocess_env(), cwd=tmp_path, capture_output=True,
                         text=True, timeout=500)
    assert cli.returncode == 5, cli.stderr
    faulty = next(p for p in parse_spec(spec_file(tmp_path, seeds=2).read_text()).points() if p.seed == 1)
    assert _ending(cli.stderr) == (
        f"storage error: cannot write {path}: No space left on device (ENOSPC) while storing run {faulty.run_id} "
        "(delta=0.5, x_s=0.3, seed=1); 1/2 runs done and kept, 0 running run(s) checkpointed, lock released; free "
        f"space or make the store writable, then run the same command again to resume (store {path})")


def test_a_refused_write_of_the_coordinator_is_exit_5_and_leaves_the_store_as_it_was(tmp_path):
    """The template of a larger grid refused (storage_faults wraps sweeps.store.prepare_store):
    one line, exit 5, the store's files unchanged and its lock free."""
    path = tmp_path / "s.zarr"
    store.prepare_store(path, parse_spec(spec_file(tmp_path).read_text()), ["n_L"])
    before = {p: p.read_bytes() for p in path.rglob("*") if p.is_file()}
    cli = subprocess.run([sys.executable, "-m", "storage_faults", "sweeps.store:prepare_store", "ENOSPC", "sweeps.run",
                          str(spec_file(tmp_path, seeds=3)), "--store", str(path), "--no-progress", "--no-report"],
                         env=subprocess_env(), cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert cli.returncode == 5, cli.stderr
    assert _ending(cli.stderr) == (f"storage error: cannot write {path}: No space left on device (ENOSPC); the runs "
                                   "already stored are kept; free space or make the store writable, then run the same "
                                   "command again")
    assert {p: p.read_bytes() for p in path.rglob("*") if p.is_file() and p.name != "sweep.lock"} == before
    with lock.StoreLock(path) as held:
        assert held.held


CHECK_RUNS = """
import json, sys
from sweeps import store
from sweeps.spec import load_spec
path = sys.argv[2]
out = {}
for p in load_spec(sys.argv[1]).points():
    record = store.read_status(path, p.run_id)
    out[p.seed] = None if record is None else [record["status"], store.check_run_files(path, record, verify=True)]
print(json.dumps(out))
"""


@pytest.mark.slow
@pytest.mark.skipif(not private_mounts_work(), reason="needs unshare and mount (a tmpfs in a private mount namespace)")
def test_a_full_disk_is_exit_5_and_a_rerun_after_freeing_space_resumes(tmp_path, dask_client):
    """A real ENOSPC: the store on a small tmpfs (in a mount namespace of the test's own), the
    disk filled up to 200 kB, a larger grid run on it: exit 5 with one line, the run done
    before intact; the filler removed, the same command completes the grid."""
    one, two = spec_file(tmp_path, seeds=1), tmp_path / "two.toml"
    two.write_text(SPEC.format(seeds=2, n=100, rate_load="1e-2"))
    assert run_sweep(parse_spec(one.read_text()), store=tmp_path / "s.zarr", client=dask_client, progress=False).ok
    (tmp_path / "check.py").write_text(CHECK_RUNS)
    disk = tmp_path / "disk"
    disk.mkdir()
    run = (f"{sys.executable} -m sweeps.run {two} --store {disk / 's.zarr'} --workers 1 --no-progress --no-report")
    script = "\n".join([
        f"mount -t tmpfs -o size=16m tmpfs {disk} || exit 99",
        f"cp -a {tmp_path / 's.zarr'} {disk / 's.zarr'}",
        f"{sys.executable} -c \"import os; s = os.statvfs('{disk}'); "
        f"open('{disk / 'filler'}', 'wb').write(bytes(s.f_bavail * s.f_frsize - 200_000))\"",
        f"{run} > {tmp_path / 'full.out'} 2> {tmp_path / 'full.err'}; echo $? > {tmp_path / 'full.rc'}",
        f"{sys.executable} {tmp_path / 'check.py'} {two} {disk / 's.zarr'} > {tmp_path / 'full.json'}",
        f"rm {disk / 'filler'}",
        f"{run} > {tmp_path / 'freed.out'} 2> {tmp_path / 'freed.err'}; echo $? > {tmp_path / 'freed.rc'}",
        f"{sys.executable} {tmp_path / 'check.py'} {two} {disk / 's.zarr'} > {tmp_path / 'freed.json'}",
    ])
    done = in_private_mounts(script, timeout=580)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "full.rc").read_text().strip() == "5", (tmp_path / "full.err").read_text()
    line = _ending((tmp_path / "full.err").read_text())
    assert line.startswith(f"storage error: cannot write {disk / 's.zarr'}")
    assert "No space left on device (ENOSPC)" in line
    full = json.loads((tmp_path / "full.json").read_text())
    assert full["0"] == ["done", []] and full["1"] is None  # the run done before: intact; the new one: not done
    assert (tmp_path / "freed.rc").read_text().strip() == "0", (tmp_path / "freed.err").read_text()
    assert "1 run(s) computed, 1 already done" in (tmp_path / "freed.out").read_text()
    assert json.loads((tmp_path / "freed.json").read_text()) == {"0": ["done", []], "1": ["done", []]}


def test_a_spec_file_that_is_not_utf8_is_exit_2_with_one_line(tmp_path, capsys):
    spec = tmp_path / "latin1.toml"
    spec.write_bytes(SPEC.format(seeds=1, n=100, rate_load="1e-2").replace('"cli"', '"cl\xef"').encode("latin-1"))
    assert main([str(spec), "--store", str(tmp_path / "s.zarr")]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"invalid spec: {spec}:2: spec: not UTF-8 text: byte 0xef at offset 18 cannot be decoded")
    assert not (tmp_path / "s.zarr").exists()
