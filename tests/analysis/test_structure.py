"""Partial structure factors (paper eq. 2): brute-force references, ideal gas, Bragg peaks."""

import math

import numpy as np
import pytest

from granjam.analysis import lattices
from granjam.analysis.structure import reciprocal_shells, structure_factor_vectors, structure_factors
from naive import structure_factor_naive, structure_factor_shells_naive


def shell_counts(box, q_max, shell_width=None):
    """Integer vectors n != 0 per shell over the whole space, counted here by enumeration."""
    unit = 2 * np.pi / box
    width = (unit if shell_width is None else shell_width) / unit
    n_shells = int(np.floor(q_max / (width * unit) + 1e-9))
    r = int(np.ceil((n_shells + 0.5) * width))
    axis = np.arange(-r, r + 1)
    norm = np.sqrt(sum(c**2 for c in np.meshgrid(axis, axis, axis, indexing="ij"))).ravel()
    return np.array([np.count_nonzero((norm >= (k + 0.5) * width) & (norm < (k + 1.5) * width))
                     for k in range(n_shells)])


def as_table(sf):
    return np.column_stack([sf.s_ll, sf.s_ss, sf.s_ls, sf.s])


def test_vectors_equal_naive():
    rng = np.random.default_rng(5)
    n, box = 80, 7.3
    pos = rng.uniform(-box, 2 * box, (n, 3))
    species = (rng.random(n) < 0.4).astype(np.int8)
    vectors = rng.integers(-9, 10, (40, 3))
    got = structure_factor_vectors(pos, box, species, vectors)
    want = structure_factor_naive(pos, box, species, 2 * np.pi / box * vectors)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("shell_width_units", [None, 1.37])
def test_exact_default_equals_brute_force_over_every_vector(shell_width_units):
    rng = np.random.default_rng(7)
    n, box = 60, 7.3
    pos = rng.uniform(-box, 2 * box, (n, 3))
    species = (rng.random(n) < 0.4).astype(np.int8)
    unit = 2 * np.pi / box
    width = None if shell_width_units is None else shell_width_units * unit
    q_max = 5.6 * unit if shell_width_units is None else 4.2 * unit * shell_width_units
    got = structure_factors(pos, box, species, q_max=q_max, shell_width=width)
    q, want, counts = structure_factor_shells_naive(pos, box, species, q_max, width)
    assert len(got.q) == len(q) >= 4
    np.testing.assert_array_equal(2 * got.n_vectors, counts)  # one of each +-n pair, every one of them
    np.testing.assert_allclose(got.q, q, rtol=1e-12)
    np.testing.assert_allclose(as_table(got), want, rtol=0, atol=1e-12)
    # the explicit every-vector list gives the same shells
    vectors, shells = reciprocal_shells(box, q_max, width)
    np.testing.assert_array_equal(np.bincount(shells), got.n_vectors)
    keys = {tuple(v) for v in vectors}
    assert len(keys) == len(vectors) and not any(tuple(-v) in keys for v in vectors)


def test_one_species_absent():
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 8.0, (50, 3))
    sf = structure_factors(pos, 8.0, np.ones(50, np.int8), q_max=4.0)
    assert np.all(sf.s_ll == 0) and np.all(sf.s_ls == 0)
    np.testing.assert_allclose(sf.s, sf.s_ss, rtol=1e-14)


def test_shells_half_space_bounded_and_within_range():
    box = 30.0
    vectors, shells = reciprocal_shells(box, q_max=6.0, max_vectors_per_shell=50)
    assert np.all(np.bincount(shells) <= 50)
    # no vector together with its negative
    keys = {tuple(v) for v in vectors}
    assert not any(tuple(-v) in keys for v in vectors)
    q = 2 * np.pi / box * np.linalg.norm(vectors, axis=1)
    unit = 2 * np.pi / box
    np.testing.assert_array_less(np.abs(q - (shells + 1) * unit), 0.5 * unit + 1e-12)
    assert q.max() < 6.0 + unit


def ideal_gas(n=3000, n_large=1000, box=25.0, seed=11):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, box, (n, 3)), box, np.array([0] * n_large + [1] * (n - n_large), np.int8)


