"""The cost model (granjam/cost.py) and `python -m sweeps.run SPEC --dry-run`."""

import json
from pathlib import Path

import pytest

from granjam import calibration, cost
from granjam.cost import (
    CostModelError,
    compress_steps,
    dynamic_phase_steps,
    estimate_run,
    grid_intervals,
    makespan_s,
    measured_points,
    run_order,
)
from granjam.params import RunParams
from granjam.protocol import run_protocol
from sweeps.run import main
from sweeps.spec import parse_spec, run_id

TINY_SPEC = """\
[sweep]
name = "tiny-cost"
store = "tiny-cost.zarr"

[grid]
delta = [0.3, 0.73]
x_s = [0.3]
seeds = 1

[run]
n = 500
rate_compress = 1e-2
rate_load = 1e-3
rate_unload = 1e-4
phi_step = 0.002
"""

#: the tolerance the rows of cost.QS_FIRE_STEPS were measured at
AT_TABLE = cost.QS_REFERENCE_FORCE_TOL


def test_phase_steps_are_the_protocols_own():
    """The model's step counts are those the protocol takes (relaxation aside: it stops on its own)."""
    params = RunParams(n=200, delta=0.73, x_s=0.4, phi_0=0.6, phi_max=0.68, rate_compress=1e-2, rate_load=1e-2,
                       rate_unload=1e-3, phi_step=0.004, relax_max_time=20.0)
    steps = dynamic_phase_steps(params)
    result = run_protocol(params)
    stats = result.stats
    intervals = stats["unload_intervals"]
    assert steps["load"] == intervals * stats["steps_per_sample_load"]
    assert steps["unload"] == intervals * stats["steps_per_sample_unload"]
    relax_steps = round(stats["relax_time"] / params.dt)
    assert stats["steps"] == steps["compress"] + relax_steps + steps["load"] + steps["unload"]


def test_makespan_puts_the_longest_runs_first():
    assert makespan_s([4.0, 3.0, 3.0, 2.0], 2) == 6.0
    assert makespan_s([10.0, 1.0], 4) == 10.0
    assert makespan_s([], 2) == 0.0
    with pytest.raises(ValueError, match="workers"):
        makespan_s([1.0], 0)


def test_makespan_queues_the_runs_behind_the_busy_workers():
    # one worker busy for 5 s more: the queued run goes to the idle one, the next waits for the sooner free
    assert makespan_s([2.0], 2, busy=[5.0]) == 5.0
    assert makespan_s([2.0, 2.0], 2, busy=[5.0]) == 5.0
    assert makespan_s([4.0, 4.0], 2, busy=[5.0]) == 8.0  # both on the idle worker (free at 4, before 5)
    assert makespan_s([], 2, busy=[3.0, 1.0]) == 3.0
    with pytest.raises(ValueError, match="busy"):
        makespan_s([1.0], 1, busy=[1.0, 1.0])


def test_run_order_sorts_by_estimate_and_counts_an_unknown_cost_as_the_largest():
    costs = [2.0, None, 1.0, 3.0, 1.0]
    assert run_order(costs, "longest") == [1, 3, 0, 2, 4]  # ties keep the given order
    assert run_order(costs, "cheapest") == [2, 4, 0, 3, 1]
    assert run_order(costs, "grid") == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="order"):
        run_order(costs, "random")


def test_makespan_follows_the_submission_order():
    # two workers: longest first packs 3 | 2+1 (wall 3); cheapest first runs 1 | 2, then 3 after the 1 (wall 4)
    assert makespan_s([1.0, 2.0, 3.0], 2, "longest") == 3.0
    assert makespan_s([1.0, 2.0, 3.0], 2, "cheapest") == 4.0
    assert makespan_s([3.0, 1.0, 2.0], 2, "grid") == 3.0
    assert makespan_s([1.0, 1.0, 3.0], 2, "grid") == 4.0


def test_a_protocol_without_a_phase_model_is_named():
    class Overdamped:
        protocol = "overdamped"

    known = r"\(known: dynamic, quasistatic, quasistatic_unload\)"
    with pytest.raises(CostModelError, match="protocol: no cost model for 'overdamped' " + known):
        estimate_run(Overdamped())


