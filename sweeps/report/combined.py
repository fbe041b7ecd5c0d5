"""One jamming diagram from several stores: `python -m sweeps.report SOURCE SOURCE ... --out DIR`.

A store holds one protocol (its run parameters are its identity), but a diagram across
delta may need two: the quasi-static protocol where the dynamic one misplaces the
transitions (low delta; docs/design.md "Reductions and report") and the cheaper dynamic
protocol elsewhere. `combined_diagram` reduces every store exactly as its own report does
(sweeps.reductions.jamming_lines, fine samples included), joins the per-cell results over
the union of (delta, X_S) (each cell from exactly one store: a cell in two stores is
refused, never averaged; a delta whose cells come from stores with different run parameters
is refused too, never one line of two protocols), finds X*_S and X°_S on the joined cells
and writes into OUT:

    diagram.md                 Fig. 6 with every delta, the jamming table with the store,
                               protocol and N of each cell (and its store's notes: range
                               does not bracket, refined point), X*_S and X°_S per delta,
                               and where the second line starts in delta
    jamming_diagram.csv        the table's numbers
    figures/fig06_phi_j_vs_x_s.png

The stores are read, never written (no reductions are stored back). A source may also be a
report folder that `python -m sweeps.report STORE` wrote (its report.json and jamming.csv):
stores are never committed and a later machine may not have them, so a diagram can be
drawn from committed reports of pieces run in different sessions (docs/design.md "Reductions
and report").
"""

from __future__ import annotations

import csv
import json
import math
from functools import partial
from pathlib import Path

import numpy as np
import xarray as xr

from granjam.params import LIMIT_FIELDS
from sweeps import reductions as R
from sweeps import store as _store
from sweeps.refine import read_refinement
from sweeps.report.build import SOURCE_FILE, protocol_text
from sweeps.report.data import jamming_with_fine, study_store
from sweeps.report.diagram import cell_notes
from sweeps.report.figures import figure_phi_j
from sweeps.report.tables import cell_stat, md_table, x_star_table
from sweeps.store import StoreError

#: per-cell counts, 0 (not NaN) where a store has no runs
COUNTS = ("n_runs", "n_done", "n_failed", "n_damaged")


def store_jamming(store) -> tuple[dict, xr.Dataset]:
    """(store info, jamming_lines Dataset with fine samples) of one store (a path or a
    sweeps.store.StudyStore); StoreError if it is none."""
    study = study_store(store)
    info = study.info
    if info is None:
        raise StoreError(f"{study.path} is not a granjam sweep store (no {study.path / 'zarr.json'})")
    return info, jamming_with_fine(study, study.open_results(), info["run_params"]["n"])


def is_report_folder(path) -> bool:
    """Whether `path` is a report folder that can stand in for its store (report.json and jamming.csv)."""
    path = Path(path)
    return (path / SOURCE_FILE).is_file() and (path / "jamming.csv").is_file()


def _csv_value(text: str) -> float:
    if text == "":
        return math.nan  # pandas writes NaN as an empty field
    if text in ("True", "False"):
        return float(text == "True")
    return float(text)


