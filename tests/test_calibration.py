"""Calibration data (granjam.calibration, granjam/data/*.json): each package data file is what its
script under studies/calibration/ derives from the committed record, the derivations give the
expected table on tiny synthetic inputs, and granjam's constants are the files' values."""

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from granjam import calibration, cost, params
from granjam.calibration import CalibrationError
from studies.calibration import cpu_cost_calibration, fire_tolerance, phi_bounds_prescan, qs_cost_table, skin_table

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "studies" / "results"


def record(name: str) -> dict:
    return json.loads((RESULTS / f"{name}.json").read_text())


# --------------------------------------------------------------------------- the files are what the scripts derive


def test_each_package_file_is_what_its_script_derives_from_the_committed_record():
    assert skin_table.derive_table(record("skin")) == calibration.values("skin")["table"]
    assert phi_bounds_prescan.derive(record("phi_bounds_prescan"), record("paper_reproduction")) == \
        calibration.values("phi_bounds")
    assert cpu_cost_calibration.derive(record("cpu_cost_calibration")) == calibration.values("cpu_cost")
    assert qs_cost_table.derive_table(record("qs_cost_table")["runs"]) == calibration.values("qs_cost_table")
    ledger = record("path_dependence")
    assert fire_tolerance.derive(ledger["runs"], fire_tolerance.piece_settings(ledger["pieces"])) == \
        calibration.values("fire_tolerance")


@pytest.mark.parametrize("name, main, argv", [
    ("skin", skin_table.main, ["--from-json", "studies/results/skin.json"]),
    ("phi_bounds", phi_bounds_prescan.main, ["--derive"]),
    ("cpu_cost", cpu_cost_calibration.main, ["--from-json", "studies/results/cpu_cost_calibration.json"]),
    ("qs_cost_table", qs_cost_table.main, ["--from-json", "studies/results/qs_cost_table.json"]),
    ("fire_tolerance", fire_tolerance.main, []),
])
def test_each_package_file_is_rewritten_by_its_recorded_command(name, main, argv, tmp_path, monkeypatch):
    """The file's own command, run again (into a temporary file), writes the same file."""
    monkeypatch.chdir(ROOT)
    committed = calibration.load(name)
    out = tmp_path / f"{name}.json"
    assert main([*argv, "--data-out", str(out)]) == 0
    written = json.loads(out.read_text())
    assert written["command"] == committed["command"] + f" --data-out {out}"
    without_command = lambda document: {k: v for k, v in document.items() if k != "command"}  # noqa: E731
    assert without_command(written) == without_command(committed)
    assert out.read_text() == calibration.dumps(written) + "\n"


def test_each_file_names_its_command_and_the_record_it_came_from():
    for name in calibration.NAMES:
        document = calibration.load(name)
        assert document["name"] == name and document["description"]
        assert document["command"].split()[:2] in (["python", f"studies/calibration/{_script(name)}.py"],
                                                   ["python", "-m"])
        files = document["record"]["file"]
        for file in [files] if isinstance(files, str) else files:
            assert (ROOT / file).is_file(), (name, file)
        assert document["record"]["commands"]


def _script(name: str) -> str:
    return {"skin": "skin_table", "phi_bounds": "phi_bounds_prescan", "cpu_cost": "cpu_cost_calibration",
            "qs_cost_table": "qs_cost_table", "fire_tolerance": "fire_tolerance"}[name]


def test_the_constants_are_the_package_files_values():
    assert params.SKIN_TABLE == tuple(tuple(row) for row in calibration.values("skin")["table"])
    bounds = calibration.values("phi_bounds")
    assert params.BOUNDS_DELTA == tuple(bounds["delta"]) and params.BOUNDS_X_S == tuple(bounds["x_s"])
    assert params.BOUNDS_PHI_0 == tuple(map(tuple, bounds["phi_0"]))
    assert params.BOUNDS_PHI_MAX == tuple(map(tuple, bounds["phi_max"]))
    cpu = calibration.values("cpu_cost")
    assert cost.CALIBRATION == tuple(map(tuple, cpu["calibration"]))
    assert cost.QS_CALIBRATION == tuple(map(tuple, cpu["qs_calibration"]))
    assert (cost.SAMPLE_S, cost.QS_SAMPLE_S, cost.COMPILE_S) == (cpu["sample_s"], cpu["qs_sample_s"], cpu["compile_s"])
    table = calibration.values("qs_cost_table")
    assert cost.QS_FIRE_STEPS == tuple(map(tuple, table["table"])) and cost.QS_N_EXPONENT == table["n_exponent"]
    tolerance = calibration.values("fire_tolerance")
    assert cost.QS_REFERENCE_FORCE_TOL == tolerance["reference_force_tol"]
    assert cost.QS_FORCE_TOL_RATIOS == tuple(map(tuple, tolerance["table"]))


