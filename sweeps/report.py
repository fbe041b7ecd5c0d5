"""`python -m sweeps.report STORE [--out DIR]`: the paper's tables and figures from a study store.

`write_report(store_path, out_dir=None)` reads the store (sweeps.open_results, the kept
configurations and the run records), computes the reductions of sweeps.reductions,
writes them back into the store (<store>/reductions/jamming.zarr and q_tilde.zarr,
outside the store's Zarr hierarchy) and writes into OUT (default: a folder
"<store name without .zarr>-report" beside the store):

    report.md            the index: spec, code version, compute cost, run status, tables,
                         embedded figures
    jamming.csv/.md      phi_J^L, phi_J^S per (delta, x_s): mean, std, seeds; two transitions
    jamming_runs.csv     the same per run
    x_star.csv           X*_S and X°_S per delta
    q_tilde.csv/.md      partial Q~l at phi_J (and at the second transition): mean, std, seeds
    q_tilde_runs.csv     the same per run
    figures/*.png        Figs. 4, 5, 6, 7-9, 10-11, 13-14 of the paper and the bulk modulus

Runs that are not done are NaN in every reduction and shown as "missing" (with the count
of done seeds per cell), never as zeros; failed runs are listed with their reason.
S(q) (about 1 s per configuration at N = 6000) is computed only for the chosen size
ratios (default: the store's delta nearest to 0.15 and nearest to 0.73, the paper's),
for at most `max_x_s` X_S values each and one seed (the lowest done seed of the cell);
P(Q~6) pools every done seed.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sweeps import reductions as R
from sweeps import store as _store
from sweeps.store import StoreError

#: size ratios of the paper's structure figures; the store's nearest delta to each is used
PAPER_SQ_DELTAS = (0.15, 0.73)
#: S(q) and P(Q~6) figures show at most this many X_S per delta (evenly chosen)
MAX_X_S = 4
HCP_Q6 = 0.48  # paper section 5.1 (granjam.analysis.order.PERFECT_HCP_Q6 = 0.4848)
FCC_Q6 = 0.57  # paper section 5.1 (granjam.analysis.order.PERFECT_FCC_Q6 = 0.5745)


@dataclass(frozen=True)
class Figure:
    key: str
    title: str
    file: str  # relative to the report folder
    caption: str


def default_out_dir(store_path) -> Path:
    """<parent>/<store name without .zarr>-report."""
    path = Path(store_path).resolve()
    name = path.name[:-5] if path.name.endswith(".zarr") else path.name
    return path.parent / f"{name}-report"


# --------------------------------------------------------------------------- formatting


def _num(value, digits=4) -> str:
    return f"{value:.{digits}f}" if value is not None and math.isfinite(value) else "n.d."


def fmt_stat(mean, std, count, n_done, digits=4) -> str:
    """'mean ± std (n)' for a seed statistic; 'missing' without done runs, 'not found' without values."""
    if n_done == 0:
        return "missing"
    if count == 0 or not math.isfinite(mean):
        return "not found"
    text = f"{mean:.{digits}f}"
    text += f" ± {std:.{digits}f}" if count >= 2 and math.isfinite(std) else ""
    return text + f" ({int(count)})"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _runs_cell(n_runs, n_done, n_failed) -> str:
    if n_runs == 0:
        return "not in spec"
    text = f"{n_done}/{n_runs}"
    if n_failed:
        text += f" ({n_failed} failed)"
    if n_done == 0:
        text += " missing"
    return text


# --------------------------------------------------------------------------- tables


def jamming_table(jam) -> str:
    """Markdown table of phi_J^L, phi_J^S per (delta, x_s) (mean ± std over seeds, seeds used)."""
    fine = "phi_j_L_fine_mean" in jam
    header = ["δ", "X_S", "runs done", "φ_J^L", "φ_J^S", "two transitions", "φ_J", "φ_J,2"]
    if fine:
        header += ["φ_J^L (fine)", "φ_J^S (fine)"]
    rows = []
    for delta in jam.delta.values:
        for x_s in jam.x_s.values:
            c = jam.sel(delta=delta, x_s=x_s)
            n_runs, n_done, n_failed = int(c.n_runs), int(c.n_done), int(c.n_failed)
            if n_runs == 0:
                continue
            stat = lambda name: fmt_stat(float(c[f"{name}_mean"]), float(c[f"{name}_std"]), int(c[f"{name}_count"]), n_done)  # noqa: E731
            two = "missing" if n_done == 0 else f"{int(c.two_transitions.sum())}/{n_done}"
            second = stat("phi_j_2") if n_done and int(c.phi_j_2_count) else ("missing" if not n_done else "—")
            row = [f"{delta:g}", f"{x_s:g}", _runs_cell(n_runs, n_done, n_failed), stat("phi_j_L"), stat("phi_j_S"), two,
                   stat("phi_j"), second]
            if fine:
                row += [stat("phi_j_L_fine"), stat("phi_j_S_fine")]
            rows.append(row)
    return md_table(header, rows)


def x_star_table(jam) -> str:
    from granjam.params import furnas_x_star

    rows = []
    for delta in jam.delta.values:
        c = jam.sel(delta=delta)
        rows.append([f"{delta:g}", _num(float(c.x_star), 3), _num(float(c.x_star_grid), 3), _num(float(c.x_s_end), 3),
                     f"{furnas_x_star():.3f}"])
    return md_table(["δ", "X*_S (interpolated)", "X*_S (grid)", "X°_S", "Furnas X*_S"], rows)


def q_table(jam, q, at: str) -> str:
    """The paper's partial Q~l columns at phi_J (at = "phi_j") or the second transition ("phi_j_2")."""
    header = ["δ", "X_S", "runs done", "ℓ (LS/SL)", "φ sampled", "Q̃^LL_6", "Q̃^SS_6", "Q̃^LS_ℓ", "Q̃^SL_ℓ"]
    rows = []
    qa = q.sel(at=at)
    for delta in q.delta.values:
        ell = f"{int(q.ell_LS.sel(delta=delta))}/{int(q.ell_SL.sel(delta=delta))}"
        for x_s in q.x_s.values:
            c, j = qa.sel(delta=delta, x_s=x_s), jam.sel(delta=delta, x_s=x_s)
            n_runs, n_done = int(j.n_runs), int(j.n_done)
            if n_runs == 0 or (at != "phi_j" and int(c.phi_sampled_count) == 0):
                continue
            stat = lambda name: fmt_stat(float(c[f"{name}_mean"]), float(c[f"{name}_std"]), int(c[f"{name}_count"]), n_done)  # noqa: E731
            rows.append([f"{delta:g}", f"{x_s:g}", _runs_cell(n_runs, n_done, int(j.n_failed)), ell, stat("phi_sampled")]
                        + [stat(f"q_paper_{cfg}") for cfg in ("LL", "SS", "LS", "SL")])
    return md_table(header, rows)


