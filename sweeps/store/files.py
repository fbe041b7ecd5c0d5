"""The store's small files: atomic writes, checksummed JSON, and refused writes as StorageError.

A reader of any file written here sees the old file or the whole new one (a temporary file
in the same folder, fsync, os.replace). The checksummed JSON files (refinement.json, the
study ledgers, the quasi-static cost table) carry the sha256 of their content.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from sweeps.lock import STORAGE_ERRNOS, StorageError, StoreError, is_storage_error  # noqa: F401 - re-exported


class DamagedFileError(StoreError):
    """A checksummed JSON file (write_checked_json) is damaged, truncated or not UTF-8; the message names it."""



@contextlib.contextmanager
def writing(where):
    """Inside: an OSError of a refused write (is_storage_error) is raised as StorageError(err, where)."""
    try:
        yield
    except OSError as err:
        if not is_storage_error(err):
            raise
        raise StorageError(err, where) from None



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


def _json_type(value) -> str:
    return {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null"}.get(
        type(value), "number")


def now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")

