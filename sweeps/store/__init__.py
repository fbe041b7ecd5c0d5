"""The study store: one Zarr v3 hierarchy per study, read with xarray (docs/design.md "Store").

One module per idea; every name is importable from here as before the split:

    layout      the folder layout (sweeps.store.layout's docstring), dims and paths
    files       atomic writes, checksummed JSON, refused writes as StorageError
    codecs      the codec pipeline of every array: zstd, then a crc32c checksum
    grid        grid_index / cell_key on the coordinates; the phi coordinate (granjam.protocol.schedule)
    records     a run's status.json (typed RunStatus) and its checkpoint file
    integrity   digests of what a run wrote, check_run_files, mark_damaged, the checked reader
    describe    the per-run coordinates and CF attributes written into the store (sweeps.attributes' tables)
    template    creating, checking and growing the template (coordinator only)
    rundata     a run's series, configurations and fine series (workers)
    study       StudyStore: one store opened once, its metadata read once, the operations as methods
    reading     open_results, load_configurations, load_fine_series, run_records, damaged_runs, find_run_id

Imports: granjam, sweeps.lock, sweeps.spec (GRID_DECIMALS, STORE_SCHEMA) and sweeps.attributes
(pure tables); nothing else of sweeps imports back into it.
"""

from sweeps.lock import (  # noqa: F401
    STORAGE_ERRNOS,
    StorageError,
    StoreError,
    StoreLock,
    StoreLockedError,
    StorePathError,
    is_storage_error,
    lock_path,
)
from sweeps.store import codecs as _codecs
from sweeps.store.codecs import chunk_compressors, new_array, zarr_encoding  # noqa: F401
from sweeps.store.describe import (  # noqa: F401
    describe_store,
    rewrite_run_coordinates,
    run_coordinate_values,
    write_run_coordinates,
)
from sweeps.store.files import (  # noqa: F401
    CHECKSUM_FIELD,
    DamagedFileError,
    json_digest,
    now_iso,
    read_checked_json,
    write_binary_atomic,
    write_checked_json,
    write_json_atomic,
    write_text_atomic,
    writing,
)
from sweeps.store.grid import cell_key, grid_index, phi_grid, spec_phi_range  # noqa: F401
from sweeps.store.integrity import (  # noqa: F401
    StoreReadError,
    check_run_files,
    digests,
    file_digest,
    mark_damaged,
    run_files,
    variable_of,
)
from sweeps.store.layout import (  # noqa: F401
    ATTRS_KEY,
    BRANCHES,
    CELL_DIMS,
    RUN_FIELDS,
    SERIES_DIMS,
    cell_chunk_dir,
    checkpoint_path,
    run_dir,
    running_path,
    runs_dir,
    status_path,
    stop_path,
)
from sweeps.store.reading import (  # noqa: F401
    damaged_runs,
    find_run_id,
    load_configurations,
    load_fine_series,
    open_results,
    run_records,
)
from sweeps.store.records import (  # noqa: F401
    RunStatus,
    RunStatusError,
    load_checkpoint,
    load_status,
    read_status,
    reject_checkpoint,
    remove_checkpoint,
    save_checkpoint,
    status_problem,
)
from sweeps.store.rundata import clear_run_data, write_configurations, write_fine_series, write_run_series  # noqa: F401
from sweeps.store.study import StudyStore  # noqa: F401
from sweeps.store.template import (  # noqa: F401
    check_compatible,
    check_store_path,
    consolidate,
    creation_marker,
    prepare_store,
    read_store_info,
    spec_schema,
)

#: the name the store's older readers used for grid_index (the rounding comparison of canonical values)
_index_of = grid_index
_cell_key = cell_key


def __getattr__(name):
    # CHUNK_CHECKSUMS lives in sweeps.store.codecs (tests switch it off there); read through here as before
    if name == "CHUNK_CHECKSUMS":
        return _codecs.CHUNK_CHECKSUMS
    raise AttributeError(f"module 'sweeps.store' has no attribute {name!r}")


__all__ = [
    "BRANCHES", "SERIES_DIMS", "StoreError", "StoreLockedError", "StoreLock", "open_results", "load_configurations",
    "find_run_id", "run_records", "read_status", "prepare_store", "read_store_info", "check_compatible",
    "write_run_series", "write_configurations", "write_fine_series", "load_fine_series", "save_checkpoint",
    "load_checkpoint", "remove_checkpoint", "reject_checkpoint", "RunStatus", "RunStatusError", "load_status",
    "status_problem", "DamagedFileError", "write_checked_json", "read_checked_json", "json_digest", "CHUNK_CHECKSUMS",
    "chunk_compressors", "new_array", "creation_marker", "StudyStore", "StorageError", "StoreReadError",
    "grid_index", "phi_grid", "spec_phi_range",
]
