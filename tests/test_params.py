"""Run parameters: counts, model constants and named validation errors."""

import math

import numpy as np
import pytest

from granjam.params import (
    LARGE,
    SMALL,
    ParameterError,
    RunParams,
    contact_time,
    default_phi_bounds,
    min_contact_time,
    pair_masses,
    particle_counts,
    radii_and_species,
    realised_x_s,
    restitution,
    species_from_radius,
    sphere_mass,
)


@pytest.mark.parametrize("delta,x_s", [(0.15, 0.1), (0.41, 0.06), (0.73, 0.28), (0.73, 0.6)])
def test_particle_counts_reproduce_x_s(delta, x_s):
    n_large, n_small = particle_counts(6000, delta, x_s)
    assert n_large + n_small == 6000
    realised = n_small * delta**3 / (n_large + n_small * delta**3)
    assert realised == pytest.approx(x_s, rel=2e-3)


def test_paper_fifty_fifty_points():
    # paper Fig. 2: N_L = N_S near x_s = 0.28 (delta 0.73), 0.06 (0.41), 0.01 (0.15)
    for delta, x_s in [(0.73, 0.28), (0.41, 0.06), (0.15, 0.0034)]:
        n_large, n_small = particle_counts(6000, delta, x_s)
        assert abs(n_large - n_small) < 0.05 * 6000, (delta, n_large, n_small)


def test_monodisperse_limits():
    assert particle_counts(100, 0.5, 0.0) == (100, 0)
    assert particle_counts(100, 0.5, 1.0) == (0, 100)


def test_time_step_follows_species_present():
    p_mono = RunParams(n=1000, delta=0.15, x_s=0.0)
    p_mix = RunParams(n=1000, delta=0.15, x_s=0.1)
    assert p_mono.dt == pytest.approx(0.02 * contact_time(pair_masses(0.15)["LL"]))
    assert p_mix.dt == pytest.approx(0.02 * contact_time(pair_masses(0.15)["SS"]))
    assert p_mix.dt < p_mono.dt / 10
    assert min_contact_time(0.15, 10, 10) == contact_time(pair_masses(0.15)["SS"])


def two_body_contact(m_i: float, m_j: float, kappa: float = 1.0, gamma_n: float = 0.038):
    """Integrate two spheres colliding head-on under F = kappa xi - gamma_n v_n (scipy, RK45,
    rtol 1e-11) from first touch to separation; return (contact duration, |v_out / v_in|)."""
    from scipy.integrate import solve_ivp

    def rhs(t, y):  # y = (x_i, x_j, v_i, v_j); overlap xi = x_i - x_j > 0 during contact
        xi, xi_dot = y[0] - y[1], y[2] - y[3]
        force = kappa * xi + gamma_n * xi_dot  # pushes i back (-x) and j forward (+x)
        return [y[2], y[3], -force / m_i, force / m_j]

    def separated(t, y):
        return y[0] - y[1]

    separated.terminal, separated.direction = True, -1
    v_in = 1e-2
    sol = solve_ivp(rhs, (0.0, 100.0), [0.0, 0.0, v_in / 2, -v_in / 2], events=separated, rtol=1e-11, atol=1e-14,
                    max_step=0.01)
    t_out = float(sol.t_events[0][0])
    v_out = sol.y_events[0][0][3] - sol.y_events[0][0][2]
    return t_out, v_out / v_in


@pytest.mark.parametrize("delta", [0.15, 0.41, 0.73, 1.0])
def test_contact_time_and_restitution_match_a_numerically_integrated_collision(delta):
    m_large = 4.0 / 3.0 * math.pi
    m_small = m_large * delta**3
    for name, (m_i, m_j) in {"LL": (m_large, m_large), "SS": (m_small, m_small), "LS": (m_large, m_small)}.items():
        t_c, e = two_body_contact(m_i, m_j)
        m_ij = pair_masses(delta)[name]
        assert m_ij == pytest.approx(m_i * m_j / (m_i + m_j), rel=1e-12)
        assert contact_time(m_ij) == pytest.approx(t_c, rel=1e-6), name
        assert restitution(m_ij) == pytest.approx(e, rel=1e-6), name


def test_paper_restitution_values_at_delta_015():
    # paper section 2 quotes e_LL = 0.95, e_SS = 0.48, e_LS = 0.60 at delta = 0.15 (two
    # digits; the model gives e_LL = 0.9596, so the paper's 0.95 is truncated, not rounded)
    masses = pair_masses(0.15)
    assert restitution(masses["SS"]) == pytest.approx(0.48, abs=0.005)
    assert restitution(masses["LS"]) == pytest.approx(0.60, abs=0.005)
    assert 0.95 <= restitution(masses["LL"]) < 0.96


