"""Engine throughput on the standard scenes: `python -m granjam.bench [--json]`.

Each scene (docs/design.md "Performance scenes") is N particles placed at random at fixed phi,
relaxed (overlaps removed with a strong background damping, then the model's damping),
and then timed over `--steps` steps at fixed box on one core, dt = t_c,min / 50.
Particle-steps per second = N * steps / wall time (median of --repeats timings).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import dataclass

import numpy as np

from .engine import Model, initial_forces, make_state, run
from .engine.state import contacts
from .params import box_length, min_contact_time, particle_counts, radii_and_species


@dataclass(frozen=True)
class Scene:
    name: str
    delta: float
    x_s: float
    phi: float


SCENES = {
    s.name: s
    for s in (
        Scene("mono", 1.0, 0.0, 0.66),
        Scene("d073-x04", 0.73, 0.4, 0.66),
        Scene("d015-x01", 0.15, 0.1, 0.75),
        Scene("d015-x04", 0.15, 0.4, 0.78),
    )
}


def make_scene(scene: Scene, n: int, seed: int = 0, relax_steps: int = 20000, skin: float | None = None) -> dict:
    """A relaxed configuration of `scene`: dict of pos, vel, radius, species, box (npz layout)."""
    n_large, n_small = particle_counts(n, scene.delta, scene.x_s)
    radius, species = radii_and_species(n_large, n_small, scene.delta)
    box = box_length(radius, scene.phi)
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, box, (n, 3))
    vel = np.zeros((n, 3))
    dt = min_contact_time(scene.delta, n_large, n_small) / 50.0
    skin = default_skin(scene.delta, scene.x_s) if skin is None else skin
    # strong damping first: a random placement at phi = 0.75 has overlaps of order r_L;
    # the timed packing is then near mechanical equilibrium, as in a quasi-static protocol
    state = make_state(pos, vel, radius, box, Model(dt=dt, gamma_b=0.5, skin=skin), species=species)
    initial_forces(state)
    run(state, relax_steps * 3 // 4)
    state = make_state(state.in_caller_order(state.pos), state.in_caller_order(state.vel), radius, box,
                       Model(dt=dt, skin=skin), species=species)
    initial_forces(state)
    run(state, relax_steps // 4)
    return {"pos": np.mod(state.in_caller_order(state.pos), box), "vel": state.in_caller_order(state.vel),
            "radius": radius, "species": species, "box": np.float64(box)}


def default_skin(delta: float, x_s: float) -> float:
    """Verlet skin used by the benchmark and the protocol (see benchmarks/results/skin.json)."""
    return 0.1 if delta >= 0.5 or x_s <= 0.0 else 0.05


def time_config(config: dict, steps: int, repeats: int, skin: float, dt: float | None = None) -> dict:
    """Time `steps` steps at fixed box; returns figures for one configuration."""
    radius = np.asarray(config["radius"], dtype=np.float64)
    species = np.asarray(config["species"], dtype=np.int8)
    box = float(config["box"])
    n = radius.shape[0]
    n_large = int(np.sum(species == 0))
    n_small = n - n_large
    delta = float(radius[species == 1].max()) if n_small else 1.0
    if dt is None:
        dt = min_contact_time(delta, n_large, n_small) / 50.0
    model = Model(dt=dt, skin=skin)
    timings = []
    rebuilds = []
    for _ in range(repeats):
        state = make_state(config["pos"], config["vel"], radius, box, model, species=species)
        initial_forces(state)
        run(state, 20)  # compile and warm caches, not timed
        before = state.rebuilds
        t0 = time.perf_counter()
        run(state, steps)
        timings.append(time.perf_counter() - t0)
        rebuilds.append(state.rebuilds - before)
    pair_i, _, _ = contacts(state)
    wall = statistics.median(timings)
    return {
        "n": n,
        "steps": steps,
        "dt": dt,
        "skin": skin,
        "particle_steps_per_s": n * steps / wall,
        "contacts_per_particle": 2.0 * len(pair_i) / n,
        "neighbors_per_particle": 2.0 * state.pairs / n,
        "rebuilds": int(statistics.median(rebuilds)),
        "wall_s": timings,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m granjam.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", action="append", choices=sorted(SCENES), help="scene to time (repeatable; default all)")
    parser.add_argument("--n", type=int, default=6000, help="particles per scene (default 6000)")
    parser.add_argument("--steps", type=int, default=2000, help="timed steps (default 2000)")
    parser.add_argument("--repeats", type=int, default=3, help="timings per scene, the median is reported (default 3)")
    parser.add_argument("--skin", type=float, default=None, help="Verlet skin (default: per scene)")
    parser.add_argument("--relax-steps", type=int, default=20000, help="relaxation steps before timing")
    parser.add_argument("--save-config", metavar="FILE.npz",
                        help="save the relaxed configuration (pos, vel, radius, species, box); with several scenes, "
                             "FILE is a folder and each scene is saved as FILE/<scene>.npz")
    parser.add_argument("--config", metavar="FILE.npz", action="append", help="time this configuration instead (repeatable)")
    parser.add_argument("--json", action="store_true", help="print a JSON list, one object per scene")
    args = parser.parse_args(argv)
    if args.n < 2:
        parser.error("--n: need at least 2 particles")
    if args.steps < 1:
        parser.error("--steps: must be >= 1")

    jobs = []
    if args.config:
        for path in args.config:
            with np.load(path) as data:
                missing = {"pos", "radius", "box"} - set(data.files)
                if missing:
                    parser.error(f"--config {path}: missing arrays {sorted(missing)}")
                config = {k: data[k] for k in data.files}
            config.setdefault("vel", np.zeros_like(config["pos"]))
            if "species" not in config:
                config["species"] = np.where(config["radius"] < config["radius"].max(), 1, 0).astype(np.int8)
            name = os.path.splitext(os.path.basename(path))[0]
            r = config["radius"]
            delta = float(r.min() / r.max())
            x_s = float(np.sum(r[config["species"] == 1] ** 3) / np.sum(r**3))
            jobs.append((name, config, default_skin(delta, x_s) if args.skin is None else args.skin))
    else:
        names = args.scene or list(SCENES)
        for name in names:
            scene = SCENES[name]
            skin = default_skin(scene.delta, scene.x_s) if args.skin is None else args.skin
            config = make_scene(scene, args.n, relax_steps=args.relax_steps, skin=skin)
            if args.save_config:
                path = args.save_config
                if len(names) > 1:
                    os.makedirs(path, exist_ok=True)
                    path = os.path.join(path, f"{name}.npz")
                np.savez(path, **config)
            jobs.append((name, config, skin))

    results = []
    for name, config, skin in jobs:
        figures = time_config(config, args.steps, args.repeats, skin)
        results.append({"scene": name, **figures})
        if not args.json:
            print(f"  timed {name}", file=sys.stderr)
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        print(f"granjam engine, one core, {args.steps} steps, median of {args.repeats}")
        print(f"{'scene':<10} {'N':>6} {'dt':>9} {'skin':>5} {'Mpart-steps/s':>14} {'contacts/p':>10} {'neigh/p':>8} {'rebuilds':>8}")
        for r in results:
            print(f"{r['scene']:<10} {r['n']:>6} {r['dt']:>9.5f} {r['skin']:>5.2f} {r['particle_steps_per_s'] / 1e6:>14.2f} "
                  f"{r['contacts_per_particle']:>10.2f} {r['neighbors_per_particle']:>8.2f} {r['rebuilds']:>8}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    sys.exit(main())
