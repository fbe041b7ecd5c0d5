"""Sweep specification: a TOML file naming a grid of (delta, x_s, seed) and the run parameters.

A spec has three tables::

    [sweep]                 # service settings (not part of a run's identity)
    store = "results/default.zarr"
    checkpoint_interval_s = 120.0
    limits = {core_hours = 5000}   # optional: raise (or lower) a limit of SpecLimits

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
found, the file and line; so does a spec above its limits (SpecLimits: particles, seeds,
runs, phi samples, estimated core-hours), each checked before what it bounds is allocated.
A run is identified by `run_id`, a hash of the canonical JSON (sorted keys) of its resolved
RunParams dict and the store schema version (signac-like).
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

from granjam.params import FIELD_INFO, ParameterError, RunParams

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
    "limits": dict,
}
#: [grid] x_s_refine: default cap on the spec's runs, grid and refinement points together
REFINE_MAX_RUNS = 500
#: [grid] x_s_refine: most bisection levels accepted
REFINE_MAX_LEVELS = 6

# The largest sweep a spec may ask for, checked before anything is allocated. A real study
# stays far below each (the committed specs: N <= 6000, <= 216 runs, <= 321 phi samples per
# branch, <= 30 estimated core-hours); a typo or a slipped exponent does not. [sweep] limits =
# {particles = ..., ...} raises (or lowers) them for one spec; `python -m sweeps.run --force`
# lifts them all.
#: particles per run (RunParams.n): the engine's arrays of 10^6 particles take a few GB
MAX_PARTICLES = 1_000_000
#: seeds per (delta, x_s)
MAX_SEEDS = 10_000
#: runs of the spec, grid and the most that x_s_refine may add together
MAX_RUNS = 100_000
#: phi grid points per branch of every run's stored series (the store's phi axis: from
#: phi_step and the lowest phi_0 and highest phi_max of the spec's runs)
MAX_SAMPLES = 1_000_000
#: estimated core-hours of all the spec's runs (granjam.cost.estimate_run; runs without a
#: cost model count 0), refinement points included as sweeps/estimate.py costs them
MAX_CORE_HOURS = 2_000.0
#: a seed is stored as an int64 coordinate: a hard bound that no limit lifts
MAX_SEED = 2**63 - 1


@dataclass(frozen=True)
class SpecLimits:
    """[sweep] limits: the largest sweep a spec may ask for (module constants MAX_*).

    Parameters
    ----------
    particles : int
        Particles per run (RunParams.n).
    seeds : int
        Seeds per (delta, x_s).
    runs : int
        Runs of the spec, grid and the most the refinement may add.
    samples : int
        phi grid points per branch of a run's stored series.
    core_hours : float
        Estimated core-hours of all runs (granjam.cost), in hours of one core.
    """

    particles: int = MAX_PARTICLES
    seeds: int = MAX_SEEDS
    runs: int = MAX_RUNS
    samples: int = MAX_SAMPLES
    core_hours: float = MAX_CORE_HOURS

    def over(self, key: str, value: str) -> str:
        """The message of a spec over limit `key` ("particles", ...): `value` (what the spec
        asks, in words), the limit, where it comes from and how to raise it."""
        limit = getattr(self, key)
        default = {f.name: f.default for f in fields(self)}[key]
        where = "[sweep] limits" if limit != default else f"sweeps.spec.MAX_{key.upper()}"
        shown = f"{limit:,}" if isinstance(limit, int) else f"{limit:,g}"
        return (f"{value}, above the limit of {shown} {key.replace('_', '-')} ({where}); raise it with "
                f"[sweep] limits = {{{key} = ...}} or run python -m sweeps.run with --force")

SWEEP_DEFAULTS = {"name": "sweep", "description": "", "store": "results/sweep.zarr", "checkpoint_interval_s": 120.0, "max_worker_losses": 3}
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


class SpecError(ValueError):
    """The sweep spec is invalid; `field` is the dotted key ("run.rate_load"), `line` 1-based or None."""

    def __init__(self, field: str, message: str, source: str | None = None, line: int | None = None):
        self.field = field
        self.source = source
        self.line = line
        where = source or "<spec>"
        if line is not None:
            where = f"{where}:{line}"
        # a TOML key may hold any character: one that would break the one-line message is quoted
        shown = field if field.isprintable() and field.strip() else repr(field)
        super().__init__(f"{where}: {shown}: {message}")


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
    limits: SpecLimits = SpecLimits()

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
    """An int or float that converts to a float (TOML integers are unbounded: 10**400 does not)."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return False
    try:
        float(value)
    except OverflowError:
        return False
    return True


