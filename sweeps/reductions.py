"""Reductions over a study: jamming lines, X*_S and partial Q~l at phi_J (paper sections 3-5).

Every function here takes an xarray Dataset shaped like `sweeps.open_results` returns
(dims delta, x_s, seed, branch, phi; optional per-run coordinate `status`) and returns a
labelled Dataset; the store is touched only by `write_reductions` / `open_reductions`.

Rules (the report quotes them):

phi_J per run
    `granjam.analysis.jamming.find_phi_j` on the unloading branch with
    share_large = max(N_L, 1)/N and share_small = max(N_S, 1)/N from
    `granjam.params.particle_counts(n, delta, x_s)` and the particle number n (the rules
    of granjam.analysis.jamming, stated there once). phi_j ("the" jamming density, first
    on compression) is the lower of phi_J^L, phi_J^S when the run shows two transitions,
    else the mean of those found; phi_j_2 (the second transition, phi_J^S in every case
    of the paper) is the higher one, NaN for a single transition.
    Sub-grid values (phi_j_L_fine, phi_j_S_fine): `jamming.sharpest_step` of the run's
    fine unloading samples within two grid steps of the grid value, when fine data exist.

Seed statistics
    Over the seeds of a (delta, x_s) cell whose run is done and whose transition was found:
    mean, sample standard deviation (ddof = 1; NaN with fewer than two seeds) and count.
    A cell without any done run has count 0 and NaN values: the report shows it as
    missing, never as zero.

Two transitions per cell
    two_fraction = runs showing two transitions / done runs; the cell counts as showing
    two transitions when two_fraction > 1/2.

X*_S per delta ("where the lines meet")
    Along increasing X_S take the last cell with two transitions (x_a) and the next done
    cell (x_b), which shows one. With the seed-mean gap g = phi_J^S - phi_J^L at both
    (g_b = 0 when only one species' transition is found at x_b), X*_S is where the linear
    interpolation of g crosses zero, x_a + (x_b - x_a) g_a / (g_a - g_b), clipped to
    [x_a, x_b]; x_b itself when g_b >= g_a. x_star_grid = x_b. NaN when no cell shows two
    transitions (e.g. delta = 0.73) or when the largest X_S still shows two.
    x_s_end (the paper's X°_S, end point of the second line): the lowest X_S of the run
    of two-transition cells ending at x_a, NaN when that run starts at the lowest X_S
    sampled (the end point then lies below the grid).

Partial Q~l at phi_J
    The unloading sample at the lowest grid phi at or above phi_J (the jammed side of the
    step, where the contact network exists), per run, for phi_j and phi_j_2, for every
    stored q_<config><l> series. The paper's columns: LL and SS at l = 6; LS and SL at
    the degrees of the densest mixed lattice (paper section 5.2, Fig. 12): l = 8, 8
    (cubic, CsCl-like, ideal at delta = sqrt(3) - 1 = 0.732) or LS 6, SL 3 (triangular /
    hexagonal, ideal at delta = (sqrt(3) - 1)/(2 sqrt(3)) = 0.211), whichever ideal size
    ratio is nearer to delta: 8/8 for delta >= 0.4717 (their midpoint), 6/3 below. So
    delta >= 0.5 gives 8/8 and delta < 0.3 gives 6/3, as in the paper.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from granjam.analysis import jamming as _jamming
from granjam.analysis.jamming import bulk_modulus as _bulk_modulus
from granjam.analysis.jamming import find_phi_j, finite_run, five_point_derivative, sharpest_step
from granjam.params import particle_counts
from sweeps.attributes import describe_reduction
from sweeps.store import write_json_atomic, zarr_encoding

CELL_DIMS = ("delta", "x_s", "seed")

#: ideal size ratios of the densest mixed lattices (paper section 5.2)
CUBIC_DELTA = math.sqrt(3.0) - 1.0
TRIANGULAR_DELTA = (math.sqrt(3.0) - 1.0) / (2.0 * math.sqrt(3.0))
#: at and above this delta LS/SL use l = 8/8, below it 6/3
MIXED_ELL_THRESHOLD = 0.5 * (CUBIC_DELTA + TRIANGULAR_DELTA)

#: sampling points of the Q~l table
AT = ("phi_j", "phi_j_2")

#: per-run phi_J quantities that get seed statistics
JAMMING_STATS = ("phi_j_L", "phi_j_S", "phi_j", "phi_j_2", "gap")
FINE_STATS = ("phi_j_L_fine", "phi_j_S_fine")

REDUCTIONS_DIR = "reductions"


def mixed_ells(delta: float) -> tuple[int, int]:
    """(l for LS, l for SL) of the paper's partial Q~l table at size ratio delta (module rule)."""
    return (8, 8) if delta >= MIXED_ELL_THRESHOLD else (6, 3)


