"""Reading an archive: `extract_archive` makes a store from one, each member checked against
the manifest (size, sha256) and zip's crc32 while it is written into a temporary folder,
which becomes the store only once all of it is intact. The files are the archive's bytes,
so every array keeps its codecs (the store's crc32c checksum included).
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import tempfile
import zipfile
from pathlib import Path

from sweeps import store as _store
from sweeps.archive.errors import ArchiveConflict, ArchiveDamaged, ArchiveError, ArchiveInputError, ArchiveSummary
from sweeps.archive.members import ARCHIVE_FORMAT, ARCHIVE_FORMAT_VERSION, LEFT_OUT, MANIFEST, ZIP_ERRORS, copy_hashing


def _check_archive_path(archive: Path) -> None:
    if not archive.exists():
        raise ArchiveInputError(f"archive {archive}: does not exist")
    if not archive.is_file():
        raise ArchiveInputError(f"archive {archive}: is not a file; name an archive made by python -m sweeps.archive")
    with open(archive, "rb") as handle:
        head = handle.read(4)
    if head not in (b"PK\x03\x04", b"PK\x05\x06"):
        raise ArchiveInputError(f"archive {archive}: not a zip file; name an archive made by python -m sweeps.archive")


def _check_target(store: Path) -> None:
    if store.exists() and not store.is_dir():
        raise ArchiveInputError(f"store {store}: is a file; name a new store folder")
    if not store.parent.is_dir():
        raise ArchiveInputError(f"store {store}: the folder {store.parent} does not exist; create it or name another")
    if not os.access(store.parent, os.W_OK | os.X_OK):
        raise ArchiveInputError(f"store {store}: the folder {store.parent} is not writable; name another")
    if store.is_dir() and any(store.iterdir()):
        raise ArchiveConflict(f"store {store}: exists and is not empty; extract into a new store (a sweep store "
                              "is never merged into another)")


def _cut_member(archive: Path) -> str:
    """What a zip file that zipfile cannot open lacks, read along its local headers: the
    first member whose bytes end past the end of the file, or its member list."""
    size = archive.stat().st_size
    offset, previous = 0, None
    with open(archive, "rb") as handle:
        while True:
            handle.seek(offset)
            head = handle.read(30)
            if head[:4] in (b"PK\x01\x02", b"PK\x06\x06", b"PK\x05\x06"):
                return "its member list (the zip's central directory) is cut short or damaged"
            if len(head) < 30 or head[:4] != b"PK\x03\x04":
                after = f" after member {previous}" if previous else ""
                return f"it ends{after} without its member list (the file is truncated)"
            flags, _, _, _, _, compressed, _, name_len, extra_len = struct.unpack("<2xHHHHIIIHH", head[4:30])
            name = handle.read(name_len).decode("utf-8" if flags & 0x800 else "cp437", errors="replace")
            extra = handle.read(extra_len)
            if flags & 0x08:
                return f"member {name} or one after it is damaged (sizes not in the local header)"
            if compressed == 0xFFFFFFFF:  # zip64: the sizes are in the extra field 0x0001 (uncompressed, compressed)
                at = 0
                while at + 4 <= len(extra):
                    tag, length = struct.unpack("<HH", extra[at:at + 4])
                    if tag == 1 and length >= 16:
                        compressed = struct.unpack("<Q", extra[at + 12:at + 20])[0]
                        break
                    at += 4 + length
            end = offset + 30 + name_len + extra_len + compressed
            if end > size:
                return f"member {name} is cut short (the file is truncated)"
            offset, previous = end, name


def _safe_name(name: str) -> bool:
    parts = name.split("/")
    return bool(name) and not name.startswith("/") and "\\" not in name and all(p not in ("", ".", "..") for p in parts)


def _read_manifest(zf: zipfile.ZipFile, archive: Path) -> tuple[dict[str, list], tuple[str, ...]]:
    """({member: [size, sha256]}, the done run ids left out) of the manifest, the members checked against it."""
    names = zf.namelist()
    if MANIFEST not in names:
        raise ArchiveInputError(f"archive {archive}: a zip file without {MANIFEST}: "
                                "not made by python -m sweeps.archive")
    try:
        record = json.loads(zf.read(MANIFEST))
    except ZIP_ERRORS as err:  # ValueError: JSON that does not parse
        raise ArchiveDamaged(f"archive {archive}: member {MANIFEST}: damaged ({err}); make the archive again or "
                             "fetch another copy") from None
    if not isinstance(record, dict) or record.get("format") != ARCHIVE_FORMAT:
        raise ArchiveInputError(f"archive {archive}: {MANIFEST} is not a {ARCHIVE_FORMAT} manifest")
    if record.get("version") != ARCHIVE_FORMAT_VERSION:
        raise ArchiveInputError(f"archive {archive}: format version {record.get('version')!r}; this granjam reads "
                                f"version {ARCHIVE_FORMAT_VERSION}: use the granjam that wrote it")
    files = record.get("files")
    if not isinstance(files, dict):
        raise ArchiveDamaged(f"archive {archive}: member {MANIFEST}: no file list")
    left_out = record.get(LEFT_OUT, [])
    if not isinstance(left_out, list) or not all(isinstance(rid, str) for rid in left_out):
        raise ArchiveDamaged(f"archive {archive}: member {MANIFEST}: {LEFT_OUT} is not a list of run ids")
    members = [n for n in names if n != MANIFEST]
    seen = set()
    for name in members:
        if name in seen:
            raise ArchiveDamaged(f"archive {archive}: member {name}: appears twice")
        seen.add(name)
        if name not in files:
            raise ArchiveDamaged(f"archive {archive}: member {name}: not in the manifest")
        if not _safe_name(name):
            raise ArchiveDamaged(f"archive {archive}: member {name}: not a path inside a store")
    for name in files:
        if name not in seen:
            raise ArchiveDamaged(f"archive {archive}: member {name}: missing (listed in the manifest)")
    return files, tuple(left_out)


def extract_archive(archive, store) -> ArchiveSummary:
    """Make the store `store` from an archive written by `archive_store`, checking every member.

    The members are written into a temporary folder beside `store`, each checked against
    the manifest's size and sha256 (and zip's crc32), and the folder is renamed to
    `store` only when all are intact; on any failure nothing is left at `store`.

    Parameters
    ----------
    archive : str or os.PathLike
        The zip file.
    store : str or os.PathLike
        The store to create; its folder must exist, and it must not exist or be an empty folder.

    Returns
    -------
    ArchiveSummary
        The files extracted (and the done runs an unfinished-only archive left out).

    Raises
    ------
    ArchiveInputError
        `archive` is not a zip file or not a granjam archive; `store` is a file or its folder is missing.
    ArchiveConflict
        `store` exists and is not empty.
    ArchiveDamaged
        A member is missing, truncated or altered (the message names the archive and the member).
    ArchiveError
        A read or write failed (the message names the path).
    """
    archive, store = Path(archive), Path(store)
    _check_archive_path(archive)
    _check_target(store)
    try:
        zf = zipfile.ZipFile(archive, "r")
    except ZIP_ERRORS:
        try:
            why = _cut_member(archive)
        except (OSError, struct.error):
            why = "its headers are damaged"
        raise ArchiveDamaged(f"archive {archive}: {why}; make it again or fetch another copy") from None
    except OSError as err:
        raise ArchiveError(f"archive {archive}: cannot be read ({err.strerror or err})") from None
    temporary = None
    try:
        with zf:
            files, left_out = _read_manifest(zf, archive)
            temporary = Path(tempfile.mkdtemp(dir=store.parent, prefix=f".{store.name}.", suffix=".extract"))
            total = 0
            for name, (size, sha) in sorted(files.items()):
                target = temporary / name
                target.parent.mkdir(parents=True, exist_ok=True)
                try:
                    with zf.open(name) as src, open(target, "wb") as dst:
                        got_size, got_sha = copy_hashing(src, dst)
                        dst.flush()
                        os.fsync(dst.fileno())
                except ZIP_ERRORS as err:
                    raise ArchiveDamaged(f"archive {archive}: member {name}: damaged ({err}); make the archive again "
                                         "or fetch another copy") from None
                if (got_size, got_sha) != (size, sha):
                    what = (f"{got_size} bytes, {size} listed" if got_size != size
                            else "sha256 differs from the manifest")
                    raise ArchiveDamaged(f"archive {archive}: member {name}: {what}; make the archive again or "
                                         "fetch another copy")
                total += size
            if _store.read_store_info(temporary) is None:
                raise ArchiveInputError(f"archive {archive}: holds no sweep store (no zarr.json)")
            try:
                os.rename(temporary, store)  # onto a missing or empty folder, atomically
            except OSError:
                if store.is_dir() and any(store.iterdir()):
                    raise ArchiveConflict(f"store {store}: was filled by another process while extracting; "
                                          "nothing of the archive was written to it") from None
                raise
            temporary = None
            _fsync_folder(store.parent)
    except _store.StoreError as err:  # zarr.json matched the manifest yet does not read: archived from a broken store
        raise ArchiveInputError(f"archive {archive}: {err}") from None
    except OSError as err:
        raise ArchiveError(f"{err.filename or store}: {err.strerror or err} while extracting {archive}; "
                           f"nothing was written to {store}") from None
    finally:
        if temporary is not None:
            shutil.rmtree(temporary, ignore_errors=True)
    return ArchiveSummary(len(files), total, archive.stat().st_size, store, archive, left_out)


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems refuse fsync on a folder; the rename itself is atomic
    finally:
        os.close(fd)


__all__ = ["extract_archive"]
