"""studies.second_line_study's final table as CSV (second_line_n6000.csv) and its cost against the dry run."""

import csv
import io
import math
import types

from studies import second_line_study as study


def test_the_final_csv_has_every_x_s_of_the_piece_and_leaves_unknowns_empty(monkeypatch):
    """One line per X_S of final_qsu_n6000's grid, done or not; sub-grid means and standard
    errors where a row has them, empty fields where it has none, the paper's values beside."""
    monkeypatch.setattr(study, "SPECS", study.ROOT / "sweeps" / "specs")  # main(--specs) sets it
    row = {"piece": study.FINAL, "x_s": 0.2, "done": 2, "phi_j_L_fine": 0.79525, "phi_j_L_fine_sem": 0.0042,
           "phi_j_S_fine": 0.8178, "phi_j_S_fine_sem": math.nan, "two_fraction": 1.0}
    other = {**row, "piece": "qsu_n3000", "x_s": 0.1, "done": 3}  # another piece: not in the table
    lines = list(csv.DictReader(io.StringIO(study.final_csv([row, other]))))
    assert tuple(lines[0]) == study.FINAL_CSV_COLUMNS
    assert [float(line["x_s"]) for line in lines] == list(study.load(study.FINAL).x_s)
    by = {float(line["x_s"]): line for line in lines}
    assert by[0.2] == {"x_s": "0.2", "n": "6000", "runs": "3", "n_done": "2", "phi_j_L": "0.79525",
                       "phi_j_L_se": "0.0042", "phi_j_S": "0.8178", "phi_j_S_se": "", "two_transition_fraction": "1",
                       "paper_phi_j_L": "0.804", "paper_phi_j_S": "0.82"}
    assert by[0.1]["n_done"] == "0" and by[0.1]["phi_j_L"] == "" and by[0.1]["paper_phi_j_S"] == "0.871"


def test_the_cost_counts_done_runs_against_the_estimate_and_what_is_left(monkeypatch):
    """Measured core-hours per piece (kept rows at wall time), the estimate of the same runs, the
    estimate of the runs not done; a cell the cost model cannot price counts in the hours only."""
    from granjam import cost

    monkeypatch.setattr(study, "SPECS", study.ROOT / "sweeps" / "specs")

    def estimate(params):
        if params.x_s == 0.4:
            raise cost.CostModelError("x_s: no calibration")
        return types.SimpleNamespace(core_s=3600.0 * params.x_s)

    monkeypatch.setattr(cost, "estimate_run", estimate)
    kept = {"piece": "qs_n3000", "delta": 0.15, "x_s": 0.1, "done": 3, "runs": 3, "core_hours": 0.5,
            "source": "kept"}
    unpriced = {**kept, "x_s": 0.4, "core_hours": 0.2}
    final = {"piece": study.FINAL, "delta": 0.15, "x_s": 0.2, "done": 2, "runs": 3, "core_hours": 1.5,
             "source": "runs", "core_hours_wall_runs": 0}
    result = study.cost_against_estimate([kept, unpriced, final])
    qs = result["pieces"]["qs_n3000"]
    assert qs["runs"] == 6 and qs["core_h"] == 2.1 and qs["wall_runs"] == 6
    assert qs["modelled_runs"] == 3 and qs["estimate_core_h"] == 0.3 and qs["measured_core_h_modelled"] == 1.5
    assert qs["estimate_over_measured"] == 0.2
    others = [x for x in study.load("qs_n3000").x_s if x not in (0.1, 0.4)]
    assert qs["remaining_estimate_core_h"] == round(3 * sum(others), 4)  # every other X_S, 3 seeds each
    six = result["pieces"][study.FINAL]
    assert six["runs"] == 2 and six["core_h"] == 3.0 and six["wall_runs"] == 0 and six["estimate_core_h"] == 0.4
    left = [x for x in study.load(study.FINAL).x_s if x != 0.4]
    assert six["remaining_estimate_core_h"] == round(0.2 + 3 * (sum(left) - 0.2), 4)  # seed 2 of X_S 0.2, the rest
    assert result["total"]["runs"] == 8 and result["total"]["core_h"] == 5.1
    table = study.cost_markdown(result)
    assert "| qs_n3000 | 6 | 2.10 | 6 runs | 0.30 (3) | 0.20 |" in table
    assert table.splitlines()[-1].startswith("| total | 8 |")
