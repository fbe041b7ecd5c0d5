"""The store's template (coordinator only, under the lock): creating it, checking a spec against it, growing it.

The template is the root group with its coordinates (delta, x_s, seed, branch, phi) and
one NaN-filled array per scalar series; its study attributes (run parameters, phi_step,
series variables, run index) are written last, and a creation marker (creating.json)
stands while it is made, so a creation cut short is recognised and made anew.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import zarr

from granjam.params import LIMIT_FIELDS
from sweeps import attributes as _attributes
from sweeps.lock import StoreError, StorePathError
from sweeps.store import codecs
from sweeps.store.describe import describe_store
from sweeps.store.files import now_iso, write_json_atomic
from sweeps.store.grid import cell_key, grid_index, phi_grid, spec_phi_range
from sweeps.store.layout import ATTRS_KEY, BRANCHES, CELL_DIMS, SERIES_DIMS, _open_root, _quiet_zarr, runs_dir


def check_store_path(path) -> None:
    """Refuse (StorePathError) a store path that is a file, lies under a file or cannot be created."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise StorePathError(f"store {path}: is a file, not a store directory; name a directory with --store")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise StorePathError(f"store {path}: lies under the file {parent}, which is not a directory; "
                             "name another --store")
    if not os.access(parent, os.W_OK | os.X_OK):
        what = "is not writable" if parent == path else f"cannot be created: {parent} is not writable"
        raise StorePathError(f"store {path}: {what}; name another --store")


@_quiet_zarr
def read_store_info(path) -> dict | None:
    """The study attributes of an existing store, or None when PATH holds no store yet.

    Raises StorePathError when the store's zarr.json cannot be read or parsed.
    """
    meta = Path(path) / "zarr.json"
    if creation_marker(path).exists():
        return None  # being created, or its creation was cut short: prepare_store makes it anew
    if not meta.exists():
        return None
    try:
        json.loads(meta.read_text())
        root = _open_root(path, mode="r")
        info = root.attrs.get(ATTRS_KEY)
    except (OSError, ValueError, TypeError, KeyError) as err:
        raise StorePathError(f"store {path}: cannot read {meta} ({type(err).__name__}: {err}); "
                             "restore it from a backup or name a new store") from None
    if info is None:
        if _half_made(path, root):
            return None  # a template whose creation (by a version without creating.json) was cut short
        raise StoreError(f"{path} is a Zarr group but not a granjam sweep store (no '{ATTRS_KEY}' attribute)")
    return dict(info)



#: what a store folder may hold besides its template's arrays before its creation ends
_BESIDE_TEMPLATE = ("zarr.json", "sweep.lock", "sweep.lock.json", "runs", "creating.json")


def creation_marker(path) -> Path:
    """PATH/creating.json: written before a new store's template, removed once it is whole."""
    return Path(path) / "creating.json"


def _template_names(variables=()) -> set[str]:
    """Names of the arrays a template may hold: coordinates, per-run arrays, known and given series."""
    return set(CELL_DIMS) | {"branch", "phi"} | set(_attributes.RUN_COORDINATES) | set(_attributes.SERIES) | set(
        variables)


def _half_made(path, root) -> bool:
    """A root group without attributes holding nothing but template arrays and an empty runs/:
    a creation cut short before the study attributes were written (they are written last)."""
    path = Path(path)
    if dict(root.attrs):
        return False
    allowed = _template_names() | set(_BESIDE_TEMPLATE)
    for entry in path.iterdir():
        if entry.name not in allowed or (entry.name == "runs" and any(entry.iterdir())):
            return False
        if entry.name in _template_names() and not entry.is_dir():
            return False  # a file where the template has an array
    return True


def _discard_template(path) -> None:
    """Remove what a creation cut short left (zarr.json, the template arrays); the lock stays.

    Coordinator only, under the lock. Refuses (StoreError) a folder whose runs/ holds
    anything: runs start only once a store is whole, so such a folder is no half-made template.
    """
    import shutil

    path = Path(path)
    runs = runs_dir(path)
    if runs.is_dir() and any(runs.iterdir()):
        raise StoreError(f"store {path}: {creation_marker(path).name} says its creation was cut short, but runs/ holds "
                         "runs; remove the marker if the store is whole, or name a new store")
    try:
        variables = json.loads(creation_marker(path).read_text()).get("series_variables", [])
    except (OSError, ValueError, AttributeError):
        variables = []
    for name in sorted(_template_names(variables) | {"zarr.json"}):
        entry = path / name
        if entry.is_dir():
            shutil.rmtree(entry)
        elif entry.exists():
            entry.unlink()


def check_compatible(info: dict, spec) -> None:
    """Refuse a spec whose shared run parameters or phi_step contradict the store's.

    Step caps (granjam.params.LIMIT_FIELDS) may change: they decide only whether a run
    fails, so a larger one reruns the failed runs and leaves the done ones as they are."""
    stored = info["run_params"]
    given = spec.run_defaults
    differ = sorted(k for k in set(stored) | set(given) if k not in LIMIT_FIELDS and stored.get(k) != given.get(k))
    if differ:
        lines = ", ".join(f"{k}: store {stored.get(k)!r} vs spec {given.get(k)!r}" for k in differ)
        raise StoreError(
            f"the spec's run parameters contradict the store's ({lines}); "
            "a store holds one study: name a new store with --store (or [sweep] store) to run these parameters"
        )
    stored_runs = info.get("runs", {})
    by_cell = {cell_key(*v): k for k, v in stored_runs.items()}
    for point in spec.points():
        other = by_cell.get(cell_key(*point.key))
        if other is not None and other != point.run_id:
            raise StoreError(
                f"run (delta={point.delta}, x_s={point.x_s}, seed={point.seed}) resolves to different parameters "
                f"(run id {point.run_id}) than the stored run {other} (did the code's defaults change?); "
                "name a new store"
            )


