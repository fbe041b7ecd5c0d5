"""The dry-run's CPU estimate against the measured CPU time of a sweep's done runs.

    python -m studies.estimate_check SPEC STORE [--out FILE]

For each run of SPEC that STORE holds as done, X_S refinement points included (the store's
refinement.json): granjam.cost.estimate_run's CPU seconds (what `python -m sweeps.run SPEC
--dry-run` prints per run, with the calibration in granjam/data; none where the model has no
calibration near the run) against the run's own `cpu_s` (its thread's CPU time, compilation
apart) from its status.json, and the ratio; and the totals. Writes FILE (default
studies/results/estimate_check_<spec name>.json) with the command, the code version and the
machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
from pathlib import Path

from granjam.cost import CostModelError, estimate_run
from granjam.provenance import code_version
from sweeps import store as _store
from sweeps.refine import read_refinement, with_added
from sweeps.spec import load_spec

RESULTS = Path(__file__).resolve().parent / "results"


def check(spec_path: str, store_path: str) -> dict:
    """Estimate against measurement for every done run of the spec in the store.

    Parameters
    ----------
    spec_path : str
        The sweep spec (TOML) whose runs are compared.
    store_path : str
        The store holding them.

    Returns
    -------
    dict
        {"runs": [{run_id, delta, x_s, seed, n, protocol, estimate_cpu_s, cpu_s, wall_s, ratio}],
        "median_ratio", "worst_ratio", "total"}: ratio = estimate / measured (estimate_cpu_s and
        ratio None where the model has no calibration); total = {"runs", "cpu_h" (all done runs),
        "runs_with_model", "estimate_cpu_h", "measured_cpu_h" (those runs)}.
    """
    spec = load_spec(spec_path)
    added = (read_refinement(Path(store_path)) or {}).get("added", [])
    if added:
        spec = with_added(spec, added)
    records = _store.run_records(store_path)
    rows = []
    for point in spec.points():
        record = records.get(point.run_id)
        if not record or record.get("status") != "done" or record.get("cpu_s") is None:
            continue
        try:
            estimate = estimate_run(point.params).core_s
        except CostModelError:  # no calibration near this (delta, X_S): the dry-run says so too
            estimate = None
        rows.append({"run_id": point.run_id, "delta": point.params.delta, "x_s": point.params.x_s,
                     "seed": point.params.seed, "n": point.params.n, "protocol": point.params.protocol,
                     "estimate_cpu_s": None if estimate is None else round(estimate, 1),
                     "cpu_s": round(record["cpu_s"], 1), "wall_s": round(record["wall_s"], 1),
                     "ratio": None if estimate is None else round(estimate / record["cpu_s"], 3)})
    modelled = [r for r in rows if r["ratio"] is not None]
    ratios = [r["ratio"] for r in modelled]
    worst = max(ratios, key=lambda r: max(r, 1.0 / r)) if ratios else None
    total = {"runs": len(rows), "cpu_h": round(sum(r["cpu_s"] for r in rows) / 3600.0, 4),
             "runs_with_model": len(modelled),
             "estimate_cpu_h": round(sum(r["estimate_cpu_s"] for r in modelled) / 3600.0, 4),
             "measured_cpu_h": round(sum(r["cpu_s"] for r in modelled) / 3600.0, 4)}
    return {"runs": rows, "median_ratio": round(statistics.median(ratios), 3) if ratios else None,
            "worst_ratio": worst, "total": total}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("spec")
    parser.add_argument("store")
    parser.add_argument("--out", default=None)
    parser.add_argument("--load", default=None,
                        help="what else ran on the machine while the runs ran (recorded as given)")
    args = parser.parse_args(argv)
    result = check(args.spec, args.store)
    name = load_spec(args.spec).name
    out = Path(args.out) if args.out else RESULTS / f"estimate_check_{name}.json"
    document = {"command": f"python -m studies.estimate_check {args.spec} STORE",
                "code_version": code_version(), "machine": platform.machine(), "cores": os.cpu_count(),
                "load_during_runs": args.load, **result}
    out.write_text(json.dumps(document, indent=1) + "\n")
    for row in result["runs"]:
        estimate = "no model" if row["estimate_cpu_s"] is None else f"{row['estimate_cpu_s']} CPU-s"
        print(f"delta {row['delta']} x_s {row['x_s']} seed {row['seed']} N {row['n']}: estimate "
              f"{estimate}, measured {row['cpu_s']} CPU-s, ratio {row['ratio']}")
    t = result["total"]
    print(f"wrote {out.name}: {t['runs']} done runs, {t['cpu_h']:.3f} CPU-hours; the {t['runs_with_model']} with a "
          f"cost model: estimate {t['estimate_cpu_h']:.3f} against {t['measured_cpu_h']:.3f} CPU-hours measured; "
          f"median ratio {result['median_ratio']}, worst {result['worst_ratio']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
