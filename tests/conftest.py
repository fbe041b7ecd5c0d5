"""Shared fixtures: a session-wide 2-worker Dask LocalCluster (one single-threaded process each)."""

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SWEEP_TESTS = ROOT / "tests" / "sweeps"
for entry in (str(ROOT), str(SWEEP_TESTS)):
    if entry not in sys.path:
        sys.path.insert(0, entry)


def worker_env() -> dict:
    """Environment of test workers: single-threaded, the repository and the test helpers importable."""
    path = os.pathsep.join(
        [str(ROOT), str(SWEEP_TESTS)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    )
    return {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONPATH": path}


@pytest.fixture(scope="session")
def dask_cluster():
    """A LocalCluster of 2 worker processes, 1 thread each, shared by the whole session."""
    import logging

    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, env=worker_env(),
                           dashboard_address=None, silence_logs=logging.ERROR)
    yield cluster
    cluster.close()


@pytest.fixture(scope="session")
def dask_client(dask_cluster):
    from distributed import Client

    # not the session's default client: code that builds no client of its own (the docs' code
    # blocks, xarray reads) computes in this process, where relative paths mean what they say
    with Client(dask_cluster, set_as_default=False) as client:
        client.wait_for_workers(2, timeout=60)
        yield client
