"""A study's ledger (studies.ledger) and the second-line study's reduce on it: a table keeps the
runs of a store that is gone, and a store that contradicts the ledger is refused."""

import json
import math
import shutil
import zipfile

import numpy as np
import pytest

import sweeps
from studies import second_line_study
from studies.ledger import LedgerConflict, jamming_records, merge, spec_run_ids
from sweeps import reductions


@pytest.fixture(scope="module")
def records(faulty_store):
    path, spec = faulty_store
    return jamming_records(path, "packings")


def test_one_record_per_done_run_with_the_reductions_values(faulty_store, records):
    path, spec = faulty_store
    assert sorted((r["x_s"], r["seed"]) for r in records) == [(0.1, 0), (0.1, 2), (0.3, 0), (0.3, 2)]  # seed 1 failed
    ids = spec_run_ids(spec)
    jam = reductions.jamming_lines(sweeps.open_results(path))
    for r in records:
        assert ids[r["run_id"]] == (0.73, r["x_s"], r["seed"])
        run = jam.sel(delta=0.73, x_s=r["x_s"], seed=r["seed"])
        for key in ("phi_j_L", "phi_j_S"):
            assert r[key] == float(run[key]) or (math.isnan(r[key]) and np.isnan(run[key]))
        assert r["found_L"] == bool(run.found_L) and r["particle_steps"] > 0 and r["wall_s"] > 0
    json.dumps(records)  # plain values, committed as JSON


def test_merge_keeps_committed_runs_whose_store_is_gone_and_is_idempotent(faulty_store, records):
    ids = {"packings": spec_run_ids(faulty_store[1])}
    assert merge(records, [], ids) == (records, [])
    assert merge([], records, ids) == (records, [])
    assert merge(records, records, ids) == (records, [])
    # wall time is no deterministic value: another machine's timing of the same run is no conflict
    slower = [{**r, "wall_s": 2 * r["wall_s"]} for r in records]
    assert merge(records, slower, ids)[0] == slower


def test_a_store_that_contradicts_the_ledger_is_refused(faulty_store, records):
    ids = {"packings": spec_run_ids(faulty_store[1])}
    tampered = [dict(r) for r in records]
    tampered[1]["two_transitions"] = not tampered[1]["two_transitions"]
    with pytest.raises(LedgerConflict, match=rf"run {records[1]['run_id']} .*differ in two_transitions"):
        merge(tampered, records, ids)


def test_the_override_takes_the_stores_values_and_names_each_replaced_run(faulty_store, records):
    """After a deliberate change of the phi_J rules: replace=True, the store wins, each run named."""
    ids = {"packings": spec_run_ids(faulty_store[1])}
    tampered = [dict(r) for r in records]
    tampered[1]["two_transitions"] = not records[1]["two_transitions"]
    tampered[2]["particle_steps"] = records[2]["particle_steps"] + 1
    merged, notes = merge(tampered, records, ids, replace=True)
    assert merged == records
    assert len(notes) == 2 and all(n.startswith("replaced packings run ") for n in notes)
    assert records[1]["run_id"] in notes[0] and f"two_transitions {tampered[1]['two_transitions']!r} -> " in notes[0]
    assert records[2]["run_id"] in notes[1] and "particle_steps" in notes[1] and "two_transitions" not in notes[1]


def test_records_of_runs_the_spec_no_longer_names_are_dropped_and_named(faulty_store, faulty_spec, records):
    changed = sweeps.parse_spec(faulty_spec.replace("phi_max = 0.7", "phi_max = 0.71"), "packings.toml")
    kept, notes = merge(records, [], {"packings": spec_run_ids(changed)})
    assert kept == [] and len(notes) == len(records) and all("no longer a run of that spec" in n for n in notes)


