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
import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

from granjam.params import OMITTED_AT_DEFAULT, ParameterError, RunParams, default_fire_force_tol
from sweeps.spec_fields import (
    GRID_DECIMALS,
    GRID_DEFAULTS,
    GRID_FIELDS,
    GRID_INFO,
    REFINE_INFO,
    REFINE_MAX_LEVELS,
    REFINE_MAX_RUNS,
    SWEEP_DEFAULTS,
    SWEEP_INFO,
    SWEEP_KEYS,
    KeyInfo,
    canonical_grid_value,
)
from sweeps.spec_limits import (
    MAX_CORE_HOURS,
    MAX_PARTICLES,
    MAX_RUNS,
    MAX_SAMPLES,
    MAX_SEED,
    MAX_SEEDS,
    CostBound,
    SpecLimits,
    parse_limits,
    samples_text,
)
from sweeps.spec_toml import INT64_MAX, int_text, is_int, is_number, line_of, value_text, values_text

#: bumped when the meaning of stored data changes; part of every run id
STORE_SCHEMA = 1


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
    """A validated sweep: grid axes, the shared run parameters and service settings.

    Made by `parse_spec` / `load_spec`, which check every field; all quantities are in
    granjam's dimensionless units (granjam.params).

    Parameters
    ----------
    name, description : str
        [sweep] name and description.
    store : str
        [sweep] store: the store path (relative: to the working directory).
    checkpoint_interval_s : float
        Wall-clock seconds between two checkpoints of a running run.
    max_worker_losses : int
        Attempts of a run that may be lost with their worker in one invocation.
    delta, x_s : tuple of float
        The grid's size ratios and small-particle volume concentrations, canonical
        (canonical_grid_value); x_s may end with store axis values that only refinement
        points use (see grid_x_s_count).
    seeds : tuple of int
        The seeds of every (delta, x_s).
    run : dict
        The [run] table as given (RunParams fields other than the grid fields).
    source : str or None
        The spec's file name, for messages.
    notes : tuple of str
        What parsing changed (grid values rounded), for the CLI to print.
    x_s_refine : RefineSettings or None
        [grid] x_s_refine.
    added : tuple
        Refinement points ((delta, x_s, overrides), ...): runs at (delta, x_s) for every
        seed, overrides a tuple of (RunParams field, value) pairs (sweeps/refine.py).
    grid_x_s_count : int or None
        How many of x_s are the [grid] values; None: all.
    limits : SpecLimits
        [sweep] limits.
    """

    name: str
    description: str
    store: str
    checkpoint_interval_s: float
    max_worker_losses: int
    delta: tuple[float, ...]
    x_s: tuple[float, ...]
    seeds: tuple[int, ...]
    run: dict
    source: str | None = None
    notes: tuple[str, ...] = ()
    x_s_refine: RefineSettings | None = None
    added: tuple = ()
    grid_x_s_count: int | None = None
    limits: SpecLimits = SpecLimits()

    @property
    def run_defaults(self) -> dict:
        """Every shared RunParams field with its value (given or the dataclass default), grid fields excluded;
        a field of granjam.params.OMITTED_AT_DEFAULT (order_seed) only where it differs from its default,
        as RunParams.to_dict() writes it, so the stores made before it read, grow and resume as they were;
        fire_force_tol resolved for the protocol when not given (granjam.params.default_fire_force_tol).

        Two specs that may write into the same store must agree on this dict.
        """
        out = {}
        for f in fields(RunParams):
            if f.name in GRID_FIELDS:
                continue
            value = self.run.get(f.name, f.default)
            if f.name in OMITTED_AT_DEFAULT and value == OMITTED_AT_DEFAULT[f.name]:
                continue
            if f.name == "fire_force_tol" and value is None:  # shared: it depends on the protocol alone
                value = default_fire_force_tol(self.run.get("protocol", RunParams.protocol))
            out[f.name] = value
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
                given = {**self.run, **dict(overrides), "delta": d, "x_s": x, "seed": s}
                out.append(RunPoint(d, x, s, RunParams.from_dict(given)))
        return out

    def __len__(self) -> int:
        return len(self.delta) * self.n_grid_x_s * len(self.seeds) + len(self.added) * len(self.seeds)