@pytest.mark.parametrize("protocol", ["quasistatic", "quasistatic_unload"])
def test_quasistatic_minimisation_count_is_the_protocols_own(protocol):
    """The model's minimisations and step counts (but FIRE's) are those the protocol takes."""
    params = RunParams(n=200, delta=1.0, x_s=0.0, seed=1, protocol=protocol, phi_0=0.60, phi_max=0.68,
                       rate_compress=1e-2, rate_load=1e-3, phi_step=0.004)
    stats = run_protocol(params).stats
    assert stats["minimizations"] == cost.minimisations(params, stats["bisection_points"])
    dynamic = {k: v for k, v in cost.PHASE_MODELS["dynamic"](params).items() if k == "load"}
    load = dynamic["load"] if protocol == "quasistatic_unload" else 0
    assert stats["steps"] == compress_steps(params) + load + stats["fire_steps"]


def test_quasistatic_table_is_the_package_data_and_refuses_far_parameters():
    measured = calibration.values("qs_cost_table")  # what its script derives: tests/test_calibration.py
    assert [list(row) for row in cost.QS_FIRE_STEPS] == measured["table"]
    assert cost.QS_N_EXPONENT == measured["n_exponent"]
    for protocol, loading in (("quasistatic", 1), ("quasistatic_unload", 0)):
        row = next(r for r in cost.QS_FIRE_STEPS if r[0] == protocol and _only_n(r))
        at_row = RunParams(n=row[3], delta=row[1], x_s=row[2], protocol=protocol, fire_force_tol=AT_TABLE)
        est = estimate_run(at_row)
        _, intervals = grid_intervals(at_row)
        # minimisations at phi_0 and phi_max (qsu) or on every loading grid point (qs), unloading, bisections
        count = 1 + (intervals if loading else 1) + intervals + row[5]
        assert est.steps["minimise"] == round(count * row[4])
        assert ("load" in est.steps) == (not loading)
        # priced at the measured CPU cost of a quasi-static particle-step, analysis per sample apart
        assert est.samples == 2 * (intervals + 1) + row[5]
        assert est.core_s == pytest.approx(est.particle_steps * cost.seconds_per_particle_step(row[1], protocol)
                                           + est.samples * row[3] * cost.QS_SAMPLE_S)
    assert all(abs(r[1] - 0.6) > cost.QS_REACH_DELTA for r in cost.QS_FIRE_STEPS)
    with pytest.raises(CostModelError, match="no quasistatic calibration near delta = 0.6"):
        estimate_run(RunParams(n=2000, delta=0.6, x_s=0.3, protocol="quasistatic"))


def test_the_cpu_cost_constants_are_the_calibration_files():
    """granjam.cost's CPU-time constants are the package data file granjam/data/cpu_cost.json, which
    studies/calibration/cpu_cost_calibration.py derives from its measurements (tests/test_calibration.py):
    per particle-step by delta (dynamic and quasi-static), per particle and sample, and the compilation."""
    values = calibration.values("cpu_cost")
    assert [list(row) for row in cost.CALIBRATION] == values["calibration"]
    assert [list(row) for row in cost.QS_CALIBRATION] == values["qs_calibration"]
    assert cost.SAMPLE_S == values["sample_s"] and cost.QS_SAMPLE_S == values["qs_sample_s"]
    assert cost.COMPILE_S == values["compile_s"]
    measured = json.loads((Path(__file__).parents[1] / calibration.load("cpu_cost")["record"]["file"]).read_text())
    assert set(measured["commands"]) == {"runs", "compile"}
    assert all(c.split()[1].endswith("cpu_cost_calibration.py") for c in measured["commands"].values())
    # every delta of the dynamic table was measured at two X_S (one at delta 1), the quasi-static ones at N = 1000
    runs = measured["runs"]
    assert sorted({r["delta"] for r in runs["dynamic"]}) == [row[0] for row in cost.CALIBRATION]
    assert {r["n"] for r in runs["quasistatic"]} == {1000}
    assert cost.compile_s({"dynamic"}) == cost.COMPILE_S["dynamic"]
    both = cost.COMPILE_S["dynamic"] + cost.COMPILE_S["quasistatic"]
    assert cost.compile_s({"dynamic", "quasistatic_unload"}) == both
    assert cost.compile_s(set()) == 0.0


def _only_n(row) -> bool:
    """Whether row is the table's only row at its (protocol, delta, x_s)."""
    return sum(r[:3] == row[:3] for r in cost.QS_FIRE_STEPS) == 1


