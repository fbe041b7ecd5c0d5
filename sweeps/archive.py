"""`python -m sweeps.archive STORE OUT.zip` and `--extract OUT.zip STORE`: a whole study store as one file.

The archive is a zip whose members are the store's files under their store-relative
paths, so zarr's ``ZipStore`` reads the Zarr hierarchy in it as it is::

    xarray.open_zarr(zarr.storage.ZipStore("OUT.zip", mode="r"))

(zarr 3 takes a plain string path for a folder, so ``xarray.open_zarr("OUT.zip")`` finds
no group; ``xarray.open_zarr("zip://::OUT.zip")`` through fsspec works too.)

What it holds: the Zarr data, every runs/<run_id>/ folder (status.json, configurations/,
fine/), checkpoints/, reductions/, refinement.json, any other file of the store; not the
lock (sweep.lock, sweep.lock.json), a stop request (stop-<token>), an attempt's
runs/<run_id>/running.json (the pid and host of this machine) or the temporary file of
an interrupted atomic write. The member MANIFEST lists every other member's size and
sha256; zip's own crc32 covers each member, the manifest too. Zarr chunks (compressed
already) are stored as they are, everything else deflated. Members are sorted and carry a
fixed time stamp, so the same store gives the same archive, byte for byte.

Extraction checks every member against the manifest while writing it into a temporary
folder beside STORE, and renames that folder into place only once all of it is intact:
a damaged or truncated archive leaves nothing at STORE. The extracted store is the
original one, so ``python -m sweeps.run SPEC --store STORE`` skips its done runs and
continues its checkpointed ones from their checkpoints.

Exit codes: 0 done, 2 bad input, 3 store conflict (a sweep holds the lock, OUT or STORE
exists), 5 storage error (damaged archive or store, a failed read or write), 130
interrupted.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import os
import shutil
import signal
import struct
import sys
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

from granjam.provenance import add_version_argument
from sweeps import store as _store
from sweeps.lock import lock_path

#: the member that lists every other member's [size, sha256]
MANIFEST = "granjam-archive.json"
ARCHIVE_FORMAT = "granjam-store-archive"
ARCHIVE_FORMAT_VERSION = 1
#: an archive above this size is too large to commit (a note is printed; it is written all the same)
COMMIT_LIMIT_BYTES = 10 * 1000 * 1000
#: the time stamp of every member (zip's earliest): the archive depends on the store's bytes only
MEMBER_TIME = (1980, 1, 1, 0, 0, 0)
_BLOCK = 1 << 20
#: what zipfile raises on damaged bytes (a flipped byte in a header can name an unknown compression method)
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, ValueError, struct.error)


class ArchiveError(RuntimeError):
    """An archive cannot be written or read; exit_code says why (2 bad input, 3 conflict, 5 storage)."""

    exit_code = 5
    label = "storage error"


class ArchiveInputError(ArchiveError):
    """A path that is not a store, not an archive, or cannot be used (exit code 2)."""

    exit_code = 2
    label = "bad input"


class ArchiveConflict(ArchiveError):
    """A sweep holds the store's lock, or the output exists (exit code 3)."""

    exit_code = 3
    label = "refused"


class ArchiveDamaged(ArchiveError):
    """A member of an archive (or a file of the store) is missing, cut short or altered (exit code 5)."""

    exit_code = 5
    label = "damaged"


@dataclass(frozen=True)
class ArchiveSummary:
    """What one archive or extraction moved.

    files : number of store files; data_bytes : their total size in bytes;
    archive_bytes : the size of the archive file in bytes; store, archive : the two paths.
    """

    files: int
    data_bytes: int
    archive_bytes: int
    store: Path
    archive: Path


# --------------------------------------------------------------------------- what a store holds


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


def _is_chunk(name: str) -> bool:
    """A Zarr chunk (v3 default keys <array>/c/i/j/...): compressed by its codecs already."""
    parts = name.split("/")
    return "c" in parts[:-1] and not parts[-1].endswith(".json")


def _copy_hashing(source, target) -> tuple[int, str]:
    """Copy file object source to target; (bytes copied, sha256 hex digest)."""
    digest, size = hashlib.sha256(), 0
    while block := source.read(_BLOCK):
        digest.update(block)
        target.write(block)
        size += len(block)
    return size, digest.hexdigest()


# --------------------------------------------------------------------------- archive


def _check_store(store: Path) -> None:
    if not store.exists():
        raise ArchiveInputError(f"store {store}: does not exist; name a sweep store (the folder --store named)")
    if not store.is_dir():
        raise ArchiveInputError(f"store {store}: is a file, not a store directory; name a sweep store")
    try:  # not check_store_path: a store this process cannot write can still be archived
        info = _store.read_store_info(store)
    except _store.StoreError as err:  # StorePathError, or a Zarr group that is no sweep store
        raise ArchiveInputError(str(err)) from None
    if info is None:
        raise ArchiveInputError(f"store {store}: not a granjam sweep store (no {store / 'zarr.json'})")


