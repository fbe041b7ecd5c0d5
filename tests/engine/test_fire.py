"""FIRE 2.0 minimisation: analytic minima, unjammed and jammed packings, the step cap."""

import math

import numpy as np
import pytest

from granjam.analysis.lattices import fcc
from granjam.engine import integrate as it
from granjam.engine import make_state, rebuild_now
from granjam.engine.fire import FORCE_ROUNDOFF, OVERLAP_TOL, Fire, MinimizationError, minimize_packing
from granjam.engine.forces import add_elastic_forces, add_pair_forces
from granjam.engine.state import Model
from naive import contacts_brute_force, min_image

DT_MONO = 0.0909  # RunParams(delta=1).dt, t_c(LL) / 50


def naive_forces_and_energy(pos, radius, box):
    """Elastic forces kappa xi n_hat (kappa = 1) and energy sum xi^2 / 2 by brute force."""
    pair_i, pair_j, overlap = contacts_brute_force(pos, radius, box)
    force = np.zeros_like(pos)
    for i, j, xi in zip(pair_i, pair_j, overlap):
        d = min_image(pos[i] - pos[j], box)
        f = xi * d / np.linalg.norm(d)
        force[i] += f
        force[j] -= f
    return force, 0.5 * float(np.sum(overlap**2)), overlap


def test_two_overlapping_spheres_end_touching():
    pos = np.array([[5.0, 5.0, 5.0], [6.8, 5.1, 5.0]])
    out = minimize_packing(pos, np.ones(2), 10.0, dt=DT_MONO)
    _, energy, overlap = naive_forces_and_energy(out.pos, np.ones(2), 10.0)
    assert energy < 1e-20 and overlap.size == 0
    assert out.info.criterion == "no overlap"
    distance = np.linalg.norm(min_image(out.pos[0] - out.pos[1], 10.0))
    assert 2.0 <= distance < 2.1  # pushed apart along their axis only as far as contact (and one step)
    assert out.info.steps > 0


@pytest.mark.parametrize("compression", [0.002, 0.02])
def test_compressed_fcc_returns_to_its_analytic_energy(compression):
    """A perturbed uniformly compressed FCC crystal relaxes to the perfect lattice:
    12 contacts per particle, each at overlap 2r - a/sqrt(2), energy N * 12/2 * xi^2/2."""
    lattice = fcc(3, compression=compression)
    a = lattice.box / 3
    xi = 2.0 - a / math.sqrt(2.0)
    rng = np.random.default_rng(3)
    start = lattice.pos + rng.normal(0.0, 0.2 * xi, lattice.pos.shape)
    _, energy_start, _ = naive_forces_and_energy(np.mod(start, lattice.box), lattice.radius, lattice.box)
    out = minimize_packing(start, lattice.radius, lattice.box, dt=DT_MONO)
    force, energy, overlap = naive_forces_and_energy(out.pos, lattice.radius, lattice.box)
    analytic = lattice.n * 6 * 0.5 * xi**2
    assert energy_start > analytic * 1.01  # the perturbation had to be undone
    assert energy == pytest.approx(analytic, rel=1e-9)
    assert overlap.size == 6 * lattice.n
    np.testing.assert_allclose(overlap, xi, rtol=1e-5)
    assert out.info.criterion == "force balance"
    assert np.max(np.linalg.norm(force, axis=1)) <= 1e-6 * xi


@pytest.mark.parametrize("n_cells", [3, 5])
def test_a_crystal_jammed_at_round_off_overlaps_converges_by_force_balance(n_cells):
    """FCC at overlap 2e-9 r_L, just above OVERLAP_TOL: the exact minimum has no net force,
    but computed forces stay at a few eps kappa L (~4e-15 here), above force_tol x the mean
    contact force (2e-15). Without the round-off floor this hit the step cap (100 000 steps)."""
    xi = 2e-9
    lattice = fcc(n_cells, compression=xi / 2)
    rng = np.random.default_rng(3)
    start = lattice.pos + rng.normal(0.0, 0.2 * xi, lattice.pos.shape)
    out = minimize_packing(start, lattice.radius, lattice.box, dt=DT_MONO, fire=Fire(max_steps=100_000))
    force, energy, overlap = naive_forces_and_energy(out.pos, lattice.radius, lattice.box)
    assert out.info.criterion == "force balance"
    assert out.info.max_force > 1e-6 * out.info.mean_contact_force  # the relative rule alone is out of reach
    assert out.info.max_force <= FORCE_ROUNDOFF * lattice.box
    assert overlap.size == 6 * lattice.n
    np.testing.assert_allclose(overlap, xi, rtol=0.0, atol=FORCE_ROUNDOFF * lattice.box)  # overlaps: same round-off
    assert energy == pytest.approx(lattice.n * 6 * 0.5 * xi**2, rel=1e-5)