#: TOML integers are unbounded; RunParams, the store and the engine hold them as int64
INT64_MAX = 2**63 - 1


def parse_spec(text: str, source: str | None = None, enforce_limits: bool = True) -> SweepSpec:
    """Validate a spec given as TOML text; raises SpecError naming the field (and line).

    Parameters
    ----------
    text : str
        The spec (TOML).
    source : str or None
        Its file name, for messages.
    enforce_limits : bool
        Refuse a spec above its SpecLimits (particles, seeds, runs, samples, estimated
        core-hours: [sweep] limits or the MAX_* defaults). False (`python -m sweeps.run
        --force`) skips these checks, not the others.

    Returns
    -------
    SweepSpec

    Raises
    ------
    SpecError
        For any invalid key or value, before anything is allocated for the runs.
    """

    def fail(table, key, message):
        field = f"{table}.{key}" if key else table
        raise SpecError(field, message, source, _line_of(text, table, key) if table else None)

    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as err:  # ValueError: an integer of more than 4300 digits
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
            fail("sweep", key, f"must be a string, got {_repr(value)}")
        if kind is float:
            if not _is_number(value) or not math.isfinite(value) or value <= 0:
                fail("sweep", key, f"must be a positive number of seconds, got {_repr(value)}")
            value = float(value)
        if kind is int and (not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= INT64_MAX):
            fail("sweep", key, f"must be an integer >= 0, got {_repr(value)}")
        if kind is dict:
            value = _parse_limits(value, lambda message, key=key: fail("sweep", key, message))
        sweep[key] = value
    limits = sweep.get("limits", SpecLimits())

    if "grid" not in data:
        raise SpecError("grid", "missing [grid] table with delta, x_s and seeds", source)
    grid = data["grid"]
    axes, given_axes = {}, {}
    notes = []
    for key in grid:
        if key not in GRID_INFO:
            fail("grid", key, f"unknown key (allowed: {', '.join(GRID_INFO)})")
    for key in ("delta", "x_s"):
        if key not in grid:
            fail("grid", None, f"missing key {key!r}")
        values = grid[key]
        if _is_number(values):
            values = [values]
        if not isinstance(values, list) or not values or not all(_is_number(v) for v in values):
            fail("grid", key, f"must be a non-empty list of numbers, got {_repr(values)}")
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
    seeds = grid.get("seeds", GRID_DEFAULTS["seeds"])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            fail("grid", "seeds", f"a seed count must be >= 1, got {seeds}")
        if enforce_limits and seeds > limits.seeds:  # before the list of seeds exists
            fail("grid", "seeds", limits.over("seeds", f"{seeds:,} seeds"))
        if seeds - 1 > MAX_SEED:
            fail("grid", "seeds", f"a count of {_size(seeds)} seeds goes beyond the largest seed {MAX_SEED} "
                                  "(2**63 - 1: seeds are stored as int64)")
        seeds = list(range(seeds))
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        fail("grid", "seeds", f"must be a count >= 1 or a non-empty list of integers >= 0, got {_short(seeds)}")
    if enforce_limits and len(seeds) > limits.seeds:
        fail("grid", "seeds", limits.over("seeds", f"{len(seeds):,} seeds"))
    if max(seeds) > MAX_SEED:
        fail("grid", "seeds", f"{_size(max(seeds))} is beyond the largest seed {MAX_SEED} "
                              "(2**63 - 1: seeds are stored as int64)")
    if len(set(seeds)) != len(seeds):
        fail("grid", "seeds", f"repeated values in {_short(seeds)}")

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
        value = run[key]
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) > INT64_MAX:
            fail("run", key, f"{_size(value)} is beyond the integers a run can hold (|value| <= 2**63 - 1)")
    n_particles = run.get("n", RunParams.n)
    if enforce_limits and _is_int(n_particles) and n_particles > limits.particles:  # before RunParams allocates them
        fail("run", "n", limits.over("particles", f"{n_particles:,} particles"))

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
        limits=limits,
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
    most_added = refine.most_added(len(spec.delta), len(spec.seeds)) if refine is not None else 0
    if enforce_limits and len(spec) + most_added > limits.runs:
        added = f" + up to {most_added:,} refinement runs" if most_added else ""
        fail("grid", None, limits.over("runs", f"{len(spec.delta)} delta x {len(spec.x_s)} x_s x {len(spec.seeds):,} "
                                              f"seeds = {len(spec):,} runs{added}"))
    # every run must be valid before anything is computed, with the grid values as given
    # (so that rounding never turns an invalid value into a valid one) and as canonical; a
    # seed changes nothing that RunParams checks (seeds are integers >= 0), so one per cell
    seed = spec.seeds[0]
    cells = {}  # (delta, x_s) of the grid -> RunParams at the first seed
    cost = _CostBound(spec, limits, enforce_limits, source)
    for delta in sorted(set(spec.delta) | set(given_axes["delta"])):
        for x_s in sorted(set(spec.x_s) | set(given_axes["x_s"])):
            try:
                params = RunParams.from_dict({**run, "delta": delta, "x_s": x_s, "seed": seed})
            except ParameterError as err:
                reason = str(err).split(": ", 1)[-1]
                at = f" (at delta={delta}, x_s={x_s}, seed={seed})"
                if err.field in GRID_FIELDS:
                    fail("grid", GRID_FIELDS[err.field], reason + at)
                if err.field in run:
                    fail("run", err.field, reason + at)
                raise SpecError(f"run.{err.field}", reason + at + " (default value; set it in [run])", source, _line_of(text, "run")) from None
            if delta in spec.delta and x_s in spec.x_s:
                cells[(delta, x_s)] = params
                samples = (params.phi_max - params.phi_0) / params.phi_step + 1
                if enforce_limits and samples > limits.samples:
                    fail("run", "phi_step", limits.over("samples", _samples_text(params.phi_0, params.phi_max,
                                                                                 params.phi_step, samples)))
                cost.add(params)
    if enforce_limits:
        low, high = min(p.phi_0 for p in cells.values()), max(p.phi_max for p in cells.values())
        samples = (high - low) / spec.phi_step + 1  # the store's phi axis: every run's series spans it
        if samples > limits.samples:
            fail("run", "phi_step", limits.over("samples", _samples_text(low, high, spec.phi_step, samples)))
        cost.finish()
    return spec


