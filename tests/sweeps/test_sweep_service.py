"""The sweep service end to end on the session's 2-worker LocalCluster, with tiny real runs."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import sweeps
from granjam.protocol import Schedule, run_protocol
from sweeps import store
from sweeps.run import main, run_sweep
from sweeps.spec import parse_spec

ROOT = Path(__file__).resolve().parents[2]

TINY = """\
[sweep]
name = "tiny"
checkpoint_interval_s = 0.2

[grid]
delta = {delta}
x_s = {x_s}
seeds = {seeds}

[run]
n = {n}
rate_compress = 1e-2
rate_load = {rate_load}
phi_step = 0.01
relax_max_time = 20.0
"""


def tiny(delta="[0.5, 0.73]", x_s="[0.3]", seeds="2", n=100, rate_load="1e-2"):
    return parse_spec(TINY.format(delta=delta, x_s=x_s, seeds=seeds, n=n, rate_load=rate_load), "tiny.toml")


def assert_run_matches(ds, path, point, direct):
    """Store content of one run equals a direct protocol run, bit for bit (series and configurations)."""
    got = ds.sel(delta=point.delta, x_s=point.x_s, seed=point.seed)
    inside = got.sel(phi=direct.series.phi)
    for name in direct.series.data_vars:
        np.testing.assert_array_equal(
            inside[name].values, direct.series[name].transpose("branch", "phi").values, err_msg=name
        )
    outside = got.drop_sel(phi=direct.series.phi.values)
    assert all(np.isnan(outside[v].values).all() for v in direct.series.data_vars)
    configs = sweeps.load_configurations(path, point.delta, point.x_s, point.seed)
    assert [(c.label, c.branch, c.phi) for c in configs] == [(c.label, c.branch, c.phi) for c in direct.configs]
    for a, b in zip(configs, direct.configs):
        for name in ("pos", "radius", "species", "q6"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            assert getattr(a, name).dtype == getattr(b, name).dtype
        assert a.box == b.box


def test_end_to_end_store_matches_direct_runs_and_readme_queries(tmp_path, dask_client):
    spec = tiny(delta="[0.73, 0.5]", x_s="[0.1, 0.3]")
    path = tmp_path / "study.zarr"
    report = run_sweep(spec, store=path, client=dask_client, progress=False)
    assert report.ok and report.done == 8 and len(report.computed) == 8
    ds = sweeps.open_results(path)
    assert ds.n_S.dims == ("delta", "x_s", "seed", "branch", "phi")
    assert list(ds.delta.values) == [0.5, 0.73] and list(ds.x_s.values) == [0.1, 0.3] and list(ds.seed.values) == [0, 1]
    assert list(ds.branch.values) == ["load", "unload"]
    # the store's phi grid spans every run's default bounds (granjam.params.default_phi_bounds)
    k_lo = min(int(np.floor(p.params.phi_0 / 0.01 + 1e-9)) for p in spec.points())
    k_hi = max(int(np.ceil(p.params.phi_max / 0.01 - 1e-9)) for p in spec.points())
    np.testing.assert_allclose(ds.phi.values, np.round(np.arange(k_lo, k_hi + 1) * 0.01, 10))
    assert (ds.status == "done").all() and (ds.steps > 0).all()
    for point in (spec.points()[0], spec.points()[-1]):
        assert_run_matches(ds, path, point, run_protocol(point.params))

    # the queries of docs/guide/querying.md
    curve = ds.n_S.sel(delta=0.5, x_s=0.3, seed=0, branch="unload")
    own = Schedule.of(next(p for p in spec.points() if p.key == (0.5, 0.3, 0)).params).phi  # the run's own phi range
    assert curve.dims == ("phi",) and np.isfinite(curve.sel(phi=own).values).all()
    mean = ds.n_S.sel(delta=0.5, x_s=0.3, branch="unload").mean("seed")
    np.testing.assert_allclose(mean.values, ds.n_S.sel(delta=0.5, x_s=0.3, branch="unload").values.mean(axis=0))
    at_phi = ds.z.sel(phi=0.65, branch="unload").mean("seed")
    assert at_phi.dims == ("delta", "x_s") and np.isfinite(at_phi.values).all()
    table = ds.q_LL6.sel(branch="unload").sel(phi=slice(0.6, 0.7)).max("phi").mean("seed").compute()
    assert table.shape == (2, 2)
    configs = sweeps.load_configurations(path, delta=0.5, x_s=0.3, seed=0)
    top = next(c for c in configs if c.label == "phi_max")
    phi_max = next(p for p in spec.points() if p.key == (0.5, 0.3, 0)).params.phi_max
    assert top.pos.shape == (100, 3) and top.phi == pytest.approx(np.floor(phi_max / 0.01 + 1e-9) * 0.01)
    with pytest.raises(KeyError):
        sweeps.load_configurations(path, delta=0.4, x_s=0.3, seed=0)

    # every run stores its realised X_S (N_S rounded to an integer): the small particles'
    # share of the volume of the run's actual particles, which differs from the nominal X_S
    records = sweeps.run_records(path)
    off_nominal = []
    for point in spec.points():
        config = sweeps.load_configurations(path, point.delta, point.x_s, point.seed)[0]
        volume = config.radius**3
        share = volume[config.species == 1].sum() / volume.sum()
        stored = float(ds.x_s_realised.sel(delta=point.delta, x_s=point.x_s, seed=point.seed))
        assert stored == pytest.approx(share, rel=1e-12)
        assert records[point.run_id]["n_small"] == int((config.species == 1).sum())
        off_nominal.append(abs(stored - point.x_s))
    assert max(off_nominal) > 1e-3


class _SubmitSpy:
    """The session's client, recording which run each submit carries and its Dask priority."""

    def __init__(self, client):
        self._client, self.submitted = client, []

    def submit(self, fn, task, **kwargs):
        self.submitted.append((task.run_id, kwargs.get("priority")))
        return self._client.submit(fn, task, **kwargs)

    def __getattr__(self, name):
        return getattr(self._client, name)


