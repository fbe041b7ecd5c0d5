"""The Dask cluster a sweep runs on: a LocalCluster of single-threaded worker processes
(with the kernels compiled once before it starts), or a client of a running scheduler.

sweeps.run picks one of them; cluster/ (SLURM, Docker) starts its own workers with the
same WORKER_ENV.
"""

from __future__ import annotations

import logging
import os
import subprocess
import warnings

from sweeps.progress import say

#: environment of LocalCluster workers: one single-threaded process per core
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: seconds to wait for a scheduler (--scheduler) to answer before exit code 4
CONNECT_TIMEOUT_S = 10.0


def make_local_cluster(workers: int | None = None):
    """A LocalCluster of single-threaded worker processes with WORKER_ENV.

    Parameters
    ----------
    workers : int or None
        Worker processes; None: one per core.

    Returns
    -------
    distributed.LocalCluster
    """
    from distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    # a busy port: the cluster takes another one and the dashboard line says which
    warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
    # CRITICAL: the sweep says itself what went wrong (summary, status.json, one line and an exit
    # code); a worker's "Compute Failed" lines for a task that raised (a refused write) would not be one line
    return LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, env=dict(WORKER_ENV),
        dashboard_address=":8787", silence_logs=logging.CRITICAL,
    )


class ClusterUnreachable(RuntimeError):
    """The Dask scheduler named with --scheduler did not answer (exit code 4)."""


def connect(scheduler: str, timeout_s: float = CONNECT_TIMEOUT_S, workers: int | None = None):
    """A client of a running Dask scheduler.

    Parameters
    ----------
    scheduler : str
        Its address, e.g. "tcp://127.0.0.1:8786".
    timeout_s : float
        Seconds to wait for it to answer.
    workers : int or None
        Wait (at least 60 s) until this many workers have joined.

    Returns
    -------
    distributed.Client

    Raises
    ------
    ValueError
        `scheduler` is not an address.
    ClusterUnreachable
        No answer within `timeout_s`, or fewer than `workers` workers.
    """
    from distributed import Client

    try:
        client = Client(scheduler, timeout=timeout_s)
    except ValueError as err:
        raise ValueError(f"--scheduler {scheduler}: not a scheduler address ({err}); "
                         "e.g. tcp://127.0.0.1:8786") from None
    except (OSError, TimeoutError) as err:
        raise ClusterUnreachable(f"scheduler {scheduler}: no answer within {timeout_s:g} s "
                                 f"({type(err).__name__}: {err}); start it or name another with --scheduler") from None
    if workers:
        try:
            client.wait_for_workers(workers, timeout=max(timeout_s, 60.0))
        except TimeoutError:
            have = len(client.scheduler_info().get("workers", {}))
            client.close()
            raise ClusterUnreachable(f"scheduler {scheduler}: {have} worker(s) after {max(timeout_s, 60.0):g} s, "
                                     f"--workers asked for {workers}") from None
    return client


#: protocol sets whose kernels this process has warmed up already (a refined sweep runs several rounds)
_WARMED: set = set()
#: seconds after which the warm-up subprocess is given up (the workers then compile for themselves)
WARM_UP_TIMEOUT_S = 1800.0


def warm_up_once(protocols, console=None):
    """Compile or load the Numba kernels of these protocols once, before a LocalCluster starts
    (sweeps.kernels.warm_up_kernels, in one subprocess with WORKER_ENV), and print one line
    on `console` (default: standard output, as the estimate line, so that standard error
    ends with the one message line): how long it took and whether it compiled. Skipped
    (None) when this process did it already; a failed warm-up is named on that line and the
    sweep goes on (each worker then compiles for itself).

    Parameters
    ----------
    protocols : iterable of str
        RunParams.protocol values of the runs to do.
    console : rich.console.Console or None
        Where the line goes (default: standard output).

    Returns
    -------
    sweeps.kernels.WarmUp or None
        How the warm-up went; None when skipped or failed.
    """
    from rich.console import Console

    from sweeps.kernels import warm_up_kernels

    key = frozenset(protocols)
    if key in _WARMED:
        return None
    console = console or Console()
    try:
        warm = warm_up_kernels(key, env=WORKER_ENV, timeout_s=WARM_UP_TIMEOUT_S)
    except (RuntimeError, OSError, ValueError, subprocess.TimeoutExpired) as err:
        say(console, "kernel warm-up failed", "bold yellow", f"{err}; each worker compiles the kernels itself")
        return None
    _WARMED.add(key)
    console.print(warm.line(), highlight=False, markup=False, soft_wrap=True)
    return warm


def worker_count(client) -> int:
    """Threads of the client's workers (one run each), at least 1."""
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # noqa: BLE001 - only the ETA uses it
        return 1


def client_of(cluster):
    """A distributed.Client of `cluster` (a LocalCluster)."""
    from distributed import Client

    return Client(cluster)


__all__ = ["CONNECT_TIMEOUT_S", "WARM_UP_TIMEOUT_S", "WORKER_ENV", "ClusterUnreachable", "client_of", "connect",
           "make_local_cluster", "warm_up_once", "worker_count"]
