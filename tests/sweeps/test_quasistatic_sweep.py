"""A quasi-static study through the sweep service: store, reductions, report, one protocol per store."""

import numpy as np
import pytest

import sweeps
from sweeps import reductions as R
from sweeps import store
from sweeps.report import write_report

pytestmark = pytest.mark.slow

SPEC = """\
[sweep]
name = "tiny-quasistatic"
checkpoint_interval_s = 60.0

[grid]
delta = [1.0]
x_s = [0.0]
seeds = 2

[run]
n = 200
phi_0 = 0.6
phi_max = 0.68
rate_compress = 5e-3
phi_step = 0.004
keep_every = 0.02
{protocol}
"""


@pytest.fixture(scope="module")
def qs_study(tmp_path_factory, dask_client):
    path = tmp_path_factory.mktemp("qs") / "qs.zarr"
    spec = sweeps.parse_spec(SPEC.format(protocol='protocol = "quasistatic"'), "qs.toml")
    assert sweeps.run_sweep(spec, store=path, client=dask_client, progress=False).ok
    return path, spec


def test_quasistatic_store_reductions_use_the_bisection(qs_study):
    path, _ = qs_study
    ds = sweeps.open_results(path)
    assert float(ds.kinetic_energy.max()) == 0.0  # every stored state is a minimum
    assert ds.attrs["protocol"].startswith("protocol = quasistatic: ") and "FIRE 2.0" in ds.attrs["protocol"]
    records = sweeps.run_records(path)
    assert all(r["status"] == "done" for r in records.values())
    # the records carry the minimiser's counts: 2 x 20 grid intervals + the start + the bisection points
    for r in records.values():
        assert r["minimizations"] == 2 * 20 + 1 + r["bisection_points"] and r["bisection_points"] > 0
        assert 0 < r["fire_steps"] < r["steps"]
        assert r["fire_steps"] / r["minimizations"] <= r["fire_steps_longest"] <= r["fire_steps"]
        assert r["params"]["phi_0"] - 1e-9 <= r["phi_longest_minimization"] <= r["params"]["phi_max"] + 1e-9
    fine = {(1.0, 0.0, s): store.load_fine_series(path, 1.0, 0.0, s) for s in (0, 1)}
    jam = R.jamming_lines(ds, fine=fine)
    assert bool(jam.found_L.all())
    assert float(jam.fine_resolution.max()) <= 1e-4
    grid = jam.phi_j_L.values.ravel()
    sub = jam.phi_j_L_fine.values.ravel()
    assert np.all(np.abs(sub - grid) < 0.008) and np.all((0.6 < sub) & (sub < 0.68))


def test_report_names_the_protocol(qs_study):
    path, _ = qs_study
    index = write_report(path, path.parent / "report")
    text = index.read_text()
    assert text.count("quasi-static protocol (FIRE 2.0") >= 3  # spec, jamming table, Q~l table
    assert "quasi-static protocol" in (path.parent / "report" / "jamming.md").read_text()


def test_one_protocol_per_store(qs_study):
    path, _ = qs_study
    dynamic = sweeps.parse_spec(SPEC.format(protocol=""), "dyn.toml")
    with pytest.raises(store.StoreError, match="protocol: store 'quasistatic' vs spec 'dynamic'"):
        store.check_compatible(store.read_store_info(path), dynamic)
    assert {p.run_id for p in dynamic.points()}.isdisjoint(
        p.run_id for p in sweeps.parse_spec(SPEC.format(protocol='protocol = "quasistatic"'), "qs.toml").points())


def test_a_shuffled_particle_order_is_its_own_store_and_records_order_seed(qs_study, tmp_path, dask_client):
    """[run] order_seed = 1 through the service: run records and store attributes name it, and the
    placement-order store of the same grid refuses it (issue 32: minimiser path dependence)."""
    path, _ = qs_study
    text = SPEC.format(protocol='protocol = "quasistatic"\norder_seed = 1').replace("seeds = 2", "seeds = 1")
    spec = sweeps.parse_spec(text, "shuffled.toml")
    with pytest.raises(store.StoreError, match="order_seed: store None vs spec 1"):
        store.check_compatible(store.read_store_info(path), spec)
    other = tmp_path / "shuffled.zarr"
    assert sweeps.run_sweep(spec, store=other, client=dask_client, progress=False).ok
    records = sweeps.run_records(other)
    assert [r["params"]["order_seed"] for r in records.values()] == [1]
    assert all("order_seed" not in r["params"] for r in sweeps.run_records(path).values())
    ds = sweeps.open_results(other)
    assert ds.attrs["order_seed"] == 1 and "order_seed = 1" in ds.attrs["protocol"]
    assert "order_seed" not in sweeps.open_results(path).attrs
    placed = sweeps.open_results(path).sel(seed=0).pressure.values
    assert not np.array_equal(ds.sel(seed=0).pressure.values, placed)
