"""Model.sort_shift: another origin of the locality sort orders the arrays otherwise and changes
nothing physical (RunParams.order_seed's mechanism, docs/studies/path-dependence.md)."""

import numpy as np
import pytest

from granjam.engine import Model, make_state, rebuild_now
from granjam.engine import state as engine_state
from granjam.engine.integrate import N_SIM, SORT_SHIFT, SORT_WIDTH
from granjam.engine.state import contacts, energies_and_pressure

SHIFT = (0.37, 0.81, 0.05)


def _state(packing_factory, shift, delta=0.15, x_s=0.2, n=800, phi=0.55, seed=3):
    pos, vel, radius, species, box = packing_factory(n, delta, x_s, phi, seed, v_scale=0.01)
    model = Model(dt=0.01, gamma_n=0.0, gamma_b=0.0, skin=0.1, sort_shift=shift)
    return make_state(pos, vel, radius, box, model, species=species)


def _caller_pairs(state):
    i, j, overlap = contacts(state)
    a, b = state.ids[i], state.ids[j]
    return {(min(x, y), max(x, y)) for x, y in zip(a, b, strict=True)}


def test_another_origin_reorders_the_arrays_but_not_the_contacts_or_forces(packing_factory):
    base, shifted = _state(packing_factory, (0.0, 0.0, 0.0)), _state(packing_factory, SHIFT)
    rebuild_now(base)
    rebuild_now(shifted)
    assert not np.array_equal(base.ids, shifted.ids)  # another array order
    np.testing.assert_array_equal(base.in_caller_order(base.pos), shifted.in_caller_order(shifted.pos))
    assert _caller_pairs(base) == _caller_pairs(shifted)
    e_base = energies_and_pressure(base, *contacts(base)[:2])
    e_shift = energies_and_pressure(shifted, *contacts(shifted)[:2])
    assert e_shift["elastic_energy"] == pytest.approx(e_base["elastic_energy"], rel=1e-12)


def test_the_shift_in_the_kernels_is_the_fraction_of_the_sort_cell(packing_factory):
    state = _state(packing_factory, SHIFT)
    width = state.sim[SORT_WIDTH]
    np.testing.assert_array_equal(state.sim[SORT_SHIFT:SORT_SHIFT + 3], np.array(SHIFT) * width)
    assert np.all(_state(packing_factory, (0.0, 0.0, 0.0)).sim[SORT_SHIFT:SORT_SHIFT + 3] == 0.0)


@pytest.mark.parametrize("bad", [(1.0, 0.0, 0.0), (-0.1, 0.0, 0.0), (0.5, 0.5), (0.1, float("nan"), 0.2)])
def test_a_shift_outside_the_cell_is_refused(bad):
    with pytest.raises(ValueError, match="^sort_shift: "):
        Model(dt=0.01, sort_shift=bad)


def test_a_snapshot_without_the_shift_slots_takes_the_states_own(packing_factory):
    """Snapshots written before the slots existed hold 11 sim values: the rest comes from the model."""
    state = _state(packing_factory, SHIFT)
    saved = engine_state.snapshot_arrays(state)
    saved["sim"] = saved["sim"][:SORT_SHIFT]
    engine_state.restore_arrays(state, saved)
    assert state.sim.shape == (N_SIM,)
    np.testing.assert_array_equal(state.sim[SORT_SHIFT:], np.array(SHIFT) * state.sim[SORT_WIDTH])
