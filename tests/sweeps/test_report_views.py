"""The report's packing views and P(Q~6) particle sets, drawn from the configurations of a real store."""

import numpy as np
import pytest
from matplotlib.figure import Figure as MplFigure
from matplotlib.image import imread

import sweeps
from granjam.analysis.contacts import contacts_per_particle, find_contacts
from sweeps import reductions as R
from sweeps.report.data import KeptConfigurations
from sweeps.report.figures import q6_sets
from sweeps.report.views import draw_slab, figure_packings_at_phi_max, figures_packings_at_jamming, slab


def test_a_slab_draws_the_stored_particles_at_their_positions_and_radii(faulty_store):
    path, _ = faulty_store
    config = next(c for c in sweeps.load_configurations(path, 0.73, 0.3, 0) if c.label == "phi_max")
    view = slab(config, config.species == 0)
    z = config.pos[:, 2]
    expected = np.flatnonzero((config.species == 0) & (z >= view.z_low) & (z <= view.z_high))
    assert view.index.size > 10 and sorted(view.index) == sorted(expected)
    assert view.z_high - view.z_low >= 2.0  # at least one large diameter
    ax = MplFigure().subplots()
    discs = draw_slab(ax, config, view, values=config.q6)
    np.testing.assert_array_equal(discs.get_offsets(), config.pos[view.index, :2])
    colours = discs.get_facecolor()
    assert len(colours) == view.index.size and len({tuple(c) for c in colours}) > 3  # coloured by q6, not uniform


def test_views_are_drawn_from_the_store_and_are_not_blank(faulty_store, tmp_path):
    path, _ = faulty_store
    jam = R.jamming_lines(sweeps.open_results(path), n=200)
    configs = KeptConfigurations(path)
    figures = figures_packings_at_jamming(jam, configs, tmp_path, [0.73], 4)
    figures.append(figure_packings_at_phi_max(jam, configs, tmp_path))
    assert [f.file for f in figures] == [
        "figures/fig10_11_packings_delta0.73.png",
        "figures/fig03_packings_phi_max.png",
    ]
    for f in figures:
        image = imread(tmp_path / f.file)
        assert image.shape[0] > 300 and image.shape[1] > 300
        assert float(image[..., :3].std()) > 0.1, f.file  # discs, not an empty frame


def test_the_backbone_set_leaves_out_rattlers_and_single_contact_particles(faulty_store):
    path, _ = faulty_store
    kept = sweeps.load_configurations(path, 0.73, 0.1, 0)
    config = next(c for c in kept if c.label == "phi_max")
    sets = q6_sets(config)
    pair_i, pair_j, _ = find_contacts(config.pos, config.radius, config.box)
    degree = contacts_per_particle(pair_i, pair_j, config.pos.shape[0])
    np.testing.assert_array_equal(sets["contact"], degree > 0)
    assert not (sets["backbone"] & ~sets["contact"]).any() and (degree[sets["backbone"]] >= 4).all()
    single = degree == 1
    # one bond: |q6| = 1 exactly (the spike of P(Q~6)); such particles are never in the backbone
    np.testing.assert_allclose(config.q6[single], 1.0, rtol=1e-12)
    assert not (sets["backbone"] & single).any()
    assert sets["backbone"].sum() > 0.5 * config.pos.shape[0]  # at phi_max most particles carry load
    assert single.any() or pytest.skip("no single-contact particle in this packing")
