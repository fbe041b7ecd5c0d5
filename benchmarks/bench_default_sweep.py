"""Wall time of the default sweep and of its report, as a user runs them (a benchmark, not a test).

    python benchmarks/bench_default_sweep.py [--out benchmarks/results/default_sweep.json]

1. `python -m cluster.warmup` compiles and caches the Numba kernels (not timed: a fresh
   clone pays this once, ~1 minute);
2. `python -m sweeps.run --store TMP/default.zarr --no-report --no-progress`: the embedded
   default spec (sweeps/default.toml, 12 runs of N = 500) on a LocalCluster with one
   worker per core, timed from the command's start to its exit (cluster start-up included);
3. `python -m sweeps.report TMP/default.zarr`: the report of that store, timed the same way.
The load average before and after is recorded: on a shared machine other jobs slow both.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def timed(cmd: list[str]) -> tuple[float, int, str]:
    """(wall seconds, exit code, the command's standard output)."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    return time.perf_counter() - t0, proc.returncode, proc.stdout


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "default_sweep.json"))
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_default_"))
    store = tmp / "default.zarr"
    try:
        warm_s, warm_rc, _ = timed([sys.executable, "-m", "cluster.warmup"])
        load_before = os.getloadavg()
        sweep_s, sweep_rc, sweep_tail = timed([sys.executable, "-m", "sweeps.run", "--store", str(store),
                                               "--no-report", "--no-progress"])
        load_mid = os.getloadavg()
        report_s, report_rc, report_tail = timed([sys.executable, "-m", "sweeps.report", str(store)])
        load_after = os.getloadavg()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = {
        "command": "python benchmarks/bench_default_sweep.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
        "timed_commands": ["python -m sweeps.run --store TMP/default.zarr --no-report --no-progress",
                           "python -m sweeps.report TMP/default.zarr"],
        "warmup_s": warm_s, "warmup_exit": warm_rc,
        "sweep_s": sweep_s, "sweep_exit": sweep_rc, "report_s": report_s, "report_exit": report_rc,
        "load_average_before": load_before, "load_average_after_sweep": load_mid, "load_average_after_report": load_after,
        "sweep_output_tail": sweep_tail.splitlines()[-1:], "report_output_tail": report_tail.splitlines()[-2:],
    }
    print(json.dumps(out, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0 if sweep_rc == 0 and report_rc == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
