"""`python -m sweeps.archive`: a store as one self-checking zip, read by plain xarray, extracted into a store
that a sweep resumes from bit for bit; damaged archives and bad inputs refused with one line."""

import errno
import json
import os
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

import sweeps
from sweeps import archive, refine, store
from sweeps import reductions as R
from sweeps.archive import extract as archive_extract
from sweeps.archive import members as archive_members
from sweeps.archive import write as archive_write
from sweeps.run import run_sweep
from sweeps.spec import parse_spec

ROOT = Path(__file__).resolve().parents[2]

SPEC = """\
[sweep]
name = "archive"
checkpoint_interval_s = 0.2

[grid]
delta = [0.5]
x_s = [0.3]
seeds = {seeds}

[run]
n = {n}
rate_compress = 1e-2
rate_load = {rate_load}
phi_step = 0.01
relax_max_time = 20.0
"""

#: per-run coordinates that time the machine, not the physics
TIMINGS = ("wall_s", "compile_s", "cpu_s")
#: attributes that name the store's folder or when it was written
WHERE_AND_WHEN = ("store", "history")


def spec_of(seeds="2", n=100, rate_load="1e-2"):
    return parse_spec(SPEC.format(seeds=seeds, n=n, rate_load=rate_load), "archive.toml")


def cli(*args):
    """Run `python -m sweeps.archive ARGS` as its own process: (exit code, stdout, stderr)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "sweeps.archive", *map(str, args)], env=env, capture_output=True,
                          check=False, text=True, timeout=300)
    return done.returncode, done.stdout, done.stderr


def one_line(text):
    """The command's message: exactly one line, no traceback."""
    lines = [line for line in text.splitlines() if line.strip()]
    assert "Traceback" not in text and len(lines) == 1, text
    return lines[0]


def comparable(ds):
    """open_results loaded, without what names the store's folder, the time it was written or times the machine."""
    ds = ds.drop_vars(TIMINGS, errors="ignore").load()
    for name in WHERE_AND_WHEN:
        ds.attrs.pop(name, None)
    return ds


def same_configurations(path_a, path_b, points):
    for p in points:
        a = sweeps.load_configurations(path_a, p.delta, p.x_s, p.seed)
        b = sweeps.load_configurations(path_b, p.delta, p.x_s, p.seed)
        assert [(c.label, c.branch, c.phi, c.box) for c in a] == [(c.label, c.branch, c.phi, c.box) for c in b]
        assert a, "the run kept no configuration: the comparison would show nothing"
        for x, y in zip(a, b):
            for name in ("pos", "radius", "species", "q6"):
                np.testing.assert_array_equal(getattr(x, name), getattr(y, name))


def listing(folder):
    return sorted(p.name for p in Path(folder).iterdir())


@pytest.fixture(scope="module")
def done_store(tmp_path_factory, dask_client):
    """(path, spec) of a store whose 2 runs are done, with its reductions and a refinement record."""
    path = tmp_path_factory.mktemp("archive") / "study.zarr"
    spec = spec_of()
    assert run_sweep(spec, store=path, client=dask_client, progress=False).ok
    ds = sweeps.open_results(path)
    R.write_reductions(path, {"jamming": R.jamming_lines(ds)})
    store.write_json_atomic(refine.refinement_path(path), {"levels": 0, "max_runs": 0, "added": [], "complete": True,
                                                           "note": ""})
    return path, spec


@pytest.fixture(scope="module")
def done_archive(done_store, tmp_path_factory):
    path, _ = done_store
    out = tmp_path_factory.mktemp("archives") / "study.zip"
    code, _, stderr = cli(path, out)
    assert code == 0, stderr
    return out


# --------------------------------------------------------------------------- (a) round trip


