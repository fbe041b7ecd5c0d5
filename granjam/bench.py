"""Engine throughput on the standard scenes: `python -m granjam.bench [--json]`.

Each scene (docs/design.md "Performance scenes") is N particles placed at random at fixed
phi, relaxed (overlaps removed with a strong background damping, then the model's
damping), and then timed over `--steps` steps at fixed box on one core with exactly the
engine model a protocol run of that (delta, x_s) uses: `granjam.protocol.engine_model`
of the default `RunParams` (dt = t_c,min / 50, the skin `default_skin(delta, x_s)` from
the measured table granjam/data/skin.json), unless --skin is given.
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
from .params import RunParams, box_length, default_skin, min_contact_time, particle_counts, radii_and_species
from .provenance import add_version_argument


@dataclass(frozen=True)
class Scene:
    """A benchmark packing: size ratio delta, small volume fraction x_s, packing fraction phi."""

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


def protocol_model(delta: float, x_s: float, n_large: int, n_small: int, skin: float | None = None) -> Model:
    """Return the engine model of a default protocol run of this packing (granjam.protocol.engine_model).

    RunParams' default kappa, damping and dt_fraction, dt from the pair types present, and
    the skin `default_skin(delta, x_s)` unless `skin` is given.
    """
    defaults = {f: RunParams.__dataclass_fields__[f].default for f in ("kappa", "gamma_n", "gamma_b", "dt_fraction")}
    dt = defaults["dt_fraction"] * min_contact_time(delta, n_large, n_small, defaults["kappa"], defaults["gamma_n"])
    return Model(dt=dt, kappa=defaults["kappa"], gamma_n=defaults["gamma_n"], gamma_b=defaults["gamma_b"],
                 skin=default_skin(delta, x_s) if skin is None else skin)


def make_scene(scene: Scene, n: int, seed: int = 0, relax_steps: int = 20000, skin: float | None = None) -> dict:
    """Relax a configuration of `scene`: dict of pos, vel, radius, species, box (npz layout)."""
    n_large, n_small = particle_counts(n, scene.delta, scene.x_s)
    radius, species = radii_and_species(n_large, n_small, scene.delta)
    box = box_length(radius, scene.phi)
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, box, (n, 3))
    vel = np.zeros((n, 3))
    model = protocol_model(scene.delta, scene.x_s, n_large, n_small, skin)
    # strong damping first: a random placement at phi = 0.75 has overlaps of order r_L;
    # the timed packing is then near mechanical equilibrium, as in a quasi-static protocol
    state = make_state(pos, vel, radius, box, Model(dt=model.dt, gamma_b=0.5, skin=model.skin), species=species)
    initial_forces(state)
    run(state, relax_steps * 3 // 4)
    state = make_state(state.in_caller_order(state.pos), state.in_caller_order(state.vel), radius, box,
                       model, species=species)
    initial_forces(state)
    run(state, relax_steps // 4)
    return {"pos": np.mod(state.in_caller_order(state.pos), box), "vel": state.in_caller_order(state.vel),
            "radius": radius, "species": species, "box": np.float64(box)}


def config_scene(config: dict) -> tuple[float, float, int, int]:
    """(delta, x_s, n_large, n_small) of a configuration (species 0 large, 1 small)."""
    radius = np.asarray(config["radius"], dtype=np.float64)
    species = np.asarray(config["species"], dtype=np.int8)
    n_small = int(np.sum(species == 1))
    n_large = radius.shape[0] - n_small
    r_large = float(radius[species == 0].max()) if n_large else float(radius.max())
    delta = float(radius[species == 1].max()) / r_large if n_small and n_large else 1.0
    x_s = float(np.sum(radius[species == 1] ** 3) / np.sum(radius**3))
    return delta, x_s, n_large, n_small


def time_config(config: dict, steps: int, repeats: int, model: Model | None = None) -> dict:
    """Time `steps` steps at fixed box with `model` (default: the protocol's, `protocol_model`)."""
    radius = np.asarray(config["radius"], dtype=np.float64)
    species = np.asarray(config["species"], dtype=np.int8)
    box = float(config["box"])
    n = radius.shape[0]
    delta, x_s, n_large, n_small = config_scene(config)
    if model is None:
        model = protocol_model(delta, x_s, n_large, n_small)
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
        "delta": delta,
        "x_s": x_s,
        "steps": steps,
        "dt": model.dt,
        "skin": model.skin,
        "particle_steps_per_s": n * steps / wall,
        "contacts_per_particle": 2.0 * len(pair_i) / n,
        "neighbors_per_particle": 2.0 * state.pairs / n,
        "rebuilds": int(statistics.median(rebuilds)),
        "wall_s": timings,
        "load_average_1min": os.getloadavg()[0],
    }


