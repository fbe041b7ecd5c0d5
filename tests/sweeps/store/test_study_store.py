"""StudyStore (sweeps.store.study): one store opened once, its metadata read once; its methods are the
free functions of sweeps.store. And the one grid-index function (sweeps.store.grid.grid_index)."""

from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from test_store_template import SPEC, VARIABLES, synthetic_series, write_done_with_files

from sweeps import store
from sweeps.spec import load_spec, parse_spec
from sweeps.status import format_status, sweep_status

ROOT = Path(__file__).resolve().parents[3]


def small_store(tmp_path):
    """Six runs: four done, one failed, one done whose chunk is then deleted (damaged)."""
    path = tmp_path / "s.zarr"
    spec = parse_spec(SPEC.replace("seeds = 2", "seeds = 3"))
    cells = store.prepare_store(path, spec, VARIABLES)
    points = spec.points()
    files = {}
    for p in points[:5]:
        files[p.run_id] = write_done_with_files(path, cells, p, synthetic_series(p.params))
    store.write_json_atomic(store.status_path(path, points[5].run_id),
                            {"run_id": points[5].run_id, "status": "failed", "reason": "planted"})
    victim = points[1]
    (path / next(name for name in files[victim.run_id] if name.startswith("n_L/"))).unlink()
    return path, spec


class Counting:
    """Wraps module.name, counting calls by their first positional arguments."""

    def __init__(self, monkeypatch, module, name):
        self.calls = []
        real = getattr(module, name)

        def counted(*args, **kwargs):
            self.calls.append(args[1] if len(args) > 1 else args[0])
            return real(*args, **kwargs)

        monkeypatch.setattr(module, name, counted)


def test_the_methods_equal_the_free_functions(tmp_path):
    path, spec = small_store(tmp_path)
    study = store.StudyStore(path)
    assert study.info == store.read_store_info(path)
    xr.testing.assert_identical(study.open_results().load(), store.open_results(path).load())
    xr.testing.assert_identical(study.open_results(only_done=False, verify=True).load(),
                                store.open_results(path, only_done=False, verify=True).load())
    assert study.records() == store.run_records(path)
    assert study.damaged_runs() == store.damaged_runs(path) and list(study.damaged_runs()) == [spec.points()[1].run_id]
    for p in spec.points():
        assert study.find_run_id(p.delta, p.x_s, p.seed) == store.find_run_id(path, p.delta, p.x_s, p.seed) == p.run_id
        assert study.read_status(p.run_id) == store.read_status(path, p.run_id)
        assert study.status(p.run_id) == store.load_status(path, p.run_id)
        assert study.run_dir(p.run_id) == store.run_dir(path, p.run_id)
        assert study.status_path(p.run_id) == store.status_path(path, p.run_id)
        assert study.running_path(p.run_id) == store.running_path(path, p.run_id)
        assert study.checkpoint_path(p.run_id) == store.checkpoint_path(path, p.run_id)
        assert study.cell_chunk_dir("n_L", (0, 0, 1)) == store.cell_chunk_dir(path, "n_L", (0, 0, 1))
    assert study.runs_dir == store.runs_dir(path) and study.stop_path("x") == store.stop_path(path, "x")
    with pytest.raises(KeyError, match="is not done"):
        study.load_configurations(spec.points()[5].delta, spec.points()[5].x_s, spec.points()[5].seed)
    done = spec.points()[0]
    store.write_configurations(path, done.run_id, [])  # this run kept none
    assert study.load_configurations(done.delta, done.x_s, done.seed) == []
    assert store.load_configurations(path, done.delta, done.x_s, done.seed) == []
    assert study.load_fine_series(done.delta, done.x_s, done.seed) is None
    study.check_compatible(spec)
    with pytest.raises(store.StoreError, match="contradict"):
        study.check_compatible(parse_spec(SPEC.replace("n = 100", "n = 200")))


def test_no_store_yet_is_none_and_reading_it_is_a_store_error(tmp_path):
    study = store.StudyStore(tmp_path / "none.zarr")
    assert study.info is None and study.records() == {} and study.damaged_runs() == {}
    with pytest.raises(store.StoreError, match="no sweep store at"):
        study.open_results()
    cells = study.prepare(parse_spec(SPEC), VARIABLES)  # creates it, and reads it anew afterwards
    assert study.info is not None and len(cells) == len(study.info["runs"]) == 4


def test_one_operation_reads_the_store_metadata_and_each_status_once(tmp_path, monkeypatch):
    path, spec = small_store(tmp_path)
    info_reads = Counting(monkeypatch, store.template, "read_store_info")
    status_reads = Counting(monkeypatch, store.records, "load_status")
    study = store.StudyStore(path)
    study.open_results(only_done=False).load()
    study.records()
    study.damaged_runs()
    study.find_run_id(0.5, 0.1, 0)
    study.check_compatible(spec)
    assert len(info_reads.calls) == 1
    assert sorted(status_reads.calls) == sorted(p.run_id for p in spec.points())  # each once
    study.refresh()  # after a write: read again
    study.records()
    assert len(info_reads.calls) == 2 and len(status_reads.calls) == 2 * len(spec.points())


def test_the_status_command_reads_the_metadata_and_each_status_once(tmp_path, monkeypatch):
    path, spec = small_store(tmp_path)
    expected = format_status(sweep_status(path))
    info_reads = Counting(monkeypatch, store.template, "read_store_info")
    status_reads = Counting(monkeypatch, store.records, "load_status")
    status = sweep_status(path)
    assert format_status(status) == expected
    assert len(info_reads.calls) == 1
    assert sorted(status_reads.calls) == sorted(p.run_id for p in spec.points())
    assert status.totals["done"] == 4 and status.totals["damaged"] == 1 and status.totals["failed"] == 1
    failed = next(r for r in status.runs if r.status == "failed")
    assert isinstance(failed.record, store.RunStatus) and failed.record.reason == "planted"
    assert "failed: planted" in expected


