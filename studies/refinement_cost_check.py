"""How dear the X_S refinement's points are, against the grid runs of their delta.

The dry-run prices each refinement point that a spec may add as the costliest grid run of
its delta (sweeps/estimate.py). This check measures that rule on the diagram pieces that
were run: from the runs of the calibration's ledger (`qs_cost_table.json`, which keeps
each run's CPU time where the run recorded it, its wall time otherwise, and its parameters)
it takes each `paper_diagram_*` store, splits its runs into grid points (X_S on the spec's
0.05 grid) and refinement points (off it), and prints per piece the refinement runs' total
CPU time against the mean-run rule (count x mean grid run) and the costliest-run rule
(count x costliest grid run, the seeds' mean of the dearest cell). The second should bound
the measurement; the first is the rule the dry-run used before. A run recorded before runs
carried cpu_s counts with its wall time (one process on one core: wall >= CPU), and each
row says how many runs did (`wall_time_runs`).

    python -m studies.refinement_cost_check [--table FILE] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from sweeps.store import write_text_atomic  # noqa: E402

GRID_SPACING = 0.05


def on_grid(x_s: float) -> bool:
    return abs(x_s / GRID_SPACING - round(x_s / GRID_SPACING)) < 1e-6


def measured_s(run: dict) -> float:
    """A run's cost in CPU seconds: its cpu_s, or its wall_s where it was recorded before cpu_s."""
    cpu = run.get("cpu_s")
    return float(cpu) if cpu is not None else float(run["wall_s"])


def piece_rows(runs: list[dict]) -> list[dict]:
    """One row per (diagram store, delta) with refinement points.

    Parameters
    ----------
    runs : list of dict
        The ledger's run records (store, delta, x_s, cpu_s or wall_s in seconds).

    Returns
    -------
    list of dict
        Per piece and delta: run counts, the refinement runs' measured core-hours (CPU time),
        the two rules' core-hours and the measured / rule ratios.
    """
    cells = defaultdict(lambda: defaultdict(list))  # (store, delta) -> x_s -> [CPU seconds]
    wall_only = defaultdict(int)  # (store, delta) -> runs counted with their wall time
    for run in runs:
        if run["store"].startswith("paper_diagram"):
            cells[run["store"], run["delta"]][run["x_s"]].append(measured_s(run))
            wall_only[run["store"], run["delta"]] += run.get("cpu_s") is None
    rows = []
    for (store, delta), by_x_s in sorted(cells.items()):
        grid = [w for x_s, costs in by_x_s.items() if on_grid(x_s) for w in costs]
        refined = [w for x_s, costs in by_x_s.items() if not on_grid(x_s) for w in costs]
        if not refined or not grid:
            continue
        costliest_cell = max(sum(costs) / len(costs) for x_s, costs in by_x_s.items() if on_grid(x_s))
        mean_rule = len(refined) * sum(grid) / len(grid)
        costliest_rule = len(refined) * costliest_cell
        rows.append({"store": store, "delta": delta, "grid_runs": len(grid), "refinement_runs": len(refined),
                     "wall_time_runs": wall_only[store, delta],
                     "refinement_core_h": sum(refined) / 3600, "mean_rule_core_h": mean_rule / 3600,
                     "costliest_rule_core_h": costliest_rule / 3600,
                     "measured_over_mean_rule": sum(refined) / mean_rule,
                     "measured_over_costliest_rule": sum(refined) / costliest_rule})
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", type=Path, default=ROOT / "studies" / "results" / "qs_cost_table.json")
    parser.add_argument("--out", type=Path, default=ROOT / "studies" / "results" / "refinement_cost_check.json")
    args = parser.parse_args(argv)
    try:
        runs = json.loads(args.table.read_text())["runs"]
    except (OSError, ValueError, KeyError) as err:
        print(f"error: {args.table}: not a cost table with runs ({err})", file=sys.stderr)
        return 2
    rows = piece_rows(runs)
    if not rows:
        print(f"error: {args.table}: no paper_diagram store with refinement points", file=sys.stderr)
        return 2
    print(f"{'store':28s} {'delta':>6s} {'runs':>5s} {'measured':>9s} {'mean rule':>10s} {'costliest':>10s}"
          f" {'meas/mean':>10s} {'meas/costl':>10s}   (core-hours: CPU time)")
    for r in rows:
        print(f"{r['store']:28s} {r['delta']:6g} {r['refinement_runs']:5d} {r['refinement_core_h']:9.3f} "
              f"{r['mean_rule_core_h']:10.3f} {r['costliest_rule_core_h']:10.3f} "
              f"{r['measured_over_mean_rule']:10.2f} {r['measured_over_costliest_rule']:10.2f}")
    bounded = {rule: sum(r[f"measured_over_{rule}_rule"] <= 1.0 for r in rows) for rule in ("costliest", "mean")}
    print(
        f"the costliest-run rule bounds the measured refinement cost in {bounded['costliest']} of {len(rows)} pieces; "
        f"the mean-run rule in {bounded['mean']}"
    )
    walls = sum(r["wall_time_runs"] for r in rows)
    if walls:
        print(f"({walls} run(s) recorded before cpu_s counted with their wall time)")
    write_text_atomic(
        args.out,
        json.dumps(
            {
                "command": " ".join(["python", "-m", "studies.refinement_cost_check", *(argv or sys.argv[1:])]),
                "cores": os.cpu_count(),
                "table": str(args.table.relative_to(ROOT)) if args.table.is_relative_to(ROOT) else str(args.table),
                "rows": rows,
                "costliest_rule_bounds_all": bounded["costliest"] == len(rows),
            },
            indent=1,
        )
        + "\n",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
