"""Calibration of the cost model's FIRE tolerance term (granjam.cost.fire_step_ratio) from the
path-dependence study's ensembles.

    python -m studies.calibration.fire_tolerance [--ledger studies/results/path_dependence.json]

(from the repository root). granjam.cost.QS_FIRE_STEPS counts FIRE steps per minimisation of
runs at fire_force_tol = 1e-6 (the reference tolerance). The path-dependence study
(docs/studies/path-dependence.md) ran the same seeds at 1e-6 and at 1e-4, at N = 1000 and
2000: its ledger holds each done run's FIRE steps and minimisations, and its pieces' specs
name each piece's tolerance, N and order_seed. Per (tolerance, N) other than the reference,
over the seeds done at both tolerances (order_seed 0 only: another particle order is the
same seed again), the ratio of the mean FIRE steps per run to the reference's is one
row of the package data file granjam/data/fire_tolerance.json (--data-out), which
granjam.cost reads. Per run, not per minimisation: a looser tolerance also bisects more.
Reads no store: the committed ledger is the record (its sha256 is checked).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from granjam import calibration
from studies.ledger import LedgerConflict, read_ledger

ROOT = Path(__file__).resolve().parents[2]

#: the package data file (granjam.cost.fire_step_ratio reads it)
DATA_OUT = ROOT / "granjam" / "data" / "fire_tolerance.json"
LEDGER = ROOT / "studies" / "results" / "path_dependence.json"
#: the tolerance QS_FIRE_STEPS was measured at (every calibration spec pins it)
REFERENCE_FORCE_TOL = 1e-6
DESCRIPTION = ("FIRE steps of a run at a looser fire_force_tol over those at reference_force_tol (the tolerance "
               "of every row of qs_cost_table), one row per (force_tol, n): [force_tol, n, ratio of the means over "
               "the seeds run at both, seeds]; per run, not per minimisation, because a looser tolerance also "
               "bisects more (more minimisations); from the path-dependence study's seed ensembles at "
               "delta 0.15, X_S 0.2, quasistatic_unload (granjam.cost.fire_step_ratio)")


def piece_settings(pieces: dict, root: Path = ROOT) -> dict[str, tuple[float, int, int]]:
    """{piece: (fire_force_tol, n, order_seed)} from each piece's committed spec (ledger "pieces")."""
    from sweeps.spec import load_spec

    out = {}
    for name, piece in pieces.items():
        run = load_spec(root / piece["spec"]).run_defaults
        out[name] = (float(run["fire_force_tol"]), int(run["n"]), int(run.get("order_seed", 0)))
    return out


def derive(runs: list[dict], settings: dict[str, tuple[float, int, int]]) -> dict:
    """The package data file's values from the ledger's runs and `piece_settings`.

    Parameters
    ----------
    runs : list of dict
        Ledger records with "piece", "seed" and "fire_steps".
    settings : dict
        {piece: (fire_force_tol, n, order_seed)}.

    Returns
    -------
    dict
        {"reference_force_tol": 1e-6, "table": [[force_tol, n, ratio (3 significant digits), seeds], ...]}
        sorted by (force_tol, n); a (tolerance, N) without reference runs of the same seeds is left out.
    """
    fire_steps: dict[tuple[float, int], dict[int, float]] = {}
    for run in runs:
        tol, n, order_seed = settings[run["piece"]]
        if order_seed == 0 and run.get("fire_steps"):
            fire_steps.setdefault((tol, n), {})[int(run["seed"])] = float(run["fire_steps"])
    table = []
    for (tol, n), by_seed in sorted(fire_steps.items()):
        reference = fire_steps.get((REFERENCE_FORCE_TOL, n), {})
        seeds = sorted(set(by_seed) & set(reference))
        if tol == REFERENCE_FORCE_TOL or not seeds:
            continue
        ratio = np.mean([by_seed[s] for s in seeds]) / np.mean([reference[s] for s in seeds])
        table.append([tol, n, float(f"{ratio:.3g}"), len(seeds)])
    return {"reference_force_tol": REFERENCE_FORCE_TOL, "table": table}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ledger", type=Path, default=LEDGER, help="the study's ledger (default %(default)s)")
    parser.add_argument("--data-out", type=Path, default=DATA_OUT, help="the package data file (default %(default)s)")
    args = parser.parse_args(argv)
    command = " ".join(["python -m studies.calibration.fire_tolerance", *(argv if argv is not None else sys.argv[1:])])
    try:
        ledger = read_ledger(args.ledger)
        values = derive(ledger["runs"], piece_settings(ledger["pieces"]))
    except (OSError, KeyError, TypeError, ValueError, LedgerConflict) as err:
        print(f"error: {args.ledger} is not a readable path-dependence ledger ({err}); nothing written",
              file=sys.stderr)
        return 3
    shown = args.ledger.resolve()
    shown = shown.relative_to(ROOT) if shown.is_relative_to(ROOT) else shown
    calibration.write(args.data_out, "fire_tolerance", values, command=command, description=DESCRIPTION,
                      record={"file": str(shown), "commands": [ledger["command"]]})
    print(f"wrote {args.data_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
