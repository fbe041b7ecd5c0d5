"""fire_force_tol 1e-4 against 1e-6 away from the scene the default was decided on.

    python -m studies.tolerance_scenes --store results/tolerance_scenes.zarr   # [--out FILE.json]

The quasi-static protocols default to fire_force_tol = 1e-4 by the path-dependence study's
ensembles at delta 0.15, X_S 0.2 (docs/studies/path-dependence.md). The spec
sweeps/specs/tolerance_scenes.toml runs the one-protocol diagram's settings (N = 2000,
quasistatic_unload, seeds 0-2) at 1e-4 at delta 0.35, 0.5, 0.73 and X_S 0.15, 0.2, 0.4,
whose 1e-6 runs (the same seeds, so the same start states) are the diagram pieces 7-9's.
Per run it reads the sub-grid phi_J^L and phi_J^S, their found flags and the two-transition
flag from each sweep's committed report folder (jamming_runs.csv), the CPU seconds and the
dry-run's estimate from its studies.estimate_check file, and, with --store (the 1e-4 sweep's
store), the FIRE steps of each run: the 1e-4 runs' from the store's run records, the 1e-6
runs' from the quasi-static cost table's committed record (studies/results/qs_cost_table.json,
by run id). FIRE steps are counts, the same on any machine and load; CPU seconds are not. Per
(delta, X_S) and over all cells: the paired difference 1e-4 - 1e-6 of each phi_J (mean over
the seeds where both runs found it, +- its standard error, the standard deviation of the
differences over sqrt(n)), the two-transition flags of both, and the ratios of the summed FIRE
steps and of the mean CPU seconds; for the 1e-4 runs, the estimate over the measured CPU time (the cost model's
tolerance term, granjam.cost.fire_step_ratio, out of the sample it was calibrated on).
Writes --out (JSON: the command, the inputs, the rows) and the Markdown table beside it.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from studies import ledger

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "studies" / "results"

#: the 1e-4 sweep and the 1e-6 pieces its runs pair with: (report folder, estimate_check file)
LOOSE = ("tolerance_scenes", "estimate_check_tolerance_scenes.json")
TIGHT = tuple((f"paper_diagram_{k}", f"estimate_check_paper_diagram_{k}.json") for k in (7, 8, 9))
PHI = ("phi_j_L_fine", "phi_j_S_fine")


#: the 1e-6 runs' FIRE steps, by run id
FIRE_RECORD = "qs_cost_table.json"


def read_runs(report: Path, estimate_check: Path) -> dict[tuple, dict]:
    """{(delta, x_s, seed): run} of one sweep: the done runs of its report's jamming_runs.csv
    with cpu_s and estimate_cpu_s from its estimate_check file (None where it has none)."""
    costs = {ledger.cell(r["delta"], r["x_s"], r["seed"]): r for r in json.loads(estimate_check.read_text())["runs"]}
    runs = {}
    with open(report / "jamming_runs.csv", newline="") as handle:
        for row in csv.DictReader(handle):
            if row["done"] != "True":
                continue
            key = ledger.cell(row["delta"], row["x_s"], row["seed"])
            cost = costs.get(key, {})
            runs[key] = {
                **{name: float(row[name]) if row[name] else math.nan for name in PHI},
                "found_L": row["found_L"] == "True", "found_S": row["found_S"] == "True",
                "two_transitions": row["two_transitions"] == "True",
                "cpu_s": cost.get("cpu_s"), "estimate_cpu_s": cost.get("estimate_cpu_s"),
                "run_id": cost.get("run_id"), "fire_steps": None,
            }
    return runs


def add_fire_steps(runs: dict[tuple, dict], fire_steps: dict[str, float]) -> None:
    """Set each run's "fire_steps" from {run id: FIRE steps} where its id is there."""
    for run in runs.values():
        if run["run_id"] in fire_steps:
            run["fire_steps"] = float(fire_steps[run["run_id"]])


