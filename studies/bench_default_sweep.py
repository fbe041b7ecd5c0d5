"""Wall and CPU time of the default sweep as a user runs it, on a cold and a warm Numba cache (a benchmark).

    python -m studies.bench_default_sweep [--repeats 3] [--out studies/results/default_sweep.json]

The source tree (granjam/, sweeps/, cluster/) is copied without any Numba cache into a
temporary folder, and every command runs there (working directory and PYTHONPATH), so the
cache of this checkout is neither used nor changed. Each repeat:

1. cold: `python -m sweeps.run --store TMP/cold-<i>.zarr --no-report --no-progress` with
   NUMBA_CACHE_DIR a new empty folder (a fresh clone): the coordinator compiles the kernels
   once, then its LocalCluster (one worker per core) runs the embedded default spec
   (sweeps/default.toml, 12 runs of N = 500);
2. warm: the same command into TMP/warm-<i>.zarr with the cache that run filled.

Each command is timed from its start to its exit (cluster start-up included): wall time,
and CPU time of its whole process tree (resource.getrusage(RUSAGE_CHILDREN): the
coordinator, the warm-up subprocess and the worker processes, all waited for). The medians
over the repeats are compared with the cost model's estimate of the same sweep
(granjam.cost: the runs' core-seconds, plus one compilation when cold; the wall time on the
workers, longest first), and the cold wall time with the warm one plus the compilation
(the target: no more than that). Then, in another fresh cache: the CPU time of compiling
the dynamic protocol's kernels, of adding the quasi-static ones (FIRE), and of loading them
warm (python -m sweeps.kernels), whose differences granjam.cost.COMPILE_S copies
("compile_cpu_s"); and `python -m sweeps.report` of the last warm store, timed. The load
average is recorded before and after every command: on a shared machine other jobs slow
the wall times (CPU times much less).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: what the copied tree holds: the packages a sweep imports
PACKAGES = ("granjam", "sweeps", "cluster")
#: the coordinator's line about the warm-up (sweeps.kernels.WarmUp.line)
COMPILED = re.compile(r"compiled the kernels in (\d+) s \((\d+) CPU-s")
LOADED = re.compile(r"kernels loaded from the cache in (\d+) s")


def children_cpu_s() -> float:
    """User + system CPU seconds of every child process waited for so far (and of theirs)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(cmd: list[str], cwd: Path, env: dict) -> dict:
    """Run `cmd` to its end: wall seconds, CPU seconds of its process tree, exit code, output, load averages."""
    load_before = os.getloadavg()
    c0, t0 = children_cpu_s(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=False)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": children_cpu_s() - c0, "exit": proc.returncode,
            "stdout": proc.stdout, "stderr": proc.stderr, "load_average_before": load_before,
            "load_average_after": os.getloadavg()}


def sweep_record(result: dict, store: Path) -> dict:
    """What one sweep command measured: its times, the warm-up line and the runs' own cpu_s / wall_s sums."""
    from sweeps.store import run_records

    records = run_records(store) if store.exists() else {}
    out = {k: result[k] for k in ("wall_s", "cpu_s", "exit", "load_average_before", "load_average_after")}
    compiled, loaded = COMPILED.search(result["stderr"]), LOADED.search(result["stderr"])
    out["warm_up"] = (compiled or loaded).group(0) if (compiled or loaded) else None
    out["compiled"] = compiled is not None
    if compiled:
        out["compile_wall_s"], out["compile_cpu_s"] = float(compiled.group(1)), float(compiled.group(2))
    out["runs_done"] = sum(1 for r in records.values() if r.get("status") == "done")
    out["runs_cpu_s"] = sum(r.get("cpu_s") or 0.0 for r in records.values())
    out["runs_wall_s"] = sum(r.get("wall_s") or 0.0 for r in records.values())
    out["runs_compile_s"] = sum(r.get("compile_s") or 0.0 for r in records.values())
    out["stdout_tail"] = result["stdout"].splitlines()[-1:]
    out["stderr_tail"] = result["stderr"].splitlines()[-3:]
    return out


def estimate(workers: int) -> dict:
    """The cost model's figures for the default sweep: runs' core-seconds, compilation, wall on `workers`."""
    from granjam.cost import compile_s, estimate_run, makespan_s
    from sweeps.spec import load_spec

    points = load_spec().points()
    runs = [estimate_run(p.params).core_s for p in points]
    compiling = compile_s({p.params.protocol for p in points})
    return {"runs_core_s": sum(runs), "compile_cpu_s": compiling, "warm_cpu_s": sum(runs),
            "cold_cpu_s": sum(runs) + compiling, "warm_wall_s": makespan_s(runs, workers),
            "cold_wall_s": makespan_s(runs, workers) + compiling}


