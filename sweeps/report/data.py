"""What the report reads from a store besides open_results: kept configurations and fine series per done run."""

from __future__ import annotations

from sweeps import reductions as R
from sweeps import store as _store


class KeptConfigurations:
    """Kept configurations by (delta, x_s, seed), loaded once."""

    def __init__(self, path):
        self.path = path
        self.cache = {}

    def get(self, delta, x_s, seed):
        key = (float(delta), float(x_s), int(seed))
        if key not in self.cache:
            try:
                self.cache[key] = _store.load_configurations(self.path, *key)
            except (KeyError, FileNotFoundError, OSError):
                self.cache[key] = []
        return self.cache[key]


def done_seeds(jam, delta, x_s):
    c = jam.sel(delta=delta, x_s=x_s)
    return [int(s) for s, ok in zip(c.seed.values, c.done.values) if ok]

def load_fine(path, jam) -> dict | None:
    """Fine unloading series per done run when the store provides them (sweeps.store.load_fine_series)."""
    loader = getattr(_store, "load_fine_series", None)
    if loader is None:
        return None
    fine = {}
    for delta in jam.delta.values:
        for x_s in jam.x_s.values:
            for seed in done_seeds(jam, delta, x_s):
                try:
                    sample = loader(path, float(delta), float(x_s), int(seed))
                except (KeyError, FileNotFoundError, OSError):
                    sample = None
                if sample is not None:
                    fine[(float(delta), float(x_s), int(seed))] = sample
    return fine or None


def jamming_with_fine(path, ds, n: int):
    """The store's jamming lines (reductions.jamming_lines), with its fine series where there are any:
    a first pass finds the done runs, whose fine series the second pass uses."""
    jam = R.jamming_lines(ds, n=n)
    fine = load_fine(path, jam)
    return jam if fine is None else R.jamming_lines(ds, n=n, fine=fine)
