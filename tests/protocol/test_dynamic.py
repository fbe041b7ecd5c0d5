"""The dynamic protocol: series layout, kept configurations, progress, safety stops, the jamming jump."""

import numpy as np
import pytest
from protocol_runs import TINY, assert_same_result

from granjam.params import ParameterError, RunParams
from granjam.protocol import SERIES_VARS, Schedule, SimulationError, run_protocol


def test_series_layout(tiny_run):
    result, _, _ = tiny_run
    ds = result.series
    grid = Schedule.of(result.params).phi
    assert list(ds.branch.values) == ["load", "unload"]
    np.testing.assert_array_equal(ds.phi.values, grid)
    assert set(SERIES_VARS) <= set(ds.data_vars)
    assert ds.sizes == {"branch": 2, "phi": len(grid)}
    assert np.all(np.isfinite(ds.n_L.values)) and np.all(np.isfinite(ds.q_all6.values))
    assert np.all((ds.n_L.values >= 0) & (ds.n_L.values <= 1))
    # with rattlers removed the fractions can only be lower
    assert np.all(ds.n_L_nr.values <= ds.n_L.values)
    assert result.stats["particle_steps"] == result.stats["steps"] * 200


def test_kept_configurations(tiny_run):
    result, _, _ = tiny_run
    labels = {c.label for c in result.configs}
    assert {"phi_max", "coarse", "jump_L", "below_jump_L"} <= labels
    for c in result.configs:
        assert c.pos.shape == (200, 3) and c.q6.shape == (200,)
        assert np.all((c.pos >= 0) & (c.pos < c.box))
        assert c.branch == "unload"
    jump = next(c for c in result.configs if c.label == "jump_L")
    below = next(c for c in result.configs if c.label == "below_jump_L")
    assert below.phi == pytest.approx(jump.phi - TINY["phi_step"])


def test_progress_reports_every_phase(tiny_run):
    _, calls, _ = tiny_run
    phases = [c[0] for c in calls]
    assert phases[0] == "compress" and phases[-1] == "unload"
    assert {"relax", "load"} <= set(phases)
    fractions = [c[2] for c in calls]
    assert fractions == sorted(fractions) and 0.0 <= fractions[0] and fractions[-1] <= 1.0


def test_another_seed_another_result(tiny_run):
    other = run_protocol(RunParams(**{**TINY, "seed": 6}))
    assert not np.array_equal(other.series.pressure.values, tiny_run[0].series.pressure.values)


def test_overlap_beyond_bound_stops_with_phase_step_and_phi():
    # the tiny run keeps overlaps up to ~0.19 r on the way up to 0.68; 0.8 takes them past 0.25
    params = RunParams(**{**TINY, "phi_max": 0.80, "overlap_limit": 0.25})
    with pytest.raises(SimulationError) as err:
        run_protocol(params)
    assert err.value.phase == "load"
    assert 0.68 < err.value.phi <= 0.80
    assert err.value.step > 0
    assert "overlap_limit" in str(err.value) and "phase 'load'" in str(err.value)


def test_too_few_particles_for_the_box_is_refused():
    with pytest.raises(ParameterError, match="^n: .*minimum-image"):
        RunParams(n=10, phi_0=0.6, phi_max=0.7)


def test_resume_is_bit_for_bit_for_a_bidisperse_run():
    """Radii differ: the box must not depend on the particle order (checkpoints are sorted)."""
    params = RunParams(n=200, delta=0.5, x_s=0.3, seed=0, rate_compress=1e-2, rate_load=5e-4, phi_step=0.01,
                       relax_max_time=20.0)
    saved = []
    reference = run_protocol(params, checkpoint=saved.append, checkpoint_interval_s=0.0)
    assert len(saved) > 10
    for state in saved[1::4]:
        assert_same_result(reference, run_protocol(params, resume=state))


def test_adaptive_unloading_runs_slow_near_the_transition_and_fast_away_from_it():
    """refine 4, adaptive_speedup 4: the slow intervals carry refine - 1 sub-samples each in the fine series."""
    params = RunParams(**{**TINY, "refine": 4, "adaptive_speedup": 4.0})
    result = run_protocol(params)
    stats, schedule = result.stats, Schedule.of(params)
    assert 0 < stats["slow_intervals"] < schedule.intervals
    assert result.fine.sizes["sample"] == schedule.intervals + 1 + 3 * stats["slow_intervals"]
    assert np.all(np.diff(result.fine.phi.values) < 0)


@pytest.mark.slow
def test_monodisperse_unloading_shows_the_jamming_jump():
    """N = 500: on unloading n_L rises from ~0 to ~1 between phi = 0.60 and 0.68 (phi_J ~ 0.64)."""
    params = RunParams(n=500, delta=1.0, x_s=0.0, seed=1, phi_0=0.58, phi_max=0.70, rate_compress=2e-3,
                       rate_load=2e-4, phi_step=2e-3, relax_max_time=200.0)
    unload = run_protocol(params).series.sel(branch="unload")
    n_large = unload.n_L
    assert float(n_large.sel(phi=slice(None, 0.60)).max()) < 0.05
    assert float(n_large.sel(phi=slice(0.68, None)).min()) > 0.95
    # one sharp rise: the largest single-sample increase is most of the jump
    rise = np.diff(n_large.values)
    phi_jump = float(unload.phi[int(np.argmax(rise)) + 1])
    assert 0.60 < phi_jump < 0.68
    assert rise.max() > 0.5
    # the pressure vanishes below the jump and grows above it
    assert float(unload.pressure.sel(phi=0.60)) < 1e-6 < float(unload.pressure.sel(phi=0.70))
