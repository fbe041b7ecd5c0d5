"""sweeps.reductions on synthetic Datasets: phi_J per run and over seeds, X*_S, the Q~l table rules."""

import json
import math

import numpy as np
import pytest
import xarray as xr

from sweeps import reductions as R

N = 1000
PHI = np.round(np.arange(150, 226) * 0.004, 10)  # 0.600 ... 0.900
WIDTH = 0.003


def step(phi, at, height):
    return 0.5 * height * (1.0 + np.tanh((phi - at) / WIDTH))


def synthetic_study(transitions, deltas=(0.15,), x_values=(0.1, 0.4), seeds=3, status=None):
    """A Dataset shaped like open_results; transitions[(delta, x_s, seed)] = (phi_J^L, phi_J^S) of tanh steps.

    n_L rises by 90 % of the large share at phi_J^L, n_S by 90 % of the small share at phi_J^S.
    """
    shape = (len(deltas), len(x_values), seeds, 2, PHI.size)
    n_l, n_s = np.full(shape, np.nan), np.full(shape, np.nan)
    q = {name: np.full(shape, np.nan) for name in ("q_LL6", "q_SS6", "q_LS6", "q_LS8", "q_SL3", "q_SL8", "q_all6")}
    for i, d in enumerate(deltas):
        for j, x in enumerate(x_values):
            share_l, share_s = R.species_shares(N, d, x)
            for k in range(seeds):
                if (d, x, k) not in transitions:
                    continue
                at_l, at_s = transitions[(d, x, k)]
                n_l[i, j, k, 1] = step(PHI, at_l, 0.9 * share_l)
                n_s[i, j, k, 1] = step(PHI, at_s, 0.9 * share_s)
                for offset, name in enumerate(q):
                    q[name][i, j, k, 1] = PHI + offset  # Q~ = phi + offset: the sampled value names the sample
    dims = ("delta", "x_s", "seed", "branch", "phi")
    ds = xr.Dataset({"n_L": (dims, n_l), "n_S": (dims, n_s), **{k: (dims, v) for k, v in q.items()}},
                    coords={"delta": list(deltas), "x_s": list(x_values), "seed": np.arange(seeds),
                            "branch": ["load", "unload"], "phi": PHI})
    ds.attrs["run_params"] = json.dumps({"n": N})
    if status is not None:
        ds = ds.assign_coords(status=(("delta", "x_s", "seed"), np.asarray(status, dtype=str)))
    return ds


def test_seed_statistics_mean_sample_std_and_count():
    values = xr.DataArray([[1.0, 2.0, 3.0, np.nan], [5.0, np.nan, np.nan, np.nan], [np.nan] * 4], dims=("cell", "seed"))
    stats = R.seed_statistics(values)
    np.testing.assert_allclose(stats["mean"].values[:2], [2.0, 5.0])
    assert stats["std"].values[0] == pytest.approx(1.0)  # sample std (ddof = 1) of 1, 2, 3
    assert np.isnan(stats["std"].values[1])  # one seed: no spread
    assert np.isnan(stats["mean"].values[2]) and stats["count"].values.tolist() == [3, 1, 0]  # nothing: NaN, never 0
    masked = R.seed_statistics(values, valid=xr.DataArray([[True, False, True, True]] * 3, dims=("cell", "seed")))
    assert masked["mean"].values[0] == pytest.approx(2.0) and masked["std"].values[0] == pytest.approx(math.sqrt(2.0))
    assert stats["count"].dtype == np.int64


