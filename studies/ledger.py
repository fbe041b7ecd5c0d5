"""A study's ledger: one small record per done run, committed beside the study's tables.

A store is a cache of a study: it holds the series, packings and checkpoints, and a later
session on another machine may not have it. The ledger holds what each done run measured
(phi_J^L, phi_J^S on the grid and sub-grid, the found flags, two transitions, the small
particles' contact fraction at the top of the unloading branch, particle-steps and wall
time), keyed by (piece, run id), so that tables built from several stores, over several
sessions and machines, lose no run whose store is gone. Runs are deterministic: a run that a
store and the ledger both hold must agree on every RUN_VALUES value, and a difference is
damage (LedgerConflict), never averaged over. A ledger file carries a sha256 of its
content (write_ledger); read_ledger refuses a damaged one (LedgerDamaged). docs/design.md,
"Study ledgers".
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

#: a run's deterministic values (wall time is not one): a store and the ledger must agree on them
RUN_VALUES = ("phi_j_L", "phi_j_S", "phi_j_L_fine", "phi_j_S_fine", "found_L", "found_S", "two_transitions",
              "small_in_contact_at_top", "particle_steps")


class LedgerConflict(RuntimeError):
    """A store's run and the ledger's record of the same run id disagree."""


class LedgerDamaged(LedgerConflict):
    """A ledger file is damaged (truncated, not UTF-8, its sha256 differs): one line naming the file."""


def read_ledger(file) -> dict:
    """The document of a committed ledger file ({} when there is none yet).

    Ledgers are written by write_ledger with a sha256 of their content
    (sweeps.store.write_checked_json); one written before that is read as it is. Raises
    LedgerDamaged, naming the file, when it is truncated, not UTF-8, not a JSON object or
    fails its sha256: the callers then write nothing (exit 3).
    """
    from sweeps.store import DamagedFileError, read_checked_json

    try:
        return read_checked_json(Path(file)) or {}
    except DamagedFileError as err:
        raise LedgerDamaged(str(err)) from None


def write_ledger(file, document: dict) -> None:
    """Write a ledger document atomically with its sha256 (sweeps.store.write_checked_json), keys in their order."""
    from sweeps.store import write_checked_json

    write_checked_json(Path(file), document)


def cell(delta, x_s, seed) -> tuple[float, float, int]:
    return round(float(delta), 9), round(float(x_s), 9), int(seed)


def spec_run_ids(spec) -> dict:
    """{run_id: (delta, x_s, seed)} of every run a sweep spec names."""
    return {p.run_id: cell(p.delta, p.x_s, p.seed) for p in spec.points()}


def jamming_records(path, piece: str) -> list[dict]:
    """One record per done run of the store at `path` (none if there is no store), labelled
    `piece`: run_id, delta, x_s, seed, the RUN_VALUES, wall_s and (runs recorded with it) cpu_s.
    phi_J follows the rules of sweeps.reductions.jamming_lines (sub-grid values from the fine
    samples where stored)."""
    from granjam.params import particle_counts
    from sweeps import reductions
    from sweeps.store import load_fine_series, open_results

    path = Path(path)
    if not path.exists():
        return []
    ds = open_results(path)
    n = reductions.particle_number(ds, None)
    done = [cell(d, x, s) for d in ds.delta.values for x in ds.x_s.values for s in ds.seed.values
            if str(ds.status.sel(delta=d, x_s=x, seed=s).values) == "done"]
    if not done:
        return []
    fine = {key: sample for key in done if (sample := load_fine_series(path, *key)) is not None}
    jam = reductions.jamming_lines(ds, fine=fine or None)
    records = []
    for delta, x_s, seed in done:
        run = jam.sel(delta=delta, x_s=x_s, seed=seed)
        one = ds.sel(delta=delta, x_s=x_s, seed=seed)
        record = {"piece": piece, "run_id": str(one.run_id.values), "delta": delta, "x_s": x_s, "seed": seed}
        for key in ("phi_j_L", "phi_j_S", "phi_j_L_fine", "phi_j_S_fine"):
            record[key] = float(run[key]) if key in run else math.nan
        for key in ("found_L", "found_S", "two_transitions"):
            record[key] = bool(run[key])
        n_small = particle_counts(n, delta, x_s)[1]
        n_s = one.n_S.sel(branch="unload").values
        finite = np.flatnonzero(np.isfinite(n_s))
        record["small_in_contact_at_top"] = (
            float(n_s[finite[-1]]) * n / n_small if n_small and finite.size else math.nan
        )
        record["particle_steps"] = float(one.particle_steps)
        record["wall_s"] = float(one.wall_s)
        if "cpu_s" in one.coords and np.isfinite(float(one.cpu_s)):  # NaN for runs recorded before cpu_s
            record["cpu_s"] = float(one.cpu_s)
        records.append(record)
    return records


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def join(committed: list[dict], measured: list[dict], key, values, replace: bool = False) -> tuple[dict, list[str]]:
    """({key(record): record} of the committed records with the measured ones laid over
    them, notes).

    A record in both (the same key) must agree on every field named in `values` (runs are
    deterministic; wall time is never one of them): otherwise LedgerConflict, naming the
    fields. The measured record replaces the committed one. replace=True is the override
    after a deliberate change of the rules that made the committed values: a disagreeing
    run takes the store's values, and a note per run names the fields and both values."""
    merged, notes = {key(record): record for record in committed}, []
    for record in measured:
        old = merged.get(key(record))
        if old is not None:
            differ = [k for k in values if not _same(old.get(k), record.get(k))]
            if differ:
                label = record.get("piece", record.get("store", ""))
                where = f"{label} run {record['run_id']} (x_s={record['x_s']:g}, seed={record['seed']})"
                if not replace:
                    raise LedgerConflict(
                        f"{where}: the store and the committed ledger differ in {', '.join(differ)} "
                        "(a damaged store or ledger, or the rules that made the ledger changed since "
                        "it was written; --replace-conflicts takes the store's values)"
                    )
                notes.append(
                    f"replaced {where}: "
                    + ", ".join(f"{k} {old.get(k)!r} -> {record.get(k)!r}" for k in differ)
                    + " (the store's values, --replace-conflicts)"
                )
        merged[key(record)] = record
    return merged, notes


def merge(
    committed: list[dict], measured: list[dict], run_ids: dict, replace: bool = False
) -> tuple[list[dict], list[str]]:
    """The ledger after a reduce: the committed records with the stores' records added.

    committed, measured : records as `jamming_records` makes them; run_ids : {piece:
    spec_run_ids(spec)} of the study's specs today. A committed record whose run id is no
    longer its piece's run at that (delta, x_s, seed) (the parameters or the code's defaults
    changed) is dropped and named in the returned notes. Raises LedgerConflict when a run in
    both disagrees on a RUN_VALUES value (`join`), unless `replace` (then the store's values,
    named in the notes). Returns (records sorted by piece, delta, x_s, seed; notes)."""
    kept, notes = [], []
    for record in committed:
        if run_ids.get(record["piece"], {}).get(record["run_id"]) != cell(
            record["delta"], record["x_s"], record["seed"]
        ):
            notes.append(
                f"dropped {record['piece']} run {record['run_id']} (x_s={record['x_s']:g}, seed={record['seed']}): "
                "no longer a run of that spec"
            )
            continue
        kept.append(record)
    merged, replaced = join(kept, measured, lambda r: (r["piece"], r["run_id"]), RUN_VALUES, replace)
    return sorted(merged.values(), key=lambda r: (r["piece"], r["delta"], r["x_s"], r["seed"])), notes + replaced
