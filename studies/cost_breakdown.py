"""Where the cost of a protocol run goes: neighbour search, forces and integration, analysis.

    python -m studies.cost_breakdown [--n 3000] [--delta 0.15] [--x-s 0.1] [--rate-unload 1e-4]

Runs one protocol under cProfile (one core). Time inside the Numba step loop
(`run_steps`) is split into list builds and the rest (forces + integration) by timing,
on the final state, one list build and one force evaluation and counting the builds the
run made. Sampling (contacts, contact statistics, Q~l, energies, kept configurations)
is read off the profile. Prints a table and writes studies/results/cost_breakdown.json.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from granjam import protocol  # noqa: E402
from granjam.engine import rebuild_now  # noqa: E402
from granjam.engine.forces import compute_forces  # noqa: E402
from granjam.params import RunParams  # noqa: E402


def cumulative(stats: pstats.Stats, name: str) -> float:
    """Cumulative seconds of every function called `name`."""
    return sum(ct for (_, _, func), (_, _, _, ct, _) in stats.stats.items() if func == name)


def calls(stats: pstats.Stats, name: str) -> int:
    return sum(nc for (_, _, func), (_, nc, _, _, _) in stats.stats.items() if func == name)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=3000)
    parser.add_argument("--delta", type=float, default=0.15)
    parser.add_argument("--x-s", type=float, default=0.1)
    parser.add_argument("--rate-unload", type=float, default=1e-4)
    parser.add_argument("--out", default=str(ROOT / "studies" / "results" / "cost_breakdown.json"))
    args = parser.parse_args(argv)
    params = RunParams(n=args.n, delta=args.delta, x_s=args.x_s, seed=0, rate_compress=1e-3,
                       rate_load=10 * args.rate_unload, rate_unload=args.rate_unload, relax_max_time=200.0)
    # compile outside the measurement
    protocol.run_protocol(RunParams(n=400, delta=0.5, x_s=0.3, phi_0=0.6, phi_max=0.66, phi_step=0.01,
                                    rate_compress=1e-2, rate_load=1e-2, relax_max_time=10.0))
    captured = {}
    original = protocol._Run.result

    def keep(self):
        captured["state"] = self.state
        return original(self)

    protocol._Run.result = keep
    profile = cProfile.Profile()
    t0 = time.perf_counter()
    profile.enable()
    result = protocol.run_protocol(params)
    profile.disable()
    wall = time.perf_counter() - t0
    protocol._Run.result = original
    stats = pstats.Stats(profile)
    state = captured["state"]

    t_steps = cumulative(stats, "run") - cumulative(stats, "rebuild_now")
    t_boundary_builds = cumulative(stats, "rebuild_now")
    # measure: contacts, contact statistics and energies at every sample and sub-sample
    t_sampling = cumulative(stats, "measure") + cumulative(stats, "q_tilde") + cumulative(stats, "keep_unloading")
    # per-operation costs on the final state
    reps = 20
    t = time.perf_counter()
    for _ in range(reps):
        rebuild_now(state)
    per_build = (time.perf_counter() - t) / reps
    t = time.perf_counter()
    for _ in range(reps * 10):
        compute_forces(state.pos, state.vel, state.radius, state.box, state.owner, state.neighbors,
                       state.pairs - state.image_pairs, state.image_pairs, 1.0, 0.038, 0.038, state.force)
    per_force = (time.perf_counter() - t) / (reps * 10)
    pairs = state.pairs  # pairs in the final Verlet list, the force pass's length
    builds_in_loop = result.stats["rebuilds"] - calls(stats, "rebuild_now")
    t_builds = min(t_steps, max(0, builds_in_loop) * per_build)
    rows = {
        "neighbour list builds in the step loop": t_builds,
        "forces and integration": t_steps - t_builds,
        "list builds at sample boundaries": t_boundary_builds,
        "analysis at samples (contacts, statistics, Q~l, energies, kept configurations)": t_sampling,
    }
    other = wall - sum(rows.values())
    rows["other (Python bookkeeping)"] = other
    print(
        f"delta = {args.delta}, x_s = {args.x_s}, N = {args.n}, rate_unload = {args.rate_unload}: wall {wall:.1f} s, "
        f"{result.stats['steps']} steps, {result.stats['rebuilds']} list builds, "
        f"one core ({os.cpu_count()} on the machine)"
    )
    print(
        f"per list build {per_build * 1e3:.2f} ms, per force evaluation {per_force * 1e3:.3f} ms, {pairs} listed pairs"
    )
    for name, value in rows.items():
        print(f"  {name:<80} {value:8.1f} s  {100 * value / wall:5.1f} %")
    out = {
        "command": "python -m studies.cost_breakdown " + " ".join(argv if argv is not None else sys.argv[1:]),
        "cores": os.cpu_count(),
        "params": params.to_dict(),
        "wall_s": wall,
        "stats": result.stats,
        "per_build_s": per_build,
        "per_force_s": per_force,
        "listed_pairs": pairs,
        "seconds": rows,
    }
    Path(args.out).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
