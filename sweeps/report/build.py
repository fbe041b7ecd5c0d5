"""write_report: reductions, tables, figures and the index report.md of one store."""

from __future__ import annotations

import datetime as _dt
import json
import math
import time
from pathlib import Path

import numpy as np

from sweeps import reductions as R
from sweeps import store as _store
from sweeps.refine import read_refinement
from sweeps.report.data import KeptConfigurations, jamming_with_fine
from sweeps.report.diagram import bracket_section, cell_notes, refinement_section
from sweeps.report.figures import (
    MAX_X_S,
    chosen_deltas,
    figure_bulk_modulus,
    figure_derivatives,
    figure_n_contact,
    figure_phi_j,
    figures_q6_distribution,
    figures_q_tilde_vs_phi,
    figures_structure_factor,
)
from sweeps.report.provenance import compute_cost, versions_section
from sweeps.report.tables import jamming_table, md_table, q_all_table, q_table, write_csvs, x_star_table
from sweeps.report.views import figure_packings_at_phi_max, figures_packings_at_jamming
from sweeps.store import StoreError

#: which particles the Q~l tables are over (the P(Q~6) figures show this set and the backbone)
Q_TABLE_SET = ("all particles in contact, rattlers and single-contact particles included (paper eq. 3, "
               "normalised by all N particles)")


def default_out_dir(store_path) -> Path:
    """<parent>/<store name without .zarr>-report."""
    path = Path(store_path).resolve()
    name = path.name[:-5] if path.name.endswith(".zarr") else path.name
    return path.parent / f"{name}-report"

# --------------------------------------------------------------------------- the report


def write_report(store_path, out_dir=None, sq_deltas=None, max_x_s: int = MAX_X_S, q_max: float = 15.0) -> Path:
    """Build the report of a study store; returns the path of the index (OUT/report.md).

    store_path : a sweep store (also one of an interrupted sweep: runs that are not done
    are shown as missing); out_dir : default `default_out_dir(store_path)`; sq_deltas :
    size ratios for the S(q) and P(Q~6) figures (the store's nearest delta to each;
    default PAPER_SQ_DELTAS); max_x_s : X_S values per such figure. Raises StoreError
    when store_path is not a sweep store, StorageError (sweeps.store) naming the file or
    folder when a write is refused (a read-only store: its reductions; a full disk).
    """
    out = Path(out_dir) if out_dir is not None else default_out_dir(store_path)
    with _store.writing(out):
        return _write_report(store_path, out, sq_deltas, max_x_s, q_max)


