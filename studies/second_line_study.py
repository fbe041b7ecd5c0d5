"""The second jamming line at delta = 0.15: quasi-static against dynamic (issue 9's study).

    python -m studies.second_line_study list                       # pieces, runs done per store
    python -m studies.second_line_study run qs_n3000 --hours 2     # one piece: ~2 h, then stop
    python -m studies.second_line_study run final_qsu_n6000 --x-s 0.15 0.2   # only these X_S of it
    python -m studies.second_line_study run final_qsu_n6000 --x-s 0.2 --seeds 2   # and these seeds
    python -m studies.second_line_study reduce                     # tables from whatever is done
    python -m studies.second_line_study carry final_qsu_n6000      # reduce, then carry its unfinished runs

Every piece of the study is a sweep spec under sweeps/specs/ (one store per spec under
results/second_line/, so one protocol and one parameter set per store):

  qs_n3000, dyn_r3e-4_n3000, dyn_r1e-4_n3000, dyn_r3e-5_n3000, dyn_r1e-5_n3000
      delta = 0.15, X_S in {0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4}, N = 3000, 3 seeds:
      quasi-static against the dynamic protocol at four unloading rates;
  qsu_n3000, ref_mono_qsu_n2000, ref_d073_x04_qsu_n2000
      protocol "quasistatic_unload" (dynamic loading at rate_load 3e-4, then the
      quasi-static unloading) on the same scenes as qs_n3000 and the references: does
      the quasi-static loading, three quarters of that protocol's FIRE steps, matter?
  qsu_phimax086_n3000, dyn_r3e-5_phimax086_n3000
      phi_max = 0.86 at X_S <= 0.2 (the stores above use the default 0.92 there);
  final_qsu_n6000
      the final table at the paper's N = 6000 with the protocol the study picked
      (quasistatic_unload);
  ref_mono_*_n2000, ref_d073_x04_*_n2000
      monodisperse and delta = 0.73, X_S = 0.4 at N = 2000: quasi-static against the
      dynamic rates 3e-5 and 1e-5.

`run SPEC --hours H` runs `python -m sweeps.run sweeps/specs/SPEC.toml --order cheapest` (the
cheapest runs first, so that each piece finishes as many whole runs as it can) for at most H hours
and then stops it (SIGTERM, which the sweep takes as a first Ctrl-C): finished runs are in
the store, running ones resume from their last checkpoint (every 300 s) when the same
command runs again, so a study of any size is paid in pieces of H hours. A run that outlives
the machine travels as its checkpoint: `carry PIECE` (or `run ... --carry`, after the time
box) reduces, so that the ledger holds every done run, then writes the piece's unfinished
runs alone to studies/carry/PIECE.zip (`python -m sweeps.archive STORE OUT --unfinished`;
committed, at most 10 MB) or removes that file when no run is unfinished. `run` on a
machine without the piece's store extracts that file into it first, so the same command
continues; narrow it with --x-s and --seeds to the runs the ledger lacks. Ctrl-C, or `kill
PID` of this runner (SIGTERM; a runner started in the background by a script ignores
SIGINT), stops the piece the same way (and carries it, with --carry) and exits 130.
`reduce` writes studies/results/second_line_study.{md,json}
(and the final table as second_line_n6000.csv, `final_csv`):
per store and X_S, phi_J^L and phi_J^S (grid rule and sub-grid value, mean +- standard
error over the seeds where found), the two-transition fraction and the cost per run
(particle-steps, core-hours), with the command that made it; the N = 3000 protocols side
by side; and the final table (final_qsu_n6000) with X*_S and X_S° read from it.

The JSON is also the study's ledger (studies.ledger): one record per done run, keyed by piece
and run id. `reduce` adds the runs of every store it finds under --base to the committed
records, so a table keeps the runs of stores that this machine does not have (stores are
never committed; a later session may start on a machine without them); a run in both that
disagrees exits 3 and writes nothing (--replace-conflicts, after a deliberate change of the
phi_J rules, takes the store's values and names each replaced run). Rows of reduces older than the ledger, which kept no
per-run records, are kept while no store here has as many runs of theirs, and marked so.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from studies.pieces import interrupt, store_path

ROOT = Path(__file__).resolve().parents[1]

SPECS = ROOT / "sweeps" / "specs"  # --specs DIR replaces it (e.g. a smoke study)
ORDER = (
    "qs_n3000",
    "qsu_n3000",
    "ref_mono_qsu_n2000",
    "ref_d073_x04_qsu_n2000",
    "dyn_r3e-4_n3000",
    "dyn_r1e-4_n3000",
    "dyn_r3e-5_n3000",
    "dyn_r1e-5_n3000",
    "qsu_phimax086_n3000",
    "dyn_r3e-5_phimax086_n3000",
    "ref_mono_qs_n2000",
    "ref_mono_dyn_r3e-5_n2000",
    "ref_mono_dyn_r1e-5_n2000",
    "ref_d073_x04_qs_n2000",
    "ref_d073_x04_dyn_r3e-5_n2000",
    "ref_d073_x04_dyn_r1e-5_n2000",
    "final_qsu_n6000",
)


def pieces() -> list[str]:
    """Spec names of the study, in the order they are worth running: ORDER's under the
    project's sweeps/specs/ (which holds other studies' specs too), every spec of another
    --specs folder (a smoke study)."""
    found = sorted(p.stem for p in SPECS.glob("*.toml"))
    if SPECS.resolve() == (ROOT / "sweeps" / "specs").resolve():
        return [name for name in ORDER if name in found]
    return [name for name in ORDER if name in found] + [name for name in found if name not in ORDER]


def load(name: str):
    from sweeps.spec import load_spec

    return load_spec(SPECS / f"{name}.toml")


def status(name: str, base: Path) -> dict:
    import sweeps

    spec = load(name)
    path = store_path(spec, base)
    done = 0
    if path.exists():
        done = sum(r.get("status") == "done" for r in sweeps.run_records(path).values())
    return {"piece": name, "runs": len(spec), "done": done, "store": str(path)}


def subset_spec(name: str, x_s: list[float], folder: Path, seeds: list[int] | None = None) -> Path:
    """A copy of piece `name`'s spec in `folder` with [grid] x_s narrowed to `x_s` (and seeds to
    `seeds` when given): the same store and parameters, so its runs are the piece's own runs
    (same run ids), e.g. those a session did not finish while the ledger holds the others.
    ValueError, naming --x-s or --seeds, when a value is not in the piece's grid."""
    from sweeps.spec import load_spec

    spec = load(name)
    unknown = [x for x in x_s if not any(abs(x - g) < 1e-9 for g in spec.x_s)]
    if unknown or not x_s:
        raise ValueError(
            f"--x-s: {', '.join(f'{x:g}' for x in unknown) or 'nothing given'} not in the grid of {name} "
            f"({', '.join(f'{g:g}' for g in spec.x_s)})"
        )
    if seeds is not None and (not seeds or not set(seeds) <= set(spec.seeds)):
        raise ValueError(f"--seeds: {', '.join(str(s) for s in seeds if s not in spec.seeds) or 'nothing given'} "
                         f"not among the seeds of {name} ({', '.join(str(s) for s in spec.seeds)})")
    text = (SPECS / f"{name}.toml").read_text()
    narrowed = {"x_s": f"x_s = [{', '.join(repr(float(x)) for x in x_s)}]"}
    if seeds is not None:
        narrowed["seeds"] = f"seeds = [{', '.join(str(int(s)) for s in sorted(set(seeds)))}]"
    for key, line in narrowed.items():
        pattern = re.compile(rf"^{key}\s*=.*$", re.M)
        if len(pattern.findall(text)) != 1:
            option = "--x-s" if key == "x_s" else "--seeds"
            raise ValueError(f"{option}: {name}.toml has no single '{key} = ...' line to narrow")
        text = pattern.sub(line, text)
    path = Path(folder) / f"{name}.toml"
    path.write_text(text)
    subset = {p.run_id for p in load_spec(path).points()}
    if not subset <= {p.run_id for p in spec.points()}:
        raise ValueError(f"--x-s: the narrowed spec of {name} names runs that the piece does not")
    return path


