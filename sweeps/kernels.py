"""The Numba kernels of a sweep's runs: compiled once per machine before the workers start.

A worker process that finds a kernel missing from the on-disk cache (NUMBA_CACHE_DIR, else
granjam/**/__pycache__) compiles it at its first task: 1-3 minutes of one core, paid by
every worker at once on a fresh clone. `python -m sweeps.run` with its own LocalCluster
therefore fills the cache first, in one subprocess with the workers' single-thread
environment (`warm_up_kernels`, which runs cluster.warmup.warm_up), and only then starts
the workers, which load the kernels in a second or so. Workers of a --scheduler cluster
warm up on their own (`python -m cluster.warmup` in their image or job script).

`cache_state` tells, without compiling anything, whether the cache holds the kernels of a
set of protocols (the dry-run's and the start line's estimate count one compilation when
it does not). `python -m sweeps.kernels` is the warm-up subprocess; it prints one JSON line.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import dataclass

#: modules whose kernels a run of the dynamic protocol calls (its entry points and their callees)
DYNAMIC_MODULES = ("granjam.engine.forces", "granjam.engine.integrate", "granjam.engine.neighbors",
                   "granjam.analysis.contacts", "granjam.analysis.order")
#: modules a quasi-static run adds (the FIRE minimiser)
QUASISTATIC_MODULES = ("granjam.engine.fire",)


def kernel_modules(protocols) -> tuple[str, ...]:
    """The modules whose Numba kernels runs of these protocols use."""
    extra = QUASISTATIC_MODULES if any(p != "dynamic" for p in protocols) else ()
    return DYNAMIC_MODULES + extra


def _dispatchers(modules) -> list:
    """The cached (cache=True) Numba dispatchers defined in these modules."""
    from numba.core.registry import CPUDispatcher

    out = []
    for name in modules:
        module = importlib.import_module(name)
        out += [value for value in vars(module).values() if isinstance(value, CPUDispatcher)
                and value.__module__ == name and type(value._cache).__name__ != "NullCache"]
    return out


def _has_valid_entry(dispatcher) -> bool:
    """Whether the dispatcher's cache index holds an entry this process would load: written by
    this Numba version for this source file as it is now (numba's source stamp), this
    machine (the code generator's magic tuple) and this bytecode. Uses numba's cache
    internals; cache_state turns any error into "cannot tell"."""
    cache = dispatcher._cache
    index = cache._cache_file._load_index()  # {} when absent, of another numba version or another source stamp
    codegen = dispatcher.targetctx.codegen()
    _, magic, code = cache._index_key(None, codegen)
    return any(key[1] == magic and key[2] == code for key in index)


def cache_state(protocols=("dynamic",)) -> bool | None:
    """Whether the Numba cache holds the kernels of runs of these protocols, without compiling.

    Every module of `kernel_modules(protocols)` must have a kernel with a valid cache entry
    (`_has_valid_entry`): a fresh clone, an edited kernel file, another Numba version or
    another CPU leave a module without one. A kernel added to a module that has others
    cached is not seen (the warm-up then compiles it and says so).

    Returns
    -------
    bool or None
        True when warm, False when cold, None when it cannot tell (numba's cache internals
        are not as expected).
    """
    try:
        by_module = {name: _dispatchers([name]) for name in kernel_modules(protocols)}
        return all(any(_has_valid_entry(d) for d in found) for found in by_module.values())
    except Exception as err:  # noqa: BLE001 - a prediction only; the warm-up measures
        logging.getLogger(__name__).debug("numba cache state unknown (%s: %s)", type(err).__name__, err)
        return None


@dataclass(frozen=True)
class WarmUp:
    """What the warm-up did: wall and CPU seconds of its process, kernels compiled and kernels loaded.

    compiled / loaded count numba's cache misses and hits over the kernels of the warmed
    modules (compiled > 0: the cache was cold for some).
    """

    wall_s: float
    cpu_s: float
    compiled: int
    loaded: int

    @property
    def cold(self) -> bool:
        return self.compiled > 0

    def line(self) -> str:
        """The coordinator's one line about it."""
        if self.cold:
            return (f"compiled the kernels in {self.wall_s:.0f} s ({self.cpu_s:.0f} CPU-s, once for all workers; "
                    "the workers load them from the cache)")
        return f"kernels loaded from the cache in {self.wall_s:.0f} s"


def warm_up_kernels(protocols, env: dict | None = None, timeout_s: float | None = None) -> WarmUp:
    """Compile or load the kernels of these protocols in one subprocess (`python -m sweeps.kernels`).

    Parameters
    ----------
    protocols : iterable of str
        The protocols of the sweep's runs.
    env : dict, optional
        Variables set in the subprocess on top of this process's environment (the workers'
        single-thread settings, sweeps.dask_cluster.WORKER_ENV).
    timeout_s : float, optional
        Seconds after which the subprocess is killed (subprocess.TimeoutExpired).

    Returns
    -------
    WarmUp
        Wall seconds measured here (process start included), CPU seconds and the kernel
        counts the subprocess reports.

    Raises
    ------
    RuntimeError
        The subprocess failed (its last line of standard error in the message).
    """
    command = [sys.executable, "-m", "sweeps.kernels"]
    for protocol in sorted(set(protocols)):
        command += ["--protocol", protocol]
    t0 = time.perf_counter()
    done = subprocess.run(command, env={**os.environ, **(env or {})}, capture_output=True, text=True,
                          timeout=timeout_s, check=False)
    wall = time.perf_counter() - t0
    lines = done.stdout.strip().splitlines()
    if done.returncode != 0 or not lines:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"kernel warm-up exited {done.returncode}: {last}")
    report = json.loads(lines[-1])
    return WarmUp(wall_s=wall, cpu_s=float(report["cpu_s"]), compiled=int(report["compiled"]),
                  loaded=int(report["loaded"]))


def _counts(modules) -> tuple[int, int]:
    """(cache misses, cache hits) over the dispatchers of these modules (numba's compile stats)."""
    misses = hits = 0
    for dispatcher in _dispatchers(modules):
        stats = dispatcher.stats
        misses += sum(stats.cache_misses.values())
        hits += sum(stats.cache_hits.values())
    return misses, hits


def main(argv=None) -> int:
    """The warm-up subprocess: cluster.warmup.warm_up, then one JSON line (cpu_s, wall_s, compiled, loaded)."""
    parser = argparse.ArgumentParser(prog="python -m sweeps.kernels",
                                     description="Compile or load the Numba kernels of runs of these protocols and "
                                     "print one JSON line: CPU and wall seconds, kernels compiled and loaded.")
    parser.add_argument("--protocol", action="append", default=[], help="a protocol of the runs (repeatable; "
                        "default: dynamic)")
    args = parser.parse_args(argv)
    protocols = args.protocol or ["dynamic"]
    from cluster.warmup import warm_up

    c0 = time.process_time()
    wall = warm_up(protocols)
    compiled, loaded = _counts(kernel_modules(protocols))
    print(json.dumps({"cpu_s": time.process_time() - c0, "wall_s": wall, "compiled": compiled, "loaded": loaded}))
    return 0


__all__ = ["WarmUp", "cache_state", "kernel_modules", "warm_up_kernels"]


if __name__ == "__main__":
    sys.exit(main())
