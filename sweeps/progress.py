"""What a sweep shows while and after it runs: the live progress display, the summary table
and the one-line messages of the coordinator (sweeps.run).

Nothing here computes or stores anything: the display is fed the workers' progress events
(sweeps.tasks.PROGRESS_TOPIC) and the finished runs' status records.
"""

from __future__ import annotations

import threading
import time

from sweeps.estimate import hms, run_remaining_s


class Progress:
    """Live counts of a sweep (done / running / failed of total, elapsed, ETA).

    Fed by the workers' progress events (topic PROGRESS_TOPIC) and by completed futures.
    On a terminal it is a rich live panel; otherwise a line every `interval_s`. The ETA is
    the wall time of the runs left on the workers (granjam.cost.makespan_s): a running run
    counts for what it still needs (sweeps.estimate.run_remaining_s), a queued one for its
    expected seconds, both scaled by the measured speed (wall time of the runs finished so
    far over their estimate) once one has finished. Without any cost model it extrapolates
    the elapsed time over the progress made.

    Parameters
    ----------
    total : int
        Runs of the sweep.
    already_done : int
        Runs done before this invocation.
    console : rich.console.Console or None
        Where the display goes (default: standard error).
    enabled : bool
        Show anything at all.
    interval_s : float
        Seconds between two lines when the console is not a terminal.
    expected : list of (str, float or None) or None
        (run_id, seconds) of the runs to do in submission order: the cost model's
        core-seconds, None for a run without one.
    workers : int
        How many runs run at once.
    """

    def __init__(self, total: int, already_done: int, console=None, enabled: bool = True, interval_s: float = 10.0,
                 expected=None, workers: int = 1):
        from rich.console import Console

        self.total = total
        self.done = already_done
        self.done_before = already_done
        self.failed = 0
        self.fractions: dict[str, float] = {}
        self.t0 = time.monotonic()
        known = [s for _, s in (expected or []) if s is not None]
        fill = sum(known) / len(known) if known else None  # a run without a cost model: the mean of those with one
        self.expected = {rid: (s if s is not None else fill) for rid, s in (expected or [])} if known else {}
        self.queue = [rid for rid, _ in (expected or [])]
        self.workers = max(1, int(workers))
        self.started: dict[str, float] = {}
        self.ended: set[str] = set()
        self.measured_s = self.modelled_s = 0.0
        self.console = console or Console(stderr=True)
        self.enabled = enabled
        self.interval_s = interval_s
        self._live = None
        self._stop = threading.Event()
        self._thread = None
        self._lock = threading.Lock()

    def on_event(self, event) -> None:
        _, msg = event
        with self._lock:
            if msg.get("event") == "end":
                self.fractions.pop(msg["run_id"], None)
            elif msg["run_id"] not in self.ended:
                self.started.setdefault(msg["run_id"], time.monotonic())
                self.fractions[msg["run_id"]] = float(msg.get("fraction", 0.0))

    def finished(self, run_id: str, status: str, record: dict | None = None) -> None:
        """A run's task ended with `status`; `record` (its status record) gives its wall time."""
        with self._lock:
            self.fractions.pop(run_id, None)
            self.ended.add(run_id)
            if status == "done":
                self.done += 1
            else:
                self.failed += 1
            wall = (record or {}).get("wall_s")
            if status == "done" and isinstance(wall, (int, float)) and self.expected.get(run_id):
                self.measured_s += float(wall)
                self.modelled_s += self.expected[run_id]

    def eta_s(self) -> float:
        """Wall seconds until the runs left are done (class docstring); NaN when nothing tells yet."""
        from granjam.cost import makespan_s

        now = time.monotonic()
        with self._lock:
            fractions = dict(self.fractions)
            ended = set(self.ended)
            partial = sum(fractions.values())
            finished_now = self.done - self.done_before + self.failed + partial
            speed = self.measured_s / self.modelled_s if self.modelled_s > 0 else 1.0
        if not self.expected:
            elapsed = now - self.t0
            remaining = self.total - self.done - self.failed - partial
            return elapsed / finished_now * remaining if finished_now > 0.05 else float("nan")
        busy = [run_remaining_s(self.expected[rid] * speed, f, now - self.started.get(rid, now))
                for rid, f in fractions.items() if rid in self.expected]
        queued = [self.expected[rid] * speed for rid in self.queue if rid not in ended and rid not in fractions]
        return makespan_s(queued, max(self.workers, len(busy)), "grid", busy=busy)

    def line(self) -> str:
        with self._lock:
            running = len(self.fractions)
        elapsed = time.monotonic() - self.t0
        eta = self.eta_s()
        eta_s = "--" if eta != eta else hms(eta)
        return (f"runs: {self.done} done, {running} running, {self.failed} failed of {self.total}  "
                f"elapsed {hms(elapsed)}  ETA {eta_s}")

    def __rich__(self):
        from rich.progress_bar import ProgressBar
        from rich.table import Table

        grid = Table.grid(padding=(0, 1))
        grid.add_row(ProgressBar(total=max(self.total, 1), completed=self.done + self.failed, width=40), self.line())
        return grid

    def __enter__(self):
        if not self.enabled:
            return self
        if self.console.is_terminal:
            from rich.live import Live

            self._live = Live(self, console=self.console, refresh_per_second=2, transient=False)
            self._live.__enter__()
        else:
            self._thread = threading.Thread(target=self._ticker, daemon=True)
            self._thread.start()
        return self

    def _ticker(self):
        while not self._stop.wait(self.interval_s):
            self.console.print(self.line(), highlight=False, markup=False)

    def __exit__(self, *exc):
        self._stop.set()
        if self._live is not None:
            self._live.__exit__(*exc)
        elif self.enabled:
            self.console.print(self.line(), highlight=False, markup=False)