def test_archive_and_extract_give_the_same_store_and_a_rerun_computes_nothing(done_store, done_archive, tmp_path,
                                                                               dask_client):
    path, spec = done_store
    files = archive.store_files(path)
    assert {"refinement.json", "reductions/jamming.json"} <= set(files)
    assert not any(f.startswith("checkpoints/") for f in files)  # done runs keep none
    with zipfile.ZipFile(done_archive) as zf:
        members = {info.filename: info for info in zf.infolist()}
    assert set(members) == set(files) | {archive.MANIFEST}
    assert (path / "sweep.lock").exists() and "sweep.lock" not in members  # the lock stays with the machine
    assert members["zarr.json"].compress_type == zipfile.ZIP_DEFLATED
    chunk = next(name for name in members if name.startswith("n_L/c/"))
    assert members[chunk].compress_type == zipfile.ZIP_STORED
    assert done_archive.stat().st_size <= archive.COMMIT_LIMIT_BYTES

    target = tmp_path / "copy.zarr"
    code, stdout, stderr = cli("--extract", done_archive, target)
    assert code == 0, stderr
    data_mb = sum((path / f).stat().st_size for f in files) / 1e6
    assert one_line(stdout) == f"extracted {len(files)} files ({data_mb:.3g} MB) of {done_archive} to {target}"
    assert listing(tmp_path) == ["copy.zarr"]  # no temporary folder left beside it
    assert archive.store_files(target) == files
    for name in files:
        assert (target / name).read_bytes() == (path / name).read_bytes(), name
    xr.testing.assert_identical(comparable(sweeps.open_results(target, verify=True)),
                                comparable(sweeps.open_results(path)))
    xr.testing.assert_identical(R.open_reductions(target).load(), R.open_reductions(path).load())
    same_configurations(path, target, spec.points())

    again = tmp_path / "again.zip"  # the same store gives the same archive, byte for byte
    assert cli(target, again)[0] == 0
    assert again.read_bytes() == done_archive.read_bytes()

    rerun = run_sweep(spec, store=target, client=dask_client, progress=False)
    assert rerun.ok and rerun.computed == [] and sorted(rerun.skipped) == sorted(p.run_id for p in spec.points())


def test_the_done_line_names_the_count_size_store_and_archive(done_store, tmp_path):
    path, _ = done_store
    out = tmp_path / "named.zip"
    code, stdout, stderr = cli(path, out)
    assert code == 0 and not stderr.strip(), stderr
    count = len(archive.store_files(path))
    assert one_line(stdout) == f"archived {count} files ({out.stat().st_size / 1e6:.3g} MB) of {path} to {out}"


# --------------------------------------------------------------------------- (b) interrupted, moved, resumed


def _wait_for(condition, timeout=240.0, step=0.02):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = condition()
        if value:
            return value
        time.sleep(step)
    raise TimeoutError("condition not met")


@pytest.mark.slow
def test_an_interrupted_sweep_moved_by_archive_resumes_to_the_uninterrupted_result(tmp_path, dask_client):
    spec = spec_of(seeds=1, n=100, rate_load="1e-4")  # long enough (~5 s) for the stop to land mid-run
    (point,) = spec.points()
    path = tmp_path / "interrupted.zarr"
    assert _interrupt_sweep(spec, path, point, dask_client).done == 0

    out = tmp_path / "interrupted.zip"
    assert cli(path, out)[0] == 0
    moved = tmp_path / "elsewhere" / "study.zarr"
    moved.parent.mkdir()
    assert cli("--extract", out, moved)[0] == 0
    assert (store.checkpoint_path(moved, point.run_id).read_bytes()
            == store.checkpoint_path(path, point.run_id).read_bytes())

    resumed = run_sweep(spec, store=moved, client=dask_client, progress=False)
    assert resumed.ok and resumed.computed == [point.run_id]
    assert store.read_status(moved, point.run_id)["resumed"] is True  # continued from the archived checkpoint
    assert not store.checkpoint_path(moved, point.run_id).exists()

    reference = tmp_path / "uninterrupted.zarr"
    assert run_sweep(spec, store=reference, client=dask_client, progress=False).ok
    assert store.read_status(reference, point.run_id)["resumed"] is False
    xr.testing.assert_identical(comparable(sweeps.open_results(moved)), comparable(sweeps.open_results(reference)))
    same_configurations(moved, reference, spec.points())


