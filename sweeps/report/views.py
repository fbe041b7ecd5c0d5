"""Pictures of kept packings: slabs at phi_J coloured by Q~6 (the paper's Figs. 10-11 (c)-(f)) and at phi_max (Fig. 3).

Design: docs/design.md, "Packings, status and provenance".

A view is a slab through the middle of the periodic box, perpendicular to z, seen from
+z: the particles whose centre lies within the slab, drawn as discs of their radius in
box units (nearer particles on top). The slab is one diameter thick for the species
shown (a single layer), widened where that would hold fewer than about SLAB_MIN particles
of the species (at most to the whole box, and not beyond a total disc area of MAX_COVER of
the view, so that discs do not pile up), so that sparse species stay visible. Discs are never drawn smaller than
MIN_DISC of the box edge.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sweeps.report.data import KeptConfigurations, done_seeds
from sweeps.report.figures import Figure, jump_configs, pick_x_s
from sweeps.report.plotting import new_figure, no_data, save_figure

#: a slab is widened beyond one diameter where it would show fewer particles of the species than this
SLAB_MIN = 150
#: ... but not beyond the thickness at which its discs' total area is this fraction of the view
MAX_COVER = 0.5
#: colour of particles without contacts (q6 = 0 by convention) in the Q~6 views
NO_CONTACT_COLOR = "0.82"
#: smallest disc diameter, as a fraction of the box edge
MIN_DISC = 0.006
#: colour scale of Q~6 (particles above are drawn in the top colour)
Q6_RANGE = (0.0, 0.8)
SPECIES_COLORS = ("#4c72b0", "#dd8452")  # large, small


@dataclass(frozen=True)
class Slab:
    """The particles of a view: indices (into the configuration, drawing order), the slab's z range."""

    index: np.ndarray
    z_low: float
    z_high: float


def slab(config, select: np.ndarray | None = None, thickness: float | None = None) -> Slab:
    """Particles of `select` (N,) bool (default all) with centre within the mid-plane slab (module docstring).

    thickness: the slab's thickness in r_L (default: one diameter of the largest selected
    particle, widened to hold about SLAB_MIN of them where one diameter holds fewer).
    """
    n = config.pos.shape[0]
    select = np.ones(n, bool) if select is None else np.asarray(select, bool)
    box = float(config.box)
    if thickness is None:
        count = int(select.sum())
        r_max = float(config.radius[select].max()) if count else 1.0
        # widen to about SLAB_MIN particles, but never so far that the discs would cover more than MAX_COVER of the view
        target = min(SLAB_MIN, MAX_COVER * box**2 / (np.pi * r_max**2))
        thickness = max(2.0 * r_max, box * min(1.0, target / max(count, 1)))
    thickness = min(float(thickness), box)
    z = np.mod(config.pos[:, 2], box)
    low, high = 0.5 * (box - thickness), 0.5 * (box + thickness)
    inside = select & (z >= low) & (z <= high)
    index = np.flatnonzero(inside)
    return Slab(index[np.argsort(z[index], kind="stable")], low, high)


def draw_slab(ax, config, view: Slab, colors=None, values=None, cmap="viridis", value_range=Q6_RANGE):
    """Discs of the slab's particles on ax (x, y in r_L); colours: one colour per particle or values on cmap.

    Returns the collection (for a colour bar) or None when the slab is empty.
    """
    from matplotlib.collections import EllipseCollection

    box = float(config.box)
    ax.set_xlim(0.0, box)
    ax.set_ylim(0.0, box)
    ax.set_aspect("equal")
    ax.set_xlabel(r"$x / r_\mathrm{L}$")
    ax.set_ylabel(r"$y / r_\mathrm{L}$")
    if view.index.size == 0:
        no_data(ax, "no particle in the slab")
        return None
    pos = np.mod(config.pos[view.index], box)
    size = np.maximum(2.0 * config.radius[view.index], MIN_DISC * box)
    discs = EllipseCollection(size, size, np.zeros(size.size), units="xy", offsets=pos[:, :2],
                              offset_transform=ax.transData, edgecolors="0.15", linewidths=0.25)
    if values is not None:
        from matplotlib import colormaps
        from matplotlib.colors import Normalize, to_rgba

        shown = np.asarray(values, dtype=np.float64)[view.index]
        face = colormaps[cmap](Normalize(*value_range, clip=True)(shown))
        face[shown == 0.0] = to_rgba(NO_CONTACT_COLOR)  # no contact: q6 = 0 is a convention, not disorder
        discs.set_facecolor(face)
        discs.set_cmap(cmap)
        discs.set_norm(Normalize(*value_range))
    else:
        discs.set_facecolor(np.asarray(colors, dtype=object)[view.index].tolist())
    ax.add_collection(discs)
    return discs