def test_jamming_lines_find_the_planted_transitions_and_seed_statistics():
    rng = np.random.default_rng(3)
    transitions = {}
    for k in range(4):
        transitions[(0.15, 0.1, k)] = (0.70 + 0.01 * rng.random(), 0.85 + 0.01 * rng.random())  # two transitions
        transitions[(0.15, 0.4, k)] = (0.78 + 0.01 * rng.random(),) * 2  # one
    status = [[["done", "done", "done", "failed"], ["done", "done", "missing", "done"]]]
    ds = synthetic_study(transitions, seeds=4, status=status)
    jam = R.jamming_lines(ds)
    for (d, x, k), (at_l, at_s) in transitions.items():
        run = jam.sel(delta=d, x_s=x, seed=k)
        if status[0][[0.1, 0.4].index(x)][k] != "done":
            assert not run.done and np.isnan(run.phi_j_L) and np.isnan(run.phi_j)
            continue
        # the planted tanh steps are found to well below the grid spacing 0.004
        assert abs(float(run.phi_j_L) - at_l) < 0.001 and abs(float(run.phi_j_S) - at_s) < 0.001
        assert bool(run.two_transitions) == (x == 0.1)
        # the first (or only) transition and the second one
        assert abs(float(run.phi_j) - min(at_l, at_s)) < 0.001
        if x == 0.1:
            assert abs(float(run.phi_j_2) - at_s) < 0.001
        else:
            assert np.isnan(float(run.phi_j_2))
    cell = jam.sel(delta=0.15, x_s=0.1)
    done_values = cell.phi_j_S.values[:3]  # seed 3 failed
    assert float(cell.phi_j_S_mean) == pytest.approx(done_values.mean())
    assert float(cell.phi_j_S_std) == pytest.approx(done_values.std(ddof=1))
    assert int(cell.phi_j_S_count) == 3 and int(cell.n_done) == 3 and int(cell.n_failed) == 1
    assert float(cell.phi_j_mean) == pytest.approx(cell.phi_j_L.values[:3].mean())  # the first transition
    assert float(cell.phi_j_2_mean) == pytest.approx(done_values.mean())
    assert float(cell.two_fraction) == 1.0 and bool(cell.two_transitions_cell)
    single = jam.sel(delta=0.15, x_s=0.4)
    assert float(single.two_fraction) == 0.0 and int(single.phi_j_2_count) == 0 and int(single.n_done) == 3
    both = np.stack([single.phi_j_L.values, single.phi_j_S.values])[:, [0, 1, 3]]
    assert float(single.phi_j_mean) == pytest.approx(both.mean(axis=0).mean())


def test_a_cell_without_done_runs_is_nan_not_zero():
    ds = synthetic_study({(0.15, 0.1, 0): (0.7, 0.85)}, seeds=2, status=[[["done", "failed"], ["missing", "missing"]]])
    jam = R.jamming_lines(ds)
    empty = jam.sel(delta=0.15, x_s=0.4)
    assert int(empty.n_done) == 0 and int(empty.phi_j_L_count) == 0
    for name in ("phi_j_L_mean", "phi_j_S_mean", "phi_j_mean", "phi_j_L_std", "two_fraction"):
        assert np.isnan(float(empty[name])), name
    cell = jam.sel(delta=0.15, x_s=0.1)
    assert int(cell.phi_j_L_count) == 1 and np.isnan(float(cell.phi_j_L_std))


def _jam_cells(x_values, two, gap, n_done=None):
    coords = {"delta": [0.15], "x_s": list(x_values)}
    n_done = np.ones(len(x_values), int) if n_done is None else np.asarray(n_done)
    return xr.Dataset({"n_done": (("delta", "x_s"), n_done[None]),
                       "two_transitions_cell": (("delta", "x_s"), np.asarray(two)[None]),
                       "gap_mean": (("delta", "x_s"), np.asarray(gap, float)[None])}, coords=coords)


def test_x_star_where_the_gap_closes():
    x = [0.05, 0.1, 0.2, 0.3, 0.4]
    gap = [np.nan, 0.10, 0.05, -0.004, 0.001]
    x_star, x_grid, x_end = R.meeting_points(_jam_cells(x, [False, True, True, False, False], gap))
    # the line through (0.2, 0.05) and (0.3, -0.004) crosses zero at X_S = 0.29259
    assert x_star[0] == pytest.approx(0.29259, abs=1e-5) and x_grid[0] == 0.3
    assert x_end[0] == 0.1  # the second line ends at 0.1: no two transitions at 0.05
    # only one species found at the first single-transition cell: the gap there counts as closed
    x_star, _, _ = R.meeting_points(_jam_cells(x, [False, True, True, False, False], [np.nan, 0.1, 0.05, np.nan, 0.0]))
    assert x_star[0] == pytest.approx(0.3)
    # a missing cell is skipped: the next done cell closes the line
    gap_later = [np.nan, 0.10, 0.05, np.nan, -0.001]
    cells = _jam_cells(x, [False, True, True, False, False], gap_later, n_done=[1, 1, 1, 0, 1])
    x_star, x_grid, _ = R.meeting_points(cells)
    # the line through (0.2, 0.05) and (0.4, -0.001) crosses zero at X_S = 0.39608
    assert x_grid[0] == 0.4 and x_star[0] == pytest.approx(0.39608, abs=1e-5)
    # a gap that has not closed by the next cell (noise) is clipped to that cell
    cells = _jam_cells(x, [False, True, True, False, False], [np.nan, 0.1, 0.05, 0.049, 0.0])
    assert R.meeting_points(cells)[0][0] == pytest.approx(0.3)
    # never two transitions (delta = 0.73), or two up to the largest X_S, or from the lowest X_S: not determinable
    assert np.isnan(R.meeting_points(_jam_cells(x, [False] * 5, [0.0] * 5))[0][0])
    assert np.isnan(R.meeting_points(_jam_cells(x, [False, True, True, True, True], [0.0, 0.1, 0.1, 0.1, 0.1]))[0][0])
    assert np.isnan(R.meeting_points(_jam_cells(x, [True, True, False, False, False], [0.1, 0.1, 0.0, 0.0, 0.0]))[2][0])


