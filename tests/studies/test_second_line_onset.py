"""The second-line onset study (studies/second_line_onset.py) on synthetic records: its table, its
onset rule, its reduce over stores and the committed ledger, and its runner, without a protocol run."""

import csv
import json
import math
import shutil
import sys

import pytest

from studies import second_line_onset as onset
from studies.ledger import LedgerDamaged, read_ledger


@pytest.fixture
def specs(copy_specs):
    """A copy of the study's spec folder."""
    return copy_specs(onset)


def grid_records(spec, piece="onset_n2000", two_at=(), gap=0.02, skip=()):
    """One done record per grid run of `spec`: two transitions (phi_J^S = phi_J^L + gap) at the
    (delta, x_s) in two_at, one transition elsewhere; runs in `skip` ((delta, x_s)) left out."""
    out = []
    for point in spec.points():
        p = point.params
        if (p.delta, p.x_s) in skip:
            continue
        two = (p.delta, p.x_s) in two_at
        phi_l = 0.70 + 0.01 * p.seed
        out.append({"piece": piece, "run_id": point.run_id, "delta": p.delta, "x_s": p.x_s, "seed": p.seed,
                    "phi_j_L": round(phi_l, 3), "phi_j_S": round(phi_l + (gap if two else 0.0), 3),
                    "phi_j_L_fine": phi_l, "phi_j_S_fine": phi_l + (gap if two else 0.0), "found_L": True,
                    "found_S": True, "two_transitions": two, "small_in_contact_at_top": 0.5,
                    "particle_steps": 1e9, "wall_s": 100.0, "cpu_s": 90.0})
    return out


def test_a_cell_row_is_the_mean_and_standard_error_of_its_done_runs(specs):
    spec = onset.load("onset_n2000")
    records = grid_records(spec, two_at={(0.35, 0.15)})
    rows = {(r["delta"], r["x_s"]): r for r in onset.cell_rows(spec, records)}
    assert len(rows) == 16 and all(r["runs"] == 3 and r["n_done"] == 3 for r in rows.values())
    row = rows[(0.35, 0.15)]
    assert row["two_transition_fraction"] == 1.0
    assert row["phi_j_L"] == pytest.approx(0.71)  # seeds 0, 1, 2: 0.70, 0.71, 0.72
    assert row["phi_j_L_sem"] == pytest.approx(0.01 / math.sqrt(3))
    assert row["gap"] == pytest.approx(0.02) and row["gap_sem"] == pytest.approx(0.0, abs=1e-12)
    assert rows[(0.32, 0.1)]["two_transition_fraction"] == 0.0 and rows[(0.32, 0.1)]["gap"] == pytest.approx(0.0)
    assert list(rows[(0.32, 0.1)]) == list(onset.COLUMNS)


def test_the_onset_lies_between_the_largest_delta_with_the_line_and_the_next_one_known_without(specs):
    spec = onset.load("onset_n2000")
    rows = onset.cell_rows(spec, grid_records(spec, two_at={(0.32, 0.15), (0.35, 0.2)}))
    o = onset.onset(rows)
    assert o["complete"] and o["last_with_line"] == 0.35 and o["first_without_above"] == 0.38
    assert o["deltas"]["0.35"]["x_s_with_line"] == [0.2] and o["deltas"]["0.41"]["line"] == "no"
    assert "between δ = 0.35 (shows it) and δ = 0.38 (does not)" in onset.onset_sentence(o)


def test_a_delta_with_cells_not_done_is_open_not_without_the_line(specs):
    spec = onset.load("onset_n2000")
    skip = {(0.38, 0.25)}
    rows = onset.cell_rows(spec, grid_records(spec, two_at={(0.35, 0.2)}, skip=skip))
    o = onset.onset(rows)
    assert o["deltas"]["0.38"]["line"] == "open" and not o["complete"]
    assert o["first_without_above"] == 0.41  # 0.38 might still show it
    assert "not every cell is done yet" in onset.onset_sentence(o)
    # a cell with some of its runs done is open too: more seeds may still show the line there
    partial = [dict(r, runs=9) if (r["delta"], r["x_s"]) == (0.41, 0.15) else r
               for r in onset.cell_rows(spec, grid_records(spec, two_at={(0.35, 0.2)}))]
    o = onset.onset(partial)
    assert o["deltas"]["0.41"]["line"] == "open" and o["first_without_above"] == 0.38 and not o["complete"]