def test_the_study_reduce_keeps_a_gone_stores_runs_and_refuses_a_contradiction(faulty_store, faulty_spec, tmp_path,
                                                                              monkeypatch):
    path, _ = faulty_store
    store = tmp_path / "packings.zarr"
    shutil.copytree(path, store)
    specs, results = tmp_path / "specs", tmp_path / "results"
    specs.mkdir()
    (specs / "packings.toml").write_text(
        faulty_spec.replace('name = "packings"', f'name = "packings"\nstore = "{store}"')
    )
    study = second_line_study
    monkeypatch.setattr(study, "SPECS", study.SPECS)  # main(--specs) sets the module's folder: restored after
    argv = ["reduce", "--base", str(tmp_path), "--results", str(results), "--specs", str(specs)]
    assert study.main(argv) == 0
    first = json.loads((results / "second_line_study.json").read_text())
    assert len(first["runs"]) == 4
    rows = {r["x_s"]: r for r in first["rows"]}
    assert rows[0.1]["done"] == rows[0.3]["done"] == 2 and rows[0.1]["source"] == "runs"
    assert rows[0.1]["phi_j_L_count"] == sum(r["found_L"] for r in first["runs"] if r["x_s"] == 0.1)

    # a row of a reduce older than the ledger (no per-run records, no source), whose store is gone
    legacy = {k: v for k, v in rows[0.1].items() if k != "source"} | {"x_s": 0.5, "done": 3}
    old_reduce = {k: v for k, v in first.items() if k != "sha256"}  # as written before ledgers had checksums
    (results / "second_line_study.json").write_text(
        json.dumps({**old_reduce, "command": "an old reduce", "rows": first["rows"] + [legacy]})
    )
    assert study.main(argv) == 0
    first = json.loads((results / "second_line_study.json").read_text())
    rows = {r["x_s"]: r for r in first["rows"]}
    assert rows[0.5]["source"] == "kept" and rows[0.5]["kept_from"] == "an old reduce" and rows[0.5]["done"] == 3
    assert "rows kept from `an old reduce`" in (results / "second_line_study.md").read_text()

    shutil.rmtree(store)  # the next session's machine has no store
    assert study.main(argv) == 0
    second = json.loads((results / "second_line_study.json").read_text())

    def same(a, b):  # NaN-safe
        return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)

    assert same(second["runs"], first["runs"]) and same(second["rows"], first["rows"])

    assert "sha256" in second  # the ledger carries its checksum: a changed byte is refused (test_store_integrity.py)
    shutil.copytree(path, store)  # a store whose run disagrees with the committed record: damage
    second["runs"][0]["phi_j_L"] += 1e-3
    second.pop("sha256")  # edited by hand, as a ledger written before checksums
    (results / "second_line_study.json").write_text(json.dumps(second))
    before = {p.name: p.read_bytes() for p in results.iterdir()}
    assert study.main(argv) == 3
    assert {p.name: p.read_bytes() for p in results.iterdir()} == before  # nothing written
    # the override after a deliberate rule change: the store's value, the run named in the notes
    assert study.main(argv + ["--replace-conflicts"]) == 0
    third = json.loads((results / "second_line_study.json").read_text())
    assert same(third["runs"], first["runs"])
    assert f"replaced packings run {second['runs'][0]['run_id']}" in (results / "second_line_study.md").read_text()


@pytest.fixture
def carry_scene(faulty_store, faulty_spec, tmp_path, monkeypatch):
    """A copy of the faulty store as piece "packings" with one unfinished run (a checkpoint of the
    failed seed 1): (store, that run's id, carry folder, results folder, the study's options)."""
    path, spec = faulty_store
    store = tmp_path / "packings.zarr"
    shutil.copytree(path, store)
    failed = next(p.run_id for p in spec.points() if p.seed == 1)  # seed 1 failed: its run is not done
    sweeps.store.save_checkpoint(store, failed, {"pos": np.arange(6.0).reshape(2, 3)})
    specs, results, carry = tmp_path / "specs", tmp_path / "results", tmp_path / "carry"
    specs.mkdir()
    (specs / "packings.toml").write_text(
        faulty_spec.replace('name = "packings"', f'name = "packings"\nstore = "{store}"')
    )
    monkeypatch.setattr(second_line_study, "SPECS", second_line_study.SPECS)
    options = ["--base", str(tmp_path), "--results", str(results), "--specs", str(specs), "--carry-dir", str(carry)]
    return store, failed, carry, results, options


