"""The path-dependence study (studies/path_dependence.py) on synthetic records: its statistics,
its ensembles, its reduce and its runner's schedule, without a protocol run."""

import json
import math
import sys

import pytest

from studies import path_dependence as pd
from studies.ledger import spec_run_ids


@pytest.fixture
def specs(copy_specs):
    """A copy of the study's spec folder."""
    return copy_specs(pd)


def record(piece, seed=0, run_id=None, phi_l=0.8, phi_s=0.82, found_l=True, found_s=True, two=True, **more):
    return {"piece": piece, "run_id": run_id or f"{piece}-{seed}", "delta": 0.15, "x_s": 0.2, "seed": seed,
            "phi_j_L": round(phi_l, 3), "phi_j_S": round(phi_s, 3), "phi_j_L_fine": phi_l, "phi_j_S_fine": phi_s,
            "found_L": found_l, "found_S": found_s, "two_transitions": two, "small_in_contact_at_top": 0.5,
            "particle_steps": 1e9, "wall_s": 100.0, **more}


def test_statistics_are_the_hand_computed_ones():
    s = pd.statistics([1.0, 2.0, 3.0, 4.0, math.nan])
    assert s["n"] == 4 and s["mean"] == 2.5
    assert s["std"] == pytest.approx(math.sqrt(5 / 3))  # ddof = 1: sum of squares 5 over 3
    assert s["sem"] == pytest.approx(math.sqrt(5 / 3) / 2)
    one = pd.statistics([7.0])
    assert one["n"] == 1 and one["mean"] == 7.0 and math.isnan(one["std"]) and math.isnan(one["sem"])
    assert pd.statistics([])["n"] == 0 and math.isnan(pd.statistics([])["mean"])


def test_not_found_and_unrecorded_values_are_left_out_and_counted():
    runs = [record("pd_seeds", 0, phi_l=0.80, cpu_s=10.0, fire_steps=100.0),
            record("pd_seeds", 1, phi_l=0.82, cpu_s=30.0),
            record("pd_seeds", 2, phi_l=0.99, found_l=False, two=False, cpu_s=20.0)]
    q = pd.ensemble_summary(runs)
    assert q["phi_j_L_fine"]["n"] == 2 and q["phi_j_L_fine"]["left_out"] == 1
    assert q["phi_j_L_fine"]["mean"] == pytest.approx(0.81)
    assert q["phi_j_S_fine"]["n"] == 3 and q["phi_j_S_fine"]["left_out"] == 0
    assert q["two_transitions"]["mean"] == pytest.approx(2 / 3) and q["two_transitions"]["n"] == 3
    assert q["fire_steps"]["n"] == 1 and q["fire_steps"]["left_out"] == 2
    assert q["cpu_s"]["mean"] == 20.0 and q["cpu_s"]["std"] == 10.0 and q["cpu_s"]["sem"] == pytest.approx(10 / 3**0.5)


def test_the_difference_of_two_ensembles_and_its_standard_error():
    # a: phi_L 1, 2, 3 (mean 2, std 1, sem 1/sqrt 3); b: 2, 4 (mean 3, std sqrt 2, sem 1)
    a = pd.ensemble_summary([record("pd_tol1e-4", i, phi_l=v, cpu_s=c) for i, (v, c) in enumerate([(1, 5), (2, 5),
                                                                                                   (3, 5)])])
    b = pd.ensemble_summary([record("pd_seeds", i, phi_l=v, cpu_s=10.0) for i, v in enumerate([2.0, 4.0])])
    d = pd.difference(a, b)["phi_j_L_fine"]
    assert d["difference"] == pytest.approx(-1.0) and d["n_a"] == 3 and d["n_b"] == 2
    assert d["se"] == pytest.approx(math.sqrt(1 / 3 + 1))
    assert d["z"] == pytest.approx(-1 / math.sqrt(4 / 3))
    assert "ratio_of_means" not in d
    assert pd.difference(a, b)["cpu_s"]["ratio_of_means"] == 0.5
    # the spread ratio: std 1 over std sqrt 2
    r = pd.spread_ratio(a, b)["phi_j_L_fine"]
    assert r["ratio"] == pytest.approx(1 / math.sqrt(2)) and (r["n_orders"], r["n_seeds"]) == (3, 2)
    assert math.isnan(pd.spread_ratio(a, b)["phi_j_S_fine"]["ratio"])  # every phi_S equal: no seed spread


