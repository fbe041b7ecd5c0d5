"""A protocol runner for fault tests: fails seed 1 on purpose, runs everything else for real.

Workers import it by name ("sweep_faults:run_protocol"); tests/conftest.py puts this
folder on their PYTHONPATH.
"""

from granjam.protocol import SERIES_VARS, SimulationError  # noqa: F401 - SERIES_VARS: the store schema
from granjam.protocol import run_protocol as _run_protocol

FAILING_SEED = 1


def run_protocol(params, **kwargs):
    if params.seed == FAILING_SEED:
        raise SimulationError("load", 1234, 0.65, "injected failure for the test")
    return _run_protocol(params, **kwargs)
