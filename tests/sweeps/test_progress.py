"""sweeps.progress: the live display's ETA (the cost model's estimates, running runs, the measured speed)."""

import time

import pytest

from granjam.cost import makespan_s
from sweeps.estimate import hms, run_remaining_s
from sweeps.progress import Progress


def _progress(expected, workers=2):
    return Progress(total=len(expected), already_done=0, enabled=False, expected=expected, workers=workers)


def test_before_any_progress_the_eta_is_the_cost_models():
    expected = [("a", 100.0), ("b", 50.0), ("c", 30.0), ("d", 20.0)]
    display = _progress(expected)
    assert display.eta_s() == pytest.approx(makespan_s([100.0, 50.0, 30.0, 20.0], 2, "grid")) == 100.0
    assert "ETA 0:01:40" in display.line()


def test_a_run_without_a_cost_model_counts_as_the_mean_of_the_others():
    display = _progress([("a", 60.0), ("b", None), ("c", 20.0)], workers=1)
    assert display.eta_s() == pytest.approx(60.0 + 40.0 + 20.0)
    assert "ETA --" in _progress([("a", None), ("b", None)]).line()  # nothing to go on yet


def test_a_running_run_counts_for_what_it_still_needs_and_finished_runs_set_the_speed():
    display = _progress([("a", 100.0), ("b", 50.0), ("c", 30.0)])
    display.on_event(("topic", {"run_id": "a", "event": "start", "fraction": 0.0}))
    display.on_event(("topic", {"run_id": "a", "event": "progress", "fraction": 0.12}))
    display.started["a"] = time.monotonic() - 600.0  # it started 10 minutes ago: far past its estimate
    need = run_remaining_s(100.0, 0.12, 600.0)
    assert need == pytest.approx(600.0 / 0.12 * 0.88, rel=1e-3)
    assert display.eta_s() == pytest.approx(need, rel=1e-3)  # b and c run on the other worker meanwhile
    # b took twice its estimate: the queued run c is expected at that speed too
    display.on_event(("topic", {"run_id": "b", "event": "start", "fraction": 0.0}))
    display.finished("b", "done", {"wall_s": 100.0})
    display.finished("a", "done", {"wall_s": 200.0})  # a: 2x as well
    assert display.eta_s() == pytest.approx(2 * 30.0)
    assert "runs: 2 done, 0 running, 0 failed of 3" in display.line()


def test_hms_rounds_to_the_second_and_counts_hours_past_a_day():
    assert hms(0.4) == "0:00:00"
    assert hms(3599.6) == "1:00:00"
    assert hms(90061) == "25:01:01"
