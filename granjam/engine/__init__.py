"""Numba DEM engine: neighbour lists, spring-dashpot forces, velocity Verlet (no I/O).

Public entry point for one packing: `advance`. The protocol drives `EngineState` directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .state import EngineError, EngineState, Model, contacts, energies_and_pressure, make_state, rebuild_now, run

__all__ = ["Advanced", "EngineError", "initial_forces", "EngineState", "Model", "advance", "contacts", "energies_and_pressure",
           "make_state", "rebuild_now", "run"]


@dataclass(frozen=True)
class Advanced:
    """Result of `advance`, arrays in the caller's particle order."""

    pos: np.ndarray  # (N, 3), wrapped into [0, box)
    vel: np.ndarray  # (N, 3)
    force: np.ndarray  # (N, 3), force after the last step
    box: float
    steps: int
    rebuilds: int


def advance(pos, vel, radius, box: float, steps: int, dt: float, *, species=None, kappa: float = 1.0,
            gamma_n: float = 0.038, gamma_b: float = 0.038, skin: float = 0.1, force=None) -> Advanced:
    """Advance a packing by `steps` velocity-Verlet steps at fixed box (docs/design.md "Model").

    pos, vel : (N, 3) float64, length r_L, velocity r_L per time unit; radius : (N,)
    box : cubic periodic edge L; dt : time step (e.g. RunParams.dt, t_c,min / 50).
    force : (N, 3) force at the start (default: computed from pos, vel, so that a fresh
    call starts like a continued one would).
    """
    model = Model(dt=float(dt), kappa=kappa, gamma_n=gamma_n, gamma_b=gamma_b, skin=skin)
    state = make_state(pos, vel, radius, float(box), model, species=species, force=force, box_max=box)
    if force is None:
        initial_forces(state)
    run(state, int(steps))
    out = lambda a: state.in_caller_order(a)  # noqa: E731
    wrapped = np.mod(state.pos, state.box)
    return Advanced(pos=out(wrapped), vel=out(state.vel), force=out(state.force), box=state.box,
                    steps=state.steps, rebuilds=state.rebuilds)


def initial_forces(state: EngineState) -> None:
    """Set state.force to F(x, v) of the current configuration (before the first step)."""
    from .forces import compute_forces

    rebuild_now(state)
    compute_forces(state.pos, state.vel, state.radius, state.box, state.owner, state.neighbors,
                   state.pairs - state.image_pairs, state.image_pairs, state.model.kappa, state.model.gamma_n, state.model.gamma_b, state.force)
