"""Storage integrity (sweeps.store): chunk checksums that any Zarr reader checks, damaged and
unparsable run records, a store creation cut short, checkpoints that are not their run's, and
checksummed JSON files (refinement.json, ledgers, the cost table). Real runs, processes and files."""

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import synthetic_jamming
import xarray as xr
import zarr

import sweeps
from granjam.protocol import run_protocol
from studies.ledger import LedgerDamaged, read_ledger, write_ledger
from sweeps import store
from sweeps.run import run_sweep
from sweeps.spec import parse_spec
from sweeps.status import main as status_main
from sweeps.status import sweep_status

ROOT = Path(__file__).resolve().parents[3]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests" / "sweeps"),
                                                     os.environ.get("PYTHONPATH", "")])}

TINY = """\
[sweep]
name = "tiny"
checkpoint_interval_s = 0.2

[grid]
delta = [0.5]
x_s = [0.3]
seeds = {seeds}

[run]
n = 100
rate_compress = 1e-2
rate_load = 1e-2
phi_step = 0.01
relax_max_time = 20.0
"""


def copy_of(faulty_store, tmp_path, name="copy.zarr"):
    source, spec = faulty_store
    path = tmp_path / name
    shutil.copytree(source, path)
    return source, path, spec


def flip_byte(file: Path, at: float = 0.5) -> None:
    """Change one byte inside the file (same size)."""
    data = bytearray(file.read_bytes())
    data[int(len(data) * at)] ^= 0x5A
    file.write_bytes(bytes(data))


def array_codecs(path: Path) -> dict[str, list[str]]:
    """{array folder relative to the store: codec names} of every Zarr array under `path`."""
    out = {}
    for meta in sorted(path.rglob("zarr.json")):
        doc = json.loads(meta.read_text())
        if doc.get("node_type") == "array":
            out[meta.parent.relative_to(path).as_posix()] = [c["name"] for c in doc["codecs"]]
    return out


def series_equal(a: xr.Dataset, b: xr.Dataset, cell: dict) -> None:
    """Every series of one run equal bit for bit in two datasets."""
    for name in a.data_vars:
        np.testing.assert_array_equal(a[name].sel(**cell).values, b[name].sel(**cell).values, err_msg=name)


# --------------------------------------------------------------------------- 1. chunk checksums


def test_every_array_ends_with_crc32c_and_plain_xarray_refuses_a_flipped_chunk(faulty_store, tmp_path):
    source, path, spec = copy_of(faulty_store, tmp_path)
    codecs = array_codecs(path)
    assert any(name.startswith("runs/") and "/configurations/" in f"/{name}" for name in codecs)
    assert any("/fine/" in f"/{name}/" for name in codecs)
    assert {tuple(c[-2:]) for c in codecs.values()} == {("zstd", "crc32c")}, codecs
    victim = next(p for p in spec.points() if p.seed == 0)
    record = store.read_status(path, victim.run_id)
    chunk = path / next(name for name in record["files"] if name.startswith("n_L/"))
    flip_byte(chunk)
    plain = xr.open_zarr(str(path))  # no granjam code in the read path
    cell = dict(delta=victim.delta, x_s=victim.x_s, seed=victim.seed)
    with pytest.raises(ValueError, match="checksum do not match"):
        plain.n_L.load()
    np.testing.assert_array_equal(plain.n_S.sel(**cell).values, xr.open_zarr(str(source)).n_S.sel(**cell).values)
    config = path / next(name for name in record["files"] if "/configurations/pos/c/" in name)
    flip_byte(config)
    with pytest.raises(ValueError, match="checksum do not match"):
        zarr.open_group(str(store.run_dir(path, victim.run_id) / "configurations"), mode="r")["pos"][...]


