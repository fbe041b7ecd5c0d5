"""Where the second jamming line begins: delta 0.32 ... 0.41 under one protocol (issue 32).

    python -m studies.second_line_onset run --base DIR [--hours H]    # every piece; resumes
    python -m studies.second_line_onset reduce --base DIR             # tables from whatever is done

The committed diagram ran quasistatic_unload for delta <= 0.3 and the dynamic protocol for
delta >= 0.41, and its second line ends between the two, on the protocol switch. The pieces
(sweep specs under sweeps/specs/second_line_onset/, one store each under
DIR/results/second_line_onset/) run the protocol of the delta <= 0.3 pieces across that
interval, at the X_S where delta <= 0.3 shows the line:

  onset_n2000   delta 0.32, 0.35, 0.38, 0.41 x X_S 0.1, 0.15, 0.2, 0.25 (adaptive X_S
                refinement, levels 2), N = 2000, 3 seeds, quasistatic_unload;
  onset_n2000_seeds
                seeds 3 ... 8 at X_S 0.15 for the same four delta: 9 seeds per delta where the
                line is strongest;
  onset_n6000   delta 0.35 and 0.41 at X_S 0.15 (where the N = 2000 line is strongest), N = 6000,
                3 seeds: a size effect or the geometry?

`run` runs the pieces through the sweep service (studies.pieces: `python -m sweeps.run SPEC
--order cheapest` from DIR, for at most --hours; the same command again continues).

`reduce` reads every piece's store found under DIR and the ledger records already committed in
--out (default studies/results/second_line_onset.json; a run in both must agree on its
deterministic values, studies.ledger, else exit 3 and nothing is written), and writes --out
(command, code version, cores, each piece's refinement points, the per-run records as a
checksummed ledger, the table, the onset, the CPU time against the dry-run's estimate, and the
runs shared with the one-protocol diagram's pieces 7 and 8 compared with their committed reports),
the table as second_line_onset.csv:

  delta, x_s, n, protocol, runs, n_done, two_transition_fraction, two_transition_low,
  two_transition_high, phi_j_L, phi_j_L_sem, phi_j_S, phi_j_S_sem, gap, gap_sem

(one row per cell and N, the pieces of one N pooled; the fraction's Wilson score interval at
one standard deviation, about 68 %; phi_J the sub-grid values of sweeps.reductions.jamming_lines,
mean +- standard error over the done runs where found; gap = phi_J^S - phi_J^L per run where
both are found), the Markdown
beside it and second_line_onset.png (the two-transition fraction and the gap against X_S, per
delta, with the delta = 0.25 and 0.3 rows of the committed diagram). The onset: a delta shows
the line where some cell has a two-transition fraction above 1/2 (the diagram's rule); the
onset lies between the largest delta that shows it and the next one above that does not.
"""

from __future__ import annotations

import csv
import io
import math
import os
import sys
from pathlib import Path

import numpy as np

from studies import pieces as pieces_runner
from studies.pieces import store_path

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "sweeps" / "specs" / "second_line_onset"  # --specs DIR replaces it
PIECES = ("onset_n2000", "onset_n2000_seeds", "onset_n6000")  # the order worth running them in
DEFAULT_OUT = ROOT / "studies" / "results" / "second_line_onset.json"
#: the committed one-protocol rows below the interval (the diagram's delta <= 0.3 pieces)
CONTEXT = ROOT / "studies" / "results" / "paper_diagram_combined" / "jamming_diagram.csv"
CONTEXT_DELTA = (0.25, 0.3)
#: the one-protocol diagram's pieces whose runs include onset runs (the same run ids) and their
#: committed reports (studies/results/PIECE/jamming_runs.csv)
DIAGRAM_PIECES = ("paper_diagram_7", "paper_diagram_8")
#: geometry: a small sphere fits the tetrahedral / octahedral hole of touching large ones below these
TETRAHEDRAL, OCTAHEDRAL = math.sqrt(1.5) - 1.0, math.sqrt(2.0) - 1.0
PAPER_DELTA_MIN = 0.225
COLUMNS = ("delta", "x_s", "n", "protocol", "runs", "n_done", "two_transition_fraction", "two_transition_low",
           "two_transition_high", "phi_j_L", "phi_j_L_sem", "phi_j_S", "phi_j_S_sem", "gap", "gap_sem")


