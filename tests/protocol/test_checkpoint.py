"""Checkpoints of every protocol: the typed record, its dict layout, resume bit for bit, determinism."""

import time

import numpy as np
import pytest
from protocol_runs import PROTOCOL_PARAMS, PROTOCOLS, QUASISTATIC, TINY, TINY_QS, assert_same_fine, assert_same_result

from granjam.params import RunParams
from granjam.protocol import FINE_VARS, SERIES_VARS, Checkpoint, run_protocol
from granjam.protocol.checkpoint import CONFIG_KEYS, KEYS, problem

PHASE = {"compress": 0, "load": 2, "unload": 3}


def _same_dicts(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key in a:
        x, y = np.asarray(a[key]), np.asarray(b[key])
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), key


@pytest.mark.parametrize("protocol", PROTOCOLS)
@pytest.mark.parametrize("where", ["compress", "load", "unload"])
def test_resume_from_checkpoint_is_bit_for_bit(runs, protocol, where):
    result, checkpoints = runs[protocol]
    candidates = [c for c in checkpoints if int(c["phase"]) == PHASE[where] and "inside/finished" not in c]
    assert candidates, where
    resumed = run_protocol(RunParams(**PROTOCOL_PARAMS[protocol]), resume=candidates[len(candidates) // 2])
    assert_same_result(result, resumed)
    assert_same_fine(result, resumed)
    if protocol in QUASISTATIC:
        assert resumed.stats["fire_steps"] == result.stats["fire_steps"]


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_same_params_twice_give_identical_arrays(runs, protocol):
    result, _ = runs[protocol]
    again = run_protocol(RunParams(**PROTOCOL_PARAMS[protocol]))
    assert_same_result(result, again)
    assert_same_fine(result, again)
    assert {k: v for k, v in again.stats.items() if k not in ("wall_s", "cpu_s")} == \
        {k: v for k, v in result.stats.items() if k not in ("wall_s", "cpu_s")}


@pytest.mark.parametrize("protocol", QUASISTATIC)
@pytest.mark.parametrize("where", ["first_minimisation", "loading", "unloading", "in_a_bisection"])
def test_a_checkpoint_inside_a_minimisation_resumes_bit_for_bit(runs, inside_checkpoints, protocol, where):
    """The minimisation at phi_0, one during loading (quasistatic_unload: the one at phi_max),
    one of an unloading interval and one after bisection points of the same interval (their
    end states come from the checkpoint: no FIRE step is taken twice)."""
    phase = {"first_minimisation": 0, "loading": 2, "unloading": 3, "in_a_bisection": 3}[where]
    candidates = [c for c in inside_checkpoints[protocol] if int(c["phase"]) == phase
                  and (int(c["inside/finished"]) > 0) == (where == "in_a_bisection")]
    assert candidates
    checkpoint = candidates[len(candidates) // 2]
    assert int(checkpoint["inside/now/fire_count"][0]) > 0  # part-way through a minimisation
    resumed = run_protocol(RunParams(**PROTOCOL_PARAMS[protocol]), resume=checkpoint)
    result = runs[protocol][0]
    assert_same_result(result, resumed)
    assert_same_fine(result, resumed)
    for key in ("fire_steps", "steps", "minimizations", "bisection_points", "fire_steps_longest",
                "phi_longest_minimization"):
        assert resumed.stats[key] == result.stats[key], key


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_resume_refuses_other_parameters(runs, protocol):
    _, checkpoints = runs[protocol]
    with pytest.raises(ValueError, match="^resume: "):
        run_protocol(RunParams(**{**PROTOCOL_PARAMS[protocol], "seed": 9}), resume=checkpoints[3])


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_to_dict_and_from_dict_round_trip(runs, inside_checkpoints, protocol):
    """Every checkpoint a run wrote reads back to the same record and writes back the same dict."""
    _, checkpoints = runs[protocol]
    for saved in checkpoints + inside_checkpoints.get(protocol, []):
        record = Checkpoint.from_dict(saved)
        _same_dicts(record.to_dict(), saved)
    assert any(Checkpoint.from_dict(c).previous is not None for c in checkpoints)
    if protocol in QUASISTATIC:
        inside = Checkpoint.from_dict(inside_checkpoints[protocol][-1]).inside
        assert inside is not None and inside.fire_count[0] > 0


def test_the_dict_layout_keeps_its_key_names(tiny_run):
    """The keys stores hold (sweeps.store.save_checkpoint's .npz): renaming one would orphan every
    checkpoint written before."""
    _, _, checkpoints = tiny_run
    saved = next(c for c in checkpoints if int(c["phase"]) == 3 and int(c["n_configs"]) > 0)
    expected = {"format", "code_version", "cpu_s", "qs_counts", "qs_longest", "previous_fractions", *KEYS,
                *(f"series/{v}" for v in SERIES_VARS), *(f"fine/{v}" for v in FINE_VARS),
                *(f"previous/{k}" for k in CONFIG_KEYS),
                *(f"config{c}/{k}" for c in range(int(saved["n_configs"])) for k in CONFIG_KEYS)}
    assert set(saved) == expected
    assert KEYS == ("params", "pos", "vel", "force", "radius", "species", "ids", "box_state", "counters", "phase",
                    "segment", "relax_time", "energy_in", "best_drop", "wall_s", "slow_intervals", "n_configs")


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_a_checkpoint_saved_by_the_store_resumes_bit_for_bit(runs, inside_checkpoints, protocol, tmp_path):
    """The .npz the sweep service writes (sweeps.store.save_checkpoint) and reads back resumes the run exactly."""
    from sweeps import store

    result, checkpoints = runs[protocol]
    chosen = [checkpoints[len(checkpoints) * 2 // 3]] + inside_checkpoints.get(protocol, [])[-1:]
    for i, saved in enumerate(chosen):
        run_id = f"run{i}"
        (tmp_path / "checkpoints").mkdir(exist_ok=True)
        store.save_checkpoint(tmp_path, run_id, saved)
        loaded = store.load_checkpoint(tmp_path, run_id)
        _same_dicts(loaded, saved)
        assert problem(loaded) == ""
        resumed = run_protocol(RunParams(**PROTOCOL_PARAMS[protocol]), resume=loaded)
        assert_same_result(result, resumed)
        assert_same_fine(result, resumed)


def test_problem_names_missing_keys_and_non_finite_state(tiny_run):
    _, _, checkpoints = tiny_run
    saved = dict(checkpoints[-1])
    assert problem(saved) == ""
    assert problem({k: v for k, v in saved.items() if k != "vel"}).startswith("misses 1 key(s): vel")
    broken = {**saved, "pos": saved["pos"].copy()}
    broken["pos"][0, 0] = np.nan
    assert problem(broken) == "pos holds 1 NaN or inf value(s)"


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


def test_checkpoints_of_older_quasistatic_runs_without_their_counts_resume(qs_run):
    """Checkpoints written before qs_counts / qs_longest were kept still resume (the counts restart)."""
    result, checkpoints = qs_run
    saved = next(c for c in checkpoints if int(c["phase"]) == 3)
    older = {k: v for k, v in saved.items() if k not in ("qs_counts", "qs_longest")}
    record = Checkpoint.from_dict(older)
    assert record.qs_counts is None and "qs_counts" not in record.to_dict()
    resumed = run_protocol(RunParams(**TINY_QS), resume=older)
    assert_same_result(result, resumed)
