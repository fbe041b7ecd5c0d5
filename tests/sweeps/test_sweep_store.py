"""The store without Dask: template, extension, one-run writes, masking, lock (synthetic series)."""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from granjam.params import RunParams
import xarray as xr

from sweeps import store
from sweeps.spec import parse_spec

SPEC = """\
[grid]
delta = [0.5, 0.73]
x_s = [0.1]
seeds = 2
[run]
n = 100
phi_step = 0.01
"""
VARIABLES = ["n_L", "pressure"]


def synthetic_series(params, offset=0.0):
    """A run-shaped Dataset (branch, phi) on the run's own grid, values that identify the run."""
    k0 = int(np.ceil(params.phi_0 / params.phi_step - 1e-9))
    k1 = int(np.floor(params.phi_max / params.phi_step + 1e-9))
    phi = np.round(np.arange(k0, k1 + 1) * params.phi_step, 10)
    base = params.delta * 100 + params.x_s * 10 + params.seed + offset
    data = {v: (("branch", "phi"), base + np.arange(2 * phi.size).reshape(2, phi.size) + i) for i, v in enumerate(VARIABLES)}
    return xr.Dataset(data, coords={"branch": ["load", "unload"], "phi": phi})


def write_done(path, cells, point, series):
    store.write_run_series(path, cells[point.key], series, point.params.phi_step)
    store.write_json_atomic(store.status_path(path, point.run_id), {"status": "done", "steps": 7, "wall_s": 1.0})


def test_template_write_and_open(tmp_path):
    spec = parse_spec(SPEC)
    path = tmp_path / "s.zarr"
    cells = store.prepare_store(path, spec, VARIABLES)
    ds = store.open_results(path)
    assert ds.n_L.dims == store.SERIES_DIMS
    assert ds.n_L.chunks is not None  # lazily dask-backed
    assert list(ds.branch.values) == ["load", "unload"]
    assert np.isnan(ds.n_L.values).all() and (ds.status == "missing").all()
    points = spec.points()
    series = {p.run_id: synthetic_series(p.params) for p in points}
    for p in points[:3]:
        write_done(path, cells, p, series[p.run_id])
    # the fourth run wrote its chunks but has no status: it must not be visible
    store.write_run_series(path, cells[points[3].key], series[points[3].run_id], 0.01)
    ds = store.open_results(path)
    for p in points[:3]:
        got = ds.sel(delta=p.delta, x_s=p.x_s, seed=p.seed).sel(phi=series[p.run_id].phi)
        for v in VARIABLES:
            np.testing.assert_array_equal(got[v].values, series[p.run_id][v].values)
        assert str(got.status.values) == "done" and int(got.steps) == 7
    assert np.isnan(ds.n_L.sel(delta=0.73, x_s=0.1, seed=1).values).all()
    raw = store.open_results(path, only_done=False)
    assert not np.isnan(raw.n_L.sel(delta=0.73, x_s=0.1, seed=1).values).all()


def test_extension_keeps_old_runs_and_sorts_coordinates(tmp_path):
    path = tmp_path / "s.zarr"
    spec = parse_spec(SPEC)
    cells = store.prepare_store(path, spec, VARIABLES)
    first = spec.points()[0]
    write_done(path, cells, first, synthetic_series(first.params))
    # more grid points, a lower delta (appended, sorted on read) and a higher phi_max
    bigger = parse_spec(SPEC.replace("delta = [0.5, 0.73]", "delta = [0.73, 0.5, 0.45]").replace("seeds = 2", "seeds = 3")
                        .replace("phi_step = 0.01", "phi_step = 0.01\nphi_max = 0.75"))
    with pytest.raises(store.StoreError, match="phi_max"):
        store.prepare_store(path, bigger, VARIABLES)  # phi_max is a shared run parameter: contradiction
    bigger = parse_spec(SPEC.replace("delta = [0.5, 0.73]", "delta = [0.73, 0.5, 0.45]").replace("seeds = 2", "seeds = 3"))
    cells2 = store.prepare_store(path, bigger, VARIABLES)
    assert cells2[first.key] == cells[first.key]
    ds = store.open_results(path)
    assert list(ds.delta.values) == [0.45, 0.5, 0.73] and list(ds.seed.values) == [0, 1, 2]
    got = ds.sel(delta=first.delta, x_s=first.x_s, seed=first.seed)
    ref = synthetic_series(first.params)
    np.testing.assert_array_equal(got.n_L.sel(phi=ref.phi).values, ref.n_L.values)
    assert ds.delta.size * ds.x_s.size * ds.seed.size == 9


def test_contradicting_parameters_are_refused(tmp_path):
    path = tmp_path / "s.zarr"
    store.prepare_store(path, parse_spec(SPEC), VARIABLES)
    default = RunParams().rate_load  # the spec leaves rate_load at its default
    with pytest.raises(store.StoreError, match=rf"rate_load: store {default} vs spec 0.002.*new store"):
        store.check_compatible(store.read_store_info(path), parse_spec(SPEC + "rate_load = 2e-3\n"))
    with pytest.raises(store.StoreError, match="phi_step"):
        store.check_compatible(store.read_store_info(path), parse_spec(SPEC.replace("phi_step = 0.01", "phi_step = 0.005")))


def test_lock_refuses_a_second_sweep_and_takes_over_a_stale_lock(tmp_path):
    path = tmp_path / "s.zarr"
    with store.StoreLock(path):
        with pytest.raises(store.StoreLockedError, match=f"pid {os.getpid()}"):
            store.StoreLock(path).acquire()
    assert not store.lock_path(path).exists()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True).stdout
    store.lock_path(path).write_text(json.dumps({"pid": int(dead), "host": socket.gethostname(), "started": "x"}))
    with store.StoreLock(path) as lock:
        assert lock.held
    store.lock_path(path).write_text(json.dumps({"pid": 1, "host": "some-other-host", "started": "x"}))
    with pytest.raises(store.StoreLockedError, match="some-other-host"):
        store.StoreLock(path).acquire()


def test_checkpoint_roundtrip_is_exact(tmp_path):
    state = {"pos": np.random.default_rng(0).random((5, 3)), "step": np.array(17), "label": np.array("phi_max")}
    store.save_checkpoint(tmp_path, "r1", state)
    back = store.load_checkpoint(tmp_path, "r1")
    assert set(back) == set(state)
    for k in state:
        np.testing.assert_array_equal(back[k], state[k])
        assert back[k].dtype == state[k].dtype
    store.checkpoint_path(tmp_path, "r1").write_bytes(b"garbage")
    assert store.load_checkpoint(tmp_path, "r1") is None


def test_a_series_the_code_adds_later_gets_an_array_nan_for_old_runs(tmp_path):
    path = tmp_path / "s.zarr"
    spec = parse_spec(SPEC)
    cells = store.prepare_store(path, spec, VARIABLES)
    first = spec.points()[0]
    write_done(path, cells, first, synthetic_series(first.params))
    store.prepare_store(path, spec, VARIABLES + ["n_S"])
    ds = store.open_results(path)
    assert "n_S" in ds.data_vars and np.isnan(ds.n_S.values).all()
    assert np.isfinite(ds.n_L.sel(delta=first.delta, x_s=first.x_s, seed=first.seed, branch="load").values).any()
