"""Where a study store keeps what: its folder layout, dimension names and paths (docs/design.md "Store").

Layout of a store directory ``PATH``::

    PATH/zarr.json              root group; attributes["granjam_sweep"] hold the study's
                                shared run parameters, phi_step, variable list and the
                                run index {run_id: [delta, x_s, seed]} (coordinator only)
    PATH/delta, x_s, seed,      coordinates
         branch, phi
    PATH/<variable>             one array per scalar series, dims (delta, x_s, seed,
                                branch, phi), chunks (1, 1, 1, 2, n_phi), fill NaN
    PATH/creating.json          present only while the template is being created (a
                                creation cut short is made again by the next sweep)
    PATH/run_id, status, steps, per-run coordinates over (delta, x_s, seed): the
         dt, wall_s,            coordinator's copy of each status.json, so that plain
         particle_steps         xarray sees them (sweeps.attributes; every array and the
                                root carry CF-style attributes)
    PATH/runs/<run_id>/         one folder per run (outside the Zarr hierarchy):
        configurations/         Zarr group: kept configurations, arrays (K, N[, 3])
        status.json             parameters, code version, dt, steps, wall time,
                                particle-steps, n_large, n_small, x_s_realised (the X_S of
                                the rounded counts), status ("done" | "failed" | "damaged")
                                and reason, files {path: [size, crc32]} of every file the
                                run wrote; written LAST, atomically: a run is done iff it
                                says so and those files are intact
        running.json            present while an attempt runs (pid, host, start time)
    PATH/checkpoints/<run_id>.npz   the latest checkpoint of an unfinished run
    PATH/checkpoints/<run_id>.rejected-<n>.npz   a checkpoint that did not belong to its run, set aside
    PATH/sweep.lock             flock held by the coordinator writing the store (sweeps.lock)
    PATH/sweep.lock.json        that coordinator's pid, host and start (for messages only)
    PATH/stop-<token>           present while an interrupted coordinator stops its runs

One writer per chunk: a run's worker writes only its own (delta, x_s, seed) chunks and its
own runs/<run_id>/ folder; only the coordinator creates or extends arrays and writes
attributes, then consolidates the metadata.

Every array the store creates ends its codec pipeline with a crc32c checksum (zarr's
``crc32c`` codec after ``zstd``), so any Zarr reader, plain ``xarray.open_zarr`` included,
refuses a chunk whose bytes changed; arrays of stores made before keep their codecs and
read, grow and resume as they are.
"""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import zarr

BRANCHES = ("load", "unload")
CELL_DIMS = ("delta", "x_s", "seed")
SERIES_DIMS = CELL_DIMS + ("branch", "phi")
ATTRS_KEY = "granjam_sweep"
#: per-run metadata that open_results attaches as (delta, x_s, seed) coordinates
RUN_FIELDS = ("steps", "dt", "wall_s", "cpu_s", "compile_s", "particle_steps", "x_s_realised")

# the store keeps runs/, checkpoints/, reductions/ and the lock file beside the Zarr
# hierarchy on purpose (plain files, one writer each); zarr says so on every open, and
# that consolidated metadata is not in the v3 spec yet: both are expected here, and are
# silenced only inside the store's own calls (the user's warning filters stay as they are)
_EXPECTED_ZARR_WARNINGS = (r".*is not recognized as a component of a Zarr hierarchy",
                           r"Consolidated metadata is currently not part")


def _quiet_zarr(func):
    """Run func with zarr's expected warnings about this store layout ignored, locally."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with warnings.catch_warnings():
            for message in _EXPECTED_ZARR_WARNINGS:
                warnings.filterwarnings("ignore", message=message)
            return func(*args, **kwargs)

    return wrapper


def _open_root(path, mode="r+"):
    """The store's root group, read without its consolidated metadata (the coordinator's and workers' writes)."""
    return zarr.open_group(str(path), mode=mode, zarr_format=3, use_consolidated=False)



def runs_dir(path) -> Path:
    """PATH/runs: one folder per run, outside the Zarr hierarchy."""
    return Path(path) / "runs"


def run_dir(path, run_id: str) -> Path:
    """PATH/runs/<run_id>: the run's own files (status.json, running.json, configurations/, fine/)."""
    return runs_dir(path) / run_id


def status_path(path, run_id: str) -> Path:
    """PATH/runs/<run_id>/status.json: the run's record, written last (sweeps.store.records)."""
    return run_dir(path, run_id) / "status.json"


def running_path(path, run_id: str) -> Path:
    """PATH/runs/<run_id>/running.json: present while an attempt runs."""
    return run_dir(path, run_id) / "running.json"


def stop_path(path, invocation: str) -> Path:
    """The file by which coordinator invocation `invocation` asks its running tasks to checkpoint and stop."""
    return Path(path) / f"stop-{invocation}"


def checkpoint_path(path, run_id: str) -> Path:
    """PATH/checkpoints/<run_id>.npz: the latest checkpoint of an unfinished run."""
    return Path(path) / "checkpoints" / f"{run_id}.npz"



def cell_chunk_dir(path, variable: str, cell: tuple[int, int, int]) -> Path:
    """The folder of one run's chunks of one series variable (Zarr v3 default chunk keys)."""
    i, j, k = cell
    return Path(path) / variable / "c" / str(i) / str(j) / str(k)