# --------------------------------------------------------------------------- the derivations on tiny inputs


def test_skin_table_on_a_tiny_record():
    """Paired ranking: per round each skin's rate over the round's mean, median over rounds."""
    document = {"scenes": [
        # 0.2 is faster in two rounds of three: it wins though its slow round is the slowest of all
        {"delta": 1.0, "x_s": 0.0, "repeats": 3, "skins": [{"skin": 0.1, "seconds": [1.0, 1.0, 1.0]},
                                                           {"skin": 0.2, "seconds": [0.5, 0.5, 2.0]}]},
        # 0.02 wins two rounds by a little, 0.035 one by much: the median ranks 0.02 first
        {"delta": 0.15, "x_s": 0.1, "repeats": 3, "skins": [{"skin": 0.02, "seconds": [1.0, 1.0, 1.0]},
                                                            {"skin": 0.035, "seconds": [1.1, 1.1, 0.2]}]},
    ]}
    assert skin_table.derive_table(document) == [[1.0, 0.0, 0.2], [0.15, 0.1, 0.02]]


def test_phi_bounds_rule_on_a_tiny_scan():
    """Margins 0.04 below phi_unjammed and 0.05 above phi_jammed (rounded outward to 0.001), the
    one-species nodes from the monodisperse run, gaps linear in X_S, 0.92 on a second line."""
    def run(delta, x_s, unjammed, jammed, two=False):
        return {"delta": delta, "x_s": x_s, "phi_unjammed": unjammed, "phi_jammed": jammed, "two_transitions": two}

    scan = {"runs": [run(1.0, 0.5, 0.6205, 0.6405), run(0.15, 0.1, 0.7005, 0.7205),
                     run(0.3, 0.2, 0.6805, 0.7005, True)]}
    rule = phi_bounds_prescan.derive(scan, {"rows": []})
    deltas, x_s = rule["delta"], rule["x_s"]
    at = lambda table, d, x: table[deltas.index(d)][x_s.index(x)]  # noqa: E731
    for d in deltas:  # one species (x_s 0 and 1, delta 1): the monodisperse run
        for x in ((0.0, 1.0) if d < 1.0 else x_s):
            assert (at(rule["phi_0"], d, x), at(rule["phi_max"], d, x)) == pytest.approx((0.58, 0.691), abs=1e-12)
    assert (at(rule["phi_0"], 0.15, 0.1), at(rule["phi_max"], 0.15, 0.1)) == pytest.approx((0.66, 0.771), abs=1e-12)
    # between x_s 0 (monodisperse) and 0.1 (scanned): halfway, 0.6605 and 0.6805
    assert (at(rule["phi_0"], 0.15, 0.05), at(rule["phi_max"], 0.15, 0.05)) == pytest.approx((0.62, 0.731), abs=1e-12)
    assert at(rule["second_line"], 0.3, 0.2) and at(rule["phi_max"], 0.3, 0.2) == 0.92
    assert sum(map(sum, rule["second_line"])) == 1
    assert at(rule["source"], 0.15, 0.05) == "interpolated in X_S (0.0, 0.1)"