def _write_report(store_path, out_dir, sq_deltas, max_x_s: int, q_max: float) -> Path:
    t0 = time.perf_counter()
    path = Path(store_path)
    study = _store.StudyStore(path)  # one store object: its metadata and run records read once
    info = study.info
    if info is None:
        raise StoreError(f"{path} is not a granjam sweep store (no {path / 'zarr.json'}); "
                         "run `python -m sweeps.run` to make one")
    ds = study.open_results()
    records = study.records()
    jam = jamming_with_fine(study, ds, info["run_params"]["n"])
    q = R.q_tilde_at_jamming(ds, jam)
    with _store.writing(path / R.REDUCTIONS_DIR):  # before the report folder: a refused write leaves it as it was
        reduction_paths = R.write_reductions(path, {"jamming": jam, "q_tilde": q})

    out = Path(out_dir) if out_dir is not None else default_out_dir(path)
    out.mkdir(parents=True, exist_ok=True)
    csvs = write_csvs(out, jam, q)
    refinement = read_refinement(path)
    tables = {
        "jamming": jamming_table(jam, cell_notes(records, refinement)),
        "x_star": x_star_table(jam),
        "q_phi_j": q_table(jam, q, "phi_j"),
        "q_phi_j_2": q_table(jam, q, "phi_j_2") if int(q.phi_sampled_count.sel(at="phi_j_2").sum()) else "",
        "q_all": q_all_table(jam, q),
        "bracket": bracket_section(records),
        "refinement": refinement_section(refinement),
    }
    made_by = f"Made by the {protocol_text(info.get('run_params', {}))}."
    (out / "jamming.md").write_text(f"# Jamming densities\n\n{made_by}\n\n{tables['jamming']}\n\n"
                                    f"## X*_S\n\n{tables['x_star']}\n")
    q_md = f"# Partial Q̃ℓ at φ_J\n\n{made_by} Over {Q_TABLE_SET}.\n\n{tables['q_phi_j']}\n"
    if tables["q_phi_j_2"]:
        q_md += f"\n## At the second transition\n\n{tables['q_phi_j_2']}\n"
    (out / "q_tilde.md").write_text(q_md + f"\n## Every stored ℓ\n\n{tables['q_all']}\n")

    configs = KeptConfigurations(study)
    deltas = chosen_deltas([d for d in jam.delta.values if int(jam.n_done.sel(delta=d).sum())], sq_deltas)
    figures = [figure_n_contact(ds, jam, out), figure_derivatives(ds, jam, out), figure_phi_j(jam, out)]
    figures += figures_structure_factor(jam, configs, out, deltas, max_x_s, q_max)
    figures += figures_q6_distribution(jam, configs, out, deltas, max_x_s)
    figures += figures_q_tilde_vs_phi(ds, jam, out)
    figures.append(figure_bulk_modulus(ds, jam, out))
    figures.append(figure_packings_at_phi_max(jam, configs, out))
    figures += figures_packings_at_jamming(jam, configs, out, deltas, max_x_s)

    write_source(out, path, info, cell_notes(records, refinement))
    index = out / "report.md"
    index.write_text(_index_text(study, info, ds, jam, records, tables, figures, csvs, reduction_paths, out,
                                 deltas, max_x_s, time.perf_counter() - t0))
    return index


#: the report folder's description of its store, so that a combined diagram can be drawn from
#: committed report folders when the stores are gone (sweeps/report/combined.py)
SOURCE_FILE = "report.json"


def write_source(out: Path, path: Path, info: dict, notes: dict) -> Path:
    """OUT/report.json: the store's folder name, run parameters and code version, when the
    store was created and the report written, and the cell notes ({(delta, x_s): [text]}) of
    its jamming table; with jamming.csv it is all a combined diagram needs of the store.
    The store is named, not located: a committed report names no machine's paths."""
    source = {"store": Path(path).resolve().name, "run_params": info.get("run_params", {}),
              "code_version": info.get("code_version"), "store_created": info.get("created"),
              "written": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
              "cell_notes": [{"delta": d, "x_s": x, "notes": list(n)} for (d, x), n in sorted(notes.items())]}
    target = out / SOURCE_FILE
    target.write_text(json.dumps(source, indent=1, sort_keys=True))
    return target


