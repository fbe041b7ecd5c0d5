"""RunParams.order_seed: the same start state, the particle arrays in another order inside the engine
(another origin of its locality sort; issue 32's minimiser path dependence); order_seed 0 leaves every
run and run id as it was."""

import numpy as np
import pytest
from protocol_runs import TINY_QS, assert_same_fine, assert_same_result

from granjam.params import RunParams
from granjam.protocol import run_protocol
from granjam.protocol.skeleton import engine_model, place, sort_shift
from sweeps.spec import run_id

#: run ids computed with the code before order_seed existed (base snapshot of issue 32), when
#: every protocol's fire_force_tol was 1e-6
IDS_BEFORE = {
    "a6bca69c5981a0ba": dict(n=1000, delta=0.15, x_s=0.2, seed=3, protocol="quasistatic_unload", fire_force_tol=1e-6),
    "e63ae5fbf7897bf5": dict(n=200, delta=0.5, x_s=0.3, seed=0),
}


@pytest.mark.parametrize("expected", sorted(IDS_BEFORE))
def test_order_seed_0_keeps_the_run_ids_made_before_it_and_k_gives_another(expected):
    params = RunParams(**IDS_BEFORE[expected])
    assert run_id(params) == expected
    assert run_id(params.replace(order_seed=0)) == expected
    assert "order_seed" not in params.to_dict() and "order_seed" not in params.identity()
    shuffled = {run_id(params.replace(order_seed=k)) for k in (1, 2, 3)}
    assert len(shuffled) == 3 and expected not in shuffled
    assert params.replace(order_seed=2).identity()["order_seed"] == 2
    assert RunParams.from_dict(params.replace(order_seed=2).to_dict()).order_seed == 2
    assert RunParams.from_dict(params.to_dict()) == params


def test_the_start_state_does_not_depend_on_the_order_seed():
    base = RunParams(n=300, delta=0.5, x_s=0.3, seed=4)
    placed = place(base)
    for k in (1, 7):
        for a, b in zip(place(base.replace(order_seed=k)), placed, strict=True):
            np.testing.assert_array_equal(a, b)


def test_order_seed_k_moves_the_sort_origin_within_one_cell_and_0_draws_nothing(monkeypatch):
    seeds = []
    default_rng = np.random.default_rng
    monkeypatch.setattr(np.random, "default_rng", lambda seed=None: seeds.append(seed) or default_rng(seed))
    base = RunParams(n=200, delta=0.5, x_s=0.3, seed=1)
    assert engine_model(base).sort_shift == (0.0, 0.0, 0.0) and sort_shift(0) == (0.0, 0.0, 0.0)
    assert seeds == []
    shifts = {k: engine_model(base.replace(order_seed=k)).sort_shift for k in (1, 2, 3)}
    assert seeds == [1, 2, 3]
    assert len(set(shifts.values())) == 3
    assert all(0.0 <= x < 1.0 for shift in shifts.values() for x in shift)
    assert shifts[2] == sort_shift(2) == tuple(default_rng(2).uniform(size=3))


@pytest.fixture(scope="module")
def shuffled_runs(qs_run):
    params = RunParams(**{**TINY_QS, "order_seed": 1})
    checkpoints = []
    first = run_protocol(params, checkpoint=checkpoints.append, checkpoint_interval_s=0.0)
    return qs_run[0], first, run_protocol(params), checkpoints


def test_a_shuffled_quasistatic_run_is_deterministic(shuffled_runs):
    _, first, second, _ = shuffled_runs
    assert_same_result(first, second)
    assert_same_fine(first, second)
    assert first.stats["fire_steps"] == second.stats["fire_steps"]
    assert first.params.order_seed == 1 and first.series.attrs["order_seed"] == 1


def test_a_shuffled_quasistatic_run_reaches_other_minima_than_the_placement_order(shuffled_runs):
    """Same start state, another summation order: FIRE's many steps carry the rounding apart."""
    unshuffled, shuffled, _, _ = shuffled_runs
    assert "order_seed" not in unshuffled.series.attrs  # default runs keep their attributes
    assert unshuffled.stats["fire_steps"] != shuffled.stats["fire_steps"]
    assert not np.array_equal(unshuffled.series["pressure"].values, shuffled.series["pressure"].values)


def test_a_shuffled_run_resumes_bit_for_bit_and_refuses_another_order(shuffled_runs):
    _, result, _, checkpoints = shuffled_runs
    saved = checkpoints[len(checkpoints) // 2]
    resumed = run_protocol(RunParams(**{**TINY_QS, "order_seed": 1}), resume=saved)
    assert_same_result(result, resumed)
    assert_same_fine(result, resumed)
    for other in (0, 2):
        with pytest.raises(ValueError, match="^resume: "):
            run_protocol(RunParams(**{**TINY_QS, "order_seed": other}), resume=saved)