def test_quasistatic_fire_steps_scale_with_n_as_the_measured_exponent(monkeypatch):
    """FIRE steps per minimisation go as N ** QS_N_EXPONENT from a point's only row; at a
    point measured at two N, as the power law through both between them (each measured N
    gives back its own row) and from the nearest row beyond them."""
    row = next(r for r in cost.QS_FIRE_STEPS if r[0] == "quasistatic_unload" and _only_n(r))
    base = RunParams(n=row[3], delta=row[1], x_s=row[2], protocol=row[0], fire_force_tol=AT_TABLE)
    double = RunParams(n=2 * row[3], delta=row[1], x_s=row[2], protocol=row[0], fire_force_tol=AT_TABLE)
    count = cost.minimisations(base, row[5])
    assert cost.minimisations(double, row[5]) == count  # the grid does not depend on N
    assert estimate_run(double).steps["minimise"] == round(count * row[4] * 2 ** cost.QS_N_EXPONENT)
    # a synthetic table: one point measured at N = 1000 and N = 4000, a local exponent of 1
    table = (("quasistatic_unload", 0.3, 0.2, 1000, 1000, 10, 1e-7, 1),
             ("quasistatic_unload", 0.3, 0.2, 4000, 4000, 20, 3e-7, 3))
    monkeypatch.setattr(cost, "QS_FIRE_STEPS", table)
    monkeypatch.setattr(cost, "QS_N_EXPONENT", 0.5)
    expected = {  # n: (FIRE steps per minimisation, bisection points)
        1000: (1000, 10), 4000: (4000, 20),
        2000: (2000, 15),  # halfway in log N
        500: (1000 * 0.5 ** 0.5, 10), 8000: (4000 * 2 ** 0.5, 20),  # QS_N_EXPONENT beyond
    }
    for n, (per_minimisation, bisections) in expected.items():
        params = RunParams(n=n, delta=0.3, x_s=0.2, protocol="quasistatic_unload", fire_force_tol=AT_TABLE)
        assert cost._quasistatic_row(params) == pytest.approx((per_minimisation, bisections))
        est = estimate_run(params)
        assert est.steps["minimise"] == round(cost.minimisations(params, bisections) * per_minimisation)


def test_fire_steps_scale_with_the_tolerance_as_the_measured_ratio(monkeypatch):
    """1 at the table's tolerance; a measured (tolerance, N) gives its row's ratio, linear in
    log N between two measured N and the nearest beyond; a power law in the tolerance between
    the table's and a measured one; outside them the model refuses, naming the field. The
    estimate's FIRE steps carry the ratio."""
    monkeypatch.setattr(cost, "QS_FORCE_TOL_RATIOS", ((1e-4, 1000, 0.4, 8), (1e-4, 4000, 0.6, 8)))

    def params(tol, n):
        return RunParams(n=n, delta=0.3, x_s=0.2, protocol="quasistatic_unload", fire_force_tol=tol)

    assert cost.fire_step_ratio(params(AT_TABLE, 1000)) == 1.0
    expected = {1000: 0.4, 4000: 0.6, 2000: 0.4 ** 0.5 * 0.6 ** 0.5, 500: 0.4, 8000: 0.6}
    for n, ratio in expected.items():
        assert cost.fire_step_ratio(params(1e-4, n)) == pytest.approx(ratio)
    assert cost.fire_step_ratio(params(1e-5, 1000)) == pytest.approx(0.4 ** 0.5)  # halfway in log tolerance
    for tol in (1e-7, 1e-3):
        with pytest.raises(CostModelError, match="^fire_force_tol: no FIRE-step calibration at"):
            estimate_run(params(tol, 1000))
    loose, tight = estimate_run(params(1e-4, 4000)), estimate_run(params(AT_TABLE, 4000))
    assert loose.steps["minimise"] == pytest.approx(0.6 * tight.steps["minimise"], abs=1)
    assert loose.steps["compress"] == tight.steps["compress"] and loose.steps["load"] == tight.steps["load"]