def test_ideal_gas_limits_every_shell():
    """Uncorrelated positions: rho_nu(q) is a sum of N_nu independent unit phasors, so per
    vector E[S] = 1, E[S_LL] = N_L/N, E[S_SS] = N_S/N, E[S_LS] = 0 with standard deviations
    sqrt(1 - 1/N), sqrt(N_L^2 - N_L)/N, sqrt(N_S^2 - N_S)/N, sqrt(N_L N_S / 2)/N, and
    different vectors of the half space are uncorrelated (E|rho(q)|^2|rho(q')|^2 = N^2).
    A shell mean over m vectors has the standard error sd / sqrt(m): every shell lies within
    5 of them, and the spread of the shell means matches: chi^2 per shell within 4 of its
    standard deviations sqrt(2 / k) of 1 (k shells)."""
    pos, box, species = ideal_gas()
    n = len(species)
    n_large, n_small = int(np.sum(species == 0)), int(np.sum(species == 1))
    sf = structure_factors(pos, box, species, q_max=15.0)
    big = sf.n_vectors >= 200  # central-limit regime
    assert big.sum() >= 50 and sf.q[big].max() > 14.0
    m = sf.n_vectors[big]
    for values, mean, sd in ((sf.s, 1.0, math.sqrt(1 - 1 / n)),
                             (sf.s_ll, n_large / n, math.sqrt(n_large**2 - n_large) / n),
                             (sf.s_ss, n_small / n, math.sqrt(n_small**2 - n_small) / n),
                             (sf.s_ls, 0.0, math.sqrt(n_large * n_small / 2) / n)):
        z = (values[big] - mean) / (sd / np.sqrt(m))
        assert np.abs(z).max() < 5.0
        k = z.size
        assert abs(np.mean(z**2) - 1.0) < 4.0 * math.sqrt(2.0 / k)  # chi^2 / k: sd sqrt(2 / k)
    np.testing.assert_allclose(sf.s, sf.s_ll + sf.s_ss + 2 * sf.s_ls, rtol=1e-12, atol=1e-12)


def test_subsample_error_as_stated():
    """The subsample option's shell mean differs from the exact one by a sampling error of
    sd sqrt((1 - M/V) / M) (M of V vectors drawn without replacement; sd = 1 for the total S
    of an ideal gas), as the docstring states."""
    pos, box, species = ideal_gas()
    exact = structure_factors(pos, box, species, q_max=15.0)
    m_max = 96
    sub = structure_factors(pos, box, species, q_max=15.0, max_vectors_per_shell=m_max)
    np.testing.assert_allclose(sub.q, exact.q, rtol=0.02)
    np.testing.assert_array_equal(sub.n_vectors, np.minimum(exact.n_vectors, m_max))
    sampled = exact.n_vectors >= 4 * m_max
    v = exact.n_vectors[sampled]
    z = (sub.s[sampled] - exact.s[sampled]) / np.sqrt((1 - m_max / v) / m_max)
    assert z.size >= 50
    assert np.abs(z).max() < 5.0
    assert abs(np.mean(z**2) - 1.0) < 4.0 * math.sqrt(2.0 / z.size)
    whole = exact.n_vectors <= m_max  # shells used whole are exact
    np.testing.assert_allclose(sub.s[whole], exact.s[whole], rtol=1e-10, atol=1e-12)


def bragg_expectation(box, q_max, c, families):
    """Expected shell means for a crystal of c^3 conventional cells: families is a list of
    (h^2 + k^2 + l^2, multiplicity over +-n, (S_LL, S_SS, S_LS) at each of its vectors);
    every other vector of the box's reciprocal lattice has S = 0 (perfect crystal)."""
    counts = shell_counts(box, q_max)
    expect = np.zeros((len(counts), 4))
    for hkl_sq, multiplicity, (s_ll, s_ss, s_ls) in families:
        norm = c * math.sqrt(hkl_sq)  # |n| of the vector 2 pi (h, k, l) / a
        k = int(math.floor(norm - 0.5))
        assert (k + 0.5) < norm < (k + 1.5)
        if k < len(counts):
            expect[k] += np.array([s_ll, s_ss, s_ls, s_ll + s_ss + 2 * s_ls]) * multiplicity / counts[k]
    return expect, counts


def test_fcc_bragg_peaks_at_the_right_shells_with_the_right_weights():
    """FCC (conventional cell a): Bragg peaks at q = 2 pi (h, k, l) / a with h, k, l all odd
    or all even, S = N there, and 0 at every other lattice vector of the box. Families up
    to q r_L = 8.5: (111) x 8, (200) x 6, (220) x 12, (311) x 24, (222) x 8."""
    c = 4
    lat = lattices.fcc(n_cells=c)
    q_max = 8.5
    sf = structure_factors(lat.pos, lat.box, lat.species, q_max=q_max)
    n = lat.n
    families = [(3, 8, (n, 0, 0)), (4, 6, (n, 0, 0)), (8, 12, (n, 0, 0)), (11, 24, (n, 0, 0)), (12, 8, (n, 0, 0))]
    expect, counts = bragg_expectation(lat.box, q_max, c, families)
    np.testing.assert_array_equal(2 * sf.n_vectors, counts)
    np.testing.assert_allclose(as_table(sf), expect, rtol=1e-12, atol=1e-9)
    peaks = np.flatnonzero(expect[:, 3] > 0)
    assert peaks.size == 5
    a = lat.box / c
    np.testing.assert_allclose(sf.q[peaks], 2 * np.pi / a * np.sqrt([3, 4, 8, 11, 12]), atol=0.5 * 2 * np.pi / lat.box)


