"""Cost estimate of a sweep before any compute (`python -m sweeps.run SPEC --dry-run`).

Per run, `granjam.cost.estimate_run` (steps per protocol phase times a measured CPU cost per
particle-step); per spec, the total core-hours (CPU time) and the wall time on W single-core
workers in the order the sweep submits them (`--order`, longest first by default). When the
Numba cache lacks the runs' kernels (sweeps.kernels.cache_state), the one compilation the
coordinator does before its workers start is added to both (granjam.cost.compile_s). A store
that already holds done runs is read, never written: those runs are counted apart. With
[grid] x_s_refine, each refinement point that may be added is costed as the costliest grid
run of its delta: the points land on the ends of the second line, where the minimisations
next to merging transitions are longest, and measured they cost 0.8-6x the mean grid run of
their delta but at most 0.65x the costliest grid cell (studies/refinement_cost_check.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from granjam.cost import CostModelError, compile_s, estimate_run, makespan_s, measured_points, points_text


def hms(seconds: float | None) -> str:
    """`seconds` (s) as H:MM:SS, rounded to the second; "unknown" for None or a non-finite value."""
    if seconds is None or not math.isfinite(seconds):
        return "unknown"
    seconds = int(round(seconds))
    return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"

@dataclass
class SpecEstimate:
    """rows: [(RunPoint, RunEstimate or None, done: bool)]; refine_runs / refine_core_s: the
    most the refinement may add; workers and order: the worker count and the submission
    order (granjam.cost.run_order) of the wall-time estimate; compile_s: CPU seconds of the
    one compilation before the runs (0 when the cache is warm or the workers are not this
    machine's); cache: "warm", "cold", "unknown" (counted as cold) or "remote" (a
    --scheduler cluster's workers, which warm up on their own); resuming: how many of the runs
    to compute hold a checkpoint in the store (counted whole: what share of a run's cost a
    checkpoint holds is not known, and a quasi-static run's slow minimisations come late)."""

    rows: list
    workers: int
    order: str = "longest"
    refine_runs: int = 0
    refine_core_s: float = 0.0
    notes: list = field(default_factory=list)
    compile_s: float = 0.0
    cache: str = "warm"
    resuming: int = 0

    @property
    def todo(self) -> list:
        return [r for r in self.rows if not r[2]]

    @property
    def runs_core_s(self) -> float:
        """Core-seconds (CPU) of the runs not yet done (grid and planned refinement points)."""
        return sum(e.core_s for _, e, _ in self.todo if e is not None)

    @property
    def core_s(self) -> float:
        """Core-seconds (CPU) of the runs not yet done and of the compilation, if any."""
        return self.runs_core_s + (self.compile_s if self.todo else 0.0)

    @property
    def wall_s(self) -> float:
        """Wall seconds: the compilation (before the workers start), then the runs on the workers."""
        runs = makespan_s([e.core_s for _, e, _ in self.todo if e is not None], self.workers, self.order)
        return runs + (self.compile_s if self.todo else 0.0)

    @property
    def unknown(self) -> int:
        return sum(1 for _, e, _ in self.rows if e is None)


def estimate_spec(spec, workers: int, store=None, order: str = "longest", local: bool = True) -> SpecEstimate:
    """Estimate every run of `spec`; runs the store at `store` (read only) holds as done are
    marked; the wall time is for `workers` taking the runs in `order`. local: the workers are
    this machine's (a LocalCluster): a cold Numba cache adds one compilation (sweeps.kernels);
    else (a --scheduler cluster) compilation is the workers' own and is not counted."""
    from sweeps import store as _store

    path = Path(store if store is not None else spec.store)
    done = set()
    if (path / "zarr.json").exists():
        try:
            info = _store.read_store_info(path) or {}
        except _store.StoreError:
            info = {}
        for rid in info.get("runs", {}):
            record = _store.read_status(path, rid)
            if record and record.get("status") == "done":
                done.add(rid)
        if spec.x_s_refine is not None:
            from sweeps.refine import read_refinement, with_added

            try:
                record = read_refinement(path)
            except _store.StoreError:  # a damaged refinement.json: the sweep itself refuses it (exit 3)
                record = None
            if record:
                spec = with_added(spec, record.get("added", []))
    rows, notes, uncalibrated = [], [], {}
    for p in spec.points():
        try:
            est = estimate_run(p.params)
        except CostModelError as err:
            est = None
            if err.uncalibrated is not None:
                protocol, delta, x_s = err.uncalibrated
                points = uncalibrated.setdefault(protocol, [])
                if (delta, x_s) not in points:
                    points.append((delta, x_s))
            elif str(err) not in notes:
                notes.append(str(err))
        rows.append((p, est, p.run_id in done))
    # one note per protocol, not per run: a spec's uncalibrated runs often number dozens
    for protocol, points in uncalibrated.items():
        notes.append(f"no {protocol} calibration near {points_text(points)} "
                     f"(measured: {measured_points(protocol)}; studies/calibration/qs_cost_table.py adds rows)")
    out = SpecEstimate(rows=rows, workers=workers, order=order, notes=notes)
    out.resuming = sum(1 for point, _, is_done in rows
                       if not is_done and _store.checkpoint_path(path, point.run_id).exists())
    if not local:
        out.cache = "remote"
    else:
        from sweeps.kernels import cache_state

        protocols = {p.params.protocol for p, _, _ in out.todo}
        warm = cache_state(protocols) if protocols else True
        out.cache = {True: "warm", False: "cold", None: "unknown"}[warm]
        if warm is not True:
            out.compile_s = compile_s(protocols)
    if spec.x_s_refine is not None:
        per_delta = {}
        for p, est, _ in rows[: len(spec.delta) * spec.n_grid_x_s * len(spec.seeds)]:
            if est is not None:
                per_delta.setdefault(p.delta, []).append(est.core_s)
        already = len(spec.added) * len(spec.seeds)
        most = spec.x_s_refine.most_added(len(spec.delta), len(spec.seeds)) - already
        out.refine_runs = max(0, most)
        share = out.refine_runs / max(1, len(per_delta))
        out.refine_core_s = sum(share * max(c) for c in per_delta.values() if c)
    return out


#: progress (fraction of a run's phases) from which a running run's own pace enters its remaining time
PACE_FRACTION = 0.05


def run_remaining_s(expected_s: float, fraction: float, so_far_s: float) -> float:
    """Seconds a running run still needs.

    Parameters
    ----------
    expected_s : float
        The run's expected total seconds (the done runs of its cell, or the cost model).
    fraction : float
        Its progress, 0 to 1 (granjam.protocol's fraction of its phases).
    so_far_s : float
        Seconds it has run so far.

    Returns
    -------
    float
        The largest of: its unfinished share of expected_s; expected_s less its time so
        far; once it is past PACE_FRACTION, its own pace (so_far_s / fraction) over the
        unfinished share. A run slower than expected (a loaded machine) keeps its pace; no
        run short of the end counts as 0.
    """
    fraction = min(max(float(fraction), 0.0), 1.0)
    out = max(expected_s * (1.0 - fraction), expected_s - so_far_s)
    if fraction >= PACE_FRACTION:
        out = max(out, so_far_s / fraction * (1.0 - fraction))
    return max(out, 0.0)


def summary_line(est: SpecEstimate) -> str:
    """One line: runs to compute, core-hours, wall time on the workers (and the refinement's most)."""
    todo = est.todo
    # runs without a cost model add nothing to core_s: say so in the figure itself, never a bare 0.00
    modelled = sum(1 for _, e, _ in todo if e is not None)
    scope = f" for the {modelled} with a cost model" if modelled < len(todo) else ""
    compiling = ""
    if est.compile_s and todo:
        why = "the Numba cache is cold" if est.cache == "cold" else "the Numba cache's state is unknown"
        compiling = f", {hms(est.compile_s)} of it compiling the kernels once ({why})"
    elif est.cache == "remote" and todo:
        compiling = ", the workers' own compilation not counted (python -m cluster.warmup warms them)"
    line = (f"estimate: {len(todo)} run(s) to compute ({len(est.rows) - len(todo)} already done), "
            f"{est.core_s / 3600:.2f} core-hours (CPU time){scope}, wall {hms(est.wall_s)} on {est.workers} worker(s) "
            f"({'in grid order' if est.order == 'grid' else est.order + ' first'}){compiling}")
    if est.resuming:
        line += f"; {est.resuming} of them resume from a checkpoint (counted whole)"
    if est.refine_runs:
        wall = (est.runs_core_s + est.refine_core_s) / est.workers + (est.compile_s if todo else 0.0)
        line += (f"; refinement: up to {est.refine_runs} more run(s), ~{est.refine_core_s / 3600:.2f} core-hours "
                 f"(total at most ~{(est.core_s + est.refine_core_s) / 3600:.2f} core-hours, "
                 f"wall ~{hms(max(wall, est.wall_s))})")
    if est.unknown:
        line += f"; {est.unknown} run(s) without a cost model ({'; '.join(est.notes)})"
    return line


def run_table(est: SpecEstimate):
    """A rich Table: one row per run with its estimated steps per phase and core-seconds."""
    from rich.table import Table

    phases = []
    for _, e, _ in est.rows:
        for name in (e.steps if e is not None else {}):
            if name not in phases:
                phases.append(name)
    table = Table(title="estimated cost per run (granjam.cost)")
    for col in ("delta", "x_s", "seed", "N", "phi range", f"steps ({' / '.join(phases)})", "steps", "core-s", "status"):
        table.add_column(col, justify="right")
    for p, e, done in est.rows:
        params = p.params
        if e is None:
            cells = ["-", "-", "-"]
        else:
            steps = " / ".join(f"{e.steps.get(name, 0):,}" for name in phases)
            cells = [steps, f"{e.total_steps:,}", f"{e.core_s:,.1f}"]
        table.add_row(f"{p.delta:g}", f"{p.x_s:g}", str(p.seed), str(params.n), f"{params.phi_0:g}-{params.phi_max:g}",
                      *cells, "done" if done else "to do")
    return table


__all__ = ["SpecEstimate", "estimate_spec", "summary_line", "run_table", "run_remaining_s", "PACE_FRACTION"]
