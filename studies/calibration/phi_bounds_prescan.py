"""Coarse pre-scan of where the transitions lie, over (delta, X_S): the data behind
`granjam.params.default_phi_bounds` (docs/design.md "Jamming diagram").

    python studies/calibration/phi_bounds_prescan.py [--workers 2] [--out studies/results/phi_bounds_prescan.json]
    python studies/calibration/phi_bounds_prescan.py --derive   # the rule's node table from the committed records

One cheap protocol run per (delta, X_S) (N = 500, seed 0, compression 1e-2, loading
1e-3, unloading 1e-4: 3x faster than the default protocol, which moves phi_J down by a
few 1e-3) over a wide fixed range (phi 0.55 ... 0.92 for delta <= 0.41, ... 0.80 above),
so that the range brackets every transition. Per run it records phi_J^L, phi_J^S
(`find_phi_j`), the unloading curves of the fraction of each species in contact, and the
two points the bounds rule needs:

- phi_unjammed: the highest phi at and below which every species present has at most
  10 % of its particles in contact (the packing is unjammed there);
- phi_jammed: the lowest phi at and above which every species present has at least
  half of its particles in contact (jammed there).

`--derive` turns the records into the node table of `default_phi_bounds`, the package
data file granjam/data/phi_bounds.json (--data-out) that granjam.params.BOUNDS_* read:
phi_0 = phi_unjammed - MARGIN_LO and phi_max = min(PHI_MAX_CAP, phi_jammed + MARGIN_HI)
per node, and phi_max = PHI_MAX_CAP at nodes with a second line (two transitions, or a
jamming range wider than 0.03: the small particles' step is the rate-sensitive one). Nodes
the scan could not run at N <= 1000 (too few large particles for the
minimum image) come from the N = 6000 default-protocol runs of
studies/results/paper_reproduction.json (phi_J^L - 0.005, max(phi_J^L, phi_J^S) + 0.005;
where both exist, the lower phi_unjammed and the higher phi_jammed are taken) or, where
there are none, linearly in X_S between the measured nodes of the same delta; X_S = 0 and
1 (one species) take the monodisperse values (delta = 1).

Writes the JSON as it goes (runs finished so far), with the command, wall and CPU time
(CPU time of the worker process: the cost on a machine shared with other jobs).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from granjam import calibration

ROOT = Path(__file__).resolve().parents[2]
#: the package data file the node table goes to (granjam.params.BOUNDS_* read it)
DATA_OUT = ROOT / "granjam" / "data" / "phi_bounds.json"
DESCRIPTION = ("Nodes of the default phi bounds (granjam.params.default_phi_bounds, bilinear between them): "
               "phi_0 and phi_max (packing fractions) per (delta, x_s), rows delta, columns x_s; "
               "phi_0 = phi_unjammed - margin_lo, phi_max = min(phi_max_cap, phi_jammed + margin_hi), "
               "phi_max_cap where a second line was seen (second_line); source names each node's measurement")

DELTAS = (0.15, 0.2, 0.25, 0.3, 0.41, 0.5, 0.73, 1.0)
X_S = (0.05, 0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 0.9)
N = 500
#: particle numbers tried in turn where N = 500 gives a box below the minimum-image limit
#: (few large particles); a point that needs more is skipped and listed (the rule uses the
#: N = 6000 runs of studies/results/paper_reproduction.json there)
N_LARGER = (1000,)
RATES = {"rate_compress": 1e-2, "rate_load": 1e-3, "rate_unload": 1e-4}
PHI_STEP = 0.002
#: a species counts as jammed at a sample with at least this fraction of it in contact ...
JAMMED_FRACTION = 0.5
#: ... and as unjammed with at most this fraction
UNJAMMED_FRACTION = 0.1


#: margins of the rule: below, for faster protocols (phi_J 0.007-0.015 lower at 3x the
#: unloading rate, docs/studies/speed-vs-error.md) and the seed scatter (+-0.012 at
#: delta = 0.15, X_S = 0.1, N = 6000); above, for slower ones (phi_J^S rose by 0.05 from
#: rate 1e-3 to 3e-5 at delta = 0.15, X_S = 0.1) and the scatter
MARGIN_LO = 0.04
MARGIN_HI = 0.05
#: highest phi_max: the loading branch's overlaps grow with phi_max - phi_J (0.92 is the
#: old rule's value below X*_S, run without overlap failures at delta = 0.15)
PHI_MAX_CAP = 0.92
RULE_X_S = (0.0,) + X_S + (1.0,)
#: a jamming range (phi_jammed - phi_unjammed) wider than this marks a second line
SECOND_LINE_WIDTH = 0.03


def scan_range(delta: float) -> tuple[float, float]:
    return (0.55, 0.92) if delta <= 0.41 else (0.55, 0.80)


def scan_params(delta: float, x_s: float):
    """RunParams of the point at the smallest particle number that is valid, or None."""
    from granjam.params import ParameterError, RunParams

    phi_0, phi_max = scan_range(delta)
    for n in (N,) + N_LARGER:
        try:
            return RunParams(n=n, delta=delta, x_s=x_s, seed=0, phi_0=phi_0, phi_max=phi_max, phi_step=PHI_STEP,
                             keep_every=0.05, **RATES)
        except ParameterError as err:
            if err.field != "n":
                raise
    return None


def one_run(delta: float, x_s: float) -> dict:
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    import numpy as np

    from granjam.analysis.jamming import find_phi_j
    from granjam.protocol import run_protocol

    params = scan_params(delta, x_s)
    n_total = params.n
    t0, c0 = time.perf_counter(), time.process_time()
    result = run_protocol(params)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n_large, n_small = params.counts
    unload = result.series.sel(branch="unload")
    phi = unload.phi.values
    present = {name: count / n_total for name, count in (("L", n_large), ("S", n_small)) if count > 0}
    fractions = {name: unload[f"n_{name}"].values / share for name, share in present.items()}
    jd = find_phi_j(phi, unload.n_L.values, unload.n_S.values, share_large=max(n_large, 1) / n_total,
                    share_small=max(n_small, 1) / n_total)
    jammed = np.all([f >= JAMMED_FRACTION for f in fractions.values()], axis=0)
    unjammed = np.all([f <= UNJAMMED_FRACTION for f in fractions.values()], axis=0)
    # phi increasing: lowest phi with every sample at and above jammed; highest with every one at and below unjammed
    above = np.flip(np.logical_and.accumulate(np.flip(jammed)))
    below = np.logical_and.accumulate(unjammed)
    phi_jammed = float(phi[above][0]) if above.any() else None
    phi_unjammed = float(phi[below][-1]) if below.any() else None
    every = 5
    return {
        "delta": delta, "x_s": x_s, "n": n_total, "n_large": n_large, "n_small": n_small,
        "params": params.to_dict(), "wall_s": wall, "cpu_s": cpu, "stats": result.stats,
        "phi_j_L": jd.phi_j_L if jd.found_L else None, "phi_j_S": jd.phi_j_S if jd.found_S else None,
        "two_transitions": jd.two_transitions, "reason_L": jd.reason_L, "reason_S": jd.reason_S,
        "phi_jammed": phi_jammed, "phi_unjammed": phi_unjammed,
        "starts_jammed": bool(jammed[-1]), "ends_unjammed": bool(unjammed[0]),
        "curve": {"phi": phi[::every].round(4).tolist(),
                  **{f"frac_{k}": v[::every].round(4).tolist() for k, v in fractions.items()}},
    }


def derive(scan: dict, paper: dict) -> dict:
    """The rule's node table {delta, x_s, phi_0, phi_max, source} from the scan and the paper reproduction."""
    import numpy as np

    runs = {(r["delta"], r["x_s"]): r for r in scan["runs"]}
    repro = {(r["delta"], r["x_s"]): r for r in paper["rows"]}
    mono = runs[(1.0, 0.5)]
    lo = np.full((len(DELTAS), len(RULE_X_S)), np.nan)
    hi = np.full_like(lo, np.nan)
    source = [["" for _ in RULE_X_S] for _ in DELTAS]
    for i, d in enumerate(DELTAS):
        for j, x in enumerate(RULE_X_S):
            r = mono if (d == 1.0 or x in (0.0, 1.0)) else runs.get((d, x))
            found = []
            if r is not None and r["phi_unjammed"] is not None and r["phi_jammed"] is not None:
                lo[i, j], hi[i, j] = r["phi_unjammed"], r["phi_jammed"]
                found.append("scan (monodisperse)" if r is mono else f"scan, N = {r.get('n', N)}")
            if (d, x) in repro:  # both where both exist: the lower phi_unjammed, the higher phi_jammed
                row = repro[(d, x)]
                rlo = row["phi_j_L_mean"] - 0.005
                rhi = max(row["phi_j_L_mean"], row["phi_j_S_mean"]) + 0.005
                lo[i, j] = np.fmin(lo[i, j], rlo)
                hi[i, j] = np.fmax(hi[i, j], rhi)
                found.append("paper_reproduction.json (N = 6000, default protocol)")
            source[i][j] = " + ".join(found)
    for i in range(len(DELTAS)):  # gaps: linear in X_S between measured nodes of the same delta
        known = [j for j in range(len(RULE_X_S)) if np.isfinite(lo[i, j])]
        for j, x in enumerate(RULE_X_S):
            if np.isfinite(lo[i, j]):
                continue
            a, b = max(k for k in known if k < j), min(k for k in known if k > j)
            w = (x - RULE_X_S[a]) / (RULE_X_S[b] - RULE_X_S[a])
            lo[i, j] = (1 - w) * lo[i, a] + w * lo[i, b]
            hi[i, j] = (1 - w) * hi[i, a] + w * hi[i, b]
            source[i][j] = f"interpolated in X_S ({RULE_X_S[a]}, {RULE_X_S[b]})"
    phi_0 = np.floor((lo - MARGIN_LO) * 1000 + 1e-9) / 1000
    phi_max = np.minimum(PHI_MAX_CAP, np.ceil((hi + MARGIN_HI) * 1000 - 1e-9) / 1000)
    second = second_line_nodes(runs, repro, lo, hi)
    phi_max = np.where(second, PHI_MAX_CAP, phi_max)
    phi_max = np.maximum(phi_max, phi_0 + 0.06)
    return {"delta": list(DELTAS), "x_s": list(RULE_X_S), "second_line": second.tolist(),
            "phi_unjammed": lo.round(4).tolist(),
            "phi_jammed": hi.round(4).tolist(), "phi_0": phi_0.round(3).tolist(), "phi_max": phi_max.round(3).tolist(),
            "source": source, "margin_lo": MARGIN_LO, "margin_hi": MARGIN_HI, "phi_max_cap": PHI_MAX_CAP}


