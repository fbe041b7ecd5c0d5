"""Run parameters: counts, model constants and named validation errors."""

import math

import pytest

from granjam.params import (
    ParameterError,
    RunParams,
    contact_time,
    default_phi_bounds,
    min_contact_time,
    pair_masses,
    particle_counts,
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


def test_contact_time_formula():
    m = 2 * math.pi / 3
    eta = 0.038 / (2 * m)
    assert contact_time(m) == pytest.approx(math.pi / math.sqrt(1 / m - eta**2))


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
