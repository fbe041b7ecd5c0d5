"""`python -m sweeps.export STORE --delta D --x-s X --seed S [--label L | --phi P] --format F --out FILE`.

Writes one kept configuration of a done run as extended XYZ (ASE, OVITO) or a LAMMPS text
dump (granjam.io). Without --label or --phi the packing at phi_max is written. Every
kept configuration lies on the unloading branch, so a phi names one packing (several
labels may share it: jump_L and coarse at the same phi are the same packing). A
selection that does not exist is refused (exit 2) with what the store has: its grid, or
the labels and phi values kept for that run. So is an --out in a folder that does not exist
(it is never created) or that names a folder; a write the filesystem refuses (disk full,
read-only, permission denied) is exit 5, and never leaves a half-written file.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from granjam.io import FORMATS, write_configuration
from granjam.provenance import add_version_argument
from sweeps import store as _store

#: --phi matches a kept configuration within this distance (grid values are rounded to 1e-12)
PHI_TOLERANCE = 1e-6


class SelectionError(ValueError):
    """A run or configuration that the store does not hold; the message says what it holds."""


def _grid_text(info: dict) -> str:
    runs = info.get("runs", {}).values()
    deltas = sorted({float(d) for d, _, _ in runs})
    xs = sorted({float(x) for _, x, _ in runs})
    seeds = sorted({int(s) for _, _, s in runs})
    return (f"delta in {{{', '.join(f'{d:g}' for d in deltas)}}}, x_s in {{{', '.join(f'{x:g}' for x in xs)}}}, "
            f"seed in {{{', '.join(str(s) for s in seeds)}}}")


def check_out_path(out) -> Path:
    """The file to write, refused (ValueError naming it) when its folder does not exist or is
    not a folder, or when it is a folder itself: a mistyped --out is not made into folders."""
    out = Path(out)
    folder = out.parent
    if not folder.is_dir():
        what = "is not a folder" if folder.exists() else "does not exist"
        raise ValueError(f"--out: the folder {folder} {what}; create it first or name another --out")
    if out.is_dir():
        raise ValueError(f"--out: {out} is a folder; name the file to write")
    return out


def kept_text(configs) -> str:
    """'label @ phi' of every kept configuration, for error messages."""
    return ", ".join(f"{c.label} @ {c.phi:.4f}" for c in configs) or "none"


def select_configuration(configs, label: str | None = None, phi: float | None = None):
    """The kept configuration with that label (default "phi_max") or at that phi; SelectionError names the kept ones."""
    if label is not None and phi is not None:
        raise SelectionError("give --label or --phi, not both")
    if phi is not None:
        match = [c for c in configs if abs(c.phi - phi) <= PHI_TOLERANCE]
        if not match:
            raise SelectionError(f"no configuration kept at phi = {phi:g}; kept: {kept_text(configs)}")
        return match[0]
    label = label or "phi_max"
    match = [c for c in configs if c.label == label]
    if not match:
        labels = sorted({c.label for c in configs})
        raise SelectionError(f"no configuration labelled {label!r}; labels kept: {', '.join(labels) or 'none'} "
                             f"({kept_text(configs)})")
    if len(match) > 1:
        raise SelectionError(f"label {label!r} is kept at {len(match)} phi values "
                             f"({', '.join(f'{c.phi:.4f}' for c in match)}); choose one with --phi")
    return match[0]


def export_configuration(store_path, delta: float, x_s: float, seed: int, out, fmt: str = "extxyz",
                         label: str | None = None, phi: float | None = None) -> Path:
    """Write one kept configuration of run (delta, x_s, seed) to `out` as fmt; returns the path.

    Raises StoreError (not a store), SelectionError (no such run, run not done, no such
    configuration: the message lists what exists), ValueError (bad format; `out` in a
    folder that does not exist, check_out_path), OSError (the write failed).
    """
    if fmt not in FORMATS:
        raise ValueError(f"--format: must be one of {', '.join(FORMATS)}, got {fmt!r}")
    out = check_out_path(out)
    path = Path(store_path)
    study = _store.StudyStore(path)  # zarr.json and the run's status.json read once for the whole export
    info = study.info
    if info is None:
        raise _store.StoreError(f"{path} is not a granjam sweep store (no {path / 'zarr.json'})")
    try:
        run_id = study.find_run_id(delta, x_s, seed)
    except KeyError:
        raise SelectionError(f"the store has no run at delta={delta:g}, x_s={x_s:g}, seed={seed}; "
                             f"its grid: {_grid_text(info)}") from None
    record = study.read_status(run_id)
    status = record.get("status", "unknown") if record else "missing"
    if status != "done":
        raise SelectionError(f"run {run_id} (delta={delta:g}, x_s={x_s:g}, seed={seed}) is {status}, not done: "
                             "it has no kept configurations")
    configs = study.load_configurations(delta, x_s, seed)
    config = select_configuration(configs, label, phi)
    meta = {"delta": float(delta), "x_s": float(x_s), "seed": int(seed), "run_id": run_id,
            "code_version": record.get("code_version") or "unknown"}
    return write_configuration(out, config, fmt, info=meta)


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.export",
        description="Write one kept configuration of a done run as extended XYZ (ASE, OVITO) or a LAMMPS text dump. "
        "Exit codes: 0 written, 2 bad input, 5 storage error (the write was refused: disk full, read-only, permission "
        "denied).",
    )
    parser.add_argument("store", help="the study store")
    parser.add_argument("--delta", type=float, required=True, help="size ratio of the run")
    parser.add_argument("--x-s", type=float, required=True, help="small-particle concentration of the run")
    parser.add_argument("--seed", type=int, required=True, help="seed of the run")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--label", help="phi_max (default), jump_L, below_jump_L, jump_S, below_jump_S or coarse")
    which.add_argument("--phi", type=float, help="the packing fraction of a kept configuration")
    parser.add_argument("--format", choices=FORMATS, default="extxyz", help="extxyz (default) or lammps-dump")
    parser.add_argument("--out", required=True, help="the file to write (its folder must exist)")
    add_version_argument(parser)
    return parser


def main(argv=None) -> int:
    """The CLI; exit codes: 0 written, 2 bad input (no such run or configuration, a missing
    --out folder), 5 storage error (the write was refused)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.phi is not None and not math.isfinite(args.phi):
        print("error: --phi: must be a finite number", file=sys.stderr)
        return 2
    try:
        out = export_configuration(args.store, args.delta, args.x_s, args.seed, args.out, args.format, args.label,
                                   args.phi)
    except (_store.StoreError, SelectionError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if _store.is_storage_error(err):  # disk full, read-only, permission denied: exit 5
            refused = _store.StorageError(OSError(err.errno, err.strerror), args.out)  # --out, not its temporary file
            print(f"storage error: {refused}; nothing was written", file=sys.stderr)
            return 5
        print(f"error: --out: cannot write {args.out}: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({args.format}, delta = {args.delta:g}, x_s = {args.x_s:g}, seed {args.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
