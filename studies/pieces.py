"""Running a study's pieces through the sweep service, time-boxed and resumable.

A study is a folder of sweep specs, one store per spec (a *piece*). `run_pieces` starts
`python -m sweeps.run SPEC --order cheapest` for each piece (the cheapest runs first, so that
a piece stopped early holds as many whole runs as it can), as many at a time as the cores
allow, and stops them all (SIGTERM, which a sweep takes as a first Ctrl-C) when the time box
ends or on an interrupt. Done runs stay in the stores and running ones resume from their last
checkpoint when the same command runs again. Used by studies.path_dependence and
studies.second_line_onset.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def store_path(spec, base: Path) -> Path:
    """The store of a spec: its [sweep] store, relative to `base` unless absolute."""
    return (base / spec.store).resolve() if not Path(spec.store).is_absolute() else Path(spec.store)


def sweep_command(spec_file: Path, workers: int) -> list[str]:
    """The sweep of one piece."""
    return [sys.executable, "-m", "sweeps.run", str(spec_file), "--order", "cheapest",
            "--workers", str(workers), "--no-progress"]


def child_env() -> dict:
    """The environment of a piece's sweep: this checkout first on PYTHONPATH."""
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(
            [str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
        ),
    }


def interrupt(signum, frame):
    """SIGTERM handler: stop as Ctrl-C does (once: the stop is then under way)."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def plan(runs: dict[str, int], workers: int, parallel: int) -> list[tuple[str, int, int]]:
    """[(piece, workers of its sweep, slots it takes)] in the order of `runs` ({piece: runs}): a
    piece of one run takes one slot and one worker, a larger piece `workers` workers and
    min(workers, parallel) slots (so it runs alone at --workers 2 --parallel 2)."""
    out = []
    for name, n_runs in runs.items():
        w = 1 if n_runs <= 1 else min(workers, n_runs)
        out.append((name, w, max(1, min(w, parallel))))
    return out


def stop(processes: list[subprocess.Popen]) -> None:
    """SIGTERM to each (a sweep stops as on a first Ctrl-C; a runner started in the background by a
    script passes SIGINT on ignored), SIGKILL to those still running 120 s later (runs resume
    from their last checkpoint)."""
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
    until = time.monotonic() + 120.0
    for process in processes:
        try:
            process.wait(timeout=max(0.0, until - time.monotonic()))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def run_pieces(names: list[str], base: Path, hours: float | None, *, load: Callable, command: Callable,
               workers: int = 2, parallel: int = 2, poll_s: float = 1.0, label: str = "study") -> int:
    """Run the pieces in their order, as many at a time as their slots allow (`plan`), for at most
    `hours` in all.

    Parameters
    ----------
    names : list of str
        The pieces, in the order to start them.
    base : Path
        Directory the specs' relative store paths start from (the sweeps' working directory).
    hours : float or None
        Wall-time budget of the whole command; None for no limit.
    load : callable
        load(name) -> SweepSpec of a piece.
    command : callable
        command(name, workers) -> the argument list of its sweep.
    workers, parallel : int
        Workers of a piece with more than one run; cores in use at once.
    poll_s : float
        Seconds between looks at the running sweeps.
    label : str
        Name of the study in the last line printed.

    Returns
    -------
    int
        0 when every piece exited 0, 130 when the time box or an interrupt stopped the
        command before that, otherwise the first nonzero exit code in piece order.
    """
    queue = plan({name: len(load(name)) for name in names}, workers, parallel)
    t0 = time.monotonic()
    deadline = None if hours is None else t0 + hours * 3600.0
    running: dict[str, tuple[subprocess.Popen, int, float, object]] = {}
    codes: dict[str, int] = {}
    stopped = None  # why the command stopped early
    logs = {}
    try:
        while queue or running:
            for name, (process, _slots, started, log) in list(running.items()):
                code = process.poll()
                if code is None:
                    continue
                log.close()
                del running[name]
                codes[name] = code
                print(f"{name}: finished, exit {code} after {(time.monotonic() - started) / 3600:.2f} h"
                      + ("" if code == 0 else f" (see {logs[name]})"), flush=True)
            if deadline is not None and time.monotonic() >= deadline and (queue or running):
                stopped = f"stopped after {hours} h"
                break
            free = parallel - sum(slots for _, slots, _, _ in running.values())
            while queue and queue[0][2] <= free:
                name, w, slots = queue.pop(0)
                logs[name] = store_path(load(name), base).with_suffix(".log")
                logs[name].parent.mkdir(parents=True, exist_ok=True)
                log = open(logs[name], "a")  # noqa: SIM115 - closed when the piece ends
                process = subprocess.Popen(command(name, w), cwd=base, env=child_env(), stdout=log,
                                           stderr=subprocess.STDOUT)
                running[name] = (process, slots, time.monotonic(), log)
                free -= slots
                print(f"{name}: started ({len(load(name))} run(s), --workers {w}; output in {logs[name]})",
                      flush=True)
            if queue or running:
                time.sleep(poll_s)
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM to this runner (`interrupt`): stop the sweeps the same way
        stopped = "interrupted"
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # once: the stop is under way
        deadline_wait = time.monotonic() + 5.0  # Ctrl-C in a terminal reaches the sweeps too: let them start
        for process, *_ in running.values():
            try:
                process.wait(timeout=max(0.0, deadline_wait - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    stop([process for process, *_ in running.values()])
    for name, (process, _slots, _started, log) in running.items():
        log.close()
        codes[name] = process.returncode
        print(f"{name}: {stopped}; run the same command again to continue", flush=True)
    for name, *_ in queue:
        print(f"{name}: not started ({stopped})", flush=True)
    print(f"{label} run: {len(codes)} piece(s) run, {len(queue)} not started, "
          f"after {(time.monotonic() - t0) / 3600:.2f} h", flush=True)
    if stopped is not None:
        return 130
    return next((codes[n] for n in names if codes.get(n, 0) != 0), 0)


def study_parser(doc: str, specs: Path, out: Path, out_help: str, parallel: bool = False) -> argparse.ArgumentParser:
    """The command line of a study with `run` and `reduce` (studies.path_dependence,
    studies.second_line_onset): --base, --pieces, --hours, --workers (and --parallel), --out,
    --specs, --replace-conflicts."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("action", choices=("run", "reduce"))
    parser.add_argument("--base", default=str(ROOT), help="directory the specs' relative store paths start from")
    parser.add_argument("--pieces", nargs="+", default=None, help="run: only these pieces (default: all, in order)")
    parser.add_argument("--hours", type=float, default=None, help="run: wall-time budget of the whole command")
    if parallel:
        parser.add_argument("--parallel", type=int, default=2,
                            help="run: cores in use at once (one-run pieces at a time)")
    parser.add_argument("--workers", type=int, default=2, help="run: LocalCluster workers of a piece")
    parser.add_argument("--out", default=str(out), help=out_help)
    parser.add_argument("--specs", default=str(specs), help="folder of the study's spec files")
    parser.add_argument("--replace-conflicts", action="store_true",
                        help="reduce: a run whose store and ledger differ takes the store's values, named in the notes")
    return parser


def run_arguments_error(args: argparse.Namespace, names: list[str], known: list[str]) -> str | None:
    """Why `run` cannot start with these arguments (unknown pieces, a count or --hours not
    positive), or None."""
    unknown = [n for n in names if n not in known]
    if unknown:
        return f"--pieces: expected some of {', '.join(known)}, got {', '.join(unknown)}"
    counts = [name for name in ("parallel", "workers") if hasattr(args, name)]
    if any(getattr(args, name) < 1 for name in counts) or (args.hours is not None and not args.hours > 0):
        return ", ".join(f"--{name}" for name in counts) + " and --hours must be positive"
    return None


def stop_on_sigterm() -> None:
    """`kill PID` stops the pieces as Ctrl-C does (signals are set from the main thread only)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, interrupt)