def test_cpu_cost_on_a_tiny_record():
    """Medians per delta to 3 significant digits; compilation: the cold dynamic compile, and the
    quasi-static one less a warm load, medians over the fresh caches, to 0.1 s."""
    def row(delta, compute, analysis):
        return {"delta": delta, "compute_s_per_particle_step": compute, "analysis_s_per_sample_particle": analysis}

    tiny = {"runs": {"dynamic": [row(0.3, 1e-7, 4e-6), row(0.3, 3e-7, 5e-6), row(0.5, 1.234567e-7, 6.54321e-6)],
                     "quasistatic": [row(1.0, 1.5e-7, 3.33333e-6)]},
            "compile_runs": [{"dynamic_cold": {"cpu_s": 50.04}, "quasistatic_after_dynamic": {"cpu_s": 70.0},
                              "dynamic_warm": {"cpu_s": 10.0}},
                             {"dynamic_cold": {"cpu_s": 60.0}, "quasistatic_after_dynamic": {"cpu_s": 80.0},
                              "dynamic_warm": {"cpu_s": 20.0}}],
            "calibration": "derived keys of an older record are not read"}
    assert cpu_cost_calibration.derive(tiny) == {
        "calibration": [[0.3, 2e-7], [0.5, 1.23e-7]], "sample_s": 5e-6,
        "qs_calibration": [[1.0, 1.5e-7]], "qs_sample_s": 3.33e-6,
        "compile_s": {"dynamic": 55.0, "quasistatic": 60.0}}


def test_qs_cost_table_on_tiny_runs():
    """Means per (protocol, delta, x_s, n); bisections over the runs that counted them (0 if none);
    the N exponent from the pair of rows at two N."""
    def run(n, fire, bisections, seconds, x_s=0.2):
        return {"protocol": "quasistatic_unload", "delta": 0.3, "x_s": x_s, "n": n,
                "fire_steps_per_minimisation": fire, "bisection_points": bisections,
                "seconds_per_particle_step": seconds}

    runs = [run(4000, 4000.0, 20, 3e-7), run(1000, 900.0, 10, 1e-7), run(1000, 1100.0, None, 2e-7),
            run(2000, 1234.4, None, 1.23456e-7, x_s=0.4)]
    derived = qs_cost_table.derive_table(runs)
    assert derived["columns"] == list(calibration.QS_COLUMNS)
    assert derived["table"] == [["quasistatic_unload", 0.3, 0.2, 1000, 1000, 10, 1.5e-7, 2],
                                ["quasistatic_unload", 0.3, 0.2, 4000, 4000, 20, 3e-7, 1],
                                ["quasistatic_unload", 0.3, 0.4, 2000, 1234, 0, 1.23e-7, 1]]
    assert derived["n_exponent"] == 1.0
    assert derived["n_exponent_pairs"] == [{"protocol": "quasistatic_unload", "delta": 0.3, "x_s": 0.2,
                                            "n": [1000, 4000], "runs": [2, 1], "exponent": 1.0}]
    assert qs_cost_table.derive_table(runs[-1:])["n_exponent"] == 0.0  # no point at two N


def test_fire_tolerance_on_tiny_runs():
    """Per (tolerance, N) the ratio of the mean FIRE steps per run over the seeds done at both that
    tolerance and the reference, at that N; other particle orders and unpaired seeds left out."""
    settings = {"tight": (1e-6, 1000, 0), "loose": (1e-4, 1000, 0), "order": (1e-6, 1000, 3),
                "loose_n2000": (1e-4, 2000, 0)}
    runs = [{"piece": "tight", "seed": 0, "fire_steps": 100.0}, {"piece": "tight", "seed": 1, "fire_steps": 300.0},
            {"piece": "loose", "seed": 0, "fire_steps": 50.0}, {"piece": "loose", "seed": 1, "fire_steps": 70.0},
            {"piece": "loose", "seed": 2, "fire_steps": 1.0},  # no reference run of seed 2
            {"piece": "order", "seed": 0, "fire_steps": 1e6},  # the same seed in another order
            {"piece": "loose_n2000", "seed": 0, "fire_steps": 10.0}]  # no reference at N = 2000
    assert fire_tolerance.derive(runs, settings) == {"reference_force_tol": 1e-6, "table": [[1e-4, 1000, 0.3, 2]]}


# --------------------------------------------------------------------------- the loader