@pytest.mark.parametrize("order", ["longest", "cheapest", "grid"])
def test_runs_are_submitted_in_the_order_of_their_estimated_cost(tmp_path, dask_client, order):
    from granjam.cost import estimate_run

    spec = tiny(delta="[0.73, 0.5]", seeds="1")
    cost = {p.run_id: estimate_run(p.params).core_s for p in spec.points()}
    grid = [p.run_id for p in spec.points()]
    assert cost[grid[0]] < cost[grid[1]]  # delta 0.5 costs more per particle-step than 0.73
    spy = _SubmitSpy(dask_client)
    report = run_sweep(spec, store=tmp_path / "s.zarr", client=spy, progress=False, order=order)
    assert report.ok
    expected = {"longest": grid[::-1], "cheapest": grid, "grid": grid}[order]
    assert [rid for rid, _ in spy.submitted] == expected
    priorities = [priority for _, priority in spy.submitted]
    assert priorities == sorted(priorities, reverse=True) and len(set(priorities)) == len(priorities)


def test_resume_redo_and_extend(tmp_path, dask_client):
    path = tmp_path / "study.zarr"
    spec = tiny()
    assert run_sweep(spec, store=path, client=dask_client, progress=False).ok
    stamps = {p.run_id: store.status_path(path, p.run_id).stat().st_mtime_ns for p in spec.points()}

    again = run_sweep(spec, store=path, client=dask_client, progress=False)
    assert again.ok and again.computed == [] and len(again.skipped) == 4

    victim = spec.points()[1]
    store.status_path(path, victim.run_id).unlink()
    redo = run_sweep(spec, store=path, client=dask_client, progress=False)
    assert redo.ok and redo.computed == [victim.run_id]
    for p in spec.points():
        if p.run_id != victim.run_id:
            assert store.status_path(path, p.run_id).stat().st_mtime_ns == stamps[p.run_id]

    bigger = tiny(delta="[0.5, 0.73, 0.6]", seeds="[0, 1, 2]")
    grown = run_sweep(bigger, store=path, client=dask_client, progress=False)
    new = {p.run_id for p in bigger.points()} - {p.run_id for p in spec.points()}
    assert grown.ok and set(grown.computed) == new and len(new) == 9 - 4
    ds = sweeps.open_results(path)
    assert list(ds.delta.values) == [0.5, 0.6, 0.73] and list(ds.seed.values) == [0, 1, 2]
    assert (ds.status == "done").all()
    assert_run_matches(ds, path, victim, run_protocol(victim.params))

    # a spec whose run parameters contradict the store's is refused; the store is untouched
    before = sorted(str(p) for p in path.rglob("*"))
    with pytest.raises(store.StoreError, match="rate_load"):
        run_sweep(tiny(rate_load="2e-2"), store=path, client=dask_client, progress=False)
    assert sorted(str(p) for p in path.rglob("*")) == before
    # ... unless a new store is named
    assert run_sweep(
        tiny(rate_load="2e-2", delta="[0.73]", seeds="1"),
        store=tmp_path / "other.zarr",
        client=dask_client,
        progress=False,
    ).ok