def paper_q_variables(delta: float) -> dict[str, str]:
    """{config: stored series name} of the paper's partial Q~l columns at this delta."""
    ell_ls, ell_sl = mixed_ells(delta)
    return {"LL": "q_LL6", "SS": "q_SS6", "LS": f"q_LS{ell_ls}", "SL": f"q_SL{ell_sl}"}


def species_shares(n: int, delta: float, x_s: float) -> tuple[float, float]:
    """(N_L/N, N_S/N) with counts max(count, 1), as find_phi_j expects."""
    n_large, n_small = particle_counts(int(n), float(delta), float(x_s))
    return max(n_large, 1) / n, max(n_small, 1) / n


def q_variables(ds: xr.Dataset) -> list[str]:
    """Stored partial Q~l series (q_<config><l>), in the order of the store."""
    return [v for v in ds.data_vars if v.startswith("q_") and v[-1].isdigit()]


def particle_number(ds: xr.Dataset, n: int | None = None) -> int:
    """N of the study: `n`, or from the Dataset's run_params attribute (open_results sets it)."""
    if n is not None:
        return int(n)
    params = ds.attrs.get("run_params")
    if isinstance(params, str):
        params = json.loads(params)
    if not params or "n" not in params:
        raise ValueError("n: pass the particle number (the Dataset has no run_params attribute with 'n')")
    return int(params["n"])


def done_mask(ds: xr.Dataset) -> xr.DataArray:
    """(delta, x_s, seed) bool: the run is done (status coordinate), else it has any finite n_L."""
    if "status" in ds.coords:
        return ds["status"] == "done"
    return np.isfinite(ds["n_L"]).any(("branch", "phi"))


def failed_mask(ds: xr.Dataset, status: str = "failed") -> xr.DataArray:
    """(delta, x_s, seed) bool: the run's status is `status` ("failed", or "damaged": done but a file it wrote is
    lost)."""
    if "status" in ds.coords:
        return ds["status"] == status
    return xr.zeros_like(done_mask(ds))


def seed_statistics(values: xr.DataArray, valid: xr.DataArray | None = None) -> xr.Dataset:
    """mean, std (ddof = 1, NaN below two seeds) and count of `values` over dim "seed".

    values : any DataArray with a "seed" dim; valid : bool mask of the same dims (default:
    finite values). Entries with count 0 are NaN, never 0.
    """
    ok = np.isfinite(values)
    if valid is not None:
        ok = ok & valid
    picked = values.where(ok)
    count = ok.sum("seed")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        mean = picked.mean("seed", skipna=True)
        std = picked.std("seed", ddof=1, skipna=True)
    return xr.Dataset({"mean": mean.where(count >= 1), "std": std.where(count >= 2), "count": count.astype(np.int64)})


def _cells(ds):
    for i, delta in enumerate(ds["delta"].values):
        for j, x_s in enumerate(ds["x_s"].values):
            for k, seed in enumerate(ds["seed"].values):
                yield (i, j, k), (float(delta), float(x_s), int(seed))


