"""Cost estimate of a sweep before any compute (`python -m sweeps.run SPEC --dry-run`).

Per run, `granjam.cost.estimate_run` (steps per protocol phase times a measured cost per
particle-step); per spec, the total core-hours and the wall time on W single-core
workers in the order the sweep submits them (`--order`, longest first by default). A store that already holds done runs is read, never
written: those runs are counted apart. With [grid] x_s_refine, each refinement point
that may be added is costed as the costliest grid run of its delta: the points land on
the ends of the second line, where the minimisations next to merging transitions are
longest, and measured they cost 0.8-6x the mean grid run of their delta but at most
0.65x the costliest grid cell (benchmarks/refinement_cost_check.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from granjam.cost import CostModelError, estimate_run, makespan_s, measured_points, points_text


@dataclass
class SpecEstimate:
    """rows: [(RunPoint, RunEstimate or None, done: bool)]; refine_runs / refine_core_s: the
    most the refinement may add; workers and order: the worker count and the submission
    order (granjam.cost.run_order) of the wall-time estimate."""

    rows: list
    workers: int
    order: str = "longest"
    refine_runs: int = 0
    refine_core_s: float = 0.0
    notes: list = field(default_factory=list)

    @property
    def todo(self) -> list:
        return [r for r in self.rows if not r[2]]

    @property
    def core_s(self) -> float:
        """Core-seconds of the runs not yet done (grid and planned refinement points)."""
        return sum(e.core_s for _, e, _ in self.todo if e is not None)

    @property
    def wall_s(self) -> float:
        return makespan_s([e.core_s for _, e, _ in self.todo if e is not None], self.workers, self.order)

    @property
    def unknown(self) -> int:
        return sum(1 for _, e, _ in self.rows if e is None)


def estimate_spec(spec, workers: int, store=None, order: str = "longest") -> SpecEstimate:
    """Estimate every run of `spec`; runs the store at `store` (read only) holds as done are
    marked; the wall time is for `workers` taking the runs in `order`."""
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

            record = read_refinement(path)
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
                     f"(measured: {measured_points(protocol)}; benchmarks/qs_cost_table.py adds rows)")
    out = SpecEstimate(rows=rows, workers=workers, order=order, notes=notes)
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


def _hms(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def summary_line(est: SpecEstimate) -> str:
    """One line: runs to compute, core-hours, wall time on the workers (and the refinement's most)."""
    todo = est.todo
    # runs without a cost model add nothing to core_s: say so in the figure itself, never a bare 0.00
    modelled = sum(1 for _, e, _ in todo if e is not None)
    scope = f" for the {modelled} with a cost model" if modelled < len(todo) else ""
    line = (f"estimate: {len(todo)} run(s) to compute ({len(est.rows) - len(todo)} already done), "
            f"{est.core_s / 3600:.2f} core-hours{scope}, wall {_hms(est.wall_s)} on {est.workers} worker(s) "
            f"({'in grid order' if est.order == 'grid' else est.order + ' first'})")
    if est.refine_runs:
        wall = (est.core_s + est.refine_core_s) / est.workers
        line += (f"; refinement: up to {est.refine_runs} more run(s), ~{est.refine_core_s / 3600:.2f} core-hours "
                 f"(total at most ~{(est.core_s + est.refine_core_s) / 3600:.2f} core-hours, wall ~{_hms(max(wall, est.wall_s))})")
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
            cells = [" / ".join(f"{e.steps.get(name, 0):,}" for name in phases), f"{e.total_steps:,}", f"{e.core_s:,.1f}"]
        table.add_row(f"{p.delta:g}", f"{p.x_s:g}", str(p.seed), str(params.n), f"{params.phi_0:g}-{params.phi_max:g}",
                      *cells, "done" if done else "to do")
    return table


__all__ = ["SpecEstimate", "estimate_spec", "summary_line", "run_table"]
