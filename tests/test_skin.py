"""One skin rule: the protocol's skin comes from the measured table, and the benchmark times it."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from granjam import bench, calibration
from granjam.params import SKIN_TABLE, ParameterError, RunParams, default_skin, particle_counts
from granjam.protocol import engine_model

#: the measurements the package data file granjam/data/skin.json is derived from
RESULTS = Path(__file__).resolve().parents[1] / "studies" / "results" / "skin.json"


@pytest.fixture(scope="module")
def measured():
    return json.loads(RESULTS.read_text())


def test_table_is_the_committed_measurement(measured):
    # SKIN_TABLE is the package data file's table, which its script derives from the record
    # (tests/test_calibration.py checks the derivation)
    assert [tuple(row) for row in calibration.values("skin")["table"]] == list(SKIN_TABLE)
    assert [[s["delta"], s["x_s"]] for s in measured["scenes"]] == [list(row[:2]) for row in SKIN_TABLE]
    # every standard scene was measured, each over more than one skin
    assert {s["scene"] for s in measured["scenes"]} == set(bench.SCENES)
    assert all(len(s["skins"]) >= 4 for s in measured["scenes"])


def test_each_row_is_the_fastest_measured_skin(measured):
    for scene in measured["scenes"]:
        # recompute the paired ranking from the raw timings: per round each skin's rate over
        # the round's mean rate, median over rounds
        seconds = np.array([row["seconds"] for row in scene["skins"]])  # (skins, rounds)
        assert seconds.shape[1] == scene["repeats"] >= 3
        rates = 1.0 / seconds
        relative = np.median(rates / rates.mean(axis=0), axis=1)
        assert scene["best_by"] == "relative_rate_median"
        assert scene["best_skin"] == scene["skins"][int(np.argmax(relative))]["skin"]
        for row, value in zip(scene["skins"], relative):
            assert math.isclose(row["relative_rate_median"], value, rel_tol=1e-12)
            assert math.isclose(row["particle_steps_per_s"], scene["n"] * scene["steps"] / np.median(row["seconds"]),
                                rel_tol=1e-12)
        assert (scene["delta"], scene["x_s"], scene["best_skin"]) in SKIN_TABLE


def test_default_skin_rule():
    for delta, x_s, skin in SKIN_TABLE:
        assert default_skin(delta, x_s) == skin
    mono = next(skin for delta, x_s, skin in SKIN_TABLE if x_s == 0.0)
    near_015 = {x_s: skin for delta, x_s, skin in SKIN_TABLE if delta == 0.15}
    assert default_skin(1.0, 0.3) == mono  # equal radii: one species whatever x_s
    assert default_skin(0.5, 0.0) == mono  # no small particles
    assert default_skin(0.5, 1.0) == pytest.approx(0.5 * mono)  # only small ones: the same skin in their size
    assert default_skin(0.2, 0.12) == near_015[0.1]  # nearest delta, then nearest x_s
    assert default_skin(0.2, 0.35) == near_015[0.4]
    assert default_skin(0.7, 0.1) == next(skin for delta, x_s, skin in SKIN_TABLE if delta == 0.73)


def test_run_params_take_the_table_skin_unless_set():
    p = RunParams(n=6000, delta=0.15, x_s=0.1)
    assert p.skin == default_skin(0.15, 0.1)
    assert p.to_dict()["skin"] == p.skin  # the resolved skin enters the run's identity
    assert RunParams(n=6000, delta=0.15, x_s=0.1, skin=0.07).skin == 0.07
    with pytest.raises(ParameterError, match="^skin:"):
        RunParams(n=6000, delta=0.15, x_s=0.1, skin=-0.1)


def test_spec_sets_the_skin():
    from sweeps.spec import parse_spec

    base = "[sweep]\nname = 't'\n[grid]\ndelta = [0.15]\nx_s = [0.1]\nseeds = 1\n[run]\nn = 3000\n"
    assert parse_spec(base).points()[0].params.skin == default_skin(0.15, 0.1)
    assert parse_spec(base + "skin = 0.08\n").points()[0].params.skin == 0.08


@pytest.mark.parametrize("name", sorted(bench.SCENES))
def test_bench_model_is_the_protocols(name):
    scene = bench.SCENES[name]
    counts = particle_counts(6000, scene.delta, scene.x_s)
    assert bench.protocol_model(scene.delta, scene.x_s, *counts) == engine_model(
        RunParams(n=6000, delta=scene.delta, x_s=scene.x_s))


def test_bench_json_reports_the_protocol_skin(tmp_path, capsys):
    rng = np.random.default_rng(3)
    n = 400
    radius = np.where(np.arange(n) < 100, 1.0, 0.5)
    species = (radius < 1.0).astype(np.int8)
    box = (np.sum(4 / 3 * np.pi * radius**3) / 0.3) ** (1 / 3)
    path = tmp_path / "pack.npz"
    np.savez(path, pos=rng.uniform(0, box, (n, 3)), vel=np.zeros((n, 3)), radius=radius, species=species,
             box=np.float64(box))
    assert bench.main(["--config", str(path), "--steps", "5", "--repeats", "1", "--json"]) == 0
    (entry,) = json.loads(capsys.readouterr().out)
    delta, x_s = 0.5, float(np.sum(radius[species == 1] ** 3) / np.sum(radius**3))
    assert entry["skin"] == default_skin(delta, x_s)
    assert entry["skin_source"] == "default_skin"
    assert entry["delta"] == pytest.approx(delta) and entry["x_s"] == pytest.approx(x_s)
    assert bench.main(["--config", str(path), "--steps", "5", "--repeats", "1", "--json", "--skin", "0.2"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["skin"] == 0.2
