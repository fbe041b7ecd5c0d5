"""Engine throughput with and without the velocity floor on an unjammed packing (a benchmark).

    python -m studies.bench_subnormal [--n 3000] [--delta 0.15] [--x-s 0.1] [--phi 0.4]
        [--decay-steps 80000] [--steps 5000] [--out studies/results/subnormal.json]

Below jamming the background damping -gamma_b v drives the velocities of free particles
to zero exponentially (small particles at delta = 0.15: rate gamma_b / m_S = 2.7 per time
unit), through the subnormal floats, whose arithmetic takes a slow path on x86.
granjam.engine.integrate.VELOCITY_FLOOR sets |v| < 1e-150 to zero. Each variant runs in
its own process (Numba freezes the global at compile time, so the floor-free variant is
compiled into a temporary cache): random placement at phi (no initial velocities), the
model's damping for --decay-steps steps at fixed box, then --steps timed steps (one
core, dt = t_c,min / 50). The JSON gives particle-steps/s for both, the fraction of
velocity components that are subnormal when the timing starts, and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TINY = 2.2250738585072014e-308  # smallest normal float64


def child(args) -> dict:
    import numpy as np

    import granjam.engine.integrate as it

    if args.no_floor:
        it.VELOCITY_FLOOR = 0.0  # frozen into the kernels compiled below (temporary cache)
    from granjam.engine import Model, initial_forces, make_state, run
    from granjam.params import box_length, min_contact_time, particle_counts, radii_and_species

    n_large, n_small = particle_counts(args.n, args.delta, args.x_s)
    radius, species = radii_and_species(n_large, n_small, args.delta)
    box = box_length(radius, args.phi)
    rng = np.random.default_rng(0)
    dt = min_contact_time(args.delta, n_large, n_small) / 50.0
    state = make_state(rng.uniform(0.0, box, (args.n, 3)), np.zeros((args.n, 3)), radius, box, Model(dt=dt),
                       species=species)
    initial_forces(state)
    t0 = time.perf_counter()
    run(state, args.decay_steps)
    decay_s = time.perf_counter() - t0
    v = np.abs(state.vel)
    subnormal = float(np.mean((v > 0.0) & (v < TINY)))
    t0 = time.perf_counter()
    run(state, args.steps)
    wall = time.perf_counter() - t0
    return {"velocity_floor": it.VELOCITY_FLOOR, "dt": dt, "decay_s": decay_s,
            "decay_particle_steps_per_s": args.n * args.decay_steps / decay_s,
            "subnormal_fraction_at_start": subnormal, "timed_wall_s": wall,
            "particle_steps_per_s": args.n * args.steps / wall, "load_average_after": os.getloadavg()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=3000)
    p.add_argument("--delta", type=float, default=0.15)
    p.add_argument("--x-s", type=float, default=0.1)
    p.add_argument("--phi", type=float, default=0.4)
    p.add_argument("--decay-steps", type=int, default=80000)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--out", default=str(ROOT / "studies" / "results" / "subnormal.json"))
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--no-floor", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(args)))
        return 0
    base = [sys.executable, __file__, "--child", "--n", str(args.n), "--delta", str(args.delta), "--x-s", str(args.x_s),
            "--phi", str(args.phi), "--decay-steps", str(args.decay_steps), "--steps", str(args.steps)]
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    results = {}
    load_before = os.getloadavg()
    for name, extra in (("floor", []), ("no_floor", ["--no-floor"])):
        with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
            out = subprocess.run(base + extra, env=dict(env, NUMBA_CACHE_DIR=cache), capture_output=True, text=True,
                                 check=True)
        results[name] = json.loads(out.stdout.strip().splitlines()[-1])
    doc = {
        "command": "python -m studies.bench_subnormal " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "scene": {
            "n": args.n,
            "delta": args.delta,
            "x_s": args.x_s,
            "phi": args.phi,
            "decay_steps": args.decay_steps,
            "timed_steps": args.steps,
        },
        "load_average_before": load_before,
        **results,
        "slowdown_without_floor": results["floor"]["particle_steps_per_s"]
        / results["no_floor"]["particle_steps_per_s"],
    }
    print(json.dumps(doc, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
