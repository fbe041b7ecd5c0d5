"""The cost model (granjam/cost.py) against measured costs.

    python -m studies.cost_model_check [--skip-default]

1. The default sweep (sweeps/default.toml): each run done here, one after another in this
   process, its CPU time measured (time.process_time: the machine may be shared).
2. delta = 0.15, N = 6000: the 8 runs of the paper reproduction (X_S 0.1, 0.2, 0.4, 0.6,
   2 seeds, default protocol, the phi bounds of the rule then in force), whose summed
   worker time the store's report gives (studies/results/paper_reproduction_report_delta0.15/report.md).
3. The delta = 0.15, N = 3000 run of studies/results/cost_breakdown.json (one process).

Writes studies/results/cost_model_check.json: estimate, measurement, ratio per item.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from granjam.cost import estimate_run  # noqa: E402
from granjam.params import RunParams, furnas_phi_j, furnas_x_star  # noqa: E402

RESULTS = ROOT / "studies" / "results"


def old_default_phi_bounds(delta: float, x_s: float) -> tuple[float, float]:
    """The rule of granjam.params.default_phi_bounds before the pre-scan (the paper reproduction ran with it)."""
    if delta >= 0.5 or x_s <= 0.0 or x_s >= 1.0:
        return 0.60, 0.70
    phi_f = float(furnas_phi_j(x_s))
    phi_0 = max(0.58, phi_f - 0.08)
    phi_max = 0.92 if x_s < furnas_x_star() else min(0.92, phi_f + 0.06)
    return round(phi_0, 3), round(phi_max, 3)


def default_sweep() -> dict:
    from granjam.protocol import run_protocol
    from sweeps.spec import load_spec

    run_protocol(RunParams(n=100, delta=0.73, x_s=0.3, phi_0=0.6, phi_max=0.64, phi_step=0.01, rate_compress=1e-2,
                           rate_load=1e-2, relax_max_time=5.0))  # compile outside the measurement
    rows = []
    for point in load_spec().points():
        est = estimate_run(point.params)
        t0 = time.process_time()
        result = run_protocol(point.params)
        cpu = time.process_time() - t0
        rows.append({"delta": point.delta, "x_s": point.x_s, "seed": point.seed, "estimated_core_s": est.core_s,
                     "measured_cpu_s": cpu, "estimated_steps": est.total_steps, "steps": result.stats["steps"],
                     "relax_time": result.stats["relax_time"]})
        print(f"default sweep delta={point.delta} x_s={point.x_s} seed={point.seed}: estimated {est.core_s:.1f} s, "
              f"measured {cpu:.1f} CPU-s", flush=True)
    est = sum(r["estimated_core_s"] for r in rows)
    cpu = sum(r["measured_cpu_s"] for r in rows)
    return {"what": "default sweep (sweeps/default.toml), runs one after another, CPU time", "runs": rows,
            "estimated_core_s": est, "measured_s": cpu, "ratio": est / cpu}


def paper_reproduction() -> dict:
    report = (RESULTS / "paper_reproduction_report_delta0.15" / "report.md").read_text()
    measured = float(re.search(r"\(([\d.]+) s of single-threaded workers\)", report).group(1))
    est = 0.0
    for x_s in (0.1, 0.2, 0.4, 0.6):
        phi_0, phi_max = old_default_phi_bounds(0.15, x_s)
        for seed in (0, 1):
            est += estimate_run(RunParams(n=6000, delta=0.15, x_s=x_s, seed=seed, phi_0=phi_0, phi_max=phi_max)).core_s
    return {"what": "delta = 0.15, N = 6000, X_S 0.1/0.2/0.4/0.6 x 2 seeds, default protocol (paper reproduction): "
                    "summed worker wall time of 2 workers on the 2-core machine", "estimated_core_s": est,
            "measured_s": measured, "ratio": est / measured, "runs": 8}


def cost_breakdown() -> dict:
    data = json.loads((RESULTS / "cost_breakdown.json").read_text())
    est = estimate_run(RunParams(**data["params"]))
    return {"what": f"cost_breakdown.json run ({data['command']}): wall time of one process under cProfile",
            "estimated_core_s": est.core_s, "measured_s": data["wall_s"], "ratio": est.core_s / data["wall_s"],
            "estimated_steps": est.total_steps, "steps": data["stats"]["steps"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--skip-default", action="store_true", help="do not run the default sweep (items 2-3 only)")
    parser.add_argument("--out", default=str(RESULTS / "cost_model_check.json"))
    args = parser.parse_args(argv)
    out = {"command": "python -m studies.cost_model_check " + " ".join(argv or sys.argv[1:]), "cores": os.cpu_count(),
           "load_average_1min_at_start": os.getloadavg()[0], "items": []}
    if not args.skip_default:
        out["items"].append(default_sweep())
    out["items"] += [paper_reproduction(), cost_breakdown()]
    out["load_average_1min_at_end"] = os.getloadavg()[0]
    Path(args.out).write_text(json.dumps(out, indent=1))
    for item in out["items"]:
        print(f"{item['what']}: estimated {item['estimated_core_s']:.1f} core-s, measured {item['measured_s']:.1f} s, "
              f"ratio {item['ratio']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
