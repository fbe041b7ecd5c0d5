"""matplotlib helpers shared by the report's figures (Agg figures, no pyplot state)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np


def new_figure(n_panels: int, ncols_max: int = 3, width: float = 4.3, height: float = 3.4):
    from matplotlib.figure import Figure as MplFigure

    ncols = max(1, min(n_panels, ncols_max))
    nrows = max(1, math.ceil(n_panels / ncols))
    fig = MplFigure(figsize=(width * ncols, height * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[n_panels:]:
        ax.set_visible(False)
    return fig, axes[:n_panels]


def palette(n: int):
    from matplotlib import colormaps

    return [colormaps["viridis"](v) for v in np.linspace(0.0, 0.85, max(n, 1))]


def no_data(ax, text="no completed runs"):
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def seed_curve(values: np.ndarray):
    """(mean, std) over axis 0 (seeds), NaN-aware; std NaN where fewer than two seeds."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        count = np.isfinite(values).sum(axis=0)
        mean = np.nanmean(values, axis=0)
        std = np.where(count >= 2, np.nanstd(values, axis=0, ddof=1), np.nan)
    return mean, std


def plot_band(ax, phi, values, color, style="-", label=None):
    mean, std = seed_curve(values)
    if not np.isfinite(mean).any():
        return False
    ax.plot(phi, mean, style, color=color, label=label, lw=1.4)
    if np.isfinite(std).any():
        ax.fill_between(phi, mean - std, mean + std, color=color, alpha=0.2, lw=0)
    return True


def save_figure(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


