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
