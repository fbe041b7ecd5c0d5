"""The keys of a sweep spec's [sweep] and [grid] tables: their types, defaults and meanings
(docs/reference/spec-fields.md is generated from these tables), and the canonical form of
a grid value. The [run] keys are granjam.params.RunParams fields (granjam.params.FIELD_INFO).
"""

from __future__ import annotations

from dataclasses import dataclass

from granjam.params import FIELD_INFO

#: grid values (delta, x_s) are rounded to this many decimals: the canonical value is the
#: run's parameter, its identity and its store coordinate, so 0.1000000000001 is the cell 0.1
GRID_DECIMALS = 10


def canonical_grid_value(value: float) -> float:
    """The canonical form of a delta or x_s grid value: rounded to GRID_DECIMALS decimals."""
    return round(float(value), GRID_DECIMALS) + 0.0  # + 0.0: -0.0 is 0.0


#: RunParams fields that the grid sets (they may not appear in [run])
GRID_FIELDS = {"delta": "delta", "x_s": "x_s", "seed": "seeds"}
#: [sweep] keys with the Python type of their value
SWEEP_KEYS = {
    "name": str,
    "description": str,
    "store": str,
    "checkpoint_interval_s": float,
    "max_worker_losses": int,
    "limits": dict,
}
#: [grid] x_s_refine: default cap on the spec's runs, grid and refinement points together
REFINE_MAX_RUNS = 500
#: [grid] x_s_refine: most bisection levels accepted
REFINE_MAX_LEVELS = 6
#: [sweep] keys that may be left out, with their values then
SWEEP_DEFAULTS = {"name": "sweep", "description": "", "store": "results/sweep.zarr", "checkpoint_interval_s": 120.0,
                  "max_worker_losses": 3}
#: [grid] keys that may be left out, with their values then
GRID_DEFAULTS = {"seeds": 1}


@dataclass(frozen=True)
class KeyInfo:
    """What one key of the [sweep] or [grid] table is (docs/reference/spec-fields.md is generated from these).

    Parameters
    ----------
    type : str
        Its TOML type in words.
    meaning : str
        What it sets.
    valid : str
        The values parse_spec accepts.
    unit : str
        Its unit ("1": a dimensionless number or count, "": none).
    """

    type: str
    meaning: str
    valid: str
    unit: str = ""


SWEEP_INFO = {
    "name": KeyInfo("string", "name of the sweep, in the store's title and history and in the run summary",
                    "any string"),
    "description": KeyInfo("string", "what the sweep is for, in a line: the store's summary attribute", "any string"),
    "store": KeyInfo("string", "path of the study store, a folder (relative: to the working directory); the command "
                     "line's --store overrides it", "a path, checked when the sweep starts"),
    "checkpoint_interval_s": KeyInfo("number", "wall-clock seconds between two checkpoints of a running run", "> 0",
                                     "s"),
    "max_worker_losses": KeyInfo("integer", "attempts of a run that may be lost with their worker in one invocation "
                                 "before the run counts as failed", ">= 0", "1"),
    "limits": KeyInfo("inline table", "the largest sweep the spec may ask for: {particles, seeds, runs, samples, "
                      "core_hours} (SpecLimits; defaults MAX_PARTICLES ... MAX_CORE_HOURS); "
                      "python -m sweeps.run --force lifts them all",
                      "counts: integers >= 1; core_hours: a number > 0"),
}
GRID_INFO = {
    "delta": KeyInfo("number or list of numbers", "size ratios r_S / r_L of the grid (RunParams delta); values are "
                     f"rounded to {GRID_DECIMALS} decimals", f"non-empty, distinct, each {FIELD_INFO['delta'].range}",
                     "1"),
    "x_s": KeyInfo("number or list of numbers", "small-particle volume concentrations X_S of the grid (RunParams "
                   f"x_s); values are rounded to {GRID_DECIMALS} decimals",
                   f"non-empty, distinct, each {FIELD_INFO['x_s'].range}",
                   "1"),
    "seeds": KeyInfo("integer or list of integers", "seeds of every (delta, x_s): a count n (seeds 0 to n - 1) or "
                     "the list of seeds (RunParams seed)", "a count >= 1, or a non-empty list of distinct integers "
                     ">= 0", "1"),
    "x_s_refine": KeyInfo("inline table", "adaptive X_S points: bisections of the grid interval where the "
                          "two-transition region of each delta ends (X*_S) or starts (X_S°) (sweeps/refine.py)",
                          "{levels = L, max_runs = M}, keys below; needs at least two x_s values"),
}
#: the keys of [grid] x_s_refine
REFINE_INFO = {
    "levels": KeyInfo("integer", "bisections of each refined grid interval, one added X_S point per level and place",
                      f"1 to {REFINE_MAX_LEVELS}; required", "1"),
    "max_runs": KeyInfo("integer", "cap on the spec's runs, grid and refinement points together, checked before "
                        "anything runs against the most the refinement can add (2 places x levels x delta values "
                        "x seeds)",
                        ">= 1", "1"),
}


__all__ = ["GRID_DECIMALS", "GRID_DEFAULTS", "GRID_FIELDS", "GRID_INFO", "REFINE_INFO", "REFINE_MAX_LEVELS",
           "REFINE_MAX_RUNS", "SWEEP_DEFAULTS", "SWEEP_INFO", "SWEEP_KEYS", "KeyInfo", "canonical_grid_value"]