def run_piece(
    name: str, hours: float, workers: int | None, base: Path, spec_path: Path | None = None
) -> tuple[int, bool]:
    """Run one spec (its file, or `spec_path`: subset_spec) for at most `hours`, then interrupt
    it (the store resumes). Returns the sweep's exit code and whether the user interrupted
    (Ctrl-C) rather than the time box."""
    command = [sys.executable, "-m", "sweeps.run", str(spec_path or SPECS / f"{name}.toml"), "--order", "cheapest"]
    if workers:
        command += ["--workers", str(workers)]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(
            [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
        ),
    }
    process = subprocess.Popen(command, cwd=base, env=env)
    user = False
    try:
        return process.wait(timeout=hours * 3600.0), False
    except subprocess.TimeoutExpired:
        why = f"stopped after {hours} h"
    except KeyboardInterrupt:  # Ctrl-C, or SIGINT / SIGTERM to this runner: stop the sweep the same way
        why, user = "interrupted", True
        try:  # Ctrl-C in a terminal reaches the sweep too: let it start its own stop first
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass
    # SIGTERM, not SIGINT: a runner started in the background by a script passes SIGINT on
    # ignored, and the sweep stops on SIGTERM as on a first Ctrl-C (a SIGTERM during its stop
    # is ignored); past 120 s, SIGKILL (runs resume from their last checkpoint)
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    try:
        process.wait(timeout=120.0)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    print(f"{name}: {why}; run the same command again to continue", flush=True)
    return 130, user