def report_jamming(folder) -> tuple[dict, xr.Dataset, dict]:
    """(store info, per-cell jamming Dataset over (delta, x_s), cell notes) of a report folder:
    its report.json and jamming.csv, the per-cell columns that `python -m sweeps.report STORE`
    wrote (sweeps.reductions.jamming_lines). StoreError when a file is missing or unreadable."""
    folder = Path(folder)
    try:
        source = json.loads((folder / SOURCE_FILE).read_text())
        with open(folder / "jamming.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        cells = {_key(r["delta"], r["x_s"]): {k: _csv_value(v) for k, v in r.items() if k not in ("delta", "x_s")}
                 for r in rows}
    except (OSError, ValueError, KeyError) as err:
        raise StoreError(f"{folder}: not a readable report folder ({err})") from None
    if not cells or "n_runs" not in next(iter(cells.values())) or "run_params" not in source:
        raise StoreError(f"{folder}: not a report folder of a store (jamming.csv without n_runs, or report.json "
                         "without run_params)")
    deltas, x_values = sorted({d for d, _ in cells}), sorted({x for _, x in cells})
    names = sorted(next(iter(cells.values())))
    data = {name: np.full((len(deltas), len(x_values)), np.nan) for name in names}
    for (d, x), values in cells.items():
        for name, value in values.items():
            data[name][deltas.index(d), x_values.index(x)] = value
    jam = xr.Dataset({name: (("delta", "x_s"), values) for name, values in data.items()},
                     coords={"delta": deltas, "x_s": x_values})
    jam["n_runs"] = jam["n_runs"].fillna(0)
    notes = {_key(n["delta"], n["x_s"]): list(n["notes"]) for n in source.get("cell_notes", [])}
    store = source.get("store")  # a name; reports written before that rule hold a relative path
    return {"run_params": source["run_params"], "store": Path(store).name if store else store}, jam, notes


def _cell_part(jam: xr.Dataset) -> xr.Dataset:
    keep = [v for v in jam.data_vars if set(jam[v].dims) == {"delta", "x_s"} and jam[v].dtype.kind in "fiub"]
    return jam[keep].astype(np.float64)


def _key(delta, x_s) -> tuple[float, float]:
    return (round(float(delta), 10), round(float(x_s), 10))


def join_stores(parts: list[tuple[str, dict, xr.Dataset]]) -> tuple[xr.Dataset, dict]:
    """Join the per-cell jamming results of several stores over the union of (delta, X_S).

    parts : (label, store info, jamming_lines Dataset) per store. Every (delta, x_s) cell
    with runs in a store's spec is taken from that store; X*_S, X*_S (grid) and X°_S are
    then found on the joined cells (reductions.meeting_points), so a delta may take its
    low X_S from one store and its high X_S from another when the two stores' run
    parameters agree (`protocol_difference`). Returns (joined Dataset,
    {(delta, x_s): (label, run_params)}); cells no store has are NaN with zero runs.
    Raises StoreError when one cell is in two stores, or a delta's cells come from stores
    whose run parameters differ (its line, X*_S and X°_S would mix two protocols); nothing
    is written then.
    """
    owner: dict = {}
    for label, info, jam in parts:
        n_runs = jam.n_runs.transpose("delta", "x_s").values
        for i, delta in enumerate(jam.delta.values):
            for j, x_s in enumerate(jam.x_s.values):
                if n_runs[i, j] == 0:
                    continue
                key = _key(delta, x_s)
                if key in owner:
                    raise StoreError(f"(delta = {delta:g}, x_s = {x_s:g}) is in two stores "
                                     f"({owner[key][0]} and {label}); "
                                     "a combined diagram takes each cell from one store")
                owner[key] = (label, info["run_params"])
    if not owner:
        raise StoreError("no store has a run in its spec")
    _check_one_protocol_per_delta(owner)
    deltas = sorted({d for d, _ in owner})
    x_values = sorted({x for _, x in owner})
    cells = [_cell_part(jam) for _, _, jam in parts]
    names = sorted(set().union(*(c.data_vars for c in cells)))
    data = {name: np.full((len(deltas), len(x_values)), np.nan) for name in names}
    for (label, _, _jam), part in zip(parts, cells):
        for i, delta in enumerate(deltas):
            for j, x_s in enumerate(x_values):
                if owner.get((delta, x_s), (None,))[0] != label:
                    continue
                cell = part.sel(delta=delta, x_s=x_s, method="nearest")
                for name in part.data_vars:
                    data[name][i, j] = float(cell[name])
    joined = xr.Dataset({name: (("delta", "x_s"), values) for name, values in data.items()},
                        coords={"delta": deltas, "x_s": x_values})
    for name in COUNTS:
        if name in joined:
            joined[name] = joined[name].fillna(0).astype(np.int64)
    joined["two_transitions_cell"] = joined["two_fraction"] > 0.5
    x_star, x_grid, x_end = R.meeting_points(joined)
    for name, values in (("x_star", x_star), ("x_star_grid", x_grid), ("x_s_end", x_end)):
        joined[name] = ("delta", values)
    return joined, owner


