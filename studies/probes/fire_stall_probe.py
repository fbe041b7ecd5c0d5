"""Why a long minimisation is long: continue it from a run's checkpoint under FIRE variants.

    python -m studies.probes.fire_stall_probe CHECKPOINT.npz [--steps 100000] [--every 10000]
        [--variants resume,restart,equal_mass,dt_max_x3] [--out FILE]

CHECKPOINT is a quasi-static run's checkpoint written inside a minimisation
(STORE/checkpoints/RUN_ID.npz, keys "inside/now/..."; granjam.protocol). From that state
each variant runs --steps FIRE steps of granjam.engine.fire.minimize and records, every
--every steps, max |F_i| over the mean contact force, the elastic energy, dt and the
species of the particle with the largest force:

- resume: the minimiser's own saved state (velocities, dt, alpha), as the run goes on;
- restart: from rest, dt = dt_MD, alpha = alpha0 (what a fresh minimisation would do);
- equal_mass: restart with every particle given the small particles' mass (energy
  minima do not depend on the masses; the stiffest modes then set one dt for all);
- dt_max_x3: resume with Delta t_max three times the run's.

None of these changes a run; the probe says whether the minimiser's settings or the
packing's own slow relaxation set the pace. Writes studies/results/fire_stall_probe.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]

from granjam.engine import fire as F  # noqa: E402
from granjam.engine.state import Model, make_state, restore_arrays  # noqa: E402

VARIANTS = ("resume", "restart", "equal_mass", "dt_max_x3")


def load(checkpoint: Path, variant: str):
    saved = np.load(checkpoint)
    if "inside/now/fire_params" not in saved.files:
        raise SystemExit(f"error: {checkpoint}: not a checkpoint written inside a minimisation")
    snap = {k[len("inside/now/"):]: saved[k] for k in saved.files if k.startswith("inside/now/")}
    params = snap["fire_params"].astype(np.float64).copy()
    count = snap["fire_count"].astype(np.int64).copy()
    dt_md = float(params[F.F_DT_MAX] / F.Fire().dt_max)  # the runs use the default Delta t_max (x dt_MD)
    box = float(snap["box_state"][0])
    state = make_state(
        snap["pos"],
        snap["vel"],
        snap["radius"],
        box,
        Model(dt=dt_md, kappa=1.0, gamma_n=0.0, gamma_b=0.0),
        species=snap["species"],
        box_max=box * 1.01,
    )
    restore_arrays(state, snap)
    if variant in ("restart", "equal_mass"):
        state.vel[:] = 0.0
        params[F.F_DT] = dt_md
        params[F.F_ALPHA] = params[F.F_ALPHA0]
        count[F.C_SINCE_UPHILL] = 0
    if variant == "equal_mass":
        state.inv_mass[:] = state.inv_mass.max()
    if variant == "dt_max_x3":
        params[F.F_DT_MAX] *= 3.0
    return state, params, count, int(saved["inside/now/fire_count"][F.C_STEPS]), dt_md


def probe(checkpoint: Path, variant: str, steps: int, every: int) -> dict:
    state, params, count, before, dt_md = load(checkpoint, variant)
    # the energy at the run's last convergence check (at most check_every steps before the save)
    energy_start = float(params[F.F_ENERGY])
    start, trace, t0 = int(count[F.C_STEPS]), [], time.perf_counter()

    def record(fire_params, fire_count) -> bool:  # minimize's pause, every `every` FIRE steps
        force = np.sqrt((state.force**2).sum(axis=1))
        trace.append(
            {
                "steps": int(fire_count[F.C_STEPS] - start),
                "max_force_over_mean_contact": float(fire_params[F.F_MAX_FORCE] / fire_params[F.F_MEAN_CONTACT]),
                "energy": float(fire_params[F.F_ENERGY]),
                "dt_over_dt_md": float(fire_params[F.F_DT] / dt_md),
                "largest_force_species": "LS"[int(state.species[int(np.argmax(force))])],
            }
        )
        print(
            f"{variant:>10} {trace[-1]['steps']:8d}  max|F|/<f_c> {trace[-1]['max_force_over_mean_contact']:.3e}  "
            f"E {trace[-1]['energy']:.10e}  dt/dt_MD {trace[-1]['dt_over_dt_md']:.2f}",
            flush=True,
        )
        return trace[-1]["steps"] >= steps

    try:  # the project's own minimisation loop, continued from the probe's FIRE state
        F.minimize(
            state,
            F.Fire(max_steps=np.iinfo(np.int64).max // 2, stop_check_every=every),
            on_pause=record,
            resume=(params, count),
        )
        converged = True
    except F.MinimizationInterrupted:
        converged = False
    return {
        "variant": variant,
        "fire_steps_before": before,
        "converged": converged,
        "n": int(state.pos.shape[0]),
        "wall_s": time.perf_counter() - t0,
        "energy_start": energy_start,
        "energy_drop": energy_start - trace[-1]["energy"] if trace else 0.0,
        "trace": trace,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--every", type=int, default=10_000)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--out", type=Path, default=ROOT / "studies" / "results" / "fire_stall_probe.json")
    args = parser.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or args.steps < 1 or args.every < 1:
        print(
            f"error: --variants: unknown {', '.join(unknown)} (known: {', '.join(VARIANTS)})"
            if unknown
            else "error: --steps and --every must be >= 1",
            file=sys.stderr,
        )
        return 2
    if not args.checkpoint.is_file():
        print(f"error: checkpoint: no file {args.checkpoint}", file=sys.stderr)
        return 2
    results = [probe(args.checkpoint, v, args.steps, args.every) for v in variants]
    document = {
        "command": " ".join(
            ["python", "-m", "studies.probes.fire_stall_probe", *(argv if argv is not None else sys.argv[1:])]
        ),
        "checkpoint": str(args.checkpoint),
        "cores": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "results": results,
    }
    args.out.write_text(json.dumps(document, indent=1) + "\n")
    for r in results:
        print(
            f"{r['variant']}: energy down {r['energy_drop']:.3e} in {r['trace'][-1]['steps'] if r['trace'] else 0} "
            f"FIRE steps ({r['wall_s']:.0f} s), converged: {r['converged']}"
        )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
