"""Speed against error of the protocol: rates, time step, N, adaptive unloading.

    python -m studies.speed_vs_error [--out results/speed_vs_error] [--seeds 3] [--workers 2]

For each scene (monodisperse, delta = 0.73 / X_S = 0.4, delta = 0.15 / X_S = 0.1 and
0.4) and each setting, one sweep spec (grid: the scene's (delta, x_s) and seeds) runs through
the sweep service into its own store under OUT/stores/, so the study resumes and scales like
any sweep: rerunning the command computes only what is missing.

Settings: the unloading rate over more than a decade (loading 10x faster), the time
step t_c/25 ... t_c/100 and N at the middle rate, and the adaptive unloading option at
each rate. Cost per run is particle-steps and core-seconds; the error of phi_J^L,
phi_J^S and Q~6 (all contacts) at phi_J^L is measured against the most expensive
setting (the slowest fixed rate), with the seed scatter beside it as a standard error.

Writes studies/results/speed_vs_error.{json,md,png} (or --results DIR).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from granjam.analysis.jamming import find_phi_j, sharpest_step  # noqa: E402
from granjam.params import particle_counts  # noqa: E402


@dataclass(frozen=True)
class Scene:
    name: str
    delta: float
    x_s: float
    rates: tuple  # unloading rates, fastest first; the last (slowest) is the reference
    n: int  # N of the rate, time-step and adaptive settings
    sizes: tuple  # N of the size settings
    seeds: int
    dt_fractions: tuple = (0.04, 0.01)  # time-step settings besides the default 0.02
    adaptive_rates: tuple | None = None  # rates of the adaptive settings (default: all but the fastest)


# delta = 0.15 needs N >= 3000: at N = 1000 and X_S = 0.1 the large network has 30
# particles and the box is barely twice the cut-off. Its runs cost ~50x a delta = 0.73
# run (dt is 10x smaller, the phi range 3x wider, the packing denser), which a study on
# 2 cores in an afternoon cannot pay for every setting: fewer seeds, no t_c/100 and no
# N = 6000 there, and at X_S = 0.4 the reference is the rate 1e-4.
SCENES = {
    "mono": Scene("mono", 1.0, 0.0, (1e-3, 3e-4, 1e-4, 3e-5, 1e-5), 1000, (1000, 2000, 4000), 3),
    "d073-x04": Scene("d073-x04", 0.73, 0.4, (1e-3, 3e-4, 1e-4, 3e-5, 1e-5), 1000, (1000, 2000, 4000), 3),
    "d015-x01": Scene("d015-x01", 0.15, 0.1, (1e-3, 3e-4, 1e-4, 3e-5), 3000, (), 2, (0.04,), (3e-4, 1e-4, 3e-5)),
    "d015-x04": Scene("d015-x04", 0.15, 0.4, (1e-3, 3e-4, 1e-4), 3000, (), 2, (), (3e-4, 1e-4)),
}

MIDDLE_RATE = 1e-4
ADAPTIVE = {"adaptive_speedup": 10.0, "refine": 4, "near_change": 0.03, "near_distance": 0.01}
FIXED = {"adaptive_speedup": 1.0, "refine": 1, "near_change": 0.005, "near_distance": 0.01}


@dataclass(frozen=True)
class Setting:
    scene: Scene
    kind: str  # "rate", "dt", "n", "adaptive"
    rate_unload: float
    dt_fraction: float = 0.02
    n: int = 1000
    extra: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        tag = {
            "rate": f"r{self.rate_unload:.0e}",
            "dt": f"dt{1 / self.dt_fraction:.0f}",
            "n": f"n{self.n}",
            "adaptive": f"adaptive-r{self.rate_unload:.0e}",
        }[self.kind]
        return f"{self.scene.name}-{tag}"

    def run_table(self) -> dict:
        values = {
            "n": self.n,
            "dt_fraction": self.dt_fraction,
            "rate_compress": 1e-3,
            "rate_load": 10 * self.rate_unload,
            "rate_unload": self.rate_unload,
            "phi_step": 1e-3,
            "relax_max_time": 200.0,
            "keep_every": 0.05,
            **FIXED,
        }
        values.update(self.extra)
        return values


def settings_for(scene: Scene) -> list[Setting]:
    n0, sizes = scene.n, scene.sizes
    out = [Setting(scene, "rate", r, n=n0) for r in scene.rates]
    out += [Setting(scene, "dt", MIDDLE_RATE, dt_fraction=f, n=n0) for f in scene.dt_fractions]
    out += [Setting(scene, "n", MIDDLE_RATE, n=n) for n in sizes if n != n0]
    adaptive = scene.rates[1:] if scene.adaptive_rates is None else scene.adaptive_rates
    out += [Setting(scene, "adaptive", r, n=n0, extra=ADAPTIVE) for r in adaptive]
    return out


def spec_text(setting: Setting, seeds: int, store: Path) -> str:
    lines = [
        "[sweep]",
        f'name = "{setting.name}"',
        f'store = "{store}"',
        "checkpoint_interval_s = 120.0",
        "",
        "[grid]",
        f"delta = [{setting.scene.delta}]",
        f"x_s = [{setting.scene.x_s}]",
        f"seeds = {seeds}",
        "",
        "[run]",
    ]
    for key, value in setting.run_table().items():
        lines.append(f"{key} = {value!r}")
    return "\n".join(lines) + "\n"


def measure(setting: Setting, store: Path) -> dict:
    """Per-seed phi_J^L, phi_J^S (grid and sub-grid), Q~6 at phi_J^L, and cost."""
    import sweeps
    from sweeps.store import load_fine_series

    ds = sweeps.open_results(store).sel(delta=setting.scene.delta, x_s=setting.scene.x_s)
    n_large, n_small = particle_counts(setting.n, setting.scene.delta, setting.scene.x_s)
    share_l, share_s = max(n_large, 1) / setting.n, max(n_small, 1) / setting.n
    rows = []
    for seed in ds.seed.values:
        run = ds.sel(seed=seed)
        if str(run.status.values) != "done":
            continue
        unload = run.sel(branch="unload")
        phi = unload.phi.values
        jd = find_phi_j(phi, unload.n_L.values, unload.n_S.values, share_large=share_l, share_small=share_s)
        q6 = math.nan
        if jd.found_L:
            q6 = float(unload.q_all6.interp(phi=jd.phi_j_L))
        fine = load_fine_series(store, setting.scene.delta, setting.scene.x_s, int(seed))
        fine_l = fine_s = (math.nan, math.nan)
        if fine is not None and jd.found_L:
            fine_l = sharpest_step(fine.phi.values, fine.n_L.values / share_l, jd.phi_j_L, 3e-3)
        if fine is not None and jd.found_S:
            fine_s = sharpest_step(fine.phi.values, fine.n_S.values / share_s, jd.phi_j_S, 3e-3)
        rows.append(
            {
                "seed": int(seed),
                "phi_j_L": jd.phi_j_L,
                "phi_j_S": jd.phi_j_S,
                "two": jd.two_transitions,
                "phi_j_L_fine": fine_l[0],
                "phi_j_S_fine": fine_s[0],
                "fine_resolution": fine_l[1],
                "q6_at_phi_j_L": q6,
                "particle_steps": float(run.particle_steps.values),
                "core_s": float(run.wall_s.values),
            }
        )
    return {
        "setting": setting.name,
        "scene": setting.scene.name,
        "kind": setting.kind,
        "rate_unload": setting.rate_unload,
        "dt_fraction": setting.dt_fraction,
        "n": setting.n,
        "adaptive": bool(setting.extra),
        "runs": rows,
    }


def _mean_sem(values):
    values = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    if values.size == 0:
        return math.nan, math.nan, 0
    sem = values.std(ddof=1) / math.sqrt(values.size) if values.size > 1 else math.nan
    return float(values.mean()), float(sem), int(values.size)


def summarise(measured: list[dict]) -> list[dict]:
    """Seed means, costs and errors against each scene's reference (its slowest fixed rate)."""
    by_scene: dict[str, list] = {}
    for m in measured:
        by_scene.setdefault(m["scene"], []).append(m)
    table = []
    for _scene, items in by_scene.items():
        rates = [m for m in items if m["kind"] == "rate"]
        reference = min(rates, key=lambda m: m["rate_unload"])
        ref = {k: _mean_sem(r[k] for r in reference["runs"]) for k in ("phi_j_L", "phi_j_S", "q6_at_phi_j_L")}
        for m in items:
            row = {k: m[k] for k in ("setting", "scene", "kind", "rate_unload", "dt_fraction", "n", "adaptive")}
            row["reference"] = m is reference
            row["seeds"] = len(m["runs"])
            row["particle_steps"] = float(np.mean([r["particle_steps"] for r in m["runs"]])) if m["runs"] else math.nan
            row["core_s"] = float(np.mean([r["core_s"] for r in m["runs"]])) if m["runs"] else math.nan
            for k in ("phi_j_L", "phi_j_S", "q6_at_phi_j_L", "phi_j_L_fine", "phi_j_S_fine"):
                mean, sem, count = _mean_sem(r[k] for r in m["runs"])
                row[k], row[f"{k}_sem"], row[f"{k}_found"] = mean, sem, count
                base = k.replace("_fine", "")
                if base in ref:
                    row[f"{k}_error"] = abs(mean - ref[base][0]) if np.isfinite(mean) else math.nan
            row["two_transitions"] = sum(bool(r["two"]) for r in m["runs"])
            table.append(row)
    return table


