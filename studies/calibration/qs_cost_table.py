"""Calibration of the quasi-static cost model (granjam.cost.QS_FIRE_STEPS) from finished runs.

    python -m studies.calibration.qs_cost_table --base STORES [--out studies/results/qs_cost_table.json]
    python -m studies.calibration.qs_cost_table --from-json studies/results/qs_cost_table.json   # no store read

(from the repository root; STORES is the folder holding results/second_line/)

Reads every done run of the quasi-static protocols ("quasistatic", "quasistatic_unload")
in the second-line study's stores (and any store named with --store), and per run: the
minimisations, the FIRE steps, the bisection points, the worker's wall time and CPU time
(cpu_s, where the run recorded it) (runs at a
phi_max other than the default bounds' are left out: the model is for the default range; so
are runs at a fire_force_tol other than 1e-6, the table's own, which
granjam.cost.fire_step_ratio scales to other tolerances). Runs
finished before the records carried the FIRE counts (`minimizations`, `fire_steps`) are
counted from their steps: total steps less the compression's (granjam.cost.compress_steps,
exact), over granjam.cost.minimisations (their bisection points are unknown and left
out, a few per cent of the minimisations). Per (protocol, delta, x_s, n) the mean FIRE
steps per minimisation, bisection points per run and wall seconds per particle-step are
the table, and from every pair of rows at one (protocol, delta, x_s) and two N the
exponent of FIRE steps per minimisation against N, whose mean is the table's n_exponent
(`derive_table`); both go to the package data file granjam/data/qs_cost_table.json
(--data-out), which granjam.cost.QS_FIRE_STEPS and QS_N_EXPONENT read. The
model takes the counts and prices the steps at their CPU cost (granjam.cost.QS_CALIBRATION,
studies/calibration/cpu_cost_calibration.py); the wall seconds per particle-step stay in the table
for the record. Each run's estimate (CPU time) against its measured CPU time (its wall time
for runs recorded before cpu_s) is in the file too, `estimate_over_measured` (the estimate
of a calibration run is not a test of the model; the spread over seeds is).

The record's `runs` (--out) are also the calibration's ledger (docs/design.md "Study ledgers"):
stores are not committed and a later machine may lack them, so the table is built from
the runs already in --out together with those of the stores read now (a run in both must
agree on its FIRE steps, minimisations, bisection points and particle-steps, else exit 3
and nothing is written; the store's record, wall time included, replaces the committed
one). --replace-conflicts, after a deliberate change of what a run counts, takes the
store's record for such runs and names them in the file's `replaced_conflicts`. --fresh
builds from the stores alone. --from-json FILE writes the package data file from the
runs of the record FILE, reading no store. Runs written before the file kept each run's
parameters are costed again from RunParams at their (protocol, N, delta, X_S, seed) and
every other parameter at its default, as every calibration spec ran them (checked: the
rebuilt parameters must give the row's run id).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
from pathlib import Path
from unittest import mock

from granjam import calibration, cost
from granjam.cost import QS_REFERENCE_FORCE_TOL, compress_steps, estimate_run, minimisations
from granjam.params import RunParams, default_phi_bounds
from studies.ledger import LedgerConflict, join, read_ledger, write_ledger
from sweeps import store
from sweeps.spec import run_id

ROOT = Path(__file__).resolve().parents[2]
#: the package data file the table goes to (granjam.cost.QS_FIRE_STEPS and QS_N_EXPONENT read it)
DATA_OUT = ROOT / "granjam" / "data" / "qs_cost_table.json"
DESCRIPTION = ("Quasi-static runs measured, one row per (protocol, delta, x_s, n): the mean FIRE steps per "
               "minimisation, mean bisection points per run, worker wall seconds per particle-step (analysis "
               "included, both cores of the 2-core machine busy; kept for the record) and the runs averaged; "
               "n_exponent: the mean over n_exponent_pairs of the exponent of FIRE steps per minimisation "
               "against N (granjam.cost.QS_FIRE_STEPS, QS_N_EXPONENT)")

STUDY = "results/second_line"

#: a run's deterministic counts: a store and the committed file must agree on them
RUN_COUNTS = ("minimisations", "fire_steps", "bisection_points", "particle_steps")


def run_rows(path: Path) -> list[dict]:
    rows = []
    for rid, record in sorted(store.run_records(path).items()):
        params = record.get("params", {})
        if record.get("status") != "done" or params.get("protocol") not in ("quasistatic", "quasistatic_unload"):
            continue
        p = RunParams.from_dict(params)
        if abs(p.phi_max - default_phi_bounds(p.delta, p.x_s)[1]) > 1e-9:
            continue  # the model is for the default range; a lower phi_max skips the dearest minimisations
        if p.fire_force_tol != QS_REFERENCE_FORCE_TOL:
            continue  # the table is at one tolerance; granjam.cost.fire_step_ratio scales it to others
        if record.get("minimizations") is not None:
            count, fire, bisection, counted = (record["minimizations"], record["fire_steps"],
                                               record["bisection_points"], "record")
        elif p.protocol == "quasistatic":
            count = minimisations(p)
            fire = record["steps"] - compress_steps(p)
            bisection, counted = None, "steps less compression"
        else:
            continue  # every quasistatic_unload record carries its counts
        rows.append({"store": path.name, "run_id": rid, "protocol": p.protocol, "delta": p.delta, "x_s": p.x_s,
                     "n": p.n, "seed": p.seed, "phi_0": p.phi_0, "phi_max": p.phi_max, "minimisations": count,
                     "fire_steps": fire, "fire_steps_per_minimisation": fire / count, "bisection_points": bisection,
                     "counted_from": counted, "wall_s": record["wall_s"], "cpu_s": record.get("cpu_s"),
                     "particle_steps": record["particle_steps"],
                     "seconds_per_particle_step": record["wall_s"] / record["particle_steps"], "params": params})
    return rows


def _with_params(row: dict) -> dict:
    """A committed run row with its RunParams dict: its own, or (rows written before the
    file kept them) rebuilt from its protocol, N, delta, X_S and seed with every other
    parameter at its default and fire_force_tol at the table's 1e-6 (every such run's), which
    must give back the row's run id."""
    row = dict(row)
    if "params" not in row:
        p = RunParams(protocol=row["protocol"], n=row["n"], delta=row["delta"], x_s=row["x_s"], seed=row["seed"],
                      fire_force_tol=QS_REFERENCE_FORCE_TOL)
        if run_id(p) != row["run_id"]:
            raise ValueError(f"run {row['run_id']}: its parameters cannot be rebuilt (the defaults give run "
                             f"{run_id(p)})")
        row["params"] = p.to_dict()
    return row


