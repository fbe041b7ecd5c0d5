"""Minimiser path dependence at delta = 0.15, X_S = 0.2, N = 1000 and 2000 (issue 32's first piece).

    python -m studies.path_dependence run --base DIR                    # every piece; resumes
    python -m studies.path_dependence run --base DIR --pieces pd_seeds --hours 2
    python -m studies.path_dependence reduce --base DIR                 # tables from whatever is done

A probe of FIRE near phi_J found that minimising one start state with its particles in
another array order reaches another minimum, so minimiser settings can only be compared over
ensembles. The pieces (sweep specs under sweeps/specs/path_dependence/, one store each under
DIR/results/path_dependence/), all quasistatic_unload at delta = 0.15, X_S = 0.2, N = 1000
unless named:

  pd_seeds          seeds 0..7, order_seed 0, fire_force_tol 1e-6;
  pd_order_1 .. 8   seed 0 with order_seed k (the same start state, the engine's particle order moved);
  pd_tol1e-4        seeds 0..7 at fire_force_tol 1e-4;
  pd_n2000_seeds, pd_n2000_tol1e-4
                    the same two ensembles at N = 2000.

`run` runs the pieces through the sweep service (`python -m sweeps.run SPEC --order cheapest`
from DIR, each piece's output in DIR/results/path_dependence/PIECE.log): an 8-seed piece alone
with --workers W (default 2), the one-run pd_order_k pieces --parallel P at a time (default 2),
each as its own `sweeps.run SPEC --workers 1`. It prints one line per piece started and
finished. Running the same command again computes only what is missing (the sweep service
skips done runs; running ones resume from their last checkpoint). --hours H stops the whole
command after H hours (SIGTERM to the sweeps, which take it as a first Ctrl-C); Ctrl-C or
`kill PID` of this runner stops it the same way. Exit codes as the sweep's: 0 every piece
done, 130 stopped (time box or interrupt) before that, otherwise the first nonzero exit of a
piece (1 some runs failed, 2 bad input, 3 store conflict, ...).

`reduce` reads every piece's store found under DIR and the ledger records already committed in
--out (default studies/results/path_dependence.json; a run in both must agree on its
deterministic values, studies.ledger, else exit 3 and nothing is written), and writes --out
(command, code version, cores, the per-run records as a checksummed ledger, the summary) and
the Markdown tables beside it (path_dependence.md). The ensembles:

  seeds     pd_seeds (seeds 0..7, order_seed 0);
  orders    seed 0 with order_seed 0 (pd_seeds) and 1..8 (pd_order_1..8): 9 runs;
  tol1e-4   pd_tol1e-4 (seeds 0..7);
  seeds_n2000, tol1e-4_n2000   pd_n2000_seeds, pd_n2000_tol1e-4 (seeds 0..7, N = 2000).

Per ensemble and quantity (phi_J^L, phi_J^S sub-grid and grid, the two-transition fraction,
FIRE steps, particle-steps and CPU seconds per run): n, mean, standard deviation (ddof = 1)
and standard error; a phi_J a run did not find (found_L / found_S false) is left out of that
quantity and counted. Then the order-shuffle standard deviation over the seed standard
deviation, and per N tol1e-4 minus tol1e-6 (seeds, seeds_n2000): the difference of the means +- its standard
error sqrt(se_1^2 + se_2^2), the difference in units of it, and the ratio of the means of the
costs.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np

from studies import pieces as pieces_runner
from studies.pieces import store_path

ROOT = Path(__file__).resolve().parents[1]

SPECS = ROOT / "sweeps" / "specs" / "path_dependence"  # --specs DIR replaces it
SEEDS, TOL = "pd_seeds", "pd_tol1e-4"
ORDERS = tuple(f"pd_order_{k}" for k in range(1, 9))
SEEDS_N2000, TOL_N2000 = "pd_n2000_seeds", "pd_n2000_tol1e-4"
PIECES = (SEEDS, *ORDERS, TOL, SEEDS_N2000, TOL_N2000)  # the order worth running them in
DEFAULT_OUT = ROOT / "studies" / "results" / "path_dependence.json"

#: what each ensemble is made of (`ensembles`)
ENSEMBLES = {
    "seeds": "pd_seeds: seeds 0..7, order_seed 0, fire_force_tol 1e-6",
    "orders": "seed 0: order_seed 0 (pd_seeds) and order_seed 1..8 (pd_order_1..8)",
    "tol1e-4": "pd_tol1e-4: seeds 0..7, order_seed 0, fire_force_tol 1e-4",
    "seeds_n2000": "pd_n2000_seeds: N = 2000, seeds 0..7, order_seed 0, fire_force_tol 1e-6",
    "tol1e-4_n2000": "pd_n2000_tol1e-4: N = 2000, seeds 0..7, order_seed 0, fire_force_tol 1e-4",
}
#: the tolerance comparisons: summary key -> (N, the 1e-4 ensemble, the 1e-6 ensemble)
TOL_COMPARISONS = {"tol1e-4_minus_tol1e-6": (1000, "tol1e-4", "seeds"),
                   "tol1e-4_minus_tol1e-6_n2000": (2000, "tol1e-4_n2000", "seeds_n2000")}

#: (record key, found flag that must be true for the value to count, label); the cost
#: quantities last. A run without the key (fire_steps, cpu_s of older records) is left out.
QUANTITIES = (
    ("phi_j_L_fine", "found_L", "φ_J^L (sub-grid)"),
    ("phi_j_S_fine", "found_S", "φ_J^S (sub-grid)"),
    ("phi_j_L", "found_L", "φ_J^L (grid)"),
    ("phi_j_S", "found_S", "φ_J^S (grid)"),
    ("two_transitions", None, "two-transition fraction"),
    ("fire_steps", None, "FIRE steps / run"),
    ("particle_steps", None, "particle-steps / run"),
    ("cpu_s", None, "CPU s / run"),
)
PHI = tuple(key for key, *_ in QUANTITIES if key.startswith("phi_j"))
COSTS = ("fire_steps", "particle_steps", "cpu_s")
#: quasi-static counts of a run's status record that the ledger keeps beside jamming_records' values
RECORD_COUNTS = ("fire_steps", "minimizations")


def pieces() -> list[str]:
    """The spec names of the study under SPECS: PIECES' in their order, then any other spec there."""
    found = sorted(p.stem for p in SPECS.glob("*.toml"))
    return [name for name in PIECES if name in found] + [name for name in found if name not in PIECES]


