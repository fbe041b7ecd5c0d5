"""The quasi-static protocol: FIRE-minimised states on the phi grid, bisection, resume."""

import numpy as np
import pytest

from granjam.analysis.jamming import find_phi_j, sharpest_step
from granjam.engine.fire import OVERLAP_TOL
from granjam.params import ParameterError, RunParams
from granjam.protocol import SERIES_VARS, SimulationError, phi_grid, run_protocol
from test_protocol import assert_same_result

TINY_QS = dict(n=200, delta=1.0, x_s=0.0, seed=5, phi_0=0.60, phi_max=0.68, rate_compress=5e-3, phi_step=4e-3,
               keep_every=0.02, protocol="quasistatic")


@pytest.fixture(scope="module")
def qs_run():
    checkpoints = []
    result = run_protocol(RunParams(**TINY_QS), checkpoint=checkpoints.append, checkpoint_interval_s=0.0)
    return result, checkpoints


def test_series_of_minimised_states(qs_run):
    result, _ = qs_run
    ds = result.series
    assert set(SERIES_VARS) <= set(ds.data_vars)
    np.testing.assert_array_equal(ds.phi.values, phi_grid(result.params))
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
    assert stats["minimizations"] >= 2 * (len(phi_grid(result.params)) - 1)
    assert stats["fire_steps"] > stats["minimizations"]
    compress_steps = int(round((0.60 - 0.3) / (5e-3 * stats["dt"])))
    assert stats["steps"] == pytest.approx(compress_steps + stats["fire_steps"], abs=1)
    assert stats["particle_steps"] == stats["steps"] * 200


def test_stats_name_the_longest_minimisation_and_its_phi(qs_run, monkeypatch):
    import granjam.protocol as protocol

    seen, original = [], protocol.minimize

    def counted(state, *args, **kwargs):
        info = original(state, *args, **kwargs)
        seen.append((info.steps, state.phi))
        return info

    monkeypatch.setattr(protocol, "minimize", counted)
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


def test_quasistatic_run_is_deterministic(qs_run):
    again = run_protocol(RunParams(**TINY_QS))
    assert_same_result(qs_run[0], again)
    np.testing.assert_array_equal(qs_run[0].fine.n_L.values, again.fine.n_L.values)