def test_second_sweep_on_the_same_store_is_refused(tmp_path, dask_client):
    path = tmp_path / "study.zarr"
    with store.StoreLock(path):
        with pytest.raises(store.StoreLockedError, match="another sweep"):
            run_sweep(tiny(), store=path, client=dask_client, progress=False)


def test_a_failing_run_is_recorded_and_the_others_complete(tmp_path, dask_client):
    path = tmp_path / "study.zarr"
    spec = tiny(delta="[0.73]", seeds="3")
    report = run_sweep(spec, store=path, client=dask_client, runner="sweep_faults:run_protocol", progress=False)
    assert not report.ok and report.done == 2 and report.failed == 1
    failed = store.read_status(path, spec.points()[1].run_id)
    assert (
        failed["status"] == "failed"
        and "injected failure" in failed["reason"]
        and "SimulationError" in failed["reason"]
    )
    ds = sweeps.open_results(path)
    assert list(ds.status.sel(delta=0.73, x_s=0.3).values) == ["done", "failed", "done"]
    assert np.isnan(ds.n_L.sel(delta=0.73, x_s=0.3, seed=1).values).all()
    # a re-run redoes the failed run only (here it fails again, the exit code says so)
    again = run_sweep(spec, store=path, client=dask_client, runner="sweep_faults:run_protocol", progress=False)
    assert again.computed == [spec.points()[1].run_id] and not again.ok


def _wait_for(condition, timeout=60.0, step=0.02):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = condition()
        if value:
            return value
        time.sleep(step)
    raise TimeoutError("condition not met")


