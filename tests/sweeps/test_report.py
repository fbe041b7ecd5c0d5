"""`python -m sweeps.report` on tiny real stores built by the sweep service (session 2-worker cluster)."""

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sweeps
from granjam.analysis.jamming import find_phi_j
from granjam.params import particle_counts
from granjam.protocol import run_protocol
from sweeps import reductions as R
from sweeps import store
from sweeps.report import default_out_dir, main, write_report

ROOT = Path(__file__).resolve().parents[2]

SPEC = """\
[sweep]
name = "tiny-report"
checkpoint_interval_s = 60.0

[grid]
delta = {delta}
x_s = {x_s}
seeds = {seeds}

[run]
n = 200
phi_0 = 0.6
phi_max = 0.7
rate_compress = 1e-2
rate_load = 2e-3
rate_unload = 4e-4
phi_step = 0.004
relax_max_time = 20.0
keep_every = 0.02
"""


def spec(delta="[0.5, 0.73]", x_s="[0.1, 0.3]", seeds=2):
    return sweeps.parse_spec(SPEC.format(delta=delta, x_s=x_s, seeds=seeds), "tiny-report.toml")


@pytest.fixture(scope="module")
def study(tmp_path_factory, dask_client):
    path = tmp_path_factory.mktemp("report") / "study.zarr"
    the_spec = spec()
    assert sweeps.run_sweep(the_spec, store=path, client=dask_client, progress=False).ok
    return path, the_spec


@pytest.fixture(scope="module")
def report(study):
    path, _ = study
    root_meta = (path / "zarr.json").read_bytes()
    index = write_report(path, path.parent / "out")
    return index, root_meta


def test_reductions_on_a_store_equal_the_analysis_on_the_same_series(study):
    path, the_spec = study
    ds = sweeps.open_results(path)
    jam = R.jamming_lines(ds)
    for point in the_spec.points():
        n_large, n_small = particle_counts(200, point.delta, point.x_s)
        unload = ds.sel(delta=point.delta, x_s=point.x_s, seed=point.seed, branch="unload").dropna("phi", how="all")
        ref = find_phi_j(unload.phi.values, unload.n_L.values, unload.n_S.values,
                         share_large=max(n_large, 1) / 200, share_small=max(n_small, 1) / 200, n=200)
        run = jam.sel(delta=point.delta, x_s=point.x_s, seed=point.seed)
        np.testing.assert_equal([float(run.phi_j_L), float(run.phi_j_S)], [ref.phi_j_L, ref.phi_j_S])
        assert bool(run.two_transitions) == ref.two_transitions and bool(run.done)
    # and the same as on the series of a direct protocol run of one point
    point = the_spec.points()[-1]
    direct = run_protocol(point.params).series.sel(branch="unload")
    n_large, n_small = particle_counts(200, point.delta, point.x_s)
    ref = find_phi_j(direct.phi.values, direct.n_L.values, direct.n_S.values, share_large=n_large / 200,
                     share_small=n_small / 200, n=200)
    run = jam.sel(delta=point.delta, x_s=point.x_s, seed=point.seed)
    assert float(run.phi_j_L) == ref.phi_j_L and float(run.phi_j_S) == ref.phi_j_S
    assert ref.found_L and ref.found_S
    # a real transition on this tiny grid: the pressure, which the detection does not use,
    # vanishes across it (falls more than 10x from 2 samples above to 3 below phi_J^L)
    above = direct.pressure.sel(phi=ref.phi_j_L + 2 * 0.004, method="nearest")
    below = direct.pressure.sel(phi=ref.phi_j_L - 3 * 0.004, method="nearest")
    assert float(below) < 0.1 * float(above), (float(below), float(above))
    cell = jam.sel(delta=point.delta, x_s=point.x_s)
    values = jam.phi_j_L.sel(delta=point.delta, x_s=point.x_s).values
    found = values[np.isfinite(values)]  # the statistics are over the seeds where phi_J was found
    assert int(cell.phi_j_L_count) == len(found) >= 1
    assert float(cell.phi_j_L_mean) == pytest.approx(found.mean())
    np.testing.assert_allclose(
        float(cell.phi_j_L_std), found.std(ddof=1) if len(found) >= 2 else np.nan, equal_nan=True
    )