def derive_table(runs: list[dict]) -> dict:
    """The quasi-static cost table from the calibration's runs (module docstring).

    Parameters
    ----------
    runs : list of dict
        Run rows (as `run_rows` makes them): protocol, delta, x_s, n, fire_steps_per_minimisation,
        bisection_points (None where unknown), seconds_per_particle_step (wall s).

    Returns
    -------
    dict
        "columns" (calibration.QS_COLUMNS), "table" (one row per (protocol, delta, x_s, n), sorted),
        "n_exponent" (mean exponent of FIRE steps per minimisation against N, 0.01; 0.0 without a pair)
        and "n_exponent_pairs" (each pair of rows at one point and two N, with its exponent).
    """
    groups: dict[tuple, list[dict]] = {}
    for row in runs:
        groups.setdefault((row["protocol"], row["delta"], row["x_s"], row["n"]), []).append(row)
    table = []
    for (protocol, delta, x_s, n), rows in sorted(groups.items()):
        bisections = [r["bisection_points"] for r in rows if r["bisection_points"] is not None]
        table.append([protocol, delta, x_s, n, round(statistics.mean(r["fire_steps_per_minimisation"] for r in rows)),
                      round(statistics.mean(bisections)) if bisections else 0,
                      float(f"{statistics.mean(r['seconds_per_particle_step'] for r in rows):.3g}"), len(rows)])
    # FIRE steps per minimisation against N: every pair of rows at one (protocol, delta, x_s)
    by_point: dict[tuple, list] = {}
    for row in table:
        by_point.setdefault(tuple(row[:3]), []).append(row)
    pairs = [{"protocol": a[0], "delta": a[1], "x_s": a[2], "n": [a[3], b[3]], "runs": [a[7], b[7]],
              "exponent": round(math.log(b[4] / a[4]) / math.log(b[3] / a[3]), 3)}
             for rows in by_point.values() for i, a in enumerate(rows) for b in rows[i + 1:]]
    n_exponent = round(statistics.mean(p["exponent"] for p in pairs), 2) if pairs else 0.0
    return {"columns": list(calibration.QS_COLUMNS), "table": table, "n_exponent": n_exponent,
            "n_exponent_pairs": pairs}


def write_package_data(derived: dict, record_file: str, commands: list[str], command: str,
                       out: Path = DATA_OUT) -> dict:
    """Write the package data file of `derived` (`derive_table` of the runs in record_file)."""
    return calibration.write(out, "qs_cost_table", derived, command=command, description=DESCRIPTION,
                             record={"file": record_file, "commands": commands})