def test_a_store_written_without_checksums_still_reads_grows_and_resumes(tmp_path, dask_client, monkeypatch):
    """A store made as before the codec (store.codecs.CHUNK_CHECKSUMS off in the coordinator): read,
    extended by a larger grid and a new series, resumed; its arrays keep their codecs, new ones get crc32c."""
    runner = dict(client=dask_client, runner="synthetic_jamming:run_protocol", progress=False)
    text = TINY.format(seeds=2).replace("[0.3]", "[0.2, 0.3]")
    small = parse_spec(text, "tiny.toml")
    path = tmp_path / "old.zarr"
    with monkeypatch.context() as patch:
        patch.setattr(store.codecs, "CHUNK_CHECKSUMS", False)
        assert run_sweep(small, store=path, **runner).ok
    before = array_codecs(path)
    root_arrays = {name: c for name, c in before.items() if not name.startswith("runs/")}
    assert root_arrays and all("crc32c" not in c for c in root_arrays.values())
    old = sweeps.open_results(path).load()
    bigger = parse_spec(text.replace("[0.2, 0.3]", "[0.2, 0.3, 0.4]").replace("seeds = 2", "seeds = 3"), "tiny.toml")
    report = run_sweep(bigger, store=path, **runner)
    assert report.ok and sorted(report.skipped) == sorted(p.run_id for p in small.points())
    assert len(report.computed) == len(bigger) - len(small)
    after = array_codecs(path)
    assert {name: after[name] for name in root_arrays} == root_arrays  # grown, not re-encoded
    store.prepare_store(path, bigger, list(store.read_store_info(path)["series_variables"]) + ["extra_series"])
    assert array_codecs(path)["extra_series"][-1] == "crc32c"
    grown = sweeps.open_results(path)
    for p in small.points():
        series_equal(old, grown, dict(delta=p.delta, x_s=p.x_s, seed=p.seed))
    last = bigger.points()[-1]
    direct = synthetic_jamming.run_protocol(last.params)
    got = grown.sel(delta=last.delta, x_s=last.x_s, seed=last.seed).sel(phi=direct.series.phi)
    for name in direct.series.data_vars:
        np.testing.assert_array_equal(got[name].values, direct.series[name].transpose("branch", "phi").values)
    assert (grown.status == "done").all()


# --------------------------------------------------------------------------- 2. damage found without --verify


def test_a_flipped_series_byte_is_counted_damaged_and_a_plain_rerun_recomputes_it_bit_for_bit(faulty_store, tmp_path,
                                                                                          dask_client, capsys):
    source, path, spec = copy_of(faulty_store, tmp_path)
    victim = next(p for p in spec.points() if p.seed == 2)
    original = store.read_status(source, victim.run_id)
    flip_byte(path / next(name for name in original["files"] if name.startswith("pressure/")))
    status = sweep_status(path)
    assert status.totals["damaged"] == 1 and status.totals["done"] == 3
    assert status_main([str(path)]) == 0
    last = capsys.readouterr().out.splitlines()[-1]
    assert "3 done" in last and "1 damaged" in last and "0 missing" in last
    report = run_sweep(spec, store=path, client=dask_client, runner="sweep_faults:run_protocol", progress=False)
    assert list(report.damaged) == [victim.run_id] and "checksum mismatch" in report.damaged[victim.run_id][0]
    assert victim.run_id in report.computed and report.done == 4
    again = store.read_status(path, victim.run_id)
    assert again["status"] == "done" and again["files"] == original["files"]  # the same bytes, file by file
    cell = dict(delta=victim.delta, x_s=victim.x_s, seed=victim.seed)
    series_equal(sweeps.open_results(source, verify=True), sweeps.open_results(path, verify=True), cell)
    assert sweep_status(path).totals["damaged"] == 0


# --------------------------------------------------------------------------- 3. status.json that is no run record


BAD_RECORDS = {
    "not UTF-8": b'{"status": "done", "reason": "\xff\xfe"}',
    "a JSON string": b'"done"',
    "a list": b'[{"status": "done"}]',
    "no status": b'{"steps": 12, "wall_s": 1.0}',
    "truncated": b'{"run_id": "abc", "status": "do',
}


