"""Reading a study store: the documented readers, each one operation on a fresh StudyStore.

open_results is the recommended reader (docs/guide); load_configurations and
load_fine_series read a run's own Zarr groups; run_records, damaged_runs and find_run_id
answer from the runs' status files and the store's run index.
"""

from __future__ import annotations

import xarray as xr

from sweeps.store.study import StudyStore


def run_records(path) -> dict[str, dict]:
    """{run_id: status record} of every run of the store that has a status."""
    return StudyStore(path).records()


def open_results(path, only_done: bool = True, verify: bool = False) -> xr.Dataset:
    """The study's scalar series as one labelled, lazily loaded (dask) Dataset.

    The recommended reader. Plain ``xarray.open_zarr(path)`` sees the same variables,
    attributes and per-run coordinates, but those coordinates are the copy the sweep
    coordinator keeps as runs finish (stale if it died; the next sweep on the store
    refreshes them), and it masks nothing; this function reads every run's status.json,
    the source of truth, checks the runs' files, and masks the runs that are not done.
    A done run whose recorded files are missing or of another size (with verify: or
    another crc32) is "damaged": its chunks are never read. Every chunk read is checked
    against its recorded crc32.

    Parameters
    ----------
    path : str or os.PathLike
        The study store.
    only_done : bool
        Values of runs that are not done are NaN (a partially written run is never visible).
    verify : bool
        Also compare the crc32 of every recorded file before reading (sizes are always compared).

    Returns
    -------
    xarray.Dataset
        The series over (delta, x_s, seed, branch, phi), sorted coordinates, with per-run
        coordinates over (delta, x_s, seed): run_id, status ("done", "damaged", "failed",
        "missing") and the run metadata steps, dt, wall_s, cpu_s, compile_s, particle_steps
        and x_s_realised (the X_S of the run's rounded particle counts; x_s_realised and cpu_s
        are NaN for runs stored before they were recorded). Variables and units: the
        reference page "Store schema".

    Raises
    ------
    StoreError
        When path holds no sweep store.
    StoreReadError
        When a chunk read does not match its recorded crc32; names the run id, variable and file.
    """
    return StudyStore(path).open_results(only_done, verify)


def damaged_runs(path, verify: bool = False) -> dict[str, list[str]]:
    """{run_id: problems} of the done runs whose recorded files are missing, resized or (verify) altered."""
    return StudyStore(path).damaged_runs(verify)


def find_run_id(path, delta: float, x_s: float, seed: int) -> str:
    """The run id of grid point (delta, x_s, seed) in the store; KeyError if the store has none."""
    return StudyStore(path).find_run_id(delta, x_s, seed)


def load_configurations(path, delta: float, x_s: float, seed: int) -> list:
    """Kept configurations of run (delta, x_s, seed).

    Parameters
    ----------
    path : str or os.PathLike
        The study store.
    delta, x_s : float
        Size ratio and small-particle concentration of the run (its grid values).
    seed : int
        Seed of the run.

    Returns
    -------
    list of granjam.protocol.Configuration
        Each with label, branch, phi, pos (N, 3) float64 in r_L, radius (N,) in r_L, species
        (N,) int8, box (edge in r_L) and q6 (N,).

    Raises
    ------
    KeyError
        When the store has no such run or the run is not done.
    StoreReadError
        When a file of the run's configurations is missing, altered or unreadable.
    """
    return StudyStore(path).load_configurations(delta, x_s, seed)


def load_fine_series(path, delta: float, x_s: float, seed: int):
    """The unloading `fine` series of run (delta, x_s, seed), loaded into memory.

    Parameters
    ----------
    path : str or os.PathLike
        The study store.
    delta, x_s : float
        Size ratio and small-particle concentration of the run (its grid values).
    seed : int
        Seed of the run.

    Returns
    -------
    xarray.Dataset or None
        The observables at every grid point and at the sub-samples taken near transitions
        (dim "sample", phi decreasing); attrs["resolution"] is the finest phi spacing. None
        when the run stored none.

    Raises
    ------
    KeyError
        When the store has no such run or the run is not done.
    StoreReadError
        When a file of the run's fine series is missing, altered or unreadable.
    """
    return StudyStore(path).load_fine_series(delta, x_s, seed)
