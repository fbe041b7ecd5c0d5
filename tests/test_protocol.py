"""The compression protocol: determinism, checkpoints, safety stops, the jamming jump."""

import time

import numpy as np
import pytest

from granjam.params import ParameterError, RunParams
from granjam.protocol import SERIES_VARS, SimulationError, phi_grid, run_protocol

TINY = dict(n=200, delta=1.0, x_s=0.0, seed=5, phi_0=0.60, phi_max=0.68, rate_compress=5e-3, rate_load=1e-3,
            rate_unload=2e-4, phi_step=4e-3, relax_max_time=100.0, keep_every=0.02)


@pytest.fixture(scope="module")
def tiny_run():
    calls = []
    checkpoints = []
    result = run_protocol(RunParams(**TINY), progress=lambda *a: calls.append(a), checkpoint=checkpoints.append,
                          checkpoint_interval_s=0.0)
    return result, calls, checkpoints


def assert_same_result(a, b):
    for v in SERIES_VARS:
        np.testing.assert_array_equal(a.series[v].values, b.series[v].values, err_msg=v)
    assert [(c.label, c.phi) for c in a.configs] == [(c.label, c.phi) for c in b.configs]
    for ca, cb in zip(a.configs, b.configs):
        np.testing.assert_array_equal(ca.pos, cb.pos)
        np.testing.assert_array_equal(ca.q6, cb.q6)
    assert a.stats["steps"] == b.stats["steps"]


def test_series_layout(tiny_run):
    result, _, _ = tiny_run
    ds = result.series
    assert list(ds.branch.values) == ["load", "unload"]
    np.testing.assert_array_equal(ds.phi.values, phi_grid(result.params))
    assert set(SERIES_VARS) <= set(ds.data_vars)
    assert ds.sizes == {"branch": 2, "phi": len(phi_grid(result.params))}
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


def test_same_seed_same_result_bit_for_bit(tiny_run):
    again = run_protocol(RunParams(**TINY))
    assert_same_result(tiny_run[0], again)
    other = run_protocol(RunParams(**{**TINY, "seed": 6}))
    assert not np.array_equal(other.series.pressure.values, tiny_run[0].series.pressure.values)


@pytest.mark.parametrize("where", ["compress", "load", "unload"])
def test_resume_from_checkpoint_is_bit_for_bit(tiny_run, where):
    result, _, checkpoints = tiny_run
    phases = {"compress": 0, "load": 2, "unload": 3}
    candidates = [c for c in checkpoints if int(c["phase"]) == phases[where]]
    assert candidates, where
    saved = candidates[len(candidates) // 2]
    resumed = run_protocol(RunParams(**TINY), resume=saved)
    assert_same_result(result, resumed)


def test_resume_from_a_checkpoint_with_the_older_counter_layout(tiny_run):
    """Checkpoints written before the list counted its image pairs hold 5 counter slots;
    the missing one is the rebuilt list's, and the resumed run is the same."""
    from granjam.engine import integrate

    result, _, checkpoints = tiny_run
    saved = dict(next(c for c in checkpoints if int(c["phase"]) == 3))
    assert saved["counters"].shape == (integrate.N_COUNTERS,) and integrate.IMAGE_PAIRS == 5
    saved["counters"] = saved["counters"][:5].copy()
    assert_same_result(result, run_protocol(RunParams(**TINY), resume=saved))


def test_cpu_time_counts_the_earlier_attempts_through_the_checkpoint(tiny_run):
    """stats cpu_s is the CPU time of the thread that ran the protocol: a resumed run adds its own to the
    checkpoint's cpu_s; a checkpoint written before cpu_s was kept counts its wall_s instead (an upper bound)."""
    result, _, checkpoints = tiny_run
    assert 0 < result.stats["cpu_s"] <= result.stats["wall_s"] * 1.05
    saved = next(c for c in checkpoints if int(c["phase"]) == 3)
    assert 0 < float(saved["cpu_s"]) <= float(saved["wall_s"]) * 1.05
    t0 = time.thread_time()
    resumed = run_protocol(RunParams(**TINY), resume=saved)
    own = time.thread_time() - t0
    assert float(saved["cpu_s"]) < resumed.stats["cpu_s"] <= float(saved["cpu_s"]) + own
    older = {k: v for k, v in saved.items() if k != "cpu_s"}
    assert run_protocol(RunParams(**TINY), resume=older).stats["cpu_s"] > float(saved["wall_s"])


def test_resume_refuses_other_parameters(tiny_run):
    _, _, checkpoints = tiny_run
    with pytest.raises(ValueError, match="resume"):
        run_protocol(RunParams(**{**TINY, "seed": 9}), resume=checkpoints[3])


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
