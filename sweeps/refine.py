"""Adaptive X_S refinement of a sweep (`[grid] x_s_refine = {levels = L, max_runs = M}`;
docs/design.md "Jamming diagram: bounds, cost model, refinement").

Per delta, the two-transition cells (sweeps.reductions rule: two transitions in more than
half of the done seeds) form a run along X_S. Its two ends are what the paper's diagram
needs: X*_S, where the gap phi_J^S - phi_J^L closes (between the last two-transition cell
and the next done one), and X_S° (docs/guide/cost.md: x_s_end), where the second line ends (between
the first cell of that run and the done cell below it). `refine_x_s` bisects those two
intervals, one point each per call, until they are no wider than the [grid] interval
they lie in divided by 2^L: with a grid spacing of 0.05 and L = 2 both ends are known to
+-0.0063. It is pure (jamming table in, new X_S out) and idempotent: on a table whose
intervals are narrow enough, or whose midpoints are already planned, it adds nothing.

`run_refined` is the shell: it runs the grid, then rounds of refinement points, each
through `sweeps.run.run_sweep` on the same store. The added points and the state of the
refinement are recorded in STORE/refinement.json (written before a round is computed, so
an interrupted sweep resumes the same points, with a sha256 of its content that every reader
checks: sweeps.store.write_checked_json), and the report lists them.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

#: the file in a store that records the refinement
REFINEMENT_FILE = "refinement.json"

FEATURES = ("x_star", "x_s_end")


def _isin(value: float, values) -> bool:
    return any(math.isclose(value, v, rel_tol=0.0, abs_tol=1e-9) for v in values)


def _grid_interval(lo: float, hi: float, grid_x_s) -> float:
    grid = sorted(grid_x_s)
    below = [g for g in grid if g <= lo + 1e-12]
    above = [g for g in grid if g >= hi - 1e-12]
    if not below or not above:
        return hi - lo
    return above[0] - below[-1]


def feature_intervals(x_s, done, two) -> dict:
    """{feature: (lo, hi)} for one delta: x_s (n,) sorted, done (n,) bool, two (n,) bool.

    x_star: (last two-transition done cell, next done cell); x_s_end: (done cell below the
    first cell of the run of two-transition cells ending at the last one, that first cell).
    A feature whose interval does not exist (no two-transition cell, or the run reaches
    the end of the grid) is absent.
    """
    x_s = np.asarray(x_s, dtype=np.float64)
    done = np.asarray(done, dtype=bool)
    two = np.asarray(two, dtype=bool) & done
    out = {}
    done_idx = np.flatnonzero(done)
    two_idx = np.flatnonzero(two)
    if two_idx.size == 0:
        return out
    a = int(two_idx[-1])
    later = done_idx[done_idx > a]
    if later.size:
        out["x_star"] = (float(x_s[a]), float(x_s[int(later[0])]))
    start = a
    for b in done_idx[done_idx < a][::-1]:
        if not two[b]:
            break
        start = int(b)
    earlier = done_idx[done_idx < start]
    if earlier.size:
        out["x_s_end"] = (float(x_s[int(earlier[-1])]), float(x_s[start]))
    return out


def refine_x_s(jam, grid_x_s, levels: int, planned: dict | None = None) -> list[dict]:
    """New X_S points where the two-transition region of each delta ends (pure).

    jam : Dataset over (delta, x_s) with n_done and two_transitions_cell (as from
    sweeps.reductions.jamming_lines); grid_x_s : the [grid] x_s values; levels : L;
    planned : {delta: [x_s, ...]} already planned at that delta (done or not), never
    proposed again. Returns [{"delta", "x_s", "level", "feature", "interval"}], the
    midpoints (rounded to 10 decimals) of the feature intervals still wider than their
    grid interval / 2^L; level = 1 for the first bisection of a grid interval, 2 for the
    second, and so on.
    """
    if levels < 1:
        raise ValueError(f"levels: must be >= 1, got {levels}")
    planned = planned or {}
    x_values = np.asarray(jam["x_s"].values, dtype=np.float64)
    order = np.argsort(x_values)
    out = []
    for i, delta in enumerate(np.asarray(jam["delta"].values, dtype=np.float64)):
        cell = jam.isel(delta=i)
        n_done = np.asarray(cell["n_done"].values, dtype=np.float64)[order]
        two = np.asarray(cell["two_transitions_cell"].values, dtype=bool)[order]
        intervals = feature_intervals(x_values[order], n_done > 0, two)
        known = [float(x) for x in planned.get(float(delta), [])] + list(x_values[order][n_done > 0])
        for feature in FEATURES:
            if feature not in intervals:
                continue
            lo, hi = intervals[feature]
            width = hi - lo
            base = _grid_interval(lo, hi, grid_x_s)
            if width <= base / 2**levels * (1.0 + 1e-6):
                continue
            mid = round(0.5 * (lo + hi), 10)
            if _isin(mid, known) or any(_isin(mid, [p["x_s"]]) and p["delta"] == float(delta) for p in out):
                continue
            level = int(round(math.log2(base / width))) + 1
            out.append({"delta": float(delta), "x_s": mid, "level": level, "feature": feature, "interval": [lo, hi]})
    return out


# --------------------------------------------------------------------------- shell


def refinement_path(store) -> Path:
    return Path(store) / REFINEMENT_FILE


def read_refinement(store) -> dict | None:
    """The store's refinement record ({"levels", "max_runs", "added": [...], "complete", "note"}), or None.

    Raises sweeps.store.DamagedFileError (a StoreError: exit 3 in sweeps.run), one line
    naming the file, when refinement.json is truncated, not UTF-8, fails its sha256 or is
    not a refinement record; files written before the checksum are read as they are.
    """
    from sweeps.store import DamagedFileError, read_checked_json

    file = refinement_path(store)
    record = read_checked_json(file)
    if record is None:
        return None
    added = record.get("added")
    if not isinstance(added, list) or not all(isinstance(p, dict) and isinstance(p.get("delta"), (int, float))
                                              and isinstance(p.get("x_s"), (int, float)) for p in added):
        raise DamagedFileError(f"{file}: damaged: 'added' is not a list of points with delta and x_s; "
                               "restore it from a backup, or remove it to plan the refinement anew")
    return record


def with_added(spec, added: list[dict]):
    """The spec with refinement points: x_s axis = grid x_s + the added values, points = grid + added.
    Points at a delta the spec does not have (another piece of a study in the same store) are left out."""
    added = [p for p in added if _isin(p["delta"], spec.delta)]
    new_x = []
    for p in added:
        if not _isin(p["x_s"], list(spec.x_s) + new_x):
            new_x.append(p["x_s"])
    entries = tuple((p["delta"], p["x_s"], tuple(sorted(p.get("overrides", {}).items()))) for p in added)
    return dataclasses.replace(spec, x_s=tuple(spec.x_s) + tuple(new_x), added=entries, grid_x_s_count=len(spec.x_s))


def _planned(added: list[dict]) -> dict:
    out: dict = {}
    for p in added:
        out.setdefault(p["delta"], []).append(p["x_s"])
    return out


def _where(p: dict) -> str:
    return f"delta={p['delta']:g} x_s={p['x_s']:g}"


def _write(store, record: dict) -> None:
    from sweeps.store import write_checked_json

    write_checked_json(refinement_path(store), record, sort_keys=True)


def _overrides(spec, point: dict, phi_low: float) -> dict:
    """phi_0 raised to the store's lowest phi where the default lies below it (the store's
    phi grid grows only upwards); nothing otherwise."""
    from granjam.params import RunParams

    params = RunParams.from_dict({**spec.run, "delta": point["delta"], "x_s": point["x_s"], "seed": spec.seeds[0]})
    if params.phi_0 < phi_low - 1e-12:
        return {"phi_0": round(phi_low, 10)}
    return {}


def run_refined(spec, run_sweep, store=None, console=None, **kwargs):
    """Run the grid of `spec`, then rounds of refinement points (module docstring) with
    run_sweep(spec, store=..., **kwargs); returns (the spec with every added point, the
    last round's SweepReport, whose records cover all points)."""
    from sweeps.reductions import jamming_lines
    from sweeps.store import open_results

    settings = spec.x_s_refine
    path = Path(store if store is not None else spec.store)
    record = read_refinement(path) or {"levels": settings.levels, "max_runs": settings.max_runs, "added": []}
    record.update({"levels": settings.levels, "max_runs": settings.max_runs, "grid_x_s": list(spec.x_s)})
    others = [p for p in record["added"] if not _isin(p["delta"], spec.delta)]  # other pieces of the study
    added = [p for p in record["added"] if _isin(p["delta"], spec.delta)]
    current = with_added(spec, added)
    report = run_sweep(current, store=path, console=console, **kwargs)
    record["complete"], record["note"] = False, ""
    for _ in range(settings.levels + 1):
        ds = open_results(path)
        jam = jamming_lines(ds).sel(delta=list(spec.delta))
        new = refine_x_s(jam, spec.x_s, settings.levels, planned=_planned(added))
        if not new:
            record["complete"] = True
            break
        extra = len(new) * len(spec.seeds)
        if len(current) + extra > settings.max_runs:
            where = ", ".join(_where(p) for p in new)
            record["note"] = (f"stopped: the next round would add {extra} runs to {len(current)}, beyond max_runs = "
                              f"{settings.max_runs} (at {where})")
            if console is not None:
                console.print(f"[bold yellow]refinement stopped[/] {record['note']}", highlight=False)
            break
        phi_low = float(ds.phi.values[0])
        for p in new:
            p["overrides"] = _overrides(spec, p, phi_low)
        added += new
        record["added"] = others + added
        _write(path, record)  # before computing: a resumed sweep redoes these points
        if console is not None:
            where = ", ".join(f"{_where(p)} ({p['feature']}, level {p['level']})" for p in new)
            console.print(f"refinement: {len(new)} new X_S point(s): {where}", highlight=False)
        current = with_added(spec, added)
        report = run_sweep(current, store=path, console=console, **kwargs)
    record["added"] = others + added
    _write(path, record)
    return current, report


__all__ = ["REFINEMENT_FILE", "FEATURES", "feature_intervals", "refine_x_s", "read_refinement", "with_added",
           "run_refined", "refinement_path"]