def _paired(pairs: list[tuple[dict, dict]], name: str, found: str) -> dict:
    """n, mean and standard error of loose - tight of quantity `name` over the pairs where both found it."""
    d = np.array([a[name] - b[name] for a, b in pairs if a[found] and b[found]], dtype=float)
    n = int(d.size)
    sem = float(d.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return {"n": n, "difference": float(d.mean()) if n else math.nan, "se": sem}


def compare(loose: dict[tuple, dict], tight: dict[tuple, dict]) -> list[dict]:
    """One row per (delta, x_s) of `loose` with the same seeds in `tight`, then one row "all".

    Parameters
    ----------
    loose, tight : dict
        read_runs of the 1e-4 sweep and of the 1e-6 pieces.

    Returns
    -------
    list of dict
        delta, x_s (None in the row "all"), seeds (paired), phi_j_L and phi_j_S (`_paired`:
        n, difference, se), two_transitions (loose, tight: runs with two transitions),
        fire_ratio (summed FIRE steps loose / tight over the pairs where both are known; None
        without), cpu_ratio (mean CPU seconds loose / tight) and estimate_over_measured (loose
        runs' summed estimate over summed CPU seconds; None without estimates).
    """
    cells = sorted({k[:2] for k in loose})
    rows = []
    every: list[tuple[dict, dict]] = []
    for cell in [*cells, None]:
        keys = sorted(k for k in loose if k in tight and (cell is None or k[:2] == cell))
        pairs = [(loose[k], tight[k]) for k in keys]
        if cell is not None:
            every += pairs
        if not pairs:
            continue
        cpu = [(a["cpu_s"], b["cpu_s"]) for a, b in pairs if a["cpu_s"] is not None and b["cpu_s"] is not None]
        fire = [(a["fire_steps"], b["fire_steps"]) for a, b in pairs
                if a["fire_steps"] is not None and b["fire_steps"] is not None]
        estimated = [(a["estimate_cpu_s"], a["cpu_s"]) for a, _ in pairs
                     if a["estimate_cpu_s"] is not None and a["cpu_s"] is not None]
        rows.append({
            "delta": None if cell is None else cell[0], "x_s": None if cell is None else cell[1], "seeds": len(pairs),
            "phi_j_L": _paired(pairs, "phi_j_L_fine", "found_L"),
            "phi_j_S": _paired(pairs, "phi_j_S_fine", "found_S"),
            "two_transitions": [sum(a["two_transitions"] for a, _ in pairs),
                                sum(b["two_transitions"] for _, b in pairs)],
            "fire_ratio": (float(sum(a for a, _ in fire) / sum(b for _, b in fire)) if fire else None),
            "cpu_ratio": (float(np.mean([a for a, _ in cpu]) / np.mean([b for _, b in cpu])) if cpu else None),
            "estimate_over_measured": (float(sum(e for e, _ in estimated) / sum(m for _, m in estimated))
                                       if estimated else None),
        })
    return rows


def _cell(q: dict) -> str:
    if not q["n"]:
        return "—"
    if q["n"] < 2:
        return f"{q['difference']:+.4f} (1 pair)"
    return f"{q['difference']:+.4f} ± {q['se']:.4f} ({q['difference'] / q['se']:+.1f} se)" if q["se"] > 0 else \
        f"{q['difference']:+.4f} ± 0"


def markdown(document: dict) -> str:
    """The table of `document["rows"]`."""
    lines = [f"Command: `{document['command']}`; 1e-4 runs from {document['loose']}, 1e-6 runs from "
             f"{', '.join(document['tight'])} (same seeds).", "",
             "| δ | X_S | seeds | φ_J^L: 1e-4 − 1e-6 | φ_J^S: 1e-4 − 1e-6 | two transitions (1e-4 / 1e-6) | "
             "FIRE steps 1e-4 / 1e-6 | CPU 1e-4 / 1e-6 | estimate / measured (1e-4) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in document["rows"]:
        where = ("all", "") if r["delta"] is None else (f"{r['delta']:g}", f"{r['x_s']:g}")
        ratio = "—" if r["cpu_ratio"] is None else f"{r['cpu_ratio']:.2f}"
        fire = "—" if r.get("fire_ratio") is None else f"{r['fire_ratio']:.2f}"
        estimate = "—" if r["estimate_over_measured"] is None else f"{r['estimate_over_measured']:.2f}"
        lines.append(f"| {where[0]} | {where[1]} | {r['seeds']} | {_cell(r['phi_j_L'])} | {_cell(r['phi_j_S'])} | "
                     f"{r['two_transitions'][0]} / {r['two_transitions'][1]} | {fire} | {ratio} | {estimate} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=RESULTS / "tolerance_scenes.json",
                        help="the JSON (default %(default)s)")
    parser.add_argument("--store", type=Path, default=None,
                        help="the 1e-4 sweep's store, for the runs' FIRE steps (without it: no FIRE column)")
    args = parser.parse_args(argv)
    command = " ".join(["python -m studies.tolerance_scenes", *(argv if argv is not None else sys.argv[1:])])
    try:
        loose = read_runs(RESULTS / LOOSE[0], RESULTS / LOOSE[1])
        tight: dict[tuple, dict] = {}
        for report, check in TIGHT:
            tight.update(read_runs(RESULTS / report, RESULTS / check))
        if args.store is not None:
            from sweeps import store

            records = store.run_records(args.store)
            add_fire_steps(loose, {rid: r["fire_steps"] for rid, r in records.items()
                                   if r.get("status") == "done" and r.get("fire_steps") is not None})
            committed = json.loads((RESULTS / FIRE_RECORD).read_text())["runs"]
            add_fire_steps(tight, {r["run_id"]: r["fire_steps"] for r in committed if r.get("fire_steps") is not None})
    except (OSError, KeyError, ValueError) as err:
        print(f"error: a committed input is missing or unreadable ({err}); nothing written", file=sys.stderr)
        return 3
    from granjam.provenance import code_version

    document = {"command": command, "code_version": code_version(), "cores": os.cpu_count(),
                "loose": LOOSE[0], "tight": [report for report, _ in TIGHT], "rows": compare(loose, tight)}
    args.out.write_text(json.dumps(document, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(markdown(document))
    print(f"wrote {args.out} and {args.out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
