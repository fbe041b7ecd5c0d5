"""Numerical stability on the hard cases: delta = 0.15, deep overlaps, high phi, bad steps."""

import dataclasses
import math

import numpy as np
import pytest

from granjam.engine import EngineError, Model, initial_forces, make_state, run
from granjam.params import ParameterError, RunParams, contact_time, pair_masses
from granjam.protocol import SimulationError, run_protocol

HARD = dict(n=1000, delta=0.15, x_s=0.1, seed=2, phi_ini=0.3, phi_0=0.62, phi_max=0.90, rate_compress=2e-2,
            rate_load=2e-2, rate_unload=1e-2, phi_step=0.01, relax_max_time=5.0, keep_every=0.05)


@pytest.mark.slow
def test_delta_015_compressed_to_phi_090_stays_finite_and_physical():
    result = run_protocol(RunParams(**HARD))
    ds = result.series
    assert all(np.all(np.isfinite(ds[v].values)) for v in ds.data_vars)
    top = ds.sel(branch="load", phi=0.90)
    # at phi = 0.9 the small particles are jammed too; the large ones (81 % of the box)
    # overlap by tens of percent of r_L, but no pair passes the protocol's overlap bound
    n_large, n_small = result.params.counts
    assert float(top.n_S) > 0.5 * n_small / 1000
    assert float(top.n_L) > 0.95 * n_large / 1000
    assert 0 < float(top.overlap_mean) < 0.3
    assert float(top.pressure) > 0
    # the virial pressure grows with phi on loading
    load = ds.sel(branch="load").pressure.values
    assert load[-1] > load[len(load) // 2] > 0


def test_deep_overlaps_and_large_velocities_at_placement():
    """Random placement at phi_ini = 0.3 (overlaps up to full coincidence) with v_ini = 5."""
    params = RunParams(**{**HARD, "n": 600, "delta": 0.41, "x_s": 0.3, "v_ini": 5.0, "phi_0": 0.5,
                          "phi_max": 0.6, "phi_step": 0.02})
    result = run_protocol(params)
    assert np.all(np.isfinite(result.series.kinetic_energy.values))
    assert result.stats["steps"] > 0


def test_too_large_time_step_is_refused_with_the_limit():
    t_c_ss = contact_time(pair_masses(0.15)["SS"])
    with pytest.raises(ParameterError) as err:
        RunParams(delta=0.15, x_s=0.1, dt_fraction=0.25)
    assert err.value.field == "dt_fraction"
    assert f"{0.1 * t_c_ss:.4g}" in str(err.value)


def test_non_finite_state_raises_engine_error_not_nan():
    """A NaN that appears mid-run (here injected) stops the engine instead of spreading."""
    rng = np.random.default_rng(0)
    box = (200 * 4.0 / 3.0 * math.pi / 0.6) ** (1 / 3)
    state = make_state(rng.uniform(0, box, (200, 3)), np.zeros((200, 3)), np.ones(200), box, Model(dt=0.09))
    initial_forces(state)
    run(state, 10)
    state.vel[17, 1] = np.nan
    with pytest.raises(EngineError, match="non-finite"):
        run(state, 10)


def test_unstable_protocol_run_stops_with_simulation_error():
    # bypass validation on purpose: dt_fraction 0.6 of t_c is what RunParams refuses
    params = RunParams(**{**HARD, "n": 600, "delta": 1.0, "x_s": 0.0, "phi_0": 0.6, "phi_max": 0.7,
                          "phi_step": 0.02})
    object.__setattr__(params, "dt_fraction", 0.6)
    with pytest.raises(SimulationError) as err:
        run_protocol(params)
    assert err.value.phase in ("compress", "relax", "load", "unload")
    assert math.isfinite(err.value.phi) and err.value.step > 0


def test_rerun_is_identical():
    params = RunParams(**{**HARD, "n": 600, "phi_max": 0.75, "phi_step": 0.02})
    a, b = run_protocol(params), run_protocol(params)
    for v in a.series.data_vars:
        np.testing.assert_array_equal(a.series[v].values, b.series[v].values)
    assert dataclasses.asdict(a.params) == dataclasses.asdict(b.params)


def test_decaying_velocities_never_become_subnormal():
    """Free particles under background damping: v -> 0 exponentially, but never through
    subnormal floats (6x slower arithmetic, measured on unjammed unloading)."""
    rng = np.random.default_rng(1)
    box = 30.0
    state = make_state(rng.uniform(0, box, (50, 3)), rng.normal(0, 1e-3, (50, 3)), np.full(50, 0.15), box,
                       Model(dt=0.05, gamma_b=0.2), species=np.ones(50, np.int8))
    initial_forces(state)
    tiny = np.finfo(np.float64).tiny
    # damping rate gamma_b / m = 14 per time unit: the speeds cross the subnormal range
    # (16 decades below tiny) within ~50 steps somewhere in these 3000; look every 10
    for _ in range(300):
        run(state, 10)
        v = np.abs(state.vel)
        assert np.all((v == 0.0) | (v >= tiny))
    assert np.all(state.vel == 0.0)
