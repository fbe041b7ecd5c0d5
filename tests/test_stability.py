"""Numerical stability on the hard cases: delta = 0.15, deep overlaps, high phi, bad steps."""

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
    ds = result.series
    # every sample of both branches exists and is finite
    assert all(np.all(np.isfinite(ds[v].values)) for v in ds.data_vars)
    # the energy put in at placement, 1/2 sum m <v^2> = 1/2 M v_ini^2 for velocities uniform
    # in [-v_ini, v_ini]^3 (~6e3 here), is dissipated: 100x less is left at the first sample
    n_large, n_small = params.counts
    total_mass = 4.0 / 3.0 * math.pi * (n_large + n_small * params.delta**3)
    energy_in = 0.5 * total_mass * params.v_ini**2
    assert float(ds.kinetic_energy.sel(branch="load").isel(phi=0)) < 1e-2 * energy_in
    # and the packing is compressed on loading: the pressure rises from phi_0 to phi_max
    load = ds.pressure.sel(branch="load").values
    assert load[-1] > load[0] > 0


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
    e = err.value
    # the reported phase, phi and step agree with one another: compression runs from
    # phi_ini to phi_0, relaxation sits at phi_0, loading and unloading span [phi_0, phi_max]
    span = {"compress": (params.phi_ini, params.phi_0), "relax": (params.phi_0, params.phi_0)}
    low, high = span.get(e.phase, (params.phi_0, params.phi_max))
    assert low - 1e-9 <= e.phi <= high + 1e-9, (e.phase, e.phi)
    compress_steps = (params.phi_0 - params.phi_ini) / (params.rate_compress * params.dt)
    assert (e.step <= compress_steps + 1) if e.phase == "compress" else (e.step >= compress_steps - 1), (
        e.phase,
        e.step,
    )
    assert f"at step {e.step}" in str(e) and f"phase {e.phase!r}" in str(e)


def test_rerun_is_identical():
    params = RunParams(**{**HARD, "n": 600, "phi_max": 0.75, "phi_step": 0.02})
    a, b = run_protocol(params), run_protocol(params)
    for v in a.series.data_vars:
        np.testing.assert_array_equal(a.series[v].values, b.series[v].values)
    for key in ("steps", "rebuilds", "particle_steps"):
        assert a.stats[key] == b.stats[key], key
    assert [(c.label, c.phi) for c in a.configs] == [(c.label, c.phi) for c in b.configs]
    for ca, cb in zip(a.configs, b.configs):
        np.testing.assert_array_equal(ca.pos, cb.pos)
        np.testing.assert_array_equal(ca.q6, cb.q6)
    for v in a.fine.data_vars:
        np.testing.assert_array_equal(a.fine[v].values, b.fine[v].values)
    # a different seed is a different packing (the comparison above can fail)
    c = run_protocol(params.replace(seed=params.seed + 1))
    assert not np.array_equal(a.series.pressure.values, c.series.pressure.values)


def test_decaying_velocities_never_become_subnormal():
    """Free particles under background damping: v -> 0 exponentially, but never through
    subnormal floats (3.7x slower steps on an unjammed packing: studies/bench_subnormal.py)."""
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