def summary_table(spec, report):
    """The summary of a sweep as rich Tables.

    Parameters
    ----------
    spec : sweeps.spec.SweepSpec
        The sweep.
    report : sweeps.run.SweepReport
        What the sweep did (its status records).

    Returns
    -------
    (rich.table.Table, rich.table.Table or None)
        One row per (delta, x_s): runs done / failed / missing, mean wall time [s] and
        particle-steps/s; then the failed runs with their reasons (None when none failed).
    """
    from rich.table import Table
    from rich.text import Text

    title = f"sweep {spec.name!r}: {report.done}/{report.total} done, {report.failed} failed  (store {report.store})"
    table = Table(title=Text(title))
    for col in ("delta", "x_s", "done", "failed", "missing", "mean wall [s]", "particle-steps/s"):
        table.add_column(col, justify="right")
    failures = []
    by_point = {}
    for point in spec.points():
        by_point.setdefault((point.delta, point.x_s), []).append(report.records.get(point.run_id))
    for (delta, x_s), records in by_point.items():
        done = [r for r in records if r and r.get("status") == "done"]
        failed = [r for r in records if r and r.get("status") == "failed"]
        failures += failed
        wall = sum(r.get("wall_s") or 0.0 for r in done)
        psteps = sum(r.get("particle_steps") or 0 for r in done)
        table.add_row(
            f"{delta:g}", f"{x_s:g}", str(len(done)), str(len(failed)), str(len(records) - len(done) - len(failed)),
            f"{wall / len(done):.1f}" if done else "-", f"{psteps / wall:.3g}" if wall > 0 else "-",
        )
    fail_table = None
    if failures:
        fail_table = Table(title="failed runs")
        for col in ("run_id", "delta", "x_s", "seed", "reason"):
            fail_table.add_column(col)
        for r in failures:
            fail_table.add_row(r["run_id"], f"{r['delta']:g}", f"{r['x_s']:g}", str(r["seed"]),
                               Text(r.get("reason", "")))
    return table, fail_table


def say(console, label: str, style: str, message: str) -> None:
    """One line: a styled label, then the message as plain text (no rich markup: "[grid]" stays)."""
    from rich.text import Text

    console.print(Text.assemble((label + ":", style), " ", message), highlight=False, soft_wrap=True)


def cpu_text(report) -> str:
    """", X core-hours of CPU (...)": the CPU time of the runs this invocation computed (cpu_s) and of its
    kernel compilation; "" when it computed none. `report` is a sweeps.run.SweepReport."""
    done = [report.records.get(rid) or {} for rid in report.computed]
    done = [r for r in done if r.get("status") == "done"]
    warm = report.warm_up
    compiled = warm.cpu_s if warm is not None and warm.cold else 0.0
    if not done and not compiled:
        return ""
    cpu = sum(float(r.get("cpu_s") if r.get("cpu_s") is not None else r.get("wall_s") or 0.0) for r in done)
    parts = [f"{len(done)} run(s)"] + ([f"{compiled:.0f} CPU-s compiling the kernels"] if compiled else [])
    return f"; {(cpu + compiled) / 3600:.3g} core-hours of CPU ({', '.join(parts)})"


__all__ = ["Progress", "cpu_text", "hms", "say", "summary_table"]