def test_dry_run_writes_nothing_and_prints_the_estimate_it_would_run_by(tmp_path, monkeypatch, capsys):
    """The dry run's lines and its core-seconds, which are the model's own (`estimate_run`);
    how close they come to a machine's CPU time is benchmarks/test_cost.py's figure."""
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(TINY_SPEC)
    monkeypatch.chdir(tmp_path)
    assert main([str(spec_file), "--dry-run", "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.toml"]  # no store, no lock, no report
    assert "estimate: 2 run(s) to compute (0 already done)" in out and "on 2 worker(s) (longest first)" in out
    spec = parse_spec(TINY_SPEC, "tiny.toml")
    core_h = sum(estimate_run(point.params).core_s for point in spec.points()) / 3600
    assert f"{core_h:.2f} core-hours" in out
    assert main([str(spec_file), "--dry-run", "--workers", "1", "--order", "cheapest"]) == 0
    assert "on 1 worker(s) (cheapest first)" in capsys.readouterr().out


def test_dry_run_names_the_runs_its_core_hours_leave_out(tmp_path, monkeypatch, capsys):
    """A spec whose quasi-static runs lie outside the calibration table: the core-hours are
    those of the modelled runs only, and the line says so (never a bare total)."""
    spec_file = tmp_path / "mixed.toml"
    spec_file.write_text(TINY_SPEC.replace('name = "tiny-cost"', 'name = "mixed"')
                         .replace("n = 500", 'n = 500\nprotocol = "quasistatic_unload"')
                         .replace("delta = [0.3, 0.73]", "delta = [0.6, 0.73]").replace("x_s = [0.3]", "x_s = [0.4]")
                         .replace("seeds = 1", "seeds = 2"))
    monkeypatch.chdir(tmp_path)
    assert main([str(spec_file), "--dry-run", "--workers", "1"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "estimate: 4 run(s) to compute (0 already done)" in out
    assert "core-hours (CPU time) for the 2 with a cost model" in out and "2 run(s) without a cost model" in out
    # two seeds at one uncalibrated point: the point and the table are named once
    assert out.count("calibration near") == 1 and out.count("measured:") == 1
    measured = measured_points("quasistatic_unload")
    assert f"no quasistatic_unload calibration near delta 0.6 at x_s 0.4 (measured: {measured};" in out


def test_refinement_points_are_priced_as_the_costliest_grid_run_of_their_delta(tmp_path):
    """The refinement bound: each point it may add costs what the costliest grid run of its
    delta costs (the points land at the second line's ends, the dearest cells), never the mean."""
    from sweeps.estimate import estimate_spec, summary_line

    text = (TINY_SPEC.replace('name = "tiny-cost"', 'name = "refined"').replace("x_s = [0.3]", "x_s = [0.1, 0.3, 0.8]")
            .replace("seeds = 1", "seeds = 2\nx_s_refine = {levels = 2, max_runs = 100}"))
    spec = parse_spec(text, "refined.toml")
    est = estimate_spec(spec, workers=2, store=tmp_path / "absent.zarr")
    assert est.refine_runs == 2 * 2 * 2 * 2  # 2 ends x 2 levels x 2 delta x 2 seeds
    costliest = {}
    for point, run, _ in est.rows:
        costliest[point.delta] = max(costliest.get(point.delta, 0.0), run.core_s)
    per_delta = {delta: [run.core_s for point, run, _ in est.rows if point.delta == delta] for delta in costliest}
    # the three X_S of each delta differ in cost, so the bound lies above the mean rule's
    assert all(max(c) > sum(c) / len(c) for c in per_delta.values())
    assert est.refine_core_s == pytest.approx(sum(8 * c for c in costliest.values()))
    assert f"~{est.refine_core_s / 3600:.2f} core-hours" in summary_line(est)


def test_measured_points_name_each_calibrated_point_once_grouped_by_delta(monkeypatch):
    row = (5000, 4, 1e-7, 1)
    monkeypatch.setattr(cost, "QS_FIRE_STEPS", (("quasistatic", 0.2, 0.3, 1000, *row),
                                                ("quasistatic", 0.15, 0.2, 1000, *row),
                                                ("quasistatic", 0.15, 0.1, 3000, *row),
                                                ("quasistatic", 0.15, 0.1, 6000, *row),
                                                ("quasistatic_unload", 1.0, 0.0, 2000, *row)))
    assert measured_points("quasistatic") == "delta 0.15 at x_s 0.1, 0.2; delta 0.2 at x_s 0.3"
    assert measured_points("quasistatic_unload") == "delta 1 at x_s 0"
    with pytest.raises(CostModelError, match=r"x_s = 0.6 \(measured: delta 0.15 at x_s 0.1, 0.2; delta 0.2") as err:
        estimate_run(RunParams(n=1000, delta=0.2, x_s=0.6, protocol="quasistatic"))
    assert err.value.uncalibrated == ("quasistatic", 0.2, 0.6)


def _qs_cost_table():
    import importlib.util
    path = Path(__file__).parents[1] / "studies" / "calibration" / "qs_cost_table.py"
    module_spec = importlib.util.spec_from_file_location("qs_cost_table", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module


def test_the_calibration_keeps_the_runs_of_stores_that_are_gone(tmp_path, monkeypatch):
    """studies/calibration/qs_cost_table.py builds its table from the committed runs together with
    the stores it reads: with no store at all, the committed file rebuilds to the same
    table and per-run estimates; a store's run replaces the committed record of the same
    run (another machine's wall time is no conflict); a store that contradicts a committed
    run's counts exits 3 and leaves the file as it was."""
    committed = Path(__file__).parents[1] / "studies" / "results" / "qs_cost_table.json"
    out = tmp_path / "qs_cost_table.json"
    data_out = tmp_path / "data" / "qs_cost_table.json"  # never the package's own file
    # as written before the file kept each run's parameters: they are rebuilt from the row
    legacy = json.loads(committed.read_text())
    legacy.pop("sha256", None)  # edited below, as a file written before checksums
    legacy["runs"] = [{k: v for k, v in r.items() if k != "params"} for r in legacy["runs"]]
    out.write_text(json.dumps(legacy))
    table_script = _qs_cost_table()
    argv = ["--base", str(tmp_path), "--out", str(out), "--data-out", str(data_out)]
    assert table_script.main(argv) == 0
    before, after = json.loads(committed.read_text()), json.loads(out.read_text())
    table = json.loads(data_out.read_text())["values"]
    assert {k: table[k] for k in ("table", "n_exponent")} == {k: calibration.values("qs_cost_table")[k]
                                                              for k in ("table", "n_exponent")}
    assert "table" not in after  # the record holds the runs; the table is the package data file's
    assert [r["run_id"] for r in after["runs"]] == sorted(
        (r["run_id"] for r in before["runs"]),
        key=lambda rid: next((r["protocol"], r["delta"], r["x_s"], r["n"], r["seed"], rid)
                             for r in before["runs"] if r["run_id"] == rid))
    old = {r["run_id"]: r for r in before["runs"]}
    for run in after["runs"]:
        assert run["estimated_core_s"] == pytest.approx(old[run["run_id"]]["estimated_core_s"], rel=1e-12)
        assert run_id(RunParams.from_dict(run["params"])) == run["run_id"]  # the rebuilt parameters are the run's
    assert after["earlier_commands"][-1] == before["command"]

    # a store holding one of the committed runs, timed on a slower machine
    store_run = {k: v for k, v in after["runs"][0].items() if k not in ("estimated_core_s", "estimate_over_wall")}
    slower = {**store_run, "store": "elsewhere.zarr", "wall_s": 2 * store_run["wall_s"]}
    monkeypatch.setattr(table_script, "run_rows", lambda path: [dict(slower)])
    assert table_script.main(argv + ["--store", str(tmp_path / "elsewhere.zarr")]) == 0
    again = json.loads(out.read_text())
    assert len(again["runs"]) == len(after["runs"])
    assert next(r for r in again["runs"] if r["run_id"] == slower["run_id"])["wall_s"] == slower["wall_s"]

    kept = out.read_bytes()
    monkeypatch.setattr(table_script, "run_rows", lambda path: [{**slower, "fire_steps": slower["fire_steps"] + 1}])
    assert table_script.main(argv + ["--store", str(tmp_path / "elsewhere.zarr")]) == 3
    assert out.read_bytes() == kept
    # the override: the store's counts replace the committed run's, and the file names it
    assert table_script.main(argv + ["--store", str(tmp_path / "elsewhere.zarr"), "--replace-conflicts"]) == 0
    replaced = json.loads(out.read_text())
    replaced_run = next(r for r in replaced["runs"] if r["run_id"] == slower["run_id"])
    assert replaced_run["fire_steps"] == slower["fire_steps"] + 1
    assert len(replaced["replaced_conflicts"]) == 1 and slower["run_id"] in replaced["replaced_conflicts"][0]
    out.write_bytes(kept)
    out.write_text("{not json")
    assert table_script.main(argv) == 3
    # a legacy row whose parameters the defaults do not give back is refused, not guessed
    legacy["runs"][0]["n"] += 1
    out.write_text(json.dumps(legacy))
    assert table_script.main(argv) == 3
