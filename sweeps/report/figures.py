"""The paper's figures from a store's series and kept configurations (Figs. 4-11, 13-14, bulk modulus)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sweeps import reductions as R
from sweeps.report.data import KeptConfigurations, done_seeds
from sweeps.report.plotting import new_figure, no_data, palette, plot_band, save_figure

#: size ratios of the paper's structure figures; the store's nearest delta to each is used
PAPER_SQ_DELTAS = (0.15, 0.73)
#: S(q) and P(Q~6) figures show at most this many X_S per delta (evenly chosen)
MAX_X_S = 4
HCP_Q6 = 0.48  # paper section 5.1 (granjam.analysis.order.PERFECT_HCP_Q6 = 0.4848)
FCC_Q6 = 0.57  # paper section 5.1 (granjam.analysis.order.PERFECT_FCC_Q6 = 0.5745)


@dataclass(frozen=True)
class Figure:
    """One figure of the report: key, title, file (relative to the report folder), caption."""

    key: str
    title: str
    file: str
    caption: str


def _per_delta_curves(ds, jam, out: Path, name: str, curves, ylabel: str, title: str, mark: str | None = None) -> None:
    """One panel per delta, one colour per x_s; curves: [(DataArray over (delta,x_s,seed,phi), style, label)]."""
    deltas = ds.delta.values
    fig, axes = new_figure(len(deltas))
    colors = palette(ds.sizes["x_s"])
    phi = ds.phi.values
    for ax, delta in zip(axes, deltas):
        drawn = False
        for j, x_s in enumerate(ds.x_s.values):
            for k, (values, style, _label) in enumerate(curves):
                v = values.sel(delta=delta, x_s=x_s).transpose("seed", "phi").values
                lab = f"$X_\\mathrm{{S}}$ = {x_s:g}" if k == 0 else None
                drawn |= plot_band(ax, phi, v, colors[j], style, lab)
            if mark is not None:
                m = float(jam[f"{mark}_mean"].sel(delta=delta, x_s=x_s))
                if math.isfinite(m):
                    ax.axvline(m, color=colors[j], ls=":", lw=0.9)
        if len(curves) > 1 and drawn:
            for _values, style, label in curves:
                ax.plot([], [], style, color="0.3", label=label)
        ax.set_title(f"δ = {delta:g}")
        ax.set_xlabel(r"$\phi$")
        ax.set_ylabel(ylabel)
        if drawn:
            ax.legend(fontsize=7)
        else:
            no_data(ax)
    fig.suptitle(title)
    save_figure(fig, out / name)


def figure_n_contact(ds, jam, out: Path) -> Figure:
    name = "figures/fig04_n_vs_phi.png"
    unload = ds[["n_L", "n_S"]].sel(branch="unload")
    _per_delta_curves(ds, jam, out, name, [(unload.n_L, "-", r"$n_\mathrm{L}$"), (unload.n_S, "--", r"$n_\mathrm{S}$")],
                      r"$n_\mathrm{L} = N^c_\mathrm{L}/N$,  $n_\mathrm{S} = N^c_\mathrm{S}/N$",
                      "Fraction of large and small particles in contact (unloading)")
    return Figure("n_vs_phi", "Fig. 4: n_L and n_S versus φ", name,
                  "Unloading branch, mean over seeds (band: ± one standard deviation).")


def figure_derivatives(ds, jam, out: Path) -> Figure:
    name = "figures/fig05_dn_dphi.png"
    d_l, d_s = R.unloading_derivative(ds, "n_L"), R.unloading_derivative(ds, "n_S")
    _per_delta_curves(ds, jam, out, name, [(d_l, "-", r"$\partial n_\mathrm{L}/\partial\phi$"),
                                           (d_s, "--", r"$\partial n_\mathrm{S}/\partial\phi$")],
                      r"$\partial n_\nu / \partial \phi$", "Derivatives of n_L and n_S (five-point, unloading)",
                      mark="phi_j")
    return Figure("dn_dphi", "Fig. 5: ∂n_L/∂φ and ∂n_S/∂φ", name,
                  "Five-point derivative per run, mean over seeds; dotted lines: φ_J (seed mean). The maxima define "
                  "φ_J^L and φ_J^S.")


def figure_phi_j(jam, out: Path) -> Figure:
    from granjam.params import PHI_MONO, furnas_phi_j, furnas_second_line, furnas_x_star

    name = "figures/fig06_phi_j_vs_x_s.png"
    fig, (ax,) = new_figure(1, width=6.0, height=4.6)
    x = np.linspace(0.0, 1.0, 501)
    ax.plot(x, furnas_phi_j(x), "-", color="k", lw=1.0, label="Furnas model")
    x2 = np.linspace(0.0, furnas_x_star(), 100)
    ax.plot(x2, furnas_second_line(x2), "-.", color="k", lw=1.0, label="Furnas additional line")
    ax.axhline(PHI_MONO, ls="--", color="0.5", lw=1.0, label=r"$\phi_J^\mathrm{mono}$")
    markers = "osD^v<>ph*"
    colors = palette(jam.sizes["delta"])
    drawn = minority_drawn = False
    for i, delta in enumerate(jam.delta.values):
        c = jam.sel(delta=delta)
        xs = c.x_s.values
        m, s = c.phi_j_mean.values, c.phi_j_std.values
        ok = np.isfinite(m)
        if ok.any():
            drawn = True
            ax.errorbar(xs[ok], m[ok], yerr=np.nan_to_num(s[ok]), fmt=markers[i % len(markers)], mfc="none",
                        color=colors[i], capsize=2, label=f"δ = {delta:g}")
        m2, s2 = c.phi_j_2_mean.values, c.phi_j_2_std.values
        # solid: cells that show two transitions (in more than half their seeds, the
        # tables' and X*_S's rule); a second step in fewer seeds is drawn apart, as a cross
        majority = c.two_transitions_cell.values.astype(bool)
        ok2 = np.isfinite(m2) & majority
        if ok2.any():
            ax.errorbar(xs[ok2], m2[ok2], yerr=np.nan_to_num(s2[ok2]), fmt=markers[i % len(markers)], color=colors[i],
                        capsize=2)
        minority = np.isfinite(m2) & ~majority
        if minority.any():
            ax.plot(xs[minority], m2[minority], "x", color=colors[i], ms=5,
                    label=None if minority_drawn else "second step in a minority of seeds")
            minority_drawn = True
    ax.set_xlim(0.0, 1.0)
    ax.set_xlabel(r"$X_\mathrm{S}$")
    ax.set_ylabel(r"$\phi_J$")
    if not drawn:
        no_data(ax)
    ax.legend(fontsize=7, title="open: first, solid: second transition", title_fontsize=7)
    ax.set_title("Jamming density versus small-particle concentration")
    save_figure(fig, out / name)
    return Figure("phi_j", "Fig. 6: φ_J versus X_S", name,
                  "Mean ± std over seeds. Open symbols: first (or only) transition; solid: second transition "
                  "(cells with two transitions in more than half their seeds; the mean over those runs); crosses: a "
                  "second step in fewer than half the seeds. Solid line: Furnas model, dash-dotted: its additional "
                  "line, dashed: φ_J^mono = 0.64.")


def jump_configs(configs, target: float):
    """(config at phi_J, species letter) among jump_L / jump_S nearest to target; (None, None) if none."""
    best, letter = None, None
    for c in configs:
        if c.label in ("jump_L", "jump_S") and math.isfinite(target):
            if best is None or abs(c.phi - target) < abs(best.phi - target) - 1e-12:
                best, letter = c, c.label[-1]
    return best, letter


def _below(configs, letter):
    return next((c for c in configs if c.label == f"below_jump_{letter}"), None)


def chosen_deltas(deltas, wanted=None) -> list[float]:
    """The store's delta nearest to each wanted value (default PAPER_SQ_DELTAS), unique, sorted."""
    deltas = np.asarray(deltas, dtype=np.float64)
    if deltas.size == 0:
        return []
    wanted = PAPER_SQ_DELTAS if wanted is None else wanted
    return sorted({float(deltas[np.argmin(np.abs(deltas - w))]) for w in wanted})


