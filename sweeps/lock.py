"""The one-writer lock of a store and the store's error types (docs/design.md "Store integrity").

Imports only the standard library and filelock (tests load it by path, a hundred processes
at once), so the error types every store module raises live here too.

The lock is a kernel lock (``flock``, through `filelock`) on ``STORE/sweep.lock``, held
for the coordinator's whole life. The kernel drops it when the process exits or dies,
even by kill -9, so a lock is never stale and there is no take-over step to race: the
next sweep simply gets it, whatever the file holds (empty, or naming a dead pid).
``STORE/sweep.lock.json`` names the holder (pid, host, start) for the refusal message
only; nothing decides on its content.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import os
import socket
import tempfile
from pathlib import Path

import filelock


class StoreError(RuntimeError):
    """The store cannot be used for this spec (message says why and what to do)."""


class StoreLockedError(StoreError):
    """Another sweep holds the store's lock."""


class StorePathError(StoreError):
    """The store path or one of the store's files cannot be used (bad input: exit code 2)."""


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


def lock_path(path) -> Path:
    return Path(path) / "sweep.lock"


def owner_path(path) -> Path:
    return Path(path) / "sweep.lock.json"


class StoreLock:
    """Exclusive lock of a store for one coordinator (acquire never waits: a held lock is refused)."""

    def __init__(self, path):
        self.store = Path(path)
        self.file = lock_path(path)
        self.held = False
        self._lock = None

    def acquire(self) -> StoreLock:
        lock = filelock.FileLock(str(self.file), timeout=0)
        try:
            self.store.mkdir(parents=True, exist_ok=True)
        except OSError as err:  # a path that cannot be a store (under /sys, say): bad input
            raise StorePathError(f"store {self.store}: cannot be created or locked ({err.strerror or err}); "
                                 "name another --store") from None
        try:
            lock.acquire()
        except filelock.Timeout:
            other = self.owner()
            if other and not owner_alive(other):  # the record of a dead holder, not yet rewritten by the live one
                other = None
            who = (f"pid {other.get('pid')} on {other.get('host')} since {other.get('started')}" if other
                   else "a sweep that started just now")
            raise StoreLockedError(
                f"store {self.store} is being written by another sweep ({who}); "
                "wait for it to end, or name another store with --store"
            ) from None
        except OSError as err:
            if is_storage_error(err):  # the lock file refused (disk full, read-only, permission): exit 5, not bad input
                raise StorageError(err, self.file) from None
            raise StorePathError(f"store {self.store}: cannot be created or locked ({err.strerror or err}); "
                                 "name another --store") from None
        self._lock = lock
        self.held = True
        started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        try:
            _write_json(owner_path(self.store), {"pid": os.getpid(), "host": socket.gethostname(), "started": started})
        except OSError as err:
            self.release()
            if is_storage_error(err):
                raise StorageError(err, owner_path(self.store)) from None
            raise
        return self

    def owner(self) -> dict | None:
        """The holder's {pid, host, started} as it wrote them, or None."""
        try:
            value = json.loads(owner_path(self.store).read_text())
        except (OSError, ValueError):
            return None
        return value if isinstance(value, dict) else None

    def release(self) -> None:
        if self.held:
            owner_path(self.store).unlink(missing_ok=True)
            self._lock.release()  # the file stays: waiters must share its inode
            self._lock = None
            self.held = False

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def owner_alive(owner: dict) -> bool:
    """False only for a record naming a process of this host that no longer exists."""
    if owner.get("host") != socket.gethostname():
        return True
    try:
        os.kill(int(owner.get("pid")), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, TypeError, ValueError, OverflowError):
        return True
    return True


def _write_json(file: Path, obj) -> None:
    fd, tmp = tempfile.mkstemp(dir=file.parent, prefix=f".{file.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as handle:
        json.dump(obj, handle)
    os.replace(tmp, file)
