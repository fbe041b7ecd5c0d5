"""Two-particle head-on collisions against the analytic restitution e = exp(-eta t_c)."""

import math

import numpy as np
import pytest

from granjam.engine import advance
from granjam.params import contact_time, pair_masses, restitution

BOX = 12.0
V0 = 0.01
#: where in a time step the contact begins: fractions of one step of approach
PHASES = np.linspace(0.0, 1.0, 20, endpoint=False)


def measured_restitution(r_i: float, r_j: float, m_ij: float, dt_fraction: float, phase: float = 0.0) -> float:
    """Collide two spheres along x with background damping off; return |v_after / v_before|.

    The pair starts phase x (relative speed x dt) plus 1e-12 apart, so the contact begins
    that fraction of a step after the first step starts.
    """
    t_c = contact_time(m_ij)
    dt = dt_fraction * t_c
    gap = phase * V0 * dt + 1e-12
    pos = np.array([[BOX / 2 - r_i - gap / 2, BOX / 2, BOX / 2], [BOX / 2 + r_j + gap / 2, BOX / 2, BOX / 2]])
    vel = np.array([[V0 / 2, 0.0, 0.0], [-V0 / 2, 0.0, 0.0]])
    radius = np.array([r_i, r_j])
    species = np.array([0 if r_i == 1.0 else 1, 0 if r_j == 1.0 else 1])
    steps = int(math.ceil((1.5 * t_c + gap / V0) / dt)) + 2
    out = advance(pos, vel, radius, BOX, steps, dt, species=species, gamma_b=0.0)
    separation = abs(out.pos[1, 0] - out.pos[0, 0])
    assert separation > r_i + r_j, "the pair is still in contact"
    return (out.vel[1, 0] - out.vel[0, 0]) / V0


def cases(delta):
    masses = pair_masses(delta)
    return [("LL", 1.0, 1.0, masses["LL"]), ("SS", delta, delta, masses["SS"]), ("LS", 1.0, delta, masses["LS"])]


def deviations_over_phases(r_i, r_j, m_ij, dt_fraction):
    """e / e_theory - 1 for contacts beginning at each of PHASES within a step."""
    e_theory = restitution(m_ij)
    return np.array([measured_restitution(r_i, r_j, m_ij, dt_fraction, phase) / e_theory - 1.0 for phase in PHASES])


@pytest.mark.parametrize("delta", [0.15, 0.73])
def test_restitution_matches_formula_at_fine_time_step(delta):
    for name, r_i, r_j, m_ij in cases(delta):
        e = measured_restitution(r_i, r_j, m_ij, 1e-3)
        assert e == pytest.approx(restitution(m_ij), rel=5e-3), name


def test_default_time_step_deviation_over_contact_phases():
    """At dt = t_c/50 (delta = 0.15) the restitution error depends on where in a step the
    contact begins: SS from 1.6 % low (mid-step start) to 1.4 % high (start at a step),
    LS -0.8 % ... +1.3 %, LL -0.01 % ... +0.17 % (docs/studies/engine-performance.md). The error
    is first order in dt (the contact switches on inside a step): halving dt halves it."""
    bounds = {"LL": (-0.0005, 0.002), "SS": (-0.017, 0.015), "LS": (-0.009, 0.014)}
    for name, r_i, r_j, m_ij in cases(0.15):
        coarse = deviations_over_phases(r_i, r_j, m_ij, 1.0 / 50)
        fine = deviations_over_phases(r_i, r_j, m_ij, 1.0 / 100)
        print(f"{name}: e / e_theory - 1 at t_c/50 over {PHASES.size} contact phases: "
              f"{coarse.min():+.4f} ... {coarse.max():+.4f}")
        low, high = bounds[name]
        assert low <= coarse.min() and coarse.max() <= high, (name, coarse.min(), coarse.max())
        # both signs occur for SS and LS: the phase matters, not a bias of the integrator
        if name != "LL":
            assert coarse.min() < -0.005 and coarse.max() > 0.005, name
        ratio = np.abs(coarse).max() / np.abs(fine).max()
        assert 1.7 < ratio < 2.3, (name, ratio)