def pick_x_s(x_values, limit: int) -> list[float]:
    """At most `limit` X_S values, evenly spread over the sorted list (ends included)."""
    x_values = sorted(float(x) for x in x_values)
    if len(x_values) <= limit:
        return x_values
    idx = np.unique(np.round(np.linspace(0, len(x_values) - 1, limit)).astype(int))
    return [x_values[i] for i in idx]


def _sq_panels(fig_axes, curves):
    """curves: [(StructureFactors, label, color, style)] on 4 panels: total, LL, SS, mix."""
    labels = [r"$S(q)$", r"$S_\mathrm{LL}(q)$", r"$S_\mathrm{SS}(q)$", r"$S_\mathrm{mix}(q) = S_\mathrm{LS}(q)$"]
    fields = ["s", "s_ll", "s_ss", "s_ls"]
    for ax, field, label in zip(fig_axes, fields, labels):
        for sf, lab, color, style in curves:
            ax.plot(sf.q, getattr(sf, field), style, color=color, lw=1.1, label=lab)
        ax.set_xlabel(r"$q\,r_\mathrm{L}$")
        ax.set_ylabel(label)
        if curves:
            ax.legend(fontsize=7)
        else:
            no_data(ax, "no kept configuration")


def figures_structure_factor(jam, configs: KeptConfigurations, out: Path, deltas, max_x_s: int,
                             q_max: float) -> list[Figure]:
    """Figs. 7-8 (S(q) at phi_J per X_S, chosen deltas, one seed) and Fig. 9 (before / at the transitions)."""
    from granjam.analysis.structure import structure_factors

    figures = []
    for delta in deltas:
        xs = pick_x_s([x for x in jam.x_s.values if int(jam.n_done.sel(delta=delta, x_s=x))], max_x_s)
        colors = palette(len(xs))
        curves = []
        for color, x_s in zip(colors, xs):
            seed = done_seeds(jam, delta, x_s)[0]
            target = float(jam.phi_j.sel(delta=delta, x_s=x_s, seed=seed))
            config, _ = jump_configs(configs.get(delta, x_s, seed), target)
            if config is None:
                continue
            sf = structure_factors(config.pos, config.box, config.species, q_max=q_max)
            curves.append((sf, f"$X_\\mathrm{{S}}$ = {x_s:g} (seed {seed}, φ = {config.phi:.3f})", color, "-"))
        fig, axes = new_figure(4, ncols_max=2)
        _sq_panels(axes, curves)
        fig.suptitle(f"Total and partial structure factors at $\\phi_J$, δ = {delta:g}")
        name = f"figures/fig07_08_sq_delta{delta:g}.png"
        save_figure(fig, out / name)
        figures.append(Figure(f"sq_{delta:g}", f"Figs. 7-8: S(q) at φ_J, δ = {delta:g}", name,
                              "Kept unloading configuration at φ_J (the sample above the largest drop of n_L "
                              "or n_S nearest "
                              "to φ_J), one seed per X_S."))
    # Fig. 9: before, at the first and at the second transition, for one cell
    cell = _fig9_cell(jam, deltas)
    fig, axes = new_figure(4, ncols_max=2)
    curves, where = [], "no completed run"
    if cell is not None:
        delta, x_s, seed = cell
        kept = configs.get(delta, x_s, seed)
        first, letter = jump_configs(kept, float(jam.phi_j.sel(delta=delta, x_s=x_s, seed=seed)))
        second, _ = jump_configs([c for c in kept if first is None or c.label != first.label],
                                  float(jam.phi_j_2.sel(delta=delta, x_s=x_s, seed=seed)))
        before = _below(kept, letter) if letter else None
        for config, text, color, style in ((before, "before", "tab:gray", "--"),
                                           (first, "at first $\\phi_J$", "tab:blue", "-"),
                                           (second, "at second $\\phi_J$", "tab:red", "-")):
            if config is not None:
                sf = structure_factors(config.pos, config.box, config.species, q_max=q_max)
                curves.append((sf, f"{text} (φ = {config.phi:.3f})", color, style))
        where = f"δ = {delta:g}, $X_\\mathrm{{S}}$ = {x_s:g}, seed {seed}"
    _sq_panels(axes, curves)
    fig.suptitle(f"S(q) before and at the jamming transitions, {where}")
    name = "figures/fig09_sq_before_at.png"
    save_figure(fig, out / name)
    figures.append(Figure("sq_before_at", "Fig. 9: S(q) before and at the transitions", name,
                          "Before: the kept sample just below the largest drop (below_jump); at: the sample above "
                          "it. The cell "
                          "is the lowest X_S with two transitions at the smallest such δ, else the lowest X_S of "
                          "the first "
                          "chosen δ."))
    return figures


