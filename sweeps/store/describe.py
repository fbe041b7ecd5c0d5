"""The store's self-description written into it: per-run coordinates and CF-style attributes.

Applies the tables of sweeps.attributes to a store (docs/design.md "Self-describing
store"): the per-run arrays run_id, status, steps, ... over (delta, x_s, seed), copied
from the runs' status.json, long_name / units / description on every root array, and the
root group's readable attributes. Coordinator only, under the store's lock.
"""

from __future__ import annotations

import math

import numpy as np

from sweeps.attributes import COORDINATES, RUN_COORDINATES, root_attrs, shared_parameters, store_variable_attrs
from sweeps.store import codecs
from sweeps.store.files import now_iso
from sweeps.store.grid import grid_index
from sweeps.store.layout import ATTRS_KEY, CELL_DIMS, _open_root
from sweeps.store.records import read_status

_STRINGS = {"run_id": "", "status": "missing"}


def describe_store(root, path, info: dict, spec, code_version: str) -> None:
    """Write the per-run coordinates and every attribute of the store (coordinator only, under its lock).

    root : the store's open root group (r+); info : its study attributes (runs index
    included). Creates or resizes the per-run arrays run_id, status, steps, dt, wall_s,
    particle_steps, x_s_realised over (delta, x_s, seed), fills them from the runs' status.json, puts
    long_name / units / description on every root array (series also get a CF
    ``coordinates`` attribute naming the per-run arrays, so that xarray.open_zarr makes
    them coordinates) and sets the root attributes; ``history`` gains one line per call.
    The caller consolidates the metadata afterwards.
    """
    shape = tuple(int(root[d].shape[0]) for d in CELL_DIMS)
    for name in RUN_COORDINATES:
        if name not in root:
            string = name in _STRINGS
            codecs.new_array(root, name, shape=shape, chunks=shape, dtype=str if string else "float64",
                             fill_value=_STRINGS[name] if string else math.nan, dimension_names=list(CELL_DIMS))
        elif tuple(root[name].shape) != shape:
            root[name].resize(shape)
    for name, values in run_coordinate_values(path, info, {d: root[d][:] for d in CELL_DIMS}).items():
        root[name][...] = values
    series = set(info.get("series_variables", []))
    names = list(COORDINATES) + list(RUN_COORDINATES) + sorted(series)
    for name in names:
        attrs = store_variable_attrs(name)
        if name in series:
            attrs["coordinates"] = " ".join(RUN_COORDINATES)
        if name in root and attrs:
            root[name].update_attributes(attrs)
    cells = [tuple(v) for v in info.get("runs", {}).values()]
    history = str(root.attrs.get("history", ""))
    line = (f"{now_iso()} granjam {code_version}: sweep {spec.name!r} prepared the store "
            f"({len(spec.points())} runs in the spec, {len(cells)} in the store)")
    params = shared_parameters(info["run_params"], cells)
    attrs = root_attrs(spec.name, spec.description, params, code_version)
    attrs["history"] = f"{history}\n{line}" if history else line
    root.update_attributes(attrs)


def run_coordinate_values(path, info: dict, coords: dict) -> dict:
    """{name: array over (delta, x_s, seed)} of the per-run coordinates, read from the runs' status.json."""
    shape = tuple(len(coords[d]) for d in CELL_DIMS)
    out = {name: np.full(shape, _STRINGS[name], dtype=object) if name in _STRINGS else np.full(shape, math.nan)
           for name in RUN_COORDINATES}
    for rid, key in info.get("runs", {}).items():
        cell = tuple(grid_index(coords[d], v) for d, v in zip(CELL_DIMS, key))
        if min(cell) < 0:
            continue
        for name, value in _run_values(rid, read_status(path, rid)).items():
            out[name][cell] = value
    return out


def rewrite_run_coordinates(path) -> None:
    """Rewrite every per-run coordinate of the store at `path` from its runs' status.json
    (coordinator only, under its lock; e.g. a copy of a store that leaves runs out). The
    caller consolidates the metadata afterwards."""
    root = _open_root(path)
    info = dict(root.attrs[ATTRS_KEY])
    coords = {d: root[d][:] for d in CELL_DIMS}
    for name, values in run_coordinate_values(path, info, coords).items():
        if name in root:
            root[name][...] = values


def _run_values(run_id: str, record: dict | None) -> dict:
    values = {"run_id": run_id, "status": (record or {}).get("status") or "missing"}
    for name in RUN_COORDINATES:
        if name not in _STRINGS:
            value = (record or {}).get(name)
            values[name] = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
    return values


def write_run_coordinates(path, cell: tuple[int, int, int], run_id: str) -> None:
    """Copy run `run_id`'s status.json into the per-run coordinates at chunk index `cell` (coordinator only).

    Writes only data chunks of the per-run arrays (never zarr.json: no metadata change,
    no consolidation); the status.json it copies stays the source of truth.
    """
    root = _open_root(path)
    for name, value in _run_values(run_id, read_status(path, run_id)).items():
        root[name][cell] = value

