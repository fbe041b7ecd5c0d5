"""Furnas model (paper section 3), re-exported from granjam.params by granjam.analysis.jamming.

Checked against the model's geometry, not its formulas: solid volumes V_L = 1 - X_S and
V_S = X_S (per unit solid volume) fill a box whose volume one species' random packing at
phi_m sets, and against the values the paper quotes.
"""

import numpy as np
import pytest
from scipy.optimize import brentq

from granjam.analysis import jamming

PHI_M = 0.64


def box_large_dominated(x_s, phi_m=PHI_M):
    """The large particles pack at phi_m; the (infinitely) small ones hide in their voids."""
    return (1.0 - x_s) / phi_m


def box_small_dominated(x_s, phi_m=PHI_M):
    """The small particles pack at phi_m in the space the large ones leave (solid inclusions)."""
    return (1.0 - x_s) + x_s / phi_m


def test_branches_are_the_geometric_packings():
    x = np.linspace(0.0, 0.95, 39)
    np.testing.assert_allclose(jamming.furnas_lower(x, PHI_M), 1.0 / box_large_dominated(x), rtol=1e-12)
    np.testing.assert_allclose(jamming.furnas_upper(x, PHI_M), 1.0 / box_small_dominated(x), rtol=1e-12)


def test_first_line_is_the_first_packing_to_jam():
    """Decompressing, the mixture jams when the larger of the two boxes is reached: the
    first line is the lower of the two densities at every X_S, monodisperse at both ends."""
    x = np.linspace(0.0, 1.0, 201)
    first = 1.0 / np.maximum(box_large_dominated(x), box_small_dominated(x))
    np.testing.assert_allclose(jamming.furnas_phi_j(x, PHI_M), first, rtol=1e-12)
    assert float(jamming.furnas_phi_j(0.0, PHI_M)) == pytest.approx(PHI_M)
    assert float(jamming.furnas_phi_j(1.0, PHI_M)) == pytest.approx(PHI_M)


def test_meeting_point_against_the_paper():
    """The branches meet where both boxes are equal; the paper quotes X*_S ~ 0.26 and
    phi_J(X*_S) ~ 0.87 for phi_m = 0.64."""
    x_star = brentq(lambda x: box_large_dominated(x) - box_small_dominated(x), 0.01, 0.99, xtol=1e-14)
    assert jamming.furnas_x_star(PHI_M) == pytest.approx(x_star, rel=1e-12)
    assert x_star == pytest.approx(0.26, abs=0.005)
    assert 1.0 / box_large_dominated(x_star) == pytest.approx(0.87, abs=0.005)
    assert float(jamming.furnas_phi_j(x_star - 1e-9, PHI_M)) == pytest.approx(1.0 / box_large_dominated(x_star))


def test_second_line_runs_from_the_meeting_point_to_density_one():
    """Paper section 3: an additional line emerges where the two limits meet and ends at a
    density of one (X_S = 0); it exists only below X*_S."""
    x_star = jamming.furnas_x_star(PHI_M)
    top = 1.0 / box_large_dominated(x_star)
    x = np.linspace(0.0, x_star, 11)
    line = jamming.furnas_second_line(x, PHI_M)
    assert line[0] == pytest.approx(1.0) and line[-1] == pytest.approx(top)
    assert np.all(np.diff(line) < 0) and np.all(line > 1.0 / box_large_dominated(x) - 1e-12)
    assert np.all(np.isnan(jamming.furnas_second_line(np.array([x_star + 0.01, 0.5, 1.0]), PHI_M)))
