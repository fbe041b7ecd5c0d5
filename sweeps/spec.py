"""Sweep specification: a TOML file naming a grid of (delta, x_s, seed) and the run parameters.

A spec has three tables::

    [sweep]                 # service settings (not part of a run's identity)
    store = "results/default.zarr"
    checkpoint_interval_s = 120.0

    [grid]                  # the Cartesian product delta x x_s x seeds is the set of runs
    delta = [0.15, 0.73]
    x_s = [0.1, 0.4]
    seeds = 2               # a count (seeds 0..1) or an explicit list [0, 4, 7]
    x_s_refine = {levels = 2, max_runs = 500}   # optional: adaptive X_S points (sweeps/refine.py)

    [run]                   # any granjam.params.RunParams field except delta, x_s, seed
    n = 400
    rate_load = 1e-3

Everything is validated before any compute: unknown keys, wrong types and every run's
parameters (through RunParams) raise a SpecError naming the field and, where it can be
found, the file and line. A run is identified by `run_id`, a hash of the canonical JSON
(sorted keys) of its resolved RunParams dict and the store schema version (signac-like).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

from granjam.params import ParameterError, RunParams

#: bumped when the meaning of stored data changes; part of every run id
STORE_SCHEMA = 1

#: grid values (delta, x_s) are rounded to this many decimals: the canonical value is the
#: run's parameter, its identity and its store coordinate, so 0.1000000000001 is the cell 0.1
GRID_DECIMALS = 10


def canonical_grid_value(value: float) -> float:
    """The canonical form of a delta or x_s grid value: rounded to GRID_DECIMALS decimals."""
    return round(float(value), GRID_DECIMALS) + 0.0  # + 0.0: -0.0 is 0.0


#: RunParams fields that the grid sets (they may not appear in [run])
GRID_FIELDS = {"delta": "delta", "x_s": "x_s", "seed": "seeds"}

SWEEP_KEYS = {
    "name": str,
    "description": str,
    "store": str,
    "checkpoint_interval_s": float,
    "max_worker_losses": int,
}
#: [grid] x_s_refine: default cap on the spec's runs, grid and refinement points together
REFINE_MAX_RUNS = 500
#: [grid] x_s_refine: most bisection levels accepted
REFINE_MAX_LEVELS = 6

SWEEP_DEFAULTS = {"name": "sweep", "description": "", "store": "results/sweep.zarr", "checkpoint_interval_s": 120.0, "max_worker_losses": 3}


class SpecError(ValueError):
    """The sweep spec is invalid; `field` is the dotted key ("run.rate_load"), `line` 1-based or None."""

    def __init__(self, field: str, message: str, source: str | None = None, line: int | None = None):
        self.field = field
        self.source = source
        self.line = line
        where = source or "<spec>"
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {field}: {message}")


@dataclass(frozen=True)
class RunPoint:
    """One run of a sweep: its grid point, resolved parameters and identity."""

    delta: float
    x_s: float
    seed: int
    params: RunParams

    @property
    def run_id(self) -> str:
        return run_id(self.params)

    @property
    def key(self) -> tuple[float, float, int]:
        return (self.delta, self.x_s, self.seed)


def run_id(params: RunParams) -> str:
    """16 hex digits of sha256 over the canonical JSON of the resolved parameters (their
    identity: RunParams.identity, step caps at fixed values) + schema."""
    canonical = json.dumps({"params": params.identity(), "schema": STORE_SCHEMA}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class RefineSettings:
    """[grid] x_s_refine = {levels, max_runs}: adaptive X_S refinement (sweeps/refine.py).

    levels: bisections of a grid interval where the two-transition region of a delta
    ends (X*_S) or starts (X_S°); max_runs: cap on the spec's runs, grid and added
    points together, checked against the most the refinement can add.
    """

    levels: int
    max_runs: int = REFINE_MAX_RUNS

    def most_added(self, n_delta: int, n_seeds: int) -> int:
        """Upper bound of the runs the refinement adds: two places per delta, one point per level."""
        return 2 * self.levels * n_delta * n_seeds


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: grid axes, the shared run parameters and service settings."""

    name: str
    description: str
    store: str
    checkpoint_interval_s: float
    max_worker_losses: int
    delta: tuple[float, ...]
    x_s: tuple[float, ...]
    seeds: tuple[int, ...]
    run: dict  # the [run] table as given (RunParams keys other than the grid fields)
    source: str | None = None
    notes: tuple[str, ...] = ()  # what parsing changed (grid values rounded), for the CLI to print
    x_s_refine: RefineSettings | None = None
    #: refinement points ((delta, x_s, overrides), ...): runs at (delta, x_s) for every seed,
    #: overrides a tuple of (RunParams field, value) pairs (sweeps/refine.py)
    added: tuple = ()
    grid_x_s_count: int | None = None

    @property
    def run_defaults(self) -> dict:
        """Every shared RunParams field with its value (given or the dataclass default), grid fields excluded.

        Two specs that may write into the same store must agree on this dict.
        """
        out = {}
        for f in fields(RunParams):
            if f.name in GRID_FIELDS:
                continue
            out[f.name] = self.run.get(f.name, f.default)
        return out

    @property
    def phi_step(self) -> float:
        return float(self.run_defaults["phi_step"])

    @property
    def n_grid_x_s(self) -> int:
        """How many of the x_s values are the [grid] ones (the rest are the store axis
        values that only refinement points use)."""
        return len(self.x_s) if self.grid_x_s_count is None else self.grid_x_s_count

    def points(self) -> list[RunPoint]:
        """All runs: the grid in grid order (delta outermost, seed innermost), then the
        refinement points in the order they were added."""
        out = [
            RunPoint(d, x, s, RunParams.from_dict({**self.run, "delta": d, "x_s": x, "seed": s}))
            for d in self.delta
            for x in self.x_s[: self.n_grid_x_s]
            for s in self.seeds
        ]
        for d, x, overrides in self.added:
            for s in self.seeds:
                out.append(RunPoint(d, x, s, RunParams.from_dict({**self.run, **dict(overrides), "delta": d, "x_s": x, "seed": s})))
        return out

    def __len__(self) -> int:
        return len(self.delta) * self.n_grid_x_s * len(self.seeds) + len(self.added) * len(self.seeds)