def _fig9_cell(jam, deltas):
    for delta in sorted(float(d) for d in jam.delta.values):
        for x_s in sorted(float(x) for x in jam.x_s.values):
            c = jam.sel(delta=delta, x_s=x_s)
            for seed, two, done in zip(c.seed.values, c.two_transitions.values, c.done.values):
                if done and two:
                    return delta, x_s, int(seed)
    for delta in deltas:
        for x_s in sorted(float(x) for x in jam.x_s.values):
            seeds = done_seeds(jam, delta, x_s)
            if seeds:
                return delta, x_s, seeds[0]
    return None


#: the two particle sets of the P(Q~6) figures: key, panel title
Q6_SETS = (("contact", "all particles in contact"),
           ("backbone", "without rattlers and single-contact particles"))


def q6_sets(config) -> dict[str, np.ndarray]:
    """Masks (N,) bool of Q6_SETS for a kept configuration: particles with >= 1 contact; the
    backbone left by iterative rattler removal (>= 4 contacts among non-rattlers, so no
    single-contact particle), granjam.analysis.contacts.backbone."""
    from granjam.analysis.contacts import backbone, contacts_per_particle, find_contacts

    pair_i, pair_j, _ = find_contacts(config.pos, config.radius, config.box)
    n = config.pos.shape[0]
    alive, _ = backbone(pair_i, pair_j, n)
    return {"contact": contacts_per_particle(pair_i, pair_j, n) > 0, "backbone": alive}


