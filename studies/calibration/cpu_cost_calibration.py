"""CPU-time calibration of the cost model (granjam/cost.py): seconds per particle-step and per sample.

    python studies/calibration/cpu_cost_calibration.py [--part all|runs|compile] [--out FILE]
    python studies/calibration/cpu_cost_calibration.py --from-json FILE   # the package data file, no timing

(FILE: studies/results/cpu_cost_calibration.json by default.)

Runs, one after another in this process (one thread), short protocol runs of the default
sweep's settings (sweeps/default.toml [run]: N = 500, its rates and phi_step, the default
phi bounds) at every delta of the dynamic calibration and two X_S each, two of them again at
N = 2000 (does the cost per particle-step depend on N?), and quasi-static runs
("quasistatic_unload", N = 1000, default settings but fire_force_tol 1e-6, the tolerance of
the quasi-static table's runs) at a few (delta, X_S) of the quasi-static
table. Per run it measures the CPU time of the thread (time.thread_time: CPU, not wall, so
other jobs on the machine do not count) and, apart, the CPU time of the analysis
(_Run.measure / sample / fine_sample: contacts, statistics, Q~l, kept configurations).

Writes the record to --out, per run: CPU seconds, analysis CPU seconds, particle-steps,
samples (as granjam.cost counts them); and, once the record holds both parts, the values
`derive` makes of it to the package data file granjam/data/cpu_cost.json (--data-out),
which granjam.cost reads:
- "calibration": [[delta, CPU seconds per particle-step]], the median over the dynamic
  runs at that delta of (CPU - analysis) / particle-steps;
- "sample_s": the median over the dynamic runs of analysis CPU / (samples x N);
- "qs_calibration": [[delta, CPU seconds per particle-step]] of the quasi-static runs
  (FIRE steps and their dynamic compression and loading), analysis apart as above;
- "qs_sample_s": the median over the quasi-static runs of analysis CPU / (samples x N),
  samples = grid samples + bisection points;
- "compile_s": {"dynamic": CPU seconds of `python -m sweeps.kernels --protocol dynamic` with
  NUMBA_CACHE_DIR a new empty folder (a fresh clone: compile every kernel of a dynamic run,
  the process's start included), "quasistatic": what `--protocol quasistatic_unload` then
  adds (the FIRE kernels), less a warm load}, the median over COMPILE_REPEATS fresh folders.
The runs' compilation is done before their timings (a warm-up run). --part runs or
--part compile measures one part and keeps the other from the --out file; "commands"
lists the command of each part. --from-json FILE writes the package data file from the
record FILE (its raw runs; derived values in it are not read) without measuring.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from granjam import calibration, protocol
from granjam.cost import QS_REFERENCE_FORCE_TOL, grid_intervals
from granjam.params import RunParams
from sweeps.spec import load_spec

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "studies" / "results"
#: the package data file the derived values go to (granjam.cost reads it)
DATA_OUT = ROOT / "granjam" / "data" / "cpu_cost.json"
DESCRIPTION = ("CPU-time costs of the cost model (granjam.cost), measured on one thread with both cores of the "
               "2-core machine busy: calibration and qs_calibration [[delta, CPU s per particle-step]] of the "
               "dynamic and quasi-static protocols (analysis apart), sample_s and qs_sample_s (CPU s per particle "
               "and sample of the analysis), compile_s (CPU s of compiling the kernels with a cold cache: the "
               "dynamic protocol's, and what the quasi-static ones add)")
#: the record's keys that `derive` makes: not written into the record (they live in the package data file)
DERIVED = ("calibration", "sample_s", "qs_calibration", "qs_sample_s", "compile_s")

#: dynamic calibration points: every delta of granjam.cost.CALIBRATION at two X_S (delta 1: monodisperse;
#: delta 0.15 and 0.2 at X_S 0.05 and 0.1, where N = 500 still exceeds the minimum-image limit)
DYNAMIC_POINTS = ([(d, x) for d in (0.15, 0.2) for x in (0.05, 0.1)]
                  + [(d, x) for d in (0.25, 0.3, 0.41, 0.5, 0.73) for x in (0.1, 0.4)] + [(1.0, 0.0)])
#: points run again at N = 2000
LARGE_N_POINTS = [(0.3, 0.4), (0.73, 0.4)]
#: quasi-static points (rows of granjam.cost.QS_FIRE_STEPS), N = 1000 (10-15 CPU-s each)
QS_POINTS = [(0.22, 0.4), (0.3, 0.4), (0.73, 0.4), (1.0, 0.0)]


#: parameters the default spec resolved for its first point, left to each point's own defaults
RESOLVED = {"phi_0": None, "phi_max": None, "skin": None}


class AnalysisClock:
    """CPU seconds of this thread inside the protocol's analysis methods (nested calls counted once)."""

    METHODS = ("measure", "sample", "fine_sample")

    def __init__(self):
        self.cpu_s = 0.0
        self.depth = 0
        self.saved = {}

    def __enter__(self):
        for name in self.METHODS:
            original = self.saved[name] = getattr(protocol._Run, name)
            setattr(protocol._Run, name, self._timed(original))
        return self

    def _timed(self, original):
        clock = self

        def timed(*args, **kwargs):
            if clock.depth == 0:
                start = time.thread_time()
            clock.depth += 1
            try:
                return original(*args, **kwargs)
            finally:
                clock.depth -= 1
                if clock.depth == 0:
                    clock.cpu_s += time.thread_time() - start

        return timed

    def __exit__(self, *exc):
        for name, original in self.saved.items():
            setattr(protocol._Run, name, original)