def figures_packings_at_jamming(jam, configs: KeptConfigurations, out: Path, deltas, max_x_s: int) -> list[Figure]:
    """Figs. 10-11 (c)-(f): the kept packing at phi_J (lowest done seed) per X_S, large and small
    particles in separate panels, each particle coloured by its q6 (over all its contacts)."""
    figures = []
    for delta in deltas:
        xs = pick_x_s([x for x in jam.x_s.values if int(jam.n_done.sel(delta=delta, x_s=x))], max_x_s)
        fig, axes = new_figure(2 * max(len(xs), 1), ncols_max=2, width=4.4, height=4.1)
        if not xs:
            no_data(axes[0])
            no_data(axes[1])
        for row, x_s in enumerate(xs):
            seed = done_seeds(jam, delta, x_s)[0]
            config, _ = jump_configs(configs.get(delta, x_s, seed),
                                     float(jam.phi_j.sel(delta=delta, x_s=x_s, seed=seed)))
            for ax, (code, who) in zip(axes[2 * row:2 * row + 2], ((0, "large"), (1, "small"))):
                if config is None:
                    no_data(ax, "no kept configuration at φ_J")
                    continue
                view = slab(config, config.species == code)
                draw_slab(ax, config, view, values=config.q6)
                ax.set_title(f"$X_\\mathrm{{S}}$ = {x_s:g}, {who} ({view.index.size} in "
                             f"{view.z_low:.1f} ≤ z ≤ {view.z_high:.1f}), φ = {config.phi:.3f}, seed {seed}",
                             fontsize=8)
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize
        from matplotlib.patches import Patch

        fig.colorbar(ScalarMappable(Normalize(*Q6_RANGE), "viridis"), ax=list(axes), shrink=0.6,
                     label=r"$\tilde{Q}_6$ of the particle (all contacts)")
        fig.legend(handles=[Patch(facecolor=NO_CONTACT_COLOR, edgecolor="0.15", label="no contact")],
                   loc="outside lower center", fontsize=8)
        fig.suptitle(f"Packings at $\\phi_J$ coloured by $\\tilde{{Q}}_6$, δ = {delta:g}")
        name = f"figures/fig10_11_packings_delta{delta:g}.png"
        save_figure(fig, out / name)
        figures.append(Figure(f"packings_{delta:g}", f"Figs. 10-11 (c)-(f): packings at φ_J, δ = {delta:g}", name,
                              "The kept unloading packing at φ_J (the sample above the largest drop of n_L or "
                              "n_S nearest "
                              "to φ_J) of the lowest done seed; a slab through the middle of the box seen from "
                              "+z, large "
                              "(left) and small (right) particles apart, each disc of its radius coloured by its Q̃6 "
                              f"(scale {Q6_RANGE[0]:g} … {Q6_RANGE[1]:g}; grey: no contact; single-contact "
                              "particles have "
                              "Q̃6 = 1). The slab is one diameter of the species thick, widened where that shows few "
                              "particles (z range in the panel titles)."))
    return figures


def figure_packings_at_phi_max(jam, configs: KeptConfigurations, out: Path, max_x_s: int = 3) -> Figure:
    """Fig. 3: the kept packings at phi_max for the smallest and the largest delta with done runs, per X_S
    (at most max_x_s), large and small particles in one slab one large diameter thick."""
    deltas = [float(d) for d in jam.delta.values if int(jam.n_done.sel(delta=d).sum())]
    extremes = sorted({min(deltas), max(deltas)}) if deltas else []
    rows = []
    for delta in extremes:
        xs = pick_x_s([x for x in jam.x_s.values if int(jam.n_done.sel(delta=delta, x_s=x))], max_x_s)
        rows.append((delta, xs))
    ncols = max([len(xs) for _, xs in rows] + [1])
    fig, axes = new_figure(max(len(rows), 1) * ncols, ncols_max=ncols, width=4.2, height=4.2)
    if not rows:
        no_data(axes[0])
    for r, (delta, xs) in enumerate(rows):
        for c in range(ncols):
            ax = axes[r * ncols + c]
            if c >= len(xs):
                ax.set_visible(False)
                continue
            x_s = xs[c]
            seed = done_seeds(jam, delta, x_s)[0]
            config = next((k for k in configs.get(delta, x_s, seed) if k.label == "phi_max"), None)
            if config is None:
                no_data(ax, "no kept configuration at φ_max")
                continue
            view = slab(config, thickness=2.0 * float(config.radius.max()))
            draw_slab(ax, config, view, colors=np.asarray(SPECIES_COLORS, dtype=object)[config.species])
            counts = np.bincount(config.species[view.index], minlength=2)
            ax.set_title(f"δ = {delta:g}, $X_\\mathrm{{S}}$ = {x_s:g}, φ = {config.phi:.3f}, seed {seed}\n"
                         f"{counts[0]} large, {counts[1]} small in {view.z_low:.1f} ≤ z ≤ {view.z_high:.1f}",
                         fontsize=8)
    from matplotlib.patches import Patch

    fig.legend(handles=[Patch(color=SPECIES_COLORS[0], label="large"), Patch(color=SPECIES_COLORS[1], label="small")],
               loc="outside lower center", ncols=2, fontsize=8)
    fig.suptitle("Packings at $\\phi_\\mathrm{max}$ for the smallest and largest δ of the store")
    name = "figures/fig03_packings_phi_max.png"
    save_figure(fig, out / name)
    return Figure("packings_phi_max", "Fig. 3: packings at φ_max", name,
                  "The kept packing at φ_max (end of loading) of the lowest done seed, for the store's smallest "
                  "and largest "
                  "δ: a slab one large diameter thick through the middle of the box, seen from +z, discs of the "
                  "particles' "
                  "radii (blue: large, orange: small).")


__all__ = ["Slab", "slab", "draw_slab", "figures_packings_at_jamming", "figure_packings_at_phi_max"]
