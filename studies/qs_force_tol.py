"""Cost against error of the quasi-static protocol's FIRE force tolerance.

    python -m studies.qs_force_tol SPEC [--tol 1e-6 1e-5 1e-4] [--seeds 0 1 2] [--x-s X] [--out FILE.json]

Runs the spec's point (the first X_S, or --x-s) for every seed (any seed, not only the
spec's) and every `fire_force_tol`
(RunParams; FIRE converges when max |F_i| <= tol x the mean contact force) in this
process, and writes per run: FIRE steps, particle-steps, minimisations, bisection
points, wall time, and phi_J^L / phi_J^S reduced exactly as the store's jamming lines
(sweeps.reductions.jamming_lines, fine samples included). The error of a tolerance is
its phi_J minus the phi_J of the tightest tolerance on the same seed. Step counts are
deterministic; wall time depends on the machine's load and is recorded for orientation.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from granjam.protocol import run_protocol  # noqa: E402
from sweeps.reductions import jamming_lines  # noqa: E402
from sweeps.spec import load_spec  # noqa: E402


def phi_j_of(result) -> dict:
    """phi_J of one RunResult, by the store's rule (a one-cell Dataset through jamming_lines)."""
    p = result.params
    ds = result.series.expand_dims(delta=[p.delta], x_s=[p.x_s], seed=[p.seed])
    jam = jamming_lines(ds, n=p.n, fine={(p.delta, p.x_s, p.seed): result.fine})
    out = {}
    for name in ("phi_j_L", "phi_j_S", "phi_j_L_fine", "phi_j_S_fine"):
        value = float(jam[name].values.ravel()[0]) if name in jam else float("nan")
        out[name] = None if not np.isfinite(value) else value
    out["two_transitions"] = bool(jam["two_transitions"].values.ravel()[0])
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("spec", type=Path)
    parser.add_argument("--tol", type=float, nargs="+", default=[1e-6, 1e-5, 1e-4])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--x-s", type=float, default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    spec = load_spec(args.spec)
    points = [p for p in spec.points() if args.x_s is None or abs(p.x_s - args.x_s) < 1e-9]
    if not points:
        print(f"--x-s: no point of {args.spec} has X_S = {args.x_s}", file=sys.stderr)
        return 2
    x_s = points[0].x_s
    first = points[0].params
    if any(seed < 0 for seed in args.seeds):
        print(f"--seeds: must be >= 0, got {args.seeds}", file=sys.stderr)
        return 2
    if not first.protocol.startswith("quasistatic"):
        print(f"protocol: {first.protocol!r} has no minimisations", file=sys.stderr)
        return 2
    runs = []
    for tol in sorted(args.tol):
        for seed in args.seeds:
            params = first.replace(seed=seed, fire_force_tol=tol)
            t0 = time.perf_counter()
            result = run_protocol(params)
            wall = time.perf_counter() - t0
            row = {"fire_force_tol": tol, "seed": seed, "wall_s": wall,
                   **{k: result.stats[k] for k in ("steps", "particle_steps", "fire_steps", "minimizations",
                                                   "bisection_points")},
                   **phi_j_of(result)}
            runs.append(row)
            _write(args, argv, x_s, runs, [])  # after every run: an interrupted study keeps what it measured
            print(f"tol {tol:.0e} seed {seed}: {row['particle_steps']:.3e} particle-steps, phi_J^L "
                  f"{row['phi_j_L_fine']}, phi_J^S {row['phi_j_S_fine']}, {wall:.0f} s", flush=True)
    tightest = min(args.tol)
    ref = {r["seed"]: r for r in runs if r["fire_force_tol"] == tightest}
    summary = []
    for tol in sorted(set(args.tol)):
        rows = [r for r in runs if r["fire_force_tol"] == tol]
        entry = {"fire_force_tol": tol, "particle_steps_mean": float(np.mean([r["particle_steps"] for r in rows]))}
        for name in ("phi_j_L_fine", "phi_j_S_fine"):
            errors = [r[name] - ref[r["seed"]][name] for r in rows
                      if r[name] is not None and ref[r["seed"]][name] is not None]
            entry[f"max_abs_error_{name}"] = float(np.max(np.abs(errors))) if errors else None
        summary.append(entry)
        print(f"tol {tol:.0e}: mean {entry['particle_steps_mean']:.3e} particle-steps, max |error| phi_J^L "
              f"{entry['max_abs_error_phi_j_L_fine']}, phi_J^S {entry['max_abs_error_phi_j_S_fine']}")
    _write(args, argv, x_s, runs, summary)
    return 0


def _write(args, argv, x_s, runs, summary) -> None:
    if not args.out:
        return
    document = {
        "command": " ".join(["python", "-m", "studies.qs_force_tol", *(argv if argv is not None else sys.argv[1:])]),
        "cores": os.cpu_count(),
        "spec": str(args.spec),
        "x_s": x_s,
        "runs": runs,
        "summary": summary,
    }
    args.out.write_text(json.dumps(document, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
