"""Timing of the per-sample analysis kernels on a jammed N = 6000 packing (one core).

    python -m studies.bench_analysis [--config FILE.npz] [--n 6000] [--delta 0.73]
        [--x-s 0.4] [--phi 0.66] [--repeats 20] [--out studies/results/analysis.json]

Without --config a jammed packing is made here: random placement at phi, then L-BFGS
minimisation of the harmonic overlap energy E = 1/2 sum xi^2 (contacts from
granjam.analysis.find_contacts) until the residual force is small; the packing is
over-jammed (phi = 0.66 > phi_J ~ 0.648 for delta = 0.73, X_S = 0.4), so its contact network
is the one the protocol sees on the loading branch. A .npz from
`python -m granjam.bench --save-config` (pos, radius, species, box) can be used instead.

Timed (median of --repeats, compilation excluded): find_contacts, contact_summary,
q_tilde (all partial Q~_l at l = 3, 4, 6, 8 and per-particle q6), and
structure_factors (q r_L <= 15): the exact default (every wave vector) and the
subsample option (--sq-subsample vectors per shell, default 192), with the subsample's
error against the exact shell means over q r_L in [3, 15] (relative for S, S_LL, S_SS;
absolute for S_LS, which crosses zero), and the matrix product of one full nx plane done
by BLAS (what structure_factors uses) against a Numba loop over the same arrays. Where
freud is importable, freud.order.Steinhardt is timed on the same contact list (both bond
directions) for "all" and for the four partial lists, with its per-particle values
compared to granjam's. BLAS and Numba run on one thread (set before numpy is imported).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

for _var in ("NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numba  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from granjam.analysis.contacts import contact_summary, find_contacts  # noqa: E402
from granjam.analysis.order import CONFIGS, ELLS, particle_q, q_tilde  # noqa: E402
from granjam.analysis.structure import structure_factors  # noqa: E402
from granjam.params import box_length, particle_counts, radii_and_species  # noqa: E402


def jammed_packing(n=6000, delta=0.73, x_s=0.4, phi=0.66, seed=0, max_iter=2000):
    """Energy-minimised harmonic packing: dict with pos, radius, species, box, residual force."""
    n_large, n_small = particle_counts(n, delta, x_s)
    radius, species = radii_and_species(n_large, n_small, delta)
    box = box_length(radius, phi)
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(0.0, box, (n, 3)).ravel()

    skin = 0.3
    cache = {"ref": None}

    def candidates(pos):
        # Verlet list: pairs within r_i + r_j + skin, rebuilt after a move of skin / 2
        ref = cache["ref"]
        if ref is not None:
            d = pos - ref
            d -= box * np.rint(d / box)
            if np.sqrt((d**2).sum(axis=1)).max() < 0.5 * skin:
                return cache["pairs"]
        grown = radius + 0.5 * skin
        pi, pj, _ = find_contacts(pos, grown, box)
        cache.update(ref=pos.copy(), pairs=(pi, pj))
        return pi, pj

    def energy_grad(x):
        pos = np.mod(x.reshape(n, 3), box)
        pos[pos >= box] = 0.0
        pi, pj = candidates(pos)
        d = pos[pj] - pos[pi]
        d -= box * np.rint(d / box)
        dist = np.sqrt((d**2).sum(axis=1))
        ov = radius[pi] + radius[pj] - dist
        keep = ov > 0.0
        pi, pj, d, dist, ov = pi[keep], pj[keep], d[keep], dist[keep], ov[keep]
        f = (ov / dist)[:, None] * d  # force on j along +d, on i along -d
        grad = np.zeros((n, 3))
        for a in range(3):
            grad[:, a] = np.bincount(pi, weights=f[:, a], minlength=n) - np.bincount(pj, weights=f[:, a], minlength=n)
        return 0.5 * float(np.sum(ov**2)), grad.ravel()

    res = minimize(energy_grad, x0, jac=True, method="L-BFGS-B",
                   options={"maxiter": max_iter, "gtol": 1e-9, "ftol": 1e-15, "maxcor": 20})
    pos = np.mod(res.x.reshape(n, 3), box)
    pos[pos >= box] = 0.0
    return {"pos": pos, "radius": radius, "species": species, "box": float(box),
            "residual_force": float(np.abs(res.jac).max()), "iterations": int(res.nit), "energy": float(res.fun)}


def timed(fn, repeats):
    """(median wall s, min wall s, median CPU s of this process) over repeats calls, after one warm call."""
    fn()  # compile / warm
    out, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(out), min(out), statistics.median(cpu)


def subsample_error(exact, sub, q_lo=3.0, q_hi=15.0):
    """Error of the subsample's shell means against the exact ones over q_lo <= q r_L <= q_hi."""
    sel = (exact.q >= q_lo) & (exact.q <= q_hi)
    out = {"q_range": [q_lo, q_hi], "shells": int(sel.sum())}
    for name in ("s", "s_ll", "s_ss"):
        rel = np.abs(getattr(sub, name)[sel] / getattr(exact, name)[sel] - 1.0)
        out[f"{name}_rel_median"], out[f"{name}_rel_max"] = float(np.median(rel)), float(rel.max())
    dev = np.abs(sub.s_ls[sel] - exact.s_ls[sel])
    out["s_ls_abs_median"], out["s_ls_abs_max"] = float(np.median(dev)), float(dev.max())
    return out