def test_random_packing_below_jamming_minimises_to_no_contacts(packing_factory):
    pos, _, radius, species, box = packing_factory(500, 0.5, 0.3, 0.5, 2)
    dt = 0.02 * math.pi / math.sqrt(1.0 / (4.0 / 3.0 * math.pi * 0.5**3 / 2.0))  # ~ t_c(SS) / 50
    out = minimize_packing(pos, radius, box, dt=dt, species=species)
    force, energy, overlap = naive_forces_and_energy(out.pos, radius, box)
    _, energy_start, _ = naive_forces_and_energy(pos, radius, box)
    assert energy_start > 1.0
    # zero up to round-off: no overlap above the stated tolerance, so no contacts are counted
    assert np.all(overlap <= OVERLAP_TOL) and energy / len(pos) < 1e-20
    assert np.max(np.linalg.norm(force, axis=1)) <= OVERLAP_TOL
    assert out.info.criterion == "no overlap"


def test_random_packing_above_jamming_balances_every_force(packing_factory):
    pos, _, radius, species, box = packing_factory(500, 1.0, 0.0, 0.70, 4)
    fire = Fire(force_tol=1e-7)
    out = minimize_packing(pos, radius, box, dt=DT_MONO, fire=fire)
    force, energy, overlap = naive_forces_and_energy(out.pos, radius, box)
    assert out.info.criterion == "force balance"
    assert energy > 1e-3 * len(pos)  # jammed: finite energy remains
    assert np.mean(overlap) > 1e3 * OVERLAP_TOL
    contacts_per_particle = 2 * overlap.size / len(pos)
    assert contacts_per_particle > 6.0  # isostatic or more (rattlers included in the mean)
    max_force = np.max(np.linalg.norm(force, axis=1))
    assert max_force <= 1.01e-7 * np.mean(overlap)  # brute-force check of the stated criterion
    np.testing.assert_allclose(out.force, force, atol=1e-12)


def test_minimisation_is_deterministic_bit_for_bit(packing_factory):
    pos, _, radius, species, box = packing_factory(300, 0.5, 0.3, 0.72, 7)
    dt = 0.02 * math.pi / math.sqrt(1.0 / (4.0 / 3.0 * math.pi * 0.5**3 / 2.0))
    a = minimize_packing(pos, radius, box, dt=dt, species=species)
    b = minimize_packing(pos, radius, box, dt=dt, species=species)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.force, b.force)
    assert a.info == b.info


@pytest.mark.parametrize("delta, x_s", [(0.15, 0.15), (1.0, 0.0)])
def test_elastic_kernel_is_the_pair_kernel_at_zero_damping_bit_for_bit(packing_factory, delta, x_s):
    """FIRE's forces (add_elastic_forces, which never reads the velocities) are those of
    the dynamics' kernel with gamma_n = 0, on moving particles, polydisperse and with the
    monodisperse shortcut; and they equal the brute-force spring forces."""
    pos, vel, radius, species, box = packing_factory(1000 if delta < 1 else 300, delta, x_s, 0.75, 3, v_scale=0.3)
    state = make_state(pos, vel, radius, box, Model(dt=0.01, gamma_n=0.0, gamma_b=0.0, skin=0.1), species=species,
                       box_max=box)
    rebuild_now(state)
    n_direct = state.pairs - state.image_pairs
    uniform = state.sim[it.UNIFORM_CONTACT]
    assert (uniform > 0.0) == (delta == 1.0)
    dashpot, elastic = np.zeros_like(state.pos), np.zeros_like(state.pos)
    add_pair_forces(state.pos, state.vel, state.radius, state.box, state.owner, state.neighbors, n_direct,
                    state.image_pairs, 1.0, 0.0, uniform, dashpot)
    add_elastic_forces(state.pos, state.radius, state.box, state.owner, state.neighbors, n_direct, state.image_pairs,
                       1.0, uniform, elastic)
    assert np.count_nonzero(elastic) > len(pos)
    np.testing.assert_array_equal(elastic, dashpot)
    brute, _, _ = naive_forces_and_energy(np.mod(state.pos, box), state.radius, box)
    np.testing.assert_allclose(elastic, brute, atol=1e-12)


def test_step_cap_raises(packing_factory):
    pos, _, radius, _, box = packing_factory(300, 1.0, 0.0, 0.70, 1)
    with pytest.raises(MinimizationError, match="max_steps = 50"):
        minimize_packing(pos, radius, box, dt=DT_MONO, fire=Fire(max_steps=50))


