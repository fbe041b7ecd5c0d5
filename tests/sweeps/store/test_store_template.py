"""The store without Dask: template, extension, one-run writes, masking (synthetic series); the lock: test_lock.py."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from granjam.params import RunParams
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
    data = {v: (("branch", "phi"), base + np.arange(2 * phi.size).reshape(2, phi.size) + i)
            for i, v in enumerate(VARIABLES)}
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
    bigger = parse_spec(SPEC.replace("delta = [0.5, 0.73]", "delta = [0.73, 0.5, 0.45]")
                        .replace("seeds = 2", "seeds = 3")
                        .replace("phi_step = 0.01", "phi_step = 0.01\nphi_max = 0.75"))
    with pytest.raises(store.StoreError, match="phi_max"):
        store.prepare_store(path, bigger, VARIABLES)  # phi_max is a shared run parameter: contradiction
    bigger = parse_spec(SPEC.replace("delta = [0.5, 0.73]", "delta = [0.73, 0.5, 0.45]")
                        .replace("seeds = 2", "seeds = 3"))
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
        finer = parse_spec(SPEC.replace("phi_step = 0.01", "phi_step = 0.005"))
        store.check_compatible(store.read_store_info(path), finer)


def test_order_seed_stays_out_of_default_stores_and_a_shuffled_spec_needs_its_own(tmp_path):
    """A store made before RunParams.order_seed existed records no order_seed: a default spec (or one
    with order_seed = 0) still matches it, and one with order_seed = 3 is refused naming the field."""
    from sweeps.attributes import protocol_text, shared_parameters

    path = tmp_path / "s.zarr"
    spec = parse_spec(SPEC)
    store.prepare_store(path, spec, VARIABLES)
    info = store.read_store_info(path)
    assert "order_seed" not in info["run_params"]
    attrs = xr.open_zarr(path).attrs
    assert "order_seed" not in attrs and "order_seed" not in attrs["protocol"]
    store.check_compatible(info, parse_spec(SPEC + "order_seed = 0\n"))
    store.prepare_store(path, parse_spec(SPEC.replace("seeds = 2", "seeds = 3") + "order_seed = 0\n"), VARIABLES)
    with pytest.raises(store.StoreError, match=r"order_seed: store None vs spec 3"):
        store.check_compatible(store.read_store_info(path), parse_spec(SPEC + "order_seed = 3\n"))
    shuffled = parse_spec(SPEC + "order_seed = 3\n")
    other = tmp_path / "shuffled.zarr"
    store.prepare_store(other, shuffled, VARIABLES)
    assert store.read_store_info(other)["run_params"]["order_seed"] == 3
    shared = shared_parameters(shuffled.run_defaults, [p.key for p in shuffled.points()])
    assert shared["order_seed"] == 3 and "order_seed = 3" in protocol_text(shared)
    assert "order_seed" not in protocol_text(shared_parameters(spec.run_defaults, [p.key for p in spec.points()]))
    from sweeps.report.build import protocol_text as report_protocol

    assert report_protocol(spec.run_defaults) == "dynamic protocol (rate_load 0.0003, rate_unload 3e-05)"
    assert report_protocol(shuffled.run_defaults).endswith(", particle arrays permuted (order_seed 3)")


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


def test_extending_with_a_value_near_a_stored_one_adds_no_cell_and_relabels_none(tmp_path):
    path = tmp_path / "s.zarr"
    spec = parse_spec(SPEC)
    store.prepare_store(path, spec, VARIABLES)
    near = parse_spec(SPEC.replace("x_s = [0.1]", "x_s = [0.1000000000001, 0.2]"))
    cells = store.prepare_store(path, near, VARIABLES)
    info = store.read_store_info(path)
    ds = store.open_results(path)
    assert list(ds.x_s.values) == [0.1, 0.2]
    n_cells = ds.delta.size * ds.x_s.size * ds.seed.size
    assert len(info["runs"]) == n_cells == 8  # one run id per cell
    assert len(set(cells.values())) == len(cells) == 8
    assert {p.run_id for p in spec.points()} <= set(info["runs"])


def write_done_with_files(path, cells, point, series):
    """As a worker does: chunks, then a status that records every file's size and crc32."""
    store.write_run_series(path, cells[point.key], series, point.params.phi_step)
    files = store.digests(path, store.run_files(path, point.run_id, cells[point.key], VARIABLES))
    store.write_json_atomic(store.status_path(path, point.run_id),
                            {"run_id": point.run_id, "status": "done", "steps": 7, "files": files})
    return files


def damaged_store(tmp_path):
    path = tmp_path / "s.zarr"
    spec = parse_spec(SPEC.replace("seeds = 2", "seeds = 3"))
    cells = store.prepare_store(path, spec, VARIABLES)
    files = {p.run_id: write_done_with_files(path, cells, p, synthetic_series(p.params)) for p in spec.points()}
    return path, spec, files


