"""The study store: one Zarr v3 hierarchy per study, read with xarray (docs/design.md "Store").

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

import contextlib
import datetime as _dt
import errno
import functools
import hashlib
import json
import math
import os
import tempfile
import warnings
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr
import zarr

from granjam.params import LIMIT_FIELDS
from sweeps import attributes as _attributes
from sweeps.lock import StoreError, StoreLock, StoreLockedError, StorePathError, lock_path  # noqa: F401 - re-exported
from sweeps.spec import GRID_DECIMALS

# the store keeps runs/, checkpoints/, reductions/ and the lock file beside the Zarr
# hierarchy on purpose (plain files, one writer each); zarr says so on every open, and
# that consolidated metadata is not in the v3 spec yet: both are expected here, and are
# silenced only inside this module's own calls (the user's warning filters stay as they are)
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

BRANCHES = ("load", "unload")
CELL_DIMS = ("delta", "x_s", "seed")
SERIES_DIMS = CELL_DIMS + ("branch", "phi")
ATTRS_KEY = "granjam_sweep"
#: per-run metadata that open_results attaches as (delta, x_s, seed) coordinates
RUN_FIELDS = ("steps", "dt", "wall_s", "cpu_s", "compile_s", "particle_steps", "x_s_realised")


class StoreReadError(StoreError):
    """A stored file cannot be read back; the message names the run id, the variable and the file."""


class DamagedFileError(StoreError):
    """A checksummed JSON file (write_checked_json) is damaged, truncated or not UTF-8; the message names it."""


class RunStatusError(ValueError):
    """A runs/<run_id>/status.json that is not a run record (the message says what is wrong)."""


#: errno values of a write that the filesystem refused: disk full or over quota, read-only
#: filesystem, permission denied, I/O error, file too large (a CLI then exits with code 5)
STORAGE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO, errno.EFBIG})


def is_storage_error(err: BaseException) -> bool:
    """Whether `err` is an OSError of a refused write (its errno in STORAGE_ERRNOS)."""
    return isinstance(err, OSError) and err.errno in STORAGE_ERRNOS


class StorageError(Exception):
    """A write that the filesystem refused (STORAGE_ERRNOS; exit code 5).

    Parameters
    ----------
    err : OSError
        The refused write.
    where : str or Path
        The file or folder being written, named when the OSError names no file (a write
        that fails on a full disk names none).
    """

    def __init__(self, err: OSError, where):
        self.errno = err.errno
        self.path = Path(err.filename) if err.filename is not None else Path(where)
        name = errno.errorcode.get(err.errno, str(err.errno))
        super().__init__(f"cannot write {self.path}: {err.strerror or err} ({name})")


@contextlib.contextmanager
def writing(where):
    """Inside: an OSError of a refused write (is_storage_error) is raised as StorageError(err, where)."""
    try:
        yield
    except OSError as err:
        if not is_storage_error(err):
            raise
        raise StorageError(err, where) from None


#: new arrays end their codec pipeline with a crc32c checksum (tests switch it off to make old-layout stores)
CHUNK_CHECKSUMS = True


def chunk_compressors() -> tuple:
    """The bytes-to-bytes codecs of an array the store creates: zarr's default zstd (level 0), then crc32c.

    The checksum is the last codec, so a reader checks it before it decompresses anything,
    and any zarr 3 reader refuses a chunk with a changed byte. Without CHUNK_CHECKSUMS: zstd alone.
    """
    zstd = zarr.codecs.ZstdCodec(level=0, checksum=False)
    return (zstd, zarr.codecs.Crc32cCodec()) if CHUNK_CHECKSUMS else (zstd,)


def new_array(group, name: str, **kwargs):
    """group.create_array(name, ...) with the store's codecs (chunk_compressors)."""
    return group.create_array(name, compressors=chunk_compressors(), **kwargs)


# --------------------------------------------------------------------------- paths


def runs_dir(path) -> Path:
    return Path(path) / "runs"