# --------------------------------------------------------------------------- parsing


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
        raise SpecError(field, message, source, line_of(text, table, key) if table else None)

    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError) as err:  # ValueError: an integer of more than 4300 digits
        raise SpecError("toml", str(err), source) from None

    for table in data:
        if table not in ("sweep", "grid", "run"):
            raise SpecError(table, "unknown table or key (allowed: [sweep], [grid], [run])", source,
                            line_of(text, table) or line_of(text, None, table))
        if not isinstance(data[table], dict):
            raise SpecError(table, "must be a table", source, line_of(text, None, table))

    sweep = dict(SWEEP_DEFAULTS)
    for key, value in data.get("sweep", {}).items():
        if key not in SWEEP_KEYS:
            fail("sweep", key, f"unknown key (allowed: {', '.join(sorted(SWEEP_KEYS))})")
        kind = SWEEP_KEYS[key]
        if kind is str and not isinstance(value, str):
            fail("sweep", key, f"must be a string, got {value_text(value)}")
        if kind is float:
            if not is_number(value) or not math.isfinite(value) or value <= 0:
                fail("sweep", key, f"must be a positive number of seconds, got {value_text(value)}")
            value = float(value)
        if kind is int and (not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= INT64_MAX):
            fail("sweep", key, f"must be an integer >= 0, got {value_text(value)}")
        if kind is dict:
            value = parse_limits(value, lambda message, key=key: fail("sweep", key, message))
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
        if is_number(values):
            values = [values]
        if not isinstance(values, list) or not values or not all(is_number(v) for v in values):
            fail("grid", key, f"must be a non-empty list of numbers, got {value_text(values)}")
        given = [float(v) for v in values]
        values = [canonical_grid_value(v) for v in given]
        first = {}
        for g, v in zip(given, values):
            if v in first:
                same = "repeated value" if first[v] == g else f"{first[v]!r} and {g!r} are the same grid value"
                fail("grid", key, f"{same} (grid values are rounded to {GRID_DECIMALS} decimals); give each value once")
            first[v] = g
            if v != g:
                notes.append(f"grid.{key}: {g!r} is taken as {v!r} (grid values are rounded to {GRID_DECIMALS} "
                             "decimals)")
        axes[key] = tuple(values)
        given_axes[key] = tuple(given)
    seeds = grid.get("seeds", GRID_DEFAULTS["seeds"])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            fail("grid", "seeds", f"a seed count must be >= 1, got {seeds}")
        if enforce_limits and seeds > limits.seeds:  # before the list of seeds exists
            fail("grid", "seeds", limits.over("seeds", f"{seeds:,} seeds"))
        if seeds - 1 > MAX_SEED:
            fail("grid", "seeds", f"a count of {int_text(seeds)} seeds goes beyond the largest seed {MAX_SEED} "
                                  "(2**63 - 1: seeds are stored as int64)")
        seeds = list(range(seeds))
    if not isinstance(seeds, list) or not seeds or not all(is_int(s) and s >= 0 for s in seeds):
        fail("grid", "seeds", f"must be a count >= 1 or a non-empty list of integers >= 0, got {values_text(seeds)}")
    if enforce_limits and len(seeds) > limits.seeds:
        fail("grid", "seeds", limits.over("seeds", f"{len(seeds):,} seeds"))
    if max(seeds) > MAX_SEED:
        fail("grid", "seeds", f"{int_text(max(seeds))} is beyond the largest seed {MAX_SEED} "
                              "(2**63 - 1: seeds are stored as int64)")
    if len(set(seeds)) != len(seeds):
        fail("grid", "seeds", f"repeated values in {values_text(seeds)}")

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
            fail("run", key, f"{int_text(value)} is beyond the integers a run can hold (|value| <= 2**63 - 1)")
    n_particles = run.get("n", RunParams.n)
    if enforce_limits and is_int(n_particles) and n_particles > limits.particles:  # before RunParams allocates them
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
                 f"refinement may add up to {most} runs (2 places x {refine.levels} levels x {len(spec.delta)} "
                 f"delta x {len(spec.seeds)} seeds) to the grid's {len(spec)}: {len(spec) + most} > max_runs = "
                 f"{refine.max_runs}; lower levels, split the spec or raise max_runs")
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
    def refuse_cost(message):
        raise SpecError("core_hours", message, source)

    cost = CostBound(spec, limits, enforce_limits, refuse_cost)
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
                raise SpecError(f"run.{err.field}", reason + at + " (default value; set it in [run])", source,
                                line_of(text, "run")) from None
            if delta in spec.delta and x_s in spec.x_s:
                cells[(delta, x_s)] = params
                samples = (params.phi_max - params.phi_0) / params.phi_step + 1
                if enforce_limits and samples > limits.samples:
                    fail("run", "phi_step", limits.over("samples", samples_text(params.phi_0, params.phi_max,
                                                                                 params.phi_step, samples)))
                cost.add(params)
    if enforce_limits:
        low, high = min(p.phi_0 for p in cells.values()), max(p.phi_max for p in cells.values())
        samples = (high - low) / spec.phi_step + 1  # the store's phi axis: every run's series spans it
        if samples > limits.samples:
            fail("run", "phi_step", limits.over("samples", samples_text(low, high, spec.phi_step, samples)))
        cost.finish()
    return spec


def _parse_refine(value, fail) -> RefineSettings:
    """[grid] x_s_refine: an inline table {levels = L[, max_runs = M]}."""
    if not isinstance(value, dict):
        fail(f"must be a table such as {{levels = 2}}, got {value_text(value)}")
    unknown = sorted(set(value) - set(REFINE_INFO))
    if unknown:
        fail(f"unknown key {unknown[0]!r} (allowed: {', '.join(REFINE_INFO)})")
    if "levels" not in value:
        fail("missing key 'levels' (bisections per refined interval)")
    levels = value["levels"]
    if not isinstance(levels, int) or isinstance(levels, bool) or not 1 <= levels <= REFINE_MAX_LEVELS:
        fail(f"levels: must be an integer in 1..{REFINE_MAX_LEVELS}, got {value_text(levels)}")
    max_runs = value.get("max_runs", REFINE_MAX_RUNS)
    if not isinstance(max_runs, int) or isinstance(max_runs, bool) or max_runs < 1:
        fail(f"max_runs: must be an integer >= 1, got {value_text(max_runs)}")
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


__all__ = [
    "STORE_SCHEMA", "GRID_DECIMALS", "GRID_FIELDS", "canonical_grid_value", "REFINE_MAX_RUNS", "REFINE_MAX_LEVELS",
    "SpecError", "RefineSettings", "SpecLimits", "MAX_PARTICLES", "MAX_SEEDS", "MAX_RUNS", "MAX_SAMPLES",
    "MAX_CORE_HOURS", "MAX_SEED", "INT64_MAX", "KeyInfo", "SWEEP_KEYS", "SWEEP_DEFAULTS", "SWEEP_INFO", "GRID_INFO",
    "REFINE_INFO", "GRID_DEFAULTS", "RunPoint", "SweepSpec", "run_id", "parse_spec", "load_spec",
]