def figures_q6_distribution(jam, configs: KeptConfigurations, out: Path, deltas, max_x_s: int) -> list[Figure]:
    """Figs. 10-11: P(Q~6) of large and small particles at phi_J (pooled over done seeds), for the
    two particle sets of Q6_SETS side by side (left: all in contact, right: backbone)."""
    from granjam.analysis.order import q6_histograms

    figures = []
    for delta in deltas:
        xs = pick_x_s([x for x in jam.x_s.values if int(jam.n_done.sel(delta=delta, x_s=x))], max_x_s)
        fig, axes = new_figure(2 * max(len(xs), 1), ncols_max=2, width=4.6)
        if not xs:
            no_data(axes[0])
            no_data(axes[1])
        for row, x_s in enumerate(xs):
            pools = {at: {"q6": [], "species": [], **{key: [] for key, _ in Q6_SETS}} for at in ("phi_j", "phi_j_2")}
            for seed in done_seeds(jam, delta, x_s):
                kept = configs.get(delta, x_s, seed)
                first, _ = jump_configs(kept, float(jam.phi_j.sel(delta=delta, x_s=x_s, seed=seed)))
                if first is None:
                    continue
                second, _ = jump_configs([c for c in kept if c.label != first.label],
                                         float(jam.phi_j_2.sel(delta=delta, x_s=x_s, seed=seed)))
                for at, config in (("phi_j", first), ("phi_j_2", second)):
                    if config is None:
                        continue
                    pools[at]["q6"].append(config.q6)
                    pools[at]["species"].append(config.species)
                    for key, mask in q6_sets(config).items():
                        pools[at][key].append(mask)
            for ax, (key, title) in zip(axes[2 * row:2 * row + 2], Q6_SETS):
                drawn = False
                for at, style, text in (("phi_j", "-", "at $\\phi_J$"), ("phi_j_2", "--", "at second $\\phi_J$")):
                    pool = pools[at]
                    if not pool["q6"]:
                        continue
                    h = q6_histograms(np.concatenate(pool["q6"]), np.concatenate(pool["species"]), bins=40,
                                      contacts=np.concatenate(pool[key]).astype(np.int64))
                    centres = 0.5 * (h.edges[1:] + h.edges[:-1])
                    for values, count, color, who in ((h.large, h.n_large, "tab:blue", "large"),
                                                      (h.small, h.n_small, "tab:orange", "small")):
                        if count:
                            ax.plot(centres, values, style, color=color, lw=1.2, label=f"{who} {text} ({count})")
                            drawn = True
                ax.axvline(HCP_Q6, ls="--", color="0.4", lw=0.8)
                ax.axvline(FCC_Q6, ls=":", color="0.4", lw=0.8)
                ax.set_title(f"$X_\\mathrm{{S}}$ = {x_s:g}: {title}", fontsize=9)
                ax.set_xlabel(r"$\tilde{Q}_6$")
                ax.set_ylabel(r"$P(\tilde{Q}_6)$")
                if drawn:
                    ax.legend(fontsize=7)
                elif pools["phi_j"]["q6"]:
                    no_data(ax, "no particle in this set at φ_J")
                else:
                    no_data(ax, "no kept configuration")
        fig.suptitle(f"Distribution of $\\tilde{{Q}}_6$ per species at jamming, δ = {delta:g}")
        name = f"figures/fig10_11_p_q6_delta{delta:g}.png"
        save_figure(fig, out / name)
        figures.append(Figure(f"p_q6_{delta:g}", f"Figs. 10-11: P(Q̃6) per species, δ = {delta:g}", name,
                              "Pooled over the done seeds (particle counts in the legend). Left: every particle "
                              "with at "
                              "least one contact (single-contact particles give the spike at Q̃6 = 1); right: "
                              "the backbone "
                              "after iterative rattler removal (at least 4 contacts, so no single-contact particle). "
                              "Q̃6 of a particle is over all its contacts. Dashed / dotted lines: Q̃6 of HCP (0.48) and "
                              "FCC (0.57)."))
    return figures


