"""The self-describing store: CF-style attributes and per-run coordinates that plain xarray sees."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

import sweeps
from granjam.protocol import FINE_VARS, SERIES_VARS, Configuration
from sweeps import attributes, store
from sweeps.run import run_sweep
from sweeps.spec import parse_spec

ROOT = Path(__file__).resolve().parents[2]

TINY = """\
[sweep]
name = "described"
description = "a tiny study for the attribute tests"
checkpoint_interval_s = 60.0

[grid]
delta = {delta}
x_s = [0.4]
seeds = {seeds}

[run]
n = 100
rate_compress = 1e-2
rate_load = 1e-2
phi_step = 0.01
relax_max_time = 20.0
"""


def tiny(delta="[0.5, 0.73]", seeds="2", n=100):
    return parse_spec(TINY.format(delta=delta, seeds=seeds).replace("n = 100", f"n = {n}"), "described.toml")


@pytest.fixture(scope="module")
def real_store(tmp_path_factory, dask_client):
    """A store written by the sweep service: seed 0 runs done, seed 1 runs failed (sweep_faults)."""
    path = tmp_path_factory.mktemp("described") / "study.zarr"
    spec = tiny()
    report = run_sweep(spec, store=path, client=dask_client, runner="sweep_faults:run_protocol", progress=False)
    assert report.done == 2 and report.failed == 2
    return path, spec


def assert_described(ds: xr.Dataset) -> None:
    """Every data variable and coordinate has a non-empty long_name and units."""
    for name, var in ds.variables.items():
        assert var.attrs.get("long_name"), f"{name}: no long_name"
        assert var.attrs.get("units"), f"{name}: no units"
        assert var.attrs.get("description"), f"{name}: no description"


def assert_root_attrs(attrs: dict, spec) -> None:
    assert "described" in attrs["title"] and attrs["summary"] == spec.description
    assert attrs["source"].startswith("granjam ")
    assert "Petit" in attrs["references"] and "Sperl" in attrs["references"]
    for name, value in spec.run.items():
        assert attrs[name] == value, name  # readable attributes, not only the JSON blob
        text = attrs["protocol"]
        assert f"{name} = {value:g}" in text or (name == "n" and f"{value} spheres" in text), name
    assert attrs["protocol"].startswith("protocol = dynamic: 100 spheres")  # the sentence keeps the field's value
    assert attrs["dt_fraction"] == 0.02  # a resolved default, the same for every run here
    assert attrs["phi_0"].startswith("per run: depends on (delta, x_s)")  # default_phi_bounds differs between the runs
    assert attrs["kappa"] == 1.0 and attrs["rate_unload"] == pytest.approx(1e-3)


def plain_xarray(path, code: str) -> dict:
    """Run `code` (which fills a dict `out`) in a fresh interpreter with xarray only; return out."""
    script = (
        "import json, sys, xarray as xr\n"
        f"ds = xr.open_zarr({str(path)!r})\n"
        "out = {}\n" + code + "\n"
        "out['imported'] = sorted(m for m in sys.modules if m.split('.')[0] in ('sweeps', 'granjam'))\n"
        "print(json.dumps(out))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd="/")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out.pop("imported") == []
    return out


def test_every_variable_and_coordinate_of_a_real_store_has_long_name_and_units(real_store):
    path, spec = real_store
    ds = xr.open_zarr(str(path))
    assert set(SERIES_VARS) <= set(ds.data_vars)
    assert {"run_id", "status", "steps", "dt", "wall_s", "particle_steps"} <= set(ds.coords)
    assert_described(ds)
    assert ds.pressure.attrs["units"] == "kappa r_L^-1" and ds.overlap_max.attrs["units"] == "r_L"
    assert ds.n_S.attrs["long_name"] == "fraction of all particles that are small and in contact"
    for config in ("all", "LL", "SS", "LS", "SL"):
        assert all("eq. 3" in ds[f"q_{config}{ell}"].attrs["description"] for ell in (3, 4, 6, 8))
    assert_root_attrs(ds.attrs, spec)
    # a done run's own groups: kept configurations and the fine series
    run_id = store.find_run_id(path, 0.5, 0.4, 0)
    configs = zarr.open_group(str(store.run_dir(path, run_id) / "configurations"), mode="r", zarr_format=3)
    names = [name for name, _ in configs.arrays()]
    assert sorted(names) == sorted(attributes.CONFIGURATIONS)
    for name in names:
        assert configs[name].attrs["long_name"] and configs[name].attrs["units"], name
    assert_described(xr.open_zarr(str(store.run_dir(path, run_id) / "fine"), consolidated=False, zarr_format=3))
    # open_results keeps the coordinates' attributes
    assert_described(sweeps.open_results(path))


def test_the_reductions_written_into_the_store_are_described(real_store):
    from sweeps.reductions import jamming_lines, q_tilde_at_jamming, reductions_path, write_reductions
    from sweeps.report.data import load_fine

    path, _ = real_store
    ds = sweeps.open_results(path)
    jam = jamming_lines(ds, n=100)
    jam = jamming_lines(ds, n=100, fine=load_fine(path, jam))  # as the report does: the sub-grid values too
    q = q_tilde_at_jamming(ds, jam)
    assert "phi_j_L_fine_mean" in jam and "q_paper_LS_std" in q
    write_reductions(path, {"jamming": jam, "q_tilde": q})
    for name in ("jamming", "q_tilde"):
        assert_described(xr.open_zarr(str(reductions_path(path, name)), consolidated=False, zarr_format=3))
    assert attributes.reduction_attrs("phi_j_L_std")["long_name"] == (
        "sample standard deviation over seeds of jamming density of the large particles phi_J^L")
    assert attributes.reduction_attrs("q_SS6_count")["units"] == "1"
    assert attributes.reduction_attrs("no_such_mean") == {}


def test_plain_xarray_sees_run_id_and_status_as_stored_coordinates(real_store):
    path, spec = real_store
    out = plain_xarray(path, (
        "out['coords'] = sorted(ds.coords)\n"
        "for name in ('delta', 'x_s', 'seed'): out[name] = ds[name].values.tolist()\n"
        "for name in ('run_id', 'status', 'steps', 'particle_steps', 'wall_s'): out[name] = ds[name].values.tolist()\n"
        "out['status_attrs'] = ds.status.attrs\n"
    ))
    assert {"run_id", "status", "steps", "particle_steps", "wall_s", "dt"} <= set(out["coords"])
    assert out["status_attrs"]["long_name"] == "run status"
    for point in spec.points():
        cell = (out["delta"].index(point.delta), out["x_s"].index(point.x_s), out["seed"].index(point.seed))
        record = store.read_status(path, point.run_id)  # the source of truth
        get = lambda name, cell=cell: out[name][cell[0]][cell[1]][cell[2]]  # noqa: E731
        assert get("run_id") == point.run_id
        assert get("status") == record["status"] == ("done" if point.seed == 0 else "failed")
        if record["status"] == "done":
            assert get("steps") == record["steps"] > 0 and get("particle_steps") == record["particle_steps"]
            assert get("wall_s") == pytest.approx(record["wall_s"])
        else:
            assert np.isnan(get("steps"))
    reference = sweeps.open_results(path)
    plain = xr.open_zarr(str(path)).sortby("delta")
    assert plain.status.values.tolist() == reference.status.values.tolist()
    assert plain.run_id.values.tolist() == reference.run_id.values.tolist()


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("### Reading a store without granjam"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_example_reads_with_xarray_alone_and_labels_the_axes(real_store, tmp_path):
    path, _ = real_store
    code = _readme_example()
    assert 'xr.open_zarr("results/default.zarr")' in code
    assert "delta=0.3, x_s=0.4" in code  # a cell of the default store; the test store has delta = 0.5 instead
    code = code.replace("delta=0.3, x_s=0.4", "delta=0.5, x_s=0.4").replace('"results/default.zarr"', repr(str(path)))
    code = code.replace('"n_S.png"', repr(str(tmp_path / "n_S.png")))
    script = ("import matplotlib\nmatplotlib.use('Agg')\n" + code +
              "\nimport json, sys\nax = plt.gca()\n"
              "y = [float(v) for v in ax.lines[0].get_ydata()]\n"
              "print(json.dumps({'x': ax.get_xlabel(), 'y': ax.get_ylabel(), 'values': y,"
              " 'imported': sorted(m for m in sys.modules if m.split('.')[0] in ('sweeps', 'granjam'))}))\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["imported"] == []
    assert out["x"] == "packing fraction phi [1]"
    assert " ".join(out["y"].split()) == "fraction of all particles that are small and in contact [1]"
    # the curve is the done run's n_S (seed 1 failed and is masked out, not averaged in as NaN or zero)
    expected = sweeps.open_results(path).n_S.sel(delta=0.5, x_s=0.4, seed=0, branch="unload").values
    np.testing.assert_allclose([v for v in out["values"] if v == v], expected[np.isfinite(expected)])
    assert (tmp_path / "n_S.png").stat().st_size > 0


def test_attributes_and_run_coordinates_survive_resume_and_extend(tmp_path, dask_client):
    path = tmp_path / "study.zarr"
    first = tiny(delta="[0.73]", seeds="1")
    assert run_sweep(first, store=path, client=dask_client, progress=False).ok
    again = run_sweep(first, store=path, client=dask_client, progress=False)  # resume: nothing to compute
    assert again.computed == []
    bigger = tiny(delta="[0.73, 0.5]", seeds="2")
    assert run_sweep(bigger, store=path, client=dask_client, progress=False).ok
    ds = xr.open_zarr(str(path))
    assert ds.sizes["delta"] == 2 and ds.sizes["seed"] == 2
    assert_described(ds)
    assert_root_attrs(ds.attrs, bigger)
    assert len(ds.attrs["history"].splitlines()) == 3  # one line per sweep that prepared the store
    assert ds.attrs["granjam_sweep"]["run_params"] == bigger.run_defaults  # the machine-readable blob stays
    assert (ds.status == "done").all()
    for point in bigger.points():
        got = ds.sel(delta=point.delta, x_s=point.x_s, seed=point.seed)
        assert str(got.run_id.values) == point.run_id
        assert float(got.steps) == store.read_status(path, point.run_id)["steps"]


def test_the_coordinator_copy_follows_status_json_and_old_stores_gain_it(tmp_path):
    """Synthetic, no Dask: a store without per-run arrays (made before them) gains them on the next prepare."""
    spec = parse_spec("[grid]\ndelta = [0.5, 0.73]\nx_s = [0.1]\nseeds = 2\n[run]\nn = 100\nphi_step = 0.01\n")
    path = tmp_path / "s.zarr"
    cells = store.prepare_store(path, spec, ["n_L"], "0.0.1")
    for name in attributes.RUN_COORDINATES:
        shutil.rmtree(path / name)
    store.consolidate(path)
    assert "status" not in xr.open_zarr(str(path)).coords
    done, failed = spec.points()[0], spec.points()[3]
    store.write_json_atomic(store.status_path(path, done.run_id), {"run_id": done.run_id, "status": "done", "steps": 11,
                                                                  "dt": 0.01, "wall_s": 2.5, "particle_steps": 1100})
    store.write_json_atomic(store.status_path(path, failed.run_id), {"run_id": failed.run_id, "status": "failed"})
    store.prepare_store(path, spec, ["n_L"], "0.0.2")
    ds = xr.open_zarr(str(path))
    at = lambda p: ds.sel(delta=p.delta, x_s=p.x_s, seed=p.seed)  # noqa: E731
    assert str(at(done).status.values) == "done" and float(at(done).particle_steps) == 1100
    assert str(at(failed).status.values) == "failed" and np.isnan(float(at(failed).steps))
    assert (ds.status == "missing").sum() == 2
    assert ds.attrs["source"] == "granjam 0.0.2" and "granjam 0.0.1" in ds.attrs["history"]
    # the coordinator's per-run update copies status.json, whatever it says now
    store.write_json_atomic(store.status_path(path, failed.run_id),
                            {"run_id": failed.run_id, "status": "done", "steps": 5})
    store.write_run_coordinates(path, cells[failed.key], failed.run_id)
    store.status_path(path, done.run_id).unlink()
    store.write_run_coordinates(path, cells[done.key], done.run_id)
    ds = xr.open_zarr(str(path))
    assert str(at(failed).status.values) == "done" and float(at(failed).steps) == 5
    assert str(at(done).status.values) == "missing" and np.isnan(float(at(done).steps))
    assert str(at(done).run_id.values) == done.run_id


def test_the_tables_cover_everything_the_protocol_stores():
    assert set(SERIES_VARS) <= set(attributes.SERIES)
    assert set(FINE_VARS) <= set(attributes.FINE)
    arrays = {"pos", "radius", "species", "q6", "phi", "box"}
    assert arrays <= set(Configuration.__dataclass_fields__) and set(attributes.CONFIGURATIONS) == arrays
    for table in (attributes.COORDINATES, attributes.RUN_COORDINATES, attributes.SERIES, attributes.CONFIGURATIONS,
                  attributes.FINE, attributes.STRUCTURE):
        for name, attrs in table.items():
            assert set(attrs) == {"long_name", "units", "description"} and all(attrs.values()), name
    assert "eq. 2" in attributes.STRUCTURE["s_ll"]["description"]
    assert attributes.store_variable_attrs("no_such_series") == {}


def test_shared_parameters_resolve_defaults_and_mark_what_depends_on_the_grid():
    spec = tiny(delta="[0.3, 0.73]", seeds="2", n=2000)  # parsed only: delta = 0.3 needs more particles
    cells = [p.key for p in spec.points()]
    shared = attributes.shared_parameters(spec.run_defaults, cells)
    assert shared["n"] == 2000 and shared["rate_load"] == 1e-2 and shared["rate_unload"] == pytest.approx(1e-3)
    assert shared["phi_0"] == attributes.PER_RUN and shared["phi_max"] == attributes.PER_RUN
    assert shared["dt_fraction"] == 0.02 and not {"delta", "x_s", "seed"} & set(shared)
    one = attributes.shared_parameters(spec.run_defaults, [(0.73, 0.4, 0), (0.73, 0.4, 1)])
    assert one["phi_0"] == spec.points()[2].params.phi_0  # one (delta, x_s): the resolved default
    text = attributes.protocol_text(shared)
    assert "phi_step = 0.01" in text and "rate_load = 0.01" in text
    quasistatic = attributes.protocol_text({**shared, "protocol": "quasistatic"})
    assert quasistatic.startswith("protocol = quasistatic:") and "FIRE" in quasistatic
    assert "phi_resolution = 0.0001" in quasistatic
    assert "rate_load" not in quasistatic  # no loading rate in a quasi-static run
