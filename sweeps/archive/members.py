"""The members of an archive: which store files become members (archived, store_files),
how they are stored (is_chunk, MEMBER_TIME), the manifest member that lists them (MANIFEST,
its format and version) and the copy that hashes a member as it goes.
"""

from __future__ import annotations

import hashlib
import os
import struct
import zipfile
import zlib
from pathlib import Path

#: the member that lists every other member's [size, sha256]
MANIFEST = "granjam-archive.json"
#: the manifest's list of the done runs an archive written with unfinished=True left out
LEFT_OUT = "done_runs_left_out"
ARCHIVE_FORMAT = "granjam-store-archive"
ARCHIVE_FORMAT_VERSION = 1
#: an archive above this size is too large to commit (a note is printed; it is written all the same)
COMMIT_LIMIT_BYTES = 10 * 1000 * 1000
#: the time stamp of every member (zip's earliest): the archive depends on the store's bytes only
MEMBER_TIME = (1980, 1, 1, 0, 0, 0)
#: bytes copied at a time
BLOCK = 1 << 20
#: what zipfile raises on damaged bytes (a flipped byte in a header can name an unknown compression method)
ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, ValueError, struct.error)


def archived(name: str) -> bool:
    """Whether the store file `name` (store-relative, "/"-separated) goes into an archive.

    Left out: what belongs to a process of this machine rather than to the study: the
    lock and its holder record, stop requests, an attempt's running.json, and the
    temporary files of atomic writes (".<name>.<random>.tmp", left by a killed writer).
    """
    parts = name.split("/")
    if len(parts) == 1 and (name in ("sweep.lock", "sweep.lock.json") or name.startswith("stop-")):
        return False
    if len(parts) == 3 and parts[0] == "runs" and parts[2] == "running.json":
        return False
    return not any(part.startswith(".") and part.endswith(".tmp") for part in parts)


def store_files(path) -> list[str]:
    """Store-relative paths ("/"-separated, = Zarr keys) of every file an archive of the store holds, sorted."""
    path = Path(path)
    out = []
    for folder, dirs, files in os.walk(path):
        dirs.sort()
        base = Path(folder).relative_to(path)
        out += [(base / f).as_posix() for f in files]
    return sorted(name for name in out if archived(name))


def is_chunk(name: str) -> bool:
    """A Zarr chunk (v3 default keys <array>/c/i/j/...): compressed by its codecs already."""
    parts = name.split("/")
    return "c" in parts[:-1] and not parts[-1].endswith(".json")


def copy_hashing(source, target) -> tuple[int, str]:
    """Copy file object source to target; (bytes copied, sha256 hex digest)."""
    digest, size = hashlib.sha256(), 0
    while block := source.read(BLOCK):
        digest.update(block)
        target.write(block)
        size += len(block)
    return size, digest.hexdigest()


__all__ = ["ARCHIVE_FORMAT", "ARCHIVE_FORMAT_VERSION", "BLOCK", "COMMIT_LIMIT_BYTES", "LEFT_OUT", "MANIFEST",
           "MEMBER_TIME", "ZIP_ERRORS", "archived", "copy_hashing", "is_chunk", "store_files"]
