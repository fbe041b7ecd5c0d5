"""Kernel layouts tried for the engine's hot loops, timed against the engine's own.

    python -m studies.probes.speed_ideas [--scene mono ...] [--rounds 9] [--out studies/results/speed_ideas.json]

On each scene (relaxed as `python -m granjam.bench` does, protocol skin) the engine is
run 200 steps, and then the pair-force pass is timed in several layouts on the same
list and state, one after the other in each round (so that all share the machine's
load); the figure per variant is the fastest round (min: on a CPU-bound loop a shared
machine only ever adds time) and the median, relative to the engine's kernel
`granjam.engine.forces.add_pair_forces`. Variants (each checked to give the engine's
forces to 1e-12 relative; fastmath ones differ at round-off):

  engine            the engine: half list walked flat, direct pairs without the
                    periodic shift, then the image pairs with it (granjam.engine.neighbors)
  flat_half         the engine before that: every pair with the periodic shift
  csr_half          half list per particle, the i-force in registers, scatter to j only
  full_strict       full list (each pair twice), no scatter, strict IEEE order
  full_fastmath     the same with fastmath (lets LLVM reassociate / vectorise the sum)
  full_soa          full list over separate x, y, z, vx, vy, vz arrays (SoA), fastmath
  two_pass          half list: pair forces into a pair array, then a scatter pass
  blocked           half list in blocks of 128: gather, vectorised sqrt/div, scatter
  sorted_j          the engine's kernel on a list whose neighbours are sorted per particle

and for the integrator, the closing half-kick as its own pass over the particles
(kick_drift + kick, the engine before this change) against the fused pass (kick_drift
with the previous step's closing kick folded in, the engine now). Absolute figures
depend on the machine's load at the time (recorded with every round).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]

from granjam.bench import SCENES, config_scene, make_scene, protocol_model  # noqa: E402
from granjam.engine import initial_forces, make_state, run  # noqa: E402
from granjam.engine.forces import add_pair_forces  # noqa: E402
from granjam.engine.integrate import UNIFORM_CONTACT  # noqa: E402

BLOCK = 128


@nb.njit(error_model="numpy")
def flat_half(pos, vel, radius, box, owner, nbr, n_pairs, kappa, gamma_n, force):
    inv_box = 1.0 / box
    for k in range(n_pairs):
        i, j = owner[k], nbr[k]
        dx, dy, dz = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2]
        dx -= box * np.rint(dx * inv_box)
        dy -= box * np.rint(dy * inv_box)
        dz -= box * np.rint(dz * inv_box)
        contact = radius[i] + radius[j]
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        inv_r = 1.0 / r
        v_n = ((vel[i, 0] - vel[j, 0]) * dx + (vel[i, 1] - vel[j, 1]) * dy + (vel[i, 2] - vel[j, 2]) * dz) * inv_r
        f_n = (kappa * (contact - r) - gamma_n * v_n) * inv_r
        f_n = f_n if r < contact else 0.0
        force[i, 0] += f_n * dx
        force[i, 1] += f_n * dy
        force[i, 2] += f_n * dz
        force[j, 0] -= f_n * dx
        force[j, 1] -= f_n * dy
        force[j, 2] -= f_n * dz


@nb.njit(error_model="numpy")
def csr_half(pos, vel, radius, box, start, nbr, kappa, gamma_n, force):
    inv_box = 1.0 / box
    for i in range(pos.shape[0]):
        xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
        vxi, vyi, vzi = vel[i, 0], vel[i, 1], vel[i, 2]
        ri = radius[i]
        fxi = fyi = fzi = 0.0
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            dx, dy, dz = xi - pos[j, 0], yi - pos[j, 1], zi - pos[j, 2]
            dx -= box * np.rint(dx * inv_box)
            dy -= box * np.rint(dy * inv_box)
            dz -= box * np.rint(dz * inv_box)
            contact = ri + radius[j]
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            inv_r = 1.0 / r
            v_n = ((vxi - vel[j, 0]) * dx + (vyi - vel[j, 1]) * dy + (vzi - vel[j, 2]) * dz) * inv_r
            f_n = (kappa * (contact - r) - gamma_n * v_n) * inv_r
            f_n = f_n if r < contact else 0.0
            fxi += f_n * dx
            fyi += f_n * dy
            fzi += f_n * dz
            force[j, 0] -= f_n * dx
            force[j, 1] -= f_n * dy
            force[j, 2] -= f_n * dz
        force[i, 0] += fxi
        force[i, 1] += fyi
        force[i, 2] += fzi


def _full(fastmath):
    @nb.njit(error_model="numpy", fastmath=fastmath)
    def full(pos, vel, radius, box, start, nbr, kappa, gamma_n, force):
        inv_box = 1.0 / box
        for i in range(pos.shape[0]):
            xi, yi, zi = pos[i, 0], pos[i, 1], pos[i, 2]
            vxi, vyi, vzi = vel[i, 0], vel[i, 1], vel[i, 2]
            ri = radius[i]
            fxi = fyi = fzi = 0.0
            for k in range(start[i], start[i + 1]):
                j = nbr[k]
                dx, dy, dz = xi - pos[j, 0], yi - pos[j, 1], zi - pos[j, 2]
                dx -= box * np.rint(dx * inv_box)
                dy -= box * np.rint(dy * inv_box)
                dz -= box * np.rint(dz * inv_box)
                contact = ri + radius[j]
                r = math.sqrt(dx * dx + dy * dy + dz * dz)
                inv_r = 1.0 / r
                v_n = ((vxi - vel[j, 0]) * dx + (vyi - vel[j, 1]) * dy + (vzi - vel[j, 2]) * dz) * inv_r
                f_n = (kappa * (contact - r) - gamma_n * v_n) * inv_r
                f_n = f_n if r < contact else 0.0
                fxi += f_n * dx
                fyi += f_n * dy
                fzi += f_n * dz
            force[i, 0] += fxi
            force[i, 1] += fyi
            force[i, 2] += fzi
    return full


full_strict = _full(False)
full_fastmath = _full(True)


@nb.njit(error_model="numpy", fastmath=True)
def full_soa(x, y, z, vx, vy, vz, radius, box, start, nbr, kappa, gamma_n, force):
    inv_box = 1.0 / box
    for i in range(x.shape[0]):
        xi, yi, zi, vxi, vyi, vzi, ri = x[i], y[i], z[i], vx[i], vy[i], vz[i], radius[i]
        fxi = fyi = fzi = 0.0
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            dx, dy, dz = xi - x[j], yi - y[j], zi - z[j]
            dx -= box * np.rint(dx * inv_box)
            dy -= box * np.rint(dy * inv_box)
            dz -= box * np.rint(dz * inv_box)
            contact = ri + radius[j]
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            inv_r = 1.0 / r
            v_n = ((vxi - vx[j]) * dx + (vyi - vy[j]) * dy + (vzi - vz[j]) * dz) * inv_r
            f_n = (kappa * (contact - r) - gamma_n * v_n) * inv_r
            f_n = f_n if r < contact else 0.0
            fxi += f_n * dx
            fyi += f_n * dy
            fzi += f_n * dz
        force[i, 0] += fxi
        force[i, 1] += fyi
        force[i, 2] += fzi


@nb.njit(error_model="numpy")
def two_pass(pos, vel, radius, box, owner, nbr, n_pairs, kappa, gamma_n, force, fp):
    inv_box = 1.0 / box
    for k in range(n_pairs):
        i, j = owner[k], nbr[k]
        dx, dy, dz = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2]
        dx -= box * np.rint(dx * inv_box)
        dy -= box * np.rint(dy * inv_box)
        dz -= box * np.rint(dz * inv_box)
        contact = radius[i] + radius[j]
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        inv_r = 1.0 / r
        v_n = ((vel[i, 0] - vel[j, 0]) * dx + (vel[i, 1] - vel[j, 1]) * dy + (vel[i, 2] - vel[j, 2]) * dz) * inv_r
        f_n = (kappa * (contact - r) - gamma_n * v_n) * inv_r
        f_n = f_n if r < contact else 0.0
        fp[k, 0], fp[k, 1], fp[k, 2] = f_n * dx, f_n * dy, f_n * dz
    for k in range(n_pairs):
        i, j = owner[k], nbr[k]
        force[i, 0] += fp[k, 0]
        force[i, 1] += fp[k, 1]
        force[i, 2] += fp[k, 2]
        force[j, 0] -= fp[k, 0]
        force[j, 1] -= fp[k, 1]
        force[j, 2] -= fp[k, 2]


@nb.njit(error_model="numpy")
def blocked(pos, vel, radius, box, owner, nbr, n_pairs, kappa, gamma_n, force, buf):
    inv_box = 1.0 / box
    for k0 in range(0, n_pairs, BLOCK):
        m = min(BLOCK, n_pairs - k0)
        for t in range(m):
            i, j = owner[k0 + t], nbr[k0 + t]
            dx, dy, dz = pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2]
            buf[0, t] = dx - box * np.rint(dx * inv_box)
            buf[1, t] = dy - box * np.rint(dy * inv_box)
            buf[2, t] = dz - box * np.rint(dz * inv_box)
            buf[3, t] = vel[i, 0] - vel[j, 0]
            buf[4, t] = vel[i, 1] - vel[j, 1]
            buf[5, t] = vel[i, 2] - vel[j, 2]
            buf[6, t] = radius[i] + radius[j]
        for t in range(m):  # contiguous: LLVM emits vsqrtpd / vdivpd here
            dx, dy, dz = buf[0, t], buf[1, t], buf[2, t]
            r = math.sqrt(dx * dx + dy * dy + dz * dz)
            inv_r = 1.0 / r
            v_n = (buf[3, t] * dx + buf[4, t] * dy + buf[5, t] * dz) * inv_r
            contact = buf[6, t]
            f_n = (kappa * (contact - r) - gamma_n * v_n) * inv_r
            buf[7, t] = f_n if r < contact else 0.0
        for t in range(m):
            i, j, f = owner[k0 + t], nbr[k0 + t], buf[7, t]
            force[i, 0] += f * buf[0, t]
            force[i, 1] += f * buf[1, t]
            force[i, 2] += f * buf[2, t]
            force[j, 0] -= f * buf[0, t]
            force[j, 1] -= f * buf[1, t]
            force[j, 2] -= f * buf[2, t]


@nb.njit(error_model="numpy")
def kick_drift(pos, vel, force, inv_mass, half, dt, gamma_b, owed):
    disp = 0.0
    for i in range(pos.shape[0]):
        w = half * inv_mass[i]
        vx, vy, vz = vel[i, 0], vel[i, 1], vel[i, 2]
        if owed:
            vx += w * force[i, 0]
            vy += w * force[i, 1]
            vz += w * force[i, 2]
        vx += w * force[i, 0]
        vy += w * force[i, 1]
        vz += w * force[i, 2]
        vel[i, 0], vel[i, 1], vel[i, 2] = vx, vy, vz
        force[i, 0], force[i, 1], force[i, 2] = -gamma_b * vx, -gamma_b * vy, -gamma_b * vz
        pos[i, 0] += vx * dt
        pos[i, 1] += vy * dt
        pos[i, 2] += vz * dt
        disp = max(disp, vx * vx + vy * vy + vz * vz)
    return disp


@nb.njit(error_model="numpy")
def kick(vel, force, inv_mass, half):
    for i in range(vel.shape[0]):
        w = half * inv_mass[i]
        vel[i, 0] += w * force[i, 0]
        vel[i, 1] += w * force[i, 1]
        vel[i, 2] += w * force[i, 2]


@nb.njit
def full_list(n, start, nbr, n_pairs, full_start, full_nbr):
    """CSR full list (each pair under both particles, neighbours ascending) from the half list."""
    count = np.zeros(n, np.int64)
    for k in range(n_pairs):
        count[nbr[k]] += 1
    for i in range(n):
        count[i] += start[i + 1] - start[i]
    full_start[0] = 0
    for i in range(n):
        full_start[i + 1] = full_start[i] + count[i]
    cursor = full_start[:-1].copy()
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            full_nbr[cursor[i]] = j
            cursor[i] += 1
            full_nbr[cursor[j]] = i
            cursor[j] += 1
    for i in range(n):
        full_nbr[full_start[i]:full_start[i + 1]] = np.sort(full_nbr[full_start[i]:full_start[i + 1]])


def measure_scene(name: str, n: int, rounds: int, calls: int, config_dir: Path | None = None, log=print) -> dict:
    if config_dir is not None and (config_dir / f"{name}.npz").is_file():
        with np.load(config_dir / f"{name}.npz") as data:
            config = {key: data[key] for key in data.files}
    else:
        config = make_scene(SCENES[name], n)
    delta, x_s, n_large, n_small = config_scene(config)
    model = protocol_model(delta, x_s, n_large, n_small)
    st = make_state(config["pos"], config["vel"], config["radius"], float(config["box"]), model,
                    species=config["species"])
    initial_forces(st)
    run(st, 200)
    pairs, box = st.pairs, st.box
    pos, vel, radius = st.pos, st.vel, st.radius
    # the variants below walk the half list in CSR order (pairs grouped by owner)
    listed_owner, listed_nbr = st.listed_pairs()
    by_owner = np.argsort(listed_owner, kind="stable")
    owner, nbr = listed_owner[by_owner].copy(), listed_nbr[by_owner].copy()
    start = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=st.n))]).astype(np.int64)
    direct, image = st.pairs - st.image_pairs, st.image_pairs
    sorted_nbr = nbr.copy()
    for i in range(st.n):
        sorted_nbr[start[i]:start[i + 1]] = np.sort(nbr[start[i]:start[i + 1]])
    full_start, full_nbr = np.zeros(st.n + 1, np.int64), np.zeros(2 * pairs, np.int64)
    full_list(st.n, start, nbr, pairs, full_start, full_nbr)
    soa = [np.ascontiguousarray(a[:, c]) for a in (pos, vel) for c in range(3)]
    fp, buf = np.zeros((pairs, 3)), np.zeros((8, BLOCK))
    k, g = model.kappa, model.gamma_n
    variants = {
        "engine": lambda f: add_pair_forces(pos, vel, radius, box, st.owner, st.neighbors, direct, image, k, g,
                                            st.sim[UNIFORM_CONTACT], f),
        "flat_half": lambda f: flat_half(pos, vel, radius, box, owner, nbr, pairs, k, g, f),
        "csr_half": lambda f: csr_half(pos, vel, radius, box, start, nbr, k, g, f),
        "full_strict": lambda f: full_strict(pos, vel, radius, box, full_start, full_nbr, k, g, f),
        "full_fastmath": lambda f: full_fastmath(pos, vel, radius, box, full_start, full_nbr, k, g, f),
        "full_soa": lambda f: full_soa(*soa, radius, box, full_start, full_nbr, k, g, f),
        "two_pass": lambda f: two_pass(pos, vel, radius, box, owner, nbr, pairs, k, g, f, fp),
        "blocked": lambda f: blocked(pos, vel, radius, box, owner, nbr, pairs, k, g, f, buf),
        "sorted_j": lambda f: flat_half(pos, vel, radius, box, owner, sorted_nbr, pairs, k, g, f),
    }
    reference = np.zeros_like(pos)
    variants["engine"](reference)
    scale = np.abs(reference).max()
    deviation = {}
    for key, fn in variants.items():
        f = np.zeros_like(pos)
        fn(f)
        deviation[key] = float(np.abs(f - reference).max() / scale)
        if deviation[key] > 1e-12:
            raise RuntimeError(f"{name}: variant {key} gives other forces (relative deviation {deviation[key]:.3g})")
    p2, v2, f2 = pos.copy(), np.zeros_like(vel), np.zeros_like(pos)
    half, dt = 0.0, 0.0  # no motion: the same memory traffic and arithmetic every call
    integrators = {
        "kick_drift_plus_kick": lambda: (kick_drift(p2, v2, f2, st.inv_mass, half, dt, 0.038, False),
                                         kick(v2, f2, st.inv_mass, half)),
        "fused_kick_drift": lambda: kick_drift(p2, v2, f2, st.inv_mass, half, dt, 0.038, True),
    }
    for fn in integrators.values():
        fn()
    times = {key: [] for key in [*variants, *integrators]}
    loads = []
    for r in range(rounds):
        for key, fn in variants.items():
            f = np.zeros_like(pos)
            t0 = time.perf_counter()
            for _ in range(calls):
                fn(f)
            times[key].append((time.perf_counter() - t0) / calls)
        for key, fn in integrators.items():
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            times[key].append((time.perf_counter() - t0) / calls)
        loads.append(os.getloadavg()[0])
        log(f"  {name} round {r + 1}/{rounds} (load {loads[-1]:.1f})")
    base = min(times["engine"])
    base_int = min(times["kick_drift_plus_kick"])
    out = {"scene": name, "n": st.n, "skin": model.skin, "pairs": pairs, "load_average_1min": loads, "force_pass": {},
           "integrator_pass": {}}
    for key in variants:
        out["force_pass"][key] = {"min_s": min(times[key]), "median_s": statistics.median(times[key]),
                                  "ns_per_half_pair_min": min(times[key]) / pairs * 1e9,
                                  "relative_to_engine_min": min(times[key]) / base,
                                  "relative_to_engine_median": statistics.median(times[key]) /
                                  statistics.median(times["engine"]),
                                  "max_relative_force_deviation": deviation[key]}
    for key in integrators:
        out["integrator_pass"][key] = {"min_s": min(times[key]), "median_s": statistics.median(times[key]),
                                       "ns_per_particle_min": min(times[key]) / st.n * 1e9,
                                       "relative_to_separate_kick_min": min(times[key]) / base_int}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", action="append", choices=sorted(SCENES))
    parser.add_argument("--n", type=int, default=6000)
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--calls", type=int, default=50, help="calls per timing")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--configs", type=Path, default=None, metavar="DIR",
                        help="use DIR/<scene>.npz where present (from python -m granjam.bench --save-config DIR)")
    args = parser.parse_args(argv)
    log = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731
    document = {
        "command": " ".join(
            ["python", "-m", "studies.probes.speed_ideas", *(argv if argv is not None else sys.argv[1:])]
        ),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "cores": os.cpu_count(),
        "load_average_at_start": os.getloadavg(),
        "scenes": [],
    }
    for name in args.scene or list(SCENES):
        document["scenes"].append(measure_scene(name, args.n, args.rounds, args.calls, args.configs, log))
    text = json.dumps(document, indent=1) + "\n"
    if args.out:
        args.out.write_text(text)
    for s in document["scenes"]:
        log(
            f"{s['scene']}: force pass relative to the engine's (min over rounds): "
            + ", ".join(f"{k} {v['relative_to_engine_min']:.2f}" for k, v in s["force_pass"].items())
        )
        log(
            f"{s['scene']}: fused kick-drift / separate passes: "
            f"{s['integrator_pass']['fused_kick_drift']['relative_to_separate_kick_min']:.2f}"
        )
    if not args.out:
        print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