def test_the_wilson_interval_is_the_hand_computed_one():
    # k = 0 of 3 at z = 1: centre (0 + 1/6) / (4/3) = 1/8, half-width (1/6) / (4/3) = 1/8
    assert onset.wilson_interval(0, 3) == pytest.approx((0.0, 0.25))
    low, high = onset.wilson_interval(3, 3)
    assert (low, high) == pytest.approx((0.75, 1.0))
    low, high = onset.wilson_interval(3, 9)
    assert low < 1 / 3 < high and high - low < onset.wilson_interval(1, 3)[1] - onset.wilson_interval(1, 3)[0]
    assert all(math.isnan(x) for x in onset.wilson_interval(0, 0))


def test_pieces_of_one_n_pool_their_runs_cell_by_cell(specs):
    grid, more = onset.load("onset_n2000"), onset.load("onset_n2000_seeds")
    records = grid_records(grid, two_at={(0.38, 0.15)}) + grid_records(more, piece="onset_n2000_seeds",
                                                                         two_at={(0.38, 0.15)})
    rows = {(r["delta"], r["x_s"]): r for r in onset.cell_rows([grid, more], records)}
    assert len(rows) == 16
    pooled = rows[(0.38, 0.15)]
    assert (pooled["runs"], pooled["n_done"], pooled["two_transition_fraction"]) == (9, 9, 1.0)
    assert rows[(0.38, 0.2)]["runs"] == 3
    assert pooled["two_transition_low"] == pytest.approx(onset.wilson_interval(9, 9)[0])


def test_a_cell_where_half_the_seeds_show_two_transitions_does_not_count():
    rows = [{"delta": 0.35, "x_s": 0.15, "n_done": 2, "two_transition_fraction": 0.5, "gap": 0.01},
            {"delta": 0.35, "x_s": 0.2, "n_done": 2, "two_transition_fraction": 0.0, "gap": 0.0}]
    assert onset.onset(rows)["deltas"]["0.35"]["line"] == "no"


def test_reduce_writes_the_table_ledger_and_figure_and_keeps_runs_whose_store_is_gone(specs, tmp_path, monkeypatch):
    spec = onset.load("onset_n2000")
    records = grid_records(spec, two_at={(0.35, 0.15)})
    monkeypatch.setattr(onset, "piece_refinement", lambda name, base, committed: [])
    import studies.ledger

    monkeypatch.setattr(studies.ledger, "jamming_records",
                        lambda path, piece: [dict(r) for r in records if r["piece"] == piece])
    out = tmp_path / "results" / "second_line_onset.json"
    assert onset.reduce(tmp_path, out, "cmd") == 0
    with open(out.with_suffix(".csv"), newline="") as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == 16 + 2 and tuple(table[0]) == onset.COLUMNS
    assert {(r["delta"], r["x_s"]) for r in table if float(r["two_transition_fraction"]) > 0.5} == {("0.35", "0.15")}
    assert [(r["delta"], r["n_done"]) for r in table if r["n"] == "6000"] == [("0.35", "0"), ("0.41", "0")]
    assert out.with_suffix(".png").stat().st_size > 0 and "| 0.35 | yes | 0.15 |" in out.with_suffix(".md").read_text()
    document = read_ledger(out)
    assert document["onset"]["2000"]["last_with_line"] == 0.35 and document["onset"]["6000"]["last_with_line"] is None
    assert len(document["runs"]) == 48 and document["cpu"]["cpu_h"] == pytest.approx(48 * 90 / 3600, abs=1e-4)
    # the next machine has no store: the committed records rebuild the same table
    monkeypatch.setattr(studies.ledger, "jamming_records", lambda path, piece: [])
    again = tmp_path / "again.json"
    shutil.copy(out, again)
    assert onset.reduce(tmp_path, again, "cmd") == 0
    assert read_ledger(again)["table"] == document["table"]


def test_reduce_refuses_a_store_that_disagrees_with_the_ledger_and_writes_nothing(specs, tmp_path, monkeypatch, capsys):
    spec = onset.load("onset_n2000")
    records = grid_records(spec)
    monkeypatch.setattr(onset, "piece_refinement", lambda name, base, committed: [])
    import studies.ledger

    monkeypatch.setattr(studies.ledger, "jamming_records",
                        lambda path, piece: [dict(r) for r in records if r["piece"] == piece])
    out = tmp_path / "second_line_onset.json"
    assert onset.reduce(tmp_path, out, "cmd") == 0
    before = out.read_bytes()
    tampered = [dict(r) for r in records]
    tampered[5]["phi_j_L_fine"] += 0.01
    monkeypatch.setattr(studies.ledger, "jamming_records",
                        lambda path, piece: [r for r in tampered if r["piece"] == piece])
    assert onset.reduce(tmp_path, out, "cmd") == 3
    assert out.read_bytes() == before and "nothing written" in capsys.readouterr().err
    data = json.loads(before)
    data["runs"][0]["phi_j_L"] = 0.5  # a hand edit breaks the ledger's checksum
    out.write_text(json.dumps(data))
    with pytest.raises(LedgerDamaged):
        read_ledger(out)