def test_a_status_json_that_is_no_run_record_counts_as_missing_everywhere_and_is_recomputed(faulty_store, tmp_path,
                                                                                         dask_client, capsys):
    source, path, spec = copy_of(faulty_store, tmp_path)
    points = spec.points()
    bad = dict(zip([p.run_id for p in points], list(BAD_RECORDS.values())))
    other = points[-1].run_id  # the sixth: another run's (valid) record
    bad[other] = store.status_path(path, points[0].run_id).read_bytes()
    for rid, raw in bad.items():
        store.status_path(path, rid).write_bytes(raw)
    for rid in bad:
        assert store.read_status(path, rid) is None
        assert str(store.status_path(path, rid)) in store.status_problem(path, rid)
    assert "is run " in store.status_problem(path, other) and "not run " + other in store.status_problem(path, other)
    with pytest.raises(store.RunStatusError, match="no 'status' string"):
        store.RunStatus.from_dict({"steps": 1})
    ds = sweeps.open_results(path)
    assert (ds.status == "missing").all() and np.isnan(ds.n_L.values).all()
    assert sweep_status(path).totals["missing"] == 6
    assert status_main([str(path)]) == 0 and "6 missing" in capsys.readouterr().out.splitlines()[-1]
    from sweeps.report.cli import main as report_main

    assert report_main([str(path), "--out", str(tmp_path / "report")]) == 0
    assert "runs: 0 done, 0 failed, 0 damaged, 6 missing of 6" in capsys.readouterr().out
    report = run_sweep(spec, store=path, client=dask_client, runner="sweep_faults:run_protocol", progress=False)
    assert sorted(report.computed) == sorted(bad) and report.done == 4 and report.failed == 2
    fresh, kept = sweeps.open_results(path, verify=True), sweeps.open_results(source, verify=True)
    for p in points:
        assert store.read_status(path, p.run_id)["status"] == store.read_status(source, p.run_id)["status"]
        series_equal(kept, fresh, dict(delta=p.delta, x_s=p.x_s, seed=p.seed))


# --------------------------------------------------------------------------- 4. creation cut short