def run_dir(path, run_id: str) -> Path:
    return runs_dir(path) / run_id


def status_path(path, run_id: str) -> Path:
    return run_dir(path, run_id) / "status.json"


def running_path(path, run_id: str) -> Path:
    return run_dir(path, run_id) / "running.json"


def stop_path(path, invocation: str) -> Path:
    """The file by which coordinator invocation `invocation` asks its running tasks to checkpoint and stop."""
    return Path(path) / f"stop-{invocation}"


def checkpoint_path(path, run_id: str) -> Path:
    return Path(path) / "checkpoints" / f"{run_id}.npz"


# --------------------------------------------------------------------------- small files


def _write_atomic(file: Path, write, mode: str = "w") -> None:
    """Write `file` through write(handle) on a temporary file in the same folder, fsync, os.replace."""
    file = Path(file)
    file.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=file.parent, prefix=f".{file.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, file)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text_atomic(file: Path, text: str) -> None:
    """Write text to `file` atomically (a reader sees the old file or the whole new one)."""
    _write_atomic(file, lambda handle: handle.write(text))


def write_json_atomic(file: Path, obj) -> None:
    """Write JSON to `file` atomically (a reader sees the old file or the whole new one)."""
    _write_atomic(file, lambda handle: json.dump(obj, handle, indent=1, sort_keys=True, default=_json_default))


def write_binary_atomic(file: Path, write) -> None:
    """Write `file` through write(handle), a binary file handle, atomically (sweeps.archive writes zips so)."""
    _write_atomic(file, write, mode="wb")


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


#: the field of a checksummed JSON file (write_checked_json) that holds its sha256
CHECKSUM_FIELD = "sha256"


def json_digest(document: dict) -> str:
    """sha256 (hex) of the canonical JSON of `document` less its CHECKSUM_FIELD: keys sorted,
    no spaces, ASCII, floats as Python writes them (NaN and inf included), so that a file
    parsed back gives the digest it was written with."""
    body = {k: v for k, v in document.items() if k != CHECKSUM_FIELD}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=_json_default)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def write_checked_json(file: Path, document: dict, sort_keys: bool = False) -> None:
    """Write a JSON object atomically with a CHECKSUM_FIELD (json_digest of the rest), indent 1.

    The one writer of the checksummed files (refinement.json, the study ledgers, the
    quasi-static cost table); read_checked_json verifies them. Keys keep their order unless
    sort_keys; the checksum comes last.
    """
    plain = json.loads(json.dumps(document, default=_json_default))  # numpy values as a reader sees them
    plain.pop(CHECKSUM_FIELD, None)
    plain[CHECKSUM_FIELD] = json_digest(plain)
    write_text_atomic(file, json.dumps(plain, indent=1, sort_keys=sort_keys) + "\n")


def read_checked_json(file: Path) -> dict | None:
    """The JSON object of a file written by write_checked_json, or None when there is no file.

    Raises DamagedFileError, one line naming the file, when it is not UTF-8, not JSON
    (truncated, say), not an object, or its CHECKSUM_FIELD does not match the rest. A file
    without that field (written before checksums) is accepted as it is.
    """
    file = Path(file)
    try:
        raw = file.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as err:
        raise DamagedFileError(f"{file}: unreadable ({err.strerror or err})") from None
    restore = "restore it from version control or a backup"
    try:
        document = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise DamagedFileError(f"{file}: damaged: not UTF-8 text (byte {err.start}); {restore}") from None
    except json.JSONDecodeError as err:
        raise DamagedFileError(f"{file}: damaged: not JSON ({err.msg} at line {err.lineno}, column {err.colno}; "
                               f"truncated?); {restore}") from None
    if not isinstance(document, dict):
        raise DamagedFileError(f"{file}: damaged: a JSON {_json_type(document)}, not an object; {restore}")
    recorded = document.get(CHECKSUM_FIELD)
    if recorded is not None and recorded != json_digest(document):
        raise DamagedFileError(f"{file}: damaged: its {CHECKSUM_FIELD} does not match its content (altered since "
                               f"it was written); {restore}")
    return document


