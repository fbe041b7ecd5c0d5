"""granjam's sweep service: TOML sweep specs, Dask task queue, Zarr/xarray study store.

    import sweeps
    ds = sweeps.open_results("results/default.zarr")
    ds.n_S.sel(delta=0.15, x_s=0.1, branch="unload").mean("seed")
    configs = sweeps.load_configurations("results/default.zarr", delta=0.15, x_s=0.1, seed=0)
"""

from sweeps.spec import RunPoint, SpecError, SweepSpec, load_spec, parse_spec, run_id
from sweeps.store import (
    StoreError,
    StoreLockedError,
    find_run_id,
    load_configurations,
    load_fine_series,
    open_results,
    run_records,
)


def run_sweep(*args, **kwargs):
    """See sweeps.run.run_sweep (imported lazily: it pulls in distributed)."""
    from sweeps.run import run_sweep as _run_sweep

    return _run_sweep(*args, **kwargs)


__all__ = [
    "RunPoint", "SpecError", "SweepSpec", "load_spec", "parse_spec", "run_id", "StoreError", "StoreLockedError",
    "find_run_id", "load_configurations", "load_fine_series", "open_results", "run_records", "run_sweep",
]