def test_x_star_from_jamming_lines_on_synthetic_study():
    """Planted gaps phi_J^S - phi_J^L on the line g(X_S) = 0.04 - 0.46 (X_S - 0.2) between
    X_S = 0.2 (two transitions) and 0.3 (one: |g| = 0.006 < 3 dphi): the lines meet where
    g = 0, at X_S = 0.2 + 0.04 / 0.46 = 0.28696."""
    transitions = {(0.15, 0.1, 0): (0.70, 0.786), (0.15, 0.2, 0): (0.75, 0.79), (0.15, 0.3, 0): (0.79, 0.784)}
    jam = R.jamming_lines(synthetic_study(transitions, x_values=(0.1, 0.2, 0.3), seeds=1))
    assert list(jam.two_transitions_cell.values[0]) == [True, True, False]
    assert float(jam.x_star.sel(delta=0.15)) == pytest.approx(0.2 + 0.04 / 0.46, abs=1e-4)
    assert float(jam.x_star_grid.sel(delta=0.15)) == 0.3 and np.isnan(float(jam.x_s_end.sel(delta=0.15)))


def test_mixed_ell_rule():
    assert R.mixed_ells(0.73) == (8, 8) and R.mixed_ells(0.5) == (8, 8) and R.mixed_ells(1.0) == (8, 8)
    assert R.mixed_ells(0.15) == (6, 3) and R.mixed_ells(0.29) == (6, 3) and R.mixed_ells(0.22) == (6, 3)
    assert R.MIXED_ELL_THRESHOLD == pytest.approx(0.5 * ((3**0.5 - 1) + (3**0.5 - 1) / (2 * 3**0.5)))
    assert R.mixed_ells(R.MIXED_ELL_THRESHOLD) == (8, 8) and R.mixed_ells(R.MIXED_ELL_THRESHOLD - 1e-9) == (6, 3)
    assert R.paper_q_variables(0.15) == {"LL": "q_LL6", "SS": "q_SS6", "LS": "q_LS6", "SL": "q_SL3"}


def test_q_tilde_sampled_on_the_jammed_side_of_phi_j_with_the_paper_ells():
    transitions = {(0.15, 0.1, 0): (0.7011, 0.8533), (0.73, 0.1, 0): (0.6493, 0.6493)}
    ds = synthetic_study(transitions, deltas=(0.15, 0.73), x_values=(0.1,), seeds=1)
    jam = R.jamming_lines(ds)
    q = R.q_tilde_at_jamming(ds, jam)
    for d in (0.15, 0.73):
        run = jam.sel(delta=d, x_s=0.1, seed=0)
        for at, target in (("phi_j", float(run.phi_j)), ("phi_j_2", float(run.phi_j_2))):
            got = q.sel(delta=d, x_s=0.1, seed=0, at=at)
            if not math.isfinite(target):
                assert d == 0.73 and np.isnan(float(got.phi_sampled)) and np.isnan(float(got.q_LL6))
                continue
            expected = PHI[PHI >= target - 1e-9].min()
            assert float(got.phi_sampled) == pytest.approx(expected) and expected - target < 0.004
            assert float(got.q_LL6) == pytest.approx(expected)  # q_LL6 = phi + 0
    # the paper's columns: LS 6 / SL 3 at delta = 0.15 (offsets 2 and 4), LS 8 / SL 8 at 0.73 (offsets 3 and 5)
    at_j = q.sel(x_s=0.1, seed=0, at="phi_j")
    sampled = at_j.phi_sampled.values
    np.testing.assert_allclose(at_j.q_paper_LS.values - sampled, [2.0, 3.0])
    np.testing.assert_allclose(at_j.q_paper_SL.values - sampled, [4.0, 5.0])
    assert list(q.ell_LS.values) == [6, 8] and list(q.ell_SL.values) == [3, 8]
    assert set(R.q_variables(ds)) <= set(q.data_vars)