def _interrupt_sweep(spec, path, point, client):
    """Run `spec` on `path` and stop it once `point` has a checkpoint: the sweep's own stop request (as its
    Ctrl-C handler makes it), so the run checkpoints and stops."""
    result = {}
    thread = threading.Thread(target=lambda: result.update(report=run_sweep(spec, store=path, client=client,
                                                                            progress=False)))
    thread.start()
    try:
        running = _wait_for(lambda: store.checkpoint_path(path, point.run_id).exists()
                            and store.read_status(path, point.run_id) is None
                            and _read_running(path, point.run_id))
        store.stop_path(path, running["invocation"]).touch()
    finally:
        thread.join(timeout=300)
    assert store.read_status(path, point.run_id) is None and store.checkpoint_path(path, point.run_id).exists()
    return result["report"]


@pytest.mark.slow
def test_an_unfinished_archive_carries_the_checkpointed_run_without_the_done_one(tmp_path, dask_client):
    both = spec_of(seeds="2", rate_load="1e-4")
    done_point, open_point = both.points()
    path = tmp_path / "study.zarr"
    assert run_sweep(spec_of(seeds="[0]", rate_load="1e-4"), store=path, client=dask_client, progress=False).ok
    R.write_reductions(path, {"jamming": R.jamming_lines(sweeps.open_results(path))})
    _interrupt_sweep(both, path, open_point, dask_client)
    assert store.read_status(path, done_point.run_id)["status"] == "done"

    out, whole = tmp_path / "unfinished.zip", tmp_path / "whole.zip"
    code, stdout, stderr = cli(path, out, "--unfinished")
    assert code == 0, stderr
    assert one_line(stdout).endswith(f"to {out}, 1 done run(s) left out")
    assert cli(path, whole)[0] == 0
    with zipfile.ZipFile(out) as zf:
        members = set(zf.namelist())
        manifest = json.loads(zf.read(archive.MANIFEST))
    assert manifest[archive_members.LEFT_OUT] == [done_point.run_id]
    assert f"checkpoints/{open_point.run_id}.npz" in members
    assert not any(done_point.run_id in name or name.startswith("reductions/") for name in members)
    done_cell = "/".join(map(str, store.StudyStore(path).cell_of(done_point.delta, done_point.x_s, done_point.seed)))
    assert not any(f"/c/{done_cell}/" in name for name in members)  # none of its series chunks
    assert any(f"n_L/c/{done_cell}/" in name for name in archive.store_files(path))  # which the store has
    assert out.stat().st_size < whole.stat().st_size
    again = tmp_path / "again.zip"
    assert cli(path, again, "--unfinished")[0] == 0 and again.read_bytes() == out.read_bytes()

    plain = xr.open_zarr(zarr.storage.ZipStore(out, mode="r")).load()  # the store as if the done run never ran
    at_done = plain.sel(seed=done_point.seed).squeeze()
    assert str(at_done.status.values) == "missing" and np.isnan(at_done.n_L.values).all()
    assert not np.isnan(xr.open_zarr(str(path), consolidated=True).sel(seed=done_point.seed).n_L.values).all()

    moved = tmp_path / "elsewhere.zarr"
    code, stdout, stderr = cli("--extract", out, moved)
    assert code == 0, stderr
    assert one_line(stdout).endswith("1 done run(s) left out (written with --unfinished): a sweep on the store "
                                     "computes them again")
    assert store.read_status(moved, done_point.run_id) is None
    assert (store.checkpoint_path(moved, open_point.run_id).read_bytes()
            == store.checkpoint_path(path, open_point.run_id).read_bytes())
    only_open = spec_of(seeds="[1]", rate_load="1e-4")
    resumed = run_sweep(only_open, store=moved, client=dask_client, progress=False)
    assert resumed.ok and resumed.computed == [open_point.run_id]
    assert store.read_status(moved, open_point.run_id)["resumed"] is True

    reference = tmp_path / "uninterrupted.zarr"
    assert run_sweep(only_open, store=reference, client=dask_client, progress=False).ok
    xr.testing.assert_equal(comparable(sweeps.open_results(moved)).sel(seed=[open_point.seed]),
                            comparable(sweeps.open_results(reference)))
    same_configurations(moved, reference, only_open.points())


def _read_running(path, run_id):
    import json

    try:
        return json.loads(store.running_path(path, run_id).read_text())
    except (OSError, ValueError):
        return None


# --------------------------------------------------------------------------- (c) plain xarray