def _mean_sem(values) -> tuple[float, float, int]:
    values = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    if values.size == 0:
        return math.nan, math.nan, 0
    sem = float(values.std(ddof=1) / math.sqrt(values.size)) if values.size > 1 else math.nan
    return float(values.mean()), sem, int(values.size)


def piece_runs(name: str, base: Path) -> list[dict]:
    """The ledger records (studies.ledger) of a piece's done runs; none if its store is not here."""
    from studies.ledger import jamming_records

    return jamming_records(store_path(load(name), base), name)


def _study_order(record: dict) -> tuple:
    return (ORDER.index(record["piece"]) if record["piece"] in ORDER else len(ORDER), record["piece"], record["x_s"])


def rows_from_runs(runs: list[dict], name: str) -> list[dict]:
    """Per X_S of one piece: phi_J^L, phi_J^S (grid, sub-grid; mean +- sem over the seeds
    where found), two-transition fraction, contact fraction at the top and cost per run."""
    spec = load(name)
    params = spec.run_defaults
    mine = [r for r in runs if r["piece"] == name]
    rows = []
    for delta, x_s in sorted({(r["delta"], r["x_s"]) for r in mine}):
        cell = [r for r in mine if r["delta"] == delta and r["x_s"] == x_s]
        row = {
            "piece": name,
            "protocol": params.get("protocol", "dynamic"),
            "rate_unload": params.get("rate_unload"),
            "phi_max": params.get("phi_max"),
            "n": params["n"],
            "delta": delta,
            "x_s": x_s,
            "done": len(cell),
            "runs": len(spec.seeds),
            "source": "runs",
        }
        for key, found in (
            ("phi_j_L", "found_L"),
            ("phi_j_S", "found_S"),
            ("phi_j_L_fine", "found_L"),
            ("phi_j_S_fine", "found_S"),
        ):
            row[key], row[f"{key}_sem"], row[f"{key}_count"] = _mean_sem([r[key] for r in cell if r[found]])
        row["two_fraction"] = float(np.mean([r["two_transitions"] for r in cell]))
        tops = [r["small_in_contact_at_top"] for r in cell if np.isfinite(r["small_in_contact_at_top"])]
        row["small_in_contact_at_top"] = float(np.mean(tops)) if tops else math.nan
        row["particle_steps"] = float(np.nanmean([r["particle_steps"] for r in cell]))
        # CPU time; a run recorded before cpu_s counts at its wall time (core_hours_wall_runs says how many)
        row["core_hours"] = float(np.nanmean([r.get("cpu_s", r["wall_s"]) for r in cell])) / 3600.0
        row["core_hours_wall_runs"] = sum(1 for r in cell if "cpu_s" not in r)
        rows.append(row)
    return rows


def study_rows(runs: list[dict], earlier_rows: list[dict], earlier_command: str) -> tuple[list[dict], list[str]]:
    """The study's rows: from the ledger's runs; where an earlier reduce left a row of a
    (piece, x_s) with more done runs than the ledger has (reduces before the ledger kept
    only rows, and their stores may be gone), that row, marked with where it came from."""
    rows = {(r["piece"], r["x_s"]): r for name in pieces() for r in rows_from_runs(runs, name)}
    kept = {}
    for old in earlier_rows:
        key = (old["piece"], old["x_s"])
        if old["piece"] not in pieces() or old.get("source") == "runs":
            continue  # the ledger holds every run of a row it made
        if old["done"] > rows.get(key, {}).get("done", 0):
            rows[key] = {**old, "source": "kept", "kept_from": old.get("kept_from", earlier_command)}
            kept.setdefault((old["piece"], rows[key]["kept_from"]), []).append(f"{old['x_s']:g}")
    notes = [
        f"rows kept from `{source}` (their stores are not here, and that reduce, older than the ledger, kept no "
        "per-run records): "
        + "; ".join(f"{piece} X_S = {', '.join(xs)}" for (piece, s), xs in kept.items() if s == source)
        for source in dict.fromkeys(s for _, s in kept)
    ]
    return sorted(rows.values(), key=_study_order), notes


