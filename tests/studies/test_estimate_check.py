"""studies.estimate_check on the small faulty store: the dry-run's estimate against each done
run's CPU time, runs without a cost model kept apart, and the totals."""

import statistics

import pytest

from granjam.cost import CostModelError, estimate_run
from studies import estimate_check
from sweeps import store as _store


@pytest.fixture
def spec_file(tmp_path, faulty_spec):
    path = tmp_path / "packings.toml"
    path.write_text(faulty_spec)
    return path


def test_every_done_run_is_compared_with_its_estimate(faulty_store, spec_file):
    path, spec = faulty_store
    result = estimate_check.check(str(spec_file), str(path))
    rows = result["runs"]
    assert sorted((r["x_s"], r["seed"]) for r in rows) == [(0.1, 0), (0.1, 2), (0.3, 0), (0.3, 2)]  # seed 1 failed
    by_id = {p.run_id: p for p in spec.points()}
    records = _store.run_records(path)
    for row in rows:
        estimate, cpu_s = estimate_run(by_id[row["run_id"]].params).core_s, records[row["run_id"]]["cpu_s"]
        assert row["estimate_cpu_s"] == round(estimate, 1) and row["cpu_s"] == round(cpu_s, 1)
        assert cpu_s > 0 and row["ratio"] == round(estimate / cpu_s, 3)
    total = result["total"]
    assert total["runs"] == total["runs_with_model"] == 4
    assert total["cpu_h"] == pytest.approx(sum(r["cpu_s"] for r in rows) / 3600.0, abs=1e-4)
    assert total["estimate_cpu_h"] == pytest.approx(sum(r["estimate_cpu_s"] for r in rows) / 3600.0, abs=1e-4)


def test_a_run_without_a_cost_model_counts_in_the_cpu_time_not_in_the_comparison(faulty_store, spec_file,
                                                                                  monkeypatch):
    def estimate(params):
        if params.x_s == 0.3:
            raise CostModelError("no calibration near delta 0.73 at x_s 0.3")
        return estimate_run(params)

    monkeypatch.setattr(estimate_check, "estimate_run", estimate)
    result = estimate_check.check(str(spec_file), str(faulty_store[0]))
    unmodelled = [r for r in result["runs"] if r["x_s"] == 0.3]
    assert len(unmodelled) == 2 and all(r["estimate_cpu_s"] is None and r["ratio"] is None for r in unmodelled)
    total = result["total"]
    assert total["runs"] == 4 and total["runs_with_model"] == 2
    assert total["measured_cpu_h"] == pytest.approx(sum(r["cpu_s"] for r in result["runs"] if r["x_s"] == 0.1)
                                                    / 3600.0, abs=1e-4)
    modelled = [r["ratio"] for r in result["runs"] if r["x_s"] == 0.1]
    assert result["median_ratio"] == pytest.approx(statistics.median(modelled), abs=1e-3)