DYING = """
import os, signal, sys
from sweeps import run, store
calls = {"n": 0}
create = store.codecs.new_array
def new_array(group, name, **kwargs):
    calls["n"] += 1
    if calls["n"] == int(os.environ["KILL_AT_ARRAY"]):
        os.kill(os.getpid(), signal.SIGKILL)
    return create(group, name, **kwargs)
store.codecs.new_array = new_array
sys.exit(run.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("kill_at", [2, 42])  # in the coordinates; in the per-run arrays, after the study attributes
def test_a_coordinator_killed_while_creating_the_store_is_completed_by_the_same_command(tmp_path, dask_cluster,
                                                                                         kill_at):
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(TINY.format(seeds=2))
    path = tmp_path / "s.zarr"
    args = [str(spec_file), "--store", str(path), "--scheduler", dask_cluster.scheduler_address, "--no-progress",
            "--no-report"]
    killed = subprocess.run([sys.executable, "-c", DYING, *args], env={**ENV, "KILL_AT_ARRAY": str(kill_at)},
                            capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert (path / "zarr.json").exists() and store.creation_marker(path).exists()
    assert store.read_store_info(path) is None  # half-made: no store yet, not "not a granjam sweep store"
    again = subprocess.run([sys.executable, "-m", "sweeps.run", *args], env=ENV, capture_output=True, text=True,
                           timeout=300, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "Traceback" not in again.stderr and not store.creation_marker(path).exists()
    ds = xr.open_zarr(str(path))  # whole, consolidated and described
    assert (ds.status == "done").all() and ds.attrs["title"].startswith("granjam sweep 'tiny'")
    assert (sweeps.open_results(path, verify=True).status == "done").all()


VARIABLES = ["n_L", "n_S", "pressure"]


@pytest.mark.parametrize("failure", ["ENOSPC", "MemoryError", "ENOSPC, marker lost"])
def test_a_creation_that_failed_part_way_is_made_anew_by_the_next_prepare(tmp_path, monkeypatch, failure):
    spec = parse_spec(TINY.format(seeds=2))
    path = tmp_path / "s.zarr"
    create, calls = store.codecs.new_array, {"n": 0}

    def failing(group, name, **kwargs):
        calls["n"] += 1
        if calls["n"] == 5:
            raise MemoryError() if failure == "MemoryError" else OSError(errno.ENOSPC, "No space left on device")
        return create(group, name, **kwargs)

    monkeypatch.setattr(store.codecs, "new_array", failing)
    with pytest.raises((OSError, MemoryError, getattr(store, "StorageError", OSError))):  # (exit 5 in the CLI)
        store.prepare_store(path, spec, VARIABLES)
    monkeypatch.setattr(store.codecs, "new_array", create)
    if failure.endswith("marker lost"):  # as a version without the marker leaves it
        store.creation_marker(path).unlink()
    assert store.read_store_info(path) is None
    cells = store.prepare_store(path, spec, VARIABLES)
    reference = tmp_path / "fresh.zarr"
    assert store.prepare_store(reference, spec, VARIABLES) == cells
    assert sorted(p.name for p in path.iterdir()) == sorted(p.name for p in reference.iterdir())
    assert array_codecs(path) == array_codecs(reference)
    info, fresh = store.read_store_info(path), store.read_store_info(reference)
    assert {k: v for k, v in info.items() if k != "created"} == {k: v for k, v in fresh.items() if k != "created"}
    xr.testing.assert_identical(xr.open_zarr(str(path)).drop_attrs(), xr.open_zarr(str(reference)).drop_attrs())


def test_a_foreign_zarr_group_is_still_refused(tmp_path):
    import zarr

    path = tmp_path / "other.zarr"
    group = zarr.open_group(str(path), mode="w", zarr_format=3)
    group.create_array("n_L", shape=(3,), dtype="float64")
    group.attrs["owner"] = "someone else"
    with pytest.raises(store.StoreError, match="not a granjam sweep store"):
        store.read_store_info(path)
    plain = tmp_path / "plain.zarr"
    zarr.open_group(str(plain), mode="w", zarr_format=3).create_array("data", shape=(3,), dtype="float64")
    with pytest.raises(store.StoreError, match="not a granjam sweep store"):
        store.read_store_info(plain)


# --------------------------------------------------------------------------- 5. checkpoints that are not their run's


def test_checkpoints_that_are_not_their_runs_are_set_aside_and_the_runs_restart(tmp_path, dask_client):
    """Seed 0 gets seed 1's checkpoint, seed 1 its own less a key, seed 2 its own with a NaN
    position, seed 3 bytes that are no archive, seed 4 its own intact one: the first four
    restart from zero (their checkpoint renamed aside, a note in status.json), seed 4 resumes;
    every run ends equal bit for bit to a direct run."""
    spec = parse_spec(TINY.format(seeds=5), "tiny.toml")
    path = tmp_path / "s.zarr"
    points = spec.points()
    direct, saved = {}, {}
    for p in points:
        kept = []
        direct[p.seed] = run_protocol(p.params, checkpoint=kept.append, checkpoint_interval_s=0.0)
        saved[p.seed] = kept[len(kept) // 2]
    store.prepare_store(path, spec, list(direct[0].series.data_vars))
    store.save_checkpoint(path, points[0].run_id, saved[1])
    store.save_checkpoint(path, points[1].run_id, {k: v for k, v in saved[1].items() if k != "vel"})
    nan = {k: np.array(v, copy=True) for k, v in saved[2].items()}
    nan["pos"][3, 1] = np.nan
    store.save_checkpoint(path, points[2].run_id, nan)
    store.checkpoint_path(path, points[3].run_id).write_bytes(b"PK\x03\x04 not an archive")
    store.save_checkpoint(path, points[4].run_id, saved[4])
    report = run_sweep(spec, store=path, client=dask_client, progress=False)
    assert report.ok
    why = {0: "other run parameters", 1: "misses 1 key(s): vel", 2: "pos holds 1 NaN or inf value(s)",
           3: "not a readable .npz archive"}
    for p in points:
        record = store.read_status(path, p.run_id)
        aside = store.checkpoint_path(path, p.run_id).with_name(f"{p.run_id}.rejected-1.npz")
        if p.seed in why:
            assert record["resumed"] is False and aside.exists()
            assert len(record["notes"]) == 1 and why[p.seed] in record["notes"][0]
            assert "restarted from the beginning" in record["notes"][0]
        else:
            assert record["resumed"] is True and "notes" not in record and not aside.exists()
        assert not store.checkpoint_path(path, p.run_id).exists()
    ds = sweeps.open_results(path, verify=True)
    for p in points:
        got = ds.sel(delta=p.delta, x_s=p.x_s, seed=p.seed).sel(phi=direct[p.seed].series.phi)
        for name in direct[p.seed].series.data_vars:
            want = direct[p.seed].series[name].transpose("branch", "phi").values
            np.testing.assert_array_equal(got[name].values, want)
    # a second bad checkpoint of the same run goes beside the first
    store.save_checkpoint(path, points[0].run_id, saved[1])
    assert store.reject_checkpoint(path, points[0].run_id).name == f"{points[0].run_id}.rejected-2.npz"


# --------------------------------------------------------------------------- 6. checksummed JSON files


def test_checked_json_round_trips_and_refuses_damage_naming_the_file(tmp_path):
    file = tmp_path / "ledger.json"
    document = {"command": "x", "runs": [{"phi_j_L": float("nan"), "phi_j_S": 0.7012345678901234, "n": np.int64(3)}],
                "delta": "δ"}
    write_ledger(file, document)
    back = read_ledger(file)
    assert list(back) == ["command", "runs", "delta", "sha256"] and back["runs"][0]["n"] == 3
    assert np.isnan(back["runs"][0]["phi_j_L"]) and back["runs"][0]["phi_j_S"] == 0.7012345678901234
    text = file.read_text()
    for damaged in (text.replace("0.7012345678901234", "0.7012345678901235"), text[: len(text) // 2]):
        file.write_text(damaged)
        with pytest.raises(LedgerDamaged, match=rf"^{re.escape(str(file))}: damaged: "):
            read_ledger(file)
    file.write_bytes(text.encode().replace(b"x", b"\xff"))
    with pytest.raises(LedgerDamaged, match="not UTF-8"):
        read_ledger(file)
    legacy = {k: v for k, v in back.items() if k != "sha256"}
    file.write_text(json.dumps(legacy))  # written before checksums: accepted as it is
    assert read_ledger(file)["runs"][0]["phi_j_S"] == 0.7012345678901234
    assert read_ledger(tmp_path / "none.json") == {}


def test_a_damaged_ledger_or_cost_table_is_refused_and_left_alone(tmp_path, capsys):
    import importlib.util

    def script(name):
        module_spec = importlib.util.spec_from_file_location(
            name, ROOT / "studies" / ("" if name == "second_line_study" else "calibration") / f"{name}.py"
        )
        module = importlib.util.module_from_spec(module_spec)
        module_spec.loader.exec_module(module)
        return module

    table = tmp_path / "qs_cost_table.json"
    write_ledger(table, {**json.loads((ROOT / "studies" / "results" / "qs_cost_table.json").read_text())})
    flip_byte(table, 0.3)
    kept = table.read_bytes()
    argv = ["--base", str(tmp_path), "--out", str(table), "--data-out", str(tmp_path / "data.json")]
    assert script("qs_cost_table").main(argv) == 3 and not (tmp_path / "data.json").exists()
    assert str(table) in capsys.readouterr().err and table.read_bytes() == kept
    results = tmp_path / "results"
    results.mkdir()
    ledger = results / "second_line_study.json"
    ledger.write_text('{"runs": [{"piece": "a", "run_id": "0123')
    argv = ["reduce", "--base", str(tmp_path), "--results", str(results)]
    assert script("second_line_study").main(argv) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{ledger}: damaged: not JSON" in err and "Traceback" not in err
    assert sorted(p.name for p in results.iterdir()) == ["second_line_study.json"]


REFINE = """\
[sweep]
name = "refine"