def test_sub_grid_phi_j_from_fine_samples():
    transitions = {(0.73, 0.1, 0): (0.6513, 0.6513)}
    ds = synthetic_study(transitions, deltas=(0.73,), x_values=(0.1,), seeds=1)
    share_l, share_s = R.species_shares(N, 0.73, 0.1)
    fine_phi = np.round(np.arange(0.70, 0.60, -0.0005), 10)
    jump = 0.65137
    fine = xr.Dataset({"n_L": ("sample", np.where(fine_phi > jump, 0.9 * share_l, 0.0)),
                       "n_S": ("sample", np.where(fine_phi > jump, 0.9 * share_s, 0.0))},
                      coords={"phi": ("sample", fine_phi)})
    fine.attrs["resolution"] = 0.0005
    jam = R.jamming_lines(ds, fine={(0.73, 0.1, 0): fine})
    run = jam.sel(delta=0.73, x_s=0.1, seed=0)
    assert abs(float(run.phi_j_L_fine) - jump) <= 0.00025 and abs(float(run.phi_j_S_fine) - jump) <= 0.00025
    assert float(run.fine_resolution) == 0.0005
    assert float(jam.phi_j_L_fine_mean.sel(delta=0.73, x_s=0.1)) == float(run.phi_j_L_fine)
    assert "phi_j_L_fine" not in R.jamming_lines(ds)  # without fine data the column is absent


def test_derivative_and_bulk_modulus_curves():
    ds = synthetic_study({(0.15, 0.1, 0): (0.7, 0.85)}, seeds=2)
    ds["pressure"] = ds["n_L"] * 0.0 + (ds.phi - 0.7).clip(min=0) ** 2
    k = R.bulk_modulus(ds).sel(delta=0.15, x_s=0.1, seed=0)
    inside = (PHI > 0.72) & (PHI < 0.89)
    np.testing.assert_allclose(k.values[inside], PHI[inside] * 2 * (PHI[inside] - 0.7), rtol=1e-9)
    assert np.isnan(R.bulk_modulus(ds).sel(delta=0.15, x_s=0.1, seed=1).values).all()  # seed 1 never ran
    d = R.unloading_derivative(ds, "n_L").sel(delta=0.15, x_s=0.1, seed=0)
    assert PHI[int(np.nanargmax(d.values))] == pytest.approx(0.7, abs=0.004)


def test_writing_reductions_swaps_a_pointer_and_a_reader_always_finds_a_whole_version(tmp_path):
    """A reader polling during 15 rewrites always opens a complete version, never none."""
    import threading

    import xarray as xr

    from sweeps import reductions

    (tmp_path / "s.zarr").mkdir()
    store_path = tmp_path / "s.zarr"

    def version(k):
        return xr.Dataset({"v": ("x", np.full(50, float(k)))}, coords={"x": np.arange(50)})

    reductions.write_reductions(store_path, {"jamming": version(0)})
    seen, errors, stop = [], [], threading.Event()

    def reader():
        while not stop.is_set():
            try:
                values = reductions.open_reductions(store_path, "jamming").v.values
                assert (values == values[0]).all() and values.size == 50
                seen.append(values[0])
            except Exception as err:  # noqa: BLE001 - any failure to read a whole version is the defect
                errors.append(repr(err))

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        for k in range(1, 16):
            reductions.write_reductions(store_path, {"jamming": version(k)})
    finally:
        stop.set()
        thread.join()
    assert errors == [] and len(seen) > 0 and sorted(seen) == seen
    assert reductions.open_reductions(store_path, "jamming").v.values[0] == 15
    current = reductions.reductions_path(store_path, "jamming")
    assert current.name.startswith("jamming.") and current.name.endswith(".zarr")
    assert len(list((store_path / "reductions").glob("jamming.*.zarr"))) == 2  # the current and the one it replaced


def test_every_reductions_array_is_checksummed_and_plain_xarray_refuses_a_flipped_byte(tmp_path):
    """The reductions carry the store's crc32c codec (sweeps.store.codecs) on every array, the
    string coordinate included: a same-size change to one chunk is refused by xarray.open_zarr."""
    import zarr

    store_path = tmp_path / "s.zarr"
    store_path.mkdir()
    jam = R.jamming_lines(synthetic_study({(0.15, 0.1, 0): (0.66, 0.70), (0.15, 0.4, 0): (0.65, 0.65)}, seeds=1))
    target = R.write_reductions(store_path, {"jamming": jam})["jamming"]
    group = zarr.open_group(str(target), mode="r")
    names = [name for name, _ in group.arrays()]
    assert names and all(type(group[name].compressors[-1]).__name__ == "Crc32cCodec" for name in names)
    ds = xr.open_zarr(str(target), consolidated=False)
    name = next(n for n in ds.data_vars if ds[n].dtype == np.float64 and np.isfinite(ds[n].values).any())
    chunk = next(p for p in (target / name).rglob("*") if p.is_file() and p.name != "zarr.json")
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x01
    chunk.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum"):
        xr.open_zarr(str(target), consolidated=False).load()