def build_parser() -> argparse.ArgumentParser:
    """Build the command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(prog="python -m granjam.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", action="append", choices=sorted(SCENES),
                        help="scene to time (repeatable; default all)")
    parser.add_argument("--n", type=int, default=6000, help="particles per scene (default 6000)")
    parser.add_argument("--steps", type=int, default=2000, help="timed steps (default 2000)")
    parser.add_argument("--repeats", type=int, default=3, help="timings per scene, the median is reported (default 3)")
    parser.add_argument("--skin", type=float, default=None,
                        help="Verlet skin (default: the protocol's, granjam.params.default_skin of the scene)")
    parser.add_argument("--relax-steps", type=int, default=20000, help="relaxation steps before timing")
    parser.add_argument("--save-config", metavar="FILE.npz",
                        help="save the relaxed configuration (pos, vel, radius, species, box); with several scenes, "
                             "FILE is a folder and each scene is saved as FILE/<scene>.npz")
    parser.add_argument("--config", metavar="FILE.npz", action="append",
                        help="time this configuration instead (repeatable)")
    parser.add_argument("--json", action="store_true", help="print a JSON list, one object per scene")
    add_version_argument(parser)
    return parser


def main(argv=None) -> int:
    """Run `python -m granjam.bench` with the arguments argv (default sys.argv); return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.n < 2:
        parser.error("--n: need at least 2 particles")
    if args.steps < 1:
        parser.error("--steps: must be >= 1")
    if args.skin is not None and not args.skin > 0.0:
        parser.error("--skin: must be > 0")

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
            jobs.append((name, config))
    else:
        names = args.scene or list(SCENES)
        for name in names:
            config = make_scene(SCENES[name], args.n, relax_steps=args.relax_steps, skin=args.skin)
            if args.save_config:
                path = args.save_config
                if len(names) > 1:
                    os.makedirs(path, exist_ok=True)
                    path = os.path.join(path, f"{name}.npz")
                np.savez(path, **config)
            jobs.append((name, config))

    results = []
    for name, config in jobs:
        delta, x_s, n_large, n_small = config_scene(config)
        model = protocol_model(delta, x_s, n_large, n_small, args.skin)
        figures = time_config(config, args.steps, args.repeats, model)
        results.append({"scene": name, **figures, "skin_source": "--skin" if args.skin is not None else "default_skin"})
        if not args.json:
            print(f"  timed {name}", file=sys.stderr)
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        print(f"granjam engine, one core, {args.steps} steps, median of {args.repeats}")
        print(f"{'scene':<10} {'N':>6} {'dt':>9} {'skin':>5} {'Mpart-steps/s':>14} {'contacts/p':>10} "
              f"{'neigh/p':>8} {'rebuilds':>8}")
        for r in results:
            print(f"{r['scene']:<10} {r['n']:>6} {r['dt']:>9.5f} {r['skin']:>5.2f} "
                  f"{r['particle_steps_per_s'] / 1e6:>14.2f} "
                  f"{r['contacts_per_particle']:>10.2f} {r['neighbors_per_particle']:>8.2f} {r['rebuilds']:>8}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    sys.exit(main())