def test_cscl_bragg_peaks_partials():
    """CsCl (large at the cube corners, small at the centres, N_c cells, N = 2 N_c): at
    q = 2 pi (h, k, l) / a, rho_L = N_c and rho_S = N_c (-1)^(h+k+l), so S_LL = S_SS = N_c/2
    and S_LS = +-N_c/2: the total peak is 2 N_c at even h+k+l and vanishes at odd."""
    c = 4
    lat = lattices.cscl(n_cells=c)
    half = c**3 / 2.0
    q_max = 7.5
    sf = structure_factors(lat.pos, lat.box, lat.species, q_max=q_max)
    families = [(1, 6, (half, half, -half)), (2, 12, (half, half, half)), (3, 8, (half, half, -half)),
                (4, 6, (half, half, half)), (5, 24, (half, half, -half))]
    expect, counts = bragg_expectation(lat.box, q_max, c, families)
    np.testing.assert_array_equal(2 * sf.n_vectors, counts)
    np.testing.assert_allclose(as_table(sf), expect, rtol=1e-12, atol=1e-9)
    assert np.sum(expect[:, 2] < 0) == 3 and np.sum(expect[:, 3] > 0) == 2


def test_simple_cubic_bragg_peak_and_debye_waller():
    """A perfect simple cubic lattice has S = N at q = 2 pi (h, k, l) / a and 0 at other
    vectors of the box. Independent Gaussian displacements (sd sigma per axis) damp the
    peak amplitude |rho(G)| / N to exp(-G^2 sigma^2 / 2) (Debye-Waller); the real part of
    rho / N is a mean of N cosines with sd (1 - exp(-G^2 sigma^2)) / sqrt(2 N), its
    imaginary part a mean of N sines with sd below 1 / sqrt(2 N)."""
    c = 10
    lat = lattices.simple_cubic(n_cells=c)
    vals = structure_factor_vectors(lat.pos, lat.box, lat.species, [[c, 0, 0], [0, c, c], [1, 0, 0], [2, 3, 1]])
    np.testing.assert_allclose(vals[:2, 3], lat.n, rtol=1e-12)
    np.testing.assert_allclose(vals[2:, 3], 0.0, atol=1e-9)

    sigma = 0.18
    rng = np.random.default_rng(2)
    shaken = lat.pos + rng.normal(0.0, sigma, lat.pos.shape)
    hkl = np.array([[1, 0, 0], [1, 1, 0], [1, 1, 1], [2, 0, 0], [2, 1, 0], [2, 2, 1], [3, 1, 0]])
    g_sq = (2 * np.pi * c / lat.box) ** 2 * (hkl**2).sum(axis=1)
    amplitude = np.sqrt(structure_factor_vectors(shaken, lat.box, lat.species, c * hkl)[:, 3] / lat.n)
    expect = np.exp(-g_sq * sigma**2 / 2)
    assert expect.min() < 0.25 and expect.max() > 0.8
    sd_re = (1 - np.exp(-g_sq * sigma**2)) / math.sqrt(2 * lat.n)
    sd_im = 1 / math.sqrt(2 * lat.n)
    # sqrt(re^2 + im^2) - |re| <= im^2 / (2 |re|)
    bound = 5 * sd_re + (5 * sd_im) ** 2 / (2 * (expect - 5 * sd_re))
    np.testing.assert_array_less(np.abs(amplitude - expect), bound)
    # and the damping is seen: the undamped amplitude 1 is far outside the bound
    assert np.all(1 - expect > 3 * bound)


@pytest.mark.parametrize("kwargs, field", [
    ({"q_max": -1.0}, "q_max"), ({"shell_width": 0.0}, "shell_width"), ({"box": -2.0}, "box"),
    ({"max_vectors_per_shell": 0}, "max_vectors_per_shell"), ({"max_vectors_per_shell": 2.5}, "max_vectors_per_shell"),
    ({"pos": np.zeros((4, 2))}, "pos"), ({"species": np.zeros(3, np.int8)}, "species"),
])
def test_bad_input_names_the_field(kwargs, field):
    args = {"pos": np.zeros((4, 3)), "box": 5.0, "species": np.zeros(4, np.int8)} | kwargs
    with pytest.raises(ValueError, match=field):
        structure_factors(**args)
