"""The committed study specs (sweeps/specs/) parse, cover what issue 9's study needs, and give
the run ids their committed records name."""

import functools
import json
from pathlib import Path

import pytest

from granjam.params import LIMIT_FIELDS
from sweeps.spec import load_spec

ROOT = Path(__file__).resolve().parents[2]
SPECS = ROOT / "sweeps" / "specs"
X_S = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4)


def all_specs():
    return {p.stem: load_spec(p) for p in sorted(SPECS.glob("*.toml"))}


def test_every_spec_is_valid_and_has_its_own_store():
    specs = all_specs()  # load_spec validates every run of every spec
    assert len(specs) >= 10
    stores = [s.store for s in specs.values()]
    assert len(set(stores)) == len(stores)
    # the diagram study (issue 10): one store per piece, each piece a whole set of delta, the
    # dynamic protocol at delta >= 0.41 and quasistatic_unload at delta <= 0.3 (one Fig. 6 from
    # all of them or their committed reports: sweeps.report.combined)
    mixed = {name: specs[name] for name in ["paper_diagram"] + [f"paper_diagram_{k}" for k in range(2, 7)]}
    protocols = {d: s.run_defaults.get("protocol", "dynamic") for s in mixed.values() for d in s.delta}
    assert sorted(protocols) == [0.15, 0.2, 0.22, 0.25, 0.3, 0.41, 0.5, 0.73, 1.0]  # each delta in one piece
    assert all(p == ("dynamic" if d >= 0.41 else "quasistatic_unload") for d, p in protocols.items())
    assert sum(len(s.delta) for s in mixed.values()) == len(protocols)
    # the diagram under one protocol (issue 32): pieces 2 ... 9, every delta once, all with the
    # [run] settings and grid of pieces 2 ... 6, so that their done runs count unchanged
    one = {name: specs[name] for name in (f"paper_diagram_{k}" for k in range(2, 10))}
    deltas = sorted(d for s in one.values() for d in s.delta)
    assert deltas == [0.15, 0.2, 0.22, 0.25, 0.3, 0.35, 0.41, 0.5, 0.73, 1.0]
    reference = specs["paper_diagram_5"]

    def identity(spec):  # the [run] values a run id depends on (the step caps are not among them)
        return {k: v for k, v in spec.run_defaults.items() if k not in LIMIT_FIELDS}

    assert identity(reference)["n"] == 2000 and identity(reference)["protocol"] == "quasistatic_unload"
    for name, spec in one.items():
        assert identity(spec) == identity(reference), name
        assert spec.seeds == reference.seeds and spec.x_s_refine == reference.x_s_refine, name
        assert spec.x_s == (reference.x_s if spec.delta != (0.15,) else tuple(x for x in reference.x_s if x <= 0.45))
    for name, spec in specs.items():
        assert spec.name == name and spec.checkpoint_interval_s <= 600.0  # pieces resume from recent checkpoints


def test_second_line_study_design():
    specs = all_specs()
    main = {name: s for name, s in specs.items() if name.endswith("_n3000") and "phimax" not in name}
    protocols = sorted((s.run_defaults["protocol"], s.run_defaults["rate_unload"]) for s in main.values())
    assert [p for p, _ in protocols].count("quasistatic") == 1
    assert sorted(r for p, r in protocols if p == "dynamic") == [1e-5, 3e-5, 1e-4, 3e-4]
    for spec in main.values():
        assert spec.delta == (0.15,) and spec.x_s == X_S and len(spec.seeds) >= 3
        assert spec.run_defaults["n"] == 3000
    for spec in (specs["qsu_phimax086_n3000"], specs["dyn_r3e-5_phimax086_n3000"]):
        assert spec.run_defaults["phi_max"] == 0.86 and max(spec.x_s) <= 0.2
    # phi_max 0.86 against 0.92 under one protocol
    assert specs["qsu_phimax086_n3000"].run_defaults["protocol"] == specs["qsu_n3000"].run_defaults["protocol"]
    # the default phi_max at X_S <= 0.2 is the other value of the comparison
    point = next(p for p in specs["qs_n3000"].points() if p.x_s == 0.2)
    assert point.params.phi_max == 0.92
    assert specs["final_qsu_n6000"].run_defaults["n"] == 6000
    assert specs["final_qsu_n6000"].run_defaults["protocol"] == "quasistatic_unload"