def test_plain_xarray_reads_the_archive(done_store, done_archive):
    path, _ = done_store
    direct = xr.open_zarr(str(path), consolidated=True).load()
    through_zarr = xr.open_zarr(zarr.storage.ZipStore(done_archive, mode="r")).load()
    through_fsspec = xr.open_zarr(f"zip://::{done_archive}").load()
    xr.testing.assert_identical(through_zarr, direct)
    xr.testing.assert_identical(through_fsspec, direct)
    done = sweeps.open_results(path).load()
    np.testing.assert_array_equal(through_zarr.n_L.values, done.n_L.values)
    assert not np.isnan(through_zarr.n_L.values).all()


def test_an_extracted_store_keeps_the_chunk_checksums_and_plain_xarray_refuses_a_flipped_byte(done_store,
                                                                                            done_archive, tmp_path):
    """The archive moves the store's files byte for byte, so every array keeps its codecs (crc32c last)."""
    path, spec = done_store
    target = tmp_path / "extracted.zarr"
    archive.extract_archive(done_archive, target)
    codecs = {}
    for meta in sorted(target.rglob("zarr.json")):
        doc = json.loads(meta.read_text())
        if doc.get("node_type") == "array":
            codecs[meta.parent.relative_to(target).as_posix()] = [c["name"] for c in doc["codecs"]]
    assert any("/configurations/" in f"/{name}" for name in codecs), codecs
    assert {c[-1] for c in codecs.values()} == {"crc32c"}, codecs
    victim = spec.points()[0]
    record = store.read_status(target, victim.run_id)
    chunk = target / next(name for name in record["files"] if name.startswith("n_L/"))
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x5A  # one byte, same size
    chunk.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum do not match"):
        xr.open_zarr(str(target)).n_L.load()  # no granjam code in the read path
    other = xr.open_zarr(str(target)).n_S.sel(delta=victim.delta, x_s=victim.x_s, seed=victim.seed).values
    np.testing.assert_array_equal(other, xr.open_zarr(str(path)).n_S.sel(delta=victim.delta, x_s=victim.x_s,
                                                                         seed=victim.seed).values)


# --------------------------------------------------------------------------- (d) damage


def _data_offset(archive_path, name):
    """Offset of the first byte of member `name`'s data in the zip file."""
    with zipfile.ZipFile(archive_path) as zf:
        info = zf.getinfo(name)
    with open(archive_path, "rb") as handle:
        handle.seek(info.header_offset + 26)
        name_len, extra_len = np.frombuffer(handle.read(4), dtype="<u2")
    return info.header_offset + 30 + int(name_len) + int(extra_len), info.compress_size


def _members(archive_path):
    with zipfile.ZipFile(archive_path) as zf:
        return zf.namelist()


