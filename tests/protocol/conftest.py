"""Session-wide tiny runs of each protocol with every checkpoint they wrote (protocol_runs.py)."""

import pytest
from protocol_runs import PROTOCOL_PARAMS, TINY, TINY_QS, TINY_QSU, stop_check_every

from granjam.params import RunParams
from granjam.protocol import run_protocol


def _run(settings: dict):
    checkpoints = []
    result = run_protocol(RunParams(**settings), checkpoint=checkpoints.append, checkpoint_interval_s=0.0)
    return result, checkpoints


@pytest.fixture(scope="session")
def tiny_run():
    """The dynamic tiny run: (result, progress calls, checkpoints)."""
    calls = []
    checkpoints = []
    result = run_protocol(RunParams(**TINY), progress=lambda *a: calls.append(a), checkpoint=checkpoints.append,
                          checkpoint_interval_s=0.0)
    return result, calls, checkpoints


@pytest.fixture(scope="session")
def qs_run():
    return _run(TINY_QS)


@pytest.fixture(scope="session")
def qsu_run():
    return _run(TINY_QSU)


@pytest.fixture(scope="session")
def runs(tiny_run, qs_run, qsu_run):
    """{protocol: (result, checkpoints)} of the tiny runs."""
    return {"dynamic": (tiny_run[0], tiny_run[2]), "quasistatic": qs_run, "quasistatic_unload": qsu_run}


@pytest.fixture(scope="session")
def inside_checkpoints():
    """{quasi-static protocol: its checkpoints written inside minimisations} with one due at each
    pause (every 200 FIRE steps)."""
    out = {}
    with stop_check_every(200):
        for protocol in ("quasistatic", "quasistatic_unload"):
            checkpoints = []
            run_protocol(RunParams(**PROTOCOL_PARAMS[protocol]), checkpoint=checkpoints.append,
                         checkpoint_interval_s=0.0)
            out[protocol] = [c for c in checkpoints if "inside/finished" in c]
    return out