def _fmt(row, key) -> str:
    value, sem = row.get(key, math.nan), row.get(f"{key}_sem", math.nan)
    if not np.isfinite(value):
        return "not found"
    return f"{value:.4f}" + (f" ± {sem:.4f}" if np.isfinite(sem) else "") + f" ({row.get(f'{key}_count', 0)})"


def markdown(rows: list[dict]) -> str:
    head = (
        "| piece | protocol | rate_unload | φ_max | N | X_S | done/runs | φ_J^L | φ_J^L (fine) | φ_J^S | φ_J^S (fine) "
        "| two transitions | small in contact at φ_max | particle-steps / run | core-h / run |\n|" + "---|" * 15
    )
    lines = [head]
    for r in rows:
        rate = "—" if r["protocol"] != "dynamic" else f"{r['rate_unload']:g}"
        phi_max = "default" if r["phi_max"] is None else f"{r['phi_max']:g}"
        lines.append(
            f"| {r['piece']} | {r['protocol']} | {rate} | {phi_max} | {r['n']} | {r['x_s']:g} | "
            f"{r['done']}/{r['runs']} | {_fmt(r, 'phi_j_L')} | {_fmt(r, 'phi_j_L_fine')} | {_fmt(r, 'phi_j_S')} | "
            f"{_fmt(r, 'phi_j_S_fine')} | {r['two_fraction']:.2f} | {r.get('small_in_contact_at_top', math.nan):.2f} | "
            f"{r['particle_steps']:.3g} | {r['core_hours']:.3g} |"
        )
    return "\n".join(lines) + "\n"


#: the paper's values at delta = 0.15 (captions of its Figs. 13-14): X_S -> (phi_J^L, phi_J^S)
PAPER = {0.1: (0.717, 0.871), 0.2: (0.804, 0.820), 0.4: (0.769, 0.769)}

#: the delta = 0.15, N = 3000, phi_max = 0.92 pieces side by side, slowest last
COMPARED = ("dyn_r3e-4_n3000", "dyn_r1e-4_n3000", "dyn_r3e-5_n3000", "dyn_r1e-5_n3000", "qs_n3000", "qsu_n3000")


def comparison(rows: list[dict]) -> str:
    """One line per X_S: phi_J^L / phi_J^S (sub-grid, mean +- sem, seeds found) and the
    two-transition fraction of each protocol, beside the paper's values."""
    by = {(r["piece"], r["x_s"]): r for r in rows}
    pieces_here = [p for p in COMPARED if any(k[0] == p for k in by)]
    x_values = sorted({x for p, x in by if p in pieces_here})

    def cell(r, key):
        value, sem, count = r.get(key, math.nan), r.get(f"{key}_sem", math.nan), r.get(f"{key}_count", 0)
        if not np.isfinite(value):
            return "—"
        return (
            f"{value:.3f}"
            + (f" ± {sem:.3f}" if np.isfinite(sem) else "")
            + ("" if count == r["runs"] else f" ({count}/{r['runs']})")
        )

    head = "| X_S | " + " | ".join(f"{p}: φ_J^L / φ_J^S (two)" for p in pieces_here) + " | paper φ_J^L / φ_J^S |"
    lines = [head, "|" + "---|" * (len(pieces_here) + 2)]
    for x in x_values:
        cells = []
        for p in pieces_here:
            r = by.get((p, x))
            cells.append(
                "not run"
                if r is None
                else f"{cell(r, 'phi_j_L_fine')} / {cell(r, 'phi_j_S_fine')} "
                f"({r['two_fraction']:.2f}; {r['done']}/{r['runs']} done)"
            )
        paper = PAPER.get(round(x, 6))
        lines.append(f"| {x:g} | " + " | ".join(cells) + f" | {'—' if paper is None else f'{paper[0]} / {paper[1]}'} |")
    return "\n".join(lines) + "\n"


#: the piece whose table is the study's answer, at the paper's N
FINAL = "final_qsu_n6000"