def test_the_ensembles_from_the_records_of_every_piece():
    runs = ([record("pd_seeds", s) for s in range(8)] + [record(f"pd_order_{k}", 0) for k in (3, 1, 8, 2, 4, 5, 6, 7)]
            + [record("pd_tol1e-4", s) for s in range(8)] + [record("another", 0)])
    groups = pd.ensembles(runs)
    assert [r["seed"] for r in groups["seeds"]] == list(range(8)) and {r["piece"] for r in groups["seeds"]} == {
        "pd_seeds"}
    assert [r["piece"] for r in groups["orders"]] == ["pd_seeds"] + [f"pd_order_{k}" for k in range(1, 9)]
    assert groups["orders"][0]["seed"] == 0
    assert [r["seed"] for r in groups["tol1e-4"]] == list(range(8)) and {r["piece"] for r in groups["tol1e-4"]} == {
        "pd_tol1e-4"}
    # before every piece is done: the ensembles hold what there is
    partial = pd.ensembles([record("pd_order_2", 0), record("pd_seeds", 3)])
    assert [r["piece"] for r in partial["orders"]] == ["pd_order_2"] and len(partial["seeds"]) == 1


def _study_records(specs):
    """One synthetic record per run of every piece, with the pieces' real run ids."""
    runs = []
    for name in pd.pieces():
        for run_id, (_, _, seed) in spec_run_ids(pd.load(name)).items():
            order = pd.ORDERS.index(name) + 1 if name in pd.ORDERS else 0
            shift = {"pd_seeds": 0.002 * seed, "pd_tol1e-4": 0.001 + 0.002 * seed, "pd_n2000_seeds": 0.003 * seed,
                     "pd_n2000_tol1e-4": -0.002 + 0.003 * seed}.get(name, 0.0005 * order)
            runs.append(record(name, seed, run_id, phi_l=0.80 + shift, phi_s=0.82 - shift, cpu_s=100.0 + seed,
                               fire_steps=1e6, found_s=not (name == "pd_tol1e-4" and seed == 7)))
    return runs


def test_reduce_writes_the_ledger_and_tables_keeps_runs_whose_stores_are_gone_and_refuses_a_contradiction(
        specs, tmp_path, monkeypatch):
    runs = _study_records(specs)
    by_piece = {}
    for r in runs:
        by_piece.setdefault(r["piece"], []).append(r)
    monkeypatch.setattr(pd, "piece_runs", lambda name, base: [dict(r) for r in by_piece.get(name, [])])
    out = tmp_path / "results" / "path_dependence.json"
    argv = ["reduce", "--base", str(tmp_path), "--out", str(out), "--specs", str(specs)]
    assert pd.main(argv) == 0
    first = json.loads(out.read_text())
    assert "sha256" in first and first["command"].startswith("python -m studies.path_dependence reduce")
    assert first["code_version"] and first["cores"] >= 1 and len(first["runs"]) == 8 + 8 + 8 + 8 + 8
    assert first["pieces"]["pd_order_3"] == {"spec": "sweeps/specs/path_dependence/pd_order_3.toml", "done": 1,
                                             "runs": 1}
    s = first["summary"]
    assert {k: e["runs"] for k, e in s["ensembles"].items()} == {"seeds": 8, "orders": 9, "tol1e-4": 8,
                                                                 "seeds_n2000": 8, "tol1e-4_n2000": 8}
    seeds = s["ensembles"]["seeds"]["quantities"]["phi_j_L_fine"]
    assert seeds["mean"] == pytest.approx(0.80 + 0.002 * 3.5) and seeds["std"] == pytest.approx(0.002 * 2.449490, 1e-5)
    assert s["ensembles"]["tol1e-4"]["quantities"]["phi_j_S_fine"]["left_out"] == 1
    diff = s["tol1e-4_minus_tol1e-6"]["phi_j_L_fine"]
    assert diff["difference"] == pytest.approx(0.001) and diff["se"] == pytest.approx(math.sqrt(2) * seeds["sem"])
    assert s["tol1e-4_minus_tol1e-6"]["cpu_s"]["ratio_of_means"] == pytest.approx(1.0)
    n2000 = s["tol1e-4_minus_tol1e-6_n2000"]
    assert n2000["n"] == 2000 and n2000["phi_j_L_fine"]["difference"] == pytest.approx(-0.002)
    assert n2000["phi_j_L_fine"]["n_a"] == n2000["phi_j_L_fine"]["n_b"] == 8
    orders = s["orders_over_seeds_std"]["phi_j_L_fine"]
    # orders: 0.80 + 0.0005 k, k = 0..8 (order 0 is pd_seeds' seed 0): std 0.0005 sqrt(7.5)
    assert (orders["n_orders"], orders["n_seeds"]) == (9, 8)
    assert orders["std_orders"] == pytest.approx(0.0005 * 7.5**0.5)
    assert orders["ratio"] == pytest.approx(0.0005 * 7.5**0.5 / (0.002 * 6**0.5))
    text = out.with_suffix(".md").read_text()
    assert "| φ_J^L (sub-grid) | seeds | 8 | 0 | 0.80700 |" in text and "orders / seeds" in text
    assert "pd_order_8 1/1" in text and "N = 2000: fire_force_tol 1e-4 (tol1e-4_n2000)" in text
    assert f"| pd_tol1e-4 | 7 | {by_piece['pd_tol1e-4'][7]['run_id']} | 0.81500 | — | yes |" in text  # phi_S not found

    monkeypatch.setattr(pd, "piece_runs", lambda name, base: [])  # the next machine has no store
    assert pd.main(argv) == 0
    second = json.loads(out.read_text())
    assert json.dumps(second["runs"]) == json.dumps(first["runs"])
    assert json.dumps(second["summary"]) == json.dumps(first["summary"])

    tampered = dict(by_piece)  # a store whose run disagrees with the committed record: refused, nothing written
    tampered["pd_seeds"] = [dict(r) for r in by_piece["pd_seeds"]]
    tampered["pd_seeds"][2]["phi_j_S_fine"] += 1e-3
    monkeypatch.setattr(pd, "piece_runs", lambda name, base: tampered.get(name, []))
    before = {p.name: p.read_bytes() for p in out.parent.iterdir()}
    assert pd.main(argv) == 3
    assert {p.name: p.read_bytes() for p in out.parent.iterdir()} == before