class _CostBound:
    """The estimated core-hours of a spec's runs against its limit (granjam.cost.estimate_run
    per (delta, x_s), times the seeds; each refinement point that may be added costed as the
    costliest grid run of its delta, the rule of sweeps/estimate.py). Refuses (SpecError) as
    soon as the sum is over the limit, so that a huge grid is not validated to the end first."""

    def __init__(self, spec: "SweepSpec", limits: SpecLimits, enforce: bool, source: str | None):
        self.spec, self.limits, self.enforce, self.source = spec, limits, enforce, source
        self.core_s = 0.0
        self.costliest: dict[float, float] = {}  # delta -> core-seconds of its costliest run

    def add(self, params: RunParams) -> None:
        if not self.enforce:
            return
        from granjam.cost import CostModelError, estimate_run

        try:
            core_s = estimate_run(params).core_s
        except CostModelError:
            return  # no cost model (an uncalibrated quasi-static point): the dry run says so
        except (OverflowError, ValueError, ZeroDivisionError) as err:
            self._refuse(f"the cost estimate of the run at delta={params.delta:g}, x_s={params.x_s:g} has no finite "
                         f"value ({type(err).__name__}: {err}): check the rates, dt_fraction and phi_step in [run]")
        self.core_s += core_s * len(self.spec.seeds)
        self.costliest[params.delta] = max(self.costliest.get(params.delta, 0.0), core_s)
        if not self.core_s / 3600.0 <= self.limits.core_hours:
            self._refuse(self.limits.over("core_hours", f"the runs are estimated at {_hours(self.core_s)} core-hours "
                                                        "or more (granjam.cost)"))

    def finish(self) -> None:
        refine = self.spec.x_s_refine
        if not self.enforce or refine is None:
            return
        per_delta = 2 * refine.levels * len(self.spec.seeds)
        total = self.core_s + sum(per_delta * c for c in self.costliest.values())
        if not total / 3600.0 <= self.limits.core_hours:
            self._refuse(self.limits.over("core_hours", "the runs and the most the refinement may add are estimated "
                                                        f"at {_hours(total)} core-hours (granjam.cost)"))

    def _refuse(self, message: str):
        raise SpecError("core_hours", message, self.source)


def _hours(core_s: float) -> str:
    hours = core_s / 3600.0
    return f"{hours:,.0f}" if hours >= 10 else f"{hours:.2g}"


def _size(value: int) -> str:
    """A TOML integer for a message: as it is, or its size when it is too long to print."""
    if value.bit_length() <= 128:
        return str(value)
    return f"an integer of about {int(value.bit_length() * 0.30103)} digits"