def pieces() -> list[str]:
    """The spec names under SPECS: PIECES' in their order, then any other spec there."""
    found = sorted(p.stem for p in SPECS.glob("*.toml"))
    return [name for name in PIECES if name in found] + [name for name in found if name not in PIECES]


def load(name: str):
    from sweeps.spec import load_spec

    return load_spec(SPECS / f"{name}.toml")


def sweep_command(name: str, workers: int) -> list[str]:
    """The sweep of one piece (tests replace it)."""
    return pieces_runner.sweep_command(SPECS / f"{name}.toml", workers)


def run_pieces(names: list[str], base: Path, hours: float | None, workers: int = 2, poll_s: float = 1.0) -> int:
    """studies.pieces.run_pieces of this study's pieces, one at a time with `workers` workers."""
    return pieces_runner.run_pieces(names, base, hours, load=load, command=lambda n, w: sweep_command(n, w),
                                    workers=workers, parallel=workers, poll_s=poll_s, label="second_line_onset")


# ------------------------------------------------------------------------------------------- reduce


def piece_refinement(name: str, base: Path, committed: dict) -> list[dict]:
    """The refinement points of a piece: its store's refinement.json where the store is under
    `base`, else those the committed ledger recorded (a later machine without the store)."""
    from sweeps.refine import read_refinement

    path = store_path(load(name), base)
    if path.exists():
        return list((read_refinement(path) or {}).get("added", []))
    return list(committed.get("pieces", {}).get(name, {}).get("refinement", []))


def piece_spec(name: str, added: list[dict]):
    """The piece's spec with its refinement points (sweeps.refine.with_added)."""
    from sweeps.refine import with_added

    spec = load(name)
    return with_added(spec, added) if added else spec


def _mean_sem(values) -> tuple[float, float]:
    values = [v for v in values if math.isfinite(v)]
    if not values:
        return math.nan, math.nan
    mean = float(np.mean(values))
    sem = float(np.std(values, ddof=1) / math.sqrt(len(values))) if len(values) > 1 else math.nan
    return mean, sem


def wilson_interval(k: int, m: int, z: float = 1.0) -> tuple[float, float]:
    """The Wilson score interval of a binomial fraction k / m at z standard deviations
    (z = 1: about 68 %); (nan, nan) for m = 0."""
    if m == 0:
        return math.nan, math.nan
    p = k / m
    centre = (p + z * z / (2 * m)) / (1 + z * z / m)
    half = z * math.sqrt(p * (1 - p) / m + z * z / (4 * m * m)) / (1 + z * z / m)
    return max(0.0, centre - half), min(1.0, centre + half)


def cell_rows(specs, records: list[dict]) -> list[dict]:
    """One row per (delta, x_s) of the specs' points (COLUMNS), from the done runs' records.

    specs : one SweepSpec or several of the same N and protocol (pieces pooled, e.g. more
    seeds of a cell in another piece); records : the ledger records of those pieces' done runs.
    """
    from studies.ledger import cell

    specs = [specs] if hasattr(specs, "points") else list(specs)
    cells: dict[tuple[float, float], int] = {}
    for spec in specs:
        for point in spec.points():
            key = cell(point.params.delta, point.params.x_s, 0)[:2]
            cells[key] = cells.get(key, 0) + 1
    rows = []
    for (delta, x_s), runs in sorted(cells.items()):
        done = [r for r in records if cell(r["delta"], r["x_s"], 0)[:2] == (delta, x_s)]
        two = sum(bool(r["two_transitions"]) for r in done)
        phi_l = [r["phi_j_L_fine"] for r in done if r["found_L"]]
        phi_s = [r["phi_j_S_fine"] for r in done if r["found_S"]]
        gaps = [r["phi_j_S_fine"] - r["phi_j_L_fine"] for r in done if r["found_L"] and r["found_S"]]
        row = {"delta": delta, "x_s": x_s, "n": int(specs[0].run.get("n")), "protocol": specs[0].run.get("protocol"),
               "runs": runs, "n_done": len(done),
               "two_transition_fraction": two / len(done) if done else math.nan}
        row["two_transition_low"], row["two_transition_high"] = wilson_interval(two, len(done))
        row["phi_j_L"], row["phi_j_L_sem"] = _mean_sem(phi_l)
        row["phi_j_S"], row["phi_j_S_sem"] = _mean_sem(phi_s)
        row["gap"], row["gap_sem"] = _mean_sem(gaps)
        rows.append(row)
    return rows


