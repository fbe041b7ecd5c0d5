"""A protocol runner with synthetic jamming curves, for the refinement tests through the service.

Workers import it by name ("synthetic_jamming:run_protocol"). n_L and n_S are smooth
steps (width 0.002 in phi) at phi_J^L = 0.70 and phi_J^S = 0.70 + GAP for
X_S_END < X_S < X_STAR and delta < DELTA_MIN (two transitions), 0.70 for both elsewhere:
the gap closes exactly at X_STAR, the second line ends exactly at X_S_END and exists only
below DELTA_MIN.
"""

import numpy as np
import xarray as xr

from granjam.protocol import BRANCHES, SERIES_VARS, RunResult, Schedule

X_S_END, X_STAR, GAP, PHI_J, DELTA_MIN = 0.12, 0.33, 0.03, 0.70, 0.6


def phi_j(x_s: float, delta: float = 0.5) -> tuple[float, float]:
    return PHI_J, PHI_J + GAP if X_S_END < x_s < X_STAR and delta < DELTA_MIN else PHI_J


def run_protocol(params, **kwargs):
    phi = Schedule.of(params).phi
    n_large, n_small = params.counts
    share_l, share_s = n_large / params.n, n_small / params.n
    phi_l, phi_s = phi_j(params.x_s, params.delta)
    step = lambda at: 0.5 * (1.0 + np.tanh((phi - at) / 0.002))  # noqa: E731
    data = {v: (("branch", "phi"), np.zeros((2, phi.size))) for v in SERIES_VARS}
    for name, share, at in (("n_L", share_l, phi_l), ("n_S", share_s, phi_s)):
        data[name] = (("branch", "phi"), np.stack([share * step(at)] * 2))
        data[f"{name}_nr"] = data[name]
    data["pressure"] = (("branch", "phi"), np.stack([np.maximum(phi - PHI_J, 0.0)] * 2))
    series = xr.Dataset(data, coords={"branch": list(BRANCHES), "phi": phi})
    stats = {
        "steps": 1,
        "dt": params.dt,
        "wall_s": 0.0,
        "particle_steps": params.n,
        "rebuilds": 0,
        "code_version": "synthetic",
    }
    return RunResult(params=params, series=series, configs=[], stats=stats, fine=None)
