"""sweeps.report.provenance: code versions per run group, and the warning when a store's runs span several."""

from sweeps.report.provenance import compute_cost, versions_by_group, versions_section


def record(delta, x_s, seed, version, status="done", wall_s=10.0, steps=1000):
    return {"delta": delta, "x_s": x_s, "seed": seed, "status": status, "code_version": version, "wall_s": wall_s,
            "particle_steps": steps}


def test_one_version_is_one_line():
    records = {str(k): record(0.73, 0.1, k, "0.1.0+gaaaa") for k in range(3)}
    records["f"] = record(0.73, 0.1, 3, "0.1.0+gbbbb", status="failed")  # failed runs made no result
    assert versions_section(records) == "- runs: all 3 done runs by granjam 0.1.0+gaaaa"


def test_several_versions_are_named_per_group():
    records = {"a": record(0.15, 0.1, 0, "0.1.0+gaaaa"), "b": record(0.15, 0.1, 1, "0.1.0+gbbbb.dirty"),
               "c": record(0.73, 0.4, 0, "0.1.0+gaaaa"), "d": record(0.73, 0.4, 1, "0.1.0+gaaaa")}
    assert versions_by_group(records) == {(0.15, 0.1): {"0.1.0+gaaaa": 1, "0.1.0+gbbbb.dirty": 1},
                                          (0.73, 0.4): {"0.1.0+gaaaa": 2}}
    text = versions_section(records)
    assert "**the done runs span 2 code versions** (0.1.0+gaaaa, 0.1.0+gbbbb.dirty)" in text
    assert "| 0.15 | 0.1 | 0.1.0+gaaaa (1), 0.1.0+gbbbb.dirty (1) |" in text
    assert "| 0.73 | 0.4 | 0.1.0+gaaaa (2) |" in text
    cost = compute_cost(records)
    # records without cpu_s (written before it) count their wall time, and say how many did
    assert cost["runs"] == 4 and cost["particle_steps"] == 4000 and cost["core_hours"] == 40.0 / 3600
    assert cost["wall_only"] == 4
    records["a"]["cpu_s"] = 4.0
    cost = compute_cost(records)
    assert cost["cpu_s"] == 34.0 and cost["wall_s"] == 40.0 and cost["wall_only"] == 3