def test_report_writes_tables_figures_and_reductions_without_touching_the_store(study, report):
    path, the_spec = study
    index, root_meta = report
    assert index == path.parent / "out" / "report.md"
    text = index.read_text()
    for heading in (
        "## Spec",
        "## Code version and compute cost",
        "## Jamming densities",
        "## Partial Q̃ℓ at φ_J",
        "## Figures",
    ):
        assert heading in text
    assert "8 done, 0 failed, 0 missing of 8 runs" in text
    # compute cost: the sums of the run records
    records = sweeps.run_records(path)
    assert f"{sum(r['particle_steps'] for r in records.values()):.4g} particle-steps" in text
    assert f"{sum(r['cpu_s'] for r in records.values()) / 3600:.4g} core-hours of CPU time" in text  # CPU, not wall
    # every figure the index embeds exists and is a non-blank image
    from matplotlib.image import imread

    embedded = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    names = {Path(e).name for e in embedded}
    for expected in ("fig04_n_vs_phi.png", "fig05_dn_dphi.png", "fig06_phi_j_vs_x_s.png", "fig07_08_sq_delta0.5.png",
                     "fig07_08_sq_delta0.73.png", "fig09_sq_before_at.png", "fig10_11_p_q6_delta0.73.png",
                     "fig13_14_q_tilde_delta0.5.png", "fig13_14_q_tilde_delta0.73.png", "bulk_modulus.png",
                     "fig03_packings_phi_max.png", "fig10_11_packings_delta0.5.png", "fig10_11_packings_delta0.73.png"):
        assert expected in names
    for rel in embedded:
        image = imread(index.parent / rel)
        assert image.shape[0] > 100 and image.shape[1] > 100 and float(image[..., :3].std()) > 0.01, rel
    # tables: the Markdown rows and the CSV agree with the reductions
    jam = R.open_reductions(path, "jamming")
    cell = jam.sel(delta=0.73, x_s=0.3)
    count = int(cell.phi_j_L_count)  # seeds where phi_J^L was found; the std is printed from two on
    spread = f" ± {float(cell.phi_j_L_std):.4f}" if count >= 2 else ""
    row = f"| 0.73 | 0.3 | 2/2 | {float(cell.phi_j_L_mean):.4f}{spread} ({count})"
    assert row in text and row in (index.parent / "jamming.md").read_text()
    with open(index.parent / "jamming.csv") as handle:
        rows = {(float(r["delta"]), float(r["x_s"])): r for r in csv.DictReader(handle)}
    assert float(rows[(0.73, 0.3)]["phi_j_L_mean"]) == pytest.approx(float(cell.phi_j_L_mean))
    if hasattr(store, "load_fine_series"):  # sub-grid phi_J from the runs' fine unloading samples
        assert "φ_J^L (fine)" in text
        found = jam.found_L.values
        np.testing.assert_array_equal(np.isfinite(jam.phi_j_L_fine.values), found)  # NaN exactly where not found
        # the sub-grid value sits between two of the protocol's sub-samples (phi_step / refine
        # = 0.001 apart), not between grid points (0.004): the protocol's near-transition
        # trigger (pressure, contact changes) refined exactly where the derivative found the
        # transition, two independent detections agreeing
        for point in the_spec.points():
            run = jam.sel(delta=point.delta, x_s=point.x_s, seed=point.seed)
            if not bool(run.found_L):
                continue
            fine_phi = np.sort(store.load_fine_series(path, *point.key).phi.values)
            at = float(run.phi_j_L_fine)
            gap = fine_phi[fine_phi > at].min() - fine_phi[fine_phi < at].max()
            assert gap == pytest.approx(0.004 / 4, rel=1e-6), (point.key, at, gap)
    q = R.open_reductions(path, "q_tilde")
    assert list(q.at.values) == ["phi_j", "phi_j_2"] and {"q_LL6_mean", "q_paper_SL_std", "phi_sampled_count"} <= set(
        q.data_vars
    )
    assert "| 0.73 | 0.1 | 2/2 | 8/8 |" in text  # the paper's l for delta = 0.73
    assert "all particles in contact, rattlers and single-contact particles included" in text  # the tables say which
    # provenance: one code version for every run of this store, the one this checkout reports
    from granjam.provenance import code_version

    assert f"all 8 done runs by granjam {code_version()}" in text and f"report by granjam {code_version()}" in text
    for name in ("q_tilde.csv", "q_tilde_runs.csv", "jamming_runs.csv", "x_star.csv", "q_tilde.md"):
        assert (index.parent / name).stat().st_size > 0
    # the store is untouched and still opens
    assert (path / "zarr.json").read_bytes() == root_meta
    ds = sweeps.open_results(path)
    assert (ds.status == "done").all() and np.isfinite(ds.n_L.sel(branch="unload").max().compute())
    assert sweeps.load_configurations(path, 0.5, 0.1, 0)
    store.consolidate(path)  # a later sweep re-consolidates: the reductions folder stays outside the hierarchy
    assert sweeps.open_results(path).sizes["delta"] == 2 and R.open_reductions(path).sizes["seed"] == 2


