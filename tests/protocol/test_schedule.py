"""The one schedule of a run: the protocols run it, the cost model prices it, the store lays it out."""

import itertools

import numpy as np
import pytest
from protocol_runs import PROTOCOLS

from granjam import cost
from granjam.params import ParameterError, RunParams
from granjam.protocol import Schedule
from granjam.protocol.schedule import CHUNK_STEPS, covering_indices, grid_indices, phi_grid, steps_per_sample


def _spread():
    """RunParams over several delta, x_s, phi_step, phi ranges, rates, refine and adaptive_speedup."""
    out = []
    for delta, x_s, step, (phi_0, phi_max), rate_load, rate_unload, refine, speedup in itertools.product(
            [0.15, 0.5, 1.0], [0.0, 0.3], [1e-3, 2e-3, 4e-3, 5e-3], [(0.6, 0.68), (0.55, 0.7), (0.601, 0.679)],
            [1e-3, 3e-3], [1e-4, 3e-4], [1, 4], [1.0, 4.0]):
        try:
            out.append(RunParams(n=3000, delta=delta, x_s=x_s if delta < 1.0 else 0.0, phi_0=phi_0, phi_max=phi_max,
                                 phi_step=step, rate_load=rate_load, rate_unload=rate_unload, refine=refine,
                                 adaptive_speedup=speedup))
        except ParameterError:
            pass
    return out


SPREAD = _spread()


def test_the_spread_is_wide():
    assert len(SPREAD) > 500
    assert len({(p.delta, p.phi_step, p.phi_0, p.refine, p.adaptive_speedup) for p in SPREAD}) > 100


@pytest.mark.parametrize("protocol", ["dynamic", "quasistatic_unload"])
def test_schedule_cost_model_and_store_agree_on_every_runs_grid(protocol):
    """Every run's Schedule.of(p).phi lies exactly (value for value) in the store's phi coordinate,
    and the cost model's step counts are the schedule's."""
    from sweeps import store

    points = [type("Point", (), {"params": p.replace(protocol=protocol)})() for p in SPREAD]
    for phi_step in sorted({p.phi_step for p in SPREAD}):
        mine = [q for q in points if q.params.phi_step == phi_step]
        store_phi = store.phi_grid(*store.spec_phi_range(mine, phi_step), phi_step)
        for q in mine:
            p, s = q.params, Schedule.of(q.params)
            assert np.isin(s.phi, store_phi).all(), p
            start = int(np.flatnonzero(store_phi == s.phi[0])[0])
            np.testing.assert_array_equal(store_phi[start:start + len(s.phi)], s.phi)
            assert cost.grid_intervals(p) == (float(s.phi[0]), s.intervals)
            assert cost.compress_steps(p) == s.compress_steps
            if protocol == "dynamic":
                steps = cost.dynamic_phase_steps(p)
                assert steps["compress"] == s.compress_steps and steps["load"] == s.intervals * s.load_steps
                if p.adaptive_speedup == 1.0:
                    assert steps["unload"] == s.intervals * s.unload_steps
                assert steps["relax"] % s.chunk_steps == 0 and steps["relax"] <= s.relax_chunks_max * s.chunk_steps
            else:
                assert cost.minimisations(p) == 2 + s.intervals


def test_schedule_of_the_spread_is_consistent():
    for p in SPREAD:
        s = Schedule.of(p)
        assert s.phi[0] >= p.phi_0 - 1e-12 and s.phi[-1] <= p.phi_max + 1e-12
        assert s.phi[0] - p.phi_step < p.phi_0 and s.phi[-1] + p.phi_step > p.phi_max
        np.testing.assert_allclose(np.diff(s.phi), p.phi_step, rtol=1e-6)
        assert s.unload_steps % p.refine == 0 and s.fast_steps % p.refine == 0
        assert s.fast_steps <= s.unload_steps
        assert s.load_steps == steps_per_sample(p.phi_step, p.rate_load, p.dt)
        assert s.chunk_steps == CHUNK_STEPS


def test_grid_points_snap_inward_and_the_store_range_outward():
    assert grid_indices(0.6, 0.68, 0.002) == (300, 340)  # 0.6 / 0.002 is 299.99999999999994
    assert covering_indices(0.6, 0.68, 0.002) == (300, 340)
    assert grid_indices(0.601, 0.679, 0.002) == (301, 339)
    assert covering_indices(0.601, 0.679, 0.002) == (300, 340)
    np.testing.assert_array_equal(phi_grid(300, 302, 0.002), [0.6, 0.602, 0.604])


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_every_field_of_the_schedule_is_what_the_run_reports(runs, protocol):
    """stats and series of a real run of each protocol against Schedule.of(params)."""
    result, _ = runs[protocol]
    p, stats, s = result.params, result.stats, Schedule.of(result.params)
    np.testing.assert_array_equal(result.series.phi.values, s.phi)
    assert (s.k_first, s.k_last) == grid_indices(p.phi_0, p.phi_max, p.phi_step)
    assert stats["unload_intervals"] == s.intervals
    assert stats["steps_per_sample_load"] == s.load_steps
    assert stats["steps_per_sample_unload"] == s.unload_steps
    assert stats["steps_per_sample_fast"] == s.fast_steps
    if protocol == "dynamic":
        relax_chunks = round(stats["relax_time"] / (s.chunk_steps * p.dt))
        assert 1 <= relax_chunks <= s.relax_chunks_max
        unload = stats["slow_intervals"] * s.unload_steps + (s.intervals - stats["slow_intervals"]) * s.fast_steps
        assert stats["steps"] == s.compress_steps + relax_chunks * s.chunk_steps + s.intervals * s.load_steps + unload
    else:
        load = s.intervals * s.load_steps if protocol == "quasistatic_unload" else 0
        assert stats["steps"] == s.compress_steps + load + stats["fire_steps"]
