"""Sweep spec validation: errors name the field and line; run ids are stable hashes."""

import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from granjam.params import RunParams
from sweeps import run as sweep_run
from sweeps import spec as spec_module
from sweeps.spec import SpecError, load_spec, parse_spec, run_id

GOOD = """\
[sweep]
name = "t"
store = "x.zarr"

[grid]
delta = [0.5, 0.73]
x_s = [0.1]
seeds = 2

[run]
n = 100
phi_step = 0.01
rate_load = 1e-2
"""


def error_of(text):
    with pytest.raises(SpecError) as info:
        parse_spec(text, "s.toml")
    return info.value


def test_good_spec_gives_the_grid_product():
    spec = parse_spec(GOOD, "s.toml")
    points = spec.points()
    assert len(spec) == len(points) == 4
    assert [p.key for p in points] == [(0.5, 0.1, 0), (0.5, 0.1, 1), (0.73, 0.1, 0), (0.73, 0.1, 1)]
    assert points[0].params == RunParams(n=100, phi_step=0.01, rate_load=1e-2, delta=0.5, x_s=0.1, seed=0)
    assert spec.phi_step == 0.01


def test_default_spec_brackets_the_jamming_transitions_of_two_size_ratios():
    from granjam.params import default_phi_bounds

    spec = load_spec()
    assert len(set(spec.delta)) >= 2 and len(spec) >= 4
    for p in spec.points():
        # the measured default bounds, no override: tests/test_phi_bounds.py runs the
        # protocol at these (delta, X_S) and checks that unloading starts jammed and ends unjammed
        assert (p.params.phi_0, p.params.phi_max) == default_phi_bounds(p.delta, p.x_s), p.key
        # and ends above the paper's jamming densities at delta = 0.73 (0.647 ... 0.655,
        # captions of Figs. 13-14), the lowest of any bidisperse mixture with delta < 1
        assert p.params.phi_max > 0.655, p.key


@pytest.mark.parametrize(
    "change, field, line",
    [
        (("rate_load = 1e-2", "rate_lod = 1e-2"), "run.rate_lod", 13),
        (("rate_load = 1e-2", "rate_load = -1.0"), "run.rate_load", 13),
        (("delta = [0.5, 0.73]", "delta = [0.5, 1.5]"), "grid.delta", 6),
        (("x_s = [0.1]", "x_s = [0.1, 0.1]"), "grid.x_s", 7),
        (("seeds = 2", "seeds = [0, -1]"), "grid.seeds", 8),
        (("seeds = 2", "seed = 2"), "grid.seed", 8),
        (('store = "x.zarr"', 'stor = "x.zarr"'), "sweep.stor", 3),
        (("n = 100", "n = 100.5"), "run.n", 11),
        (("n = 100", "n = 10"), "run.n", 11),
        (("phi_step = 0.01", "phi_step = 0.01\nphi_0 = 0.8"), "run.phi_0", 13),
        (("n = 100", "n = 100\ndelta = 0.5"), "run.delta", 12),
    ],
)
def test_errors_name_field_and_line(change, field, line):
    err = error_of(GOOD.replace(*change))
    assert err.field == field
    assert err.line == line
    assert str(err).startswith(f"s.toml:{line}: {field}:")


def test_unknown_table_and_syntax_errors():
    err = error_of(GOOD + "\n[extra]\nfoo = 1\n")
    assert err.field == "extra" and err.line == 15
    err = error_of(GOOD.replace("n = 100", "n = "))
    assert err.field == "toml" and "line 11" in str(err)


def test_run_id_is_a_stable_hash_of_the_resolved_parameters(monkeypatch):
    a = parse_spec(GOOD).points()
    b = parse_spec(GOOD.replace('store = "x.zarr"', 'store = "elsewhere.zarr"\ncheckpoint_interval_s = 5.0')).points()
    assert [p.run_id for p in a] == [p.run_id for p in b]  # service settings are not part of a run's identity
    assert len({p.run_id for p in a}) == len(a)
    c = parse_spec(GOOD.replace("rate_load = 1e-2", "rate_load = 2e-2")).points()
    assert not {p.run_id for p in a} & {p.run_id for p in c}
    # explicit default values resolve to the same run
    d = parse_spec(GOOD.replace("n = 100", "n = 100\nkappa = 1.0")).points()
    assert [p.run_id for p in a] == [p.run_id for p in d]
    assert re.fullmatch(r"[0-9a-f]{16}", a[0].run_id)
    # the store schema version is part of the identity: data of another schema is never reused
    before = run_id(a[0].params)
    monkeypatch.setattr(spec_module, "STORE_SCHEMA", spec_module.STORE_SCHEMA + 1)
    assert run_id(a[0].params) != before