def markdown(table: list[dict]) -> str:
    head = (
        "| setting | N | dt | rate_unload | adaptive | seeds | particle-steps | core-s | phi_J^L ± sem | err | "
        "phi_J^S ± sem | err | Q6(phi_J^L) | err |"
    )
    lines = [head, "|" + "---|" * 14]
    for r in table:

        def pm(k, r=r):
            v, s = r[k], r[f"{k}_sem"]
            return "—" if not np.isfinite(v) else (f"{v:.4f} ± {s:.4f}" if np.isfinite(s) else f"{v:.4f}")

        def err(k, r=r):
            v = r.get(f"{k}_error", math.nan)
            return "ref" if r["reference"] else ("—" if not np.isfinite(v) else f"{v:.4f}")

        lines.append(
            f"| {r['setting']} | {r['n']} | t_c/{1 / r['dt_fraction']:.0f} | {r['rate_unload']:.0e} | "
            f"{'yes' if r['adaptive'] else 'no'} | {r['seeds']} | {r['particle_steps']:.3g} | "
            f"{r['core_s']:.0f} | {pm('phi_j_L')} | {err('phi_j_L')} | {pm('phi_j_S')} | {err('phi_j_S')} | "
            f"{pm('q6_at_phi_j_L')} | {err('q6_at_phi_j_L')} |"
        )
    return "\n".join(lines) + "\n"