def test_fire_settings_are_validated():
    with pytest.raises(ValueError, match="force_tol"):
        Fire(force_tol=0.0)
    with pytest.raises(ValueError, match="max_steps"):
        Fire(max_steps=0)


def test_list_overflow_during_minimisation_changes_nothing(packing_factory):
    """The kernel reports a full Verlet list; the driver grows it and the result is the same."""
    from granjam.engine.fire import minimize
    from granjam.engine.state import Model, make_state

    pos, _, radius, species, box = packing_factory(300, 1.0, 0.0, 0.70, 5)
    model = Model(dt=DT_MONO, gamma_n=0.0, gamma_b=0.0)
    results = []
    for capacity in (None, 16):
        state = make_state(pos, np.zeros_like(pos), radius, box, model, species=species, box_max=box)
        if capacity is not None:
            state.neighbors = np.zeros(capacity, np.int64)
            state.owner = np.zeros(capacity, np.int64)
        info = minimize(state)
        assert state.neighbors.shape[0] > 300  # grown (or large enough from the start)
        results.append((info, state.in_caller_order(state.pos)))
    assert results[0][0] == results[1][0]
    np.testing.assert_array_equal(results[0][1], results[1][1])


def test_stop_checks_change_no_step_and_a_stop_interrupts(packing_factory):
    """should_stop() every 7 FIRE steps: the same minimum bit for bit as without it; True raises."""
    from granjam.engine.fire import MinimizationInterrupted, minimize
    from granjam.engine.state import Model, make_state

    pos, _, radius, species, box = packing_factory(300, 0.5, 0.3, 0.72, 7)
    dt = 0.02 * math.pi / math.sqrt(1.0 / (4.0 / 3.0 * math.pi * 0.5**3 / 2.0))
    model = Model(dt=dt, kappa=1.0, gamma_n=0.0, gamma_b=0.0, skin=0.1)

    def state():
        return make_state(pos, np.zeros_like(pos), radius, box, model, species=species, box_max=box)

    plain, checked = state(), state()
    calls = []
    info_plain = minimize(plain)
    info_checked = minimize(checked, Fire(stop_check_every=7), should_stop=lambda: calls.append(1) or False)
    assert info_plain.steps > 100 and len(calls) == info_plain.steps // 7
    assert info_checked == info_plain
    np.testing.assert_array_equal(checked.pos, plain.pos)
    asked = []

    def third_call():
        asked.append(1)
        return len(asked) == 3

    with pytest.raises(MinimizationInterrupted, match="after 21 FIRE steps"):
        minimize(state(), Fire(stop_check_every=7), should_stop=third_call)
    with pytest.raises(ValueError, match="stop_check_every"):
        Fire(stop_check_every=0)


def test_a_minimisation_resumed_from_a_pause_ends_bit_for_bit_as_the_uninterrupted_one(packing_factory):
    """on_pause copies the FIRE state and the engine arrays at the third pause; a fresh state
    with those arrays put back and minimize(..., resume=) reaches the same minimum in the
    same steps, under a raised step cap (the interrupted call's cap is below the total)."""
    from granjam.engine.fire import MinimizationInterrupted, minimize
    from granjam.engine.state import Model, make_state, restore_arrays, snapshot_arrays

    pos, _, radius, species, box = packing_factory(300, 0.5, 0.3, 0.72, 7)
    dt = 0.02 * math.pi / math.sqrt(1.0 / (4.0 / 3.0 * math.pi * 0.5**3 / 2.0))
    model = Model(dt=dt, kappa=1.0, gamma_n=0.0, gamma_b=0.0, skin=0.1)

    def state():
        return make_state(pos, np.zeros_like(pos), radius, box, model, species=species, box_max=box)

    plain = state()
    info_plain = minimize(plain)
    assert info_plain.steps > 30
    saved = {}

    def third_pause(params, count):
        saved["pauses"] = saved.get("pauses", 0) + 1
        if saved["pauses"] == 3:
            saved["fire"] = (params.copy(), count.copy())
            saved["arrays"] = snapshot_arrays(interrupted)
            return True
        return False

    interrupted = state()
    with pytest.raises(MinimizationInterrupted, match="after 21 FIRE steps"):
        minimize(interrupted, Fire(stop_check_every=7, max_steps=info_plain.steps - 1), on_pause=third_pause)
    resumed = state()
    restore_arrays(resumed, saved["arrays"])
    info = minimize(resumed, Fire(stop_check_every=5), on_pause=lambda params, count: False, resume=saved["fire"])
    assert info == info_plain
    np.testing.assert_array_equal(resumed.pos, plain.pos)
    np.testing.assert_array_equal(resumed.force, plain.force)
    np.testing.assert_array_equal(resumed.ids, plain.ids)
