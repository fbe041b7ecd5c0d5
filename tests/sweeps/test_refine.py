"""Adaptive X_S refinement (sweeps/refine.py) on synthetic jamming tables, and the cap."""

import numpy as np
import pytest
import xarray as xr

from sweeps.refine import feature_intervals, refine_x_s, with_added
from sweeps.spec import SpecError, parse_spec

GRID = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4]


def table(x_s, gaps, done=None):
    """A jamming table over (delta, x_s) from synthetic gaps phi_J^S - phi_J^L per delta:
    two transitions where the gap exceeds the reductions' threshold 0.008."""
    deltas = sorted(gaps)
    gap = np.array([[gaps[d](x) for x in x_s] for d in deltas])
    n_done = np.ones_like(gap) if done is None else np.array([[float(done(d, x)) for x in x_s] for d in deltas])
    return xr.Dataset(
        {"n_done": (("delta", "x_s"), n_done), "two_transitions_cell": (("delta", "x_s"), gap > 0.008),
         "gap_mean": (("delta", "x_s"), gap)},
        coords={"delta": deltas, "x_s": list(x_s)},
    )


def closing_gap(x_end, x_star):
    """Two transitions exactly for x_end < X_S < x_star: a gap above the threshold there, 0 elsewhere."""
    return lambda x: 0.01 + 0.04 * (x_star - x) / x_star if x_end < x < x_star else 0.0


def run_to_convergence(gaps, grid, levels):
    """Refine, 'measure' the new points with the same synthetic gaps, repeat until nothing is added."""
    x_s = list(grid)
    planned: dict = {}
    rounds = []
    while True:
        cells = sorted(set(x_s) | {x for xs in planned.values() for x in xs})
        done = lambda d, x: x in grid or x in planned.get(d, [])  # noqa: E731
        new = refine_x_s(table(cells, gaps, done), grid, levels, planned)
        if not new:
            return planned, rounds
        rounds.append(new)
        for p in new:
            planned.setdefault(p["delta"], []).append(p["x_s"])
        assert len(rounds) <= levels, "refinement did not stop after `levels` rounds"


def test_feature_intervals_are_the_ends_of_the_two_transition_run():
    x = np.array(GRID)
    two = np.array([False, False, True, True, True, False, False, False])
    assert feature_intervals(x, np.ones(8, bool), two) == {"x_star": (0.25, 0.3), "x_s_end": (0.1, 0.15)}
    # a run that starts at the lowest X_S has no end point below the grid
    assert feature_intervals(x, np.ones(8, bool), np.arange(8) < 3) == {"x_star": (0.15, 0.2)}
    # not-done cells are skipped: the next done cell above the run is 0.4
    done = np.array([True] * 5 + [False, False, True])
    assert feature_intervals(x, done, two)["x_star"] == (0.25, 0.4)
    assert feature_intervals(x, np.ones(8, bool), np.zeros(8, bool)) == {}


def test_points_are_added_exactly_where_the_synthetic_gap_closes_and_the_line_ends():
    # delta 0.15: the second line from X_S = 0.12 to 0.33; delta 0.73: never two transitions
    gaps = {0.15: closing_gap(0.12, 0.33), 0.73: lambda x: 0.0}
    first = refine_x_s(table(GRID, gaps), GRID, levels=2)
    assert sorted((p["feature"], p["x_s"], p["level"]) for p in first) == [("x_s_end", 0.125, 1), ("x_star", 0.325, 1)]
    assert {p["delta"] for p in first} == {0.15}
    planned, rounds = run_to_convergence(gaps, GRID, levels=2)
    assert len(rounds) == 2
    added = sorted(planned[0.15])
    assert added == [0.1125, 0.125, 0.325, 0.3375]
    # the end points are bracketed to the grid spacing / 2^levels = 0.0125, i.e. +-0.00625 < 0.01
    cells = sorted(GRID + added)
    two = [x for x in cells if gaps[0.15](x) > 0.008]
    assert max(two) < 0.33 <= min(x for x in cells if x > max(two))
    assert min(two) > 0.12 >= max(x for x in cells if x < min(two))
    assert min(x for x in cells if x > max(two)) - max(two) <= 0.0125 + 1e-12
    assert min(two) - max(x for x in cells if x < min(two)) <= 0.0125 + 1e-12


def test_refinement_is_idempotent_on_rerun():
    gaps = {0.2: closing_gap(0.07, 0.27)}
    planned, _ = run_to_convergence(gaps, GRID, levels=3)
    cells = sorted(set(GRID) | set(planned[0.2]))
    again = refine_x_s(table(cells, gaps), GRID, levels=3, planned=planned)
    assert again == []
    # with the refined points not yet done, the same midpoints are never proposed twice
    done = lambda d, x: x in GRID  # noqa: E731
    assert refine_x_s(table(cells, gaps, done), GRID, levels=3, planned=planned) == []