def _check_output(out: Path, store: Path, force: bool) -> None:
    if not out.parent.is_dir():
        raise ArchiveInputError(f"output {out}: the folder {out.parent} does not exist; create it or name another")
    if out.is_dir():
        example = out / (store.name + ".zip")
        raise ArchiveInputError(f"output {out}: is a directory; name the archive file, e.g. {example}")
    if out.resolve().is_relative_to(store.resolve()):
        raise ArchiveInputError(f"output {out}: lies inside the store {store}; write the archive elsewhere")
    if out.exists() and not force:
        raise ArchiveConflict(f"output {out}: exists; give --force to replace it, or name another")
    if not os.access(out.parent, os.W_OK | os.X_OK):
        raise ArchiveInputError(f"output {out}: the folder {out.parent} is not writable; name another")


class _ReadOnlyLockCheck:
    """A shared flock on STORE/sweep.lock, for a store this process cannot write: it fails
    while a sweep holds the lock, and a sweep cannot start while it is held."""

    def __init__(self, store: Path):
        self.store, self.fd = store, None

    def __enter__(self):
        try:
            self.fd = os.open(lock_path(self.store), os.O_RDONLY)
        except FileNotFoundError:
            return self  # never swept here, and nobody can create the lock in a folder we cannot write either
        try:
            fcntl.flock(self.fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            raise _store.StoreLockedError(f"store {self.store} is being written by another sweep; "
                                          "wait for it to end") from None
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            os.close(self.fd)  # releases the flock


def _store_lock(store: Path):
    """The store's lock for the time of the archive: StoreLock where the store is writable."""
    if os.access(store, os.W_OK) and (not lock_path(store).exists() or os.access(lock_path(store), os.W_OK)):
        return _store.StoreLock(store)
    return _ReadOnlyLockCheck(store)


def _check_done_runs(store: Path) -> None:
    """ArchiveDamaged when a done run's recorded files are missing or altered: an archive
    would carry the damage to every copy."""
    for record in _store.run_records(store).values():
        if record.get("status") == "done":
            problems = _store.check_run_files(store, record, verify=True)
            if problems:
                raise ArchiveDamaged(f"{problems[0]}; recompute it with python -m sweeps.run SPEC --store {store} "
                                     "--verify, then archive again")


def archive_store(store, out, force: bool = False) -> ArchiveSummary:
    """Write the whole sweep store `store` as one zip file `out` (atomically: a temporary
    file beside `out`, then a rename).

    Parameters
    ----------
    store : path of a granjam sweep store.
    out : path of the archive to write; its folder must exist.
    force : replace an existing `out`.

    Returns
    -------
    ArchiveSummary of the files archived.

    Raises
    ------
    ArchiveInputError
        `store` is not a sweep store, `out` is a folder, lies in the store or its folder is missing.
    ArchiveConflict
        A sweep holds the store's lock, or `out` exists and not `force`.
    ArchiveDamaged
        A done run's files differ from its status record.
    ArchiveError
        A read or write failed (the message names the path); `out` is unchanged.
    """
    store, out = Path(store), Path(out)
    _check_store(store)
    _check_output(out, store, force)
    try:
        with _store_lock(store):
            _check_done_runs(store)
            names = store_files(store)
            if MANIFEST in names:
                raise ArchiveInputError(f"store {store}: holds a file {MANIFEST}, the name of the archive's manifest; "
                                        "move it out of the store")
            manifest, total = {}, 0

            def write(handle):
                nonlocal total
                os.fchmod(handle.fileno(), 0o644)  # a file to share and commit, not the temporary file's 0600
                with zipfile.ZipFile(handle, "w", allowZip64=True) as zf:
                    for name in names:
                        source = store / name
                        info = zipfile.ZipInfo(name, date_time=MEMBER_TIME)
                        info.compress_type = zipfile.ZIP_STORED if _is_chunk(name) else zipfile.ZIP_DEFLATED
                        info.external_attr = 0o644 << 16
                        info.file_size = source.stat().st_size  # zip64 headers where a member needs them
                        with open(source, "rb") as src, zf.open(info, "w") as dst:
                            size, sha = _copy_hashing(src, dst)
                        manifest[name] = [size, sha]
                        total += size
                    # no store name or time: the archive is a function of the store's files alone
                    record = {"format": ARCHIVE_FORMAT, "version": ARCHIVE_FORMAT_VERSION, "files": manifest}
                    info = zipfile.ZipInfo(MANIFEST, date_time=MEMBER_TIME)
                    info.compress_type = zipfile.ZIP_DEFLATED
                    info.external_attr = 0o644 << 16
                    zf.writestr(info, json.dumps(record, indent=1, sort_keys=True))

            _store.write_binary_atomic(out, write)
    except _store.StoreLockedError as err:  # its advice names the sweep's --store option: ours follows instead
        raise ArchiveConflict(f"{str(err).split(';')[0]}; archive the store once that sweep has ended") from None
    except _store.StorePathError as err:
        raise ArchiveInputError(str(err)) from None
    except _store.StoreError as err:  # a store file went unreadable after the first check
        raise ArchiveError(f"{err}; {out} is unchanged") from None
    except OSError as err:
        where = err.filename or out
        raise ArchiveError(f"{where}: {err.strerror or err} while archiving {store} to {out}; "
                           f"{out} is unchanged") from None
    return ArchiveSummary(len(names), total, out.stat().st_size, store, out)


# --------------------------------------------------------------------------- extract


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


def _read_manifest(zf: zipfile.ZipFile, archive: Path) -> dict[str, list]:
    names = zf.namelist()
    if MANIFEST not in names:
        raise ArchiveInputError(f"archive {archive}: a zip file without {MANIFEST}: "
                                "not made by python -m sweeps.archive")
    try:
        record = json.loads(zf.read(MANIFEST))
    except _ZIP_ERRORS as err:  # ValueError: JSON that does not parse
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
    return files


def extract_archive(archive, store) -> ArchiveSummary:
    """Make the store `store` from an archive written by `archive_store`, checking every member.

    The members are written into a temporary folder beside `store`, each checked against
    the manifest's size and sha256 (and zip's crc32), and the folder is renamed to
    `store` only when all are intact; on any failure nothing is left at `store`.

    Parameters
    ----------
    archive : path of the zip file.
    store : path of the store to create; its folder must exist, and it must not exist or be an empty folder.

    Returns
    -------
    ArchiveSummary of the files extracted.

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
    except _ZIP_ERRORS:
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
            files = _read_manifest(zf, archive)
            temporary = Path(tempfile.mkdtemp(dir=store.parent, prefix=f".{store.name}.", suffix=".extract"))
            total = 0
            for name, (size, sha) in sorted(files.items()):
                target = temporary / name
                target.parent.mkdir(parents=True, exist_ok=True)
                try:
                    with zf.open(name) as src, open(target, "wb") as dst:
                        got_size, got_sha = _copy_hashing(src, dst)
                        dst.flush()
                        os.fsync(dst.fileno())
                except _ZIP_ERRORS as err:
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
    return ArchiveSummary(len(files), total, archive.stat().st_size, store, archive)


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


# --------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    """The command's argument parser (the docs generate the command reference from it)."""
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.archive",
        description="Write a whole sweep store (Zarr data, run records, checkpoints, reductions, refinement) as one "
        "self-checking zip file, or make a store from one with --extract; a sweep on the extracted store resumes "
        "as on the original. Read the archive with xarray.open_zarr(zarr.storage.ZipStore('OUT.zip', mode='r')). "
        "Exit codes: 0 done, 2 bad input, 3 store conflict, 5 storage error (damaged archive), 130 interrupted.",
    )
    parser.add_argument("source", metavar="SOURCE", help="the store to archive (STORE); with --extract, the archive")
    parser.add_argument("target", metavar="TARGET", help="the archive to write (OUT.zip); with --extract, the new store")
    parser.add_argument("--extract", action="store_true", help="make the store TARGET from the archive SOURCE")
    parser.add_argument("--force", action="store_true", help="replace an existing archive (never a store)")
    add_version_argument(parser)
    return parser


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    """The CLI; exit codes: 0 done, 2 bad input, 3 store conflict, 5 storage error, 130 interrupted."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.extract and args.force:
        print("bad input: --force: only for writing an archive; --extract never replaces a store", file=sys.stderr)
        return 2
    saved = signal.signal(signal.SIGTERM, _interrupt)  # a killed command cleans up like a Ctrl-C
    try:
        if args.extract:
            summary = extract_archive(args.source, args.target)
        else:
            summary = archive_store(args.source, args.target, args.force)
    except ArchiveError as err:
        print(f"{err.label}: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        where = f"no store was created at {args.target}" if args.extract else f"{args.target} is unchanged"
        print(f"interrupted: {where}", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, saved)
    if args.extract:
        print(f"extracted {summary.files} files ({summary.data_bytes / 1e6:.3g} MB) of {summary.archive} "
              f"to {summary.store}")
    else:
        if summary.archive_bytes > COMMIT_LIMIT_BYTES:
            print(f"note: {summary.archive} is {summary.archive_bytes / 1e6:.3g} MB, above the "
                  f"{COMMIT_LIMIT_BYTES / 1e6:g} MB meant for committing it", file=sys.stderr)
        print(f"archived {summary.files} files ({summary.archive_bytes / 1e6:.3g} MB) of {summary.store} "
              f"to {summary.archive}")
    return 0


__all__ = [
    "MANIFEST",
    "ArchiveConflict",
    "ArchiveDamaged",
    "ArchiveError",
    "ArchiveInputError",
    "ArchiveSummary",
    "archive_store",
    "archived",
    "build_parser",
    "extract_archive",
    "main",
    "store_files",
]


if __name__ == "__main__":
    sys.exit(main())
