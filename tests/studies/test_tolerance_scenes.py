"""studies.tolerance_scenes: runs paired by (delta, x_s, seed) between two sweeps' committed files."""

import json
import math

import pytest

from studies import tolerance_scenes

HEADER = "delta,x_s,seed,phi_j_L_fine,phi_j_S_fine,found_L,found_S,two_transitions,done\n"


def _sweep(folder, name, rows, costs):
    (folder / name).mkdir()
    (folder / name / "jamming_runs.csv").write_text(HEADER + "".join(f"{','.join(map(str, r))}\n" for r in rows))
    check = folder / f"estimate_check_{name}.json"
    check.write_text(json.dumps({"runs": [{"delta": d, "x_s": x, "seed": s, "cpu_s": c, "estimate_cpu_s": e,
                                           "run_id": f"r{s}" if d == 0.5 else f"other{s}"}
                                          for d, x, s, c, e in costs]}))
    return tolerance_scenes.read_runs(folder / name, check)


def test_paired_differences_cost_ratio_and_estimate(tmp_path):
    """Seed by seed: a phi_J one run did not find leaves that pair out of that quantity, a run
    that is not done is no run, a seed only one sweep has is not paired; the row "all" pools the cells."""
    loose = _sweep(tmp_path, "loose", [
        (0.5, 0.2, 0, 0.70, 0.80, True, True, True, True), (0.5, 0.2, 1, 0.72, 0.83, True, False, False, True),
        (0.5, 0.2, 2, 0.71, 0.81, True, True, True, True), (0.5, 0.2, 3, 0.9, 0.9, True, True, True, True),
        (0.73, 0.4, 0, 0.65, 0.65, True, True, False, True), (0.73, 0.4, 1, 0.0, 0.0, True, True, False, False),
    ], [(0.5, 0.2, 0, 10.0, 20.0), (0.5, 0.2, 1, 20.0, 20.0), (0.5, 0.2, 2, 30.0, 20.0), (0.73, 0.4, 0, 5.0, 5.0)])
    tight = _sweep(tmp_path, "tight", [
        (0.5, 0.2, 0, 0.71, 0.80, True, True, True, True), (0.5, 0.2, 1, 0.70, 0.80, True, True, True, True),
        (0.5, 0.2, 2, 0.71, 0.83, True, True, True, True), (0.73, 0.4, 0, 0.64, 0.64, True, True, False, True),
        (0.73, 0.4, 1, 0.64, 0.64, True, True, False, True),
    ], [(0.5, 0.2, 0, 20.0, 1.0), (0.5, 0.2, 1, 40.0, 1.0), (0.5, 0.2, 2, 60.0, 1.0), (0.73, 0.4, 0, 10.0, 1.0)])
    for runs, steps in ((loose, {0: 50.0, 1: 70.0, 2: 90.0}), (tight, {0: 100.0, 1: 100.0})):
        tolerance_scenes.add_fire_steps(runs, {f"r{s}": v for s, v in steps.items()})
    cell, other, every = tolerance_scenes.compare(loose, tight)
    assert cell["fire_ratio"] == pytest.approx((50.0 + 70.0) / 200.0)  # seed 2's 1e-6 count is unknown
    assert other["fire_ratio"] is None
    assert (cell["delta"], cell["x_s"], cell["seeds"]) == (0.5, 0.2, 3)
    assert cell["phi_j_L"]["n"] == 3 and cell["phi_j_L"]["difference"] == pytest.approx((-0.01 + 0.02 + 0.0) / 3)
    assert cell["phi_j_L"]["se"] == pytest.approx(0.015275 / math.sqrt(3), rel=1e-3)
    assert cell["phi_j_S"]["n"] == 2 and cell["phi_j_S"]["difference"] == pytest.approx(-0.01)  # seed 1 left out
    assert cell["two_transitions"] == [2, 3] and cell["cpu_ratio"] == pytest.approx(0.5)
    assert cell["estimate_over_measured"] == pytest.approx(60.0 / 60.0)
    assert (other["delta"], other["seeds"], other["phi_j_L"]["n"]) == (0.73, 1, 1)
    assert math.isnan(other["phi_j_L"]["se"])
    assert every["delta"] is None and every["seeds"] == 4 and every["phi_j_L"]["n"] == 4
    assert every["cpu_ratio"] == pytest.approx((65.0 / 4) / (130.0 / 4))
    text = tolerance_scenes.markdown({"command": "c", "loose": "loose", "tight": ["tight"],
                                      "rows": [cell, other, every]})
    assert "| 0.73 | 0.4 | 1 | +0.0100 (1 pair) |" in text and "| all |  | 4 |" in text
    assert "| 2 / 3 | 0.60 | 0.50 | 1.00 |" in text