def protocol_difference(a: dict, b: dict) -> list[str]:
    """The run parameters (store run_params dicts) in which two stores differ, "name: a vs b"
    each; empty when their runs could share one store (sweeps.store.check_compatible's rule:
    step caps, granjam.params.LIMIT_FIELDS, decide only whether a run fails)."""
    names = sorted(k for k in set(a) | set(b) if k not in LIMIT_FIELDS and a.get(k) != b.get(k))
    return [f"{k}: {a.get(k)!r} vs {b.get(k)!r}" for k in names]


def _check_one_protocol_per_delta(owner: dict) -> None:
    """StoreError naming the delta, its cells per store and the differing parameters when the
    cells of one delta come from stores whose run parameters differ."""
    by_delta: dict = {}
    for (delta, x_s), (label, params) in owner.items():
        by_delta.setdefault(delta, {}).setdefault(label, (params, []))[1].append(x_s)
    for delta, stores in sorted(by_delta.items()):
        (first, (params, _)), *others = stores.items()
        for label, (other, _) in others:
            differ = protocol_difference(params, other)
            if differ:
                cells = "; ".join(f"X_S {', '.join(f'{x:g}' for x in sorted(xs))} from {name}"
                                  for name, (_, xs) in stores.items())
                raise StoreError(f"delta = {delta:g}: its cells come from stores with different run parameters "
                                 f"({', '.join(differ)}; {first} vs {label}): {cells}; one line of the diagram is one "
                                 "protocol: leave one store out, or run those cells with the other's parameters")


def second_line_onset(joined: xr.Dataset) -> dict:
    """Where the second line starts in delta: the largest delta with a two-transition cell
    (one where more than half of the done seeds show two transitions, reductions.jamming_lines)
    and the smallest delta above it that has done runs and no such cell (the paper's
    delta_min lies between)."""
    with_line, without = [], []
    for delta in joined.delta.values:
        c = joined.sel(delta=delta)
        if int(c.n_done.sum()) == 0:
            continue
        (with_line if bool((c.two_transitions_cell & (c.n_done > 0)).any()) else without).append(float(delta))
    largest = max(with_line) if with_line else math.nan
    above = [d for d in without if not with_line or d > largest]
    return {"with_second_line": with_line, "without": without, "largest_with": largest,
            "smallest_above_without": min(above) if above else math.nan}


def _table(joined, owner, notes: dict) -> tuple[str, list[dict]]:
    header = ["δ", "X_S", "store", "protocol", "N", "runs done", "φ_J^L", "φ_J^S", "two transitions (fraction)",
              "φ_J", "φ_J,2",
              "notes"]
    rows, records = [], []
    for delta in joined.delta.values:
        for x_s in joined.x_s.values:
            label, params = owner.get(_key(delta, x_s), ("—", {}))
            c = joined.sel(delta=delta, x_s=x_s)
            n_runs, n_done = int(c.n_runs), int(c.n_done)
            if n_runs == 0:
                continue
            stat = partial(cell_stat, c, n_done=n_done)
            two = "missing" if n_done == 0 else f"{float(c.two_fraction):.2f}"
            rows.append([f"{delta:g}", f"{x_s:g}", label, params.get("protocol", "dynamic"), str(params.get("n", "")),
                         f"{n_done}/{n_runs}", stat("phi_j_L"), stat("phi_j_S"), two, stat("phi_j"),
                         stat("phi_j_2") if int(c.phi_j_2_count) else ("missing" if not n_done else "—"),
                         "; ".join(notes.get((label, _key(delta, x_s)), []))])
            records.append({"delta": float(delta), "x_s": float(x_s), "store": label,
                            "protocol": params.get("protocol", "dynamic"), "n": params.get("n"), "n_runs": n_runs,
                            "n_done": n_done,
                            **{f"{q}_{k}": float(c[f"{q}_{k}"]) for q in ("phi_j_L", "phi_j_S", "phi_j", "phi_j_2")
                                                   for k in ("mean", "std", "count")},
                            "two_fraction": float(c.two_fraction)})
    return md_table(header, rows), records