def test_carry_writes_the_unfinished_runs_alone_and_run_picks_them_up(faulty_store, carry_scene, tmp_path):
    """`carry PIECE` reduces, then archives the unfinished runs without the done ones (the ledger holds
    those); a machine without the store extracts the archive; no unfinished run left: the archive goes."""
    from sweeps import archive
    from sweeps.archive import members as archive_members

    path = faulty_store[0]
    store, failed, carry, results, options = carry_scene
    study = second_line_study
    assert study.main(["carry", "packings", *options]) == 0
    ledger = json.loads((results / "second_line_study.json").read_text())
    assert len(ledger["runs"]) == 4 and ledger["command"].startswith("python -m studies.second_line_study reduce ")
    carried = study.carry_path("packings", carry)
    with zipfile.ZipFile(carried) as zf:
        names = set(zf.namelist())
        left_out = json.loads(zf.read(archive.MANIFEST))[archive_members.LEFT_OUT]
    assert sorted(left_out) == sorted(r["run_id"] for r in ledger["runs"])  # every done run, all in the ledger
    assert f"checkpoints/{failed}.npz" in names and not any(rid in n for rid in left_out for n in names)

    shutil.rmtree(store)  # the next machine: no store, the committed archive
    line = study.pick_up("packings", tmp_path, carry)
    assert line.startswith(f"packings: extracted {carried} into {store}")
    assert np.array_equal(sweeps.store.load_checkpoint(store, failed)["pos"], np.arange(6.0).reshape(2, 3))
    not_done = {rid for rid, r in sweeps.run_records(path).items() if r["status"] != "done"}
    assert failed in not_done and sweeps.run_records(store).keys() == not_done  # the done runs were left out
    assert study.pick_up("packings", tmp_path, carry) is None  # a store here is never replaced

    sweeps.store.remove_checkpoint(store, failed)  # the last unfinished run finished
    assert study.carry_forward("packings", tmp_path, carry) == f"packings: no unfinished run; removed {carried}"
    assert not carried.exists()
    assert study.carry_forward("packings", tmp_path, carry) == "packings: no unfinished run"

    shutil.rmtree(store)
    carried.parent.mkdir(exist_ok=True)
    carried.write_bytes(b"PK\x03\x04 not a whole archive")  # a damaged carried archive: refused before any run
    assert study.main(["run", "packings", *options]) == 5
    assert not store.exists()


def test_run_with_carry_carries_after_a_ctrl_c_too(carry_scene, monkeypatch, capsys):
    """Ctrl-C during `run --carry` stops the piece, then carries it (exit 130); a second Ctrl-C
    during the carry leaves one line naming the command that carries it."""
    store, failed, carry, results, options = carry_scene
    study = second_line_study
    monkeypatch.setattr(study, "run_piece", lambda *args, **kwargs: (130, True))  # the user's Ctrl-C
    assert study.main(["run", "packings", *options]) == 130
    assert not study.carry_path("packings", carry).exists()  # without --carry: nothing carried
    assert study.main(["run", "packings", "--carry", *options]) == 130
    with zipfile.ZipFile(study.carry_path("packings", carry)) as zf:
        assert f"checkpoints/{failed}.npz" in zf.namelist()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(study, "carry_forward", interrupted)
    capsys.readouterr()
    assert study.main(["run", "packings", "--carry", *options]) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "packings: not carried: interrupted; `python -m studies.second_line_study carry packings` carries it")