# --------------------------------------------------------------------------- parsing


_TABLE_RE = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\-\" ]+?)\s*\]\s*(#.*)?$")


def _line_of(text: str, table: str | None, key: str | None = None) -> int | None:
    """1-based line of `key = ...` inside [table] (or of the [table] header when key is None)."""
    current = None
    key_re = re.compile(rf"^\s*\"?{re.escape(key)}\"?\s*=") if key else None
    for number, line in enumerate(text.splitlines(), start=1):
        match = _TABLE_RE.match(line)
        if match:
            current = match.group(1).replace('"', "").strip()
            if key is None and current == table:
                return number
            continue
        if key_re is not None and current == table and key_re.match(line):
            return number
    return None


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def parse_spec(text: str, source: str | None = None) -> SweepSpec:
    """Validate a spec given as TOML text; raises SpecError naming the field (and line)."""

    def fail(table, key, message):
        field = f"{table}.{key}" if key else table
        raise SpecError(field, message, source, _line_of(text, table, key) if table else None)

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SpecError("toml", str(err), source) from None

    for table in data:
        if table not in ("sweep", "grid", "run"):
            raise SpecError(table, "unknown table or key (allowed: [sweep], [grid], [run])", source, _line_of(text, table) or _line_of(text, None, table))
        if not isinstance(data[table], dict):
            raise SpecError(table, "must be a table", source, _line_of(text, None, table))

    sweep = dict(SWEEP_DEFAULTS)
    for key, value in data.get("sweep", {}).items():
        if key not in SWEEP_KEYS:
            fail("sweep", key, f"unknown key (allowed: {', '.join(sorted(SWEEP_KEYS))})")
        kind = SWEEP_KEYS[key]
        if kind is str and not isinstance(value, str):
            fail("sweep", key, f"must be a string, got {value!r}")
        if kind is float:
            if not _is_number(value) or not math.isfinite(value) or value <= 0:
                fail("sweep", key, f"must be a positive number of seconds, got {value!r}")
            value = float(value)
        if kind is int and (not isinstance(value, int) or isinstance(value, bool) or value < 0):
            fail("sweep", key, f"must be an integer >= 0, got {value!r}")
        sweep[key] = value

    if "grid" not in data:
        raise SpecError("grid", "missing [grid] table with delta, x_s and seeds", source)
    grid = data["grid"]
    axes, given_axes = {}, {}
    notes = []
    for key in grid:
        if key not in ("delta", "x_s", "seeds", "x_s_refine"):
            fail("grid", key, "unknown key (allowed: delta, x_s, seeds, x_s_refine)")
    for key in ("delta", "x_s"):
        if key not in grid:
            fail("grid", None, f"missing key {key!r}")
        values = grid[key]
        if _is_number(values):
            values = [values]
        if not isinstance(values, list) or not values or not all(_is_number(v) for v in values):
            fail("grid", key, f"must be a non-empty list of numbers, got {values!r}")
        given = [float(v) for v in values]
        values = [canonical_grid_value(v) for v in given]
        first = {}
        for g, v in zip(given, values):
            if v in first:
                same = "repeated value" if first[v] == g else f"{first[v]!r} and {g!r} are the same grid value"
                fail("grid", key, f"{same} (grid values are rounded to {GRID_DECIMALS} decimals); give each value once")
            first[v] = g
            if v != g:
                notes.append(f"grid.{key}: {g!r} is taken as {v!r} (grid values are rounded to {GRID_DECIMALS} decimals)")
        axes[key] = tuple(values)
        given_axes[key] = tuple(given)
    seeds = grid.get("seeds", 1)
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            fail("grid", "seeds", f"a seed count must be >= 1, got {seeds}")
        seeds = list(range(seeds))
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        fail("grid", "seeds", f"must be a count >= 1 or a non-empty list of integers >= 0, got {seeds!r}")
    if len(set(seeds)) != len(seeds):
        fail("grid", "seeds", f"repeated values in {seeds}")

    refine = None
    if "x_s_refine" in grid:
        refine = _parse_refine(grid["x_s_refine"], lambda message: fail("grid", "x_s_refine", message))

    run = dict(data.get("run", {}))
    known = {f.name for f in fields(RunParams)}
    for key in run:
        if key in GRID_FIELDS:
            fail("run", key, f"is set by the grid ([grid] {GRID_FIELDS[key]}), not in [run]")
        if key not in known:
            fail("run", key, f"unknown run parameter (known: {', '.join(sorted(known - set(GRID_FIELDS)))})")

    spec = SweepSpec(
        name=sweep["name"],
        description=sweep["description"],
        store=sweep["store"],
        checkpoint_interval_s=sweep["checkpoint_interval_s"],
        max_worker_losses=sweep["max_worker_losses"],
        delta=axes["delta"],
        x_s=axes["x_s"],
        seeds=tuple(seeds),
        run=run,
        source=source,
        notes=tuple(notes),
        x_s_refine=refine,
    )
    if refine is not None:
        if len(spec.x_s) < 2:
            fail("grid", "x_s_refine", "needs at least two x_s values to refine between")
        most = refine.most_added(len(spec.delta), len(spec.seeds))
        if len(spec) + most > refine.max_runs:
            fail("grid", "x_s_refine",
                 f"refinement may add up to {most} runs (2 places x {refine.levels} levels x {len(spec.delta)} delta x "
                 f"{len(spec.seeds)} seeds) to the grid's {len(spec)}: {len(spec) + most} > max_runs = {refine.max_runs}; "
                 "lower levels, split the spec or raise max_runs")
    # every run must be valid before anything is computed, with the grid values as given
    # (so that rounding never turns an invalid value into a valid one) and as canonical
    for delta in sorted(set(spec.delta) | set(given_axes["delta"])):
        for x_s in sorted(set(spec.x_s) | set(given_axes["x_s"])):
            for seed in spec.seeds:
                try:
                    RunParams.from_dict({**run, "delta": delta, "x_s": x_s, "seed": seed})
                except ParameterError as err:
                    reason = str(err).split(": ", 1)[-1]
                    at = f" (at delta={delta}, x_s={x_s}, seed={seed})"
                    if err.field in GRID_FIELDS:
                        fail("grid", GRID_FIELDS[err.field], reason + at)
                    if err.field in run:
                        fail("run", err.field, reason + at)
                    raise SpecError(f"run.{err.field}", reason + at + " (default value; set it in [run])", source, _line_of(text, "run")) from None
    return spec


