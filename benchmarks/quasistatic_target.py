"""Target of issue 9 at small cost: a quasi-static run against the dynamic protocol.

    python benchmarks/quasistatic_target.py [--n 2000] [--seeds 0 1] [--rate-unload 1e-5] [--out FILE]

For each seed: one quasi-static run (protocol = "quasistatic") and one dynamic run at
rate_unload (rate_load = 10 x), delta = 1, default phi range (0.60, 0.70), phi_step 1e-3.
Reports particle-steps, wall seconds (one core, shared machine) and phi_J^L (grid rule of
granjam.analysis.jamming and the sub-grid value from the fine series). The target: the
quasi-static run costs no more particle-steps than the dynamic one, and its phi_J
matches the dynamic rate -> 0 trend within 0.002. Writes benchmarks/results/quasistatic_target.json.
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
sys.path.insert(0, str(ROOT))

from granjam.analysis.jamming import find_phi_j, sharpest_step  # noqa: E402
from granjam.params import RunParams  # noqa: E402
from granjam.protocol import run_protocol  # noqa: E402


def one(params: RunParams) -> dict:
    t0 = time.perf_counter()
    result = run_protocol(params)
    wall = time.perf_counter() - t0
    unload = result.series.sel(branch="unload")
    jd = find_phi_j(unload.phi.values, unload.n_L.values, unload.n_S.values, n=params.n)
    fine = result.fine
    sub, resolution = (sharpest_step(fine.phi.values, fine.n_L.values, jd.phi_j_L, 2 * params.phi_step)
                       if jd.found_L else (float("nan"), float("nan")))
    return {"protocol": params.protocol, "fire_force_tol": params.fire_force_tol, "seed": params.seed, "n": params.n, "rate_unload": params.rate_unload,
            "particle_steps": result.stats["particle_steps"], "steps": result.stats["steps"], "wall_s": wall,
            "phi_j_L": jd.phi_j_L, "phi_j_L_fine": sub, "fine_resolution": resolution,
            "stats": {k: v for k, v in result.stats.items() if isinstance(v, (int, float, str))}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=2000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--rate-unload", type=float, default=1e-5)
    parser.add_argument("--protocols", default="quasistatic,dynamic")
    parser.add_argument("--fire-force-tol", type=float, nargs="+", default=[1e-6],
                        help="quasi-static runs at each of these FIRE tolerances")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "quasistatic_target.json"))
    args = parser.parse_args(argv)
    rows = []
    for seed in args.seeds:
        settings = []
        for protocol in args.protocols.split(","):
            if protocol == "quasistatic":
                settings += [{"protocol": "quasistatic", "fire_force_tol": tol} for tol in args.fire_force_tol]
            else:
                settings.append({"rate_unload": args.rate_unload, "rate_load": 10 * args.rate_unload})
        for extra in settings:
            params = RunParams(n=args.n, delta=1.0, x_s=0.0, seed=seed, **extra)
            rows.append(one(params))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "stats"}), flush=True)
    command = "python benchmarks/quasistatic_target.py " + " ".join(argv if argv is not None else sys.argv[1:])
    load = os.getloadavg()
    Path(args.out).write_text(json.dumps({
        "command": command, "machine": f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}",
        "load_average_at_end": load, "note": "one core per run; other developers' jobs shared the 2 cores",
        "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
