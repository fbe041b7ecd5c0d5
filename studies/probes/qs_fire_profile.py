"""Where a quasi-static run's FIRE steps go: steps per minimisation by phase and phi.

    python -m studies.probes.qs_fire_profile SPEC [--delta D] [--x-s X] [--seed S] [--n N] [--out FILE.json]

Runs the (first, or the --delta / --x-s / --seed) point of a sweep spec in this process
with the protocol's minimisations instrumented, and writes per minimisation (phase, phi,
FIRE steps), the totals per phase, the run's phi_J by the store's rule and the share of
the FIRE steps spent within `--window` (default 0.01) of a phi_J. FIRE step counts are deterministic (the same on any
machine and load); wall time is recorded for orientation only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

import granjam.protocol as protocol  # noqa: E402
from studies.qs_force_tol import phi_j_of  # noqa: E402
from sweeps.spec import load_spec  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("spec", type=Path)
    parser.add_argument("--delta", type=float, default=None)
    parser.add_argument("--x-s", type=float, default=None)
    parser.add_argument("--window", type=float, default=0.01, help="phi distance from a phi_J counted as near it")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--n", type=int, default=None, help="particles (default: the spec's)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    spec = load_spec(args.spec)
    point = next(p for p in spec.points()
                 if (args.x_s is None or abs(p.x_s - args.x_s) < 1e-9) and p.seed == args.seed
                 and (args.delta is None or abs(p.delta - args.delta) < 1e-9))
    params = point.params if args.n is None else point.params.replace(n=args.n)
    if not params.protocol.startswith("quasistatic"):
        print(f"protocol: {params.protocol!r} has no minimisations", file=sys.stderr)
        return 2
    minimisations = []
    original = protocol.QuasistaticRun.minimise

    def minimise(run):
        before = int(run.qs_counts[1])
        original(run)
        minimisations.append(
            (protocol.PHASES[run.phase], round(float(run.state.phi), 6), int(run.qs_counts[1]) - before)
        )

    protocol.QuasistaticRun.minimise = minimise
    t0 = time.perf_counter()
    result = protocol.run_protocol(params)
    wall = time.perf_counter() - t0
    phases = {}
    for phase, _, steps in minimisations:
        entry = phases.setdefault(phase, {"minimisations": 0, "fire_steps": 0, "max": 0})
        entry["minimisations"] += 1
        entry["fire_steps"] += steps
        entry["max"] = max(entry["max"], steps)
    phi_j = phi_j_of(result)
    found = [v for k, v in phi_j.items() if k in ("phi_j_L_fine", "phi_j_S_fine") and v is not None]
    near = sum(steps for _, phi, steps in minimisations if any(abs(phi - v) <= args.window for v in found))
    near_share = near / max(1, result.stats["fire_steps"])
    document = {
        "command": " ".join(
            ["python", "-m", "studies.probes.qs_fire_profile", *(argv if argv is not None else sys.argv[1:])]
        ),
        "cores": os.cpu_count(),
        "params": params.to_dict(),
        "wall_s": wall,
        "steps": result.stats["steps"],
        "fire_steps": result.stats["fire_steps"],
        "minimizations": result.stats["minimizations"],
        "bisection_points": result.stats["bisection_points"],
        "phases": phases,
        "phi_j": phi_j,
        "window": args.window,
        "near_phi_j_fire_steps": near,
        "near_phi_j_minimisations": sum(
            1 for _, phi, _ in minimisations if any(abs(phi - v) <= args.window for v in found)
        ),
        "per_minimisation": minimisations,
    }
    text = json.dumps(document, indent=1) + "\n"
    if args.out:
        args.out.write_text(text)
    for phase, entry in phases.items():
        share = entry["fire_steps"] / max(1, result.stats["fire_steps"])
        print(
            f"{phase}: {entry['minimisations']} minimisations, {entry['fire_steps']} FIRE steps ({share:.0%}), "
            f"largest {entry['max']}"
        )
    print(
        f"phi_J (fine): {', '.join(f'{v:.4f}' for v in found) or 'none'}; {near_share:.0%} of the FIRE steps "
        f"within {args.window:g} of a phi_J"
    )
    print(f"total: {result.stats['steps']} steps, {result.stats['fire_steps']} FIRE steps, wall {wall:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