def test_a_malformed_file_is_refused_naming_it_and_the_key():
    good = json.loads(json.dumps(calibration.load("phi_bounds")))
    where = "granjam/data/phi_bounds.json"
    with pytest.raises(CalibrationError, match=f"^{where}: missing key\\(s\\) command"):
        calibration.check("phi_bounds", {k: v for k, v in good.items() if k != "command"})
    with pytest.raises(CalibrationError, match="'name' is 'skin', expected 'phi_bounds'"):
        calibration.check("phi_bounds", {**good, "name": "skin"})
    short = {**good, "values": {**good["values"], "phi_0": good["values"]["phi_0"][:-1]}}
    with pytest.raises(CalibrationError, match=f"^{where}: 'phi_0' must be a 8 x 10 table"):
        calibration.check("phi_bounds", short)
    with pytest.raises(CalibrationError, match="^elsewhere.json: 'table': every row must be"):
        calibration.check("skin", {**calibration.load("skin"), "values": {"table": [[1.0, 0.0, "0.15"]]}},
                          "elsewhere.json")
    with pytest.raises(CalibrationError, match="no calibration 'speed'"):
        calibration.load("speed")


def test_load_names_a_missing_or_broken_file(tmp_path, monkeypatch):
    monkeypatch.setattr(calibration, "resources", SimpleNamespace(files=lambda package: tmp_path))
    load = calibration.load.__wrapped__  # past the cache
    with pytest.raises(CalibrationError, match="^granjam/data/skin.json: cannot read the calibration file"):
        load("skin")
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "skin.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="^granjam/data/skin.json: not valid JSON"):
        load("skin")
    (tmp_path / "data" / "skin.json").write_text(calibration.dumps(calibration.load("skin")))
    assert load("skin") == calibration.load("skin")


def test_write_checks_before_it_writes(tmp_path):
    out = tmp_path / "skin.json"
    with pytest.raises(CalibrationError, match=f"^{out}: 'table' needs a one-species row"):
        calibration.write(out, "skin", {"table": [[0.15, 0.1, 0.035]]}, command="c", description="d",
                          record={"file": "f", "commands": ["m"]})
    assert not out.exists()
    document = calibration.write(out, "skin", {"table": [[1.0, 0.0, 0.15]]}, command="c", description="d",
                                 record={"file": "f", "commands": ["m"]})
    assert json.loads(out.read_text()) == document == calibration.check("skin", document)


def test_cpu_cost_script_writes_the_record_and_the_package_file_apart(tmp_path, monkeypatch):
    """The record keeps the measurements (no derived values); the package data file the derived
    ones, once both parts are measured; --part runs keeps the compile part of the record."""
    def row(delta, compute):
        return {"delta": delta, "compute_s_per_particle_step": compute, "analysis_s_per_sample_particle": 5e-6}

    runs = {"runs": {"dynamic": [row(0.3, 2e-7)], "dynamic_n2000": [], "quasistatic": [row(1.0, 1e-7)]}}
    compile_runs = {"compile_runs": [{"dynamic_cold": {"cpu_s": 50.0}, "quasistatic_after_dynamic": {"cpu_s": 30.0},
                                      "dynamic_warm": {"cpu_s": 10.0}}]}
    monkeypatch.setattr(cpu_cost_calibration, "runs_part", lambda: json.loads(json.dumps(runs)))
    monkeypatch.setattr(cpu_cost_calibration, "compile_part", lambda: json.loads(json.dumps(compile_runs)))
    out, data = tmp_path / "record.json", tmp_path / "cpu_cost.json"
    assert cpu_cost_calibration.main(["--part", "runs", "--out", str(out), "--data-out", str(data)]) == 0
    assert not data.exists()  # one part only
    assert cpu_cost_calibration.main(["--part", "compile", "--out", str(out), "--data-out", str(data)]) == 0
    record = json.loads(out.read_text())
    assert not set(cpu_cost_calibration.DERIVED) & set(record)
    assert set(record["commands"]) == {"runs", "compile"} and record["runs"] == runs["runs"]
    written = json.loads(data.read_text())
    assert written["values"] == cpu_cost_calibration.derive(record) == {
        "calibration": [[0.3, 2e-7]], "sample_s": 5e-6, "qs_calibration": [[1.0, 1e-7]], "qs_sample_s": 5e-6,
        "compile_s": {"dynamic": 50.0, "quasistatic": 20.0}}
    assert written["record"] == {"file": str(out), "commands": record["commands"]}
