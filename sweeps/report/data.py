"""What the report reads from a store besides open_results: kept configurations and fine series per done run.

Each takes the store as a path or as a sweeps.store.StudyStore; the report passes the one it
opened, so that the store's metadata and run records are read once for the whole report.
"""

from __future__ import annotations

from sweeps import reductions as R
from sweeps import store as _store


def study_store(store) -> _store.StudyStore:
    """`store` as a StudyStore: itself, or a new one opened at the path."""
    return store if isinstance(store, _store.StudyStore) else _store.StudyStore(store)


class KeptConfigurations:
    """Kept configurations by (delta, x_s, seed), loaded once; [] for a run that is not done.

    Parameters
    ----------
    store : str, os.PathLike or sweeps.store.StudyStore
        The study store.
    """

    def __init__(self, store):
        self.study = study_store(store)
        self.cache = {}

    def get(self, delta, x_s, seed):
        key = (float(delta), float(x_s), int(seed))
        if key not in self.cache:
            try:
                self.cache[key] = self.study.load_configurations(*key)
            except KeyError:  # no such run, or not done (a damaged one raises StoreReadError)
                self.cache[key] = []
        return self.cache[key]


def done_seeds(jam, delta, x_s):
    c = jam.sel(delta=delta, x_s=x_s)
    return [int(s) for s, ok in zip(c.seed.values, c.done.values) if ok]


def load_fine(store, jam) -> dict | None:
    """Fine unloading series per done run of `jam` (StudyStore.load_fine_series), by (delta, x_s, seed);
    None when no run stored any. A damaged series raises sweeps.store.StoreReadError."""
    study = study_store(store)
    fine = {}
    for delta in jam.delta.values:
        for x_s in jam.x_s.values:
            for seed in done_seeds(jam, delta, x_s):
                sample = study.load_fine_series(float(delta), float(x_s), int(seed))
                if sample is not None:
                    fine[(float(delta), float(x_s), int(seed))] = sample
    return fine or None


def jamming_with_fine(store, ds, n: int):
    """The store's jamming lines (reductions.jamming_lines), with its fine series where there are any:
    a first pass finds the done runs, whose fine series the second pass uses."""
    jam = R.jamming_lines(ds, n=n)
    fine = load_fine(store, jam)
    return jam if fine is None else R.jamming_lines(ds, n=n, fine=fine)