def _status_section(ds, study, records) -> tuple[str, dict]:
    status = ds.status.values.ravel()
    run_ids = ds.run_id.values.ravel()
    counts = {"done": 0, "failed": 0, "damaged": 0, "missing": 0}
    missing_rows, failed_rows, damaged_rows = [], [], []
    damage = None  # {run_id: problems}, checked once where a run without a recorded reason needs it
    cells = [(float(d), float(x), int(s)) for d in ds.delta.values for x in ds.x_s.values for s in ds.seed.values]
    for (delta, x_s, seed), st, rid in zip(cells, status, run_ids):
        if not rid:
            continue
        counts[st if st in counts else "missing"] += 1
        if st == "failed":
            reason = (records.get(rid) or {}).get("reason", "")
            failed_rows.append([rid, f"{delta:g}", f"{x_s:g}", str(seed), reason.replace("|", "/").replace("\n", " ")])
        elif st == "damaged":
            reason = (records.get(rid) or {}).get("reason")
            if not reason:
                damage = study.damaged_runs() if damage is None else damage
                reason = "; ".join(damage.get(rid, []))
            damaged_rows.append([rid, f"{delta:g}", f"{x_s:g}", str(seed), reason.replace("|", "/").replace("\n", " ")])
        elif st != "done":
            running = _store.running_path(study.path, rid).exists()
            missing_rows.append([rid, f"{delta:g}", f"{x_s:g}", str(seed),
                                 "running or interrupted" if running else "not run"])
    damaged = f"{counts['damaged']} damaged, " if counts["damaged"] else ""
    text = [f"{counts['done']} done, {counts['failed']} failed, {damaged}{counts['missing']} missing "
            f"of {sum(counts.values())} runs."]
    if failed_rows:
        text += ["", "Failed runs:", "", md_table(["run id", "δ", "X_S", "seed", "reason"], failed_rows)]
    if damaged_rows:
        text += ["", "Damaged runs (done, but a file they wrote is missing or altered: excluded from every table and "
                 "mean; "
                 "re-run `python -m sweeps.run` with the spec to recompute them):", "",
                 md_table(["run id", "δ", "X_S", "seed", "damage"], damaged_rows)]
    if missing_rows:
        text += ["", "Missing runs (no result yet; re-run `python -m sweeps.run` with the spec to complete them):", "",
                 md_table(["run id", "δ", "X_S", "seed", "state"], missing_rows)]
    return "\n".join(text), counts


def protocol_text(params: dict) -> str:
    """Which protocol made a store's runs, in words (stores without the field are dynamic); the
    particle order is named only where order_seed is set and not 0."""
    text = _protocol_words(params)
    order_seed = params.get("order_seed", 0)
    return text if order_seed in (0, None) else f"{text}, particle arrays permuted (order_seed {order_seed})"


def _protocol_words(params: dict) -> str:
    if params.get("protocol", "dynamic") == "quasistatic_unload":
        return (f"dynamic loading at rate_load {params.get('rate_load')}, then quasi-static unloading (FIRE 2.0 "
                f"minimisation after every affine step of Δφ = {params.get('phi_step')}, max |F_i| ≤ "
                f"{params.get('fire_force_tol')} × mean contact force; intervals where n_L or n_S changes bisected to "
                f"{params.get('phi_resolution')})")
    if params.get("protocol", "dynamic") == "quasistatic":
        return (f"quasi-static protocol (FIRE 2.0 minimisation after every affine step of "
                f"Δφ = {params.get('phi_step')}, "
                f"max |F_i| ≤ {params.get('fire_force_tol')} × mean contact force; unloading intervals where n_L "
                "or n_S "
                f"changes bisected to {params.get('phi_resolution')})")
    unload = params.get("rate_unload") or (params.get("rate_load") or 0.0) / 10.0
    return f"dynamic protocol (rate_load {params.get('rate_load')}, rate_unload {unload:g})"