def read_ends(rows: list[dict], piece: str) -> tuple[str, dict]:
    """X*_S and X_S° of one piece (sentence, {"x_star": (lo, hi), "x_s_end": (lo, hi)} where
    bracketed), read from the X_S whose seeds are all done by the diagram's rule (two
    transitions in more than half of the seeds; sweeps.refine.feature_intervals)."""
    from sweeps.refine import feature_intervals

    mine = sorted((r for r in rows if r["piece"] == piece), key=lambda r: r["x_s"])
    complete = [r["done"] == r["runs"] for r in mine]
    ends = feature_intervals([r["x_s"] for r in mine], complete, [r["two_fraction"] > 0.5 for r in mine])
    whole = [f"{r['x_s']:g}" for r, c in zip(mine, complete) if c]
    words = {
        "x_star": "X*_S (the lines meet) in ({lo:g}, {hi:g})",
        "x_s_end": "X_S° (the second line ends) in ({lo:g}, {hi:g}]",
    }
    found = [words[k].format(lo=lo, hi=hi) for k, (lo, hi) in ends.items()]
    return (
        f"{piece}: "
        + ("; ".join(found) if found else "X*_S and X_S° not bracketed")
        + f" (from the X_S whose seeds are all done: {', '.join(whole) or 'none'})"
    ), ends


def final_table(rows: list[dict], piece: str = FINAL) -> tuple[str, dict]:
    """The final table (markdown) and its ends (`read_ends`): per X_S of `piece`, sub-grid
    phi_J^L / phi_J^S (mean +- sem), the two-transition fraction and the runs done, beside
    the paper's values."""
    mine = sorted((r for r in rows if r["piece"] == piece), key=lambda r: r["x_s"])
    if not mine:
        return f"{piece}: no run done yet\n", {}
    lines = ["| X_S | φ_J^L | φ_J^S | two transitions | runs done | paper φ_J^L / φ_J^S |", "|---|---|---|---|---|---|"]
    for r in mine:
        paper = PAPER.get(round(r["x_s"], 6))
        lines.append(
            f"| {r['x_s']:g} | {_fmt(r, 'phi_j_L_fine')} | {_fmt(r, 'phi_j_S_fine')} | {r['two_fraction']:.2f} | "
            f"{r['done']}/{r['runs']} | {'—' if paper is None else f'{paper[0]} / {paper[1]}'} |"
        )
    sentence, ends = read_ends(rows, piece)
    return "\n".join(lines) + f"\n\n{sentence}; paper X*_S ≈ 0.21, X_S° ≈ 0.1\n", ends


def cost_against_estimate(rows: list[dict]) -> dict:
    """The core-hours the study's done runs took against the dry-run's estimate of the same runs.

    Parameters
    ----------
    rows : list of dict
        The study's rows (`study_rows`): per piece and X_S, runs done and core-hours per run
        (CPU time where the runs recorded it; rows kept from reduces older than the ledger
        hold the workers' wall time, as their runs predate CPU-time records: an upper bound,
        one single-threaded worker per core).

    Returns
    -------
    dict
        {"pieces": {piece: totals}, "total": totals}, totals being runs (done), core_h
        (measured), wall_runs (runs counted at wall time), modelled_runs, estimate_core_h
        and measured_core_h_modelled (the runs the cost model covers: granjam.cost.estimate_run,
        the mean over the piece's seeds at that X_S, times the runs done),
        estimate_over_measured, and remaining_estimate_core_h (the runs not done yet).
    """
    from granjam.cost import CostModelError, estimate_run
    from studies.ledger import cell

    def estimate_h(points) -> float | None:
        try:
            return float(np.mean([estimate_run(p.params).core_s for p in points])) / 3600.0 if points else None
        except CostModelError:
            return None

    keys = ("runs", "core_h", "wall_runs", "modelled_runs", "estimate_core_h", "measured_core_h_modelled",
            "remaining_estimate_core_h")
    pieces_out: dict[str, dict] = {}
    by_cell = {(r["piece"], *cell(r["delta"], r["x_s"], 0)[:2]): r for r in rows}
    for name in dict.fromkeys([*pieces(), *(r["piece"] for r in rows)]):
        cells: dict[tuple, list] = {}
        for p in load(name).points():
            cells.setdefault((name, *cell(p.delta, p.x_s, 0)[:2]), []).append(p)
        piece = dict.fromkeys(keys, 0)
        for key in dict.fromkeys([*cells, *(k for k in by_cell if k[0] == name)]):
            r, points = by_cell.get(key), cells.get(key, [])
            done = r["done"] if r else 0
            estimate = estimate_h(points)
            if r is not None:
                measured = r["core_hours"] * done
                piece["runs"] += done
                piece["core_h"] += measured
                piece["wall_runs"] += done if r.get("source") == "kept" else int(r.get("core_hours_wall_runs", 0))
                if estimate is not None:
                    piece["modelled_runs"] += done
                    piece["estimate_core_h"] += estimate * done
                    piece["measured_core_h_modelled"] += measured
            if estimate is not None:
                piece["remaining_estimate_core_h"] += estimate * max(len(points) - done, 0)
        if piece["runs"] or piece["remaining_estimate_core_h"]:
            pieces_out[name] = piece

    def finish(totals: dict) -> dict:
        out = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in totals.items()}
        both = totals["measured_core_h_modelled"]
        out["estimate_over_measured"] = round(totals["estimate_core_h"] / both, 3) if both else None
        return out

    total = {k: sum(piece[k] for piece in pieces_out.values()) for k in keys}
    return {"pieces": {name: finish(piece) for name, piece in pieces_out.items()}, "total": finish(total)}