def load(name: str):
    from sweeps.spec import load_spec

    return load_spec(SPECS / f"{name}.toml")


# ---------------------------------------------------------------------------------------------- run


def sweep_command(name: str, workers: int) -> list[str]:
    """The sweep of one piece (tests replace it)."""
    return pieces_runner.sweep_command(SPECS / f"{name}.toml", workers)


def plan(names: list[str], workers: int, parallel: int) -> list[tuple[str, int, int]]:
    """studies.pieces.plan of these pieces."""
    return pieces_runner.plan({name: len(load(name)) for name in names}, workers, parallel)


def run_pieces(names: list[str], base: Path, hours: float | None, workers: int = 2, parallel: int = 2,
               poll_s: float = 1.0) -> int:
    """studies.pieces.run_pieces of this study's pieces (exit 0, 130 or a piece's first nonzero)."""
    return pieces_runner.run_pieces(names, base, hours, load=load, command=lambda n, w: sweep_command(n, w),
                                    workers=workers, parallel=parallel, poll_s=poll_s, label="path_dependence")


# ------------------------------------------------------------------------------------------- reduce


def piece_runs(name: str, base: Path) -> list[dict]:
    """The ledger records (studies.ledger.jamming_records) of a piece's done runs, with the
    quasi-static FIRE counts of their status records (RECORD_COUNTS) where recorded; none if
    its store is not under `base`."""
    import sweeps
    from studies.ledger import jamming_records

    path = store_path(load(name), base)
    records = jamming_records(path, name)
    if records:
        status = sweeps.run_records(path)
        for record in records:
            for key in RECORD_COUNTS:
                value = status.get(record["run_id"], {}).get(key)
                if value is not None:
                    record[key] = float(value)
    return records


def ensembles(runs: list[dict]) -> dict[str, list[dict]]:
    """{ensemble: its records} (ENSEMBLES) from the ledger's records of every piece."""
    seeds = sorted((r for r in runs if r["piece"] == SEEDS), key=lambda r: r["seed"])
    orders = [r for r in seeds if r["seed"] == 0] + sorted(
        (r for r in runs if r["piece"] in ORDERS and r["seed"] == 0), key=lambda r: ORDERS.index(r["piece"])
    )
    def piece(name):
        return sorted((r for r in runs if r["piece"] == name), key=lambda r: r["seed"])

    return {"seeds": seeds, "orders": orders, "tol1e-4": piece(TOL), "seeds_n2000": piece(SEEDS_N2000),
            "tol1e-4_n2000": piece(TOL_N2000)}