def measure(params: RunParams) -> dict:
    """One run: its CPU seconds, the analysis part, particle-steps and the model's sample count."""
    with AnalysisClock() as clock:
        t0, c0 = time.perf_counter(), time.thread_time()
        result = protocol.run_protocol(params)
        cpu, wall = time.thread_time() - c0, time.perf_counter() - t0
    _, intervals = grid_intervals(params)
    stats = result.stats
    samples = 2 * (intervals + 1) + int(stats.get("bisection_points", 0))
    row = {"protocol": params.protocol, "delta": params.delta, "x_s": params.x_s, "n": params.n, "seed": params.seed,
           "cpu_s": cpu, "wall_s": wall, "analysis_cpu_s": clock.cpu_s, "particle_steps": int(stats["particle_steps"]),
           "samples": samples,
           "compute_s_per_particle_step": (cpu - clock.cpu_s) / stats["particle_steps"],
           "analysis_s_per_sample_particle": clock.cpu_s / (samples * params.n)}
    for key in ("fire_steps", "minimizations", "bisection_points"):
        if key in stats:
            row[key] = int(stats[key])
    print(f"{params.protocol} delta={params.delta} x_s={params.x_s} N={params.n}: {cpu:.1f} CPU-s "
          f"({clock.cpu_s:.1f} analysis), {row['compute_s_per_particle_step']:.3g} s per particle-step", flush=True)
    return row


def per_delta(rows: list[dict]) -> list[list[float]]:
    """[[delta, median seconds per particle-step]] over the rows of each delta, 3 significant digits."""
    deltas = sorted({r["delta"] for r in rows})
    return [[d, float(f"{statistics.median(r['compute_s_per_particle_step'] for r in rows if r['delta'] == d):.3g}")]
            for d in deltas]


#: fresh caches the compilation is measured in
COMPILE_REPEATS = 2


def kernels_cpu_s(cache: str, protocol: str) -> dict:
    """One `python -m sweeps.kernels --protocol P` with NUMBA_CACHE_DIR=cache: its report (cpu_s, compiled, loaded)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": cache, "NUMBA_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "sweeps.kernels", "--protocol", protocol], cwd=ROOT, env=env,
                          capture_output=True, text=True, check=True)
    return json.loads(done.stdout.splitlines()[-1])


def compile_part() -> dict:
    """CPU seconds of compiling with a cold cache: the dynamic kernels, the quasi-static ones added (docstring)."""
    rows = []
    for _ in range(COMPILE_REPEATS):
        with tempfile.TemporaryDirectory(prefix="numba_cold_") as cache:
            rows.append({"dynamic_cold": kernels_cpu_s(cache, "dynamic"),
                         "quasistatic_after_dynamic": kernels_cpu_s(cache, "quasistatic_unload"),
                         "dynamic_warm": kernels_cpu_s(cache, "dynamic")})
        print(f"compile: {rows[-1]}", flush=True)
    return {"compile_runs": rows}


def compile_seconds(rows: list[dict]) -> dict:
    """{"dynamic", "quasistatic"} CPU seconds of compiling from the compile part's rows (module docstring), 0.1 s."""
    dynamic = statistics.median(r["dynamic_cold"]["cpu_s"] for r in rows)
    added = statistics.median(r["quasistatic_after_dynamic"]["cpu_s"] - r["dynamic_warm"]["cpu_s"] for r in rows)
    return {"dynamic": round(dynamic, 1), "quasistatic": round(added, 1)}


def median_3g(values) -> float:
    """The median, to 3 significant digits."""
    return float(f"{statistics.median(values):.3g}")


