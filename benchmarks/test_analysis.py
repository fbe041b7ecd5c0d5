"""The per-sample analysis on one packing: contacts, their summary, Q~l, S(q).

The packing is the d073-x04 scene (delta = 0.73, X_S = 0.4, phi = 0.66 > phi_J, relaxed as
granjam.bench makes it), so its contact network is one the protocol sees on the loading
branch. Figure: particles analysed per second (N / median round). The fuller study, with
freud's Steinhardt beside Q~l and the error of the S(q) subsample, is studies/bench_analysis.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from granjam.analysis.contacts import contact_summary, find_contacts
from granjam.analysis.order import q_tilde
from granjam.analysis.structure import structure_factors

SCENE = "d073-x04"
pytestmark = pytest.mark.benchmark(group="analysis")
#: wave vectors per shell of the subsampled S(q) (studies/bench_analysis.py's default)
SQ_SUBSAMPLE = 192


@pytest.fixture(scope="module")
def packing(scene_configs):
    """(pos, radius, species, box, contacts) of the analysed packing; the kernels compiled."""
    config = scene_configs(SCENE)
    pos, radius, box = config["pos"], config["radius"], float(config["box"])
    species = np.asarray(config["species"], dtype=np.int8)
    contacts = find_contacts(pos, radius, box)
    contact_summary(*contacts, species)
    q_tilde(pos, box, species, *contacts[:2])
    structure_factors(pos, box, species, max_vectors_per_shell=SQ_SUBSAMPLE)
    return pos, radius, species, box, contacts


def _per_particle(figures, packing):
    figures.per_second("particles_per_s", len(packing[2]), "particles/s")


def test_find_contacts(benchmark, figures, packing):
    pos, radius, _, box, _ = packing
    benchmark(find_contacts, pos, radius, box)
    _per_particle(figures, packing)


def test_contact_summary(benchmark, figures, packing):
    *_, species, _, contacts = packing
    benchmark(contact_summary, *contacts, species)
    _per_particle(figures, packing)


def test_q_tilde(benchmark, figures, packing):
    pos, _, species, box, contacts = packing
    benchmark(q_tilde, pos, box, species, *contacts[:2])
    _per_particle(figures, packing)


def test_structure_factors_exact(benchmark, figures, packing):
    pos, _, species, box, _ = packing
    benchmark.pedantic(structure_factors, (pos, box, species), rounds=3, iterations=1)
    _per_particle(figures, packing)


def test_structure_factors_subsampled(benchmark, figures, packing):
    pos, _, species, box, _ = packing
    benchmark.pedantic(structure_factors, (pos, box, species), {"max_vectors_per_shell": SQ_SUBSAMPLE},
                       rounds=3, iterations=1)
    _per_particle(figures, packing)
