"""`python -m sweeps.report STORE [--out DIR]`: the command line of the report.

With several stores (`python -m sweeps.report STORE STORE ... --out DIR`) it writes the
combined jamming diagram of sweeps/report/combined.py instead (each (delta, X_S) cell from one
store); a report folder that this command wrote may stand in for its store there."""

from __future__ import annotations

import argparse
import sys

from sweeps import reductions as R
from sweeps.report.build import write_report
from sweeps.report.figures import MAX_X_S
from sweeps.report.tables import fmt_num
from sweeps.store import StoreError


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.report",
        description="Tables and figures of the paper from a granjam study store: jamming lines, X*_S, partial Q~l at "
        "phi_J, n_L/n_S, S(q), P(Q~6), bulk modulus. Works on the store of an interrupted sweep.",
    )
    parser.add_argument("store", nargs="+", help="the study store (a folder written by python -m sweeps.run); with "
                        "several, the combined jamming diagram across their delta (needs --out), where a store's "
                        "committed report folder (with its report.json) may stand in for the store")
    parser.add_argument("--out", help="output folder (default: <store name without .zarr>-report beside the store)")
    parser.add_argument("--sq-delta", type=float, action="append",
                        help="size ratio for the S(q) and P(Q~6) figures (repeatable; default: the store's nearest to 0.15 and 0.73)")
    parser.add_argument("--max-x-s", type=int, default=MAX_X_S, help=f"X_S values per S(q)/P(Q~6) figure (default {MAX_X_S})")
    args = parser.parse_args(argv)
    if args.max_x_s < 1:
        print("error: --max-x-s: must be >= 1", file=sys.stderr)
        return 2
    if len(args.store) > 1:
        return _combined(args.store, args.out)
    args.store = args.store[0]
    try:
        index = write_report(args.store, args.out, sq_deltas=args.sq_delta, max_x_s=args.max_x_s)
    except StoreError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    jam = R.open_reductions(args.store, "jamming")
    done, runs = int(jam.n_done.sum()), int(jam.n_runs.sum())
    print(f"report: {index}")
    failed, damaged = int(jam.n_failed.sum()), int(jam.n_damaged.sum()) if "n_damaged" in jam else 0
    print(f"runs: {done} done, {failed} failed, {damaged} damaged, {runs - done - failed - damaged} missing of {runs}")
    for delta in jam.delta.values:
        c = jam.sel(delta=delta)
        found = int((c.phi_j_count > 0).sum())
        print(f"delta = {delta:g}: phi_J in {found} of {int((c.n_runs > 0).sum())} (delta, x_s) cells, "
              f"X*_S = {fmt_num(float(c.x_star), 3)}")
    return 0


def _combined(stores, out) -> int:
    from sweeps.report.combined import combined_diagram, is_report_folder

    if not out:
        print("error: --out: a combined diagram of several stores needs an output folder", file=sys.stderr)
        return 2
    try:
        index = combined_diagram(stores, out)
    except StoreError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    folders = sum(is_report_folder(source) for source in stores)
    kinds = ", ".join(f"{count} {name}{'s' if count != 1 else ''}" for count, name in
                      ((len(stores) - folders, "store"), (folders, "report folder")) if count)
    print(f"combined diagram of {len(stores)} sources ({kinds}): {index}")
    return 0