def onset(rows: list[dict]) -> dict:
    """Which deltas show the line (a cell with two-transition fraction > 1/2) and where it ends.

    Returns {"deltas": {delta: {"line": "yes" | "no" | "open", "cells_done", "cells", "x_s_with_line",
    "largest_gap"}}, "last_with_line", "first_without_above", "complete"}: cells_done counts the
    cells whose every run is done; a delta is "no" only when all its cells are done and none
    shows the line, "open" while it may still; first_without_above is the smallest "no" delta
    above last_with_line; complete is true when every run of every cell is done."""
    by_delta: dict[float, dict] = {}
    for row in rows:
        d = by_delta.setdefault(row["delta"], {"line": "open", "cells_done": 0, "cells": 0, "x_s_with_line": [],
                                               "largest_gap": math.nan})
        d["cells"] += 1
        if row["n_done"] == row.get("runs", row["n_done"]):  # every run of the cell done
            d["cells_done"] += 1
        if row["two_transition_fraction"] > 0.5:
            d["x_s_with_line"].append(row["x_s"])
        if math.isfinite(row["gap"]) and not row["gap"] <= d["largest_gap"]:
            d["largest_gap"] = row["gap"]
    for d in by_delta.values():
        d["line"] = "yes" if d["x_s_with_line"] else ("no" if d["cells_done"] == d["cells"] else "open")
    with_line = [delta for delta, d in by_delta.items() if d["line"] == "yes"]
    last = max(with_line) if with_line else None
    above = [delta for delta, d in by_delta.items() if d["line"] == "no" and (last is None or delta > last)]
    return {"deltas": {f"{delta:g}": d for delta, d in sorted(by_delta.items())},
            "last_with_line": last, "first_without_above": min(above) if above else None,
            "complete": all(d["cells_done"] == d["cells"] for d in by_delta.values())}


def context_rows(path: Path = CONTEXT, deltas=CONTEXT_DELTA, x_lo: float = 0.1, x_hi: float = 0.25) -> list[dict]:
    """The committed diagram's rows at `deltas` and X_S in [x_lo, x_hi] (delta, x_s, protocol,
    n_done, two_fraction, gap of the cell means), or none if the file is absent."""
    if not path.exists():
        return []
    out = []
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            delta, x_s = float(row["delta"]), float(row["x_s"])
            if not (any(math.isclose(delta, d) for d in deltas) and x_lo - 1e-9 <= x_s <= x_hi + 1e-9):
                continue
            two = float(row["two_fraction"]) if row["two_fraction"] not in ("", "nan") else math.nan
            out.append({"delta": delta, "x_s": x_s, "protocol": row["protocol"], "n_done": int(row["n_done"]),
                        "two_transition_fraction": two,
                        "gap": float(row["phi_j_S_mean"]) - float(row["phi_j_L_mean"])})
    return out


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def shared_with_diagram(runs: list[dict], pieces=DIAGRAM_PIECES, results: Path = ROOT / "studies" / "results",
                        specs: Path = ROOT / "sweeps" / "specs") -> dict:
    """Whether the onset runs that the one-protocol diagram ran too come out the same in both.

    A row of a diagram piece's committed jamming_runs.csv (grid and refinement points) is the run
    of the piece's spec parameters at its (delta, X_S, seed); where that run id is an onset run's,
    its sub-grid phi_J^L, phi_J^S and two-transition flag must be equal, bit for bit. Pieces
    without a committed report are skipped.

    Returns {"reports": [piece], "runs": shared runs, "equal": how many agree, "differ": [run id]}.
    """
    from granjam.params import RunParams
    from sweeps.spec import load_spec, run_id

    by_id = {r["run_id"]: r for r in runs}
    out = {"reports": [], "runs": 0, "equal": 0, "differ": []}
    for name in pieces:
        table = results / name / "jamming_runs.csv"
        if not table.exists():
            continue
        out["reports"].append(name)
        spec = load_spec(specs / f"{name}.toml")
        with open(table, newline="") as handle:
            for row in csv.DictReader(handle):
                given = {**spec.run, "delta": float(row["delta"]), "x_s": float(row["x_s"]), "seed": int(row["seed"])}
                record = by_id.get(run_id(RunParams.from_dict(given)))
                if record is None:
                    continue
                out["runs"] += 1
                values = [float(row[k]) if row[k] else math.nan for k in ("phi_j_L_fine", "phi_j_S_fine")]
                same = (all(_same(v, float(record[k])) for v, k in zip(values, ("phi_j_L_fine", "phi_j_S_fine")))
                        and (row["two_transitions"] == "True") == bool(record["two_transitions"]))
                if same:
                    out["equal"] += 1
                else:
                    out["differ"].append(record["run_id"])
    return out