def test_every_name_of_the_store_before_the_split_is_there_as_it_was():
    """Names the other modules, the tests and the docs use, as sweeps.store offered them (a submodule
    of the package never shadows one: store.writing is the context manager)."""
    import contextlib

    for name in ("open_results", "load_configurations", "load_fine_series", "find_run_id", "run_records",
                 "damaged_runs", "prepare_store", "read_store_info", "check_compatible", "check_store_path",
                 "creation_marker", "consolidate", "write_run_series", "write_configurations", "write_fine_series",
                 "clear_run_data", "read_status", "load_status", "status_problem", "save_checkpoint",
                 "load_checkpoint", "remove_checkpoint", "reject_checkpoint", "check_run_files", "mark_damaged",
                 "run_files", "digests", "file_digest", "variable_of", "cell_chunk_dir", "runs_dir", "run_dir",
                 "status_path", "running_path", "stop_path", "checkpoint_path", "write_json_atomic",
                 "write_text_atomic", "write_binary_atomic", "write_checked_json", "read_checked_json",
                 "json_digest", "now_iso", "is_storage_error", "chunk_compressors", "new_array", "phi_grid",
                 "spec_phi_range", "describe_store", "run_coordinate_values", "write_run_coordinates",
                 "spec_schema", "lock_path"):
        assert callable(getattr(store, name)), name
    assert isinstance(store.writing("x"), contextlib.AbstractContextManager)
    for name in ("StoreError", "StoreLockedError", "StorePathError", "StoreReadError", "StorageError",
                 "DamagedFileError", "RunStatusError", "RunStatus", "StoreLock", "StudyStore"):
        assert isinstance(getattr(store, name), type), name
    assert store.CHUNK_CHECKSUMS is True and store.STORAGE_ERRNOS and store.CHECKSUM_FIELD == "sha256"
    assert store.SERIES_DIMS == ("delta", "x_s", "seed", "branch", "phi") and store.ATTRS_KEY == "granjam_sweep"
    assert store.BRANCHES == ("load", "unload") and "cpu_s" in store.RUN_FIELDS


def test_run_status_typed_fields():
    record = store.RunStatus.from_dict({"status": "done", "wall_s": 2, "cpu_s": None, "started": "2020-01-01T00:00:00"},
                                       "abc")
    assert record.done and record.wall_s == 2.0 and record.cpu_s is None
    assert record.started == "2020-01-01T00:00:00" and record.finished is None
    assert record.to_dict() == {"status": "done", "wall_s": 2, "cpu_s": None, "started": "2020-01-01T00:00:00",
                                "run_id": "abc"}


# --------------------------------------------------------------------------- grid_index


def test_grid_index_finds_canonical_values_and_nothing_else():
    values = np.array([0.15, 0.3, 0.1 + 0.2, 0.73])  # 0.1 + 0.2 = 0.30000000000000004: canonically 0.3
    assert store.grid_index(values, 0.3) == 1  # the first of two equal grid values
    assert store.grid_index(values, 0.30000000000000004) == 1
    assert store.grid_index(values, 0.73) == 3
    assert store.grid_index(values, 0.7300000001) == -1  # 1e-10 apart: another grid value
    assert store.grid_index(values, 0.5) == -1 and store.grid_index([], 0.5) == -1
    assert store.grid_index(np.arange(4), 2) == 2  # seeds
    assert store._index_of is store.grid_index  # the name the store's older callers used


def _isclose_index(values, value) -> int:
    """The comparison sweeps.attributes used before grid_index (isclose, atol 1e-12)."""
    hits = np.flatnonzero(np.isclose(values, value, rtol=0, atol=1e-12))
    return int(hits[0]) if hits.size else -1


SPECS = sorted((ROOT / "sweeps" / "specs").glob("*.toml")) + [ROOT / "sweeps" / "default.toml"]


@pytest.mark.parametrize("spec_file", SPECS, ids=lambda p: p.name)
def test_grid_index_agrees_with_the_former_isclose_on_every_shipped_spec_coordinate(spec_file):
    """Every coordinate a store of a shipped spec holds is canonical, so rounding and the former
    isclose find the same cell for every run of the spec and for every value of each axis."""
    spec = load_spec(spec_file)
    axes = {"delta": np.asarray(spec.delta, dtype=np.float64), "x_s": np.asarray(spec.x_s, dtype=np.float64),
            "seed": np.asarray(spec.seeds, dtype=np.int64)}
    for dim, values in axes.items():
        for v in values:
            assert store.grid_index(values, v) == _isclose_index(values, v) >= 0, (dim, v)
    for p in spec.points():
        for dim, v in zip(store.CELL_DIMS, p.key):
            assert store.grid_index(axes[dim], v) == _isclose_index(axes[dim], v) >= 0, (dim, v)


def test_a_store_opened_by_a_relative_path_is_read_by_workers_elsewhere(tmp_path, monkeypatch, dask_client):
    """The series are read lazily, on a Dask cluster's workers where one is current; a relative
    store path must not be resolved against their working directory, which is not the caller's."""
    path, _ = small_store(tmp_path)
    here = store.open_results(path).load()
    monkeypatch.chdir(path.parent)  # the test's cluster started elsewhere: its workers' folder is not this one
    with dask_client.as_current():
        there = store.open_results(path.name).load()
    xr.testing.assert_identical(here.drop_attrs(), there.drop_attrs())