def figures_q_tilde_vs_phi(ds, jam, out: Path) -> list[Figure]:
    """Figs. 13-14: partial Q~l (the paper's l per delta) versus phi on unloading, one figure per delta."""
    figures = []
    unload = ds.sel(branch="unload")
    phi = ds.phi.values
    for delta in ds.delta.values:
        columns = R.paper_q_variables(float(delta))
        fig, axes = new_figure(4, ncols_max=2)
        colors = palette(ds.sizes["x_s"])
        for ax, (config, name) in zip(axes, columns.items()):
            ell = name[len(f"q_{config}"):]
            drawn = False
            if name in unload:
                for j, x_s in enumerate(ds.x_s.values):
                    v = unload[name].sel(delta=delta, x_s=x_s).transpose("seed", "phi").values
                    drawn |= plot_band(ax, phi, v, colors[j], "-", f"$X_\\mathrm{{S}}$ = {x_s:g}")
                    m = float(jam.phi_j_mean.sel(delta=delta, x_s=x_s))
                    if math.isfinite(m):
                        ax.axvline(m, color=colors[j], ls=":", lw=0.9)
            ax.set_xlabel(r"$\phi$")
            ax.set_ylabel(f"$\\tilde{{Q}}^{{\\mathrm{{{config}}}}}_{{{ell}}}$")
            if drawn:
                ax.legend(fontsize=7)
            else:
                no_data(ax)
        fig.suptitle(f"Partial $\\tilde{{Q}}_\\ell$ versus $\\phi$ (unloading), δ = {delta:g}")
        file = f"figures/fig13_14_q_tilde_delta{delta:g}.png"
        save_figure(fig, out / file)
        figures.append(Figure(f"q_tilde_{delta:g}", f"Figs. 13-14: partial Q̃ℓ versus φ, δ = {delta:g}", file,
                              f"LL and SS at ℓ = 6, LS at ℓ = {R.mixed_ells(float(delta))[0]}, SL at ℓ = "
                              f"{R.mixed_ells(float(delta))[1]}; mean ± std over seeds; dotted: φ_J."))
    return figures


def figure_bulk_modulus(ds, jam, out: Path) -> Figure:
    name = "figures/bulk_modulus.png"
    k = R.bulk_modulus(ds)
    _per_delta_curves(ds, jam, out, name, [(k, "-", "K")], r"$K = \phi\, \partial P / \partial \phi$",
                      "Bulk modulus along the unloading branch", mark="phi_j")
    return Figure("bulk_modulus", "Bulk modulus along the unloading branch", name,
                  "K = φ ∂P/∂φ (five-point derivative of the pressure per run), mean ± std over seeds; dotted: φ_J.")
