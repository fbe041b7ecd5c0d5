"""Five-point derivative, phi_J detection on synthetic curves, bulk modulus."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granjam.analysis.jamming import bulk_modulus, find_phi_j, five_point_derivative


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=5, max_size=5), st.floats(0.55, 0.8), st.floats(1e-3, 1e-2),
       st.integers(5, 40), st.booleans())
def test_five_point_exact_on_quartics(coeffs, phi_0, h, n, descending):
    phi = phi_0 + h * np.arange(n)
    if descending:
        phi = phi[::-1]
    poly = np.polynomial.Polynomial(coeffs)
    x = phi - 0.7  # keep the monomials O(1)
    got = five_point_derivative(phi, poly(x))
    want = poly.deriv()(x)
    scale = np.max(np.abs(poly(x))) / h + 1.0
    np.testing.assert_allclose(got, want, atol=1e-9 * scale)


def test_five_point_not_exact_on_quintic():
    phi = np.linspace(0, 1, 11)
    assert not np.allclose(five_point_derivative(phi, phi**5), 5 * phi**4, atol=1e-6)


def step(phi, centre, width, height):
    return height * 0.5 * (1 + np.tanh((phi - centre) / width))


PHI = np.round(np.arange(0.60, 0.90 + 1e-9, 0.001), 6)


def test_one_step():
    n_l = step(PHI, 0.6523, 0.002, 0.7)
    n_s = step(PHI, 0.6527, 0.002, 0.25)
    jd = find_phi_j(PHI[::-1], n_l[::-1], n_s[::-1])  # unloading order
    assert jd.found_L and jd.found_S and not jd.two_transitions
    assert jd.phi_j_L == pytest.approx(0.6523, abs=2e-4)
    assert jd.phi_j_S == pytest.approx(0.6527, abs=2e-4)
    assert jd.resolution == pytest.approx(0.001)


def test_two_separated_steps():
    # delta = 0.15, X_S = 0.2-like: large jam at 0.804, the small ones later and smoother at 0.820
    n_l = step(PHI, 0.804, 0.002, 0.2)
    n_s = step(PHI, 0.804, 0.002, 0.05) + step(PHI, 0.820, 0.004, 0.6)
    jd = find_phi_j(PHI, n_l, n_s)
    assert jd.found_L and jd.found_S and jd.two_transitions
    assert jd.phi_j_L == pytest.approx(0.804, abs=2e-4)
    assert jd.phi_j_S == pytest.approx(0.820, abs=5e-4)


def test_no_transition():
    rng = np.random.default_rng(0)
    flat = np.full_like(PHI, 0.95)
    ramp = 0.9 + 0.05 * (PHI - 0.6)  # already jammed everywhere: slow rise only
    noise = 1e-3 * rng.standard_normal(PHI.size)
    for n_l in (flat, ramp + noise, np.zeros_like(PHI)):
        jd = find_phi_j(PHI, n_l, n_l)
        assert not jd.found_L and not jd.found_S and not jd.two_transitions
        assert math.isnan(jd.phi_j_L) and math.isnan(jd.phi_j_S)
    # a step that lies below the data's range is not a transition either
    jd = find_phi_j(PHI, step(PHI, 0.55, 0.002, 0.7), step(PHI, 0.55, 0.002, 0.2))
    assert not jd.found_L and math.isnan(jd.phi_j_L)


def test_nan_outside_run_range_is_ignored():
    n_l = step(PHI, 0.7012, 0.002, 0.7)
    n_l[:40] = np.nan
    n_l[-25:] = np.nan
    jd = find_phi_j(PHI, n_l, n_l)
    assert jd.found_L and jd.phi_j_L == pytest.approx(0.7012, abs=2e-4)
    with pytest.raises(ValueError, match="uniform"):
        find_phi_j(np.array([0.6, 0.61, 0.63, 0.64, 0.65, 0.66]), np.zeros(6), np.zeros(6))


def test_sub_grid_refinement_beats_grid():
    phi = np.round(np.arange(0.60, 0.70 + 1e-9, 0.002), 6)
    errors = []
    for centre in np.linspace(0.640, 0.642, 9):
        jd = find_phi_j(phi, step(phi, centre, 0.003, 0.8), step(phi, centre, 0.003, 0.2))
        errors.append(abs(jd.phi_j_L - centre))
    assert max(errors) < 0.25 * 0.002


def test_bulk_modulus_of_power_law():
    # harmonic spheres: P ~ (phi - phi_J) above jamming -> K = phi dP/dphi = phi * c
    phi = np.round(np.arange(0.66, 0.72 + 1e-9, 0.001), 6)
    pressure = 0.3 * (phi - 0.64) + 2.0 * (phi - 0.64) ** 2
    pressure[:3] = np.nan
    k = bulk_modulus(phi, pressure)
    assert np.all(np.isnan(k[:3]))
    np.testing.assert_allclose(k[3:], phi[3:] * (0.3 + 4.0 * (phi[3:] - 0.64)), rtol=1e-9)


def test_min_jump_is_relative_to_the_species_share():
    """delta = 0.15, X_S = 0.4: the large particles are 0.5 % of N; their step is still found."""
    from granjam.analysis.jamming import find_phi_j

    phi = np.round(np.arange(0.70, 0.85, 0.001), 6)
    step = 0.5 * (1 + np.tanh((phi - 0.77) / 0.002))
    share_large = 0.005
    absolute = find_phi_j(phi, share_large * step, (1 - share_large) * step)
    relative = find_phi_j(phi, share_large * step, (1 - share_large) * step, share_large=share_large,
                          share_small=1 - share_large)
    assert not absolute.found_L and absolute.found_S
    assert relative.found_L and abs(relative.phi_j_L - 0.77) < 5e-4
    with pytest.raises(ValueError, match="share_large"):
        find_phi_j(phi, step, step, share_large=0.0)


def test_sharpest_step_resolves_below_the_grid():
    from granjam.analysis.jamming import sharpest_step

    phi = np.round(np.arange(0.60, 0.70, 0.00025), 8)[::-1]  # unloading order
    y = (phi > 0.64110).astype(float)
    where, resolution = sharpest_step(phi, y, around=0.641, window=0.005)
    assert resolution == pytest.approx(0.00025)
    assert abs(where - 0.64110) <= resolution / 2
    assert np.isnan(sharpest_step(phi, y, around=0.2, window=0.01)[0])


def test_second_small_step_hidden_behind_a_larger_one_is_found():
    """delta = 0.15, X_S < X*_S: n_S drops most at phi_J^L (small particles held by the large
    network) and less at the higher phi_J^S; the steepest n_S step alone would hide the latter."""
    rng = np.random.default_rng(1)
    for noise in (0.0, 0.002):
        n_l = step(PHI, 0.720, 0.002, 0.9) + noise * rng.standard_normal(PHI.size)
        n_s = step(PHI, 0.720, 0.002, 0.55) + step(PHI, 0.850, 0.003, 0.3) + noise * rng.standard_normal(PHI.size)
        jd = find_phi_j(PHI[::-1], n_l[::-1], n_s[::-1], n=3000)
        assert jd.found_L and jd.found_S and jd.two_transitions, noise
        assert jd.phi_j_L == pytest.approx(0.720, abs=5e-4)
        assert jd.phi_j_S == pytest.approx(0.850, abs=5e-4)
        # the old rule (the steepest step of each species) puts both at 0.720
        from granjam.analysis.jamming import find_peak, find_steps

        assert find_peak(PHI, n_s).phi_j == pytest.approx(0.720, abs=5e-4)
        assert [round(s.phi_j, 2) for s in find_steps(PHI, n_s, count=2700)] == [0.72, 0.85]


def test_one_transition_of_both_species_stays_one():
    """X_S > X*_S: both species jam together, also with one broad noisy n_S step."""
    rng = np.random.default_rng(2)
    n_l = step(PHI, 0.766, 0.002, 0.9)
    n_s = step(PHI, 0.767, 0.006, 0.9) + 0.003 * rng.standard_normal(PHI.size)
    jd = find_phi_j(PHI, n_l, n_s, n=3000, share_large=0.5, share_small=0.5)
    assert jd.found_L and jd.found_S and not jd.two_transitions
    assert jd.phi_j_S == pytest.approx(0.767, abs=1e-3)


def test_a_one_particle_change_of_a_small_species_is_no_transition():
    """30 large particles: one of them touching from one sample on is 1/30 > min_jump = 0.02."""
    from granjam.analysis.jamming import find_peak

    one = np.where(np.arange(PHI.size) >= 150, 1.0 / 30.0, 0.0)  # y = n_L / share of 30 particles
    assert find_phi_j(PHI, one, np.zeros_like(PHI)).found_L  # without the count the old rule accepts it
    jd = find_phi_j(PHI, 0.1 * one, np.zeros_like(PHI), n=300, share_large=0.1, share_small=0.9)
    assert not jd.found_L and math.isnan(jd.phi_j_L)
    # the jump test on its own (stand-out test off): at least min_particles = 3 particles
    two = 2 * one
    assert find_peak(PHI, two, peak_ratio=0.0).found
    result = find_peak(PHI, two, peak_ratio=0.0, count=30)
    assert not result.found and "min_particles" in result.reason
    assert find_peak(PHI, 3 * one, peak_ratio=0.0, count=30).found
    # a real step of the same species (all 30 particles) is still found
    jd = find_phi_j(PHI, 0.1 * step(PHI, 0.75, 0.002, 1.0), np.zeros_like(PHI), n=300, share_large=0.1,
                    share_small=0.9)
    assert jd.found_L and jd.phi_j_L == pytest.approx(0.75, abs=5e-4)


def test_stand_out_test_is_not_vacuous_on_mostly_flat_curves():
    """Mostly flat: the median slope is 0, so '3 x median' accepted any rise. A creep of one
    particle per grid step (8 particles of 40 over 8 samples) is no transition."""
    y = np.zeros_like(PHI)
    y[100:108] = np.arange(1, 9) / 40.0
    y[108:] = 8 / 40.0
    old = find_phi_j(PHI, y, np.zeros_like(PHI))
    assert old.found_L  # the old rule: median 0, jump 0.2 > 0.02
    jd = find_phi_j(PHI, 0.1 * y, np.zeros_like(PHI), n=400, share_large=0.1, share_small=0.9)
    assert not jd.found_L and "no peak" in jd.reason_L
    # the same 8 particles joining within one grid step are a step
    y_sharp = np.where(np.arange(PHI.size) >= 104, 8 / 40.0, 0.0)
    jd = find_phi_j(PHI, 0.1 * y_sharp, np.zeros_like(PHI), n=400, share_large=0.1, share_small=0.9)
    assert jd.found_L and jd.phi_j_L == pytest.approx(0.7035, abs=1e-3)


def test_sharpest_step_answers_no_rise():
    from granjam.analysis.jamming import sharpest_step

    phi = np.round(np.arange(0.60, 0.70, 0.00025), 8)
    for y in (np.full_like(phi, 0.9), 1.0 - (phi > 0.641)):  # flat, or only a fall
        assert all(math.isnan(v) for v in sharpest_step(phi, y, around=0.641, window=0.005))
    small = 0.01 * (phi > 0.641)
    assert all(math.isnan(v) for v in sharpest_step(phi, small, around=0.641, window=0.005, min_rise=0.02))
    assert sharpest_step(phi, small, around=0.641, window=0.005)[0] == pytest.approx(0.641125)


def _creep(phi, start, end, count, rng, per_sample=(0, 4)):
    """Rattlers joining above a transition: a staircase of 0-3 particles of `count` per sample."""
    joins = np.where((phi > start) & (phi < end), rng.integers(*per_sample, phi.size), 0)
    return np.cumsum(joins) / count


def test_rattlers_creeping_in_above_one_transition_are_no_second_one():
    """delta = 0.73, X_S = 0.4, N = 2000 (1260 small particles), as measured: both species jam
    together at 0.652, then n_S / share creeps from 0.92 to ~0.99 in bumps of a few particles.
    Each bump passes the stand-out and 2 % jump tests; none brings 20 % of the small particles."""
    rng = np.random.default_rng(7)
    phi = np.round(np.arange(0.62, 0.72 + 1e-9, 0.001), 6)
    y_l = step(phi, 0.652, 0.0005, 1.0)
    y_s = step(phi, 0.652, 0.0005, 0.92) + _creep(phi, 0.653, 0.70, 1260, rng)
    assert 0.04 < y_s[-1] - y_s[phi > 0.653][0] < 0.12
    kwargs = dict(n=2000, share_large=740 / 2000, share_small=1260 / 2000)
    jd = find_phi_j(phi[::-1], (0.37 * y_l)[::-1], (0.63 * y_s)[::-1], **kwargs)
    assert jd.found_S and not jd.two_transitions and jd.phi_j_S == pytest.approx(0.652, abs=1e-3)
    # without the small species' jump floor, the last bump reads as a second transition
    loose = find_phi_j(phi[::-1], (0.37 * y_l)[::-1], (0.63 * y_s)[::-1], min_jump_small=0.0, **kwargs)
    assert loose.two_transitions and loose.phi_j_S > 0.66


def test_small_particles_that_never_jam_in_the_range_have_no_phi_j_s():
    """delta = 0.15, X_S = 0.05, quasi-static, as measured: above phi_J^L the small particles in
    contact rise slowly, in bumps, to 0.44 at phi_max. There is no step of theirs: NaN, a reason."""
    rng = np.random.default_rng(3)
    phi = np.round(np.arange(0.60, 0.92 + 1e-9, 0.001), 6)
    y_l = step(phi, 0.688, 0.0005, 1.0)
    y_s = _creep(phi, 0.70, 0.92, 2819, rng, per_sample=(0, 12))
    assert 0.3 < y_s[-1] < 0.6
    jd = find_phi_j(phi, 0.06 * y_l, 0.94 * y_s, n=3000, share_large=0.06, share_small=0.94)
    assert jd.found_L and jd.phi_j_L == pytest.approx(0.688, abs=1e-3)
    assert not jd.found_S and math.isnan(jd.phi_j_S) and jd.reason_S
    # a real second step on the same creep is found where it is
    y_two = y_s + step(phi, 0.875, 0.004, 0.5)
    jd = find_phi_j(phi, 0.06 * y_l, 0.94 * y_two, n=3000, share_large=0.06, share_small=0.94)
    assert jd.two_transitions and jd.phi_j_S == pytest.approx(0.875, abs=2e-3)
