"""Integrity of a store's run data (docs/design.md "Store integrity"): what a run wrote, checked.

A done run's status.json lists {path: [size, crc32]} of every file it wrote; a run is done
only while those files are intact. The chunks open_results reads are checked again as they
are read (_CheckedStore), so a changed byte is never taken for data.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import zarr

from sweeps.lock import StoreError
from sweeps.store.files import now_iso, write_json_atomic
from sweeps.store.layout import cell_chunk_dir, run_dir, status_path


class StoreReadError(StoreError):
    """A stored file cannot be read back; the message names the run id, the variable and the file."""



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
    """The variable a store file belongs to: "n_L" for n_L/c/..., "configurations/pos" for
    runs/<id>/configurations/pos/..."""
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
    damaged = {**record, "status": "damaged", "reason": f"{len(problems)} damaged file(s): {problems[0]}",
               "damage": problems, "damaged_found": now_iso()}
    write_json_atomic(status_path(path, record["run_id"]), damaged)
    return damaged


def _check_group(path, record: dict, group: str) -> None:
    """StoreReadError if a recorded file of the run's group (configurations, fine) is missing, resized or altered."""
    prefix = f"runs/{record.get('run_id')}/{group}/"
    files = {k: v for k, v in (record.get("files") or {}).items() if k.startswith(prefix)}
    problems = check_run_files(path, {**record, "files": files}, verify=True)
    if problems:
        raise StoreReadError(problems[0] + "; rerun the sweep to recompute the run")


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
                raise StoreReadError(f"{where}: {len(data)} bytes, crc32 {zlib.crc32(data):08x}; "
                                     f"recorded {size} bytes, crc32 {crc:08x} (rerun the sweep to recompute the run)")
        return buf