def jamming_lines(ds: xr.Dataset, n: int | None = None, fine: dict | None = None, **find_kwargs) -> xr.Dataset:
    """phi_J^L, phi_J^S per run, their seed statistics per (delta, x_s) and X*_S per delta.

    ds : Dataset with n_L, n_S over (delta, x_s, seed, branch, phi) (sweeps.open_results);
    n : particle number (default: ds.attrs["run_params"]); fine : optional
    {(delta, x_s, seed): Dataset} of fine unloading samples (phi, n_L, n_S over "sample")
    for the sub-grid columns; find_kwargs go to find_phi_j. Rules: module docstring.

    Returns a Dataset with per-run variables over (delta, x_s, seed): done, failed,
    phi_j_L, phi_j_S, found_L, found_S, two_transitions, phi_j, phi_j_2, gap (and
    phi_j_L_fine, phi_j_S_fine with fine data); per-cell variables over (delta, x_s):
    n_runs, n_done, n_failed, n_damaged, two_fraction, two_transitions_cell and <q>_mean, <q>_std,
    <q>_count for q in phi_j_L, phi_j_S, phi_j, phi_j_2, gap; per delta: x_star,
    x_star_grid, x_s_end.
    """
    n = particle_number(ds, n)
    unload = ds[["n_L", "n_S"]].sel(branch="unload").load()
    phi = unload["phi"].values.astype(np.float64)
    shape = tuple(ds.sizes[d] for d in CELL_DIMS)
    done = done_mask(ds).transpose(*CELL_DIMS).values.astype(bool)
    failed = failed_mask(ds).transpose(*CELL_DIMS).values.astype(bool)
    damaged = failed_mask(ds, "damaged").transpose(*CELL_DIMS).values.astype(bool)
    out = {name: np.full(shape, np.nan) for name in ("phi_j_L", "phi_j_S", "phi_j", "phi_j_2", "gap", "resolution")}
    flags = {name: np.zeros(shape, bool) for name in ("found_L", "found_S", "two_transitions")}
    fine_out = {name: np.full(shape, np.nan) for name in FINE_STATS + ("fine_resolution",)}
    reasons = {}
    n_l = unload["n_L"].transpose(*CELL_DIMS, "phi").values
    n_s = unload["n_S"].transpose(*CELL_DIMS, "phi").values
    for cell, (delta, x_s, seed) in _cells(ds):
        if not done[cell]:
            continue
        share_l, share_s = species_shares(n, delta, x_s)
        if finite_run(phi, n_l[cell], n_s[cell]) is None:
            reasons[(delta, x_s, seed)] = ("fewer than 5 finite samples", "fewer than 5 finite samples")
            continue
        jam = find_phi_j(phi, n_l[cell], n_s[cell], share_large=share_l, share_small=share_s, n=n, **find_kwargs)
        out["phi_j_L"][cell], out["phi_j_S"][cell] = jam.phi_j_L, jam.phi_j_S
        out["resolution"][cell] = jam.resolution
        flags["found_L"][cell], flags["found_S"][cell] = jam.found_L, jam.found_S
        flags["two_transitions"][cell] = jam.two_transitions
        found = [v for v, ok in ((jam.phi_j_L, jam.found_L), (jam.phi_j_S, jam.found_S)) if ok]
        if jam.two_transitions:
            out["phi_j"][cell], out["phi_j_2"][cell] = min(found), max(found)
        elif found:
            out["phi_j"][cell] = float(np.mean(found))
        if jam.found_L and jam.found_S:
            out["gap"][cell] = jam.phi_j_S - jam.phi_j_L
        if jam.reason_L or jam.reason_S:
            reasons[(delta, x_s, seed)] = (jam.reason_L, jam.reason_S)
        sample = None if fine is None else fine.get((delta, x_s, seed))
        if sample is not None and sample.sizes.get("sample", 0) >= 2:
            step = float(np.nanmedian(np.abs(np.diff(phi)))) if phi.size > 1 else math.nan
            fine_phi = np.asarray(sample["phi"].values, np.float64)
            for name, var, share, grid_value, ok in (("phi_j_L_fine", "n_L", share_l, jam.phi_j_L, jam.found_L),
                                                     ("phi_j_S_fine", "n_S", share_s, jam.phi_j_S, jam.found_S)):
                if ok:
                    curve = np.asarray(sample[var].values, np.float64) / share
                    fine_out[name][cell], _ = sharpest_step(fine_phi, curve, around=grid_value, window=2.0 * step)
            fine_out["fine_resolution"][cell] = float(sample.attrs.get("resolution", math.nan))

    coords = {d: ds[d].values for d in CELL_DIMS}
    run = {name: (CELL_DIMS, values) for name, values in {**out, **flags}.items()}
    run["done"] = (CELL_DIMS, done)
    run["failed"] = (CELL_DIMS, failed)
    run["damaged"] = (CELL_DIMS, damaged)  # never in a mean: only done runs are
    has_fine = fine is not None and any(np.isfinite(v).any() for v in fine_out.values())
    if has_fine:
        run.update({name: (CELL_DIMS, values) for name, values in fine_out.items()})
    result = xr.Dataset(run, coords=coords)
    if "run_id" in ds.coords:  # runs of the store's spec(s) in each cell (the grid may be sparse)
        n_runs = (ds["run_id"] != "").sum("seed").transpose("delta", "x_s").astype(np.int64)
        n_runs.attrs = {}  # the comparison keeps run_id's attributes, which do not describe a count
        result["n_runs"] = n_runs
    else:
        result["n_runs"] = xr.full_like(result["done"], True).sum("seed").astype(np.int64)
    result["n_done"] = result["done"].sum("seed").astype(np.int64)
    result["n_failed"] = result["failed"].sum("seed").astype(np.int64)
    result["n_damaged"] = result["damaged"].sum("seed").astype(np.int64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=RuntimeWarning)
        two = result["two_transitions"].where(result["done"]).sum("seed")
        result["two_fraction"] = (two / result["n_done"]).where(result["n_done"] > 0)
    result["two_transitions_cell"] = result["two_fraction"] > 0.5
    found = {"phi_j_L": result["found_L"], "phi_j_S": result["found_S"]}
    for name in JAMMING_STATS + (FINE_STATS if has_fine else ()):
        stats = seed_statistics(result[name], result["done"] & found.get(name.removesuffix("_fine"), result["done"]))
        for key in ("mean", "std", "count"):
            result[f"{name}_{key}"] = stats[key]
    x_star, x_grid, x_end = meeting_points(result)
    result["x_star"] = xr.DataArray(x_star, dims=("delta",), coords={"delta": coords["delta"]})
    result["x_star_grid"] = xr.DataArray(x_grid, dims=("delta",), coords={"delta": coords["delta"]})
    result["x_s_end"] = xr.DataArray(x_end, dims=("delta",), coords={"delta": coords["delta"]})
    result.attrs.update({
        "n": n, "rules": __doc__.split("Rules (the report quotes them):", 1)[-1].strip()
        + "\n\nphi_J detection (granjam.analysis.jamming):\n\n" + _jamming.__doc__.strip(),
        "reasons": json.dumps({f"{d:g},{x:g},{s}": list(r) for (d, x, s), r in reasons.items()}),
        "find_kwargs": json.dumps(find_kwargs, sort_keys=True),
    })
    _describe(result)
    return result