def cpu_against_estimate(specs: dict, records: list[dict]) -> dict:
    """Total measured CPU time of the done runs against granjam.cost.estimate_run (the dry-run's
    model) over the runs it has a model for."""
    from granjam.cost import CostModelError, estimate_run

    params = {p.run_id: p.params for spec in specs.values() for p in spec.points()}
    measured = [r["cpu_s"] for r in records if math.isfinite(r.get("cpu_s", math.nan))]
    both_est, both_cpu = 0.0, 0.0
    modelled = 0
    for record in records:
        p = params.get(record["run_id"])
        if p is None or not math.isfinite(record.get("cpu_s", math.nan)):
            continue
        try:
            estimate = estimate_run(p).core_s
        except CostModelError:
            continue
        modelled += 1
        both_est += estimate
        both_cpu += record["cpu_s"]
    return {"runs": len(records), "runs_with_cpu_s": len(measured), "cpu_h": round(sum(measured) / 3600.0, 4),
            "runs_with_cost_model": modelled, "estimate_cpu_h_of_those": round(both_est / 3600.0, 4),
            "measured_cpu_h_of_those": round(both_cpu / 3600.0, 4),
            "estimate_over_measured": round(both_est / both_cpu, 3) if both_cpu else None}


def _fmt(value, digits: int = 4) -> str:
    if isinstance(value, float):
        return "—" if not math.isfinite(value) else f"{value:.{digits}f}"
    return str(value)


def _pm(mean: float, sem: float) -> str:
    if not math.isfinite(mean):
        return "—"
    return f"{mean:.4f}" + (f" ± {sem:.4f}" if math.isfinite(sem) else "")