def derive(record: dict) -> dict:
    """The cost model's CPU-time values from a record's raw measurements (module docstring).

    Parameters
    ----------
    record : dict
        As --out holds it: "runs" {"dynamic": [...], "quasistatic": [...]} (rows of `measure`)
        and "compile_runs" (rows of `compile_part`). Derived keys in it are not read.

    Returns
    -------
    dict
        calibration, qs_calibration ([[delta, CPU s per particle-step]]), sample_s,
        qs_sample_s (CPU s per particle and sample) and compile_s ({"dynamic", "quasistatic"}, CPU s).
    """
    runs = record["runs"]
    return {
        "calibration": per_delta(runs["dynamic"]),
        "sample_s": median_3g(r["analysis_s_per_sample_particle"] for r in runs["dynamic"]),
        "qs_calibration": per_delta(runs["quasistatic"]),
        "qs_sample_s": median_3g(r["analysis_s_per_sample_particle"] for r in runs["quasistatic"]),
        "compile_s": compile_seconds(record["compile_runs"]),
    }


def write_package_data(record: dict, record_file: str, command: str, out: Path = DATA_OUT) -> dict:
    """Write the package data file of `derive(record)` (record read from, or written to, record_file)."""
    return calibration.write(out, "cpu_cost", derive(record), command=command, description=DESCRIPTION,
                             record={"file": record_file, "commands": record.get("commands", {})})


def _shown(path) -> str:
    """path relative to the repository root where it lies inside it (what the data file records)."""
    path = Path(path).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=("all", "runs", "compile"), default="all")
    parser.add_argument("--out", default=str(RESULTS / "cpu_cost_calibration.json"), help="the record")
    parser.add_argument("--data-out", type=Path, default=DATA_OUT, help="the package data file (default %(default)s)")
    parser.add_argument("--from-json", type=Path, default=None, metavar="FILE",
                        help="only write --data-out from the record FILE (no measurement)")
    args = parser.parse_args(argv)
    command = " ".join(["python", "studies/calibration/cpu_cost_calibration.py",
                        *(argv if argv is not None else sys.argv[1:])])
    if args.from_json is not None:
        document = write_package_data(json.loads(args.from_json.read_text()), _shown(args.from_json), command,
                                      args.data_out)
        print(json.dumps(document["values"]))
        print(f"wrote {args.data_out}")
        return 0
    out = json.loads(Path(args.out).read_text()) if args.part != "all" and Path(args.out).exists() else {}
    for key in DERIVED:  # an older record's copies: the package data file holds them now
        out.pop(key, None)
    out.setdefault("commands", {})
    if args.part in ("all", "runs"):
        out.update(runs_part())
        out["commands"]["runs"] = command
    if args.part in ("all", "compile"):
        out.update(compile_part())
        out["commands"]["compile"] = command
    out["cores"] = os.cpu_count()
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    if "runs" in out and "compile_runs" in out:
        document = write_package_data(out, _shown(args.out), command, args.data_out)
        print(json.dumps(document["values"]))
        print(f"wrote {args.out} and {args.data_out}")
    else:
        print(f"wrote {args.out}; {args.data_out} needs both parts (--part all, or the other part too)")
    return 0


def runs_part() -> dict:
    """The per-particle-step and per-sample CPU costs (module docstring) and every run measured."""
    from cluster.warmup import warm_up

    warm_up()  # compile (or load) every kernel outside the timings
    base = load_spec().points()[0].params  # the default sweep's run settings
    load_start = os.getloadavg()
    dynamic = []
    for delta, x_s in DYNAMIC_POINTS:
        point = RunParams.from_dict({**base.to_dict(), "delta": delta, "x_s": x_s, **RESOLVED})
        dynamic.append(measure(point))
    large = []
    for delta, x_s in LARGE_N_POINTS:
        point = RunParams.from_dict({**base.to_dict(), "delta": delta, "x_s": x_s, "n": 2000, **RESOLVED})
        large.append(measure(point))
    # at the tolerance of the runs QS_FIRE_STEPS counts, whose steps these prices multiply
    quasistatic = [measure(RunParams(n=1000, delta=d, x_s=x, protocol="quasistatic_unload",
                                     fire_force_tol=QS_REFERENCE_FORCE_TOL)) for d, x in QS_POINTS]
    return {
        "load_average_at_start": load_start, "load_average_at_end": os.getloadavg(),
        "clock": "time.thread_time (CPU seconds of the one thread running the protocol)",
        "runs": {"dynamic": dynamic, "dynamic_n2000": large, "quasistatic": quasistatic},
    }


if __name__ == "__main__":
    sys.exit(main())
