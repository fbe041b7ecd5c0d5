"""StudyStore: one study store opened once, its metadata read once, its operations as methods.

As xarray's ZarrStore does for a Zarr group, a StudyStore reads what one operation needs
(the study attributes of zarr.json, the coordinates, each run's status.json) at most once
and hands it to every step of that operation: paths and layout, run records, integrity,
template and growth, reading. It is a view of the store as first read: after writing
(prepare, mark_damaged do so through it and refresh it) open a new one or call refresh().
The free functions of sweeps.store are the same operations on a fresh StudyStore.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import xarray as xr
import zarr

from sweeps import attributes as _attributes
from sweeps.lock import StoreError
from sweeps.store import integrity, layout, records, template
from sweeps.store.grid import cell_key, grid_index
from sweeps.store.layout import ATTRS_KEY, CELL_DIMS, RUN_FIELDS, _quiet_zarr

_UNREAD = object()


class StudyStore:
    """A study store at `path` (docs/design.md "Store").

    Parameters
    ----------
    path : str or os.PathLike
        The store directory (it need not exist yet: `info` is then None).

    Attributes
    ----------
    path : pathlib.Path
        The store directory.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.refresh()

    def __repr__(self) -> str:
        return f"StudyStore({str(self.path)!r})"

    def refresh(self) -> None:
        """Forget what was read (study attributes, coordinates, run records): the next access reads again."""
        self._info = _UNREAD
        self._coords = None
        self._statuses: dict[str, records.RunStatus | None] = {}

    # ------------------------------------------------------------------ metadata

    @property
    def info(self) -> dict | None:
        """The study attributes (template.read_store_info), read once; None when the path holds no store yet."""
        if self._info is _UNREAD:
            self._info = template.read_store_info(self.path)
        return self._info

    def require(self) -> dict:
        """The study attributes; StoreError when the path holds no sweep store."""
        info = self.info
        if info is None:
            raise StoreError(f"no sweep store at {self.path}")
        return info

    @property
    def run_index(self) -> dict[str, list]:
        """{run_id: [delta, x_s, seed]} of every run of the store ({} without a store)."""
        return dict((self.info or {}).get("runs", {}))

    @property
    @_quiet_zarr
    def coords(self) -> dict[str, np.ndarray]:
        """{dim: values} of the cell coordinates (delta, x_s, seed), read once."""
        if self._coords is None:
            info = self.require()
            ds = xr.open_zarr(str(self.path), consolidated=True, zarr_format=3, chunks=None,
                              drop_variables=info["series_variables"])
            self._coords = {d: ds[d].values for d in CELL_DIMS}
        return self._coords

    def cell_of(self, delta, x_s, seed) -> tuple[int, int, int]:
        """Chunk index (i, j, k) of grid point (delta, x_s, seed); an entry is -1 where the grid lacks it."""
        coords = self.coords
        return tuple(grid_index(coords[d], v) for d, v in zip(CELL_DIMS, (delta, x_s, seed)))

    # ------------------------------------------------------------------ layout

    @property
    def runs_dir(self) -> Path:
        """PATH/runs (layout.runs_dir)."""
        return layout.runs_dir(self.path)

    def run_dir(self, run_id: str) -> Path:
        """The run's folder (layout.run_dir)."""
        return layout.run_dir(self.path, run_id)

    def status_path(self, run_id: str) -> Path:
        """The run's status.json (layout.status_path)."""
        return layout.status_path(self.path, run_id)

    def running_path(self, run_id: str) -> Path:
        """The run's running.json (layout.running_path)."""
        return layout.running_path(self.path, run_id)

    def checkpoint_path(self, run_id: str) -> Path:
        """The run's checkpoint file (layout.checkpoint_path)."""
        return layout.checkpoint_path(self.path, run_id)

    def stop_path(self, invocation: str) -> Path:
        """The stop file of coordinator invocation `invocation` (layout.stop_path)."""
        return layout.stop_path(self.path, invocation)

    def cell_chunk_dir(self, variable: str, cell: tuple[int, int, int]) -> Path:
        """The folder of one run's chunks of one series variable (layout.cell_chunk_dir)."""
        return layout.cell_chunk_dir(self.path, variable, cell)

    # ------------------------------------------------------------------ run records

    def status(self, run_id: str) -> records.RunStatus | None:
        """The run's validated status record, read once; None when it has none or it is not a run record."""
        if run_id not in self._statuses:
            try:
                self._statuses[run_id] = records.load_status(self.path, run_id)
            except records.RunStatusError:
                self._statuses[run_id] = None
        return self._statuses[run_id]

    def read_status(self, run_id: str) -> dict | None:
        """The run's status record as a dict (records.read_status), or None."""
        record = self.status(run_id)
        return None if record is None else record.to_dict()

    def records(self) -> dict[str, dict]:
        """{run_id: status record} of every run of the store that has a status (sweeps.store.run_records)."""
        out = {}
        for rid in self.run_index:
            record = self.read_status(rid)
            if record is not None:
                out[rid] = record
        return out

    # ------------------------------------------------------------------ integrity

    def check_run_files(self, record: dict, verify: bool = False) -> list[str]:
        """What is wrong with the files a done run recorded (integrity.check_run_files)."""
        return integrity.check_run_files(self.path, record, verify)

    def damaged_runs(self, verify: bool = False) -> dict[str, list[str]]:
        """{run_id: problems} of the done runs whose recorded files are missing, resized or (verify) altered."""
        out = {}
        for rid in self.run_index:
            record = self.read_status(rid)
            if record is not None and record.get("status") in ("done", "damaged"):
                problems = (record.get("damage", []) if record["status"] == "damaged"
                            else self.check_run_files(record, verify))
                if problems:
                    out[rid] = problems
        return out

    def mark_damaged(self, record: dict, problems: list[str]) -> dict:
        """Rewrite a done run's status as "damaged" (integrity.mark_damaged)."""
        self._statuses.pop(record["run_id"], None)
        return integrity.mark_damaged(self.path, record, problems)

    # ------------------------------------------------------------------ template and growth

    def check_compatible(self, spec) -> None:
        """Refuse a spec that contradicts the store (template.check_compatible); StoreError without a store."""
        template.check_compatible(self.require(), spec)

    def prepare(self, spec, variables, code_version: str = "unknown") -> dict[tuple, tuple[int, int, int]]:
        """Create or extend the template for `spec` (template.prepare_store), then refresh."""
        try:
            return template.prepare_store(self.path, spec, variables, code_version)
        finally:
            self.refresh()

    # ------------------------------------------------------------------ reading

    @_quiet_zarr
    def open_results(self, only_done: bool = True, verify: bool = False) -> xr.Dataset:
        """The study's scalar series as one Dataset (sweeps.store.open_results says what it holds)."""
        info = self.require()
        coords = self.coords
        shape = tuple(coords[d].size for d in CELL_DIMS)
        run_ids = np.full(shape, "", dtype=object)
        status = np.full(shape, "missing", dtype=object)
        meta = {name: np.full(shape, np.nan) for name in RUN_FIELDS}
        expected, blocked = {}, set()
        for rid, (delta, x_s, seed) in info["runs"].items():
            cell = self.cell_of(delta, x_s, seed)
            if min(cell) < 0:
                continue
            run_ids[cell] = rid
            record = self.status(rid)
            if record is None:
                if only_done:
                    blocked.add(cell)
                continue
            state = record.status
            files = record.files or {}
            if state == "done" and self.check_run_files(record.to_dict(), verify):
                state = "damaged"
            status[cell] = state
            if state == "done":
                expected.update({name: (tuple(files[name]), rid) for name in files if not name.startswith("runs/")})
            elif state == "damaged" or only_done:
                blocked.add(cell)
            for name in RUN_FIELDS:
                value = record.record.get(name)
                if value is not None:
                    meta[name][cell] = value
        # the chunks are read where the Dask graph runs, maybe on a cluster's workers, whose working
        # directory is not this process's: their store is the absolute path (messages keep the given one)
        local = zarr.storage.LocalStore(str(self.path.resolve()), read_only=True)
        checked = integrity._CheckedStore(local, expected, frozenset(blocked), str(self.path),
                                          frozenset(info["series_variables"]))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", category=RuntimeWarning)
            ds = xr.open_zarr(checked, consolidated=True, zarr_format=3)
        ds.attrs.pop(ATTRS_KEY, None)
        ds.attrs.update({"phi_step": info["phi_step"], "run_params": json.dumps(info["run_params"], sort_keys=True),
                         "store": str(self.path)})
        attrs = _attributes.RUN_COORDINATES
        ds = ds.assign_coords(
            run_id=(CELL_DIMS, run_ids.astype(str), attrs["run_id"]),
            status=(CELL_DIMS, status.astype(str), attrs["status"]),
            **{name: (CELL_DIMS, values, attrs[name]) for name, values in meta.items()},
        )
        if only_done and not (status == "done").all():
            done = xr.DataArray(status == "done", dims=CELL_DIMS, coords={d: ds[d] for d in CELL_DIMS})
            ds = ds.where(done)
        for dim in CELL_DIMS:
            if not ds.indexes[dim].is_monotonic_increasing:
                ds = ds.sortby(dim)
        return ds

    def find_run_id(self, delta: float, x_s: float, seed: int) -> str:
        """The run id of grid point (delta, x_s, seed); KeyError if the store has none, StoreError without a store."""
        info = self.require()
        want = cell_key(delta, x_s, seed)
        for rid, cell in info["runs"].items():
            if cell_key(*cell) == want:
                return rid
        raise KeyError(f"the store has no run at delta={delta}, x_s={x_s}, seed={seed}")

    def _done_record(self, delta: float, x_s: float, seed: int) -> dict:
        rid = self.find_run_id(delta, x_s, seed)
        record = self.read_status(rid)
        if record is None or record.get("status") != "done":
            raise KeyError(f"run {rid} (delta={delta}, x_s={x_s}, seed={seed}) is not done")
        return record

    @_quiet_zarr
    def load_configurations(self, delta: float, x_s: float, seed: int) -> list:
        """Kept configurations of run (delta, x_s, seed) (sweeps.store.load_configurations says what they hold)."""
        from granjam.protocol import Configuration

        record = self._done_record(delta, x_s, seed)
        rid = record["run_id"]
        integrity._check_group(self.path, record, "configurations")
        target = self.run_dir(rid) / "configurations"
        try:
            group = zarr.open_group(str(target), mode="r", zarr_format=3)
            labels = list(group.attrs["labels"])
            branches = list(group.attrs["branches"])
        except Exception as err:  # noqa: BLE001 - any read failure: say which run, variable and file
            raise integrity.StoreReadError(f"run {rid}: variable configurations: file {target / 'zarr.json'}: "
                                           f"unreadable ({type(err).__name__}: {err})") from None
        if not labels:
            return []
        data = {}
        for name in ("pos", "radius", "species", "q6", "phi", "box"):
            try:
                data[name] = group[name][...]
            except Exception as err:  # noqa: BLE001
                raise integrity.StoreReadError(f"run {rid}: variable configurations/{name}: file {target / name}: "
                                               f"unreadable ({type(err).__name__}: {err})") from None
        return [
            Configuration(
                label=labels[n], branch=branches[n], phi=float(data["phi"][n]), pos=data["pos"][n],
                radius=data["radius"][n], species=data["species"][n], box=float(data["box"][n]), q6=data["q6"][n],
            )
            for n in range(len(labels))
        ]

    @_quiet_zarr
    def load_fine_series(self, delta: float, x_s: float, seed: int):
        """The unloading `fine` series of run (delta, x_s, seed) (sweeps.store.load_fine_series), or None."""
        record = self._done_record(delta, x_s, seed)
        rid = record["run_id"]
        target = self.run_dir(rid) / "fine"
        integrity._check_group(self.path, record, "fine")
        if not target.exists():
            return None
        try:
            return xr.open_zarr(str(target), consolidated=False, zarr_format=3).load()
        except Exception as err:  # noqa: BLE001 - any read failure: say which run, variable and file
            raise integrity.StoreReadError(f"run {rid}: variable fine: files under {target}: unreadable "
                                           f"({type(err).__name__}: {err})") from None
