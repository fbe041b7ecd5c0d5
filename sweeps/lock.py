"""The one-writer lock of a store (docs/design.md "Store integrity"); imports only the standard library and filelock.

The lock is a kernel lock (``flock``, through `filelock`) on ``STORE/sweep.lock``, held
for the coordinator's whole life. The kernel drops it when the process exits or dies,
even by kill -9, so a lock is never stale and there is no take-over step to race: the
next sweep simply gets it, whatever the file holds (empty, or naming a dead pid).
``STORE/sweep.lock.json`` names the holder (pid, host, start) for the refusal message
only; nothing decides on its content.
"""

from __future__ import annotations

import datetime as _dt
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

    def acquire(self) -> "StoreLock":
        lock = filelock.FileLock(str(self.file), timeout=0)
        try:
            self.store.mkdir(parents=True, exist_ok=True)
            lock.acquire()
        except filelock.Timeout:
            other = self.owner()
            if other and not owner_alive(other):  # the record of a dead holder, not yet rewritten by the live one
                other = None
            who = f"pid {other.get('pid')} on {other.get('host')} since {other.get('started')}" if other else "a sweep that started just now"
            raise StoreLockedError(
                f"store {self.store} is being written by another sweep ({who}); "
                "wait for it to end, or name another store with --store"
            ) from None
        except OSError as err:
            raise StorePathError(f"store {self.store}: cannot be created or locked ({err.strerror or err}); name another --store") from None
        self._lock = lock
        self.held = True
        started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        _write_json(owner_path(self.store), {"pid": os.getpid(), "host": socket.gethostname(), "started": started})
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