@numba.njit(cache=True)
def _plane_numba(lhs, rhs, out):
    out[:, :] = 0.0
    for i in range(lhs.shape[0]):
        for r in range(lhs.shape[1]):
            v = lhs[i, r]
            for c in range(rhs.shape[1]):
                out[r, c] += v * rhs[i, c]


def plane_products(pos, box, q_max, repeats):
    """One full nx = 0 plane of the exact S(q): (4 (m + 1), N) x (N, 2 (m + 1)) by BLAS and by Numba."""
    n = pos.shape[0]
    m = int(np.ceil(q_max / (2 * np.pi / box) + 0.5))
    angle = np.multiply.outer(2 * np.pi / box * np.mod(pos, box), np.arange(m + 1))  # (N, 3, m + 1)
    trig = np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # (N, 3, m + 1, 2)
    # columns 4 ny + 2 t + c: trig_t(ny y) trig_c(0 x), as structure_factors' left factor at nx = 0
    lhs = np.ascontiguousarray((trig[:, 1, :, :, None] * trig[:, 0, 0, None, None, :]).reshape(n, 4 * (m + 1)))
    rhs = np.ascontiguousarray(trig[:, 2].reshape(n, 2 * (m + 1)))
    out_blas = np.empty((lhs.shape[1], rhs.shape[1]))
    out_numba = np.empty_like(out_blas)
    t_blas = timed(lambda: np.matmul(lhs.T, rhs, out=out_blas), repeats)
    t_numba = timed(lambda: _plane_numba(lhs, rhs, out_numba), max(3, repeats // 4))
    return {"shape": [int(lhs.shape[1]), n, int(rhs.shape[1])], "blas_s": t_blas[0], "blas_cpu_s": t_blas[2],
            "numba_s": t_numba[0], "numba_cpu_s": t_numba[2],
            "max_rel_diff": float(np.abs(out_blas - out_numba).max() / np.abs(out_blas).max())}


def freud_comparison(pos, box, species, pair_i, pair_j, repeats):
    try:
        import freud
    except ImportError:
        return {"available": False}
    freud.parallel.set_num_threads(1)
    n = len(species)
    fbox = freud.box.Box.cube(box)
    points = (pos - box / 2).astype(np.float64)
    qi = np.concatenate([pair_i, pair_j])
    pj = np.concatenate([pair_j, pair_i])

    def nlist(sel):
        order = np.argsort(qi[sel], kind="stable")
        a, b = qi[sel][order], pj[sel][order]
        vec = fbox.wrap(points[b] - points[a])
        return freud.locality.NeighborList.from_arrays(n, n, a, b, vec)

    code = {"L": 0, "S": 1}
    masks = {"all": np.ones(qi.size, bool)}
    for c in CONFIGS[1:]:
        masks[c] = (species[qi] == code[c[0]]) & (species[pj] == code[c[1]])
    lists = {c: nlist(m) for c, m in masks.items()}
    stein = freud.order.Steinhardt(l=list(ELLS))
    sys_ = (fbox, points)
    t_all = timed(lambda: stein.compute(sys_, neighbors=lists["all"]), repeats)

    def all_configs():
        return {c: np.array(stein.compute(sys_, neighbors=lists[c]).particle_order) for c in CONFIGS}

    t_cfg = timed(all_configs, repeats)
    # freud's nlist build is part of its cost when the contacts change every sample
    t_build = timed(lambda: [nlist(m) for m in masks.values()], max(3, repeats // 4))
    ours = particle_q(pos, box, species, pair_i, pair_j)
    theirs = all_configs()
    diff = float(np.nanmax(np.abs(np.nan_to_num(theirs["all"]) - ours[:, 0, :])))
    return {"available": True, "version": freud.__version__, "steinhardt_all_s": t_all[0],
            "steinhardt_5_configs_s": t_cfg[0], "neighborlist_build_5_s": t_build[0],
            "max_abs_diff_particle_q_all": diff}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", help=".npz with pos, radius, species, box")
    parser.add_argument("--n", type=int, default=6000)
    parser.add_argument("--delta", type=float, default=0.73)
    parser.add_argument("--x-s", type=float, default=0.4)
    parser.add_argument("--phi", type=float, default=0.66)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--sq-subsample", type=int, default=192, help="vectors per shell of the subsample option timed")
    parser.add_argument("--save-config", help="save the generated packing (pos, radius, species, box) here")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "analysis.json"))
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    if args.config:
        with np.load(args.config) as data:
            cfg = {k: data[k] for k in ("pos", "radius", "species", "box")}
        cfg["box"] = float(cfg["box"])
        source = args.config
    else:
        cfg = jammed_packing(args.n, args.delta, args.x_s, args.phi)
        if args.save_config:
            np.savez(args.save_config, **{k: cfg[k] for k in ("pos", "radius", "species", "box")})
        source = f"L-BFGS harmonic minimisation, N={args.n}, delta={args.delta}, x_s={args.x_s}, phi={args.phi}"
    make_s = time.perf_counter() - t0
    pos, radius, species, box = cfg["pos"], cfg["radius"], np.asarray(cfg["species"], np.int8), cfg["box"]
    pair_i, pair_j, overlap = find_contacts(pos, radius, box)
    summary = contact_summary(pair_i, pair_j, overlap, species)
    table, _ = q_tilde(pos, box, species, pair_i, pair_j)
    r = args.repeats
    sq_exact = structure_factors(pos, box, species)
    sq_sub = structure_factors(pos, box, species, max_vectors_per_shell=args.sq_subsample)
    sq_time = timed(lambda: structure_factors(pos, box, species), max(3, r // 2))
    sub_time = timed(lambda: structure_factors(pos, box, species, max_vectors_per_shell=args.sq_subsample),
                     max(3, r // 5))
    res = {
        "command": " ".join(["python", "-m", "studies.bench_analysis", *(argv if argv is not None else sys.argv[1:])]),
        "threads": {v: os.environ.get(v) for v in ("NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")},
        "load_average_1min": os.getloadavg()[0],
        "machine": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "packing": source,
        "packing_make_s": make_s,
        "residual_force": cfg.get("residual_force"),
        "n": int(len(species)),
        "n_contacts": int(len(pair_i)),
        "z": summary["z"],
        "rattlers": summary["rattlers"],
        "find_contacts_s": timed(lambda: find_contacts(pos, radius, box), r)[0],
        "contact_summary_s": timed(lambda: contact_summary(pair_i, pair_j, overlap, species), r)[0],
        "q_tilde_s": timed(lambda: q_tilde(pos, box, species, pair_i, pair_j), r)[0],
        "structure_factors_s": sq_time[0],
        "structure_factors_min_s": sq_time[1],
        "structure_factors_cpu_s": sq_time[2],
        "structure_factors_vectors": int(sq_exact.n_vectors.sum()),
        "structure_factors_shells": int(sq_exact.q.size),
        "structure_factors_subsample": {
            "max_vectors_per_shell": args.sq_subsample,
            "vectors": int(sq_sub.n_vectors.sum()),
            "time_s": sub_time[0],
            "cpu_s": sub_time[2],
            "error_vs_exact": subsample_error(sq_exact, sq_sub),
        },
        "structure_factors_plane": plane_products(pos, box, 15.0, r),
        "q_tilde_table": {c: dict(zip(map(str, ELLS), map(float, table[k]))) for k, c in enumerate(CONFIGS)},
        "freud": freud_comparison(pos, box, species, pair_i, pair_j, r),
    }
    res["load_average_1min_end"] = os.getloadavg()[0]
    print(json.dumps(res, indent=2))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