[grid]
delta = [0.73]
x_s = [0.1, 0.3]
seeds = 1
x_s_refine = {levels = 1}

[run]
n = 200
"""


def test_a_truncated_or_altered_refinement_json_is_refused_by_run_and_report_in_one_line(faulty_store, tmp_path):
    source, path, _ = copy_of(faulty_store, tmp_path)
    record = {"levels": 1, "max_runs": 100, "added": [{"delta": 0.73, "x_s": 0.2, "level": 1, "feature": "x_star",
                                                      "interval": [0.1, 0.3], "overrides": {}}], "complete": True}
    store.write_checked_json(path / "refinement.json", record, sort_keys=True)
    from sweeps.refine import read_refinement

    assert read_refinement(path)["added"] == record["added"]
    spec_file = tmp_path / "refine.toml"
    spec_file.write_text(REFINE)
    text = (path / "refinement.json").read_text()
    for damaged in (text[: len(text) // 3], text.replace('"x_star"', '"x_stax"')):
        (path / "refinement.json").write_text(damaged)
        run = subprocess.run([sys.executable, "-m", "sweeps.run", str(spec_file), "--store", str(path), "--no-progress",
                              "--no-report"], env=ENV, capture_output=True, text=True, timeout=300)
        assert run.returncode == 3 and "Traceback" not in run.stderr, run.stderr
        message = [line for line in run.stderr.splitlines() if line.strip()]
        assert len(message) == 1 and message[0].startswith(f"refused: {path / 'refinement.json'}: damaged: ")
        report = subprocess.run([sys.executable, "-m", "sweeps.report", str(path), "--out", str(tmp_path / "r")],
                                env=ENV, capture_output=True, text=True, timeout=300)
        assert report.returncode == 2 and "Traceback" not in report.stderr, report.stderr
        assert report.stderr.strip() == f"error: {message[0].removeprefix('refused: ')}"
    statuses = {rid: store.status_path(path, rid).read_bytes() for rid in store.read_store_info(path)["runs"]}
    assert statuses == {rid: store.status_path(source, rid).read_bytes() for rid in statuses}  # no run was touched


def test_refinement_records_of_stores_before_the_checksum_are_read(tmp_path):
    from sweeps.refine import read_refinement

    record = {"levels": 2, "max_runs": 10, "added": [{"delta": 0.5, "x_s": 0.25}], "complete": False, "note": ""}
    store.write_json_atomic(tmp_path / "refinement.json", record)  # as written before
    assert read_refinement(tmp_path) == record
    (tmp_path / "refinement.json").write_text(json.dumps({"added": "none"}))
    with pytest.raises(store.DamagedFileError, match="'added' is not a list"):
        read_refinement(tmp_path)


def test_run_status_round_trips_a_real_record(faulty_store):
    path, spec = faulty_store
    for p in spec.points():
        raw = json.loads(store.status_path(path, p.run_id).read_text())
        record = store.RunStatus.from_dict(raw, p.run_id)
        assert record.to_dict() == raw and record.status in ("done", "failed")
        assert (record.files is not None) == (record.status == "done")