@pytest.mark.slow
def test_worker_killed_mid_run_resumes_from_its_checkpoint_bit_for_bit(tmp_path, dask_client):
    path = tmp_path / "study.zarr"
    spec = tiny(delta="[0.5]", seeds="2", n=200, rate_load="5e-4")
    victim = spec.points()[0]
    result = {}
    thread = threading.Thread(
        target=lambda: result.update(report=run_sweep(spec, store=path, client=dask_client, progress=False))
    )
    thread.start()
    try:
        _wait_for(lambda: store.checkpoint_path(path, victim.run_id).exists())
        running = json.loads(store.running_path(path, victim.run_id).read_text())
        os.kill(running["pid"], signal.SIGKILL)
    finally:
        thread.join(timeout=240)
    report = result["report"]
    assert report.ok and report.done == 2
    record = store.read_status(path, victim.run_id)
    assert record["status"] == "done" and record["resumed"] is True and record["pid"] != running["pid"]
    # each run exactly once: one folder per run, all done, no checkpoint left
    assert sorted(d.name for d in store.runs_dir(path).iterdir()) == sorted(p.run_id for p in spec.points())
    assert not any(store.checkpoint_path(path, p.run_id).exists() for p in spec.points())
    ds = sweeps.open_results(path)
    assert_run_matches(ds, path, victim, run_protocol(victim.params))
    dask_client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_scheduler_and_workers_as_separate_processes(tmp_path):
    """The docker-compose topology without Docker: `dask scheduler`, two `dask worker`, the CLI."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [
        subprocess.Popen(
            dask + ["--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            env=env,
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "distributed.cli.dask_worker",
                        address,
                        "--nthreads",
                        "1",
                        "--nworkers",
                        "1",
                        "--no-dashboard",
                    ],
                    env=env,
                    cwd=tmp_path,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        spec_file = tmp_path / "tiny.toml"
        spec_file.write_text(TINY.format(delta="[0.5, 0.73]", x_s="[0.3]", seeds=2, n=100, rate_load="1e-2"))
        cli = subprocess.run(
            [
                sys.executable,
                "-m",
                "sweeps.run",
                str(spec_file),
                "--scheduler",
                address,
                "--workers",
                "2",
                "--store",
                str(tmp_path / "shared" / "study.zarr"),
                "--no-progress",
                "--no-report",
            ],
            env=env,
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=180,
        )
        assert cli.returncode == 0, cli.stdout + cli.stderr
        assert "4/4 done" in cli.stdout
        ds = sweeps.open_results(tmp_path / "shared" / "study.zarr")
        assert (ds.status == "done").all() and ds.sizes["delta"] == 2
        hosts = {
            json.loads(store.status_path(tmp_path / "shared" / "study.zarr", rid).read_text())["pid"]
            for rid in ds.run_id.values.ravel()
        }
        assert len(hosts) == 2  # both worker processes ran runs
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_cli_exit_code_and_summary(tmp_path, dask_cluster, capsys):
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(TINY.format(delta="[0.73]", x_s="[0.3]", seeds=1, n=100, rate_load="1e-2"))
    store_path = tmp_path / "study.zarr"
    assert main([str(spec_file), "--scheduler", dask_cluster.scheduler_address, "--store", str(store_path)]) == 0
    out = capsys.readouterr()
    assert "1/1 done" in out.out and "1 run(s) computed" in out.out
    assert "runs: 1 done, 0 running, 0 failed of 1" in out.err
    # the report is written at the end of every sweep
    index = tmp_path / "study-report" / "report.md"
    assert f"report: {index}" in out.out and index.stat().st_size > 0
    assert (
        main(
            [
                str(spec_file),
                "--scheduler",
                dask_cluster.scheduler_address,
                "--store",
                str(store_path),
                "--no-progress",
                "--no-report",
            ]
        )
        == 0
    )
    assert "0 run(s) computed, 1 already done" in capsys.readouterr().out


@pytest.mark.slow
def test_finished_runs_are_durable_when_the_coordinator_dies(tmp_path, dask_cluster, dask_client):
    """SIGKILL the CLI while its runs execute: the workers still write them; a re-run computes nothing."""
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(TINY.format(delta="[0.5]", x_s="[0.3]", seeds=2, n=200, rate_load="5e-4"))
    path = tmp_path / "study.zarr"
    spec = parse_spec(spec_file.read_text())
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cli = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sweeps.run",
            str(spec_file),
            "--scheduler",
            dask_cluster.scheduler_address,
            "--store",
            str(path),
            "--no-progress",
            "--no-report",
        ],
        env=env,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )

    def started(point):
        return store.running_path(path, point.run_id).exists() or store.read_status(path, point.run_id)

    try:
        # the CLI's start (imports, the scheduler, the submission) is slow on a loaded machine:
        # wait while it lives, for every run to have started on a worker
        _wait_for(lambda: cli.poll() is not None or all(started(p) for p in spec.points()), timeout=300)
        assert cli.poll() is None, f"the CLI exited ({cli.returncode}) before its runs started"
        running = [p.run_id for p in spec.points() if store.running_path(path, p.run_id).exists()]
    finally:
        cli.kill()
        cli.wait()
    assert running, "both runs were done before the CLI was killed: nothing was left to the workers"
    assert store.lock_path(path).exists()  # left behind by the killed coordinator
    _wait_for(lambda: all(store.read_status(path, p.run_id) for p in spec.points()), timeout=120)
    assert all(store.read_status(path, p.run_id)["status"] == "done" for p in spec.points())
    again = run_sweep(spec, store=path, client=dask_client, progress=False)  # takes over the stale lock
    assert again.ok and again.computed == []


@pytest.mark.slow
def test_max_worker_losses_0_fails_only_the_run_whose_worker_died_and_a_rerun_redoes_it(tmp_path, dask_client):
    """Kill the worker of a running run while others wait: only that run fails; a re-run redoes it."""
    path = tmp_path / "study.zarr"
    spec = parse_spec(TINY.format(delta="[0.5]", x_s="[0.3]", seeds=4, n=200, rate_load="5e-4").replace(
        "checkpoint_interval_s = 0.2", "checkpoint_interval_s = 0.2\nmax_worker_losses = 0"), "tiny.toml")
    result = {}
    thread = threading.Thread(
        target=lambda: result.update(report=run_sweep(spec, store=path, client=dask_client, progress=False))
    )
    thread.start()
    try:
        running = _wait_for(lambda: [p for p in spec.points() if store.checkpoint_path(path, p.run_id).exists()
                                     and store.running_path(path, p.run_id).exists()])
        victim = running[0]
        os.kill(json.loads(store.running_path(path, victim.run_id).read_text())["pid"], signal.SIGKILL)
    finally:
        thread.join(timeout=300)
    report = result["report"]
    status = {p.run_id: report.records[p.run_id]["status"] for p in spec.points()}
    assert status[victim.run_id] == "failed"
    assert report.records[victim.run_id]["reason"] == "worker lost 1 time(s) while running it (max_worker_losses = 0)"
    assert [s for rid, s in status.items() if rid != victim.run_id] == [
        "done"
    ] * 3  # the queued ones never started there
    dask_client.wait_for_workers(2, timeout=60)
    again = run_sweep(spec, store=path, client=dask_client, progress=False)
    assert again.computed == [victim.run_id] and again.ok
    assert store.read_status(path, victim.run_id)["resumed"] is True


@pytest.mark.slow
def test_deleted_truncated_and_altered_files_are_found_and_recomputed(tmp_path, dask_cluster, dask_client, capsys):
    """Damage four done runs four ways; a rerun recomputes those whose sizes changed, --verify the altered one."""
    path = tmp_path / "study.zarr"
    spec = tiny()
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(TINY.format(delta="[0.5, 0.73]", x_s="[0.3]", seeds=2, n=100, rate_load="1e-2"))
    assert run_sweep(spec, store=path, client=dask_client, progress=False).ok
    a, b, c, d = spec.points()
    files = {p.run_id: store.read_status(path, p.run_id)["files"] for p in spec.points()}
    assert all(
        any(f.startswith("n_S/c/") for f in fs) and any("/configurations/" in f for f in fs) for fs in files.values()
    )
    (path / next(f for f in files[a.run_id] if f.startswith("n_L/"))).unlink()  # a deleted chunk
    chunk = path / next(f for f in files[b.run_id] if f.startswith("z/"))
    chunk.write_bytes(chunk.read_bytes()[:-7])  # a truncated chunk
    import shutil

    shutil.rmtree(store.run_dir(path, c.run_id) / "configurations")  # a deleted configurations folder
    config = path / next(f for f in files[d.run_id] if "/configurations/pos/c/" in f)
    data = bytearray(config.read_bytes())
    data[len(data) // 2] ^= 0x55
    config.write_bytes(bytes(data))  # same size, other bytes
    ds = sweeps.open_results(path)
    assert sorted(ds.status.values.ravel()) == ["damaged"] * 3 + ["done"]
    with pytest.raises(
        store.StoreReadError, match=rf"^run {d.run_id}: variable configurations/pos: file {config}: checksum mismatch"
    ):
        sweeps.load_configurations(path, d.delta, d.x_s, d.seed)

    address = dask_cluster.scheduler_address
    assert main([str(spec_file), "--store", str(path), "--scheduler", address, "--no-progress", "--no-report"]) == 0
    out = capsys.readouterr()
    assert "3 run(s) computed (3 of them damaged), 1 already done" in out.out
    damaged_lines = [line for line in out.err.splitlines() if line.startswith("damaged: ")]
    assert len(damaged_lines) == 3 and any(
        f"run {a.run_id}: variable n_L: file " in line and ": missing" in line for line in damaged_lines
    )
    assert (
        main([str(spec_file), "--store", str(path), "--scheduler", address, "--no-progress", "--no-report", "--verify"])
        == 0
    )
    assert "1 run(s) computed (1 of them damaged), 3 already done" in capsys.readouterr().out
    ds = sweeps.open_results(path, verify=True)
    assert (ds.status == "done").all()
    for point in (a, d):
        assert_run_matches(ds, path, point, run_protocol(point.params))


def test_raising_the_fire_step_cap_reruns_only_the_failed_runs_from_their_checkpoints(tmp_path, dask_client):
    path = tmp_path / "qs.zarr"
    text = TINY.format(delta="[1.0]", x_s="[0.0]", seeds="2", n=200, rate_load="1e-2").replace(
        "phi_step = 0.01", "phi_step = 4e-3"
    )
    text = text.replace(
        "checkpoint_interval_s = 0.2", "checkpoint_interval_s = 1e-6"
    )  # a checkpoint at every boundary, on any machine
    text += 'protocol = "quasistatic"\nphi_0 = 0.60\nphi_max = 0.68\nrate_compress = 5e-3\nkeep_every = 0.02\n'
    text = text.replace("rate_compress = 1e-2\n", "")
    capped = parse_spec(text + "fire_max_steps = 3000\n", "qs.toml")
    first = run_sweep(capped, store=path, client=dask_client, progress=False)
    assert first.failed == 2 and first.done == 0
    assert all("max_steps = 3000" in store.read_status(path, p.run_id)["reason"] for p in capped.points())
    spec = parse_spec(text, "qs.toml")
    assert [p.run_id for p in spec.points()] == [p.run_id for p in capped.points()]
    again = run_sweep(spec, store=path, client=dask_client, progress=False)
    assert again.ok and sorted(again.computed) == sorted(p.run_id for p in spec.points())
    ds = sweeps.open_results(path)
    for p in spec.points():
        record = store.read_status(path, p.run_id)
        assert record["status"] == "done" and record["resumed"] and record["params"]["fire_max_steps"] == 10_000_000
        assert_run_matches(ds, path, p, run_protocol(p.params))
    # a third sweep finds every run done and computes nothing
    assert run_sweep(spec, store=path, client=dask_client, progress=False).computed == []