def test_realised_x_s_is_the_volume_share_of_the_small_particles():
    """The realised X_S of the rounded counts equals the small particles' share of the
    particle volume, summed over the actual spheres."""
    for n, delta, x_s in [(500, 0.3, 0.1), (200, 0.15, 0.1), (6000, 0.73, 0.4), (100, 0.5, 0.0)]:
        n_large, n_small = particle_counts(n, delta, x_s)
        radius, species = radii_and_species(n_large, n_small, delta)
        volume = sphere_mass(radius)  # density 1: mass = volume
        share = volume[species == SMALL].sum() / volume.sum()
        assert realised_x_s(n_large, n_small, delta) == pytest.approx(share, rel=1e-12)
        # rounding N_S (with N fixed) moves X_S by less than one large particle's volume share
        assert abs(realised_x_s(n_large, n_small, delta) - x_s) <= volume.max() / volume.sum()
    # N = 200, delta = 0.15, X_S = 0.1: 194.2 small particles round to 194
    assert particle_counts(200, 0.15, 0.1) == (6, 194)
    assert realised_x_s(6, 194, 0.15) == pytest.approx(194 * 0.15**3 / (6 + 194 * 0.15**3), rel=1e-12)  # 0.0984


def test_species_from_radius_one_rule():
    r = np.array([1.0, 0.15, 1.0 - 1e-13, 0.15 + 1e-13, 1.0])
    np.testing.assert_array_equal(species_from_radius(r), [LARGE, SMALL, LARGE, SMALL, LARGE])
    # one size: all large; sizes a relative 1e-6 apart are two species
    np.testing.assert_array_equal(species_from_radius(np.full(4, 0.5)), [LARGE] * 4)
    np.testing.assert_array_equal(species_from_radius(np.array([1.0, 1.0 - 1e-6])), [LARGE, SMALL])
    # the inverse of radii_and_species
    radius, species = radii_and_species(7, 30, 0.41)
    np.testing.assert_array_equal(species_from_radius(radius), species)
    assert species_from_radius(np.array([])).shape == (0,)
    with pytest.raises(ValueError, match="radius"):
        species_from_radius(np.array([1.0, -0.5]))


@pytest.mark.parametrize(
    "changes,field",
    [
        ({"delta": 0.0}, "delta"),
        ({"delta": 1.2}, "delta"),
        ({"x_s": -0.1}, "x_s"),
        ({"x_s": 1.5}, "x_s"),
        ({"n": 1}, "n"),
        ({"n": 2.5}, "n"),
        ({"phi_0": 0.7, "phi_max": 0.65}, "phi_0"),
        ({"phi_max": 1.1}, "phi_max"),
        ({"rate_load": 0.0}, "rate_load"),
        ({"dt_fraction": 0.5}, "dt_fraction"),
        ({"gamma_n": -1.0}, "gamma_n"),
        ({"seed": -3}, "seed"),
        ({"delta": float("nan")}, "delta"),
        ({"delta": "0.5"}, "delta"),
    ],
)
def test_bad_parameters_name_the_field(changes, field):
    with pytest.raises(ParameterError) as err:
        RunParams(**changes)
    assert err.value.field == field
    assert str(err.value).startswith(field)


@pytest.mark.parametrize("value", [-1, 1.5, "a", 2**63, True, None])
def test_a_bad_order_seed_is_refused_naming_the_field(value):
    with pytest.raises(ParameterError) as err:
        RunParams(n=200, order_seed=value)
    assert err.value.field == "order_seed" and str(err.value).startswith("order_seed: ")


def test_order_seed_accepts_the_int64_range_and_numpy_integers():
    assert RunParams(n=200).order_seed == 0
    assert RunParams(n=200, order_seed=2**63 - 1).order_seed == 2**63 - 1
    value = RunParams(n=200, order_seed=np.int64(5)).order_seed
    assert value == 5 and type(value) is int


def test_too_large_time_step_message_gives_the_limit():
    with pytest.raises(ParameterError, match=r"limit is dt = 0\.02\d+") as err:
        RunParams(delta=0.15, x_s=0.1, dt_fraction=0.2)
    assert err.value.field == "dt_fraction"


def test_unknown_key_is_refused():
    with pytest.raises(ParameterError) as err:
        RunParams.from_dict({"delta": 0.5, "detla": 0.4})
    assert err.value.field == "detla"


def test_defaults_resolve_and_round_trip():
    p = RunParams(delta=0.15, x_s=0.1)
    phi_0, phi_max = default_phi_bounds(0.15, 0.1)
    assert (p.phi_0, p.phi_max) == (phi_0, phi_max)
    assert p.rate_unload == pytest.approx(p.rate_load / 10)
    assert RunParams.from_dict(p.to_dict()) == p


def test_fire_force_tol_defaults_by_protocol_and_a_given_value_wins():
    """The quasi-static protocols converge at 1e-4 unless told otherwise; the dynamic protocol,
    which never minimises, resolves to 1e-6, the value its run ids were made with."""
    assert RunParams(protocol="quasistatic").fire_force_tol == 1e-4
    assert RunParams(protocol="quasistatic_unload").fire_force_tol == 1e-4
    assert RunParams().fire_force_tol == 1e-6
    given = RunParams(protocol="quasistatic_unload", fire_force_tol=1e-6)
    assert given.fire_force_tol == 1e-6 and RunParams.from_dict(given.to_dict()) == given
    p = RunParams(protocol="quasistatic_unload")
    assert p.to_dict()["fire_force_tol"] == 1e-4 and RunParams.from_dict(p.to_dict()) == p