def statistics(values) -> dict:
    """n, mean, std (ddof = 1), sem = std / sqrt(n) of the finite values (NaN where undefined)."""
    values = np.asarray([float(v) for v in values], dtype=float)
    values = values[np.isfinite(values)]
    n = int(values.size)
    mean = float(values.mean()) if n else math.nan
    std = float(values.std(ddof=1)) if n > 1 else math.nan
    return {"n": n, "mean": mean, "std": std, "sem": std / math.sqrt(n) if n > 1 else math.nan}


def quantity_values(records: list[dict], key: str, found: str | None) -> tuple[list[float], int]:
    """(the values of `key` that count, how many records were left out: not found, not recorded)."""
    values = [float(r[key]) for r in records
              if (found is None or r.get(found)) and r.get(key) is not None and np.isfinite(float(r[key]))]
    return values, len(records) - len(values)


def ensemble_summary(records: list[dict]) -> dict:
    """{quantity: statistics + left_out} of one ensemble's records."""
    out = {}
    for key, found, _ in QUANTITIES:
        values, left_out = quantity_values(records, key, found)
        out[key] = {**statistics(values), "left_out": left_out}
    return out


def _ratio(a: float, b: float) -> float:
    return a / b if np.isfinite(a) and np.isfinite(b) and b != 0 else math.nan


def spread_ratio(orders: dict, seeds: dict) -> dict:
    """Per phi_J quantity: the order-shuffle standard deviation over the seed standard deviation."""
    return {
        key: {"std_orders": orders[key]["std"], "n_orders": orders[key]["n"], "std_seeds": seeds[key]["std"],
              "n_seeds": seeds[key]["n"], "ratio": _ratio(orders[key]["std"], seeds[key]["std"])}
        for key in PHI
    }


def difference(a: dict, b: dict) -> dict:
    """Per quantity, ensemble a minus ensemble b: the difference of the means, its standard error
    sqrt(sem_a^2 + sem_b^2), the difference over it (z) and, for the costs, the ratio of the means."""
    out = {}
    for key, *_ in QUANTITIES:
        diff = a[key]["mean"] - b[key]["mean"]
        se = math.sqrt(a[key]["sem"] ** 2 + b[key]["sem"] ** 2)
        out[key] = {"mean_a": a[key]["mean"], "n_a": a[key]["n"], "mean_b": b[key]["mean"], "n_b": b[key]["n"],
                    "difference": diff, "se": se, "z": _ratio(diff, se)}
        if key in COSTS:
            out[key]["ratio_of_means"] = _ratio(a[key]["mean"], b[key]["mean"])
    return out


def summary(runs: list[dict]) -> dict:
    groups = ensembles(runs)
    per = {name: ensemble_summary(records) for name, records in groups.items()}
    return {
        "ensembles": {name: {"definition": ENSEMBLES[name], "runs": len(groups[name]),
                             "run_ids": [r["run_id"] for r in groups[name]], "quantities": per[name]}
                      for name in groups},
        "orders_over_seeds_std": spread_ratio(per["orders"], per["seeds"]),
        **{key: {"n": n, **difference(per[loose], per[tight])} for key, (n, loose, tight) in TOL_COMPARISONS.items()},
    }


def _num(value, digits: str = ".4g") -> str:
    return "—" if value is None or not np.isfinite(value) else f"{value:{digits}}"


def _mean_format(key: str) -> str:
    return ".5f" if key.startswith("phi_j") else ".4g"


