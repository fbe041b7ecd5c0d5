"""`python -m sweeps.report STORE [--out DIR]`: the command line of the report.

With several stores (`python -m sweeps.report STORE STORE ... --out DIR`) it writes the
combined jamming diagram of sweeps/report/combined.py instead (each (delta, X_S) cell from one
store); a report folder that this command wrote may stand in for its store there."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from granjam.provenance import add_version_argument
from sweeps import reductions as R
from sweeps.report.build import write_report
from sweeps.report.figures import MAX_X_S
from sweeps.report.tables import fmt_num
from sweeps.store import StorageError, StoreError


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.report",
        description="Tables and figures of the paper from a granjam study store: jamming lines, X*_S, partial Q~l at "
        "phi_J, n_L/n_S, S(q), P(Q~6), bulk modulus. Works on the store of an interrupted sweep. Exit codes: 0 "
        "written, 2 bad input (not a store; for several stores: a cell in two, or one delta under two sets of run "
        "parameters), 5 storage error (a write refused: a read-only store, a full disk).",
    )
    parser.add_argument("store", nargs="+", help="the study store (a folder written by python -m sweeps.run); with "
                        "several, the combined jamming diagram across their delta (needs --out), where a store's "
                        "committed report folder (with its report.json) may stand in for the store")
    parser.add_argument("--out", help="output folder (default: <store name without .zarr>-report beside the store)")
    parser.add_argument("--sq-delta", type=float, action="append",
                        help="size ratio for the S(q) and P(Q~6) figures (repeatable; default: the store's nearest "
                             "to 0.15 and 0.73)")
    parser.add_argument("--max-x-s", type=int, default=MAX_X_S,
                        help=f"X_S values per S(q)/P(Q~6) figure (default {MAX_X_S})")
    add_version_argument(parser)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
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
    except StorageError as err:
        in_store = Path(args.store).resolve() in (err.path.resolve(), *err.path.resolve().parents)
        hint = ("the report stores its reductions in the store: make it writable (or report on a copy)" if in_store
                else "free space or name another --out")
        print(f"storage error: {err}; {hint}, then run it again", file=sys.stderr)
        return 5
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
    except StoreError as err:  # not a store, a cell in two stores, one delta under two sets of run parameters
        print(f"error: {err}", file=sys.stderr)
        return 2
    except StorageError as err:
        print(f"storage error: {err}; the stores were only read; free space or name another --out", file=sys.stderr)
        return 5
    folders = sum(is_report_folder(source) for source in stores)
    kinds = ", ".join(f"{count} {name}{'s' if count != 1 else ''}" for count, name in
                      ((len(stores) - folders, "store"), (folders, "report folder")) if count)
    print(f"combined diagram of {len(stores)} sources ({kinds}): {index}")
    return 0
