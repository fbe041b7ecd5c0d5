"""The default phi_0, phi_max (granjam.params.default_phi_bounds) bracket the transitions:
cheap fast-rate protocol runs over (delta, X_S) points between the rule's nodes start
jammed and end unjammed on unloading (granjam.analysis.jamming.bracket_check)."""

import pytest

from granjam.analysis.jamming import bracket_check
from granjam.params import ParameterError, RunParams, default_phi_bounds
from granjam.protocol import run_protocol

#: faster than the default protocol (10x on unloading): phi_J comes out lower, so the
#: rule's lower margin is what is tested here; slower runs move phi_J up (upper margin)
FAST = dict(rate_compress=1e-2, rate_load=3e-3, rate_unload=3e-4, phi_step=0.004, keep_every=0.04, seed=1)

#: mostly off the rule's nodes, over delta in [0.15, 1] and X_S in (0, 1), the issue's
#: failing cases (delta 0.3, 0.45 x X_S 0.3, 0.4) and the default sweep's cells included
POINTS = [(0.15, 0.07), (0.15, 0.15), (0.18, 0.3), (0.22, 0.12), (0.27, 0.5), (0.3, 0.3), (0.3, 0.4), (0.45, 0.3),
          (0.45, 0.4), (0.6, 0.15), (0.73, 0.7), (0.9, 0.5),
          (0.3, 0.1), (0.73, 0.1), (0.73, 0.4)]  # the default sweep's other cells (sweeps/default.toml)


def params_at(delta, x_s):
    """The point's RunParams at the smallest particle number the minimum image allows."""
    for n in (500, 1000, 2000):
        try:
            return RunParams(n=n, delta=delta, x_s=x_s, **FAST)
        except ParameterError as err:
            if err.field != "n":
                raise
    pytest.skip(f"delta={delta}, x_s={x_s} needs more than 2000 particles")


@pytest.mark.slow
@pytest.mark.parametrize("delta, x_s", POINTS)
def test_default_bounds_bracket_the_transitions(delta, x_s):
    params = params_at(delta, x_s)
    assert (params.phi_0, params.phi_max) == default_phi_bounds(delta, x_s)
    unload = run_protocol(params).series.sel(branch="unload")
    n_large, n_small = params.counts
    check = bracket_check(unload.phi.values, unload.n_L.values, unload.n_S.values, n_large / params.n,
                          n_small / params.n)
    assert check["brackets"], f"delta={delta}, x_s={x_s}, phi {params.phi_0}-{params.phi_max}: {check['reason']}"


@pytest.mark.parametrize("delta", [0.15, 0.2, 0.25, 0.3, 0.41, 0.5, 0.73, 1.0])
def test_bounds_are_ordered_and_inside_the_valid_range(delta):
    for x_s in [0.0, 0.01, 0.05, 0.1, 0.25, 0.5, 0.75, 0.95, 1.0]:
        phi_0, phi_max = default_phi_bounds(delta, x_s)
        assert 0.3 < phi_0 < phi_max <= 0.92, (delta, x_s, phi_0, phi_max)
        assert phi_max - phi_0 >= 0.06


def test_bracket_check_names_what_is_missing():
    phi = [0.6, 0.62, 0.64, 0.66]
    ok = bracket_check(phi, [0.0, 0.1, 0.4, 0.5], [0.0, 0.0, 0.3, 0.5], 0.5, 0.5)
    assert ok["brackets"] and ok["reason"] == ""
    top_low = bracket_check(phi, [0.0, 0.1, 0.4, 0.5], [0.0, 0.0, 0.05, 0.2], 0.5, 0.5)
    assert not top_low["brackets"] and not top_low["starts_jammed"] and top_low["ends_unjammed"]
    assert "not jammed at phi_max = 0.66 (in contact: S 40 %" in top_low["reason"]
    bottom_high = bracket_check(phi, [0.45, 0.5, 0.5, 0.5], [0.0, 0.1, 0.4, 0.5], 0.5, 0.5)
    assert not bottom_high["ends_unjammed"]
    assert "still jammed at phi_0 = 0.6 (in contact: L 90 %" in bottom_high["reason"]
    # an absent species (X_S = 0) is not checked
    assert bracket_check(phi, [0.0, 0.2, 0.9, 1.0], [0.0, 0.0, 0.0, 0.0], 1.0, 0.0)["brackets"]
