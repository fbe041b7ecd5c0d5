"""Markdown tables and CSV files of the report (jamming lines, X*_S, partial Q~l at phi_J)."""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path

from sweeps import reductions as R


def fmt_num(value, digits=4) -> str:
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


def cell_stat(cell, name: str, n_done: int, digits: int = 4) -> str:
    """`fmt_stat` of the `<name>_mean`, `<name>_std` and `<name>_count` variables of one table cell."""
    return fmt_stat(float(cell[f"{name}_mean"]), float(cell[f"{name}_std"]), int(cell[f"{name}_count"]), n_done, digits)


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _runs_cell(n_runs, n_done, n_failed, n_damaged=0) -> str:
    if n_runs == 0:
        return "not in spec"
    text = f"{n_done}/{n_runs}"
    if n_failed:
        text += f" ({n_failed} failed)"
    if n_damaged:
        text += f" ({n_damaged} damaged)"
    if n_done == 0:
        text += " missing"
    return text


# --------------------------------------------------------------------------- tables


def jamming_table(jam, notes: dict | None = None) -> str:
    """Markdown table of phi_J^L, phi_J^S per (delta, x_s) (mean ± std over seeds, seeds used);
    notes: {(delta, x_s): [text, ...]} for a last column (sweeps/report/diagram.py)."""
    fine = "phi_j_L_fine_mean" in jam
    header = ["δ", "X_S", "runs done", "φ_J^L", "φ_J^S", "two transitions", "φ_J", "φ_J,2"]
    if fine:
        header += ["φ_J^L (fine)", "φ_J^S (fine)"]
    if notes:
        header += ["notes"]
    rows = []
    for delta in jam.delta.values:
        for x_s in jam.x_s.values:
            c = jam.sel(delta=delta, x_s=x_s)
            n_runs, n_done, n_failed = int(c.n_runs), int(c.n_done), int(c.n_failed)
            if n_runs == 0:
                continue
            stat = partial(cell_stat, c, n_done=n_done)
            two = "missing" if n_done == 0 else f"{int(c.two_transitions.sum())}/{n_done}"
            second = stat("phi_j_2") if n_done and int(c.phi_j_2_count) else ("missing" if not n_done else "—")
            row = [f"{delta:g}", f"{x_s:g}", _runs_cell(n_runs, n_done, n_failed, int(c.get("n_damaged", 0))),
                   stat("phi_j_L"), stat("phi_j_S"), two,
                   stat("phi_j"), second]
            if fine:
                row += [stat("phi_j_L_fine"), stat("phi_j_S_fine")]
            if notes:
                row += ["; ".join(notes.get((round(float(delta), 10), round(float(x_s), 10)), [])) or ""]
            rows.append(row)
    return md_table(header, rows)


def x_star_table(jam) -> str:
    from granjam.params import furnas_x_star

    rows = []
    for delta in jam.delta.values:
        c = jam.sel(delta=delta)
        rows.append([f"{delta:g}", fmt_num(float(c.x_star), 3), fmt_num(float(c.x_star_grid), 3),
                     fmt_num(float(c.x_s_end), 3),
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
            stat = partial(cell_stat, c, n_done=n_done)
            rows.append([f"{delta:g}", f"{x_s:g}",
                         _runs_cell(n_runs, n_done, int(j.n_failed), int(j.get("n_damaged", 0))),
                         ell, stat("phi_sampled")]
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
                            + [cell_stat(c, n, n_done, 3) for n in names])
    return md_table(header, rows)


def write_csvs(out: Path, jam, q) -> dict[str, Path]:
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
