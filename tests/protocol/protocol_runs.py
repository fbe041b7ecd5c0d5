"""Tiny runs of every protocol and the comparison the protocol tests share (fixtures: conftest.py)."""

import contextlib

import numpy as np

from granjam.protocol import SERIES_VARS

TINY = dict(n=200, delta=1.0, x_s=0.0, seed=5, phi_0=0.60, phi_max=0.68, rate_compress=5e-3, rate_load=1e-3,
            rate_unload=2e-4, phi_step=4e-3, relax_max_time=100.0, keep_every=0.02)
TINY_QS = dict(n=200, delta=1.0, x_s=0.0, seed=5, phi_0=0.60, phi_max=0.68, rate_compress=5e-3, phi_step=4e-3,
               keep_every=0.02, protocol="quasistatic")
TINY_QSU = {**TINY_QS, "protocol": "quasistatic_unload", "rate_load": 1e-3}
#: the tiny run of each protocol
PROTOCOL_PARAMS = {"dynamic": TINY, "quasistatic": TINY_QS, "quasistatic_unload": TINY_QSU}
PROTOCOLS = tuple(PROTOCOL_PARAMS)
QUASISTATIC = ("quasistatic", "quasistatic_unload")


def assert_same_result(a, b):
    for v in SERIES_VARS:
        np.testing.assert_array_equal(a.series[v].values, b.series[v].values, err_msg=v)
    assert [(c.label, c.phi) for c in a.configs] == [(c.label, c.phi) for c in b.configs]
    for ca, cb in zip(a.configs, b.configs):
        np.testing.assert_array_equal(ca.pos, cb.pos)
        np.testing.assert_array_equal(ca.q6, cb.q6)
    assert a.stats["steps"] == b.stats["steps"]


def assert_same_fine(a, b):
    for v in ("phi", *a.fine.data_vars):
        np.testing.assert_array_equal(a.fine[v].values, b.fine[v].values, err_msg=v)


@contextlib.contextmanager
def stop_check_every(fire_steps: int):
    """Quasi-static runs pause (progress, stop, checkpoint) every `fire_steps` FIRE steps inside this block."""
    from granjam.protocol import quasistatic

    saved, quasistatic.STOP_CHECK_FIRE_STEPS = quasistatic.STOP_CHECK_FIRE_STEPS, fire_steps
    try:
        yield
    finally:
        quasistatic.STOP_CHECK_FIRE_STEPS = saved