def second_line_nodes(runs: dict, repro: dict, lo, hi):
    """Nodes where the small particles jam apart (second line): two transitions in the scan or
    the paper reproduction, or a jamming range phi_jammed - phi_unjammed wider than
    SECOND_LINE_WIDTH. There phi_max is PHI_MAX_CAP: the second transition is the
    protocol-sensitive one (docs/studies/speed-vs-error.md: +0.05 from rate 1e-3 to 3e-5 at
    delta = 0.15, X_S = 0.1; the paper reports 0.871 there)."""
    import numpy as np

    out = np.zeros(lo.shape, dtype=bool)
    for i, d in enumerate(DELTAS):
        for j, x in enumerate(RULE_X_S):
            r, row = runs.get((d, x)), repro.get((d, x))
            two = bool(r and r["two_transitions"]) or bool(row and row["two_fraction"] > 0.5)
            out[i, j] = two or (hi[i, j] - lo[i, j] > SECOND_LINE_WIDTH)
    return out


def write_package_data(scan: dict, paper: dict, record: dict, command: str, out: Path = DATA_OUT) -> dict:
    """Write the package data file of the node table `derive(scan, paper)`.

    Parameters
    ----------
    scan, paper : dict
        The pre-scan record and the paper reproduction's (see `derive`).
    record : dict
        {"file": the records' paths, "commands": the commands that measured them}.
    command : str
        The command writing the file.
    out : Path
        Where (default: the package's own, DATA_OUT).

    Returns
    -------
    dict
        The document written.
    """
    return calibration.write(out, "phi_bounds", derive(scan, paper), command=command, description=DESCRIPTION,
                             record=record)