def cost_markdown(cost: dict) -> str:
    """The table of `cost_against_estimate`: one line per piece and the total."""
    lines = ["| piece | runs done | core-hours | of them at wall time | dry-run estimate (runs modelled) | "
             "estimate / measured | still to run: estimate |", "|---|---|---|---|---|---|---|"]
    for name, c in [*cost["pieces"].items(), ("total", cost["total"])]:
        ratio = "—" if c["estimate_over_measured"] is None else f"{c['estimate_over_measured']:.2f}"
        lines.append(f"| {name} | {c['runs']} | {c['core_h']:.2f} | {c['wall_runs']} runs | "
                     f"{c['estimate_core_h']:.2f} ({c['modelled_runs']}) | {ratio} | "
                     f"{c['remaining_estimate_core_h']:.2f} |")
    return "\n".join(lines) + "\n"


#: columns of the final table's CSV (final_csv)
FINAL_CSV_COLUMNS = ("x_s", "n", "runs", "n_done", "phi_j_L", "phi_j_L_se", "phi_j_S", "phi_j_S_se",
                     "two_transition_fraction", "paper_phi_j_L", "paper_phi_j_S")


def final_csv(rows: list[dict], piece: str = FINAL) -> str:
    """second_line_n6000.csv: one line per X_S of `piece`'s grid, FINAL_CSV_COLUMNS: the sub-grid
    phi_J^L and phi_J^S (mean and standard error over the done seeds that found them), the
    two-transition fraction and the paper's values; empty fields where nothing is known yet."""
    spec = load(piece)
    by_x_s = {round(r["x_s"], 9): r for r in rows if r["piece"] == piece}

    def value(row, key):
        number = row.get(key, math.nan)
        return f"{number:.6g}" if number is not None and np.isfinite(number) else ""

    lines = [",".join(FINAL_CSV_COLUMNS)]
    for x_s in spec.x_s:
        row = by_x_s.get(round(x_s, 9), {})
        paper = PAPER.get(round(x_s, 6), ("", ""))
        lines.append(",".join([
            f"{x_s:g}", str(spec.run_defaults["n"]), str(len(spec.seeds)), str(row.get("done", 0)),
            value(row, "phi_j_L_fine"), value(row, "phi_j_L_fine_sem"), value(row, "phi_j_S_fine"),
            value(row, "phi_j_S_fine_sem"), value(row, "two_fraction") if row else "", str(paper[0]), str(paper[1]),
        ]))
    return "\n".join(lines) + "\n"


#: where a piece's unfinished runs travel between machines (`carry`)
CARRY = ROOT / "studies" / "carry"


def carry_path(name: str, carry: Path = CARRY) -> Path:
    """The archive that carries piece `name`'s unfinished runs: CARRY/<name>.zip."""
    return Path(carry) / f"{name}.zip"


def pick_up(name: str, base: Path, carry: Path = CARRY) -> str | None:
    """Where piece `name`'s store is not here and its carry archive is, extract the archive into
    the store (sweeps.archive.extract_archive; ArchiveError when it is damaged). Returns the
    line to print, or None when there was nothing to do."""
    from sweeps.archive import extract_archive

    path, archive = store_path(load(name), base), carry_path(name, carry)
    if path.exists() or not archive.exists():
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    summary = extract_archive(archive, path)
    return (f"{name}: extracted {archive} into {path}: {summary.files} files, the unfinished runs an earlier "
            "machine carried forward")


