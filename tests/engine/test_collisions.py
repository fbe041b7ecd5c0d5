"""Two-particle head-on collisions against the analytic restitution e = exp(-eta t_c)."""

import math

import numpy as np
import pytest

from granjam.engine import advance
from granjam.params import contact_time, pair_masses, restitution

BOX = 12.0


def measured_restitution(r_i: float, r_j: float, m_ij: float, dt_fraction: float) -> float:
    """Collide two spheres along x with background damping off; return |v_after / v_before|."""
    t_c = contact_time(m_ij)
    dt = dt_fraction * t_c
    v0 = 0.01
    gap = 1e-9  # start just outside contact so the whole collision is resolved
    pos = np.array([[BOX / 2 - r_i - gap / 2, BOX / 2, BOX / 2], [BOX / 2 + r_j + gap / 2, BOX / 2, BOX / 2]])
    vel = np.array([[v0 / 2, 0.0, 0.0], [-v0 / 2, 0.0, 0.0]])
    radius = np.array([r_i, r_j])
    species = np.array([0 if r_i == 1.0 else 1, 0 if r_j == 1.0 else 1])
    steps = int(math.ceil(1.5 * t_c / dt)) + 2
    out = advance(pos, vel, radius, BOX, steps, dt, species=species, gamma_b=0.0)
    separation = abs(out.pos[1, 0] - out.pos[0, 0])
    assert separation > r_i + r_j, "the pair is still in contact"
    return (out.vel[1, 0] - out.vel[0, 0]) / v0


def cases(delta):
    masses = pair_masses(delta)
    return [("LL", 1.0, 1.0, masses["LL"]), ("SS", delta, delta, masses["SS"]), ("LS", 1.0, delta, masses["LS"])]


@pytest.mark.parametrize("delta", [0.15, 0.73])
def test_restitution_matches_formula_at_fine_time_step(delta):
    for name, r_i, r_j, m_ij in cases(delta):
        e = measured_restitution(r_i, r_j, m_ij, 1e-3)
        assert e == pytest.approx(restitution(m_ij), rel=5e-3), name


def test_paper_restitution_values_at_delta_015():
    # paper section 2: e_SS = 0.48 and e_LS = 0.60 for delta = 0.15 (e_LL is quoted as 0.95;
    # the same formula gives 0.9596, so the paper's 0.95 is a truncation)
    masses = pair_masses(0.15)
    assert restitution(masses["SS"]) == pytest.approx(0.48, abs=0.005)
    assert restitution(masses["LS"]) == pytest.approx(0.60, abs=0.005)
    assert restitution(masses["LL"]) == pytest.approx(0.95, abs=0.01)


def test_default_time_step_deviation_is_small():
    """At dt = t_c/50 the measured restitution deviates by at most 2 % (LAMMPS: 1.6 % for SS)."""
    deviations = {}
    for name, r_i, r_j, m_ij in cases(0.15):
        e = measured_restitution(r_i, r_j, m_ij, 1.0 / 50)
        deviations[name] = e / restitution(m_ij) - 1.0
    print("relative deviation of e at dt = t_c/50, delta = 0.15:", deviations)
    assert all(abs(d) < 0.02 for d in deviations.values()), deviations
