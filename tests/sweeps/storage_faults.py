"""Writes that the filesystem refuses, at a chosen place, for the exit-code-5 tests.

As runners (workers import them by name, e.g. "storage_faults:checkpoint_refused";
tests/conftest.py puts this folder on their PYTHONPATH): the real protocol, and for seed
FAULTY_SEED one write of the run refuses with OSError(ENOSPC) as a full disk refuses it
(no file named):

    checkpoint_refused       its second checkpoint (the first is written: the run can resume)
    configurations_refused   its kept configurations, after its series chunks were written

As a wrapper of a command (`python -m storage_faults MODULE:FUNCTION ERRNO COMMAND ARG ...`):
MODULE.FUNCTION refuses with OSError(ERRNO) at its first call, then COMMAND's main(ARGS)
runs in this process (COMMAND: sweeps.run, sweeps.report or sweeps.export).
"""

import errno
import importlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from granjam.protocol import SERIES_VARS  # noqa: F401 - the store schema of these runners
from granjam.protocol import run_protocol as _run_protocol

FAULTY_SEED = 1
ROOT = Path(__file__).resolve().parents[2]


def subprocess_env() -> dict:
    """The environment of a command under test: the repository and these test helpers importable."""
    path = os.pathsep.join([str(ROOT), str(ROOT / "tests" / "sweeps"), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path}


def private_mounts_work() -> bool:
    """Whether a process may mount a tmpfs in a mount namespace of its own here (unshare; root
    with CAP_SYS_ADMIN): the real full disk and read-only store of the tests, which root's
    chmod cannot make."""
    with tempfile.TemporaryDirectory() as folder:
        try:
            probe = subprocess.run(["unshare", "--mount", "--propagation", "private", "sh", "-c",
                                    f"mount -t tmpfs -o size=64k tmpfs {folder}"], capture_output=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            return False
    return probe.returncode == 0


def in_private_mounts(script: str, timeout: float) -> subprocess.CompletedProcess:
    """Run a shell script in a mount namespace of its own (its mounts vanish with it)."""
    return subprocess.run(["unshare", "--mount", "--propagation", "private", "sh", "-c", script], env=subprocess_env(),
                          capture_output=True, text=True, timeout=timeout)


def refused(code: int) -> OSError:
    """The OSError of a write refused with errno `code` (no file named, as a write on a full disk)."""
    return OSError(code, os.strerror(code))


def _refuse_once(module, name: str, code: int, after: int = 0):
    """module.name refuses with OSError(code) at call number after + 1, then is itself again;
    returns the real function."""
    real = getattr(module, name)
    calls = {"n": 0}

    def refusing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == after + 1:
            setattr(module, name, real)
            raise refused(code)
        return real(*args, **kwargs)

    setattr(module, name, refusing)
    return real


def checkpoint_refused(params, **kwargs):
    from sweeps import store

    if params.seed != FAULTY_SEED:
        return _run_protocol(params, **kwargs)
    real = _refuse_once(store, "save_checkpoint", errno.ENOSPC, after=1)
    try:
        return _run_protocol(params, **kwargs)
    finally:
        store.save_checkpoint = real  # a run that checkpointed less than twice leaves the worker as it was


def configurations_refused(params, **kwargs):
    from sweeps import store

    result = _run_protocol(params, **kwargs)
    if params.seed == FAULTY_SEED:
        _refuse_once(store, "write_configurations", errno.ENOSPC)  # sweeps.tasks calls it next
    return result


def main(argv: list[str]) -> int:
    target, code, command, *args = argv
    module_name, _, function = target.partition(":")
    _refuse_once(importlib.import_module(module_name), function, getattr(errno, code))
    return importlib.import_module(command).main(args)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