def test_the_runner_runs_a_big_piece_alone_the_one_run_pieces_two_at_a_time_and_passes_the_exit_codes_on(
        specs, tmp_path, monkeypatch, capsys):
    codes = {"pd_order_2": 1}
    commands = {}

    def fake(name, workers):
        commands[name] = workers
        return [sys.executable, "-c", f"import time, sys; time.sleep(0.3); sys.exit({codes.get(name, 0)})"]

    monkeypatch.setattr(pd, "sweep_command", fake)
    names = ["pd_seeds", "pd_order_1", "pd_order_2", "pd_order_3"]
    assert pd.run_pieces(names, tmp_path, None, workers=2, parallel=2, poll_s=0.02) == 1
    assert commands == {"pd_seeds": 2, "pd_order_1": 1, "pd_order_2": 1, "pd_order_3": 1}
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("pd_")]
    events = [" ".join(line.split()[:2]) for line in lines]
    assert events[:2] == ["pd_seeds: started", "pd_seeds: finished,"]  # alone: it takes both cores
    assert events[2:4] == ["pd_order_1: started", "pd_order_2: started"]  # two at a time
    assert "pd_order_2: finished, exit 1" in "\n".join(lines)
    assert (tmp_path / "results" / "path_dependence" / "pd_order_1.log").exists()

    codes.clear()  # a time box that ends the command before every piece is done: 130, the sweeps stopped
    sleeper = [sys.executable, "-c", "import time; time.sleep(60)"]
    monkeypatch.setattr(pd, "sweep_command", lambda name, workers: sleeper)
    assert pd.run_pieces(["pd_order_1", "pd_order_2", "pd_order_3"], tmp_path, 0.5 / 3600, poll_s=0.02) == 130
    out = capsys.readouterr().out
    assert "pd_order_1: stopped after" in out and "pd_order_3: not started" in out


def test_piece_runs_adds_the_fire_counts_of_the_status_records(specs, tmp_path, monkeypatch):
    import studies.ledger
    import sweeps

    seen = {}

    def records(path, piece):
        seen["path"] = path
        return [record(piece, 0, "a"), record(piece, 1, "b")]

    monkeypatch.setattr(studies.ledger, "jamming_records", records)
    monkeypatch.setattr(sweeps, "run_records", lambda path: {"a": {"fire_steps": 12, "minimizations": 3}, "b": {}})
    a, b = pd.piece_runs("pd_seeds", tmp_path)
    assert seen["path"] == (tmp_path / "results" / "path_dependence" / "pd_seeds.zarr").resolve()
    assert (a["fire_steps"], a["minimizations"]) == (12.0, 3.0) and "fire_steps" not in b
