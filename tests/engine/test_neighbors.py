"""The Verlet list and the contacts it yields equal the brute-force all-pairs result."""

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from granjam.engine import Model, make_state, rebuild_now
from granjam.engine.state import contacts


def brute_pairs(pos, radius, box, extra):
    d = pos[:, None, :] - pos[None, :, :]
    d -= box * np.rint(d / box)
    dist = np.sqrt((d**2).sum(-1))
    cut = radius[:, None] + radius[None, :] + extra
    i, j = np.nonzero(np.triu(dist < cut, 1))
    return set(zip(i.tolist(), j.tolist()))


def list_pairs(state):
    owner, neighbor = state.listed_pairs()
    out = {(min(a, b), max(a, b)) for a, b in zip(state.ids[owner].tolist(), state.ids[neighbor].tolist())}
    assert len(out) == len(owner)  # every pair once
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(delta=st.sampled_from([0.15, 0.41, 0.73, 1.0]), x_s=st.sampled_from([0.1, 0.4, 0.8]),
       phi=st.floats(0.3, 0.8), seed=st.integers(0, 2**31), skin=st.sampled_from([0.02, 0.1, 0.3]),
       edge=st.booleans())
def test_list_and_contacts_equal_brute_force(packing_factory, delta, x_s, phi, seed, skin, edge):
    n = 1500 if delta < 0.2 else 300  # enough large particles for a box above the minimum-image limit
    pos, vel, radius, species, box = packing_factory(n, delta, x_s, phi, seed)
    assume(box > 2 * (2 * radius.max() + skin))  # the minimum-image limit make_state enforces
    if edge:
        # push a third of the particles onto the faces so that many pairs cross the boundary
        rng = np.random.default_rng(seed)
        k = len(pos) // 3
        pos[:k, rng.integers(0, 3)] = rng.choice([0.0, box * (1 - 1e-12), box, -1e-9], k)
    state = make_state(pos, vel, radius, box, Model(dt=0.01, skin=skin), species=species)
    rebuild_now(state)
    wrapped = np.mod(pos, box)
    assert list_pairs(state) == brute_pairs(wrapped, radius, box, skin)
    if edge:
        assert state.image_pairs > 0
    pair_i, pair_j, overlap = contacts(state)
    found = {(min(state.ids[a], state.ids[b]), max(state.ids[a], state.ids[b])) for a, b in zip(pair_i, pair_j)}
    assert found == brute_pairs(wrapped, radius, box, 0.0)
    r = state.radius
    d = state.pos[pair_i] - state.pos[pair_j]
    d -= box * np.rint(d / box)
    np.testing.assert_allclose(overlap, r[pair_i] + r[pair_j] - np.linalg.norm(d, axis=1), rtol=0, atol=1e-12)


def brute_forces(pos, vel, radius, box, kappa, gamma_n, gamma_b):
    """All-pairs spring-dashpot forces with numpy's minimum image (forces module docstring)."""
    d = pos[:, None, :] - pos[None, :, :]
    d -= box * np.rint(d / box)
    r = np.sqrt((d**2).sum(-1))
    np.fill_diagonal(r, 1.0)
    xi = radius[:, None] + radius[None, :] - r
    np.fill_diagonal(xi, -1.0)  # no self-contact
    v_n = ((vel[:, None, :] - vel[None, :, :]) * d).sum(-1) / r
    f = np.where(xi > 0, (kappa * xi - gamma_n * v_n) / r, 0.0)
    return (f[:, :, None] * d).sum(1) - gamma_b * vel


@given(dphi=st.sampled_from([3e-5, -3e-5]), delta=st.sampled_from([0.15, 1.0]), seed=st.integers(0, 2**31))
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_list_stays_valid_under_compression_and_expansion(packing_factory, dphi, delta, seed):
    """After many steps with a changing box, no contact is missing from the list, every
    direct pair's plain difference is still its minimum image, and the engine's forces
    (with the monodisperse constant contact distance where delta = 1) equal the all-pairs ones."""
    from granjam.engine import initial_forces, run
    from granjam.engine import integrate as it
    from granjam.engine.forces import add_pair_forces

    pos, vel, radius, species, box = packing_factory(400, delta, 0.1, 0.55, seed=seed, v_scale=0.3)
    model = Model(dt=0.005, skin=0.05)
    state = make_state(pos, vel, radius, box, model, species=species)
    assert state.sim[it.UNIFORM_CONTACT] == (2.0 * radius.max() if delta == 1.0 else 0.0)
    initial_forces(state)
    phi0 = state.phi
    for chunk in range(10):
        run(state, 200, phi_start=phi0, dphi=dphi, first=200 * chunk)
        wrapped = np.mod(state.pos, state.box)
        truth = brute_pairs(wrapped, state.radius, state.box, 0.0)
        owner, neighbor = state.listed_pairs()
        assert truth <= {(min(i, j), max(i, j)) for i, j in zip(owner.tolist(), neighbor.tolist())}
        direct = state.pairs - state.image_pairs
        raw = state.pos[state.owner[:direct]] - state.pos[state.neighbors[:direct]]
        assert np.all(np.abs(raw) < 0.5 * state.box)
        force = -model.gamma_b * state.vel
        add_pair_forces(state.pos, state.vel, state.radius, state.box, state.owner, state.neighbors, direct,
                        state.image_pairs, model.kappa, model.gamma_n, state.sim[it.UNIFORM_CONTACT], force)
        expected = brute_forces(state.pos, state.vel, state.radius, state.box, model.kappa, model.gamma_n,
                                model.gamma_b)
        np.testing.assert_allclose(force, expected, rtol=0, atol=1e-10 * np.abs(expected).max())
    assert state.image_pairs > 0
    assert abs(state.phi - (phi0 + 2000 * dphi)) < 1e-12


def test_default_species_use_the_package_rule():
    """make_state without species infers them with params.species_from_radius: radii that
    differ from the largest by round-off are large, not a third kind of small."""
    radius = np.array([1.0, 1.0 - 1e-13, 0.15, 0.15 * (1 + 1e-13)])
    pos = np.array([[1.0, 1, 1], [4, 4, 4], [7, 7, 7], [9, 9, 9]])
    state = make_state(pos, np.zeros((4, 3)), radius, 12.0, Model(dt=0.01))
    np.testing.assert_array_equal(state.in_caller_order(state.species), [0, 0, 1, 1])
