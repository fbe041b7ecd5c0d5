"""studies.second_line_study's final table as CSV (second_line_n6000.csv)."""

import csv
import io
import math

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