def test_report_of_an_interrupted_sweep_shows_missing_and_failed_runs(tmp_path, dask_client):
    path = tmp_path / "broken.zarr"
    the_spec = spec(delta="[0.73]", seeds=2)
    report = sweeps.run_sweep(
        the_spec, store=path, client=dask_client, runner="sweep_faults:run_protocol", progress=False
    )
    assert report.done == 2 and report.failed == 2  # seed 1 fails on purpose
    # interrupt: the remaining done run of x_s = 0.3 never finished (no status, a stale running.json)
    victim = next(p for p in the_spec.points() if p.x_s == 0.3 and p.seed == 0)
    store.status_path(path, victim.run_id).unlink()
    store.write_json_atomic(store.running_path(path, victim.run_id), {"pid": 1, "host": "gone", "started": "then"})
    assert main([str(path)]) == 0
    out = default_out_dir(path)
    assert out == tmp_path / "broken-report"
    text = (out / "report.md").read_text()
    assert "1 done, 2 failed, 1 missing of 4 runs" in text
    assert "injected failure for the test" in text and victim.run_id in text and "running or interrupted" in text
    missing_row = next(line for line in text.splitlines() if line.startswith("| 0.73 | 0.3 |"))
    assert "0/2 (1 failed) missing" in missing_row and "missing" in missing_row.split("|")[4]
    assert not re.search(r"\| 0\.0+ ", missing_row)  # never shown as zeros
    with open(out / "jamming.csv") as handle:
        rows = {float(r["x_s"]): r for r in csv.DictReader(handle)}
    assert rows[0.3]["n_done"] == "0" and rows[0.3]["phi_j_L_mean"] == "" and rows[0.3]["phi_j_L_count"] == "0"
    assert rows[0.1]["n_done"] == "1" and float(rows[0.1]["phi_j_L_mean"]) > 0.6
    for png in (out / "figures").glob("*.png"):
        assert png.stat().st_size > 5000, png


def test_cli_refuses_what_is_not_a_store(tmp_path, capsys):
    assert main([str(tmp_path / "nothing.zarr")]) == 2
    assert "is not a granjam sweep store" in capsys.readouterr().err
    import zarr

    zarr.open_group(str(tmp_path / "plain.zarr"), mode="w", zarr_format=3)
    assert main([str(tmp_path / "plain.zarr"), "--out", str(tmp_path / "o")]) == 2
    assert "not a granjam sweep store" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cli = subprocess.run([sys.executable, "-m", "sweeps.report", str(tmp_path / "nothing.zarr")], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 2 and "not a granjam sweep store" in cli.stderr


@pytest.mark.parametrize("damage", ["delete", "truncate"])
def test_report_counts_damaged_runs_and_averages_only_intact_seeds(study, tmp_path, damage):
    """A deleted or truncated chunk of a done run: the report says so and its means use the other seed only."""
    import shutil

    path = tmp_path / "study.zarr"
    shutil.copytree(study[0], path)
    # damage a seed whose partner found phi_J^L (which seed does depends on round-off in this tiny study)
    found = R.open_reductions(study[0], "jamming").found_L.sel(delta=0.73, x_s=0.3)
    assert bool(found.any())
    keep = int(found.seed.values[int(np.argmax(found.values))])
    victim = next(p for p in study[1].points() if p.delta == 0.73 and p.x_s == 0.3 and p.seed != keep)
    chunk = path / next(f for f in store.read_status(path, victim.run_id)["files"] if f.startswith("n_L/"))
    if damage == "delete":
        chunk.unlink()
    else:
        chunk.write_bytes(chunk.read_bytes()[:-9])
    assert main([str(path), "--out", str(tmp_path / "out")]) == 0
    text = (tmp_path / "out" / "report.md").read_text()
    assert "7 done, 0 failed, 1 damaged, 0 missing of 8 runs" in text
    assert victim.run_id in text and f"variable n_L: file {chunk}" in text
    row = next(line for line in text.splitlines() if line.startswith("| 0.73 | 0.3 |"))
    assert "1/2 (1 damaged)" in row
    with open(tmp_path / "out" / "jamming.csv") as handle:
        cell = next(r for r in csv.DictReader(handle) if float(r["delta"]) == 0.73 and float(r["x_s"]) == 0.3)
    with open(tmp_path / "out" / "jamming_runs.csv") as handle:
        seed0 = next(
            r
            for r in csv.DictReader(handle)
            if float(r["delta"]) == 0.73 and float(r["x_s"]) == 0.3 and r["seed"] == str(keep)
        )
    assert cell["n_done"] == "1" and cell["n_damaged"] == "1"
    assert float(cell["phi_j_L_mean"]) == pytest.approx(float(seed0["phi_j_L"]), abs=1e-12)  # the intact seed alone


def test_report_reads_the_store_attributes_and_each_run_record_once(study, tmp_path, monkeypatch):
    """One store object for the whole report (sweeps.store.StudyStore): the store's attributes
    (zarr.json) and every run's status.json are read once, however many tables and figures use them."""
    from collections import Counter

    path, the_spec = study
    reads = Counter()
    read_info, load_status = store.template.read_store_info, store.records.load_status

    def counted_info(where):
        reads["zarr.json"] += 1
        return read_info(where)

    def counted_status(where, run_id):
        reads[run_id] += 1
        return load_status(where, run_id)

    monkeypatch.setattr(store.template, "read_store_info", counted_info)
    monkeypatch.setattr(store.records, "load_status", counted_status)
    write_report(path, tmp_path / "report")
    run_ids = [p.run_id for p in the_spec.points()]
    assert reads["zarr.json"] == 1
    assert {rid: reads[rid] for rid in run_ids} == {rid: 1 for rid in run_ids}