@pytest.mark.parametrize("damage", ["chunk", "status", "manifest", "truncated", "removed"])
def test_a_damaged_archive_is_refused_with_exit_5_and_nothing_is_created(done_archive, tmp_path, damage):
    bad = tmp_path / "bad.zip"
    names = _members(done_archive)
    member = {"chunk": next(n for n in names if n.startswith("n_L/c/")),
              "status": next(n for n in names if n.endswith("/status.json")),
              "manifest": archive.MANIFEST}.get(damage)
    data = bytearray(done_archive.read_bytes())
    if member is not None:  # one byte flipped in the middle of the member's data
        offset, size = _data_offset(done_archive, member)
        data[offset + size // 2] ^= 0x10
        bad.write_bytes(bytes(data))
    elif damage == "truncated":  # the file cut in the middle of a member's data
        member = next(n for n in names if n.startswith("runs/") and n.endswith("/status.json"))
        offset, size = _data_offset(done_archive, member)
        bad.write_bytes(bytes(data[: offset + size // 2]))
    else:  # a member deleted from the zip, the manifest kept
        member = next(n for n in names if n.startswith("runs/") and "configurations" in n)
        with zipfile.ZipFile(done_archive) as src, zipfile.ZipFile(bad, "w") as dst:
            for info in src.infolist():
                if info.filename != member:
                    dst.writestr(info, src.read(info.filename))
    target = tmp_path / "new" / "study.zarr"
    target.parent.mkdir()
    code, _, stderr = cli("--extract", bad, target)
    assert code == 5, stderr
    line = one_line(stderr)
    assert line.startswith(f"damaged: archive {bad}: ") and f"member {member}" in line, line
    assert listing(target.parent) == []  # no store, no temporary folder


def test_a_store_whose_done_run_is_altered_is_not_archived(done_store, tmp_path):
    path, _ = done_store
    copy = tmp_path / "copy.zarr"
    import shutil

    shutil.copytree(path, copy)
    record = next(r for r in store.run_records(copy).values() if r["status"] == "done")
    name = next(n for n in record["files"] if n.startswith("n_L/"))
    chunk = bytearray((copy / name).read_bytes())
    chunk[len(chunk) // 2] ^= 0x01
    (copy / name).write_bytes(bytes(chunk))
    out = tmp_path / "copy.zip"
    code, _, stderr = cli(copy, out)
    assert code == 5
    line = one_line(stderr)
    where = f"run {record['run_id']}: variable n_L: file {copy / name}"
    assert line.startswith(f"damaged: {where}: checksum mismatch"), line
    assert not out.exists()


# --------------------------------------------------------------------------- storage errors, interrupts


FAILURES = pytest.mark.parametrize("error, code, start", [
    (OSError(errno.ENOSPC, "No space left on device"), 5, "storage error: "),
    (KeyboardInterrupt(), 130, "interrupted: "),
])


def _fail_after(monkeypatch, error, calls=2):
    """The archive's copy loop (writing or extracting) raises `error` on its `calls`-th file."""
    real, seen = archive_members.copy_hashing, {"n": 0}

    def copy(source, target):
        seen["n"] += 1
        if seen["n"] == calls:
            raise error
        return real(source, target)

    monkeypatch.setattr(archive_write, "copy_hashing", copy)
    monkeypatch.setattr(archive_extract, "copy_hashing", copy)


@FAILURES
def test_a_failed_or_interrupted_archive_leaves_nothing(done_store, tmp_path, monkeypatch, capsys, error, code, start):
    path, _ = done_store
    out = tmp_path / "out.zip"
    _fail_after(monkeypatch, error)
    assert archive.main([str(path), str(out)]) == code
    line = one_line(capsys.readouterr().err)
    assert line.startswith(start) and str(out) in line
    assert listing(tmp_path) == []


@FAILURES
def test_a_failed_or_interrupted_extraction_leaves_nothing(done_archive, tmp_path, monkeypatch, capsys, error, code,
                                                           start):
    target = tmp_path / "study.zarr"
    _fail_after(monkeypatch, error, calls=3)
    assert archive.main(["--extract", str(done_archive), str(target)]) == code
    line = one_line(capsys.readouterr().err)
    assert line.startswith(start) and str(target) in line
    assert listing(tmp_path) == []


# --------------------------------------------------------------------------- (e) bad input, conflicts


def test_bad_stores_and_outputs_are_refused_with_exit_2(done_store, tmp_path, capsys):
    path, _ = done_store
    (tmp_path / "afile").write_text("x")
    (tmp_path / "plain").mkdir()
    zarr.open_group(str(tmp_path / "other.zarr"), mode="w", zarr_format=3)  # a Zarr group, no sweep store
    cases = [
        ([tmp_path / "missing.zarr", tmp_path / "a.zip"], "does not exist"),
        ([tmp_path / "afile", tmp_path / "a.zip"], "is a file, not a store directory"),
        ([tmp_path / "plain", tmp_path / "a.zip"], "not a granjam sweep store"),
        ([tmp_path / "other.zarr", tmp_path / "a.zip"], "not a granjam sweep store"),
        ([path, tmp_path / "no" / "such" / "a.zip"], "does not exist; create it"),
        ([path, tmp_path / "plain"], "is a directory"),
        ([path, path / "inside.zip"], "lies inside the store"),
    ]
    for args, words in cases:
        assert archive.main([str(a) for a in args]) == 2, args
        line = one_line(capsys.readouterr().err)
        assert line.startswith("bad input: ") and words in line, line
    assert listing(tmp_path) == ["afile", "other.zarr", "plain"] and not (path / "inside.zip").exists()


def test_an_existing_archive_is_replaced_only_with_force(done_store, done_archive, tmp_path, capsys):
    path, _ = done_store
    out = tmp_path / "old.zip"
    out.write_bytes(b"an older archive")
    assert archive.main([str(path), str(out)]) == 3
    assert one_line(capsys.readouterr().err).startswith(f"refused: output {out}: exists; give --force")
    assert out.read_bytes() == b"an older archive"
    assert archive.main([str(path), str(out), "--force"]) == 0
    assert out.read_bytes() == done_archive.read_bytes()


def test_a_store_held_by_a_sweep_is_not_archived_exit_3(done_store, tmp_path):
    path, _ = done_store
    out = tmp_path / "held.zip"
    with store.StoreLock(path):
        code, _, stderr = cli(path, out)
    assert code == 3
    line = one_line(stderr)
    assert line.startswith(f"refused: store {path} is being written by another sweep (pid {os.getpid()}"), line
    assert not out.exists()


def test_bad_archives_and_targets_are_refused(done_store, done_archive, tmp_path, capsys):
    path, _ = done_store
    (tmp_path / "notes.txt").write_text("not an archive")
    (tmp_path / "afile").write_text("x")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as zf:
        zf.writestr("zarr.json", "{}")
    full = tmp_path / "full.zarr"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    (tmp_path / "empty.zarr").mkdir()
    cases = [
        ([done_archive, tmp_path / "s1.zarr", "--force"], 2, "bad input: --force: only for writing"),
        ([done_archive, tmp_path / "s1.zarr", "--unfinished"], 2, "bad input: --unfinished: only for writing"),
        ([tmp_path / "missing.zip", tmp_path / "s2.zarr"], 2, "does not exist"),
        ([tmp_path / "notes.txt", tmp_path / "s3.zarr"], 2, "not a zip file"),
        ([path, tmp_path / "s4.zarr"], 2, "is not a file"),
        ([tmp_path / "other.zip", tmp_path / "s5.zarr"], 2, f"without {archive.MANIFEST}"),
        ([done_archive, tmp_path / "afile"], 2, "is a file"),
        ([done_archive, tmp_path / "no" / "s6.zarr"], 2, "does not exist; create it"),
        ([done_archive, full], 3, "exists and is not empty"),
    ]
    for args, code, words in cases:
        assert archive.main(["--extract", *map(str, args)]) == code, args
        line = one_line(capsys.readouterr().err)
        assert words in line and line.startswith({2: "bad input: ", 3: "refused: "}[code]), line
    assert listing(tmp_path) == ["afile", "empty.zarr", "full.zarr", "notes.txt", "other.zip"]
    assert listing(full) == ["keep.txt"]
    # an empty folder is a new store
    assert archive.main(["--extract", str(done_archive), str(tmp_path / "empty.zarr")]) == 0
    assert archive.store_files(tmp_path / "empty.zarr") == archive.store_files(path)


def test_not_archived_are_the_files_of_this_machine():
    assert not archive.archived("sweep.lock") and not archive.archived("sweep.lock.json")
    assert not archive.archived("stop-0123456789ab")
    assert not archive.archived("runs/abc/running.json")
    assert not archive.archived("runs/abc/.status.json.k2j3.tmp") and not archive.archived("checkpoints/.abc.npz.x.tmp")
    for name in ("zarr.json", "runs/abc/status.json", "checkpoints/abc.npz", "refinement.json", "n_L/c/0/0/0/0/0",
                 "reductions/jamming.json", "runs/abc/configurations/pos/c/0/0/0"):
        assert archive.archived(name), name


def test_the_lock_check_of_a_read_only_store_and_a_sweep_exclude_each_other(done_store):
    """Where the store cannot be written, the archive holds a shared flock on sweep.lock instead of the lock."""
    path, _ = done_store
    held_by_sweep = pytest.raises(store.StoreLockedError, match="being written by another sweep")
    with store.StoreLock(path), held_by_sweep, archive_write._ReadOnlyLockCheck(path):
        pass
    with archive_write._ReadOnlyLockCheck(path), pytest.raises(store.StoreLockedError):
        store.StoreLock(path).acquire()
    with store.StoreLock(path) as held:  # both released
        assert held.held
