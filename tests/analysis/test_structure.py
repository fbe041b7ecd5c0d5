"""Partial structure factors (paper eq. 2): naive reference, ideal gas, lattice Bragg peak."""

import math

import numpy as np
import pytest

from granjam.analysis import lattices
from granjam.analysis.structure import reciprocal_shells, structure_factor_vectors, structure_factors
from naive import structure_factor_naive


def test_vectors_equal_naive():
    rng = np.random.default_rng(5)
    n, box = 80, 7.3
    pos = rng.uniform(-box, 2 * box, (n, 3))
    species = (rng.random(n) < 0.4).astype(np.int8)
    vectors = rng.integers(-9, 10, (40, 3))
    got = structure_factor_vectors(pos, box, species, vectors)
    want = structure_factor_naive(pos, box, species, 2 * np.pi / box * vectors)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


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


def test_ideal_gas_tends_to_one():
    rng = np.random.default_rng(11)
    n, n_large = 3000, 1000
    box = 25.0
    pos = rng.uniform(0, box, (n, 3))
    species = np.array([0] * n_large + [1] * (n - n_large), np.int8)
    sf = structure_factors(pos, box, species, q_max=15.0, max_vectors_per_shell=96)
    high = sf.q > 5.0
    m = int(sf.n_vectors[high].sum())
    # for uncorrelated positions each |rho|^2 / N is exponential with mean N_nu / N, so the
    # average over m vectors has relative standard error 1 / sqrt(m); allow 5 sigma
    tol = 5.0 / math.sqrt(m)
    w = sf.n_vectors[high] / m
    assert np.sum(w * sf.s[high]) == pytest.approx(1.0, abs=tol)
    assert np.sum(w * sf.s_ll[high]) == pytest.approx(n_large / n, rel=tol)
    assert np.sum(w * sf.s_ss[high]) == pytest.approx((n - n_large) / n, rel=tol)
    assert abs(np.sum(w * sf.s_ls[high])) < tol * math.sqrt(n_large * (n - n_large)) / n
    np.testing.assert_allclose(sf.s, sf.s_ll + sf.s_ss + 2 * sf.s_ls, rtol=1e-12, atol=1e-12)


def test_simple_cubic_bragg_peak():
    lat = lattices.simple_cubic(n_cells=4)
    a = lat.box / 4
    # q = 2 pi / a (1, 0, 0): every particle in phase, S = N; off-lattice vectors give 0
    vals = structure_factor_vectors(lat.pos, lat.box, lat.species, [[4, 0, 0], [0, 4, 4], [1, 0, 0], [2, 3, 1]])
    np.testing.assert_allclose(vals[:2, 3], lat.n, rtol=1e-12)
    np.testing.assert_allclose(vals[2:, 3], 0.0, atol=1e-9)
    assert a == pytest.approx(2.0 * (1 - 1e-3))
