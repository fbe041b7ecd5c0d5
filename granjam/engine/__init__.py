"""Numba DEM engine: neighbour lists, spring-dashpot forces, velocity Verlet (no I/O).

Public entry point for one packing: `advance`. The protocol drives `EngineState` directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .state import EngineError, EngineState, Model, contacts, energies_and_pressure, make_state, rebuild_now, run

__all__ = ["Advanced", "EngineError", "initial_forces", "EngineState", "Model", "advance", "contacts",
           "energies_and_pressure", "make_state", "rebuild_now", "run"]


@dataclass(frozen=True)
class Advanced:
    """Result of `advance`, arrays in the caller's particle order.

    Attributes
    ----------
    pos : numpy.ndarray
        (N, 3) float64 centres in r_L, wrapped into [0, box).
    vel : numpy.ndarray
        (N, 3) float64 velocities in r_L per time unit.
    force : numpy.ndarray
        (N, 3) float64 force after the last step.
    box : float
        Box edge in r_L.
    steps : int
        Steps done.
    rebuilds : int
        Verlet list builds during the call.
    """

    pos: np.ndarray
    vel: np.ndarray
    force: np.ndarray
    box: float
    steps: int
    rebuilds: int


def advance(pos, vel, radius, box: float, steps: int, dt: float, *, species=None, kappa: float = 1.0,
            gamma_n: float = 0.038, gamma_b: float = 0.038, skin: float = 0.1, force=None) -> Advanced:
    """Advance a packing by `steps` velocity-Verlet steps at fixed box (docs/design.md "Model").

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    vel : numpy.ndarray
        (N, 3) float64 velocities in r_L per time unit.
    radius : numpy.ndarray
        (N,) float64 radii in r_L.
    box : float
        Edge L of the cubic periodic box in r_L.
    steps : int
        Number of steps.
    dt : float
        Time step (e.g. RunParams.dt, t_c,min / 50).
    species : numpy.ndarray, optional
        (N,) int8, 0 large and 1 small (default from the radii).
    kappa, gamma_n, gamma_b, skin : float
        Spring stiffness, normal dashpot, background damping and Verlet skin (`Model`).
    force : numpy.ndarray, optional
        (N, 3) force at the start (default: computed from pos, vel, so that a fresh call
        starts like a continued one would).

    Returns
    -------
    Advanced
        The packing after the steps, in the caller's particle order.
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
    """Set state.force to F(x, v) of the current configuration (before the first step).

    Parameters
    ----------
    state : EngineState
        The state; its list is rebuilt (re-sorting the slots) and its force overwritten.
    """
    from .forces import compute_forces

    rebuild_now(state)
    compute_forces(state.pos, state.vel, state.radius, state.box, state.owner, state.neighbors,
                   state.pairs - state.image_pairs, state.image_pairs, state.model.kappa, state.model.gamma_n,
                   state.model.gamma_b, state.force)
