"""Contacts, coordination, rattlers, n_L and n_S against brute force (tests/naive.py)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granjam.analysis.contacts import (
    SUMMARY_KEYS,
    backbone,
    contact_summary,
    contacts_per_particle,
    find_contacts,
)
from granjam.params import LARGE, SMALL
from naive import contacts_brute_force, summary_naive

DELTAS = (0.15, 0.41, 0.73, 1.0)


@st.composite
def packings(draw):
    """Small random bidisperse packings, some particles pushed near or across the faces."""
    delta = draw(st.sampled_from(DELTAS))
    n_large = draw(st.integers(0, 14))
    n_small = draw(st.integers(0 if n_large >= 2 else 2, 30))
    box = draw(st.floats(4.2, 9.0))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = n_large + n_small
    pos = rng.uniform(0.0, box, (n, 3))
    # put a random subset within 0.3 of a face, and some outside [0, box) entirely
    near = rng.random(n) < 0.4
    axis = rng.integers(0, 3, n)
    side = rng.random(n) < 0.5
    pos[near, axis[near]] = np.where(side[near], rng.uniform(0, 0.3, near.sum()), box - rng.uniform(0, 0.3, near.sum()))
    shift = rng.integers(-2, 3, (n, 3)) * box
    pos = pos + np.where(rng.random((n, 1)) < 0.3, shift, 0.0)
    species = np.array([LARGE] * n_large + [SMALL] * n_small, np.int8)
    radius = np.where(species == LARGE, 1.0, delta)
    return pos, radius, species, box


@settings(max_examples=60, deadline=None)
@given(packings())
def test_find_contacts_equals_brute_force(packing):
    pos, radius, species, box = packing
    got = find_contacts(pos, radius, box)
    want = contacts_brute_force(pos, radius, box)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(got[2], want[2])
    assert got[0].dtype == np.int64 and got[2].dtype == np.float64
    assert np.all(got[0] < got[1]) and np.all(got[2] > 0)


@pytest.mark.parametrize("kind", ["round-off", "polydisperse"])
def test_find_contacts_with_radii_that_are_not_two_exact_values(kind):
    """Radii that differ by round-off (one species, params.species_from_radius) or that
    are all different (polydisperse input): the same contacts as brute force."""
    rng = np.random.default_rng(7)
    n, box = 120, 9.0
    pos = rng.uniform(0.0, box, (n, 3))
    if kind == "round-off":
        radius = np.where(rng.random(n) < 0.3, 1.0, 0.41) * (1.0 + rng.uniform(-1e-12, 1e-12, n))
    else:
        radius = rng.uniform(0.3, 1.0, n)
    got = find_contacts(pos, radius, box)
    want = contacts_brute_force(pos, radius, box)
    assert len(want[0]) > 20
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)


def test_contact_across_the_boundary():
    box = 10.0
    pos = np.array([[0.05, 5.0, 5.0], [9.0, 5.0, 5.0], [5.0, 0.1, 9.95], [5.0, 9.95, 0.05]])
    radius = np.array([1.0, 1.0, 0.15, 0.15])
    pair_i, pair_j, overlap = find_contacts(pos, radius, box)
    np.testing.assert_array_equal(pair_i, [0, 2])
    np.testing.assert_array_equal(pair_j, [1, 3])
    np.testing.assert_allclose(overlap, [2.0 - 1.05, 0.3 - np.sqrt(0.15**2 + 0.1**2)], rtol=1e-12)


def test_small_box_is_rejected():
    with pytest.raises(ValueError, match="box"):
        find_contacts(np.zeros((2, 3)), np.ones(2), 3.9)


@settings(max_examples=40, deadline=None)
@given(packings())
def test_summary_equals_naive(packing):
    pos, radius, species, box = packing
    pair_i, pair_j, overlap = find_contacts(pos, radius, box)
    got = contact_summary(pair_i, pair_j, overlap, species)
    want = summary_naive(pair_i, pair_j, overlap, species)
    assert tuple(got) == SUMMARY_KEYS
    for key in SUMMARY_KEYS:
        assert got[key] == pytest.approx(want[key], rel=1e-12, abs=1e-15), key


def test_rattler_removal_cascades():
    # a complete graph K5 (every node has 4 contacts) with a pendant chain 5-6-7 attached to
    # node 0 and an isolated particle 8: the chain is removed, K5 survives; then removing
    # one K5 edge drops two nodes to 3 contacts and the whole cluster collapses
    k5 = [(a, b) for a in range(5) for b in range(a + 1, 5)]
    pairs = np.array(k5 + [(0, 5), (5, 6), (6, 7)])
    species = np.array([0, 0, 0, 1, 1, 1, 0, 1, 0], np.int8)
    overlap = np.full(len(pairs), 0.01)
    s = contact_summary(pairs[:, 0], pairs[:, 1], overlap, species)
    assert s["rattlers"] == 4  # 5, 6, 7 and the contactless 8
    assert s["n_L_nr"] == pytest.approx(3 / 9) and s["n_S_nr"] == pytest.approx(2 / 9)
    assert s["n_L"] == pytest.approx(4 / 9) and s["n_S"] == pytest.approx(4 / 9)
    assert s["z"] == pytest.approx(2 * 13 / 9)
    assert (s["contacts_LL"], s["contacts_SS"], s["contacts_LS"]) == (3.0, 1.0, 9.0)
    alive, degree = backbone(pairs[:, 0], pairs[:, 1], 9)
    np.testing.assert_array_equal(alive, [True] * 5 + [False] * 4)
    np.testing.assert_array_equal(degree, [4] * 5 + [0] * 4)
    cut = pairs[1:]  # remove edge (0, 1)
    s = contact_summary(cut[:, 0], cut[:, 1], overlap[1:], species)
    assert s["rattlers"] == 9 and s["n_L_nr"] == 0 and s["n_S_nr"] == 0


def test_summary_without_contacts():
    empty = np.empty(0, np.int64)
    s = contact_summary(empty, empty, np.empty(0), np.array([0, 1, 1], np.int8))
    assert s == {**{k: 0.0 for k in SUMMARY_KEYS}, "rattlers": 3.0}


def test_contacts_per_particle_and_validation():
    np.testing.assert_array_equal(contacts_per_particle(np.array([0, 0]), np.array([1, 2]), 4), [2, 1, 1, 0])
    with pytest.raises(ValueError, match="pair_i"):
        contact_summary(np.array([0]), np.array([5]), np.array([0.1]), np.zeros(3, np.int8))
    with pytest.raises(ValueError, match="species"):
        contact_summary(np.array([0]), np.array([1]), np.array([0.1]), np.array([0, 2], np.int8))
