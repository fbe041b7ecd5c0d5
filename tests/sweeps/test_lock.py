"""The store's one-writer lock (sweeps.lock) with real processes: refusal, kill -9, simultaneous take-overs."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sweeps import lock

CONTENDER = Path(__file__).with_name("lock_contender.py")


def test_a_second_holder_is_refused_with_the_holders_pid_and_the_lock_is_reusable(tmp_path):
    path = tmp_path / "s.zarr"
    with lock.StoreLock(path) as held:
        assert held.held and json.loads(lock.owner_path(path).read_text())["pid"] == os.getpid()
        with pytest.raises(lock.StoreLockedError, match=rf"being written by another sweep \(pid {os.getpid()} on "):
            lock.StoreLock(path).acquire()
    assert not lock.owner_path(path).exists()  # the lock file itself stays (waiters share its inode)
    with lock.StoreLock(path) as again:
        assert again.held


@pytest.mark.parametrize("content", [b"", b"{not json", json.dumps({"pid": 1, "host": "some-other-host"}).encode()])
def test_whatever_the_lock_file_holds_a_free_lock_is_taken(tmp_path, content):
    """Empty (a crash between create and write), garbage, or naming another host: no one holds it, so it is free."""
    path = tmp_path / "s.zarr"
    path.mkdir()
    lock.lock_path(path).write_bytes(content)
    lock.owner_path(path).write_bytes(content)
    with lock.StoreLock(path) as held:
        assert held.held


def _contenders(path, go, release, count):
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    procs = [subprocess.Popen([sys.executable, str(CONTENDER), str(path), str(go), str(release)],
                              stdout=subprocess.PIPE, text=True, env=env) for _ in range(count)]
    for proc in procs:
        assert proc.stdout.readline().strip() == "ready"
    return procs


@pytest.mark.slow
def test_one_of_120_simultaneous_take_overs_of_a_killed_holders_lock_wins(tmp_path):
    """kill -9 a holder, then 120 processes try the lock at the same moment: exactly one gets it."""
    path, go, release = tmp_path / "s.zarr", tmp_path / "go", tmp_path / "release"
    holder = subprocess.Popen([sys.executable, str(CONTENDER), str(path), str(tmp_path / "go0"), str(release)],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "ready"
    (tmp_path / "go0").touch()
    assert holder.stdout.readline().strip() == "won"
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    left = json.loads(lock.owner_path(path).read_text())  # left behind
    assert lock.lock_path(path).exists() and left["pid"] == holder.pid
    procs = _contenders(path, go, release, 120)
    go.touch()  # all 120 start trying now
    try:
        lines = {proc.pid: proc.stdout.readline().strip() for proc in procs}
    finally:
        release.touch()
        for proc in procs:
            proc.wait(timeout=60)
    winners = [pid for pid, line in lines.items() if line == "won"]
    assert len(winners) == 1, f"{len(winners)} processes hold the lock at once"
    refused = [line for line in lines.values() if line != "won"]
    assert len(refused) == 119
    assert all(line.startswith("refused: store ") and "being written by another sweep" in line for line in refused)
    assert not any(f"pid {holder.pid} " in line for line in refused)  # the dead holder is never named as the writer


@pytest.mark.slow
def test_one_of_100_simultaneous_takers_of_an_empty_lock_file_wins(tmp_path):
    path, go, release = tmp_path / "s.zarr", tmp_path / "go", tmp_path / "release"
    path.mkdir()
    lock.lock_path(path).write_bytes(b"")
    procs = _contenders(path, go, release, 100)
    go.touch()
    try:
        lines = [proc.stdout.readline().strip() for proc in procs]
    finally:
        release.touch()
        for proc in procs:
            proc.wait(timeout=60)
    assert lines.count("won") == 1
    time.sleep(0.1)
    with lock.StoreLock(path) as held:  # every contender has exited: free again
        assert held.held


@pytest.mark.parametrize("code", ["ENOSPC", "EROFS", "EACCES"])
def test_a_lock_file_the_filesystem_refuses_is_a_storage_error_not_bad_input(tmp_path, monkeypatch, code):
    """The store folder exists, creating sweep.lock in it is refused: StorageError (exit 5) naming the lock file."""
    import errno

    import filelock

    def refused(self, *args, **kwargs):
        raise OSError(getattr(errno, code), os.strerror(getattr(errno, code)), str(lock.lock_path(tmp_path / "s.zarr")))

    monkeypatch.setattr(filelock.FileLock, "acquire", refused)
    with pytest.raises(lock.StorageError, match=rf"^cannot write {tmp_path / 's.zarr' / 'sweep.lock'}: .*\({code}\)$"):
        lock.StoreLock(tmp_path / "s.zarr").acquire()


def test_a_store_folder_that_cannot_be_made_stays_bad_input(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(lock.StorePathError, match="cannot be created or locked"):
        lock.StoreLock(tmp_path / "afile" / "s.zarr").acquire()


SPEC = """\
[grid]
delta = [0.5]
x_s = [0.3]
seeds = 1
[run]
n = 100
phi_step = 0.01
"""


def test_a_full_disk_at_the_lock_file_is_exit_5_with_one_line(tmp_path):
    """A real ENOSPC: the store folder on a tmpfs (a mount namespace of the test's own) whose
    inodes are used up, so sweep.lock cannot be created: `sweeps.run` exits 5 with one line
    naming the lock file, and leaves the folder as it was."""
    from storage_faults import in_private_mounts, private_mounts_work

    if not private_mounts_work():
        pytest.skip("needs unshare and mount (a tmpfs in a private mount namespace)")
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    disk = tmp_path / "disk"
    disk.mkdir()
    store = disk / "s.zarr"
    script = "\n".join([
        f"mount -t tmpfs -o size=1m,nr_inodes=3 tmpfs {disk}",
        f"mkdir {store} && touch {disk / 'filler'}",  # the last free inode
        f"{sys.executable} -m sweeps.run {spec} --store {store} --workers 1 --no-progress --no-report "
        f"> {tmp_path / 'out'} 2> {tmp_path / 'err'}; echo $? > {tmp_path / 'rc'}",
        f"ls -A {store} > {tmp_path / 'left'}",
    ])
    done = in_private_mounts(script, timeout=120)
    assert done.returncode == 0, done.stderr
    err = (tmp_path / "err").read_text()
    assert (tmp_path / "rc").read_text().strip() == "5", err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith(f"storage error: cannot write {store / 'sweep.lock'}: No space left on device (ENOSPC)")
    assert (tmp_path / "left").read_text() == ""