def test_a_second_line_from_the_lowest_grid_x_s_is_refined_only_where_it_closes():
    # X*_S between 0.25 (two) and 0.3 (one): the bisection moves towards the closing
    gaps = {0.3: closing_gap(0.0, 0.26)}
    planned, rounds = run_to_convergence(gaps, GRID, levels=2)
    assert planned[0.3] == [0.275, 0.2625]
    assert all(p["feature"] == "x_star" for r in rounds for p in r)


SPEC = """\
[sweep]
name = "r"
store = "r.zarr"

[grid]
delta = [0.5, 0.73]
x_s = [0.1, 0.2, 0.3, 0.4]
seeds = 2
x_s_refine = {levels = 2, max_runs = MAX}

[run]
n = 500
phi_step = 0.002
"""


def test_spec_refinement_within_the_cap_is_accepted():
    spec = parse_spec(SPEC.replace("MAX", "32"), "r.toml")  # 16 grid runs + 2 x 2 x 2 deltas x 2 seeds = 32
    assert spec.x_s_refine.levels == 2 and len(spec) == 16
    refined = with_added(spec, [{"delta": 0.5, "x_s": 0.25, "overrides": {"phi_0": 0.61}}])
    points = refined.points()
    assert len(points) == len(refined) == 18
    assert refined.x_s == (0.1, 0.2, 0.3, 0.4, 0.25)
    assert [(p.delta, p.x_s, p.params.phi_0) for p in points[-2:]] == [(0.5, 0.25, 0.61), (0.5, 0.25, 0.61)]
    assert not any(p.delta == 0.73 and p.x_s == 0.25 for p in points)


def test_spec_whose_refinement_would_exceed_the_cap_is_refused():
    with pytest.raises(SpecError) as info:
        parse_spec(SPEC.replace("MAX", "31"), "r.toml")
    err = info.value
    assert err.field == "grid.x_s_refine" and err.line == 9
    assert "up to 16 runs" in str(err) and "32 > max_runs = 31" in str(err)


@pytest.mark.parametrize("value, words", [("{levels = 0}", "levels"), ("{level = 2}", "unknown key 'level'"),
                                          ("2", "must be a table"), ("{levels = 2, max_runs = -1}", "max_runs")])
def test_bad_refinement_settings_name_the_field(value, words):
    with pytest.raises(SpecError) as info:
        parse_spec(SPEC.replace("{levels = 2, max_runs = MAX}", value), "r.toml")
    assert info.value.field == "grid.x_s_refine" and words in str(info.value)


SERVICE_SPEC = """\
[sweep]
name = "refine"

[grid]
delta = [0.5]
x_s = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4]
seeds = 1
x_s_refine = {levels = 2}

[run]
n = 400
phi_0 = 0.6
phi_max = 0.8
phi_step = 0.002
"""


@pytest.mark.slow
def test_refined_sweep_through_the_service_finds_both_ends_and_resumes(tmp_path, dask_client):
    """The shell on a synthetic runner (second line exactly on 0.12 < X_S < 0.33): the
    added points are computed, recorded in the store, found again on rerun (nothing
    recomputed), and the reductions' X*_S and X_S° come out within +-0.01."""
    import json

    import sweeps
    from sweeps.reductions import jamming_lines
    from sweeps.refine import read_refinement, run_refined
    from sweeps.run import run_sweep

    spec = parse_spec(SERVICE_SPEC, "refine.toml")
    path = tmp_path / "refine.zarr"
    kwargs = dict(client=dask_client, runner="synthetic_jamming:run_protocol", progress=False)
    refined, report = run_refined(spec, run_sweep, store=path, **kwargs)
    assert report.ok and report.total == 12
    record = read_refinement(path)
    assert record["complete"] and record["levels"] == 2
    assert sorted((p["x_s"], p["feature"], p["level"]) for p in record["added"]) == [
        (0.1125, "x_s_end", 2), (0.125, "x_s_end", 1), (0.325, "x_star", 1), (0.3375, "x_star", 2)]
    jam = jamming_lines(sweeps.open_results(path))
    assert abs(float(jam.x_star.sel(delta=0.5)) - 0.33) <= 0.01
    assert abs(float(jam.x_s_end.sel(delta=0.5)) - 0.12) <= 0.01
    before = json.loads((path / "refinement.json").read_text())
    again_spec, again = run_refined(spec, run_sweep, store=path, **kwargs)
    assert again.ok and again.computed == [] and len(again_spec) == 12
    assert json.loads((path / "refinement.json").read_text())["added"] == before["added"]
    from sweeps.report import write_report

    text = write_report(path, out_dir=tmp_path / "report").read_text()
    assert "## X_S refinement" in text and "4 X_S point(s) added; complete" in text
    assert "refined (x_star, level 1)" in text and "refined (x_s_end, level 2)" in text
    assert "All 12 checked done runs bracket their transitions." in text