def carry_forward(name: str, base: Path, carry: Path = CARRY) -> str:
    """Write piece `name`'s unfinished runs (those with a checkpoint) to its carry archive, the
    done runs left out (sweeps.archive.archive_store with unfinished=True), or remove the archive
    when no run is unfinished. Call it after a reduce: the done runs then live in the ledger.
    Returns the line to print; ArchiveError when the store cannot be archived."""
    from sweeps.archive import COMMIT_LIMIT_BYTES, archive_store

    path, archive = store_path(load(name), base), carry_path(name, carry)
    unfinished = sorted(p.stem for p in (path / "checkpoints").glob("*.npz") if "." not in p.stem)
    if not unfinished:
        existed = archive.exists()
        archive.unlink(missing_ok=True)
        return f"{name}: no unfinished run" + (f"; removed {archive}" if existed else "")
    archive.parent.mkdir(parents=True, exist_ok=True)
    summary = archive_store(path, archive, force=True, unfinished=True)
    line = (f"{name}: {len(unfinished)} unfinished run(s) carried in {archive} ({summary.archive_bytes / 1e6:.3g} MB; "
            f"{len(summary.left_out)} done run(s) left out, held by the ledger)")
    if summary.archive_bytes > COMMIT_LIMIT_BYTES:
        line += f"; above the {COMMIT_LIMIT_BYTES / 1e6:g} MB meant for committing it"
    return line


def main(argv=None) -> int:
    global SPECS
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("action", choices=("list", "run", "reduce", "carry"))
    parser.add_argument("piece", nargs="?", help="spec name under sweeps/specs (run, carry)")
    parser.add_argument("--hours", type=float, default=2.0, help="wall-time budget of one piece (run)")
    parser.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default: one per core)")
    parser.add_argument(
        "--x-s",
        type=float,
        nargs="+",
        default=None,
        help="run only these X_S of the piece (run; same store and run ids, e.g. the X_S a table lacks)",
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="with --x-s: only these seeds (run; e.g. the runs the ledger does not hold yet)")
    parser.add_argument("--carry", action="store_true",
                        help="run: after the piece stops, `carry` it (reduce, then its unfinished runs to CARRY_DIR)")
    parser.add_argument("--carry-dir", default=str(CARRY),
                        help="folder of the archives that carry unfinished runs between machines")
    parser.add_argument("--base", default=str(ROOT), help="directory the specs' relative store paths start from")
    parser.add_argument("--results", default=str(ROOT / "studies" / "results"))
    parser.add_argument("--specs", default=str(SPECS), help="folder of the study's spec files")
    parser.add_argument(
        "--replace-conflicts",
        action="store_true",
        help="reduce: a run whose store and ledger differ takes the store's values (after a deliberate "
        "change of the phi_J rules), named in the notes",
    )
    args = parser.parse_args(argv)
    SPECS = Path(args.specs)
    if threading.current_thread() is threading.main_thread():  # `kill PID` stops a piece as Ctrl-C does
        signal.signal(signal.SIGTERM, interrupt)
    base = Path(args.base)
    if args.action == "list":
        for name in pieces():
            s = status(name, base)
            print(f"{name:32s} {s['done']:3d}/{s['runs']:<3d} done   {s['store']}")
        return 0
    if args.action in ("run", "carry") and args.piece not in pieces():
        print(f"piece: expected one of {', '.join(pieces())}, got {args.piece!r}", file=sys.stderr)
        return 2
    if args.action == "carry":
        return carry(args, argv, base)
    if args.action == "run":
        from sweeps.archive import ArchiveError

        try:
            picked = pick_up(args.piece, base, Path(args.carry_dir))
        except ArchiveError as error:
            print(f"{args.piece}: {error.label}: {error}", file=sys.stderr)
            return 5
        if picked:
            print(picked, flush=True)
        t0 = time.time()
        with tempfile.TemporaryDirectory() as folder:
            try:
                if args.seeds is not None and not args.x_s:
                    raise ValueError("--seeds: give --x-s too (the X_S whose seeds to run)")
                spec_path = subset_spec(args.piece, args.x_s, Path(folder), args.seeds) if args.x_s else None
            except ValueError as error:
                print(error, file=sys.stderr)
                return 2
            code, user = run_piece(args.piece, args.hours, args.workers, base, spec_path)
        print(f"{args.piece}: exit {code} after {(time.time() - t0) / 3600:.2f} h", flush=True)
        if args.carry:  # also after Ctrl-C: a machine about to go is the case --carry is for
            try:
                carried = carry(args, argv, base)
            except KeyboardInterrupt:
                print(f"{args.piece}: not carried: interrupted; `python -m studies.second_line_study carry "
                      f"{args.piece}` carries it", file=sys.stderr)
                return 130
            if carried:
                return carried
        if user:
            return 130  # interrupted by the user
        return 0 if code in (0, 130) else code  # the time box ending a piece is the plan, not a failure
    return reduce(args, argv, base)


