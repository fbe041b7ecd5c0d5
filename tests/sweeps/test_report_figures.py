"""Fig. 6 of the report (sweeps/report/figures.py) on a synthetic reduction (pure, no store)."""

import numpy as np
import xarray as xr

from sweeps.report import figures


def test_fig6_draws_a_second_transition_solid_only_where_most_seeds_show_it(tmp_path, monkeypatch):
    """The tables and X*_S count a cell as two-transition when more than half its seeds
    are; Fig. 6 follows: a second step in fewer seeds is a cross, not a solid symbol."""
    x_s = [0.05, 0.1, 0.15]
    jam = xr.Dataset({"phi_j_mean": ("x_s", [0.66, 0.70, 0.72]), "phi_j_std": ("x_s", [0.001, 0.001, 0.001]),
                      "phi_j_2_mean": ("x_s", [0.68, 0.85, np.nan]), "phi_j_2_std": ("x_s", [np.nan, 0.002, np.nan]),
                      "two_transitions_cell": ("x_s", [False, True, False])},
                     coords={"x_s": x_s}).expand_dims(delta=[0.3])
    saved = {}
    monkeypatch.setattr(figures, "save_figure", lambda fig, path: saved.setdefault("fig", fig))
    figures.figure_phi_j(jam, tmp_path)
    ax = saved["fig"].axes[0]
    solid = [(list(line.get_xdata()), list(line.get_ydata())) for line in ax.lines
             if line.get_marker() == "o" and line.get_markerfacecolor() != "none"]
    crosses = [(list(line.get_xdata()), list(line.get_ydata())) for line in ax.lines if line.get_marker() == "x"]
    assert solid == [([0.1], [0.85])]
    assert crosses == [([0.05], [0.68])]
    assert "second step in a minority of seeds" in [t.get_text() for t in ax.get_legend().get_texts()]
