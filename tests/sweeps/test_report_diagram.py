"""Report sections of the diagram tools: runs that do not bracket, refinement points (pure)."""

from sweeps.report.diagram import bracket_section, cell_notes, refinement_section


def record(run_id, x_s, brackets, reason=""):
    return {"run_id": run_id, "delta": 0.3, "x_s": x_s, "seed": 0, "status": "done",
            "params": {"phi_0": 0.7, "phi_max": 0.8}, "bracket": {"brackets": brackets, "reason": reason}}


def test_a_run_whose_range_does_not_bracket_is_named_with_its_reason():
    records = {
        "a": record("a", 0.1, True),
        "b": record("b", 0.4, False, "still jammed at phi_0 = 0.7 (in contact: L 97 %)"),
    }
    text = bracket_section(records)
    assert "1 of 2 done runs do not bracket" in text
    assert "| b | 0.3 | 0.4 | 0 | 0.7-0.8 | still jammed at phi_0 = 0.7 (in contact: L 97 %) |" in text
    notes = cell_notes(records, None)
    assert notes == {(0.3, 0.4): ["range does not bracket (1/1 runs)"]}


def test_runs_without_a_check_are_counted_not_hidden():
    old = record("c", 0.2, None)
    del old["bracket"]
    text = bracket_section({"a": record("a", 0.1, True), "c": old})
    assert "All 1 checked done runs bracket" in text and "1 done run(s) were not checked" in text


def test_refinement_section_lists_the_added_points():
    ref = {
        "levels": 2,
        "max_runs": 100,
        "complete": False,
        "note": "stopped: cap",
        "added": [
            {"delta": 0.2, "x_s": 0.325, "feature": "x_star", "level": 1, "interval": [0.3, 0.35], "overrides": {}}
        ],
    }
    text = refinement_section(ref)
    assert "1 X_S point(s) added; not complete (stopped: cap)" in text
    assert "| 0.2 | 0.325 | x_star | 1 | 0.3–0.35 | — |" in text
    assert cell_notes({}, ref) == {(0.2, 0.325): ["refined (x_star, level 1)"]}
    assert refinement_section(None) == ""