def test_run_id_is_the_same_in_another_process():
    """No dependence on hash randomisation or dict order: a fresh interpreter (other
    PYTHONHASHSEED, parameters given in reverse order) computes the same id."""
    params = parse_spec(GOOD).points()[0].params
    code = ("import json, sys; from granjam.params import RunParams; from sweeps.spec import run_id; "
            "d = json.loads(sys.argv[1]); print(run_id(RunParams(**dict(reversed(list(d.items()))))))")
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run([sys.executable, "-c", code, json.dumps(params.to_dict())], env=env, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == run_id(params)


def _tree_digest(path: Path) -> str:
    h = hashlib.sha256()
    for file in sorted(path.rglob("*")):
        h.update(str(file.relative_to(path)).encode())
        if file.is_file():
            h.update(file.read_bytes())
    return h.hexdigest()


def test_invalid_spec_fails_before_any_worker_and_leaves_the_store_untouched(tmp_path, monkeypatch):
    store = tmp_path / "study.zarr"
    (store / "runs" / "abc").mkdir(parents=True)
    (store / "zarr.json").write_text('{"zarr_format": 3, "node_type": "group"}')
    (store / "runs" / "abc" / "status.json").write_text('{"status": "done"}')
    before = _tree_digest(store)

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started for an invalid spec")

    monkeypatch.setattr(sweep_run, "make_local_cluster", no_cluster)
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD.replace("rate_load = 1e-2", "rate_load = 1e-2\nrate_unlod = 1e-3"))
    assert sweep_run.main([str(bad), "--store", str(store), "--no-progress"]) == 2
    assert _tree_digest(store) == before


def test_grid_values_are_canonical_and_near_duplicates_are_refused():
    err = error_of(GOOD.replace("delta = [0.5, 0.73]", "delta = [0.73, 0.7300000000000001]"))
    assert err.field == "grid.delta" and err.line == 6
    assert "0.73 and 0.7300000000000001 are the same grid value (grid values are rounded to 10 decimals)" in str(err)
    spec = parse_spec(GOOD.replace("x_s = [0.1]", "x_s = [0.1000000000001]"))
    assert spec.x_s == (0.1,) and spec.points()[0].params.x_s == 0.1
    assert spec.notes == ("grid.x_s: 0.1000000000001 is taken as 0.1 (grid values are rounded to 10 decimals)",)
    assert [p.run_id for p in spec.points()] == [p.run_id for p in parse_spec(GOOD).points()]  # the same runs
    assert parse_spec(GOOD).notes == ()
    # rounding never makes an invalid value valid
    err = error_of(GOOD.replace("x_s = [0.1]", "x_s = [1.0000000000000002]"))
    assert err.field == "grid.x_s" and "must be in [0, 1]" in str(err)


# --------------------------------------------------------------------------- limits: refused before any allocation


def _peak_bytes(function) -> int:
    """Peak memory that `function()` allocates (tracemalloc, numpy arrays included)."""
    import tracemalloc

    tracemalloc.start()
    try:
        function()
    except SpecError:
        pass
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak


@pytest.mark.parametrize(
    "change, field, limit, line",
    [
        # 10^9 particles: RunParams' radii alone would be 7.45 GiB
        (("n = 100", "n = 1000000000"), "run.n", "1,000,000 particles (sweeps.spec.MAX_PARTICLES)", 11),
        # 10^8 seeds: the list of seeds, then 2 x 10^8 runs
        (("seeds = 2", "seeds = 100000000"), "grid.seeds", "10,000 seeds (sweeps.spec.MAX_SEEDS)", 8),
        (("seeds = 2", "seeds = 5000\n"), "grid", "100,000 runs (sweeps.spec.MAX_RUNS)", 5),
        # phi_step 1e-12: a store phi axis of 10^11 points
        (("phi_step = 0.01", "phi_step = 1e-12"), "run.phi_step", "1,000,000 samples (sweeps.spec.MAX_SAMPLES)", 12),
        # 400 x 3000 slow runs: thousands of core-hours
        (("n = 100", "n = 3000\nrate_unload = 1e-8"), "core_hours", "2,000 core-hours (sweeps.spec.MAX_CORE_HOURS)",
         None),
    ],
)
def test_a_spec_above_a_limit_is_refused_naming_the_field_and_the_limit(change, field, limit, line):
    text = GOOD.replace(*change)
    if field == "grid":
        text = text.replace("delta = [0.5, 0.73]", f"delta = {[round(0.3 + 0.01 * i, 2) for i in range(21)]}")
    if field == "core_hours":
        text = text.replace("seeds = 2", "seeds = 200")
    err = error_of(text)
    assert err.field == field and err.line == line
    assert f"above the limit of {limit}" in str(err) and "[sweep] limits" in str(err) and "--force" in str(err)
    assert "\n" not in str(err)
    assert _peak_bytes(lambda: parse_spec(text, "s.toml")) < 64 * 2**20  # refused before anything big exists