def markdown(document: dict) -> str:
    lines = [f"Command: `{document['command']}` (code {document['code_version']}, {document['cores']} cores)", ""]
    for name, piece in document["pieces"].items():
        lines.append(f"Piece {name} ({piece['spec']}): {piece['done']} of {piece['runs']} runs done, "
                     f"{len(piece['refinement'])} refinement X_S point(s).")
    lines += ["", "| δ | X_S | N | runs | done | two-transition fraction (68 % interval) | φ_J^L | φ_J^S | "
              "gap φ_J^S − φ_J^L |", "|---|---|---|---|---|---|---|---|---|"]
    for row in document["table"]:
        fraction = _fmt(row["two_transition_fraction"], 2)
        if math.isfinite(row["two_transition_low"]):
            fraction += f" ({row['two_transition_low']:.2f}–{row['two_transition_high']:.2f})"
        lines.append(f"| {row['delta']:g} | {row['x_s']:g} | {row['n']} | {row['runs']} | {row['n_done']} | "
                     f"{fraction} | {_pm(row['phi_j_L'], row['phi_j_L_sem'])} | "
                     f"{_pm(row['phi_j_S'], row['phi_j_S_sem'])} | {_pm(row['gap'], row['gap_sem'])} |")
    if document["context"]:
        lines += ["", "Below the interval, the committed diagram (cell means; "
                  "studies/results/paper_diagram_combined/jamming_diagram.csv):", "",
                  "| δ | X_S | protocol | done | two-transition fraction | gap of the means |",
                  "|---|---|---|---|---|---|"]
        for row in document["context"]:
            lines.append(f"| {row['delta']:g} | {row['x_s']:g} | {row['protocol']} | {row['n_done']} | "
                         f"{_fmt(row['two_transition_fraction'], 2)} | {_fmt(row['gap'])} |")
    for n, o in document["onset"].items():
        lines += ["", f"N = {n}:", "", "| δ | shows the line | X_S with fraction > 1/2 | largest gap | cells done |",
                  "|---|---|---|---|---|"]
        for delta, d in o["deltas"].items():
            lines.append(f"| {delta} | {d['line']} | "
                         f"{', '.join(f'{x:g}' for x in d['x_s_with_line']) or '—'} | {_fmt(d['largest_gap'])} | "
                         f"{d['cells_done']} / {d['cells']} |")
        lines += ["", f"N = {n}: " + onset_sentence(o)]
    c = document["cpu"]
    lines += ["", f"CPU time: {c['cpu_h']:.3f} CPU-hours over {c['runs_with_cpu_s']} runs; the dry-run's cost model "
              f"covers {c['runs_with_cost_model']} of them: estimate {c['estimate_cpu_h_of_those']:.3f} against "
              f"measured {c['measured_cpu_h_of_those']:.3f} CPU-hours "
              f"(ratio {c['estimate_over_measured']})."]
    shared = document.get("shared_with_diagram")
    if shared and shared["reports"]:
        lines += ["", f"Runs shared with the one-protocol diagram ({', '.join(shared['reports'])}, the same run ids): "
                  f"{shared['equal']} of {shared['runs']} have the same sub-grid φ_J^L, φ_J^S and two-transition "
                  "flag in both, bit for bit" + (f"; differ: {', '.join(shared['differ'])}" if shared["differ"] else "")
                  + "."]
    for note in document["notes"]:
        lines.append(f"- {note}")
    return "\n".join(lines) + "\n"


def onset_sentence(o: dict) -> str:
    geometry = (f"geometry: tetrahedral hole δ = {TETRAHEDRAL:.3f}, octahedral hole δ = {OCTAHEDRAL:.3f}; "
                f"paper δ_min ≈ {PAPER_DELTA_MIN}")
    state = "" if o["complete"] else " (not every cell is done yet)"
    last, first = o["last_with_line"], o["first_without_above"]
    if last is None:
        return f"No δ of these pieces shows the line so far{state}; {geometry}."
    if first is None:
        return f"The largest δ that shows the line is {last:g}, and no larger δ is known not to{state}; {geometry}."
    return f"The second line ends between δ = {last:g} (shows it) and δ = {first:g} (does not){state}; {geometry}."


def figure(document: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_two, ax_gap) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for k, delta in enumerate(sorted({r["delta"] for r in document["context"]})):
        rows = sorted((r for r in document["context"] if r["delta"] == delta), key=lambda r: r["x_s"])
        x = [r["x_s"] for r in rows]
        style = {"ls": "--", "color": f"{0.7 - 0.25 * (k % 2):.2f}", "marker": "sv"[k % 2], "ms": 4}
        ax_two.plot(x, [r["two_transition_fraction"] for r in rows], **style)
        ax_gap.plot(x, [r["gap"] for r in rows], **style, label=f"δ = {delta:g} (diagram)")
    deltas = sorted({r["delta"] for r in document["table"]})
    sizes = sorted({r["n"] for r in document["table"]})
    for (k, delta), (m, n) in ((kd, mn) for kd in enumerate(deltas) for mn in enumerate(sizes)):
        rows = [r for r in document["table"] if r["delta"] == delta and r["n"] == n and r["n_done"]]
        if not rows:
            continue
        x = [r["x_s"] for r in rows]
        style = {"color": f"C{k}", "marker": "o*s^"[m % 4], "ms": 5 + 4 * m, "ls": "-" if m == 0 else "none"}
        fraction = [r["two_transition_fraction"] for r in rows]
        ax_two.errorbar(x, fraction, yerr=[[f - r["two_transition_low"] for f, r in zip(fraction, rows, strict=True)],
                                           [r["two_transition_high"] - f for f, r in zip(fraction, rows, strict=True)]],
                        capsize=2, **style)
        ax_gap.errorbar(x, [r["gap"] for r in rows], yerr=[0.0 if not math.isfinite(r["gap_sem"]) else r["gap_sem"]
                                                            for r in rows], capsize=2, **style,
                        label=f"δ = {delta:g}, N = {n}")
    ax_two.axhline(0.5, color="k", lw=0.5)
    ax_two.set(xlabel="X_S", ylabel="fraction of seeds with two transitions", ylim=(-0.05, 1.05))
    ax_gap.set(xlabel="X_S", ylabel="φ_J^S − φ_J^L (sub-grid)")
    ax_gap.legend(fontsize=8)
    fig.suptitle("where the second line ends (quasistatic_unload; 68 % Wilson intervals, gap ± standard error)")
    fig.savefig(out, dpi=120)
    plt.close(fig)


