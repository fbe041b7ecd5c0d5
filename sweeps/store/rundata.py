"""Per-run writes into the store (workers: each writes only its own chunks and runs/<run_id>/ folder).

A run's scalar series go into its own (delta, x_s, seed) chunks of the root arrays; its kept
configurations and fine series into Zarr groups of its own folder; clear_run_data removes
what an earlier attempt left before the run is computed again (coordinator, under the lock).
"""

from __future__ import annotations

import numpy as np
import xarray as xr
import zarr

from sweeps import attributes as _attributes
from sweeps.lock import StoreError
from sweeps.store import codecs
from sweeps.store.layout import ATTRS_KEY, BRANCHES, _open_root, _quiet_zarr, cell_chunk_dir, run_dir


@_quiet_zarr
def write_run_series(path, cell: tuple[int, int, int], series: xr.Dataset, phi_step: float) -> list[str]:
    """Write one run's scalar series into its own chunks; returns the variables the store lacks."""
    root = _open_root(path)
    phi_store = root["phi"][:]
    k0 = int(np.rint(phi_store[0] / phi_step))
    idx = np.rint(np.asarray(series["phi"].values, dtype=np.float64) / phi_step).astype(np.int64) - k0
    if idx.size == 0 or idx.min() < 0 or idx.max() >= phi_store.size:
        raise StoreError(f"run phi range [{series.phi.values.min()}, {series.phi.values.max()}] lies outside the "
                         "store's phi grid")
    contiguous = np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size))
    i, j, k = cell
    stored = set(root.attrs[ATTRS_KEY]["series_variables"])
    missing = []
    ordered = series.sel(branch=list(BRANCHES))
    for name, var in ordered.data_vars.items():
        if name not in stored:
            missing.append(name)
            continue
        values = np.asarray(var.transpose("branch", "phi").values, dtype=np.float64)
        arr = root[name]
        if contiguous:
            arr[i, j, k, :, int(idx[0]) : int(idx[0]) + idx.size] = values
        else:
            block = np.full((2, phi_store.size), np.nan)
            block[:, idx] = values
            arr[i, j, k, :, :] = block
    return missing


@_quiet_zarr
def write_configurations(path, run_id: str, configs) -> None:
    """Write a run's kept configurations as the Zarr group runs/<run_id>/configurations.

    Arrays: pos (K, N, 3), radius (K, N), species (K, N) int8, q6 (K, N), phi (K,), box (K,);
    attributes: labels (K,), branches (K,).
    """
    target = run_dir(path, run_id) / "configurations"
    group = zarr.open_group(str(target), mode="w", zarr_format=3)
    group.attrs["labels"] = [c.label for c in configs]
    group.attrs["branches"] = [c.branch for c in configs]
    if not configs:
        return
    stacks = {
        "pos": np.stack([np.asarray(c.pos, np.float64) for c in configs]),
        "radius": np.stack([np.asarray(c.radius, np.float64) for c in configs]),
        "species": np.stack([np.asarray(c.species, np.int8) for c in configs]),
        "q6": np.stack([np.asarray(c.q6, np.float64) for c in configs]),
        "phi": np.asarray([c.phi for c in configs], np.float64),
        "box": np.asarray([c.box for c in configs], np.float64),
    }
    for name, values in stacks.items():
        arr = codecs.new_array(group, name, shape=values.shape, chunks=values.shape, dtype=values.dtype,
                               attributes=_attributes.CONFIGURATIONS[name])
        arr[...] = values


@_quiet_zarr
def write_fine_series(path, run_id: str, fine) -> None:
    """Write a run's `fine` unloading series (dim "sample") as the Zarr group runs/<run_id>/fine."""
    if fine is None:
        return
    target = run_dir(path, run_id) / "fine"
    fine = fine.copy()
    for name in fine.variables:
        fine[name].attrs = {**fine[name].attrs, **_attributes.FINE.get(name, {})}
    encoding = codecs.zarr_encoding(fine.variables)
    fine.to_zarr(str(target), mode="w", zarr_format=3, consolidated=False, encoding=encoding)


def clear_run_data(path, run_id: str, cell: tuple[int, int, int], variables) -> None:
    """Remove what a run that is about to be (re)computed has left: its chunks, configurations, fine series.

    Coordinator only, under the lock; a cell's chunks belong to its run alone.
    """
    import shutil

    folders = [cell_chunk_dir(path, v, cell) for v in variables]
    for folder in folders + [run_dir(path, run_id) / "configurations", run_dir(path, run_id) / "fine"]:
        shutil.rmtree(folder, ignore_errors=True)