def markdown(document: dict, done: dict) -> str:
    s = document["summary"]
    labels = {key: label for key, _, label in QUANTITIES}
    lines = [f"Command: `{document['command']}` (code {document['code_version']}, {document['cores']} cores)", "",
             "δ = 0.15, X_S = 0.2, N = 1000 (N = 2000: the pd_n2000 pieces), quasistatic_unload. Runs done per piece: "
             + ", ".join(f"{name} {d}/{n}" for name, (d, n) in done.items()), ""]
    lines += ["Ensembles: " + "; ".join(f"**{name}** = {e['definition']} ({e['runs']} runs done)"
                                        for name, e in s["ensembles"].items()), ""]
    lines += ["| quantity | ensemble | n | left out | mean | std | sem |", "|---|---|---|---|---|---|---|"]
    for key, *_ in QUANTITIES:
        for name, e in s["ensembles"].items():
            q = e["quantities"][key]
            lines.append(f"| {labels[key]} | {name} | {q['n']} | {q['left_out']} | "
                         f"{_num(q['mean'], _mean_format(key))} | {_num(q['std'], '.3g')} | {_num(q['sem'], '.3g')} |")
    lines += ["", "Path dependence: the spread of φ_J between particle orders of one seed against the spread "
              "between seeds (std, ddof = 1):", "",
              "| quantity | std orders (n) | std seeds (n) | orders / seeds |", "|---|---|---|---|"]
    for key, r in s["orders_over_seeds_std"].items():
        lines.append(f"| {labels[key]} | {_num(r['std_orders'], '.3g')} ({r['n_orders']}) | "
                     f"{_num(r['std_seeds'], '.3g')} ({r['n_seeds']}) | {_num(r['ratio'], '.3g')} |")
    for name, (n, loose, tight) in TOL_COMPARISONS.items():
        lines += ["", f"N = {n}: fire_force_tol 1e-4 ({loose}) against 1e-6 ({tight}), the same seeds as ensembles: "
                  "difference of the means ± sqrt(se₁² + se₂²):", "",
                  "| quantity | mean 1e-4 (n) | mean 1e-6 (n) | difference ± se | difference / se | ratio of means |",
                  "|---|---|---|---|---|---|"]
        for key, r in s[name].items():
            if key == "n":
                continue
            fmt = _mean_format(key)
            lines.append(f"| {labels[key]} | {_num(r['mean_a'], fmt)} ({r['n_a']}) | {_num(r['mean_b'], fmt)} "
                         f"({r['n_b']}) | {_num(r['difference'], '.3g')} ± {_num(r['se'], '.3g')} "
                         f"| {_num(r['z'], '.2f')} | {_num(r.get('ratio_of_means'), '.3g')} |")
    lines += ["", "The runs (sub-grid φ_J; — where not found):", "",
              "| piece | seed | run id | φ_J^L | φ_J^S | two transitions | FIRE steps | CPU s |",
              "|---|---|---|---|---|---|---|---|"]
    for r in document["runs"]:
        phi_l = r["phi_j_L_fine"] if r.get("found_L") else math.nan
        phi_s = r["phi_j_S_fine"] if r.get("found_S") else math.nan
        lines.append(f"| {r['piece']} | {r['seed']} | {r['run_id']} | {_num(phi_l, '.5f')} | {_num(phi_s, '.5f')} "
                     f"| {'yes' if r.get('two_transitions') else 'no'} | {_num(r.get('fire_steps'), '.4g')} "
                     f"| {_num(r.get('cpu_s'), '.4g')} |")
    lines += [""] + [f"- {note}" for note in document["notes"]]
    return "\n".join(lines).rstrip() + "\n"


def reduce(base: Path, out: Path, command: str, replace: bool = False) -> int:
    from granjam.provenance import code_version
    from studies.ledger import LedgerConflict, merge, read_ledger, spec_run_ids, write_ledger
    from sweeps.store import write_text_atomic

    names = pieces()
    try:
        earlier = read_ledger(out)
        runs, notes = merge(earlier.get("runs", []), [r for name in names for r in piece_runs(name, base)],
                            {name: spec_run_ids(load(name)) for name in names}, replace=replace)
    except LedgerConflict as error:  # a store against the ledger, or a damaged ledger file (LedgerDamaged)
        print(f"reduce: {error}; nothing written", file=sys.stderr)
        return 3
    order = {name: i for i, name in enumerate(names)}
    runs.sort(key=lambda r: (order.get(r["piece"], len(order)), r["piece"], r["delta"], r["x_s"], r["seed"]))
    done = {name: (sum(r["piece"] == name for r in runs), len(load(name))) for name in names}
    document = {
        "command": command,
        "code_version": code_version(),
        "cores": os.cpu_count(),
        "pieces": {name: {"spec": f"sweeps/specs/path_dependence/{name}.toml", "done": d, "runs": n}
                   for name, (d, n) in done.items()},
        "notes": notes,
        "summary": summary(runs),
        "runs": runs,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    write_ledger(out, document)
    text = markdown(document, done)
    write_text_atomic(out.with_suffix(".md"), text)
    for note in notes:
        print(note, file=sys.stderr)
    print(text)
    return 0


def main(argv=None) -> int:
    global SPECS
    parser = pieces_runner.study_parser(__doc__, SPECS, DEFAULT_OUT, "reduce: the results JSON (the .md beside it)",
                                        parallel=True)
    args = parser.parse_args(argv)
    SPECS = Path(args.specs)
    base = Path(args.base).resolve()
    if args.action == "run":
        names = args.pieces or pieces()
        why = pieces_runner.run_arguments_error(args, names, pieces())
        if why:
            print(why, file=sys.stderr)
            return 2
        pieces_runner.stop_on_sigterm()
        return run_pieces(names, base, args.hours, args.workers, args.parallel)
    command = "python -m studies.path_dependence " + " ".join(argv if argv is not None else sys.argv[1:])
    return reduce(base, Path(args.out), command, args.replace_conflicts)


if __name__ == "__main__":
    sys.exit(main())