def test_refinement_points_join_the_spec_so_their_runs_stay_in_the_ledger(specs):
    added = [{"delta": 0.35, "x_s": 0.125, "feature": "x_s_end"}]
    spec = onset.piece_spec("onset_n2000", added)
    assert len(spec) == 48 + 3
    rows = onset.cell_rows(spec, grid_records(spec))
    assert any(r["delta"] == 0.35 and r["x_s"] == 0.125 and r["n_done"] == 3 for r in rows)


def test_the_runner_passes_the_sweeps_exit_code_on_and_stops_at_the_time_box(specs, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(onset, "sweep_command", lambda name, workers: [sys.executable, "-c", "raise SystemExit(1)"])
    assert onset.run_pieces(["onset_n2000"], tmp_path, None, workers=2, poll_s=0.02) == 1
    assert "onset_n2000: finished, exit 1" in capsys.readouterr().out
    monkeypatch.setattr(onset, "sweep_command", lambda name, workers: [sys.executable, "-c",
                                                                       "import time; time.sleep(60)"])
    assert onset.run_pieces(["onset_n2000"], tmp_path, 0.5 / 3600, poll_s=0.02) == 130
    assert "stopped after" in capsys.readouterr().out


def test_bad_arguments_exit_2_before_anything_runs(specs, capsys):
    assert onset.main(["run", "--specs", str(specs), "--pieces", "nope"]) == 2
    assert "--pieces: expected some of onset_n2000" in capsys.readouterr().err
    assert onset.main(["run", "--specs", str(specs), "--hours", "0"]) == 2


def write_diagram_report(folder, spec_file, rows):
    """A committed diagram report folder (jamming_runs.csv only) and its piece's spec, under folder."""
    (folder / "results" / "piece").mkdir(parents=True)
    (folder / "specs").mkdir()
    shutil.copy(spec_file, folder / "specs" / "piece.toml")
    with open(folder / "results" / "piece" / "jamming_runs.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["delta", "x_s", "seed", "phi_j_L_fine", "phi_j_S_fine",
                                                    "two_transitions"])
        writer.writeheader()
        writer.writerows(rows)
    return folder


def test_runs_shared_with_a_diagram_piece_are_compared_bit_for_bit(specs, tmp_path):
    records = grid_records(onset.load("onset_n2000"), two_at={(0.35, 0.15)})
    by_key = {(r["delta"], r["x_s"], r["seed"]): r for r in records}
    keys = ((0.35, 0.15, 0), (0.35, 0.2, 1))
    rows = [{"delta": d, "x_s": x, "seed": s, "phi_j_L_fine": repr(by_key[(d, x, s)]["phi_j_L_fine"]),
             "phi_j_S_fine": repr(by_key[(d, x, s)]["phi_j_S_fine"]),
             "two_transitions": str(by_key[(d, x, s)]["two_transitions"])} for d, x, s in keys]
    rows[1]["phi_j_S_fine"] = repr(by_key[(0.35, 0.2, 1)]["phi_j_S_fine"] + 1e-12)
    rows.append({"delta": 0.5, "x_s": 0.3, "seed": 0, "phi_j_L_fine": "0.7", "phi_j_S_fine": "",
                 "two_transitions": "False"})  # a diagram run the onset study does not have
    same_n = write_diagram_report(tmp_path / "same_n", specs / "onset_n2000.toml", rows)
    shared = onset.shared_with_diagram(records, pieces=("piece", "absent"), results=same_n / "results",
                                       specs=same_n / "specs")
    assert shared["reports"] == ["piece"] and shared["runs"] == 2 and shared["equal"] == 1
    assert shared["differ"] == [by_key[(0.35, 0.2, 1)]["run_id"]]
    other_n = write_diagram_report(tmp_path / "other_n", specs / "onset_n6000.toml", rows[:1])
    assert onset.shared_with_diagram(records, pieces=("piece",), results=other_n / "results",
                                     specs=other_n / "specs")["runs"] == 0  # other run ids: nothing shared