@pytest.mark.parametrize("phase", [2, 3])
def test_quasistatic_resume_is_bit_for_bit(qs_run, phase):
    result, checkpoints = qs_run
    candidates = [c for c in checkpoints if int(c["phase"]) == phase]
    assert candidates
    resumed = run_protocol(RunParams(**TINY_QS), resume=candidates[len(candidates) // 2])
    assert_same_result(result, resumed)
    np.testing.assert_array_equal(result.fine.phi.values, resumed.fine.phi.values)
    np.testing.assert_array_equal(result.fine.n_L.values, resumed.fine.n_L.values)
    assert resumed.stats["fire_steps"] == result.stats["fire_steps"]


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


TINY_QSU = {**TINY_QS, "protocol": "quasistatic_unload", "rate_load": 1e-3}


@pytest.fixture(scope="module")
def qsu_run():
    checkpoints = []
    result = run_protocol(RunParams(**TINY_QSU), checkpoint=checkpoints.append, checkpoint_interval_s=0.0)
    return result, checkpoints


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
    intervals = len(phi_grid(result.params)) - 1
    # one minimisation at phi_0, one at phi_max, one per unloading interval, and the bisections
    assert stats["minimizations"] == 2 + intervals + stats["bisection_points"]
    load_steps = intervals * stats["steps_per_sample_load"]
    compress_steps = int(round((0.60 - 0.3) / (5e-3 * stats["dt"])))
    assert stats["steps"] == pytest.approx(compress_steps + load_steps + stats["fire_steps"], abs=1)
    assert stats["fire_steps"] < qs_run[0].stats["fire_steps"]  # no minimisation through the loading


@pytest.mark.parametrize("phase", [2, 3])
def test_quasistatic_unload_resume_is_bit_for_bit(qsu_run, phase):
    result, checkpoints = qsu_run
    candidates = [c for c in checkpoints if int(c["phase"]) == phase]
    assert candidates
    resumed = run_protocol(RunParams(**TINY_QSU), resume=candidates[len(candidates) // 2])
    assert_same_result(result, resumed)
    np.testing.assert_array_equal(result.fine.n_L.values, resumed.fine.n_L.values)


def test_a_stop_inside_a_minimisation_is_prompt_and_the_run_resumes_bit_for_bit(qs_run, monkeypatch):
    """stop() is asked inside minimisations (every STOP_CHECK_FIRE_STEPS FIRE steps); a True
    there writes a checkpoint of the minimisation under way and raises RunInterrupted at
    once, and that checkpoint resumes to the uninterrupted result."""
    import granjam.protocol as protocol

    monkeypatch.setattr(protocol, "STOP_CHECK_FIRE_STEPS", 50)
    asked, checkpoints = [], []

    def stop():
        asked.append(1)
        return len(asked) == 40  # far into the run, past boundaries and minimisations

    with pytest.raises(protocol.RunInterrupted, match="inside a minimisation .*; checkpoint written") as err:
        run_protocol(RunParams(**TINY_QS), checkpoint=checkpoints.append, checkpoint_interval_s=1e9, stop=stop)
    assert err.value.phase in ("load", "unload") and "inside/now/fire_count" in checkpoints[-1]
    resumed = run_protocol(RunParams(**TINY_QS), resume=checkpoints[-1])
    assert_same_result(qs_run[0], resumed)
    assert resumed.stats["fire_steps"] == qs_run[0].stats["fire_steps"]
    assert resumed.stats["steps"] == qs_run[0].stats["steps"]


@pytest.fixture(scope="module")
def inside_checkpoints():
    """Every checkpoint of TINY_QS with one due at each pause (every 200 FIRE steps)."""
    import granjam.protocol as protocol

    saved, protocol.STOP_CHECK_FIRE_STEPS = protocol.STOP_CHECK_FIRE_STEPS, 200
    try:
        checkpoints = []
        run_protocol(RunParams(**TINY_QS), checkpoint=checkpoints.append, checkpoint_interval_s=0.0)
    finally:
        protocol.STOP_CHECK_FIRE_STEPS = saved
    return [c for c in checkpoints if "inside/finished" in c]


@pytest.mark.parametrize("where", ["first_minimisation", "loading", "unloading", "in_a_bisection"])
def test_a_checkpoint_inside_a_minimisation_resumes_bit_for_bit(qs_run, inside_checkpoints, where):
    """The minimisation at phi_0, one during quasi-static loading, one of an unloading
    interval and one after bisection points of the same interval (their end states come
    from the checkpoint: no FIRE step is taken twice)."""
    phase = {"first_minimisation": 0, "loading": 2, "unloading": 3, "in_a_bisection": 3}[where]
    candidates = [c for c in inside_checkpoints if int(c["phase"]) == phase
                  and (int(c["inside/finished"]) > 0) == (where == "in_a_bisection")]
    assert candidates
    checkpoint = candidates[len(candidates) // 2]
    assert int(checkpoint["inside/now/fire_count"][0]) > 0  # part-way through a minimisation
    resumed = run_protocol(RunParams(**TINY_QS), resume=checkpoint)
    result = qs_run[0]
    assert_same_result(result, resumed)
    np.testing.assert_array_equal(result.fine.phi.values, resumed.fine.phi.values)
    np.testing.assert_array_equal(result.fine.n_S.values, resumed.fine.n_S.values)
    for key in ("fire_steps", "steps", "minimizations", "bisection_points", "fire_steps_longest", "phi_longest_minimization"):
        assert resumed.stats[key] == result.stats[key], key


def test_a_run_resumed_inside_a_minimisation_checkpoints_inside_again(qs_run, inside_checkpoints, monkeypatch):
    """Stopped inside a minimisation, resumed, stopped inside a later pause of the same
    interval and resumed again: still the uninterrupted result."""
    import granjam.protocol as protocol

    monkeypatch.setattr(protocol, "STOP_CHECK_FIRE_STEPS", 200)
    first = next(c for c in inside_checkpoints if int(c["phase"]) == 3 and int(c["inside/finished"]) > 0)
    again, asked = [], []

    def stop():
        asked.append(1)
        return len(asked) == 3

    with pytest.raises(protocol.RunInterrupted, match="checkpoint written"):
        run_protocol(RunParams(**TINY_QS), resume=first, checkpoint=again.append, checkpoint_interval_s=1e9, stop=stop)
    assert "inside/finished" in again[-1]
    resumed = run_protocol(RunParams(**TINY_QS), resume=again[-1])
    assert_same_result(qs_run[0], resumed)
    assert resumed.stats["fire_steps"] == qs_run[0].stats["fire_steps"]


def test_a_run_failed_at_its_step_cap_inside_a_minimisation_resumes_there_under_a_larger_cap(qs_run, monkeypatch):
    import granjam.protocol as protocol

    monkeypatch.setattr(protocol, "STOP_CHECK_FIRE_STEPS", 200)
    checkpoints = []
    with pytest.raises(SimulationError, match="max_steps = 3000"):
        run_protocol(RunParams(**{**TINY_QS, "fire_max_steps": 3000}), checkpoint=checkpoints.append,
                     checkpoint_interval_s=0.0)
    last = checkpoints[-1]
    assert int(last["inside/now/fire_count"][0]) == 3000 - 3000 % 200  # the last pause before the cap
    resumed = run_protocol(RunParams(**TINY_QS), resume=last)
    assert_same_result(qs_run[0], resumed)
    assert resumed.stats["fire_steps"] == qs_run[0].stats["fire_steps"]
