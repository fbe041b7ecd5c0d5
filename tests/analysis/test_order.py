"""Local contact orientational order Q~_l (paper eq. 3): lattices, naive reference, partials."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from granjam.analysis import lattices, order
from granjam.analysis.contacts import contacts_per_particle, find_contacts
from granjam.analysis.order import CONFIGS, ELLS, Steinhardt, particle_q, q_tilde
from granjam.params import LARGE, SMALL
from naive import q_particle_naive, q_tilde_naive

ROW = {c: k for k, c in enumerate(CONFIGS)}
COL = {ell: k for k, ell in enumerate(ELLS)}


def contacts(lat):
    pair_i, pair_j, _ = find_contacts(lat.pos, lat.radius, lat.box)
    return pair_i, pair_j


# literature values quoted by issue 3 (5 digits) and the module's float64 constants
@pytest.mark.parametrize(
    "make, n_contacts, expected",
    [
        (lattices.fcc, 12, {4: 0.19094, 6: 0.57452}),
        (lattices.hcp, 12, {4: 0.09722, 6: 0.48476}),
        (lattices.bcc, 8, {6: 0.62854}),
        (lattices.simple_cubic, 6, {4: 0.76376, 6: 0.35355}),
    ],
)
def test_perfect_lattices(make, n_contacts, expected):
    lat = make()
    pair_i, pair_j = contacts(lat)
    np.testing.assert_array_equal(contacts_per_particle(pair_i, pair_j, lat.n)[lat.bulk], n_contacts)
    q = particle_q(lat.pos, lat.box, lat.species, pair_i, pair_j)[lat.bulk, order.NEIGHBOURS_ALL]
    for ell, value in expected.items():
        np.testing.assert_allclose(q[:, COL[ell]], value, atol=5e-6)
        const = getattr(order, f"PERFECT_{lat.name.upper().replace('BCC', 'BCC8')}_Q{ell}")
        np.testing.assert_allclose(q[:, COL[ell]], const, atol=1e-9)
    if lat.bulk.all():  # periodic lattice: Q~ = q of every particle, q6 output matches
        table, q6 = q_tilde(lat.pos, lat.box, lat.species, pair_i, pair_j)
        np.testing.assert_allclose(table[ROW["all"]], q[0], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(q6, q[:, COL[6]], rtol=1e-12)


def test_constants_match_naive_reference():
    lat = lattices.fcc()
    pair_i, pair_j = contacts(lat)
    q6 = q_particle_naive(lat.pos, lat.box, lat.species, pair_i, pair_j, 6, 0)
    assert q6 == pytest.approx(order.PERFECT_FCC_Q6, abs=1e-10)
    # freud's float32 constant agrees to its precision
    assert order.PERFECT_FCC_Q6 == pytest.approx(0.57452416, abs=2e-7)


def test_small_centre_in_cube_of_large():
    lat = lattices.cube_with_centre()
    pair_i, pair_j = contacts(lat)
    counts = contacts_per_particle(pair_i, pair_j, lat.n)
    np.testing.assert_array_equal(counts, [4] * 8 + [8])
    table, q6 = q_tilde(lat.pos, lat.box, lat.species, pair_i, pair_j)
    # SL: the small centre with its 8 large contacts along the cube diagonals = BCC(8) shell
    assert table[ROW["SL"], COL[8]] == pytest.approx(order.PERFECT_BCC8_Q8 / 9, rel=1e-10)
    assert table[ROW["SL"], COL[6]] == pytest.approx(order.PERFECT_BCC8_Q6 / 9, rel=1e-10)
    assert table[ROW["SL"], COL[3]] == pytest.approx(0.0, abs=1e-14)  # centrosymmetric shell
    # LS: each large corner has one small contact, q = 1 for a single bond at every l
    np.testing.assert_allclose(table[ROW["LS"]], 8 / 9, rtol=1e-12)
    np.testing.assert_allclose(table[ROW["SS"]], 0.0)
    assert q6[8] == pytest.approx(order.PERFECT_BCC8_Q6, rel=1e-10)


def test_cscl_partial_decomposition():
    lat = lattices.cscl()
    pair_i, pair_j = contacts(lat)
    counts = contacts_per_particle(pair_i, pair_j, lat.n)
    np.testing.assert_array_equal(counts[lat.species == LARGE], 14)
    np.testing.assert_array_equal(counts[lat.species == SMALL], 8)
    table, _ = q_tilde(lat.pos, lat.box, lat.species, pair_i, pair_j)
    half = 0.5  # N_L / N = N_S / N
    for ell in (4, 6, 8):
        assert table[ROW["LL"], COL[ell]] == pytest.approx(half * getattr(order, f"PERFECT_SC_Q{ell}"), rel=1e-9)
        assert table[ROW["LS"], COL[ell]] == pytest.approx(half * getattr(order, f"PERFECT_BCC8_Q{ell}"), rel=1e-9)
        assert table[ROW["SL"], COL[ell]] == pytest.approx(half * getattr(order, f"PERFECT_BCC8_Q{ell}"), rel=1e-9)
    np.testing.assert_array_equal(table[ROW["SS"]], 0.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["fcc", "hcp", "random"]))
def test_rotation_invariance(seed, kind):
    rng = np.random.default_rng(seed)
    if kind == "random":
        n = 30
        pos = rng.normal(0.0, 1.2, (n, 3))
        species = rng.integers(0, 2, n).astype(np.int8)
        radius = np.where(species == LARGE, 1.0, 0.6)
    else:
        lat = getattr(lattices, kind)(n_cells=3) if kind == "hcp" else lattices.fcc(n_cells=2)
        pos = lat.pos - lat.pos.mean(axis=0)
        species = lat.species
        radius = lat.radius
    box = 4.0 * (np.abs(pos).max() + 2.0) + 10.0  # isolated cluster: no periodic contacts
    rot = Rotation.random(random_state=seed).as_matrix()
    pair_i, pair_j, _ = find_contacts(pos + box / 2, radius, box)
    q0 = particle_q(pos + box / 2, box, species, pair_i, pair_j)
    q1 = particle_q(pos @ rot.T + box / 2, box, species, pair_i, pair_j)
    np.testing.assert_allclose(q1, q0, atol=1e-11)


def random_bidisperse(seed, n_large, n_small, delta, phi):
    rng = np.random.default_rng(seed)
    species = np.array([LARGE] * n_large + [SMALL] * n_small, np.int8)
    radius = np.where(species == LARGE, 1.0, delta)
    box = (np.sum(4 / 3 * np.pi * radius**3) / phi) ** (1 / 3)
    return rng.uniform(0, box, (len(species), 3)), radius, species, box


@pytest.mark.parametrize("seed, delta", [(1, 0.73), (2, 0.41), (3, 1.0)])
def test_kernel_equals_naive_per_particle(seed, delta):
    pos, radius, species, box = random_bidisperse(seed, 20, 25, delta, 0.45)
    pair_i, pair_j, _ = find_contacts(pos, radius, box)
    assert len(pair_i) > 20
    q = particle_q(pos, box, species, pair_i, pair_j)
    for i in range(len(species)):
        for a, ell in enumerate(ELLS):
            for cls, nb in ((0, None), (1, LARGE), (2, SMALL)):
                want = q_particle_naive(pos, box, species, pair_i, pair_j, ell, i, nb)
                assert q[i, cls, a] == pytest.approx(want, abs=1e-12), (i, ell, nb)
    table, q6 = q_tilde(pos, box, species, pair_i, pair_j)
    for config in ("all", "LS", "SL"):
        expected = q_tilde_naive(pos, box, species, pair_i, pair_j, 6, config)
        assert table[ROW[config], COL[6]] == pytest.approx(expected, abs=1e-12)


def test_partial_normalisation_and_counts():
    # one large-small contact, one large-large contact, one isolated small particle
    box = 20.0
    pos = np.array([[5.0, 5, 5], [6.5, 5, 5], [10, 10, 10], [11.9, 10.3, 10.1], [15, 15, 15]])
    species = np.array([LARGE, SMALL, LARGE, LARGE, SMALL], np.int8)
    radius = np.where(species == LARGE, 1.0, 0.7)
    pair_i, pair_j, _ = find_contacts(pos, radius, box)
    np.testing.assert_array_equal(pair_i, [0, 2])
    table, q6 = q_tilde(pos, box, species, pair_i, pair_j)
    n = 5
    np.testing.assert_allclose(table[ROW["all"]], 4 / n)  # every contacting particle has q = 1
    np.testing.assert_allclose(table[ROW["LL"]], 2 / n)
    np.testing.assert_allclose(table[ROW["LS"]], 1 / n)
    np.testing.assert_allclose(table[ROW["SL"]], 1 / n)
    np.testing.assert_allclose(table[ROW["SS"]], 0.0)
    np.testing.assert_allclose(q6, [1, 1, 1, 1, 0])


def test_zero_before_any_contact():
    pos, radius, species, box = random_bidisperse(4, 30, 30, 0.5, 0.001)
    pair_i, pair_j, _ = find_contacts(pos, radius, box)
    assert len(pair_i) == 0
    table, q6 = q_tilde(pos, box, species, pair_i, pair_j)
    assert table.shape == (5, 4) and q6.shape == (60,)
    np.testing.assert_array_equal(table, 0.0)
    np.testing.assert_array_equal(q6, 0.0)


def test_steinhardt_front_end():
    lat = lattices.fcc()
    pair_i, pair_j = contacts(lat)
    st_ = Steinhardt()
    with pytest.raises(RuntimeError, match="compute"):
        _ = st_.particle_order
    st_.compute(lat.pos, lat.box, lat.species, pair_i, pair_j)
    np.testing.assert_allclose(st_.particle_order[:, COL[6]], order.PERFECT_FCC_Q6, atol=1e-9)
    table, _ = q_tilde(lat.pos, lat.box, lat.species, pair_i, pair_j)
    np.testing.assert_array_equal(st_.q_tilde, table)


def test_q6_histograms_per_species():
    lat = lattices.cscl()
    pair_i, pair_j = contacts(lat)
    _, q6 = q_tilde(lat.pos, lat.box, lat.species, pair_i, pair_j)
    q6 = np.append(q6, 0.0)  # plus one contactless large particle, left out
    species = np.append(lat.species, LARGE)
    h = order.q6_histograms(q6, species, bins=100)
    assert (h.n_large, h.n_small) == (27, 27)
    width = np.diff(h.edges)
    assert np.sum(h.large * width) == pytest.approx(1.0) and np.sum(h.small * width) == pytest.approx(1.0)
    # all small particles sit in the bin of the BCC(8) value
    k = np.searchsorted(h.edges, order.PERFECT_BCC8_Q6) - 1
    assert h.small[k] * width[k] == pytest.approx(1.0)
    counts = contacts_per_particle(pair_i, pair_j, lat.n)
    h2 = order.q6_histograms(q6[:-1], lat.species, bins=100, contacts=counts)
    np.testing.assert_allclose(h2.small, h.small)


def test_absent_species_give_nan_not_zero():
    """A configuration that cannot occur has no value (0 would read as "no order"): a
    one-species packing has NaN for every row that needs the other species, in q_tilde and
    in Steinhardt; a species that is present but has no contacts still gives 0."""
    lat = lattices.fcc()
    pair_i, pair_j = contacts(lat)
    q = particle_q(lat.pos, lat.box, lat.species, pair_i, pair_j)
    cases = ((LARGE, ("all", "LL"), ("SS", "LS", "SL")), (SMALL, ("all", "SS"), ("LL", "LS", "SL")))
    for code, defined, undefined in cases:
        species = np.full(lat.n, code, np.int8)
        table, _ = q_tilde(lat.pos, lat.box, species, pair_i, pair_j)
        for config in defined:
            np.testing.assert_allclose(table[ROW[config]], q[:, 0, :].mean(axis=0), rtol=1e-12)
        for config in undefined:
            assert np.isnan(table[ROW[config]]).all(), config
        stein = Steinhardt().compute(lat.pos, lat.box, species, pair_i, pair_j)
        np.testing.assert_array_equal(np.isnan(stein.q_tilde), np.isnan(table))
    # JSON form: NaN becomes None
    table, _ = q_tilde(lat.pos, lat.box, lat.species, pair_i, pair_j)
    as_dict = order.q_tilde_dict(table)
    assert as_dict["SS"]["6"] is None and as_dict["LL"]["6"] == pytest.approx(order.PERFECT_FCC_Q6, abs=1e-9)