def meeting_points(jam: xr.Dataset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x_star, x_star_grid, x_s_end) per delta from a jamming_lines Dataset (module rule)."""
    x_values = jam["x_s"].values.astype(np.float64)
    order = np.argsort(x_values)
    n_delta = jam.sizes["delta"]
    x_star, x_grid, x_end = (np.full(n_delta, np.nan) for _ in range(3))
    for i in range(n_delta):
        cell = jam.isel(delta=i)
        n_done = cell["n_done"].values[order]
        two = cell["two_transitions_cell"].values[order] & (n_done > 0)
        gap = cell["gap_mean"].values[order]
        xs = x_values[order]
        done_idx = np.flatnonzero(n_done > 0)
        two_idx = np.flatnonzero(two)
        if two_idx.size == 0:
            continue
        a = int(two_idx[-1])
        later = done_idx[done_idx > a]
        # end point of the second line: the first cell of the run of two-transition cells ending at a
        start = a
        for b in done_idx[done_idx < a][::-1]:
            if not two[b]:
                break
            start = int(b)
        if (done_idx < start).any():
            x_end[i] = xs[start]
        if later.size == 0:
            continue
        b = int(later[0])
        x_grid[i] = xs[b]
        g_a = gap[a]
        g_b = gap[b] if np.isfinite(gap[b]) else 0.0
        if np.isfinite(g_a) and g_a > g_b:
            x_star[i] = float(np.clip(xs[a] + (xs[b] - xs[a]) * g_a / (g_a - g_b), xs[a], xs[b]))
        else:
            x_star[i] = xs[b]
    return x_star, x_grid, x_end


def _describe(jam: xr.Dataset) -> None:
    text = {
        "phi_j_L": "jamming density of the large particles, peak of dn_L/dphi on unloading",
        "phi_j_S": "jamming density of the small particles, peak of dn_S/dphi on unloading",
        "phi_j": "first (or only) jamming density",
        "phi_j_2": "second jamming density (two transitions only)",
        "gap": "phi_j_S - phi_j_L (both found)",
        "two_transitions": "the run shows two separate transitions",
        "x_star": "X*_S where the phi_J^L and phi_J^S lines meet (interpolated)",
        "x_star_grid": "lowest sampled X_S above the last two-transition cell",
        "x_s_end": "lowest X_S of the second transition line (paper X°_S)",
    }
    for name, description in text.items():
        if name in jam:
            jam[name].attrs["description"] = description


def sample_index_at_or_above(phi: np.ndarray, values: np.ndarray, target: float) -> int:
    """Index of the lowest grid phi >= target (1e-9 slack) with a finite value; -1 if none."""
    if not math.isfinite(target):
        return -1
    ok = np.flatnonzero((phi >= target - 1e-9) & np.isfinite(values))
    return int(ok[np.argmin(phi[ok])]) if ok.size else -1


def q_tilde_at_jamming(ds: xr.Dataset, jam: xr.Dataset) -> xr.Dataset:
    """Partial Q~l per run at phi_j and phi_j_2 (dim "at"), for every stored q series.

    Also phi_sampled (the grid phi used), the paper's four columns q_paper_LL, q_paper_SS,
    q_paper_LS, q_paper_SL with their degrees ell_LS, ell_SL per delta, and seed
    statistics <name>_mean / _std / _count over (delta, x_s, at). Rule: module docstring.
    """
    names = q_variables(ds)
    unload = ds[names].sel(branch="unload").load()
    phi = unload["phi"].values.astype(np.float64)
    shape = tuple(ds.sizes[d] for d in CELL_DIMS) + (len(AT),)
    data = {name: np.full(shape, np.nan) for name in names}
    sampled = np.full(shape, np.nan)
    arrays = {name: unload[name].transpose(*CELL_DIMS, "phi").values for name in names}
    reference = arrays.get("q_all6", arrays[names[0]]) if names else None
    targets = np.stack([jam["phi_j"].transpose(*CELL_DIMS).values, jam["phi_j_2"].transpose(*CELL_DIMS).values],
                       axis=-1)
    for cell, _ in _cells(ds):
        for a in range(len(AT)):
            k = sample_index_at_or_above(phi, reference[cell], targets[cell + (a,)])
            if k < 0:
                continue
            sampled[cell + (a,)] = phi[k]
            for name in names:
                data[name][cell + (a,)] = arrays[name][cell + (k,)]
    dims = CELL_DIMS + ("at",)
    coords = {d: ds[d].values for d in CELL_DIMS}
    coords["at"] = list(AT)
    out = xr.Dataset({name: (dims, values) for name, values in data.items()}, coords=coords)
    out["phi_sampled"] = (dims, sampled)
    deltas = ds["delta"].values
    ells = np.array([mixed_ells(float(d)) for d in deltas], dtype=np.int64).reshape(-1, 2)
    out["ell_LS"] = ("delta", ells[:, 0])
    out["ell_SL"] = ("delta", ells[:, 1])
    for config in ("LL", "SS", "LS", "SL"):
        column = np.full(shape, np.nan)
        for i, d in enumerate(deltas):
            name = paper_q_variables(float(d))[config]
            if name in data:
                column[i] = data[name][i]
        out[f"q_paper_{config}"] = (dims, column)
        out[f"q_paper_{config}"].attrs["description"] = f"partial Q~l of {config} at the paper's l (see ell_LS, ell_SL)"
    done = jam["done"]
    for name in names + [f"q_paper_{c}" for c in ("LL", "SS", "LS", "SL")] + ["phi_sampled"]:
        stats = seed_statistics(out[name], done)
        for key in ("mean", "std", "count"):
            out[f"{name}_{key}"] = stats[key]
    out.attrs["rule"] = ("unloading sample at the lowest grid phi >= phi_J; LL, SS at l = 6; LS/SL at l = 8/8 for "
                         f"delta >= {MIXED_ELL_THRESHOLD:.4f}, 6/3 below")
    return out


def unloading_derivative(ds: xr.Dataset, name: str) -> xr.DataArray:
    """d<name>/dphi per run on the unloading branch (five-point, over each finite run); NaN elsewhere."""
    values = ds[name].sel(branch="unload").transpose(*CELL_DIMS, "phi").load()
    phi = values["phi"].values.astype(np.float64)
    raw = values.values
    out = np.full(raw.shape, np.nan)
    for cell, _ in _cells(ds):
        sl = finite_run(phi, raw[cell])
        if sl is not None:
            out[cell + (sl,)] = five_point_derivative(phi[sl], raw[cell + (sl,)])
    return xr.DataArray(out, dims=values.dims, coords={d: values[d] for d in values.dims}, name=f"d{name}_dphi")


def bulk_modulus(ds: xr.Dataset) -> xr.DataArray:
    """Bulk modulus K = phi dP/dphi per run along the unloading branch (jamming.bulk_modulus)."""
    pressure = ds["pressure"].sel(branch="unload").transpose(*CELL_DIMS, "phi").load()
    phi = pressure["phi"].values.astype(np.float64)
    raw = pressure.values
    out = np.full(raw.shape, np.nan)
    for cell, _ in _cells(ds):
        out[cell] = _bulk_modulus(phi, raw[cell])
    return xr.DataArray(out, dims=pressure.dims, coords={d: pressure[d] for d in pressure.dims}, name="bulk_modulus")


def pointer_path(store_path, name: str) -> Path:
    """<store>/reductions/<name>.json: names the current version of reduction `name`."""
    return Path(store_path) / REDUCTIONS_DIR / f"{name}.json"


def reductions_path(store_path, name: str) -> Path:
    """The current version of reduction `name`: <store>/reductions/<name>.<token>.zarr as its
    pointer names it (outside the store's Zarr hierarchy, like runs/); <name>.zarr for a
    store written before versions."""
    folder = Path(store_path) / REDUCTIONS_DIR
    try:
        current = json.loads(pointer_path(store_path, name).read_text())["current"]
    except (OSError, ValueError, KeyError, TypeError):
        return folder / f"{name}.zarr"
    return folder / Path(current).name


def _zarr_ready(ds: xr.Dataset) -> xr.Dataset:
    """Drop string coordinates and attributes that are not JSON-friendly (zarr v3 has no string spec)."""
    drop = [c for c in ds.coords if ds[c].dtype.kind in "OUS" and c not in ("at", "branch")]
    out = ds.drop_vars(drop)
    if "at" in out.coords:
        out = out.assign_coords(at=np.arange(out.sizes["at"]))
        out.attrs["at"] = json.dumps(list(AT))
    return out


def write_reductions(store_path, datasets: dict[str, xr.Dataset]) -> dict[str, Path]:
    """Write each Dataset as a new version <store>/reductions/<name>.<token>.zarr and swap it in.

    The folder is outside the store's Zarr hierarchy (<store>/reductions has no zarr.json),
    so the store's root metadata, consolidated metadata and run data are never touched and
    `sweeps.open_results` is unaffected. The swap is one atomic replace of the pointer
    <name>.json, so a reader sees the old or the new version whole, never no target; the
    version it replaced is kept until the next write (a reader may be opening it), older
    ones are removed. Returns {name: path of the new version}.
    """
    folder = Path(store_path) / REDUCTIONS_DIR
    folder.mkdir(exist_ok=True)
    written = {}
    for name, ds in datasets.items():
        previous = reductions_path(store_path, name)
        target = folder / f"{name}.{uuid.uuid4().hex[:12]}.zarr"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ready = describe_reduction(_zarr_ready(ds))  # every array checksummed, as the store's (sweeps.store.codecs)
            encoding = zarr_encoding(ready.variables)
            ready.to_zarr(str(target), mode="w", zarr_format=3, consolidated=False, encoding=encoding)
        write_json_atomic(pointer_path(store_path, name), {"current": target.name})
        # keep the version just replaced (a reader may have resolved it a moment ago), drop older ones
        for old in [folder / f"{name}.zarr", *folder.glob(f"{name}.*.zarr")]:
            if old.is_dir() and old not in (target, previous):
                trash = folder / f".{old.name}.{uuid.uuid4().hex[:8]}.trash"
                os.replace(old, trash)  # gone from its name at once: a reader of it notices and retries
                shutil.rmtree(trash, ignore_errors=True)
        written[name] = target
    return written


def open_reductions(store_path, name: str = "jamming") -> xr.Dataset:
    """A reductions group written by the report ("jamming" or "q_tilde"), loaded.

    Reads the version the pointer names; if that version was retired while it was being
    read (two rewrites during one read), it reads the new current one.
    """
    for _ in range(10):
        target = reductions_path(store_path, name)
        if not target.exists():
            if reductions_path(store_path, name) != target:
                continue
            raise FileNotFoundError(f"{target}: no reductions yet; run `python -m sweeps.report {store_path}`")
        try:
            ds = xr.open_zarr(str(target), consolidated=False, zarr_format=3).load()
        except (OSError, KeyError, ValueError):
            if target.exists():
                raise
            continue
        if target.exists():  # not retired during the read, so every file was there
            if "at" in ds.attrs:
                ds = ds.assign_coords(at=json.loads(ds.attrs.pop("at")))
            return ds
    raise RuntimeError(f"{Path(store_path) / REDUCTIONS_DIR}: {name} was rewritten during every one of 10 reads")


__all__ = [
    "CUBIC_DELTA", "TRIANGULAR_DELTA", "MIXED_ELL_THRESHOLD", "AT", "mixed_ells", "paper_q_variables", "species_shares",
    "q_variables", "done_mask", "seed_statistics", "jamming_lines", "meeting_points", "q_tilde_at_jamming",
    "unloading_derivative", "bulk_modulus", "reductions_path", "pointer_path", "write_reductions", "open_reductions",
]
