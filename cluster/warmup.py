"""Compile and cache the Numba kernels with one tiny run (image build, job start-up).

    python -m cluster.warmup

Workers then load the kernels from the cache (NUMBA_CACHE_DIR) instead of compiling them
at their first task.
"""

import time

from granjam.params import RunParams
from granjam.protocol import run_protocol


def main() -> None:
    t0 = time.perf_counter()
    run_protocol(RunParams(n=100, delta=0.5, x_s=0.3, rate_compress=1e-2, rate_load=1e-2, phi_step=0.01, relax_max_time=20.0))
    print(f"granjam kernels compiled and cached in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