@pytest.mark.parametrize("scene", ["mono", "d073_x04"])
def test_reference_scenes(scene):
    specs = all_specs()
    qs = specs[f"ref_{scene}_qs_n2000"]
    assert qs.run_defaults["protocol"] == "quasistatic" and qs.run_defaults["n"] == 2000
    rates = sorted(specs[f"ref_{scene}_dyn_r{r}_n2000"].run_defaults["rate_unload"] for r in ("3e-5", "1e-5"))
    assert rates == [1e-5, 3e-5]


def test_a_piece_narrowed_to_some_x_s_keeps_its_store_and_run_ids(tmp_path):
    """`second_line_study.py run PIECE --x-s ...` runs a subset of the piece's own runs."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "studies" / "second_line_study.py"
    module_spec = importlib.util.spec_from_file_location("second_line_study", path)
    study = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(study)
    whole = load_spec(SPECS / "final_qsu_n6000.toml")
    narrowed = load_spec(study.subset_spec("final_qsu_n6000", [0.15, 0.2], tmp_path))
    assert narrowed.x_s == (0.15, 0.2) and narrowed.store == whole.store and narrowed.run_defaults == whole.run_defaults
    assert {p.run_id for p in narrowed.points()} == {p.run_id for p in whole.points() if p.x_s in (0.15, 0.2)}
    with pytest.raises(ValueError, match=r"--x-s: 0.17 not in the grid of final_qsu_n6000"):
        study.subset_spec("final_qsu_n6000", [0.17], tmp_path)
    seeds = load_spec(study.subset_spec("final_qsu_n6000", [0.2], tmp_path, seeds=[2]))
    assert seeds.x_s == (0.2,) and seeds.seeds == (2,) and seeds.store == whole.store
    assert [p.run_id for p in seeds.points()] == [p.run_id for p in whole.points() if (p.x_s, p.seed) == (0.2, 2)]
    with pytest.raises(ValueError, match=r"--seeds: 7 not among the seeds of final_qsu_n6000 \(0, 1, 2\)"):
        study.subset_spec("final_qsu_n6000", [0.2], tmp_path, seeds=[7])


@functools.cache
def _ids(spec_file: str) -> dict:
    """{(delta, x_s, seed): run id} of a spec's grid points (9 digits, as the ledgers round)."""
    return {(round(p.delta, 9), round(p.x_s, 9), p.seed): p.run_id for p in load_spec(ROOT / spec_file).points()}


def test_the_committed_run_ids_are_the_ids_their_specs_give_now():
    """A default that moved a run's identity would orphan every ledger record and store made
    before it: each committed run record (the studies' ledgers, whose "pieces" name the specs,
    and the dry-run checks, whose command does) names the id its spec gives today. Refinement
    points, which no spec's grid holds, are not checked."""
    checked = 0
    for file in sorted((ROOT / "studies" / "results").glob("*.json")):
        document = json.loads(file.read_text())
        runs = [r for r in document.get("runs", []) if isinstance(r, dict) and {"run_id", "seed"} <= set(r)]
        command = document.get("command", "").split()
        if "pieces" in document:
            spec_of = {name: piece["spec"] for name, piece in document["pieces"].items()}
            specs = [spec_of[r["piece"]] for r in runs]
        elif command[:3] == ["python", "-m", "studies.estimate_check"]:
            specs = [command[3]] * len(runs)
        else:
            continue
        for run, spec_file in zip(runs, specs):
            key = (round(run["delta"], 9), round(run["x_s"], 9), int(run["seed"]))
            if key in _ids(spec_file):
                assert _ids(spec_file)[key] == run["run_id"], (file.name, spec_file, key)
                checked += 1
    assert checked >= 300
