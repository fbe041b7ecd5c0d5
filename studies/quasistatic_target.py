"""Target of issue 9 at small cost: a quasi-static run against the dynamic protocol.

    python -m studies.quasistatic_target [--n 2000] [--seeds 0 1] [--rate-unload 1e-5]
        [--protocols quasistatic,quasistatic_unload,dynamic] [--delta 1 --x-s 0] [--out FILE]

For each seed: one run per quasi-static protocol (at each --fire-force-tol) and one
dynamic run at rate_unload (rate_load = 10 x), default phi range, phi_step 1e-3; by
default delta = 1 (the target's scene). Reports particle-steps, wall seconds (one core,
shared machine) and phi_J^L, phi_J^S (grid rule and sub-grid value, reduced as the
store's jamming lines: qs_force_tol.phi_j_of). The target: the quasi-static run costs no
more particle-steps than the dynamic one, and its phi_J matches the dynamic rate -> 0
trend within 0.002. Writes studies/results/quasistatic_target.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from granjam.params import RunParams  # noqa: E402
from granjam.protocol import run_protocol  # noqa: E402
from studies.qs_force_tol import phi_j_of  # noqa: E402


def one(params: RunParams) -> dict:
    t0 = time.perf_counter()
    result = run_protocol(params)
    wall = time.perf_counter() - t0
    return {"protocol": params.protocol, "fire_force_tol": params.fire_force_tol, "seed": params.seed, "n": params.n,
            "delta": params.delta, "x_s": params.x_s, "rate_unload": params.rate_unload,
            "particle_steps": result.stats["particle_steps"], "steps": result.stats["steps"], "wall_s": wall,
            **phi_j_of(result), "stats": {k: v for k, v in result.stats.items() if isinstance(v, (int, float, str))}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--rate-unload", type=float, default=1e-5)
    parser.add_argument("--protocols", default="quasistatic,dynamic",
                        help="comma-separated: quasistatic, quasistatic_unload, dynamic")
    parser.add_argument("--delta", type=float, default=1.0)
    parser.add_argument("--x-s", type=float, default=0.0)
    parser.add_argument("--fire-force-tol", type=float, nargs="+", default=[1e-6],
                        help="quasi-static runs at each of these FIRE tolerances")
    parser.add_argument("--out", default=str(ROOT / "studies" / "results" / "quasistatic_target.json"))
    args = parser.parse_args(argv)
    rows = []
    for seed in args.seeds:
        settings = []
        for protocol in args.protocols.split(","):
            if protocol in ("quasistatic", "quasistatic_unload"):
                settings += [{"protocol": protocol, "fire_force_tol": tol} for tol in args.fire_force_tol]
            elif protocol != "dynamic":
                print(f"--protocols: unknown protocol {protocol!r}", file=sys.stderr)
                return 2
            else:
                settings.append({"rate_unload": args.rate_unload, "rate_load": 10 * args.rate_unload})
        for extra in settings:
            params = RunParams(n=args.n, delta=args.delta, x_s=args.x_s, seed=seed, **extra)
            rows.append(one(params))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "stats"}), flush=True)
    command = "python -m studies.quasistatic_target " + " ".join(argv if argv is not None else sys.argv[1:])
    load = os.getloadavg()
    Path(args.out).write_text(json.dumps({
        "command": command, "machine": f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}",
        "load_average_at_end": load, "note": "one core per run; other developers' jobs shared the 2 cores",
        "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