def reduce(base: Path, out: Path, command: str, replace: bool = False) -> int:
    from granjam.provenance import code_version
    from studies.ledger import LedgerConflict, jamming_records, merge, read_ledger, spec_run_ids, write_ledger
    from sweeps.store import write_text_atomic

    names = pieces()
    try:
        earlier = read_ledger(out)
        added = {name: piece_refinement(name, base, earlier) for name in names}
        specs = {name: piece_spec(name, added[name]) for name in names}
        measured = [r for name in names for r in jamming_records(store_path(load(name), base), name)]
        runs, notes = merge(earlier.get("runs", []), measured, {name: spec_run_ids(specs[name]) for name in names},
                            replace=replace)
    except LedgerConflict as error:  # a store against the ledger, or a damaged ledger file (LedgerDamaged)
        print(f"reduce: {error}; nothing written", file=sys.stderr)
        return 3
    by_n: dict[int, list[str]] = {}
    for name in names:  # pieces of one N pool their runs cell by cell
        by_n.setdefault(int(specs[name].run.get("n")), []).append(name)
    table = [row for n, group in sorted(by_n.items())
             for row in cell_rows([specs[g] for g in group], [r for r in runs if r["piece"] in group])]
    document = {
        "command": command,
        "code_version": code_version(),
        "cores": os.cpu_count(),
        "pieces": {name: {"spec": f"sweeps/specs/second_line_onset/{name}.toml",
                          "done": sum(r["piece"] == name for r in runs), "runs": len(specs[name]),
                          "refinement": added[name]} for name in names},
        "notes": notes,
        "table": table,
        "context": context_rows(),
        "onset": {f"{n}": onset([r for r in table if r["n"] == n]) for n in sorted({r["n"] for r in table})},
        "cpu": cpu_against_estimate(specs, runs),
        "shared_with_diagram": shared_with_diagram(runs),
        "runs": runs,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    write_ledger(out, document)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    write_text_atomic(out.with_suffix(".csv"), buffer.getvalue())
    text = markdown(document)
    write_text_atomic(out.with_suffix(".md"), text)
    if table:
        figure(document, out.with_suffix(".png"))
    for note in notes:
        print(note, file=sys.stderr)
    print(text)
    return 0


def main(argv=None) -> int:
    global SPECS
    parser = pieces_runner.study_parser(__doc__, SPECS, DEFAULT_OUT,
                                        "reduce: the results JSON (.csv, .md, .png beside it)")
    args = parser.parse_args(argv)
    SPECS = Path(args.specs)
    base = Path(args.base).resolve()
    if args.action == "run":
        names = args.pieces or pieces()
        why = pieces_runner.run_arguments_error(args, names, pieces())
        if why:
            print(why, file=sys.stderr)
            return 2
        pieces_runner.stop_on_sigterm()
        return run_pieces(names, base, args.hours, args.workers)
    command = "python -m studies.second_line_onset " + " ".join(argv if argv is not None else sys.argv[1:])
    return reduce(base, Path(args.out), command, args.replace_conflicts)


if __name__ == "__main__":
    sys.exit(main())
