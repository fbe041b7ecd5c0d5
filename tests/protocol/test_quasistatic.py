"""The quasi-static protocols: FIRE-minimised states on the phi grid, bisection, stops inside minimisations."""

import numpy as np
import pytest
from protocol_runs import TINY_QS, assert_same_result

from granjam.analysis.jamming import find_phi_j, sharpest_step
from granjam.engine.fire import OVERLAP_TOL
from granjam.params import ParameterError, RunParams
from granjam.protocol import SERIES_VARS, RunInterrupted, Schedule, SimulationError, quasistatic, run_protocol


def test_series_of_minimised_states(qs_run):
    result, _ = qs_run
    ds = result.series
    assert set(SERIES_VARS) <= set(ds.data_vars)
    np.testing.assert_array_equal(ds.phi.values, Schedule.of(result.params).phi)
    assert np.all(ds.kinetic_energy.values == 0.0)  # minimised states are at rest
    unload = ds.sel(branch="unload")
    jammed = unload.n_L.values > 0.5
    assert jammed.any() and (~jammed).any()
    # jammed states: contacts well above the round-off tolerance, positive pressure;
    # unjammed states: no contacts at all, zero pressure
    assert np.all(unload.overlap_mean.values[jammed] > 1e3 * OVERLAP_TOL)
    assert np.all(unload.pressure.values[jammed] > 0.0)
    assert np.all(unload.z.values[~jammed] < 0.1) and np.all(unload.pressure.values[~jammed] < 1e-12)
    # the pressure of a quasi-static packing grows monotonically above jamming
    p = unload.pressure.values[jammed]
    assert np.all(np.diff(p) > 0.0)


def test_stats_count_fire_steps_as_particle_steps(qs_run):
    result, _ = qs_run
    stats = result.stats
    assert stats["protocol"] == "quasistatic"
    assert stats["minimizations"] >= 2 * Schedule.of(result.params).intervals
    assert stats["fire_steps"] > stats["minimizations"]
    compress_steps = int(round((0.60 - 0.3) / (5e-3 * stats["dt"])))
    assert stats["steps"] == pytest.approx(compress_steps + stats["fire_steps"], abs=1)
    assert stats["particle_steps"] == stats["steps"] * 200


def test_stats_name_the_longest_minimisation_and_its_phi(qs_run, monkeypatch):
    seen, original = [], quasistatic.minimize

    def counted(state, *args, **kwargs):
        info = original(state, *args, **kwargs)
        seen.append((info.steps, state.phi))
        return info

    monkeypatch.setattr(quasistatic, "minimize", counted)
    stats = run_protocol(RunParams(**TINY_QS)).stats
    assert len(seen) == stats["minimizations"] and sum(s for s, _ in seen) == stats["fire_steps"]
    steps, phi = max(seen, key=lambda x: x[0])
    assert stats["fire_steps_longest"] == steps and stats["phi_longest_minimization"] == phi
    assert stats == qs_run[0].stats | {"wall_s": stats["wall_s"], "cpu_s": stats["cpu_s"]}  # timings vary


def test_bisection_places_the_jump_to_phi_resolution(qs_run):
    result, _ = qs_run
    fine = result.fine
    assert fine.attrs["resolution"] <= 1e-4
    assert result.stats["bisection_points"] >= 6  # 4e-3 -> 6.25e-5: six halvings
    unload = result.series.sel(branch="unload")
    jd = find_phi_j(unload.phi.values, unload.n_L.values, unload.n_S.values)
    where, spacing = sharpest_step(fine.phi.values, fine.n_L.values, around=jd.phi_j_L, window=8e-3)
    assert spacing <= 1e-4
    # the bracket holds the whole jump: jammed above it, unjammed below it
    phi, n_l = fine.phi.values, fine.n_L.values
    assert n_l[phi > where + spacing / 2].min() > 0.5
    assert n_l[phi < where - spacing / 2].max() < 0.5


def test_fire_step_cap_fails_the_run():
    with pytest.raises(SimulationError, match="max_steps = 3"):
        run_protocol(RunParams(**{**TINY_QS, "fire_max_steps": 3, "phi_0": 0.66, "phi_max": 0.70}))


def test_protocol_is_validated():
    with pytest.raises(ParameterError, match="^protocol: "):
        RunParams(protocol="fire")
    with pytest.raises(ParameterError, match="^fire_force_tol: "):
        RunParams(protocol="quasistatic", fire_force_tol=0.0)
    assert RunParams().protocol == "dynamic"
    assert RunParams(protocol="quasistatic").to_dict()["protocol"] == "quasistatic"


@pytest.mark.slow
def test_monodisperse_quasistatic_unloading_jams_near_0_64():
    """N = 500: phi_J from the quasi-static unloading branch lies in [0.62, 0.66]."""
    params = RunParams(n=500, delta=1.0, x_s=0.0, seed=1, phi_0=0.60, phi_max=0.68, rate_compress=2e-3,
                       phi_step=2e-3, protocol="quasistatic")
    result = run_protocol(params)
    unload = result.series.sel(branch="unload")
    jd = find_phi_j(unload.phi.values, unload.n_L.values, unload.n_S.values, n=500)
    assert jd.found_L and 0.62 <= jd.phi_j_L <= 0.66
    where, spacing = sharpest_step(result.fine.phi.values, result.fine.n_L.values, around=jd.phi_j_L, window=4e-3)
    assert 0.62 <= where <= 0.66 and spacing <= 1e-4