#: numeric fields of a run record: a number or null where present
_NUMERIC_FIELDS = RUN_FIELDS + ("rebuilds", "n_large", "n_small", "write_s", "checkpoints_written")


@dataclass(frozen=True)
class RunStatus:
    """A run's status record (runs/<run_id>/status.json), validated by from_dict.

    run_id : the run; status : "done", "failed", "damaged" or what a later tool writes;
    reason : why it is not done ("" when done; None when the record has none); files :
    {store-relative path: (size in bytes, zlib.crc32)} of every file a done run wrote, None
    for records written before checksums; record : every field as stored (these included).
    """

    run_id: str
    status: str
    reason: str | None = None
    files: Mapping[str, tuple[int, int]] | None = None
    record: Mapping[str, object] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The record as status.json holds it (a new dict; the run_id filled in where it had none)."""
        return {**self.record, "run_id": self.run_id, "status": self.status}

    @classmethod
    def from_dict(cls, data, run_id: str | None = None) -> RunStatus:
        """Validate a parsed status.json; RunStatusError names what is wrong.

        run_id : the run the file belongs to (its folder): a record naming another run is
        refused, one naming none gets it. A record needs a non-empty "status" string;
        "run_id" and "reason" are strings, "files" maps paths to [size, crc32] (non-negative
        integers), the numeric fields (steps, dt, wall_s, ...) are numbers or null, where present.
        """
        if not isinstance(data, dict):
            raise RunStatusError(f"not a run record: a JSON {_json_type(data)}, not an object")
        state = data.get("status")
        if not isinstance(state, str) or not state:
            raise RunStatusError("not a run record: no 'status' string" if "status" not in data
                                 else f"not a run record: 'status' is {state!r}, not a non-empty string")
        rid = data.get("run_id", run_id)
        if not isinstance(rid, str) or not rid:
            raise RunStatusError(f"'run_id' is {rid!r}, not a run id")
        if run_id is not None and rid != run_id:
            raise RunStatusError(f"the record is run {rid}'s, not run {run_id}'s")
        reason = data.get("reason")
        if reason is not None and not isinstance(reason, str):
            raise RunStatusError(f"'reason' is a JSON {_json_type(reason)}, not a string")
        files = data.get("files")
        if files is not None:
            if not isinstance(files, dict):
                raise RunStatusError(f"'files' is a JSON {_json_type(files)}, not an object")
            for name, digest in files.items():
                if not (isinstance(digest, (list, tuple)) and len(digest) == 2
                        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in digest)):
                    raise RunStatusError(f"'files' entry {name!r} is {digest!r}, not [size, crc32]")
            files = {name: (int(size), int(crc)) for name, (size, crc) in files.items()}
        for name in _NUMERIC_FIELDS:
            value = data.get(name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
                raise RunStatusError(f"{name!r} is {value!r}, not a number")
        return cls(run_id=rid, status=state, reason=reason, files=files, record=dict(data))


def _json_type(value) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null"}.get(
        type(value), "number")


def load_status(path, run_id: str) -> RunStatus | None:
    """The validated status record of a run; None when it has none (never run, or still running).

    Raises RunStatusError, naming the file, when status.json exists but is not a run record
    (not UTF-8, not JSON, not an object, no status string, another run's record, ...).
    """
    file = status_path(path, run_id)
    try:
        raw = file.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as err:
        raise RunStatusError(f"{file}: unreadable ({err.strerror or err})") from None
    try:
        return RunStatus.from_dict(json.loads(raw.decode("utf-8")), run_id)
    except UnicodeDecodeError:
        raise RunStatusError(f"{file}: not UTF-8 text") from None
    except json.JSONDecodeError as err:
        raise RunStatusError(f"{file}: not JSON ({err})") from None
    except RunStatusError as err:
        raise RunStatusError(f"{file}: {err}") from None


def status_problem(path, run_id: str) -> str | None:
    """Why run_id's status.json is not a run record (it counts as missing), or None (absent or valid)."""
    try:
        load_status(path, run_id)
    except RunStatusError as err:
        return str(err)
    return None


def read_status(path, run_id: str) -> dict | None:
    """The status record of a run as a dict (RunStatus.to_dict), or None when it has none.

    Every reader of status.json comes here: a file that is not a run record (status_problem
    says why) is None too, so the run counts as missing everywhere and a sweep redoes it.
    """
    try:
        record = load_status(path, run_id)
    except RunStatusError:
        return None
    return None if record is None else record.to_dict()


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


# --------------------------------------------------------------------------- checkpoints


def save_checkpoint(path, run_id: str, state: dict) -> None:
    """Persist a protocol checkpoint (dict of numpy arrays) atomically as .npz."""
    arrays = {k: np.asarray(v) for k, v in state.items()}
    _write_atomic(checkpoint_path(path, run_id), lambda handle: np.savez(handle, **arrays), mode="wb")


def load_checkpoint(path, run_id: str) -> dict | None:
    """The last checkpoint of a run as a dict of arrays, or None (absent or unreadable)."""
    file = checkpoint_path(path, run_id)
    if not file.exists():
        return None
    try:
        with np.load(file, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception:  # noqa: BLE001 - a corrupt checkpoint only costs a restart from zero
        return None


def remove_checkpoint(path, run_id: str) -> None:
    checkpoint_path(path, run_id).unlink(missing_ok=True)


def reject_checkpoint(path, run_id: str) -> Path | None:
    """Set a run's checkpoint aside as checkpoints/<run_id>.rejected-<n>.npz (n: the first free
    number from 1), so that the run starts from the beginning and the file stays for a look.
    Returns the new path, or None when the run has no checkpoint."""
    file = checkpoint_path(path, run_id)
    n = 1
    while (target := file.with_name(f"{run_id}.rejected-{n}.npz")).exists():
        n += 1
    try:
        os.replace(file, target)
    except FileNotFoundError:
        return None
    return target


# --------------------------------------------------------------------------- template (coordinator)


def phi_grid(k_lo: int, k_hi: int, phi_step: float) -> np.ndarray:
    """The store's phi coordinate: k * phi_step for k in [k_lo, k_hi], rounded to 10 decimals."""
    return np.round(np.arange(k_lo, k_hi + 1) * phi_step, 10)


def spec_phi_range(points, phi_step: float) -> tuple[int, int]:
    """(k_lo, k_hi) such that every run's own grid k * phi_step lies in the store grid."""
    k_lo = min(math.floor(p.params.phi_0 / phi_step + 1e-9) for p in points)
    k_hi = max(math.ceil(p.params.phi_max / phi_step - 1e-9) for p in points)
    return k_lo, k_hi


def _open_root(path, mode="r+"):
    return zarr.open_group(str(path), mode=mode, zarr_format=3, use_consolidated=False)


def check_store_path(path) -> None:
    """Refuse (StorePathError) a store path that is a file, lies under a file or cannot be created."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise StorePathError(f"store {path}: is a file, not a store directory; name a directory with --store")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise StorePathError(f"store {path}: lies under the file {parent}, which is not a directory; name another --store")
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
    by_cell = {_cell_key(*v): k for k, v in stored_runs.items()}
    for point in spec.points():
        other = by_cell.get(_cell_key(*point.key))
        if other is not None and other != point.run_id:
            raise StoreError(
                f"run (delta={point.delta}, x_s={point.x_s}, seed={point.seed}) resolves to different parameters "
                f"(run id {point.run_id}) than the stored run {other} (did the code's defaults change?); name a new store"
            )


def _index_of(values: np.ndarray, value) -> int:
    """Index of the coordinate equal to `value` once both are canonical (spec.canonical_grid_value), or -1."""
    hits = np.flatnonzero(np.round(np.asarray(values, dtype=np.float64), GRID_DECIMALS) == round(float(value), GRID_DECIMALS))
    return int(hits[0]) if hits.size else -1


def _cell_key(delta, x_s, seed) -> tuple:
    return (round(float(delta), GRID_DECIMALS), round(float(x_s), GRID_DECIMALS), int(seed))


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
            arr = new_array(root, name, shape=(len(axes[name]),), chunks=(256,), dtype=dtype, fill_value=0,
                             dimension_names=[name])
            arr[:] = np.asarray(axes[name], dtype=dtype)
        branch = new_array(root, "branch", shape=(2,), dtype=str, dimension_names=["branch"])
        branch[:] = np.asarray(BRANCHES)
        phi = phi_grid(k_lo, k_hi, phi_step)
        arr = new_array(root, "phi", shape=phi.shape, chunks=phi.shape, dtype="float64", fill_value=0.0,
                         dimension_names=["phi"])
        arr[:] = phi
        shape = tuple(len(axes[d]) for d in CELL_DIMS) + (2, phi.size)
        for name in variables:
            new_array(root, name, shape=shape, chunks=(1, 1, 1, 2, phi.size), dtype="float64", fill_value=np.nan,
                       dimension_names=list(SERIES_DIMS))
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
                new_array(root, name, shape=shape, chunks=root[info["series_variables"][0]].chunks, dtype="float64",
                           fill_value=np.nan, dimension_names=list(SERIES_DIMS))
                info["series_variables"].append(name)
        variables = info["series_variables"]
        stored_k = np.rint(root["phi"][:] / phi_step).astype(np.int64)
        if k_lo < stored_k[0]:
            raise StoreError(
                f"the spec reaches phi = {k_lo * phi_step:.4g}, below the store's lowest phi = {stored_k[0] * phi_step:.4g}; "
                "the phi grid can grow only upwards: name a new store"
            )
        for name in CELL_DIMS:
            stored = root[name][:]
            new = [v for v in axes[name] if _index_of(stored, v) < 0]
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
        cells[p.key] = tuple(_index_of(coords[d], v) for d, v in zip(CELL_DIMS, p.key))
        runs[p.run_id] = [p.delta, p.x_s, p.seed]
    info["runs"] = runs
    root.attrs[ATTRS_KEY] = info
    _attributes.describe_store(root, path, info, spec, code_version)  # per-run coordinates, CF attributes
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


# --------------------------------------------------------------------------- per-run writes (worker)


@_quiet_zarr
def write_run_series(path, cell: tuple[int, int, int], series: xr.Dataset, phi_step: float) -> list[str]:
    """Write one run's scalar series into its own chunks; returns the variables the store lacks."""
    root = _open_root(path)
    phi_store = root["phi"][:]
    k0 = int(np.rint(phi_store[0] / phi_step))
    idx = np.rint(np.asarray(series["phi"].values, dtype=np.float64) / phi_step).astype(np.int64) - k0
    if idx.size == 0 or idx.min() < 0 or idx.max() >= phi_store.size:
        raise StoreError(f"run phi range [{series.phi.values.min()}, {series.phi.values.max()}] lies outside the store's phi grid")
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
        arr = new_array(group, name, shape=values.shape, chunks=values.shape, dtype=values.dtype,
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
    encoding = {name: {"compressors": chunk_compressors()} for name in fine.variables}
    fine.to_zarr(str(target), mode="w", zarr_format=3, consolidated=False, encoding=encoding)


# --------------------------------------------------------------------------- integrity (docs/design.md "Store integrity")


def cell_chunk_dir(path, variable: str, cell: tuple[int, int, int]) -> Path:
    """The folder of one run's chunks of one series variable (Zarr v3 default chunk keys)."""
    i, j, k = cell
    return Path(path) / variable / "c" / str(i) / str(j) / str(k)


def run_files(path, run_id: str, cell: tuple[int, int, int], variables) -> list[str]:
    """Store-relative paths ("/"-separated, = Zarr keys) of every file a run wrote: its series
    chunks, and its configurations/ and fine/ groups."""
    path = Path(path)
    out = []
    folders = [cell_chunk_dir(path, v, cell) for v in variables]
    folders += [run_dir(path, run_id) / "configurations", run_dir(path, run_id) / "fine"]
    for folder in folders:
        if folder.is_dir():
            out += sorted(f.relative_to(path).as_posix() for f in folder.rglob("*") if f.is_file())
    return out


def file_digest(file: Path) -> tuple[int, int]:
    """(size in bytes, zlib.crc32) of a file."""
    crc, size = 0, 0
    with open(file, "rb") as handle:
        while block := handle.read(1 << 20):
            crc = zlib.crc32(block, crc)
            size += len(block)
    return size, crc


def digests(path, files) -> dict[str, list[int]]:
    """{relative path: [size, crc32]} of `files` (relative to the store)."""
    return {name: list(file_digest(Path(path) / name)) for name in files}


def variable_of(name: str) -> str:
    """The variable a store file belongs to: "n_L" for n_L/c/..., "configurations/pos" for runs/<id>/configurations/pos/..."""
    parts = name.split("/")
    if parts[0] == "runs" and len(parts) > 3:
        return f"{parts[2]}/{parts[3]}" if parts[3] != "zarr.json" else parts[2]
    return parts[0]


def check_run_files(path, record: dict, verify: bool = False) -> list[str]:
    """What is wrong with the files a done run recorded (empty: intact).

    Always the size of every file and the crc32 of the run's series chunks (a few kB per
    run: a rerun or status finds a changed byte there without verify); with verify the
    crc32 of every file too (configurations/ and fine/: a few MB per run). Each problem
    names the run id, the variable and the file. A record without "files" (written before
    checksums) passes.
    """
    path = Path(path)
    problems = []
    rid = record.get("run_id", "?")
    for name, (size, crc) in (record.get("files") or {}).items():
        file = path / name
        where = f"run {rid}: variable {variable_of(name)}: file {file}"
        try:
            have = file.stat().st_size
        except FileNotFoundError:
            problems.append(f"{where}: missing")
            continue
        if have != size:
            problems.append(f"{where}: {have} bytes, {size} recorded")
        elif (verify or not name.startswith("runs/")) and (got := file_digest(file)[1]) != crc:
            problems.append(f"{where}: checksum mismatch (crc32 {got:08x}, {crc:08x} recorded)")
    return problems


def mark_damaged(path, record: dict, problems: list[str]) -> dict:
    """Rewrite a done run's status as "damaged" (the data it points to is incomplete)."""
    damaged = {**record, "status": "damaged", "reason": f"{len(problems)} damaged file(s): {problems[0]}", "damage": problems,
               "damaged_found": now_iso()}
    write_json_atomic(status_path(path, record["run_id"]), damaged)
    return damaged


def clear_run_data(path, run_id: str, cell: tuple[int, int, int], variables) -> None:
    """Remove what a run that is about to be (re)computed has left: its chunks, configurations, fine series.

    Coordinator only, under the lock; a cell's chunks belong to its run alone.
    """
    import shutil

    for folder in [cell_chunk_dir(path, v, cell) for v in variables] + [run_dir(path, run_id) / "configurations", run_dir(path, run_id) / "fine"]:
        shutil.rmtree(folder, ignore_errors=True)


class _CheckedStore(zarr.storage.WrapperStore):
    """Read-only view of a store for open_results: chunks of blocked cells (damaged runs, and
    runs not done when only done runs are shown) read as absent (NaN, their bytes are never
    decoded); every chunk a run recorded is checked against its
    recorded size and crc32 when read, and a mismatch raises StoreReadError naming the run
    id, the variable and the file."""

    def __init__(self, store, expected: dict | None = None, blocked: frozenset = frozenset(), root: str = "",
                 series: frozenset = frozenset()):
        """expected: {key: ((size, crc32), run_id)}; blocked: cells (i, j, k) whose chunks of the
        `series` variables read as absent."""
        super().__init__(store)
        self._expected = expected or {}
        self._blocked = blocked
        self._root = root
        self._series = series

    def _with_store(self, store):
        return type(self)(store, self._expected, self._blocked, self._root, self._series)

    def __eq__(self, other):
        return isinstance(other, _CheckedStore) and self._store == other._store and self._blocked == other._blocked

    async def get(self, key, prototype, byte_range=None):
        parts = key.split("/")
        if (len(parts) >= 5 and parts[0] in self._series and parts[1] == "c"
                and (int(parts[2]), int(parts[3]), int(parts[4])) in self._blocked):
            return None
        buf = await self._store.get(key, prototype, byte_range)
        want = self._expected.get(key)
        if want is not None and byte_range is None:
            (size, crc), rid = want
            where = f"run {rid}: variable {variable_of(key)}: file {Path(self._root) / key}"
            if buf is None:
                raise StoreReadError(f"{where}: missing")
            data = buf.to_bytes()
            if len(data) != size or zlib.crc32(data) != crc:
                raise StoreReadError(f"{where}: {len(data)} bytes, crc32 {zlib.crc32(data):08x}; recorded {size} bytes, "
                                     f"crc32 {crc:08x} (rerun the sweep to recompute the run)")
        return buf


# --------------------------------------------------------------------------- reading


def run_records(path) -> dict[str, dict]:
    """{run_id: status record} of every run of the store that has a status."""
    info = read_store_info(path) or {}
    out = {}
    for rid in info.get("runs", {}):
        record = read_status(path, rid)
        if record is not None:
            out[rid] = record
    return out


@_quiet_zarr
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
    path = Path(path)
    info = read_store_info(path)
    if info is None:
        raise StoreError(f"no sweep store at {path}")
    coords_only = xr.open_zarr(str(path), consolidated=True, zarr_format=3, chunks=None, drop_variables=info["series_variables"])
    coords = {d: coords_only[d].values for d in CELL_DIMS}
    shape = tuple(coords[d].size for d in CELL_DIMS)
    run_ids = np.full(shape, "", dtype=object)
    status = np.full(shape, "missing", dtype=object)
    meta = {name: np.full(shape, np.nan) for name in RUN_FIELDS}
    expected, blocked = {}, set()
    for rid, (delta, x_s, seed) in info["runs"].items():
        cell = tuple(_index_of(coords[d], v) for d, v in zip(CELL_DIMS, (delta, x_s, seed)))
        if min(cell) < 0:
            continue
        run_ids[cell] = rid
        record = read_status(path, rid)
        if record is None:
            if only_done:
                blocked.add(cell)
            continue
        state = record.get("status", "missing")
        files = record.get("files") or {}
        if state == "done" and check_run_files(path, record, verify):
            state = "damaged"
        status[cell] = state
        if state == "done":
            expected.update({name: (tuple(files[name]), rid) for name in files if not name.startswith("runs/")})
        elif state == "damaged" or only_done:
            blocked.add(cell)
        for name in RUN_FIELDS:
            value = record.get(name)
            if value is not None:
                meta[name][cell] = value
    checked = _CheckedStore(zarr.storage.LocalStore(str(path), read_only=True), expected, frozenset(blocked), str(path),
                            frozenset(info["series_variables"]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        ds = xr.open_zarr(checked, consolidated=True, zarr_format=3)
    ds.attrs.pop(ATTRS_KEY, None)
    ds.attrs.update({"phi_step": info["phi_step"], "run_params": json.dumps(info["run_params"], sort_keys=True), "store": str(path)})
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


def damaged_runs(path, verify: bool = False) -> dict[str, list[str]]:
    """{run_id: problems} of the done runs whose recorded files are missing, resized or (verify) altered."""
    info = read_store_info(path) or {}
    out = {}
    for rid in info.get("runs", {}):
        record = read_status(path, rid)
        if record is not None and record.get("status") in ("done", "damaged"):
            problems = record.get("damage", []) if record["status"] == "damaged" else check_run_files(path, record, verify)
            if problems:
                out[rid] = problems
    return out


def find_run_id(path, delta: float, x_s: float, seed: int) -> str:
    """The run id of grid point (delta, x_s, seed) in the store; KeyError if the store has none."""
    info = read_store_info(path)
    if info is None:
        raise StoreError(f"no sweep store at {path}")
    want = _cell_key(delta, x_s, seed)
    for rid, cell in info["runs"].items():
        if _cell_key(*cell) == want:
            return rid
    raise KeyError(f"the store has no run at delta={delta}, x_s={x_s}, seed={seed}")


@_quiet_zarr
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
    from granjam.protocol import Configuration

    rid = find_run_id(path, delta, x_s, seed)
    record = read_status(path, rid)
    if record is None or record.get("status") != "done":
        raise KeyError(f"run {rid} (delta={delta}, x_s={x_s}, seed={seed}) is not done")
    _check_group(path, record, "configurations")
    target = run_dir(path, rid) / "configurations"
    try:
        group = zarr.open_group(str(target), mode="r", zarr_format=3)
        labels = list(group.attrs["labels"])
        branches = list(group.attrs["branches"])
    except Exception as err:  # noqa: BLE001 - any read failure: say which run, variable and file
        raise StoreReadError(f"run {rid}: variable configurations: file {target / 'zarr.json'}: unreadable ({type(err).__name__}: {err})") from None
    if not labels:
        return []
    data = {}
    for name in ("pos", "radius", "species", "q6", "phi", "box"):
        try:
            data[name] = group[name][...]
        except Exception as err:  # noqa: BLE001
            raise StoreReadError(f"run {rid}: variable configurations/{name}: file {target / name}: unreadable "
                                 f"({type(err).__name__}: {err})") from None
    return [
        Configuration(
            label=labels[n], branch=branches[n], phi=float(data["phi"][n]), pos=data["pos"][n], radius=data["radius"][n],
            species=data["species"][n], box=float(data["box"][n]), q6=data["q6"][n],
        )
        for n in range(len(labels))
    ]


@_quiet_zarr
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
    rid = find_run_id(path, delta, x_s, seed)
    record = read_status(path, rid)
    if record is None or record.get("status") != "done":
        raise KeyError(f"run {rid} (delta={delta}, x_s={x_s}, seed={seed}) is not done")
    target = run_dir(path, rid) / "fine"
    _check_group(path, record, "fine")
    if not target.exists():
        return None
    try:
        return xr.open_zarr(str(target), consolidated=False, zarr_format=3).load()
    except Exception as err:  # noqa: BLE001 - any read failure: say which run, variable and file
        raise StoreReadError(f"run {rid}: variable fine: files under {target}: unreadable ({type(err).__name__}: {err})") from None


def _check_group(path, record: dict, group: str) -> None:
    """StoreReadError if a recorded file of the run's group (configurations, fine) is missing, resized or altered."""
    prefix = f"runs/{record.get('run_id')}/{group}/"
    files = {k: v for k, v in (record.get("files") or {}).items() if k.startswith(prefix)}
    problems = check_run_files(path, {**record, "files": files}, verify=True)
    if problems:
        raise StoreReadError(problems[0] + "; rerun the sweep to recompute the run")


__all__ = [
    "BRANCHES", "SERIES_DIMS", "StoreError", "StoreLockedError", "StoreLock", "open_results", "load_configurations",
    "find_run_id", "run_records", "read_status", "prepare_store", "read_store_info", "check_compatible",
    "write_run_series", "write_configurations", "write_fine_series", "load_fine_series", "save_checkpoint",
    "load_checkpoint", "remove_checkpoint", "reject_checkpoint", "RunStatus", "RunStatusError", "load_status",
    "status_problem", "DamagedFileError", "write_checked_json", "read_checked_json", "json_digest", "CHUNK_CHECKSUMS",
    "chunk_compressors", "new_array", "creation_marker",
]
