"""Furnas model (paper section 3), re-exported from granjam.params by granjam.analysis.jamming."""

import numpy as np
import pytest

from granjam.analysis import jamming


def test_x_star_and_phi_j_at_x_star():
    x_star = jamming.furnas_x_star(0.64)
    assert x_star == pytest.approx((1 - 0.64) / (2 - 0.64))
    assert x_star == pytest.approx(0.265, abs=5e-4)
    # both branches meet there
    assert jamming.furnas_lower(x_star, 0.64) == pytest.approx(jamming.furnas_upper(x_star, 0.64), rel=1e-12)
    assert float(jamming.furnas_lower(x_star, 0.64)) == pytest.approx(0.870, abs=5e-4)
    assert float(jamming.furnas_second_line(x_star, 0.64)) == pytest.approx(0.870, abs=5e-4)
    assert float(jamming.furnas_second_line(0.0, 0.64)) == pytest.approx(1.0)


def test_branches_limits_and_first_line():
    x = np.linspace(0, 1, 101)
    assert jamming.furnas_lower(0.0) == pytest.approx(jamming.PHI_MONO)
    assert jamming.furnas_upper(1.0) == pytest.approx(jamming.PHI_MONO)
    line = jamming.furnas_phi_j(x)
    np.testing.assert_allclose(line, np.minimum(jamming.furnas_lower(np.minimum(x, 0.999)), jamming.furnas_upper(x)))
    x_star = jamming.furnas_x_star()
    assert abs(x[np.argmax(line)] - x_star) < 0.01  # the first line peaks at X*_S
    assert line.max() <= float(jamming.furnas_lower(x_star)) + 1e-12