def test_sweep_limits_raise_or_lower_a_limit_and_enforce_limits_false_lifts_them():
    big = GOOD.replace("seeds = 2", "seeds = 20000")
    assert error_of(big).field == "grid.seeds"
    raised = big.replace('store = "x.zarr"', 'store = "x.zarr"\nlimits = {seeds = 20000, runs = 40000}')
    assert len(parse_spec(raised)) == 40000
    assert len(parse_spec(big, enforce_limits=False)) == 40000
    lowered = GOOD.replace('store = "x.zarr"', 'store = "x.zarr"\nlimits = {particles = 50}')
    err = error_of(lowered)
    assert err.field == "run.n" and "above the limit of 50 particles ([sweep] limits)" in str(err)
    assert parse_spec(lowered, enforce_limits=False).limits.particles == 50
    for value, message in [("3", "must be a table"), ("{seeds = 0}", "seeds: must be an integer >= 1"),
                           ("{core_hours = nan}", "core_hours: must be a number of core-hours > 0"),
                           ("{cores = 1}", "unknown key 'cores'")]:
        err = error_of(GOOD.replace('store = "x.zarr"', f'store = "x.zarr"\nlimits = {value}'))
        assert err.field == "sweep.limits" and err.line == 4 and message in str(err), value


def test_the_refinement_points_count_against_the_runs_and_core_hours_limits():
    text = GOOD.replace("x_s = [0.1]", "x_s = [0.1, 0.3]").replace("seeds = 2", "seeds = 2\nx_s_refine = {levels = 2}")
    spec = parse_spec(text)  # 8 grid runs + up to 2 x 2 x 2 x 2 = 16 refinement runs
    assert len(spec) == 8
    err = error_of(text.replace('store = "x.zarr"', 'store = "x.zarr"\nlimits = {runs = 23}'))
    assert err.field == "grid" and "8 runs + up to 16 refinement runs, above the limit of 23 runs" in str(err)
    grid_only = parse_spec(text.replace("seeds = 2\nx_s_refine = {levels = 2}", "seeds = 2"))
    from granjam.cost import estimate_run

    grid_h = sum(estimate_run(p.params).core_s for p in grid_only.points()) / 3600
    costliest = {d: max(estimate_run(p.params).core_s for p in grid_only.points() if p.delta == d) for d in (0.5, 0.73)}
    total_h = grid_h + sum(2 * 2 * 2 * c for c in costliest.values()) / 3600  # sweeps/estimate.py's rule
    between = (grid_h + total_h) / 2
    err = error_of(text.replace('store = "x.zarr"', f'store = "x.zarr"\nlimits = {{core_hours = {between!r}}}'))
    assert err.field == "core_hours" and "the most the refinement may add" in str(err)
    above = f'store = "x.zarr"\nlimits = {{core_hours = {total_h * 1.001!r}}}'
    assert parse_spec(text.replace('store = "x.zarr"', above))


def test_run_order_seed_parses_and_gives_other_run_ids():
    """[run] order_seed = k: the same grid with the particle arrays permuted, other runs; 0 (given or not)
    keeps the run ids and the shared parameters a store records as they were before the field existed."""
    before = ["87771854c493877b", "4bb33360bc7d442b", "fc7e853443ee5f19", "e8aa875f67b4a429"]  # base snapshot
    plain, zero, three = (parse_spec(GOOD + extra) for extra in ("", "order_seed = 0\n", "order_seed = 3\n"))
    assert [p.run_id for p in plain.points()] == before == [p.run_id for p in zero.points()]
    shuffled = [p.run_id for p in three.points()]
    assert len(set(shuffled)) == 4 and not set(shuffled) & set(before)
    assert all(p.params.order_seed == 3 for p in three.points())
    assert "order_seed" not in plain.run_defaults and plain.run_defaults == zero.run_defaults
    assert three.run_defaults["order_seed"] == 3
    error = error_of(GOOD + "order_seed = -2\n")
    assert error.field == "run.order_seed" and ">= 0" in str(error)
    assert error_of(GOOD + "order_seed = 1.5\n").field == "run.order_seed"


def test_integers_beyond_int64_are_refused_not_overflowed():
    for change, field in [(("n = 100", "n = " + "9" * 40), "run.n"),
                          (("phi_step = 0.01", "phi_step = " + "1" * 400), "run.phi_step"),
                          (("seeds = 2", "seeds = [" + str(2**63) + "]"), "grid.seeds"),
                          (("x_s = [0.1]", "x_s = [" + "7" * 400 + "]"), "grid.x_s")]:
        err = error_of(GOOD.replace(*change))
        assert err.field == field and len(str(err)) < 300, str(err)
    assert error_of(GOOD.replace("n = 100", "n = " + "9" * 5000)).field == "toml"  # beyond Python's int parsing


def test_a_spec_file_that_is_not_utf8_is_a_spec_error_naming_the_byte(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(GOOD.replace('name = "t"', 'name = "t\xe9"').encode("latin-1"))
    with pytest.raises(SpecError) as info:
        load_spec(path)
    err = info.value
    assert err.field == "spec" and err.line == 2
    assert str(err).startswith(f"{path}:2: spec: not UTF-8 text: byte 0xe9 at offset ") and "\n" not in str(err)
    path.write_bytes(GOOD.replace('name = "t"', 'name = "t\xe9"').encode("utf-8"))
    assert load_spec(path).name == "t\xe9"
