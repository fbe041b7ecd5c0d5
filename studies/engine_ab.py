"""Whole-engine A/B: this checkout's engine against a baseline copy of the package.

    mkdir -p /tmp/base && git archive COMMIT granjam | tar -x -C /tmp/base \
        && mv /tmp/base/granjam /tmp/base/granjam_baseline
    python -m studies.engine_ab --baseline /tmp/base --configs /tmp/scenes --rounds 7 \
        --out studies/results/engine_ab.json

Both engines run the same saved scene (from `python -m granjam.bench --save-config DIR`)
with the same model (this checkout's protocol model, skin included) for STEPS steps
after 200 warm-up, alternately, ROUNDS rounds; per round the ratio new / baseline
throughput, its median over rounds is the figure (the machine's load, shared within a
round, divides out). The final positions of both are compared (a kernel change that
should be bit-identical shows max |difference| = 0).

With --minimiser the timed work is FIRE instead (`engine.fire.minimize` from rest on the
scene, the model's dashpots off, at most STEPS FIRE steps; the step cap's error is the
expected end), and the figure is per FIRE step:

    python -m studies.engine_ab --baseline /tmp/base --configs /tmp/scenes --minimiser --steps 10000 \
        --out studies/results/engine_ab_fire.json
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]

from granjam.bench import SCENES, config_scene, protocol_model  # noqa: E402


def time_engine(engine, config: dict, model_kwargs: dict, steps: int) -> tuple[float, np.ndarray]:
    state = engine.make_state(
        config["pos"],
        config["vel"],
        config["radius"],
        float(config["box"]),
        engine.Model(**model_kwargs),
        species=config["species"],
    )
    engine.initial_forces(state)
    engine.run(state, 200)
    start = time.perf_counter()
    engine.run(state, steps)
    return time.perf_counter() - start, state.in_caller_order(state.pos)


def time_minimiser(engine, config: dict, model_kwargs: dict, steps: int) -> tuple[float, np.ndarray, int]:
    """Wall time, final positions and FIRE steps of one capped minimisation from rest."""
    fire = importlib.import_module(engine.__name__ + ".fire")
    kwargs = {**model_kwargs, "gamma_n": 0.0, "gamma_b": 0.0}
    state = engine.make_state(
        config["pos"],
        np.zeros_like(config["vel"]),
        config["radius"],
        float(config["box"]),
        engine.Model(**kwargs),
        species=config["species"],
    )
    start = time.perf_counter()
    try:
        taken = fire.minimize(state, fire.Fire(max_steps=steps)).steps
    except fire.MinimizationError:
        taken = steps
    return time.perf_counter() - start, state.in_caller_order(state.pos), taken


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", type=Path, required=True, help="folder holding the package granjam_baseline")
    parser.add_argument("--configs", type=Path, required=True, help="folder of <scene>.npz")
    parser.add_argument("--scene", action="append", choices=sorted(SCENES))
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--minimiser", action="store_true", help="time FIRE steps instead of MD steps")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    if not (args.baseline / "granjam_baseline" / "engine").is_dir():
        parser.error(f"--baseline: {args.baseline}/granjam_baseline/engine not found")
    sys.path.insert(0, str(args.baseline))
    baseline = importlib.import_module("granjam_baseline.engine")
    new = importlib.import_module("granjam.engine")
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731
    document = {
        "command": " ".join(["python", "-m", "studies.engine_ab", *(argv if argv is not None else sys.argv[1:])]),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "cores": os.cpu_count(),
        "scenes": [],
    }
    for name in args.scene or list(SCENES):
        with np.load(args.configs / f"{name}.npz") as data:
            config = {k: data[k] for k in data.files}
        delta, x_s, n_large, n_small = config_scene(config)
        m = protocol_model(delta, x_s, n_large, n_small)
        kwargs = {"dt": m.dt, "kappa": m.kappa, "gamma_n": m.gamma_n, "gamma_b": m.gamma_b, "skin": m.skin}
        timed = (
            (lambda e, n, config=config, kwargs=kwargs: time_minimiser(e, config, kwargs, n))
            if args.minimiser
            else (lambda e, n, config=config, kwargs=kwargs: (*time_engine(e, config, kwargs, n), n))
        )
        timed(baseline, 10)
        timed(new, 10)
        rounds = []
        for r in range(args.rounds):
            t_base, pos_base, steps_base = timed(baseline, args.steps)
            t_new, pos_new, steps_new = timed(new, args.steps)
            n = len(config["radius"])
            # per step: a minimisation that converges early takes fewer than --steps
            speedup = (t_base / steps_base) / (t_new / steps_new)
            rounds.append(
                {
                    "baseline_s": t_base,
                    "new_s": t_new,
                    "speedup": speedup,
                    "steps_baseline": steps_base,
                    "steps_new": steps_new,
                    "new_particle_steps_per_s": n * steps_new / t_new,
                    "baseline_particle_steps_per_s": n * steps_base / t_base,
                    "load_average_1min": os.getloadavg()[0],
                    "max_position_difference": float(np.abs(pos_new - pos_base).max()),
                }
            )
            log(
                f"  {name} round {r + 1}/{args.rounds}: speed-up {speedup:.3f} "
                f"(load {rounds[-1]['load_average_1min']:.1f})"
            )
        document["scenes"].append(
            {
                "scene": name,
                "n": len(config["radius"]),
                "steps": args.steps,
                "skin": m.skin,
                "work": "FIRE" if args.minimiser else "MD",
                "speedup_median": statistics.median(x["speedup"] for x in rounds),
                "new_particle_steps_per_s_median": statistics.median(x["new_particle_steps_per_s"] for x in rounds),
                "max_position_difference": max(x["max_position_difference"] for x in rounds),
                "rounds": rounds,
            }
        )
        log(
            f"{name}: median speed-up {document['scenes'][-1]['speedup_median']:.3f}, positions differ by at most "
            f"{document['scenes'][-1]['max_position_difference']:.3g}"
        )
    text = json.dumps(document, indent=1) + "\n"
    if args.out:
        args.out.write_text(text)
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