@pytest.mark.parametrize("damage", ["delete", "truncate"])
def test_a_deleted_or_truncated_chunk_makes_its_run_damaged_never_silently_averaged(tmp_path, damage):
    path, spec, files = damaged_store(tmp_path)
    victim = spec.points()[1]  # delta 0.5, seed 1
    chunk = next(name for name in files[victim.run_id] if name.startswith("n_L/"))
    if damage == "delete":
        (path / chunk).unlink()
    else:
        (path / chunk).write_bytes((path / chunk).read_bytes()[:10])
    ds = store.open_results(path)
    cell = dict(delta=victim.delta, x_s=victim.x_s, seed=victim.seed)
    assert str(ds.status.sel(**cell).values) == "damaged"
    assert (ds.status == "done").sum() == 5
    assert np.isnan(ds.n_L.sel(**cell).values).all() and np.isnan(ds.pressure.sel(**cell).values).all()
    # the seed mean is over the two intact seeds, and the count says so
    mean = ds.n_L.sel(delta=0.5, x_s=0.1).mean("seed").compute()
    intact = [synthetic_series(p.params).n_L for p in spec.points()[:3] if p.run_id != victim.run_id]
    np.testing.assert_allclose(mean.sel(phi=intact[0].phi).values, (intact[0].values + intact[1].values) / 2)
    problems = store.damaged_runs(path)
    assert list(problems) == [victim.run_id]
    what = "missing" if damage == "delete" else "10 bytes"
    assert problems[victim.run_id][0].startswith(f"run {victim.run_id}: variable n_L: file {path / chunk}: {what}")


def test_a_same_size_corruption_is_named_on_read_and_found_without_verify(tmp_path):
    path, spec, files = damaged_store(tmp_path)
    victim = spec.points()[4]  # delta 0.73, seed 1
    cell = dict(delta=victim.delta, x_s=victim.x_s, seed=victim.seed)
    chunk = next(name for name in files[victim.run_id] if name.startswith("pressure/"))
    opened = store.open_results(path)  # opened while the run is intact, read after the damage
    assert str(opened.status.sel(**cell).values) == "done"
    data = bytearray((path / chunk).read_bytes())
    data[-3] ^= 0xFF
    (path / chunk).write_bytes(bytes(data))
    opened.n_L.compute()  # the other variables read fine, but reading the altered chunk names run, variable and file
    named = rf"^run {victim.run_id}: variable pressure: file {path / chunk}: .*crc32"
    with pytest.raises(store.StoreReadError, match=named):
        opened.pressure.compute()
    # series chunks are checksummed on every open (a few kB per run): no verify needed to find it
    for verify in (False, True):
        checked = store.open_results(path, verify=verify)
        assert str(checked.status.sel(**cell).values) == "damaged"
        assert np.isfinite(checked.pressure.sel(delta=0.5).values).any() and checked.pressure.compute() is not None
        assert "checksum mismatch" in store.damaged_runs(path, verify=verify)[victim.run_id][0]


def test_importing_the_store_leaves_the_warning_filters_alone(tmp_path):
    """The store silences zarr's expected warnings about its side folders only inside its
    own calls: importing it does not change the user's filters, and opening a store with
    runs/ beside the hierarchy still warns nobody."""
    code = """
import json, warnings
import numpy, xarray, zarr  # third-party imports may add their own filters
import granjam.protocol  # the template's phi grid imports it (its engine loads scipy, which adds filters)
before = list(warnings.filters)
from sweeps import store
from sweeps.spec import parse_spec
added = [str(f) for f in warnings.filters if f not in before]
spec = parse_spec(open(SPEC_FILE).read())
store.prepare_store(STORE, spec, ["n_L"])
store.write_json_atomic(store.status_path(STORE, spec.points()[0].run_id), {"status": "failed"})
with warnings.catch_warnings(record=True) as caught:  # zarr warns about runs/ when it lists members
    warnings.simplefilter("always")
    store.prepare_store(STORE, spec, ["n_L"])  # consolidates again, with runs/ populated
    store.open_results(STORE).n_L.values
    store.read_store_info(STORE)
print(json.dumps({"added": added, "after": list(map(str, warnings.filters)) == list(map(str, before)),
                  "caught": [str(w.message) for w in caught if "Zarr" in str(w.message)]}))
"""
    spec_file = tmp_path / "s.toml"
    spec_file.write_text(SPEC)
    code = code.replace("SPEC_FILE", repr(str(spec_file))).replace("STORE", repr(str(tmp_path / "s.zarr")))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[3]),
                                                                          os.environ.get("PYTHONPATH", "")])})
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["added"] == [] and result["after"]
    assert result["caught"] == []