def kernels_cpu(tree: Path, env: dict, protocol: str) -> dict:
    """One `python -m sweeps.kernels --protocol P` in `tree`: its own report (CPU, kernels compiled and loaded)."""
    result = timed([sys.executable, "-m", "sweeps.kernels", "--protocol", protocol], tree, env)
    if result["exit"] != 0:
        raise RuntimeError(f"sweeps.kernels --protocol {protocol}: {result['stderr'].strip()[-500:]}")
    return {**json.loads(result["stdout"].splitlines()[-1]), "process_wall_s": result["wall_s"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3, help="cold + warm sweeps each (default 3)")
    parser.add_argument("--out", default=str(ROOT / "studies" / "results" / "default_sweep.json"))
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats: must be >= 1")
    tmp = Path(tempfile.mkdtemp(prefix="bench_default_"))
    tree = tmp / "tree"
    ignore = shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc", "*.pyc")
    for name in PACKAGES:
        shutil.copytree(ROOT / name, tree / name, ignore=ignore)
    base_env = {**os.environ, "PYTHONPATH": str(tree)}
    base_env.pop("NUMBA_CACHE_DIR", None)
    where = subprocess.run([sys.executable, "-c", "import granjam; print(granjam.__file__)"], cwd=tree, env=base_env,
                           capture_output=True, text=True, check=True).stdout.strip()
    if not Path(where).is_relative_to(tree):
        raise RuntimeError(f"the copied tree is not what runs (granjam from {where})")
    sweep = [sys.executable, "-m", "sweeps.run", "--no-report", "--no-progress", "--store"]
    cold, warm = [], []
    try:
        for i in range(args.repeats):
            cache = Path(tempfile.mkdtemp(prefix="numba_cold_", dir=tmp))
            env = {**base_env, "NUMBA_CACHE_DIR": str(cache)}
            for runs, name in ((cold, f"cold-{i}.zarr"), (warm, f"warm-{i}.zarr")):
                store = tmp / name
                runs.append(sweep_record(timed(sweep + [str(store)], tree, env), store))
                print(f"{name}: wall {runs[-1]['wall_s']:.1f} s, CPU {runs[-1]['cpu_s']:.1f} s, "
                      f"{runs[-1]['warm_up']}, exit {runs[-1]['exit']}", flush=True)
        report = timed([sys.executable, "-m", "sweeps.report", str(tmp / f"warm-{args.repeats - 1}.zarr")], tree,
                       {**base_env, "NUMBA_CACHE_DIR": str(cache)})
        fresh = {**base_env, "NUMBA_CACHE_DIR": tempfile.mkdtemp(prefix="numba_kernels_", dir=tmp)}
        kernels = {"dynamic_cold": kernels_cpu(tree, fresh, "dynamic"),
                   "quasistatic_after_dynamic": kernels_cpu(tree, fresh, "quasistatic_unload"),
                   "dynamic_warm": kernels_cpu(tree, fresh, "dynamic")}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    def med(runs, key):
        values = [r[key] for r in runs if key in r]
        return statistics.median(values) if values else float("nan")

    workers = os.cpu_count() or 1
    est = estimate(workers)
    measured = {"cold_wall_s": med(cold, "wall_s"), "cold_cpu_s": med(cold, "cpu_s"),
                "warm_wall_s": med(warm, "wall_s"), "warm_cpu_s": med(warm, "cpu_s"),
                "compile_wall_s": med(cold, "compile_wall_s"), "compile_cpu_s": med(cold, "compile_cpu_s")}
    added = kernels["quasistatic_after_dynamic"]["cpu_s"] - kernels["dynamic_warm"]["cpu_s"]
    compile_cpu = {"dynamic": round(measured["compile_cpu_s"], 1), "quasistatic": round(added, 1)}
    out = {
        "command": "python -m studies.bench_default_sweep " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(), "repeats": args.repeats,
        "timed_commands": [("NUMBA_CACHE_DIR=<empty> python -m sweeps.run --no-report --no-progress "
                            "--store TMP/cold-<i>.zarr"),
                           ("NUMBA_CACHE_DIR=<that cache> python -m sweeps.run --no-report --no-progress "
                            "--store TMP/warm-<i>.zarr"), "python -m sweeps.report TMP/warm-<last>.zarr"],
        "cpu_clock": "resource.getrusage(RUSAGE_CHILDREN): user + system CPU of the command's whole process tree",
        "median": measured,
        "cold_minus_warm_wall_s": measured["cold_wall_s"] - measured["warm_wall_s"],
        "cold_within_warm_plus_one_compilation":
            measured["cold_wall_s"] <= measured["warm_wall_s"] + measured["compile_wall_s"],
        "estimate": est,
        "estimate_over_measured": {"cold_cpu": est["cold_cpu_s"] / measured["cold_cpu_s"],
                                   "warm_cpu": est["warm_cpu_s"] / measured["warm_cpu_s"],
                                   "cold_wall": est["cold_wall_s"] / measured["cold_wall_s"],
                                   "warm_wall": est["warm_wall_s"] / measured["warm_wall_s"]},
        "compile_cpu_s": compile_cpu, "kernels": kernels,
        "cold": cold, "warm": warm,
        "report_s": report["wall_s"], "report_exit": report["exit"],
        "report_output_tail": report["stdout"].splitlines()[-2:],
    }
    print(json.dumps({k: out[k] for k in ("median", "estimate", "estimate_over_measured", "compile_cpu_s",
                                          "cold_within_warm_plus_one_compilation")}, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    from sweeps.spec import load_spec

    total = len(load_spec().points())
    ok = all(r["exit"] == 0 and r["runs_done"] == total for r in cold + warm) and report["exit"] == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
