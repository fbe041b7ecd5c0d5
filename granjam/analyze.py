"""`python -m granjam.analyze FILE [--json]`: contacts, rattlers, n_L, n_S and Q~_l of one packing.

FILE is either a .npz with pos (N, 3), radius (N,), box (scalar cubic edge) and optional
species (N,) (0 large, 1 small), or a LAMMPS text dump whose ATOMS section has the columns
id, type, radius and x y z (or xu yu zu, or scaled xs ys zs) in a cubic periodic box; the
last frame is used. Without a species array, particles with the largest radius are large
and all others small. Lengths are taken in the file's units (granjam writes r_L = 1).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from granjam.analysis.contacts import contact_summary, find_contacts
from granjam.analysis.order import CONFIGS, ELLS, q_tilde, q_tilde_dict
from granjam.params import LARGE, SMALL, species_from_radius
from granjam.provenance import add_version_argument


@dataclass(frozen=True)
class Packing:
    """pos (N, 3), radius (N,), species (N,) int8, box (cubic edge)."""

    pos: np.ndarray
    radius: np.ndarray
    species: np.ndarray
    box: float


def load_npz(path) -> Packing:
    """Read a packing from a .npz (pos, radius, box[, species]); ValueError naming the file if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            for key in ("pos", "radius", "box"):
                if key not in data:
                    raise ValueError(f"{path}: missing array {key!r} (need pos, radius, box; species optional)")
            pos = np.asarray(data["pos"], np.float64)
            radius = np.asarray(data["radius"], np.float64)
            box = np.asarray(data["box"], np.float64).ravel()
            species = np.asarray(data["species"], np.int8) if "species" in data else None
    except (OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as err:
        raise ValueError(f"{path}: not a readable .npz file "
                         f"({type(err).__name__}: {err or 'empty or truncated'})") from None
    except ValueError as err:
        if str(err).startswith(str(path)):
            raise
        raise ValueError(f"{path}: not a readable .npz file ({err})") from None
    if box.size == 3:
        if not np.allclose(box, box[0], rtol=1e-9):
            raise ValueError(f"{path}: box must be cubic, got edges {box}")
        box = box[:1]
    if box.size != 1:
        raise ValueError(f"{path}: box must be a scalar edge length, got shape {box.shape}")
    check_arrays(path, pos, radius, species, float(box[0]))
    if species is None:
        species = species_from_radius(radius)
    return Packing(pos, radius, species, float(box[0]))


def check_arrays(path, pos, radius, species, box: float) -> None:
    """Refuse (ValueError naming the file and the array) a packing the analysis cannot take."""
    if radius.ndim != 1 or radius.size == 0:
        raise ValueError(f"{path}: radius: need a non-empty (N,) array, got shape {radius.shape} "
                         "(a packing needs N >= 1 particles)")
    n = radius.size
    if pos.shape != (n, 3):
        raise ValueError(f"{path}: pos: need shape ({n}, 3) to match radius, got {pos.shape}")
    if species is not None and species.shape != (n,):
        raise ValueError(f"{path}: species: need shape ({n},) to match radius, got {species.shape}")
    if not np.isfinite(pos).all():
        raise ValueError(f"{path}: pos: non-finite values")
    if not (np.isfinite(radius).all() and (radius > 0).all()):
        raise ValueError(f"{path}: radius: every radius must be finite and > 0")
    if not (math.isfinite(box) and box > 0):
        raise ValueError(f"{path}: box: must be a finite edge length > 0, got {box}")


def load_lammps_dump(path) -> Packing:
    """Last frame of a LAMMPS text dump (ITEM: ATOMS id type radius x y z ...)."""
    lines = Path(path).read_text().splitlines()
    starts = [k for k, line in enumerate(lines) if line.startswith("ITEM: TIMESTEP")]
    if not starts:
        raise ValueError(f"{path}: not a LAMMPS dump (no 'ITEM: TIMESTEP')")
    frame = lines[starts[-1]:]
    n = bounds = columns = rows = None
    k = 0
    while k < len(frame):
        line = frame[k]
        if line.startswith("ITEM: NUMBER OF ATOMS"):
            n = _dump_int(path, frame, k + 1, "NUMBER OF ATOMS")
            if n < 1:
                raise ValueError(f"{path}: NUMBER OF ATOMS is {n}: a packing needs N >= 1 particles")
            k += 2
        elif line.startswith("ITEM: BOX BOUNDS"):
            if "xy" in line.split():
                raise ValueError(f"{path}: triclinic boxes are not supported")
            bounds = np.array([_dump_floats(path, frame, k + 1 + a, "BOX BOUNDS", 2) for a in range(3)])
            k += 4
        elif line.startswith("ITEM: ATOMS"):
            columns = line.split()[2:]
            if n is None:
                raise ValueError(f"{path}: ATOMS section before NUMBER OF ATOMS")
            have = len(frame) - (k + 1)
            if have < n:
                raise ValueError(f"{path}: NUMBER OF ATOMS is {n} but the ATOMS section has only {have} row(s) "
                                 "(truncated dump?)")
            rows = np.array([_dump_floats(path, frame, k + 1 + a, "ATOMS", len(columns)) for a in range(n)])
            break
        else:
            k += 1
    if n is None or bounds is None or columns is None:
        raise ValueError(f"{path}: incomplete frame (need NUMBER OF ATOMS, BOX BOUNDS, ATOMS)")
    col = {name: c for c, name in enumerate(columns)}
    if "radius" not in col:
        raise ValueError(f"{path}: ATOMS section lacks a 'radius' column (columns: {' '.join(columns)})")
    edges = bounds[:, 1] - bounds[:, 0]
    if not np.allclose(edges, edges[0], rtol=1e-9):
        raise ValueError(f"{path}: box must be cubic, got edges {edges}")
    for names, scaled in ((("x", "y", "z"), False), (("xu", "yu", "zu"), False), (("xs", "ys", "zs"), True)):
        if all(c in col for c in names):
            pos = rows[:, [col[c] for c in names]]
            pos = pos * edges if scaled else pos - bounds[:, 0]
            break
    else:
        raise ValueError(f"{path}: ATOMS section lacks x y z (or xu yu zu, xs ys zs) columns")
    if "id" in col:  # LAMMPS writes atoms in any order
        order = np.argsort(rows[:, col["id"]], kind="stable")
        rows, pos = rows[order], pos[order]
    radius = rows[:, col["radius"]].astype(np.float64)
    check_arrays(path, pos, radius, None, float(edges[0]))
    return Packing(np.ascontiguousarray(pos), radius, species_from_radius(radius), float(edges[0]))


def _dump_line(path, frame, k: int, section: str) -> str:
    if k >= len(frame):
        raise ValueError(f"{path}: the dump ends inside {section} (truncated file?)")
    return frame[k]


def _dump_int(path, frame, k: int, section: str) -> int:
    line = _dump_line(path, frame, k, section)
    try:
        return int(line)
    except ValueError:
        raise ValueError(f"{path}: {section}: not an integer: {line!r}") from None


def _dump_floats(path, frame, k: int, section: str, count: int) -> list[float]:
    """Return the first `count` numbers of dump line k (at least `count` required)."""
    words = _dump_line(path, frame, k, section).split()
    if len(words) < count:
        raise ValueError(f"{path}: {section}: line {k + 1} of the last frame has {len(words)} value(s), "
                         f"need {count} (truncated dump?)")
    try:
        return [float(v) for v in words[:count]]
    except ValueError:
        raise ValueError(f"{path}: {section}: line {k + 1} of the last frame is not numeric: {frame[k]!r}") from None


def load_packing(path) -> Packing:
    """Read a packing from a .npz file or, for any other suffix, a LAMMPS text dump.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    Packing
        Its positions, radii, species and box.

    Raises
    ------
    FileNotFoundError
        When the file does not exist.
    ValueError
        Naming the file when it is unreadable, truncated or inconsistent.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.suffix == ".npz":
        return load_npz(path)
    return load_lammps_dump(path)


def analyze_packing(packing: Packing) -> dict:
    """Every single-packing observable as a JSON-friendly dict (see the CLI's --json)."""
    pair_i, pair_j, overlap = find_contacts(packing.pos, packing.radius, packing.box)
    summary = contact_summary(pair_i, pair_j, overlap, packing.species)
    table, q6 = q_tilde(packing.pos, packing.box, packing.species, pair_i, pair_j)
    degree = np.bincount(pair_i, minlength=len(q6)) + np.bincount(pair_j, minlength=len(q6))
    mean_q6 = {}
    for label, code in (("L", LARGE), ("S", SMALL)):
        sel = (packing.species == code) & (degree > 0)
        mean_q6[label] = float(q6[sel].mean()) if sel.any() else None
    n = int(len(packing.species))
    radius = packing.radius
    return {
        "n": n,
        "count_large": int(np.sum(packing.species == LARGE)),
        "count_small": int(np.sum(packing.species == SMALL)),
        "box": packing.box,
        "phi": float(np.sum(4.0 / 3.0 * math.pi * radius**3) / packing.box**3),
        "delta": float(radius.min() / radius.max()) if n else None,
        "n_contacts": int(len(pair_i)),
        "z": summary["z"],
        "n_large": summary["n_L"],
        "n_small": summary["n_S"],
        "n_large_nr": summary["n_L_nr"],
        "n_small_nr": summary["n_S_nr"],
        "rattlers": int(summary["rattlers"]),
        "contacts": {"LL": int(summary["contacts_LL"]), "SS": int(summary["contacts_SS"]),
                     "LS": int(summary["contacts_LS"])},
        "overlap_mean": summary["overlap_mean"],
        "overlap_max": summary["overlap_max"],
        "q_tilde": q_tilde_dict(table),
        "mean_q6": mean_q6,
    }


def format_table(result: dict, path: str = "") -> str:
    """Human-readable report of analyze_packing's result."""
    def fmt(x):
        return "   -   " if x is None else f"{x:.5f}"

    out = [f"packing {path}".rstrip(),
           f"  N = {result['n']} (large {result['count_large']}, small {result['count_small']}), "
           f"delta = {fmt(result['delta'])}, "
           f"box = {result['box']:.5f}, phi = {result['phi']:.5f}",
           f"  contacts = {result['n_contacts']} (LL {result['contacts']['LL']}, SS {result['contacts']['SS']}, "
           f"LS {result['contacts']['LS']}), z = {result['z']:.4f}",
           f"  overlap mean = {result['overlap_mean']:.3e}, max = {result['overlap_max']:.3e}",
           f"  n_L = {result['n_large']:.4f}, n_S = {result['n_small']:.4f}   "
           f"(rattlers removed: n_L = {result['n_large_nr']:.4f}, n_S = {result['n_small_nr']:.4f}, "
           f"rattlers = {result['rattlers']})",
           "",
           "  Q~_l (paper eq. 3, 1/N normalised)",
           "  config " + "".join(f"{'l = ' + str(ell):>10}" for ell in ELLS)]
    for config in CONFIGS:
        values = [result["q_tilde"][config][str(ell)] for ell in ELLS]
        out.append(f"  {config:<6} " + "".join(f"{'n/a':>10}" if v is None else f"{v:>10.5f}" for v in values))
    out.append("")
    out.append(f"  mean q6 of contacting particles: large {fmt(result['mean_q6']['L'])}, "
               f"small {fmt(result['mean_q6']['S'])}")
    return "\n".join(out)


def build_parser() -> argparse.ArgumentParser:
    """Build the command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(prog="python -m granjam.analyze", description=__doc__.splitlines()[0])
    parser.add_argument("file", help=".npz (pos, radius, box[, species]) or LAMMPS text dump")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    add_version_argument(parser)
    return parser


def main(argv=None) -> int:
    """Run `python -m granjam.analyze` with the arguments argv (default sys.argv); return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        packing = load_packing(args.file)
        result = analyze_packing(packing)
    except (ValueError, OSError) as err:  # unreadable, truncated or inconsistent file: bad input
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result))
    else:
        print(format_table(result, args.file))
    return 0


if __name__ == "__main__":
    sys.exit(main())