@_quiet_zarr
def prepare_store(path, spec, variables, code_version: str = "unknown") -> dict[tuple, tuple[int, int, int]]:
    """Create the template or extend it for `spec` (coordinator only; hold the StoreLock).

    variables : names of the scalar series (float64, dims branch x phi per run).
    Returns {(delta, x_s, seed): (i, j, k)} chunk indices of the spec's runs.
    """
    path = Path(path)
    points = spec.points()
    phi_step = spec.phi_step
    k_lo, k_hi = spec_phi_range(points, phi_step)
    info = read_store_info(path)
    axes = {"delta": list(spec.delta), "x_s": list(spec.x_s), "seed": list(spec.seeds)}
    creating = info is None
    if creating:
        # creation: the marker first, the template, the study attributes, the marker removed last;
        # whatever step a kill, MemoryError or ENOSPC stops, the next sweep finds the marker
        # (or, from a version without it, a half-made template) and makes the store anew
        path.mkdir(parents=True, exist_ok=True)
        if (path / "zarr.json").exists() or creation_marker(path).exists():
            _discard_template(path)
        info = {
            "schema": spec_schema(),
            "run_params": spec.run_defaults,
            "phi_step": phi_step,
            "series_variables": list(variables),
            "runs": {},
            "created": now_iso(),
            "code_version": code_version,
        }
        write_json_atomic(creation_marker(path), {"series_variables": list(variables), "started": info["created"],
                                                  "pid": os.getpid()})
        root = zarr.open_group(str(path), mode="a", zarr_format=3)
        for name in CELL_DIMS:
            dtype = "int64" if name == "seed" else "float64"
            arr = codecs.new_array(root, name, shape=(len(axes[name]),), chunks=(256,), dtype=dtype, fill_value=0,
                                   dimension_names=[name])
            arr[:] = np.asarray(axes[name], dtype=dtype)
        branch = codecs.new_array(root, "branch", shape=(2,), dtype=str, dimension_names=["branch"])
        branch[:] = np.asarray(BRANCHES)
        phi = phi_grid(k_lo, k_hi, phi_step)
        arr = codecs.new_array(root, "phi", shape=phi.shape, chunks=phi.shape, dtype="float64", fill_value=0.0,
                               dimension_names=["phi"])
        arr[:] = phi
        shape = tuple(len(axes[d]) for d in CELL_DIMS) + (2, phi.size)
        for name in variables:
            codecs.new_array(root, name, shape=shape, chunks=(1, 1, 1, 2, phi.size), dtype="float64",
                             fill_value=np.nan, dimension_names=list(SERIES_DIMS))
    else:
        check_compatible(info, spec)
        # the store's shared parameters name the step caps of its latest sweep (each run's own are in its status)
        info["run_params"] = {**{k: v for k, v in info["run_params"].items() if k not in LIMIT_FIELDS},
                              **{k: v for k, v in spec.run_defaults.items() if k in LIMIT_FIELDS}}
        root = _open_root(path)
        shape = root[info["series_variables"][0]].shape if info["series_variables"] else None
        for name in variables:
            if name not in info["series_variables"] and shape is not None:
                # a series the code returns now but did not when the store was made: NaN for old runs
                codecs.new_array(root, name, shape=shape, chunks=root[info["series_variables"][0]].chunks,
                                 dtype="float64", fill_value=np.nan, dimension_names=list(SERIES_DIMS))
                info["series_variables"].append(name)
        variables = info["series_variables"]
        stored_k = np.rint(root["phi"][:] / phi_step).astype(np.int64)
        if k_lo < stored_k[0]:
            raise StoreError(
                f"the spec reaches phi = {k_lo * phi_step:.4g}, below the store's lowest phi = "
                f"{stored_k[0] * phi_step:.4g}; "
                "the phi grid can grow only upwards: name a new store"
            )
        for name in CELL_DIMS:
            stored = root[name][:]
            new = [v for v in axes[name] if grid_index(stored, v) < 0]
            if new:
                _grow(root, name, variables, CELL_DIMS.index(name), len(stored) + len(new))
                root[name][len(stored):] = np.asarray(new, dtype=stored.dtype)
        if k_hi > stored_k[-1]:
            _grow(root, "phi", variables, 4, k_hi - stored_k[0] + 1)
            root["phi"][:] = phi_grid(int(stored_k[0]), k_hi, phi_step)
    coords = {name: root[name][:] for name in CELL_DIMS}
    cells = {}
    runs = dict(info.get("runs", {}))
    for p in points:
        cells[p.key] = tuple(grid_index(coords[d], v) for d, v in zip(CELL_DIMS, p.key))
        runs[p.run_id] = [p.delta, p.x_s, p.seed]
    info["runs"] = runs
    root.attrs[ATTRS_KEY] = info
    describe_store(root, path, info, spec, code_version)  # per-run coordinates, CF attributes
    runs_dir(path).mkdir(exist_ok=True)
    consolidate(path)
    if creating:
        creation_marker(path).unlink()  # last: the store is whole
    return cells


def spec_schema() -> int:
    from sweeps.spec import STORE_SCHEMA

    return STORE_SCHEMA


def _grow(root, dim: str, variables, axis: int, size: int) -> None:
    coord = root[dim]
    coord.resize((size,))
    for name in variables:
        arr = root[name]
        shape = list(arr.shape)
        shape[axis] = size
        arr.resize(tuple(shape))


def consolidate(path) -> None:
    """Consolidate the root group's metadata (the runs/ and checkpoints/ folders are not Zarr)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "Object at runs is not recognized as a component of a Zarr hierarchy"
        zarr.consolidate_metadata(str(path))