def _shown(path) -> str:
    """path relative to the repository root where it lies inside it (what the data file records)."""
    path = Path(path).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", type=Path, default=Path("."), help="folder holding results/second_line/")
    parser.add_argument("--store", type=Path, action="append", default=[], help="another store to read (repeatable)")
    parser.add_argument("--out", type=Path, default=ROOT / "studies" / "results" / "qs_cost_table.json",
                        help="the record: the runs (the calibration's ledger)")
    parser.add_argument("--data-out", type=Path, default=DATA_OUT, help="the package data file (default %(default)s)")
    parser.add_argument("--from-json", type=Path, default=None, metavar="FILE",
                        help="only write --data-out from the runs of the record FILE (no store read)")
    parser.add_argument("--fresh", action="store_true",
                        help="ignore the runs already in --out (build from the stores alone)")
    parser.add_argument("--replace-conflicts", action="store_true",
                        help="a run whose store and --out differ takes the store's counts (after a deliberate "
                             "change), named on stderr")
    args = parser.parse_args(argv)
    command = " ".join(["python -m studies.calibration.qs_cost_table", *(argv if argv is not None else sys.argv[1:])])
    if args.from_json is not None:
        try:
            record = read_ledger(args.from_json)
        except (ValueError, KeyError, TypeError, LedgerConflict) as err:
            print(f"error: {args.from_json} is not a readable calibration file ({err}); nothing written",
                  file=sys.stderr)
            return 3
        write_package_data(derive_table(record["runs"]), _shown(args.from_json),
                           record.get("earlier_commands", []) + [record["command"]], command, args.data_out)
        print(f"wrote {args.data_out}")
        return 0
    stores = sorted((args.base / STUDY).glob("*.zarr")) + list(args.store)
    measured = [row for path in stores for row in run_rows(path)]
    committed, commands = [], []
    if args.out.exists() and not args.fresh:
        try:
            previous = read_ledger(args.out)
            committed = [_with_params(row) for row in previous["runs"]]
        except (ValueError, KeyError, TypeError, LedgerConflict) as err:
            print(f"error: {args.out} is not a readable calibration file ({err}); nothing written "
                  "(--fresh builds from the stores alone)", file=sys.stderr)
            return 3
        commands = previous.get("earlier_commands", []) + [previous["command"]]
    try:
        joined, replaced = join(committed, measured, lambda r: r["run_id"], RUN_COUNTS, args.replace_conflicts)
        runs = sorted(joined.values(),
                      key=lambda r: (r["protocol"], r["delta"], r["x_s"], r["n"], r["seed"], r["run_id"]))
    except LedgerConflict as err:
        print(f"error: {err}; nothing written", file=sys.stderr)
        return 3
    if not runs:
        print(f"no done quasi-static runs under {args.base / STUDY}", file=sys.stderr)
        return 2
    print(f"{len(measured)} run(s) read from {len(stores)} store(s), {len(committed)} in {args.out.name}: "
          f"{len(runs)} in all")
    derived = derive_table(runs)
    table, n_exponent, pairs = derived["table"], derived["n_exponent"], derived["n_exponent_pairs"]
    document = {"command": command, "earlier_commands": commands, "cores": os.cpu_count(), "runs": runs}
    if replaced:
        document["replaced_conflicts"] = replaced
    # each run's estimate from the table just made, not from the package data file granjam.cost
    # read (which may predate it, e.g. lack the row of the run's own X_S)
    with mock.patch.object(cost, "QS_FIRE_STEPS", tuple(tuple(r) for r in table)), \
            mock.patch.object(cost, "QS_N_EXPONENT", n_exponent):
        for row in runs:
            params = RunParams.from_dict(row["params"])
            try:
                row["estimated_core_s"] = estimate_run(params).core_s
                row["estimate_over_wall"] = row["estimated_core_s"] / row["wall_s"]
                # the estimate is CPU time: against the run's CPU time where it was recorded
                measured = row.get("cpu_s") or row["wall_s"]
                row["estimate_over_measured"] = row["estimated_core_s"] / measured
            except ValueError as err:  # no table yet (first calibration) or another protocol's model
                row["estimated_core_s"], row["estimate_note"] = None, str(err)
    write_ledger(args.out, document)
    write_package_data(derived, _shown(args.out), commands + [command], command, args.data_out)
    for row in table:
        print(f"    ({row[0]!r}, {row[1]}, {row[2]}, {row[3]}, {row[4]}, {row[5]}, {row[6]}, {row[7]}),")
    print(f"QS_N_EXPONENT = {n_exponent}  (mean of {len(pairs)} pair(s) of rows at two N: "
          f"{', '.join(str(p['exponent']) for p in pairs) or 'none'})")
    ratios = [r["estimate_over_measured"] for r in runs if r.get("estimate_over_measured")]
    if ratios:
        walls = sum(1 for r in runs if r.get("estimate_over_measured") and not r.get("cpu_s"))
        print(f"estimate (CPU time) / measured over {len(ratios)} runs: {min(ratios):.2f} ... {max(ratios):.2f} "
              f"(measured as wall time for {walls} run(s) recorded before cpu_s)")
    for note in replaced:
        print(note, file=sys.stderr)
    print(f"wrote {args.out} and {args.data_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
