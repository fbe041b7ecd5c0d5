"""The paper's jamming densities with the default protocol, beside the paper's values.

    python -m studies.paper_reproduction [--out results/paper_reproduction] [--reduce-only]

Two sweeps through the sweep service (one store per size ratio): delta = 0.73 and
delta = 0.15 at X_S = 0.1, 0.2, 0.4, 0.6, N = 6000, every other parameter the default
protocol (granjam.params.RunParams). Writes studies/results/paper_reproduction.{json,md}:
phi_J^L, phi_J^S (mean +- std over seeds, grid and sub-grid), two transitions, and the
paper's values (Figs. 13-14 captions, section 3).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: phi_J quoted by the paper (captions of Figs. 13 and 14): (phi_J^L, phi_J^S); one value
#: where both species jam together
PAPER = {
    (0.73, 0.1): (0.647, 0.647), (0.73, 0.2): (0.653, 0.653), (0.73, 0.4): (0.655, 0.655), (0.73, 0.6): (0.653, 0.653),
    (0.15, 0.1): (0.717, 0.871), (0.15, 0.2): (0.804, 0.820), (0.15, 0.4): (0.769, 0.769), (0.15, 0.6): (0.726, 0.726),
}
X_S = (0.1, 0.2, 0.4, 0.6)
SEEDS = {0.73: 3, 0.15: 2}  # delta = 0.15 at N = 6000 costs ~40x delta = 0.73 (10 min per run here)
N = 6000


def spec_text(delta: float, store: Path) -> str:
    return (f'[sweep]\nname = "paper-delta{delta}"\nstore = "{store}"\ncheckpoint_interval_s = 120.0\n\n'
            f"[grid]\ndelta = [{delta}]\nx_s = {list(X_S)}\nseeds = {SEEDS[delta]}\n\n[run]\nn = {N}\n")


def sweeps(out: Path) -> list:
    """[(name, SweepSpec, store)] of the two studies."""
    from sweeps.spec import parse_spec

    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for delta in SEEDS:
        store = (out / f"delta{delta}.zarr").resolve()
        jobs.append((f"paper-delta{delta}", parse_spec(spec_text(delta, store), source=f"<paper {delta}>"), store))
    return jobs


def table(jobs) -> list[dict]:
    import sweeps as sw
    from sweeps.reductions import jamming_lines
    from sweeps.report import load_fine

    rows = []
    for _, _, store in jobs:
        if not store.exists():
            continue
        ds = sw.open_results(store)
        jam = jamming_lines(ds, n=N)
        jam = jamming_lines(ds, n=N, fine=load_fine(store, jam))
        for delta in jam.delta.values:
            for x_s in jam.x_s.values:
                cell = jam.sel(delta=delta, x_s=x_s)
                paper = PAPER.get((round(float(delta), 2), round(float(x_s), 2)), (math.nan, math.nan))
                row = {"delta": float(delta), "x_s": float(x_s), "paper_phi_j_L": paper[0], "paper_phi_j_S": paper[1]}
                for name in ("phi_j_L_mean", "phi_j_L_std", "phi_j_L_count", "phi_j_S_mean", "phi_j_S_std",
                             "phi_j_S_count", "two_fraction", "n_done", "phi_j_L_fine_mean", "phi_j_S_fine_mean",
                             "fine_resolution_mean"):
                    if name in cell:
                        row[name] = float(cell[name].values)
                rows.append(row)
    return rows


def markdown(rows) -> str:
    lines = [
        "| δ | X_S | runs | φ_J^L (granjam) | sub-grid | φ_J^L (paper) | φ_J^S (granjam) | sub-grid | φ_J^S (paper) "
        "| two transitions |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:

        def pm(k, r=r):
            m, s = r.get(f"{k}_mean", math.nan), r.get(f"{k}_std", math.nan)
            if not np.isfinite(m):
                return "not found"
            return f"{m:.4f} ± {s:.4f}" if np.isfinite(s) else f"{m:.4f}"

        def fine(k, r=r):
            v = r.get(f"{k}_fine_mean", math.nan)
            return "—" if not np.isfinite(v) else f"{v:.4f}"

        lines.append(
            f"| {r['delta']} | {r['x_s']} | {r.get('n_done', 0):.0f} | {pm('phi_j_L')} | {fine('phi_j_L')} | "
            f"{r['paper_phi_j_L']} | {pm('phi_j_S')} | {fine('phi_j_S')} | {r['paper_phi_j_S']} | "
            f"{r.get('two_fraction', math.nan):.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results/paper_reproduction")
    parser.add_argument("--results", default=str(ROOT / "studies" / "results"))
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--reduce-only", action="store_true")
    args = parser.parse_args(argv)
    jobs = sweeps(Path(args.out))
    if not args.reduce_only:
        from sweeps.run import run_sweep

        for _name, spec, store in jobs:
            run_sweep(spec, store=store, workers=args.workers, progress=False)
    rows = table(jobs)
    command = "python -m studies.paper_reproduction " + " ".join(argv if argv is not None else sys.argv[1:])
    results = Path(args.results)
    (results / "paper_reproduction.json").write_text(
        json.dumps({"command": command, "cores": os.cpu_count(), "n": N, "rows": rows}, indent=1)
    )
    (results / "paper_reproduction.md").write_text(f"Command: `{command}`; N = {N}\n\n" + markdown(rows))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