def _parse_refine(value, fail) -> RefineSettings:
    """[grid] x_s_refine: an inline table {levels = L[, max_runs = M]}."""
    if not isinstance(value, dict):
        fail(f"must be a table such as {{levels = 2}}, got {value!r}")
    unknown = sorted(set(value) - {"levels", "max_runs"})
    if unknown:
        fail(f"unknown key {unknown[0]!r} (allowed: levels, max_runs)")
    if "levels" not in value:
        fail("missing key 'levels' (bisections per refined interval)")
    levels = value["levels"]
    if not isinstance(levels, int) or isinstance(levels, bool) or not 1 <= levels <= REFINE_MAX_LEVELS:
        fail(f"levels: must be an integer in 1..{REFINE_MAX_LEVELS}, got {levels!r}")
    max_runs = value.get("max_runs", REFINE_MAX_RUNS)
    if not isinstance(max_runs, int) or isinstance(max_runs, bool) or max_runs < 1:
        fail(f"max_runs: must be an integer >= 1, got {max_runs!r}")
    return RefineSettings(levels=levels, max_runs=max_runs)


def load_spec(path: str | Path | None = None) -> SweepSpec:
    """Read and validate a spec file; None gives the embedded default spec (sweeps/default.toml)."""
    if path is None:
        text = resources.files("sweeps").joinpath("default.toml").read_text()
        return parse_spec(text, "sweeps/default.toml")
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise SpecError("spec", f"cannot read {path}: {err.strerror}", str(path)) from None
    return parse_spec(text, str(path))


__all__ = ["STORE_SCHEMA", "GRID_DECIMALS", "canonical_grid_value", "REFINE_MAX_RUNS", "SpecError", "RefineSettings",
           "RunPoint", "SweepSpec", "run_id", "parse_spec", "load_spec"]
