"""Compile and cache the Numba kernels with one tiny run (image build, job start-up).

    python -m cluster.warmup

Workers then load the kernels from the cache (NUMBA_CACHE_DIR) instead of compiling them
at their first task.
"""

from __future__ import annotations

import argparse
import sys
import time

from granjam.provenance import add_version_argument


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(
        prog="python -m cluster.warmup",
        description="Compile the engine's Numba kernels and write them to the on-disk cache (NUMBA_CACHE_DIR, "
        "else granjam/**/__pycache__) with one tiny run (N = 100), so that workers load them instead of "
        "compiling at their first task. Takes 1-3 minutes with a cold cache, seconds with a warm one.",
    )
    add_version_argument(parser)
    return parser


#: the protocols (granjam.params.RunParams.protocol) whose kernels warm_up compiles by default
PROTOCOLS = ("dynamic", "quasistatic", "quasistatic_unload")


def warm_up(protocols=PROTOCOLS) -> float:
    """Compile (or load from the cache) every kernel a run of these protocols uses.

    Parameters
    ----------
    protocols : iterable of str
        Protocol names; the quasi-static ones add the FIRE minimiser's kernels (one tiny
        quasi-static run) to those of the dynamic protocol, which every protocol uses.

    Returns
    -------
    float
        Wall seconds it took.
    """
    from granjam.params import RunParams
    from granjam.protocol import run_protocol

    t0 = time.perf_counter()
    tiny = RunParams(n=100, delta=0.5, x_s=0.3, rate_compress=1e-2, rate_load=1e-2, phi_step=0.01, relax_max_time=20.0)
    run_protocol(tiny)
    if any(p != "dynamic" for p in protocols):
        run_protocol(tiny.replace(protocol="quasistatic_unload", phi_0=0.6, phi_max=0.66))
    return time.perf_counter() - t0


def main(argv=None) -> int:
    build_parser().parse_args(argv)
    print(f"granjam kernels compiled and cached in {warm_up():.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