def carry(args, argv, base: Path) -> int:
    """The `carry` action: reduce (the done runs into the ledger), then `carry_forward`; the exit code."""
    from sweeps.archive import ArchiveError

    code = reduce(args, argv, base, quiet=True)
    if code:
        print(f"{args.piece}: not carried: the reduce failed (exit {code}), so the done runs may not be in the "
              "ledger", file=sys.stderr)
        return code
    try:
        print(carry_forward(args.piece, base, Path(args.carry_dir)), flush=True)
    except ArchiveError as error:
        print(f"{args.piece}: not carried: {error.label}: {error}", file=sys.stderr)
        return 5
    return 0


def reduce(args, argv, base: Path, quiet: bool = False) -> int:
    """The `reduce` action: the ledger, tables and final CSV from the committed records and the
    stores here; exit 3 (nothing written) on a conflict. `quiet`: no table on standard output."""
    from studies.ledger import LedgerConflict, merge, read_ledger, spec_run_ids, write_ledger
    from sweeps.store import write_text_atomic

    results = Path(args.results)
    ledger_path = results / "second_line_study.json"
    try:
        earlier = read_ledger(ledger_path)
        runs, notes = merge(
            earlier.get("runs", []),
            [r for name in pieces() for r in piece_runs(name, base)],
            {name: spec_run_ids(load(name)) for name in pieces()},
            replace=args.replace_conflicts,
        )
    except LedgerConflict as error:  # a store against the ledger, or a damaged ledger file (LedgerDamaged)
        print(f"reduce: {error}; nothing written", file=sys.stderr)
        return 3
    runs.sort(key=lambda r: (*_study_order(r), r["seed"]))
    rows, kept = study_rows(runs, earlier.get("rows", []), earlier.get("command", "an earlier reduce"))
    notes += kept
    if args.action == "reduce":
        command = "python -m studies.second_line_study " + " ".join(argv if argv is not None else sys.argv[1:])
    else:  # the reduce step of `carry`: the command that makes the same files on its own
        defaults = {"base": ROOT, "results": ROOT / "studies" / "results", "specs": ROOT / "sweeps" / "specs"}
        command = "python -m studies.second_line_study reduce" + "".join(
            f" --{key} {getattr(args, key)}" for key, value in defaults.items() if Path(getattr(args, key)) != value)
    results.mkdir(parents=True, exist_ok=True)
    final, ends = final_table(rows)
    cost = cost_against_estimate(rows)
    write_ledger(
        ledger_path,
        {
            "command": command,
            "cores": os.cpu_count(),
            "rows": rows,
            "runs": runs,
            "final_piece": FINAL,
            "final_ends": ends,
            "cost": cost,
        },
    )
    write_text_atomic(
        results / "second_line_study.md",
        f"Command: `{command}` ({os.cpu_count()} cores)\n\n"
        + markdown(rows)
        + "".join(f"\n- {note}" for note in notes)
        + "\n\nδ = 0.15, N = 3000, φ_max = 0.92, sub-grid values:\n\n"
        + comparison(rows)
        + "\n"
        + "\n".join(f"- {read_ends(rows, p)[0]}" for p in COMPARED if any(r["piece"] == p for r in rows))
        + f"\n\nFinal table ({FINAL}: δ = 0.15, N = 6000, sub-grid values):\n\n"
        + final
        + "\nCost: the core-hours of the done runs (CPU time; the runs of kept rows, which predate CPU-time "
        "records, at their workers' wall time) against the dry-run's estimate of the same runs "
        "(granjam.cost.estimate_run):\n\n"
        + cost_markdown(cost),
    )
    if FINAL in pieces():
        write_text_atomic(results / "second_line_n6000.csv", final_csv(rows))
    for note in notes:
        print(note, file=sys.stderr)
    if not quiet:
        print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