def test_a_step_cap_is_no_part_of_a_runs_identity():
    from sweeps.spec import run_id

    base = RunParams(**TINY_QS)
    assert run_id(RunParams(**{**TINY_QS, "fire_max_steps": 123})) == run_id(base)
    assert run_id(RunParams(**{**TINY_QS, "fire_force_tol": 1e-5})) != run_id(base)
    assert RunParams(**{**TINY_QS, "fire_max_steps": 123}).to_dict()["fire_max_steps"] == 123  # stored as run


def test_a_run_failed_at_its_step_cap_resumes_under_a_larger_cap_bit_for_bit(qs_run):
    checkpoints = []
    with pytest.raises(SimulationError, match="max_steps = 3000"):
        run_protocol(RunParams(**{**TINY_QS, "fire_max_steps": 3000}), checkpoint=checkpoints.append,
                     checkpoint_interval_s=0.0)
    assert int(checkpoints[-1]["phase"]) >= 2  # it failed during loading, not at its first minimisation
    resumed = run_protocol(RunParams(**TINY_QS), resume=checkpoints[-1])
    assert_same_result(qs_run[0], resumed)
    np.testing.assert_array_equal(qs_run[0].fine.n_L.values, resumed.fine.n_L.values)


def test_quasistatic_unload_loads_dynamically_and_unloads_minimised_states(qsu_run, qs_run):
    result, _ = qsu_run
    ds = result.series
    load, unload = ds.sel(branch="load"), ds.sel(branch="unload")
    # the load branch after phi_0 holds moving states of the dynamic loading, the whole
    # unload branch minimised ones (at rest), phi_max included
    assert np.all(load.kinetic_energy.values[1:] > 0.0)
    assert np.all(unload.kinetic_energy.values == 0.0)
    jammed = unload.n_L.values > 0.5
    assert jammed.any() and (~jammed).any()
    assert np.all(unload.pressure.values[~jammed] < 1e-12) and np.all(np.diff(unload.pressure.values[jammed]) > 0.0)
    stats = result.stats
    assert stats["protocol"] == "quasistatic_unload"
    intervals = Schedule.of(result.params).intervals
    # one minimisation at phi_0, one at phi_max, one per unloading interval, and the bisections
    assert stats["minimizations"] == 2 + intervals + stats["bisection_points"]
    load_steps = intervals * stats["steps_per_sample_load"]
    compress_steps = int(round((0.60 - 0.3) / (5e-3 * stats["dt"])))
    assert stats["steps"] == pytest.approx(compress_steps + load_steps + stats["fire_steps"], abs=1)
    assert stats["fire_steps"] < qs_run[0].stats["fire_steps"]  # no minimisation through the loading


def test_a_stop_inside_a_minimisation_is_prompt_and_the_run_resumes_bit_for_bit(qs_run, monkeypatch):
    """stop() is asked inside minimisations (every STOP_CHECK_FIRE_STEPS FIRE steps); a True
    there writes a checkpoint of the minimisation under way and raises RunInterrupted at
    once, and that checkpoint resumes to the uninterrupted result."""
    monkeypatch.setattr(quasistatic, "STOP_CHECK_FIRE_STEPS", 50)
    asked, checkpoints = [], []

    def stop():
        asked.append(1)
        return len(asked) == 40  # far into the run, past boundaries and minimisations

    with pytest.raises(RunInterrupted, match="inside a minimisation .*; checkpoint written") as err:
        run_protocol(RunParams(**TINY_QS), checkpoint=checkpoints.append, checkpoint_interval_s=1e9, stop=stop)
    assert err.value.phase in ("load", "unload") and "inside/now/fire_count" in checkpoints[-1]
    resumed = run_protocol(RunParams(**TINY_QS), resume=checkpoints[-1])
    assert_same_result(qs_run[0], resumed)
    assert resumed.stats["fire_steps"] == qs_run[0].stats["fire_steps"]
    assert resumed.stats["steps"] == qs_run[0].stats["steps"]


def test_a_run_resumed_inside_a_minimisation_checkpoints_inside_again(qs_run, inside_checkpoints, monkeypatch):
    """Stopped inside a minimisation, resumed, stopped inside a later pause of the same
    interval and resumed again: still the uninterrupted result."""
    monkeypatch.setattr(quasistatic, "STOP_CHECK_FIRE_STEPS", 200)
    first = next(c for c in inside_checkpoints["quasistatic"] if int(c["phase"]) == 3 and int(c["inside/finished"]) > 0)
    again, asked = [], []

    def stop():
        asked.append(1)
        return len(asked) == 3

    with pytest.raises(RunInterrupted, match="checkpoint written"):
        run_protocol(RunParams(**TINY_QS), resume=first, checkpoint=again.append, checkpoint_interval_s=1e9, stop=stop)
    assert "inside/finished" in again[-1]
    resumed = run_protocol(RunParams(**TINY_QS), resume=again[-1])
    assert_same_result(qs_run[0], resumed)
    assert resumed.stats["fire_steps"] == qs_run[0].stats["fire_steps"]


def test_a_run_failed_at_its_step_cap_inside_a_minimisation_resumes_there_under_a_larger_cap(qs_run, monkeypatch):
    monkeypatch.setattr(quasistatic, "STOP_CHECK_FIRE_STEPS", 200)
    checkpoints = []
    with pytest.raises(SimulationError, match="max_steps = 3000"):
        run_protocol(RunParams(**{**TINY_QS, "fire_max_steps": 3000}), checkpoint=checkpoints.append,
                     checkpoint_interval_s=0.0)
    last = checkpoints[-1]
    assert int(last["inside/now/fire_count"][0]) == 3000 - 3000 % 200  # the last pause before the cap
    resumed = run_protocol(RunParams(**TINY_QS), resume=last)
    assert_same_result(qs_run[0], resumed)
    assert resumed.stats["fire_steps"] == qs_run[0].stats["fire_steps"]

