"""A small real store shared by the export, status and packing-view tests (built once per session)."""

import pytest

import sweeps

FAULTY_SPEC = """\
[sweep]
name = "packings"
checkpoint_interval_s = 60.0

[grid]
delta = [0.73]
x_s = [0.1, 0.3]
seeds = 3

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


@pytest.fixture(scope="session")
def faulty_store(tmp_path_factory, dask_client):
    """(path, spec) of a store with 4 done runs (seeds 0, 2) and 2 failed ones (seed 1, sweep_faults)."""
    path = tmp_path_factory.mktemp("packings") / "packings.zarr"
    spec = sweeps.parse_spec(FAULTY_SPEC, "packings.toml")
    report = sweeps.run_sweep(spec, store=path, client=dask_client, runner="sweep_faults:run_protocol", progress=False)
    assert report.done == 4 and report.failed == 2
    return path, spec
