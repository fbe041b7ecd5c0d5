"""Writing an archive: `archive_store` puts a whole sweep store into one zip file (members
sorted, a fixed time stamp, Zarr chunks stored as they are, everything else deflated, the
manifest last), under the store's lock, and only when every done run's files are intact;
with `unfinished`, a copy of the store without its done runs instead.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path

from sweeps import store as _store
from sweeps.archive.errors import ArchiveConflict, ArchiveDamaged, ArchiveError, ArchiveInputError, ArchiveSummary
from sweeps.archive.members import (
    ARCHIVE_FORMAT,
    ARCHIVE_FORMAT_VERSION,
    LEFT_OUT,
    MANIFEST,
    MEMBER_TIME,
    copy_hashing,
    is_chunk,
    store_files,
)
from sweeps.lock import lock_path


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


def _done_run_files(study: _store.StudyStore) -> tuple[set[str], tuple[str, ...]]:
    """(store-relative files, run ids) of the store's done runs: their runs/<run_id>/ folders
    and the series chunks of their cells (integrity.run_files)."""
    done = tuple(sorted(rid for rid, record in study.records().items() if record.get("status") == "done"))
    files = set()
    for rid in done:
        folder = study.run_dir(rid)
        files |= {f.relative_to(study.path).as_posix() for f in folder.rglob("*") if f.is_file()}
        cell = study.cell_of(*study.run_index[rid])
        if min(cell) >= 0:
            files |= set(_store.run_files(study.path, rid, cell, study.info["series_variables"]))
    return files, done


def _unfinished_copy(store: Path, folder: Path) -> tuple[list[str], tuple[str, ...]]:
    """Copy `store` into the empty folder `folder` without its done runs and its reductions
    (made from them), the per-run coordinates rewritten to match: the store as it would be
    had the done runs never run. Returns the copy's files and the done run ids left out."""
    left, done = _done_run_files(_store.StudyStore(store))
    for name in store_files(store):
        if name not in left and not name.startswith("reductions/"):
            target = folder / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(store / name, target)
    _store.rewrite_run_coordinates(folder)
    _store.consolidate(folder)
    return store_files(folder), done


def _write_zip(handle, folder: Path, names: list[str], left_out: tuple[str, ...]) -> int:
    """Write the files `names` of `folder` as a zip to the open file `handle`, the manifest
    last; returns their total size."""
    manifest, total = {}, 0
    os.fchmod(handle.fileno(), 0o644)  # a file to share and commit, not the temporary file's 0600
    with zipfile.ZipFile(handle, "w", allowZip64=True) as zf:
        for name in names:
            source = folder / name
            info = zipfile.ZipInfo(name, date_time=MEMBER_TIME)
            info.compress_type = zipfile.ZIP_STORED if is_chunk(name) else zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            info.file_size = source.stat().st_size  # zip64 headers where a member needs them
            with open(source, "rb") as src, zf.open(info, "w") as dst:
                size, sha = copy_hashing(src, dst)
            manifest[name] = [size, sha]
            total += size
        # no store name or time: the archive is a function of the store's files alone
        record = {"format": ARCHIVE_FORMAT, "version": ARCHIVE_FORMAT_VERSION, "files": manifest}
        if left_out:
            record[LEFT_OUT] = list(left_out)
        info = zipfile.ZipInfo(MANIFEST, date_time=MEMBER_TIME)
        info.compress_type = zipfile.ZIP_DEFLATED
        info.external_attr = 0o644 << 16
        zf.writestr(info, json.dumps(record, indent=1, sort_keys=True))
    return total


def archive_store(store, out, force: bool = False, unfinished: bool = False) -> ArchiveSummary:
    """Write the sweep store `store` as one zip file `out` (atomically: a temporary file
    beside `out`, then a rename).

    Parameters
    ----------
    store : str or os.PathLike
        A granjam sweep store.
    out : str or os.PathLike
        The archive to write; its folder must exist.
    force : bool
        Replace an existing `out`.
    unfinished : bool
        Carry only what is not done: leave out the done runs (their series chunks and
        runs/<run_id>/ folders) and the store's reductions, and rewrite the per-run
        coordinates to match, so that the archive holds the store as it would be had those
        runs never run (a study whose done runs travel in its ledger carries its unfinished
        runs forward in a small file). The manifest names the runs left out.

    Returns
    -------
    ArchiveSummary
        The files archived (and the done runs left out).

    Raises
    ------
    ArchiveInputError
        `store` is not a sweep store, `out` is a folder, lies in the store or its folder is missing.
    ArchiveConflict
        A sweep holds the store's lock, or `out` exists and not `force`.
    ArchiveDamaged
        A done run's files differ from its status record (a whole archive only).
    ArchiveError
        A read or write failed (the message names the path); `out` is unchanged.
    """
    store, out = Path(store), Path(out)
    _check_store(store)
    _check_output(out, store, force)
    copy = None
    try:
        with _store_lock(store):
            folder, left_out = store, ()
            if unfinished:
                copy = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".unfinished"))
                names, left_out = _unfinished_copy(store, copy)
                folder = copy
            else:
                _check_done_runs(store)
                names = store_files(store)
            if MANIFEST in names:
                raise ArchiveInputError(f"store {store}: holds a file {MANIFEST}, the name of the archive's manifest; "
                                        "move it out of the store")
            sizes = []
            _store.write_binary_atomic(out, lambda handle: sizes.append(_write_zip(handle, folder, names, left_out)))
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
    finally:
        if copy is not None:
            shutil.rmtree(copy, ignore_errors=True)
    return ArchiveSummary(len(names), sizes[0], out.stat().st_size, store, out, left_out)


__all__ = ["archive_store"]
