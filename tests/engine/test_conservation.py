"""With all damping off the dynamics is Hamiltonian: energy bounded, momentum exact."""

import numpy as np

from granjam.engine import Model, initial_forces, make_state, run
from granjam.engine.state import contacts, energies_and_pressure


def total_energy(state):
    pair_i, pair_j, _ = contacts(state)
    e = energies_and_pressure(state, pair_i, pair_j)
    return e["kinetic_energy"] + e["elastic_energy"]


def momentum(state):
    return (state.vel / state.inv_mass[:, None]).sum(axis=0)


def test_energy_bounded_and_momentum_conserved_without_damping(packing_factory):
    pos, vel, radius, species, box = packing_factory(400, 0.41, 0.3, 0.62, seed=3, v_scale=0.05)
    # a mild overlap at start: soft overlaps keep the dynamics in the linear regime
    dt = 0.05 * 0.0625  # about t_c,SS / 50 for delta = 0.41
    state = make_state(pos, vel, radius, box, Model(dt=dt, gamma_n=0.0, gamma_b=0.0), species=species)
    initial_forces(state)
    e0 = total_energy(state)
    p0 = momentum(state)
    energies = []
    for _ in range(20):
        run(state, 500)
        energies.append(total_energy(state))
    drift = np.abs(np.array(energies) - e0) / e0
    assert drift.max() < 1e-3, drift.max()
    # velocity Verlet is symplectic: the error oscillates, it does not grow with time
    assert drift[10:].mean() < 3 * drift[:10].mean() + 1e-6
    p_scale = np.abs(state.vel / state.inv_mass[:, None]).sum()
    assert np.abs(momentum(state) - p0).max() < 1e-12 * p_scale
    assert state.rebuilds > 1  # the list was rebuilt (and particles re-ordered) on the way


def test_damping_dissipates(packing_factory):
    pos, vel, radius, species, box = packing_factory(300, 1.0, 0.0, 0.55, seed=4, v_scale=0.1)
    state = make_state(pos, vel, radius, box, Model(dt=0.09), species=species)
    initial_forces(state)
    e0 = total_energy(state)
    run(state, 2000)
    assert total_energy(state) < 0.5 * e0