def q_all_table(jam, q) -> str:
    """Every stored partial Q~l at phi_J (and at the second transition where there is one)."""
    names = R.q_variables(q)
    header = ["δ", "X_S", "at"] + [n.removeprefix("q_") for n in names]
    rows = []
    for delta in q.delta.values:
        for x_s in q.x_s.values:
            j = jam.sel(delta=delta, x_s=x_s)
            n_runs, n_done = int(j.n_runs), int(j.n_done)
            if n_runs == 0:
                continue
            for at in R.AT:
                c = q.sel(delta=delta, x_s=x_s, at=at)
                if at != "phi_j" and int(c.phi_sampled_count) == 0:
                    continue
                rows.append([f"{delta:g}", f"{x_s:g}", "φ_J" if at == "phi_j" else "φ_J,2"]
                            + [fmt_stat(float(c[f"{n}_mean"]), float(c[f"{n}_std"]), int(c[f"{n}_count"]), n_done, 3) for n in names])
    return md_table(header, rows)


def _write_csvs(out: Path, jam, q) -> dict[str, Path]:
    files = {}
    cell_vars = [v for v in jam.data_vars if jam[v].dims == ("delta", "x_s")]
    run_vars = [v for v in jam.data_vars if jam[v].dims == ("delta", "x_s", "seed")]
    files["jamming.csv"] = out / "jamming.csv"
    jam[cell_vars].to_dataframe().to_csv(files["jamming.csv"])
    files["jamming_runs.csv"] = out / "jamming_runs.csv"
    jam[run_vars].to_dataframe().to_csv(files["jamming_runs.csv"])
    files["x_star.csv"] = out / "x_star.csv"
    jam[["x_star", "x_star_grid", "x_s_end"]].to_dataframe().to_csv(files["x_star.csv"])
    stat_vars = [v for v in q.data_vars if q[v].dims == ("delta", "x_s", "at")]
    files["q_tilde.csv"] = out / "q_tilde.csv"
    q[stat_vars].to_dataframe().to_csv(files["q_tilde.csv"])
    per_run = [v for v in q.data_vars if q[v].dims == ("delta", "x_s", "seed", "at")]
    files["q_tilde_runs.csv"] = out / "q_tilde_runs.csv"
    q[per_run].to_dataframe().to_csv(files["q_tilde_runs.csv"])
    return files