def _index_text(study, info, ds, jam, records, tables, figures, csvs, reduction_paths, out, deltas, max_x_s,
                elapsed) -> str:
    from granjam.provenance import code_version

    path = study.path
    status_md, counts = _status_section(ds, study, records)
    cost = compute_cost(records)
    params = info.get("run_params", {})
    lines = [
        f"# Sweep report: {path.name}",
        "",
        f"Store `{path.resolve().name}`; report written in {elapsed:.1f} s (when, and when the store was "
        f"created: {SOURCE_FILE}).",
        "",
        "## Spec",
        "",
        f"- grid: δ = {', '.join(f'{d:g}' for d in ds.delta.values)}; "
        f"X_S = {', '.join(f'{x:g}' for x in ds.x_s.values)}; "
        f"seeds = {', '.join(str(int(s)) for s in ds.seed.values)}",
        f"- φ grid: {float(ds.phi.min()):.4g} … {float(ds.phi.max()):.4g} in steps of {info.get('phi_step')}",
        f"- {protocol_text(params)}",
        "- shared run parameters (`granjam.params.RunParams`; φ_0, φ_max null = the per-(δ, X_S) default):",
        "",
        "```json",
        json.dumps(params, indent=1, sort_keys=True),
        "```",
        "",
        "## Code version and compute cost",
        "",
        f"- store created by granjam {info.get('code_version', '?')}; report by granjam {code_version()}",
        versions_section(records),
        f"- compute (done runs): {cost['core_hours']:.4g} core-hours of CPU time ({cost['cpu_s']:.1f} CPU-s; "
        f"{cost['wall_s']:.1f} s wall of single-threaded workers"
        + (f"; {cost['wall_only']} run(s) recorded before cpu_s counted at their wall time"
           if cost["wall_only"] else "")
        + "), "
        f"{cost['particle_steps']:.4g} particle-steps"
        + (f", {cost['rate']:.3g} particle-steps/s per core" if math.isfinite(cost["rate"]) else ""),
        "",
        "## Runs",
        "",
        status_md,
        "",
        tables["bracket"],
        "",
        *(["## X_S refinement", "", tables["refinement"], ""] if tables["refinement"] else []),
        "## Jamming densities",
        "",
        f"Made by the {protocol_text(params)}. "
        "φ_J^L: the steepest step of n_L, φ_J^S: the highest-φ step of n_S that brings ≥ 20 % of the small "
        "particles into contact, on the unloading branch (five-point "
        "derivative, parabolic sub-grid refinement; the full rule is under Rules), per run; mean ± sample standard "
        "deviation over the seeds where the transition was found (count in "
        "parentheses). φ_J is the first (or only) transition, φ_J,2 the second one. 'missing': no done run in the "
        "cell; 'not found': the runs show no step.",
        ""]
    if "phi_j_L_fine" in jam:
        res = jam["fine_resolution"].values
        res_text = f"{np.nanmin(res):.3g}" if np.isfinite(res).any() else "n.d."
        lines += ["φ_J (fine): midpoint of the sharpest single-sample rise of n/share among the run's fine unloading "
                  "samples within 2 Δφ of the grid value (`jamming.sharpest_step`; "
                  f"finest sample spacing {res_text}).", ""]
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
        f"Made by the {protocol_text(params)}. Unloading sample at the lowest grid φ ≥ φ_J, mean ± std over seeds, "
        f"over {Q_TABLE_SET}. LL, SS at ℓ = 6; LS/SL at ℓ = 8/8 for "
        f"δ ≥ {R.MIXED_ELL_THRESHOLD:.4f} (cubic CsCl-like lattice, ideal at δ = 0.732), 6/3 below "
        "(triangular/hexagonal, "
        "ideal at δ = 0.211): the nearer ideal size ratio decides.",
        "",
        tables["q_phi_j"],
    ]
    if tables["q_phi_j_2"]:
        lines += ["", "### At the second transition (φ_J,2 = φ_J^S)", "", tables["q_phi_j_2"]]
    lines += ["", "<details><summary>Every stored ℓ</summary>", "", tables["q_all"], "", "</details>", "",
              "## Figures", ""]
    lines += [f"S(q) and P(Q̃6) figures for δ = {', '.join(f'{d:g}' for d in deltas) or '—'} "
              "(the store's δ nearest to 0.15 and "
              f"0.73), at most {max_x_s} X_S each; S(q) from one seed (the lowest done seed), exact (every wave "
              "vector of each shell), P(Q̃6) pooled over done seeds.", ""]
    for f in figures:
        lines += [f"### {f.title}", "", f"![{f.title}]({f.file})", "", f.caption, ""]
    lines += ["## Files", ""]
    lines += [f"- [{name}]({p.name})" for name, p in csvs.items()]
    lines += ["- [jamming.md](jamming.md), [q_tilde.md](q_tilde.md)"]
    lines += [f"- reductions in the store: `{p}` (`sweeps.reductions.open_reductions(store, \"{name}\")`)"
              for name, p in reduction_paths.items()]
    lines += ["", "## Rules", "", "```", jam.attrs["rules"], "```", ""]
    return "\n".join(lines)