def main_derive(scan_file: str, paper_file: str, data_out: Path, command: str) -> int:
    scan = json.loads(Path(scan_file).read_text())
    paper = json.loads(Path(paper_file).read_text())
    record = {"file": [scan_file, paper_file], "commands": [scan["command"]]}
    document = write_package_data(scan, paper, record, command, data_out)
    for name in ("phi_0", "phi_max"):
        print(f"{name}:\n" + "".join("  " + ", ".join(f"{v:.3f}" for v in row) + "\n"
                                     for row in document["values"][name]), end="")
    print(f"wrote {data_out}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="studies/results/phi_bounds_prescan.json",
                        help="the pre-scan's record (default %(default)s, from the repository root)")
    parser.add_argument("--paper", default="studies/results/paper_reproduction.json",
                        help="--derive: the paper reproduction's record (default %(default)s)")
    parser.add_argument("--data-out", type=Path, default=DATA_OUT, help="--derive: the package data file")
    parser.add_argument("--derive", action="store_true",
                        help="only derive the rule's node table from --out and --paper into --data-out")
    args = parser.parse_args(argv)
    if args.derive:
        command = " ".join(["python", "studies/calibration/phi_bounds_prescan.py",
                            *(argv if argv is not None else sys.argv[1:])])
        return main_derive(args.out, args.paper, args.data_out, command)
    points = [(d, x) for d in DELTAS for x in (X_S if d < 1.0 else (0.5,))]
    # the expensive (small delta) runs first, so the pool's tail is short
    points.sort(key=lambda p: p[0])
    skipped = [{"delta": d, "x_s": x, "reason": f"N = {N_LARGER[-1]} gives a box below the minimum-image limit"}
               for d, x in points if scan_params(d, x) is None]
    points = [p for p in points if scan_params(*p) is not None]
    previous = []
    if Path(args.out).exists():  # resume: keep the runs of an earlier, interrupted invocation
        old = json.loads(Path(args.out).read_text())
        if old.get("rates", {k: old.get(k) for k in RATES}) == RATES and old.get("phi_step") == PHI_STEP:
            previous = old["runs"]
    have = {(r["delta"], r["x_s"]) for r in previous}
    out = {"command": "python studies/calibration/phi_bounds_prescan.py " + " ".join(argv or sys.argv[1:]),
           "cores": os.cpu_count(), "workers": args.workers, "n": N, "seed": 0, "phi_step": PHI_STEP, "rates": RATES,
           "jammed_fraction": JAMMED_FRACTION, "unjammed_fraction": UNJAMMED_FRACTION,
           "skipped": skipped, "runs": previous}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        futures = {pool.submit(one_run, d, x): (d, x) for d, x in points if (d, x) not in have}
        for future in as_completed(futures):
            row = future.result()
            out["runs"].append(row)
            out["runs"].sort(key=lambda r: (r["delta"], r["x_s"]))
            out["wall_s"] = time.perf_counter() - t0
            out["core_s"] = sum(r["cpu_s"] for r in out["runs"] if "cpu_s" in r)
            Path(args.out).write_text(json.dumps(out, indent=1))
            print(f"delta={row['delta']:<5} x_s={row['x_s']:<4} phi_J^L={row['phi_j_L']} phi_J^S={row['phi_j_S']} "
                  f"jammed>={row['phi_jammed']} unjammed<={row['phi_unjammed']}  {row['wall_s']:.1f} s", flush=True)
    print(f"{len(out['runs'])} runs, {out['core_s'] / 60:.1f} core-minutes, wall {out['wall_s'] / 60:.1f} min; "
          f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