def _cells_text(keys) -> str:
    """'δ = 0.15 (X_S 0.05–0.45), δ = 0.3 (X_S 0.05–0.9)' for a store's cells."""
    by_delta: dict = {}
    for d, x in keys:
        by_delta.setdefault(d, []).append(x)
    return ", ".join(f"δ = {d:g} (X_S {min(xs):g}–{max(xs):g})" for d, xs in sorted(by_delta.items())) or "no cells"


def combined_diagram(stores, out_dir) -> Path:
    """Write the combined diagram of `stores` (paths) into out_dir; returns OUT/diagram.md.

    Raises StoreError when a path is not a store, a (delta, X_S) cell is in two stores,
    or no store has runs.
    """
    if len(stores) < 2:
        raise ValueError(f"stores: a combined diagram needs at least two stores, got {len(stores)}")
    parts, notes = [], {}
    for path in stores:
        if is_report_folder(path):  # a committed report standing in for its store
            info, jam, cell_text = report_jamming(path)
        else:
            study = _store.StudyStore(path)
            info, jam = store_jamming(study)
            # the store's own cell notes (range does not bracket, refined point: sweeps/report/diagram.py)
            cell_text = cell_notes(study.records(), read_refinement(Path(path)))
        parts.append((str(path), info, jam))
        notes.update({(str(path), _key(*key)): text for key, text in cell_text.items()})
    joined, owner = join_stores(parts)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figure = figure_phi_j(joined, out)
    table, records = _table(joined, owner, notes)
    with open(out / "jamming_diagram.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(records[0]) if records else ["delta"])
        writer.writeheader()
        writer.writerows(records)
    onset = second_line_onset(joined)
    if math.isfinite(onset["largest_with"]) and math.isfinite(onset["smallest_above_without"]):
        where = (f"The largest δ with a second line is {onset['largest_with']:g}; the next δ with done runs, "
                 f"{onset['smallest_above_without']:g}, has none: it starts in ({onset['largest_with']:g}, "
                 f"{onset['smallest_above_without']:g}] (paper: δ_min ≈ 0.225). δ with a second line: "
                 f"{', '.join(f'{d:g}' for d in onset['with_second_line'])}.")
    elif math.isfinite(onset["largest_with"]):
        where = (f"The second line is found up to the largest δ with done runs, {onset['largest_with']:g} "
                 "(paper: δ_min ≈ 0.225).")
    else:
        where = "No δ with done runs shows a second line (paper: δ_min ≈ 0.225)."
    made_by = "\n".join(f"- {label}" + (f" (the report of `{info['store']}`)" if info.get("store") else "")
                        + f": {_cells_text([k for k, (lab, _) in owner.items() if lab == label])}; "
                        f"{protocol_text(info['run_params'])}, N = {info['run_params']['n']}"
                        for label, info, _ in parts)
    text = [
        "# The jamming diagram across δ", "",
        "Sources (each (δ, X_S) cell from one store, or from the committed report of "
        "one):", "", made_by, "",
        f"![{figure.title}]({figure.file})", "", figure.caption, "", "## Where the second line starts", "", where, "",
        "## Jamming densities", "", table, "", "## X*_S and X°_S", "", x_star_table(joined), "",
        "Rules: sweeps.reductions.jamming_lines (the same as each store's own report, "
        "`python -m sweeps.report STORE`).", "",
    ]
    index = out / "diagram.md"
    index.write_text("\n".join(text))
    return index