def plot(table: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in table})
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.2 * len(scenes), 3.8), squeeze=False)
    markers = {"rate": "o", "dt": "s", "n": "^", "adaptive": "*"}
    labels = {"rate": "fixed rate", "dt": "time step", "n": "N", "adaptive": "adaptive unloading"}
    for ax, scene in zip(axes[0], scenes):
        for kind in ("rate", "adaptive", "dt", "n"):
            rows = [r for r in table if r["scene"] == scene and r["kind"] == kind and not r["reference"]]
            rows = [r for r in rows if np.isfinite(r.get("phi_j_L_error", math.nan))]
            if not rows:
                continue
            cost = [r["particle_steps"] for r in rows]
            error = [max(r["phi_j_L_error"], 1e-5) for r in rows]
            sem = [r["phi_j_L_sem"] if np.isfinite(r["phi_j_L_sem"]) else 0 for r in rows]
            ax.errorbar(cost, error, yerr=sem, fmt=markers[kind], label=labels[kind], capsize=2)
        ref = [r for r in table if r["scene"] == scene and r["reference"]]
        if ref:
            ax.axvline(ref[0]["particle_steps"], color="grey", ls=":", lw=1, label="reference cost")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("cost per run (particle-steps)")
        ax.set_ylabel(r"$|\phi_J^L - \phi_J^{L,\mathrm{ref}}|$")
        ax.set_title(scene)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/speed_vs_error", help="folder for the study's stores")
    parser.add_argument("--results", default=str(ROOT / "studies" / "results"), help="folder for table and plot")
    parser.add_argument("--scene", action="append", choices=sorted(SCENES), help="scene (repeatable; default all)")
    parser.add_argument("--kinds", default="rate,dt,n,adaptive", help="which setting kinds to run")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--reduce-only", action="store_true", help="only summarise what the stores hold")
    parser.add_argument("--smoke", action="store_true", help="a tiny monodisperse study that checks the machinery")
    parser.add_argument(
        "--with-reproduction",
        action="store_true",
        help="also run studies/paper_reproduction.py's sweeps on the same cluster",
    )
    args = parser.parse_args(argv)
    if args.smoke:
        SCENES.clear()
        SCENES["smoke"] = Scene("smoke", 1.0, 0.0, (1e-2, 3e-3), 200, (200, 300), 2)

    from sweeps.spec import parse_spec

    out = Path(args.out)
    (out / "stores").mkdir(parents=True, exist_ok=True)
    kinds = set(args.kinds.split(","))
    settings = [s for name in (args.scene or list(SCENES)) for s in settings_for(SCENES[name]) if s.kind in kinds]
    specs = []
    for s in settings:
        store = (out / "stores" / f"{s.name}.zarr").resolve()
        specs.append((s, parse_spec(spec_text(s, s.scene.seeds, store), source=f"<{s.name}>"), store))
    extra = []
    if args.with_reproduction:
        from studies import paper_reproduction

        extra = paper_reproduction.sweeps(Path(args.out).parent / "paper_reproduction")
    if not args.reduce_only:
        from concurrent.futures import ThreadPoolExecutor

        from distributed import Client

        from sweeps.run import make_local_cluster, run_sweep

        def one(item):
            name, spec, store = item
            report = run_sweep(spec, store=store, client=client, progress=False)
            print(f"== {name}: {len(report.computed)} computed, ok={report.ok}", flush=True)

        # all sweeps share the cluster at once, so that both workers stay busy to the end
        jobs = extra + [(s.name, spec, store) for s, spec, store in specs]
        with make_local_cluster(args.workers) as cluster, Client(cluster) as client:
            with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
                list(pool.map(one, jobs))
    measured = [measure(s, store) for s, _, store in specs if store.exists()]
    table = summarise(measured)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    command = "python -m studies.speed_vs_error " + " ".join(argv if argv is not None else sys.argv[1:])
    (results / "speed_vs_error.json").write_text(
        json.dumps({"command": command, "cores": os.cpu_count(), "table": table, "runs": measured}, indent=1)
    )
    (results / "speed_vs_error.md").write_text(f"Command: `{command}` ({os.cpu_count()} cores)\n\n" + markdown(table))
    plot(table, results / "speed_vs_error.png")
    print(markdown(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