# --------------------------------------------------------------------------- figures


def _new_figure(n_panels: int, ncols_max: int = 3, width: float = 4.3, height: float = 3.4):
    from matplotlib.figure import Figure as MplFigure

    ncols = max(1, min(n_panels, ncols_max))
    nrows = max(1, math.ceil(n_panels / ncols))
    fig = MplFigure(figsize=(width * ncols, height * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[n_panels:]:
        ax.set_visible(False)
    return fig, axes[:n_panels]


def _colors(n: int):
    from matplotlib import colormaps

    return [colormaps["viridis"](v) for v in np.linspace(0.0, 0.85, max(n, 1))]


def _no_data(ax, text="no completed runs"):
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def _seed_curve(values: np.ndarray):
    """(mean, std) over axis 0 (seeds), NaN-aware; std NaN where fewer than two seeds."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        count = np.isfinite(values).sum(axis=0)
        mean = np.nanmean(values, axis=0)
        std = np.where(count >= 2, np.nanstd(values, axis=0, ddof=1), np.nan)
    return mean, std


def _plot_band(ax, phi, values, color, style="-", label=None):
    mean, std = _seed_curve(values)
    if not np.isfinite(mean).any():
        return False
    ax.plot(phi, mean, style, color=color, label=label, lw=1.4)
    if np.isfinite(std).any():
        ax.fill_between(phi, mean - std, mean + std, color=color, alpha=0.2, lw=0)
    return True


def _save(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def _per_delta_curves(ds, jam, out: Path, name: str, curves, ylabel: str, title: str, mark: str | None = None) -> None:
    """One panel per delta, one colour per x_s; curves: [(DataArray over (delta,x_s,seed,phi), style, label)]."""
    deltas = ds.delta.values
    fig, axes = _new_figure(len(deltas))
    colors = _colors(ds.sizes["x_s"])
    phi = ds.phi.values
    for ax, delta in zip(axes, deltas):
        drawn = False
        for j, x_s in enumerate(ds.x_s.values):
            for k, (values, style, label) in enumerate(curves):
                v = values.sel(delta=delta, x_s=x_s).transpose("seed", "phi").values
                lab = f"$X_\\mathrm{{S}}$ = {x_s:g}" if k == 0 else None
                drawn |= _plot_band(ax, phi, v, colors[j], style, lab)
            if mark is not None:
                m = float(jam[f"{mark}_mean"].sel(delta=delta, x_s=x_s))
                if math.isfinite(m):
                    ax.axvline(m, color=colors[j], ls=":", lw=0.9)
        if len(curves) > 1 and drawn:
            for values, style, label in curves:
                ax.plot([], [], style, color="0.3", label=label)
        ax.set_title(f"δ = {delta:g}")
        ax.set_xlabel(r"$\phi$")
        ax.set_ylabel(ylabel)
        if drawn:
            ax.legend(fontsize=7)
        else:
            _no_data(ax)
    fig.suptitle(title)
    _save(fig, out / name)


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
                      r"$\partial n_\nu / \partial \phi$", "Derivatives of n_L and n_S (five-point, unloading)", mark="phi_j")
    return Figure("dn_dphi", "Fig. 5: ∂n_L/∂φ and ∂n_S/∂φ", name,
                  "Five-point derivative per run, mean over seeds; dotted lines: φ_J (seed mean). The maxima define φ_J^L and φ_J^S.")


def figure_phi_j(jam, out: Path) -> Figure:
    from granjam.params import PHI_MONO, furnas_phi_j, furnas_second_line, furnas_x_star

    name = "figures/fig06_phi_j_vs_x_s.png"
    fig, (ax,) = _new_figure(1, width=6.0, height=4.6)
    x = np.linspace(0.0, 1.0, 501)
    ax.plot(x, furnas_phi_j(x), "-", color="k", lw=1.0, label="Furnas model")
    x2 = np.linspace(0.0, furnas_x_star(), 100)
    ax.plot(x2, furnas_second_line(x2), "-.", color="k", lw=1.0, label="Furnas additional line")
    ax.axhline(PHI_MONO, ls="--", color="0.5", lw=1.0, label=r"$\phi_J^\mathrm{mono}$")
    markers = "osD^v<>ph*"
    colors = _colors(jam.sizes["delta"])
    drawn = False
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
        ok2 = np.isfinite(m2)
        if ok2.any():
            ax.errorbar(xs[ok2], m2[ok2], yerr=np.nan_to_num(s2[ok2]), fmt=markers[i % len(markers)], color=colors[i], capsize=2)
    ax.set_xlim(0.0, 1.0)
    ax.set_xlabel(r"$X_\mathrm{S}$")
    ax.set_ylabel(r"$\phi_J$")
    if not drawn:
        _no_data(ax)
    ax.legend(fontsize=7, title="open: first, solid: second transition", title_fontsize=7)
    ax.set_title("Jamming density versus small-particle concentration")
    _save(fig, out / name)
    return Figure("phi_j", "Fig. 6: φ_J versus X_S", name,
                  "Mean ± std over seeds. Open symbols: first (or only) transition; solid: second transition "
                  "(two-transition runs). Solid line: Furnas model, dash-dotted: its additional line, dashed: φ_J^mono = 0.64.")


def _jump_configs(configs, target: float):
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


class _Configs:
    """Kept configurations by (delta, x_s, seed), loaded once."""

    def __init__(self, path):
        self.path = path
        self.cache = {}

    def get(self, delta, x_s, seed):
        key = (float(delta), float(x_s), int(seed))
        if key not in self.cache:
            try:
                self.cache[key] = _store.load_configurations(self.path, *key)
            except (KeyError, FileNotFoundError, OSError):
                self.cache[key] = []
        return self.cache[key]


def _done_seeds(jam, delta, x_s):
    c = jam.sel(delta=delta, x_s=x_s)
    return [int(s) for s, ok in zip(c.seed.values, c.done.values) if ok]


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
            _no_data(ax, "no kept configuration")


def figures_structure_factor(jam, configs: _Configs, out: Path, deltas, max_x_s: int, q_max: float) -> list[Figure]:
    """Figs. 7-8 (S(q) at phi_J per X_S, chosen deltas, one seed) and Fig. 9 (before / at the transitions)."""
    from granjam.analysis.structure import structure_factors

    figures = []
    for delta in deltas:
        xs = pick_x_s([x for x in jam.x_s.values if int(jam.n_done.sel(delta=delta, x_s=x))], max_x_s)
        colors = _colors(len(xs))
        curves = []
        for color, x_s in zip(colors, xs):
            seed = _done_seeds(jam, delta, x_s)[0]
            target = float(jam.phi_j.sel(delta=delta, x_s=x_s, seed=seed))
            config, _ = _jump_configs(configs.get(delta, x_s, seed), target)
            if config is None:
                continue
            sf = structure_factors(config.pos, config.box, config.species, q_max=q_max)
            curves.append((sf, f"$X_\\mathrm{{S}}$ = {x_s:g} (seed {seed}, φ = {config.phi:.3f})", color, "-"))
        fig, axes = _new_figure(4, ncols_max=2)
        _sq_panels(axes, curves)
        fig.suptitle(f"Total and partial structure factors at $\\phi_J$, δ = {delta:g}")
        name = f"figures/fig07_08_sq_delta{delta:g}.png"
        _save(fig, out / name)
        figures.append(Figure(f"sq_{delta:g}", f"Figs. 7-8: S(q) at φ_J, δ = {delta:g}", name,
                              "Kept unloading configuration at φ_J (the sample above the largest drop of n_L or n_S nearest "
                              "to φ_J), one seed per X_S."))
    # Fig. 9: before, at the first and at the second transition, for one cell
    cell = _fig9_cell(jam, deltas)
    fig, axes = _new_figure(4, ncols_max=2)
    curves, where = [], "no completed run"
    if cell is not None:
        delta, x_s, seed = cell
        kept = configs.get(delta, x_s, seed)
        first, letter = _jump_configs(kept, float(jam.phi_j.sel(delta=delta, x_s=x_s, seed=seed)))
        second, _ = _jump_configs([c for c in kept if first is None or c.label != first.label],
                                  float(jam.phi_j_2.sel(delta=delta, x_s=x_s, seed=seed)))
        before = _below(kept, letter) if letter else None
        for config, text, color, style in ((before, "before", "tab:gray", "--"), (first, "at first $\\phi_J$", "tab:blue", "-"),
                                           (second, "at second $\\phi_J$", "tab:red", "-")):
            if config is not None:
                sf = structure_factors(config.pos, config.box, config.species, q_max=q_max)
                curves.append((sf, f"{text} (φ = {config.phi:.3f})", color, style))
        where = f"δ = {delta:g}, $X_\\mathrm{{S}}$ = {x_s:g}, seed {seed}"
    _sq_panels(axes, curves)
    fig.suptitle(f"S(q) before and at the jamming transitions, {where}")
    name = "figures/fig09_sq_before_at.png"
    _save(fig, out / name)
    figures.append(Figure("sq_before_at", "Fig. 9: S(q) before and at the transitions", name,
                          "Before: the kept sample just below the largest drop (below_jump); at: the sample above it. The cell "
                          "is the lowest X_S with two transitions at the smallest such δ, else the lowest X_S of the first "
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
            seeds = _done_seeds(jam, delta, x_s)
            if seeds:
                return delta, x_s, seeds[0]
    return None


def figures_q6_distribution(jam, configs: _Configs, out: Path, deltas, max_x_s: int) -> list[Figure]:
    """Figs. 10-11: P(Q~6) of large and small particles at phi_J (pooled over done seeds)."""
    from granjam.analysis.order import q6_histograms

    figures = []
    for delta in deltas:
        xs = pick_x_s([x for x in jam.x_s.values if int(jam.n_done.sel(delta=delta, x_s=x))], max_x_s)
        fig, axes = _new_figure(max(len(xs), 1), ncols_max=2, width=4.6)
        if not xs:
            _no_data(axes[0])
        for ax, x_s in zip(axes, xs):
            pools = {"phi_j": ([], []), "phi_j_2": ([], [])}
            for seed in _done_seeds(jam, delta, x_s):
                kept = configs.get(delta, x_s, seed)
                first, _ = _jump_configs(kept, float(jam.phi_j.sel(delta=delta, x_s=x_s, seed=seed)))
                if first is not None:
                    pools["phi_j"][0].append(first.q6)
                    pools["phi_j"][1].append(first.species)
                    target = float(jam.phi_j_2.sel(delta=delta, x_s=x_s, seed=seed))
                    second, _ = _jump_configs([c for c in kept if c.label != first.label], target)
                    if second is not None:
                        pools["phi_j_2"][0].append(second.q6)
                        pools["phi_j_2"][1].append(second.species)
            drawn = False
            for at, style, text in (("phi_j", "-", "at $\\phi_J$"), ("phi_j_2", "--", "at second $\\phi_J$")):
                q6s, species = pools[at]
                if not q6s:
                    continue
                h = q6_histograms(np.concatenate(q6s), np.concatenate(species), bins=40)
                centres = 0.5 * (h.edges[1:] + h.edges[:-1])
                for values, count, color, who in ((h.large, h.n_large, "tab:blue", "large"), (h.small, h.n_small, "tab:orange", "small")):
                    if count:
                        ax.plot(centres, values, style, color=color, lw=1.2, label=f"{who} {text} ({count})")
                        drawn = True
            ax.axvline(HCP_Q6, ls="--", color="0.4", lw=0.8)
            ax.axvline(FCC_Q6, ls=":", color="0.4", lw=0.8)
            ax.set_title(f"$X_\\mathrm{{S}}$ = {x_s:g}")
            ax.set_xlabel(r"$\tilde{Q}_6$")
            ax.set_ylabel(r"$P(\tilde{Q}_6)$")
            if drawn:
                ax.legend(fontsize=7)
            else:
                _no_data(ax, "no kept configuration")
        fig.suptitle(f"Distribution of $\\tilde{{Q}}_6$ per species at jamming, δ = {delta:g}")
        name = f"figures/fig10_11_p_q6_delta{delta:g}.png"
        _save(fig, out / name)
        figures.append(Figure(f"p_q6_{delta:g}", f"Figs. 10-11: P(Q̃6) per species, δ = {delta:g}", name,
                              "Pooled over the done seeds (particle counts in the legend); particles without contacts are "
                              "left out. Dashed / dotted lines: Q̃6 of HCP (0.48) and FCC (0.57)."))
    return figures


def figures_q_tilde_vs_phi(ds, jam, out: Path) -> list[Figure]:
    """Figs. 13-14: partial Q~l (the paper's l per delta) versus phi on unloading, one figure per delta."""
    figures = []
    unload = ds.sel(branch="unload")
    phi = ds.phi.values
    for delta in ds.delta.values:
        columns = R.paper_q_variables(float(delta))
        fig, axes = _new_figure(4, ncols_max=2)
        colors = _colors(ds.sizes["x_s"])
        for ax, (config, name) in zip(axes, columns.items()):
            ell = name[len(f"q_{config}"):]
            drawn = False
            if name in unload:
                for j, x_s in enumerate(ds.x_s.values):
                    v = unload[name].sel(delta=delta, x_s=x_s).transpose("seed", "phi").values
                    drawn |= _plot_band(ax, phi, v, colors[j], "-", f"$X_\\mathrm{{S}}$ = {x_s:g}")
                    m = float(jam.phi_j_mean.sel(delta=delta, x_s=x_s))
                    if math.isfinite(m):
                        ax.axvline(m, color=colors[j], ls=":", lw=0.9)
            ax.set_xlabel(r"$\phi$")
            ax.set_ylabel(f"$\\tilde{{Q}}^{{\\mathrm{{{config}}}}}_{{{ell}}}$")
            if drawn:
                ax.legend(fontsize=7)
            else:
                _no_data(ax)
        fig.suptitle(f"Partial $\\tilde{{Q}}_\\ell$ versus $\\phi$ (unloading), δ = {delta:g}")
        file = f"figures/fig13_14_q_tilde_delta{delta:g}.png"
        _save(fig, out / file)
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


# --------------------------------------------------------------------------- provenance


def _git_version() -> str:
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return "no commit"
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _cost(records: dict) -> dict:
    done = [r for r in records.values() if r.get("status") == "done"]
    wall = float(sum(r.get("wall_s") or 0.0 for r in done))
    steps = int(sum(r.get("particle_steps") or 0 for r in done))
    return {"runs": len(done), "wall_s": wall, "core_hours": wall / 3600.0, "particle_steps": steps,
            "rate": steps / wall if wall > 0 else math.nan}


def _load_fine(path, jam) -> dict | None:
    """Fine unloading series per done run when the store provides them (sweeps.store.load_fine_series)."""
    loader = getattr(_store, "load_fine_series", None)
    if loader is None:
        return None
    fine = {}
    for delta in jam.delta.values:
        for x_s in jam.x_s.values:
            for seed in _done_seeds(jam, delta, x_s):
                try:
                    sample = loader(path, float(delta), float(x_s), int(seed))
                except (KeyError, FileNotFoundError, OSError):
                    sample = None
                if sample is not None:
                    fine[(float(delta), float(x_s), int(seed))] = sample
    return fine or None


# --------------------------------------------------------------------------- the report


def write_report(store_path, out_dir=None, sq_deltas=None, max_x_s: int = MAX_X_S, q_max: float = 15.0) -> Path:
    """Build the report of a study store; returns the path of the index (OUT/report.md).

    store_path : a sweep store (also one of an interrupted sweep: runs that are not done
    are shown as missing); out_dir : default `default_out_dir(store_path)`; sq_deltas :
    size ratios for the S(q) and P(Q~6) figures (the store's nearest delta to each;
    default PAPER_SQ_DELTAS); max_x_s : X_S values per such figure. Raises StoreError
    when store_path is not a sweep store.
    """
    t0 = time.perf_counter()
    path = Path(store_path)
    info = _store.read_store_info(path)
    if info is None:
        raise StoreError(f"{path} is not a granjam sweep store (no {path / 'zarr.json'}); run `python -m sweeps.run` to make one")
    ds = _store.open_results(path)
    records = _store.run_records(path)
    # reductions on the first pass without fine data, then with it (load_fine_series needs done runs only)
    jam = R.jamming_lines(ds, n=info["run_params"]["n"])
    fine = _load_fine(path, jam)
    if fine is not None:
        jam = R.jamming_lines(ds, n=info["run_params"]["n"], fine=fine)
    q = R.q_tilde_at_jamming(ds, jam)
    reduction_paths = R.write_reductions(path, {"jamming": jam, "q_tilde": q})

    out = Path(out_dir) if out_dir is not None else default_out_dir(path)
    out.mkdir(parents=True, exist_ok=True)
    csvs = _write_csvs(out, jam, q)
    tables = {
        "jamming": jamming_table(jam),
        "x_star": x_star_table(jam),
        "q_phi_j": q_table(jam, q, "phi_j"),
        "q_phi_j_2": q_table(jam, q, "phi_j_2") if int(q.phi_sampled_count.sel(at="phi_j_2").sum()) else "",
        "q_all": q_all_table(jam, q),
    }
    (out / "jamming.md").write_text(f"# Jamming densities\n\n{tables['jamming']}\n\n## X*_S\n\n{tables['x_star']}\n")
    q_md = f"# Partial Q̃ℓ at φ_J\n\n{tables['q_phi_j']}\n"
    if tables["q_phi_j_2"]:
        q_md += f"\n## At the second transition\n\n{tables['q_phi_j_2']}\n"
    (out / "q_tilde.md").write_text(q_md + f"\n## Every stored ℓ\n\n{tables['q_all']}\n")

    configs = _Configs(path)
    deltas = chosen_deltas([d for d in jam.delta.values if int(jam.n_done.sel(delta=d).sum())], sq_deltas)
    figures = [figure_n_contact(ds, jam, out), figure_derivatives(ds, jam, out), figure_phi_j(jam, out)]
    figures += figures_structure_factor(jam, configs, out, deltas, max_x_s, q_max)
    figures += figures_q6_distribution(jam, configs, out, deltas, max_x_s)
    figures += figures_q_tilde_vs_phi(ds, jam, out)
    figures.append(figure_bulk_modulus(ds, jam, out))

    index = out / "report.md"
    index.write_text(_index_text(path, info, ds, jam, records, tables, figures, csvs, reduction_paths, out,
                                 deltas, max_x_s, time.perf_counter() - t0))
    return index


def _status_section(ds, records) -> tuple[str, dict]:
    status = ds.status.values.ravel()
    run_ids = ds.run_id.values.ravel()
    counts = {"done": 0, "failed": 0, "missing": 0}
    missing_rows, failed_rows = [], []
    cells = [(float(d), float(x), int(s)) for d in ds.delta.values for x in ds.x_s.values for s in ds.seed.values]
    for (delta, x_s, seed), st, rid in zip(cells, status, run_ids):
        if not rid:
            continue
        counts[st if st in counts else "missing"] += 1
        if st == "failed":
            reason = (records.get(rid) or {}).get("reason", "")
            failed_rows.append([rid, f"{delta:g}", f"{x_s:g}", str(seed), reason.replace("|", "/").replace("\n", " ")])
        elif st != "done":
            running = _store.running_path(ds.attrs.get("store", ""), rid).exists() if ds.attrs.get("store") else False
            missing_rows.append([rid, f"{delta:g}", f"{x_s:g}", str(seed), "running or interrupted" if running else "not run"])
    text = [f"{counts['done']} done, {counts['failed']} failed, {counts['missing']} missing of {sum(counts.values())} runs."]
    if failed_rows:
        text += ["", "Failed runs:", "", md_table(["run id", "δ", "X_S", "seed", "reason"], failed_rows)]
    if missing_rows:
        text += ["", "Missing runs (no result yet; re-run `python -m sweeps.run` with the spec to complete them):", "",
                 md_table(["run id", "δ", "X_S", "seed", "state"], missing_rows)]
    return "\n".join(text), counts


def _index_text(path, info, ds, jam, records, tables, figures, csvs, reduction_paths, out, deltas, max_x_s, elapsed) -> str:
    from granjam import __version__

    status_md, counts = _status_section(ds, records)
    cost = _cost(records)
    run_versions = sorted({str(r.get("code_version")) for r in records.values() if r.get("status") == "done"})
    params = info.get("run_params", {})
    lines = [
        f"# Sweep report: {path.name}",
        "",
        f"Store `{path.resolve()}`, created {info.get('created', '?')}; report written "
        f"{_dt.datetime.now(_dt.timezone.utc).isoformat(timespec='seconds')} in {elapsed:.1f} s.",
        "",
        "## Spec",
        "",
        f"- grid: δ = {', '.join(f'{d:g}' for d in ds.delta.values)}; X_S = {', '.join(f'{x:g}' for x in ds.x_s.values)}; "
        f"seeds = {', '.join(str(int(s)) for s in ds.seed.values)}",
        f"- φ grid: {float(ds.phi.min()):.4g} … {float(ds.phi.max()):.4g} in steps of {info.get('phi_step')}",
        "- shared run parameters (`granjam.params.RunParams`; φ_0, φ_max null = the per-(δ, X_S) default):",
        "",
        "```json",
        json.dumps(params, indent=1, sort_keys=True),
        "```",
        "",
        "## Code version and compute cost",
        "",
        f"- store created by granjam {info.get('code_version', '?')}; runs by {', '.join(run_versions) or '—'}; "
        f"report by granjam {__version__} (git {_git_version()})",
        f"- compute (done runs): {cost['core_hours']:.4g} core-hours ({cost['wall_s']:.1f} s of single-threaded workers), "
        f"{cost['particle_steps']:.4g} particle-steps"
        + (f", {cost['rate']:.3g} particle-steps/s per core" if math.isfinite(cost["rate"]) else ""),
        "",
        "## Runs",
        "",
        status_md,
        "",
        "## Jamming densities",
        "",
        "φ_J^L, φ_J^S: maximum of ∂n/∂φ on the unloading branch (five-point derivative, parabolic sub-grid refinement), "
        "per run; mean ± sample standard deviation over the seeds where the transition was found (count in "
        "parentheses). φ_J is the first (or only) transition, φ_J,2 the second one. 'missing': no done run in the "
        "cell; 'not found': the runs show no step.",
        ""]
    if "phi_j_L_fine" in jam:
        res = jam["fine_resolution"].values
        res_text = f"{np.nanmin(res):.3g}" if np.isfinite(res).any() else "n.d."
        lines += ["φ_J (fine): midpoint of the sharpest single-sample rise of n/share among the run's fine unloading "
                  f"samples within 2 Δφ of the grid value (`jamming.sharpest_step`; finest sample spacing {res_text}).", ""]
    lines += [
        tables["jamming"],
        "",
        "X*_S per δ: where the φ_J^L and φ_J^S lines meet (zero of the linearly interpolated gap between the last "
        "two-transition X_S and the next one; 'grid': that next X_S); X°_S: lowest X_S of the second line. n.d.: not "
        "determinable (no two-transition cell, or two transitions up to the largest X_S).",
        "",
        tables["x_star"],
        "",
        "## Partial Q̃ℓ at φ_J",
        "",
        f"Unloading sample at the lowest grid φ ≥ φ_J, mean ± std over seeds. LL, SS at ℓ = 6; LS/SL at ℓ = 8/8 for "
        f"δ ≥ {R.MIXED_ELL_THRESHOLD:.4f} (cubic CsCl-like lattice, ideal at δ = 0.732), 6/3 below (triangular/hexagonal, "
        "ideal at δ = 0.211): the nearer ideal size ratio decides.",
        "",
        tables["q_phi_j"],
    ]
    if tables["q_phi_j_2"]:
        lines += ["", "### At the second transition (φ_J,2 = φ_J^S)", "", tables["q_phi_j_2"]]
    lines += ["", "<details><summary>Every stored ℓ</summary>", "", tables["q_all"], "", "</details>", "", "## Figures", ""]
    lines += [f"S(q) and P(Q̃6) figures for δ = {', '.join(f'{d:g}' for d in deltas) or '—'} (the store's δ nearest to 0.15 and "
              f"0.73), at most {max_x_s} X_S each; S(q) from one seed (the lowest done seed), P(Q̃6) pooled over done seeds.", ""]
    for f in figures:
        lines += [f"### {f.title}", "", f"![{f.title}]({f.file})", "", f.caption, ""]
    lines += ["## Files", ""]
    lines += [f"- [{name}]({p.name})" for name, p in csvs.items()]
    lines += ["- [jamming.md](jamming.md), [q_tilde.md](q_tilde.md)"]
    lines += [f"- reductions in the store: `{p}` (`sweeps.reductions.open_reductions(store, \"{name}\")`)"
              for name, p in reduction_paths.items()]
    lines += ["", "## Rules", "", "```", jam.attrs["rules"], "```", ""]
    return "\n".join(lines)


# --------------------------------------------------------------------------- CLI


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.report",
        description="Tables and figures of the paper from a granjam study store: jamming lines, X*_S, partial Q~l at "
        "phi_J, n_L/n_S, S(q), P(Q~6), bulk modulus. Works on the store of an interrupted sweep.",
    )
    parser.add_argument("store", help="the study store (a folder written by python -m sweeps.run)")
    parser.add_argument("--out", help="output folder (default: <store name without .zarr>-report beside the store)")
    parser.add_argument("--sq-delta", type=float, action="append",
                        help="size ratio for the S(q) and P(Q~6) figures (repeatable; default: the store's nearest to 0.15 and 0.73)")
    parser.add_argument("--max-x-s", type=int, default=MAX_X_S, help=f"X_S values per S(q)/P(Q~6) figure (default {MAX_X_S})")
    args = parser.parse_args(argv)
    if args.max_x_s < 1:
        print("error: --max-x-s: must be >= 1", file=sys.stderr)
        return 2
    try:
        index = write_report(args.store, args.out, sq_deltas=args.sq_delta, max_x_s=args.max_x_s)
    except StoreError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    jam = R.open_reductions(args.store, "jamming")
    done, runs = int(jam.n_done.sum()), int(jam.n_runs.sum())
    print(f"report: {index}")
    print(f"runs: {done} done, {int(jam.n_failed.sum())} failed, {runs - done - int(jam.n_failed.sum())} missing of {runs}")
    for delta in jam.delta.values:
        c = jam.sel(delta=delta)
        found = int((c.phi_j_count > 0).sum())
        print(f"delta = {delta:g}: phi_J in {found} of {int((c.n_runs > 0).sum())} (delta, x_s) cells, "
              f"X*_S = {_num(float(c.x_star), 3)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