def _repr(value) -> str:
    """repr of a value for a message, cut when long (a TOML value may be a 4000-digit integer)."""
    text = repr(value)
    return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"


def _samples_text(low: float, high: float, phi_step: float, samples: float) -> str:
    shown = f"{samples:,.0f}" if samples < 1e15 else f"{samples:.3g}"
    return f"phi {low:g} to {high:g} in steps of {phi_step:g} gives {shown} samples per branch"


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _short(values) -> str:
    """_repr of a value for a message; a long list cut to its first few values."""
    if not isinstance(values, list) or len(values) <= 8:
        return _repr(values)
    return f"[{', '.join(map(_repr, values[:8]))}, ... ({len(values)} values)]"


def _parse_limits(value, fail) -> SpecLimits:
    """[sweep] limits: an inline table of SpecLimits fields, each raising (or lowering) one limit."""
    if not isinstance(value, dict):
        fail(f"must be a table such as {{core_hours = 5000}}, got {_repr(value)}")
    names = [f.name for f in fields(SpecLimits)]
    unknown = sorted(set(value) - set(names))
    if unknown:
        fail(f"unknown key {unknown[0]!r} (allowed: {', '.join(names)})")
    for key, limit in value.items():
        if key == "core_hours":
            if not _is_number(limit) or not math.isfinite(limit) or limit <= 0:
                fail(f"core_hours: must be a number of core-hours > 0, got {_repr(limit)}")
        elif not isinstance(limit, int) or isinstance(limit, bool) or limit < 1:
            fail(f"{key}: must be an integer >= 1, got {_repr(limit)}")
    return SpecLimits(**{k: (float(v) if k == "core_hours" else v) for k, v in value.items()})


def _parse_refine(value, fail) -> RefineSettings:
    """[grid] x_s_refine: an inline table {levels = L[, max_runs = M]}."""
    if not isinstance(value, dict):
        fail(f"must be a table such as {{levels = 2}}, got {_repr(value)}")
    unknown = sorted(set(value) - set(REFINE_INFO))
    if unknown:
        fail(f"unknown key {unknown[0]!r} (allowed: {', '.join(REFINE_INFO)})")
    if "levels" not in value:
        fail("missing key 'levels' (bisections per refined interval)")
    levels = value["levels"]
    if not isinstance(levels, int) or isinstance(levels, bool) or not 1 <= levels <= REFINE_MAX_LEVELS:
        fail(f"levels: must be an integer in 1..{REFINE_MAX_LEVELS}, got {_repr(levels)}")
    max_runs = value.get("max_runs", REFINE_MAX_RUNS)
    if not isinstance(max_runs, int) or isinstance(max_runs, bool) or max_runs < 1:
        fail(f"max_runs: must be an integer >= 1, got {_repr(max_runs)}")
    return RefineSettings(levels=levels, max_runs=max_runs)


def load_spec(path: str | Path | None = None, enforce_limits: bool = True) -> SweepSpec:
    """Read and validate a spec file.

    Parameters
    ----------
    path : str or pathlib.Path or None
        The spec (TOML); None gives the embedded default spec (sweeps/default.toml).
    enforce_limits : bool
        As in `parse_spec`.

    Returns
    -------
    SweepSpec

    Raises
    ------
    SpecError
        For any invalid key or value (as `parse_spec`), and for a file that cannot be read
        or is not UTF-8 text (TOML is UTF-8).
    """
    if path is None:
        text = resources.files("sweeps").joinpath("default.toml").read_text(encoding="utf-8")
        return parse_spec(text, "sweeps/default.toml", enforce_limits)
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise SpecError("spec", f"cannot read {path}: {err.strerror}", str(path)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw.count(b"\n", 0, err.start) + 1
        raise SpecError("spec", f"not UTF-8 text: byte 0x{raw[err.start]:02x} at offset {err.start} cannot be decoded "
                                "(TOML files are UTF-8; save the spec as UTF-8)", str(path), line) from None
    return parse_spec(text, str(path), enforce_limits)


__all__ = ["STORE_SCHEMA", "GRID_DECIMALS", "canonical_grid_value", "REFINE_MAX_RUNS", "SpecError", "RefineSettings",
           "SpecLimits", "MAX_PARTICLES", "MAX_SEEDS", "MAX_RUNS", "MAX_SAMPLES", "MAX_CORE_HOURS", "MAX_SEED",
           "KeyInfo", "SWEEP_INFO", "GRID_INFO", "REFINE_INFO", "GRID_DEFAULTS",
           "RunPoint", "SweepSpec", "run_id", "parse_spec", "load_spec"]
