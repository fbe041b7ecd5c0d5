"""FIRE 2.0 energy minimisation of a packing at fixed box (docs/design.md "Quasi-static protocol").

Guénolé et al., Comput. Mater. Sci. 175, 109584 (2020), with the semi-implicit Euler
integrator, the mixing v <- (1 - alpha) v + alpha |v| F/|F| after the velocity update,
a half step back x <- x - dt v / 2 on every uphill step (P = F . v <= 0), a delay of
`n_delay` downhill steps before dt grows, and no dt decrease during the first
`n_delay` steps. The forces are the elastic part of the pair kernel of the dynamics
(`forces.add_elastic_forces`: `add_pair_forces` at gamma_n = 0 bit for bit, without the
velocity loads; no background damping: neither plays a part in a minimum) on the same
Verlet list, rebuilt by the same rule.

Convergence (checked every `check_every` steps and whenever no particle carries a force):
  - *force balance*: max_i |F_i| <= max(force_tol * <kappa xi>, FORCE_ROUNDOFF * kappa * L)
    over the overlapping pairs (a jammed packing; the tolerance is relative to the mean
    contact force, so it means the same at any distance from jamming, down to the floor
    at which forces are round-off: an overlap is a difference of coordinates up to the box
    edge L, so each pair force carries an error of a few eps kappa L and a particle's net
    force, a sum of up to ~12 of them, tens of eps kappa L. Without the floor a packing
    jammed with overlaps of ~1e-9 to 1e-8 r_L meets neither criterion: max_i |F_i| stays at
    ~1e-5 <kappa xi> with the energy constant to 1e-9, until the step cap), or
  - *no overlap*: every overlap xi <= overlap_tol (an unjammed packing; with
    OVERLAP_TOL = 1e-9 r_L the elastic energy per contact is below 5e-19 kappa r_L^2).
A minimisation that meets neither within `max_steps` raises MinimizationError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from . import integrate as it
from .forces import add_elastic_forces, listed_slot
from .neighbors import LIST_OK
from .space import pair_displacement

#: overlaps at or below this (r_L) are round-off of a minimisation, not contacts
OVERLAP_TOL = 1e-9

#: forces at or below this x kappa L are round-off (module docstring): 64 machine epsilons,
#: 2.4x the largest net-force noise measured at a converged minimum (27 eps kappa L, delta 0.2,
#: N = 2000; studies/results/fire_stall_probe_d02_x065.json)
FORCE_ROUNDOFF = 64.0 * 2.220446049250313e-16

# slots of the float64 `fire` array of the kernel
F_DT = 0
F_ALPHA = 1
F_DT_MAX = 2
F_DT_MIN = 3
F_ALPHA0 = 4
F_INC = 5
F_DEC = 6
F_ALPHA_SHRINK = 7
F_FORCE_TOL = 8
F_OVERLAP_TOL = 9
F_MAX_FORCE = 10  # outputs at the last check
F_MEAN_CONTACT = 11
F_MAX_OVERLAP = 12
F_ENERGY = 13
N_FIRE = 14

# slots of the int64 `fire_count` array
C_STEPS = 0  # FIRE steps of this minimisation
C_SINCE_UPHILL = 1  # downhill steps since the last uphill one
C_NEED_FORCE = 2  # 1: positions moved, forces not yet evaluated
C_N_DELAY = 3
C_CHECK_EVERY = 4
C_MAX_STEPS = 5
C_CRITERION = 6  # 1 force balance, 2 no overlap
C_PAUSE_AT = 7  # return FIRE_PAUSED once C_STEPS reaches it (the caller may stop, then calls again)
N_COUNT = 8

#: return codes of fire_steps
FIRE_CONVERGED = 0
FIRE_LIST_OVERFLOW = 1
FIRE_NOT_FINITE = 2
FIRE_STEP_CAP = 3
FIRE_PAUSED = 4

CRITERIA = {1: "force balance", 2: "no overlap"}


class MinimizationError(RuntimeError):
    """FIRE did not converge within its step cap (or the state became non-finite)."""


class MinimizationInterrupted(RuntimeError):
    """`minimize`'s should_stop() returned True: the state is part-way to its minimum."""


@dataclass(frozen=True)
class Fire:
    """FIRE 2.0 settings (Guénolé et al. 2020, module docstring); times in units of the MD step dt.

    Parameters
    ----------
    force_tol : float
        Convergence: max |F_i| / mean contact force below this (and above FORCE_ROUNDOFF kappa L).
    overlap_tol : float
        Convergence (unjammed): every overlap below this, in r_L.
    max_steps : int
        FIRE steps per minimisation; beyond, MinimizationError.
    alpha0, f_inc, f_dec, f_alpha, n_delay : float, float, float, float, int
        Initial mixing, time-step growth and cut, mixing decay, steps before growth (FIRE 2.0).
    dt_max, dt_min : float
        Largest and smallest FIRE time step, in units of dt.
    check_every : int
        FIRE steps between convergence checks.
    stop_check_every : int
        FIRE steps between calls of `minimize`'s on_pause / should_stop.
    """

    force_tol: float = 1e-6
    overlap_tol: float = OVERLAP_TOL
    max_steps: int = 10_000_000
    alpha0: float = 0.25
    f_inc: float = 1.1
    f_dec: float = 0.5
    f_alpha: float = 0.99
    n_delay: int = 5
    dt_max: float = 10.0
    dt_min: float = 0.02
    check_every: int = 10
    stop_check_every: int = 20_000

    def __post_init__(self):
        for name in ("force_tol", "overlap_tol", "alpha0", "f_inc", "f_dec", "f_alpha", "dt_max", "dt_min"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("max_steps", "n_delay", "check_every", "stop_check_every"):
            if not getattr(self, name) >= 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if not (self.f_dec < 1.0 < self.f_inc and self.f_alpha < 1.0 and self.alpha0 < 1.0):
            raise ValueError("f_dec < 1 < f_inc, f_alpha < 1 and alpha0 < 1 are required")
        if not self.dt_min <= 1.0 <= self.dt_max:
            raise ValueError(f"dt_min <= 1 <= dt_max required, got {self.dt_min}, {self.dt_max}")


@dataclass(frozen=True)
class Minimized:
    """Outcome of one minimisation (`minimize`).

    Attributes
    ----------
    steps : int
        FIRE steps taken.
    criterion : str
        The criterion met: "force balance" or "no overlap".
    max_force, mean_contact_force : float
        max |F_i| and the mean contact force kappa xi at the minimum, in kappa r_L.
    max_overlap : float
        Largest overlap in r_L.
    energy : float
        Elastic energy in kappa r_L^2.
    """

    steps: int
    criterion: str
    max_force: float
    mean_contact_force: float
    max_overlap: float
    energy: float


@nb.njit(cache=True, nogil=True, error_model="numpy")
def pair_statistics(pos, radius, box, owner, neighbors, n_direct, n_image, kappa):
    """Return (max overlap, sum of kappa xi, overlapping pairs, elastic energy) over the listed pairs.

    The list is that of `neighbors.build_list`: direct pairs first, image pairs in the last slots.
    """
    inv_box = 1.0 / box
    max_xi = 0.0
    total = 0.0
    count = 0
    energy = 0.0
    first_image = neighbors.shape[0] - n_image
    for k in range(n_direct + n_image):
        slot = listed_slot(k, n_direct, first_image)
        i = owner[slot]
        j = neighbors[slot]
        dx, dy, dz = pair_displacement(pos, i, j, box, inv_box)
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        xi = radius[i] + radius[j] - r
        if xi > 0.0:
            count += 1
            total += kappa * xi
            energy += 0.5 * kappa * xi * xi
            if xi > max_xi:
                max_xi = xi
    return max_xi, total, count, energy


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _elastic_forces(particles, nlist, sim, box_state, counters):
    pos, vel, force, radius, inv_mass, species, ids = particles
    owner, neighbors, ref = nlist
    for i in range(pos.shape[0]):
        force[i, 0] = 0.0
        force[i, 1] = 0.0
        force[i, 2] = 0.0
    add_elastic_forces(pos, radius, box_state[it.BOX], owner, neighbors, counters[it.PAIRS] - counters[it.IMAGE_PAIRS],
                       counters[it.IMAGE_PAIRS], sim[it.KAPPA], sim[it.UNIFORM_CONTACT], force)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def fire_steps(particles, nlist, work, sim, box_state, counters, fire, fire_count):
    """Run FIRE 2.0 at fixed box until convergence, the step cap or a list overflow.

    particles, nlist, work, sim, box_state, counters : as `integrate.run_steps`
    fire : (N_FIRE,) float64 settings and state (slots F_*); fire_count : (N_COUNT,) int64
    (slots C_*). Every FIRE step adds one to counters[STEPS]. Returns FIRE_CONVERGED,
    FIRE_STEP_CAP, FIRE_NOT_FINITE, FIRE_LIST_OVERFLOW (enlarge the list, call again) or
    FIRE_PAUSED (C_STEPS reached C_PAUSE_AT: raise it and call again; the steps continue
    exactly as without the pause).
    """
    pos, vel, force, radius, inv_mass, species, ids = particles
    owner, neighbors, ref = nlist
    n = pos.shape[0]
    kappa = sim[it.KAPPA]
    skin = sim[it.SKIN]
    two_r_max = 2.0 * sim[it.R_MAX]
    n_delay = fire_count[C_N_DELAY]
    check_every = fire_count[C_CHECK_EVERY]
    while True:
        if fire_count[C_STEPS] >= fire_count[C_PAUSE_AT]:
            return FIRE_PAUSED
        if fire_count[C_NEED_FORCE] == 1:
            if counters[it.NEED_REBUILD] == 1:
                if it.rebuild(particles, nlist, work, sim, box_state, counters) != LIST_OK:
                    return FIRE_LIST_OVERFLOW
            _elastic_forces(particles, nlist, sim, box_state, counters)
            fire_count[C_NEED_FORCE] = 0
        # one pass over the forces: max |F_i|^2 (convergence), the power P = F . v and
        # sum |F_i|^2 (the mixing), each summed in particle order as in separate passes
        max_f_sq = 0.0
        p = 0.0
        f_sq_sum = 0.0
        for i in range(n):
            f_sq = force[i, 0] ** 2 + force[i, 1] ** 2 + force[i, 2] ** 2
            if f_sq > max_f_sq:
                max_f_sq = f_sq
            p += force[i, 0] * vel[i, 0] + force[i, 1] * vel[i, 1] + force[i, 2] * vel[i, 2]
            f_sq_sum += f_sq
        if not math.isfinite(max_f_sq):
            return FIRE_NOT_FINITE
        if max_f_sq == 0.0 or fire_count[C_STEPS] % check_every == 0:
            max_xi, total, count, energy = pair_statistics(pos, radius, box_state[it.BOX], owner, neighbors,
                                                           counters[it.PAIRS] - counters[it.IMAGE_PAIRS],
                                                           counters[it.IMAGE_PAIRS], kappa)
            mean_fc = total / count if count > 0 else 0.0
            fire[F_MAX_FORCE] = math.sqrt(max_f_sq)
            fire[F_MEAN_CONTACT] = mean_fc
            fire[F_MAX_OVERLAP] = max_xi
            fire[F_ENERGY] = energy
            if max_xi <= fire[F_OVERLAP_TOL]:
                fire_count[C_CRITERION] = 2
                return FIRE_CONVERGED
            if math.sqrt(max_f_sq) <= max(fire[F_FORCE_TOL] * mean_fc, FORCE_ROUNDOFF * kappa * box_state[it.BOX]):
                fire_count[C_CRITERION] = 1
                return FIRE_CONVERGED
        if fire_count[C_STEPS] >= fire_count[C_MAX_STEPS]:
            return FIRE_STEP_CAP
        # FIRE 2.0 step
        dt = fire[F_DT]
        if p > 0.0:
            fire_count[C_SINCE_UPHILL] += 1
            if fire_count[C_SINCE_UPHILL] > n_delay:
                dt = min(dt * fire[F_INC], fire[F_DT_MAX])
                fire[F_ALPHA] *= fire[F_ALPHA_SHRINK]
        else:
            fire_count[C_SINCE_UPHILL] = 0
            if fire_count[C_STEPS] >= n_delay:
                if dt * fire[F_DEC] >= fire[F_DT_MIN]:
                    dt *= fire[F_DEC]
                fire[F_ALPHA] = fire[F_ALPHA0]
            # half step back, then stop
            half = 0.5 * dt
            for i in range(n):
                pos[i, 0] -= half * vel[i, 0]
                pos[i, 1] -= half * vel[i, 1]
                pos[i, 2] -= half * vel[i, 2]
                vel[i, 0] = 0.0
                vel[i, 1] = 0.0
                vel[i, 2] = 0.0
        fire[F_DT] = dt
        # semi-implicit Euler: v += dt F / m, mix, x += dt v
        v_sq = 0.0
        for i in range(n):
            w = dt * inv_mass[i]
            vel[i, 0] += w * force[i, 0]
            vel[i, 1] += w * force[i, 1]
            vel[i, 2] += w * force[i, 2]
            v_sq += vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2
        mix = p > 0.0 and f_sq_sum > 0.0
        a = 1.0
        b = 0.0
        if mix:
            alpha = fire[F_ALPHA]
            a = 1.0 - alpha
            b = alpha * math.sqrt(v_sq / f_sq_sum)
        box = box_state[it.BOX]
        inv_box = 1.0 / box
        disp_sq = 0.0
        disp_sq_2 = 0.0
        # the mixing and the move in one pass (both per particle)
        for i in range(n):
            if mix:
                vel[i, 0] = a * vel[i, 0] + b * force[i, 0]
                vel[i, 1] = a * vel[i, 1] + b * force[i, 1]
                vel[i, 2] = a * vel[i, 2] + b * force[i, 2]
            x = pos[i, 0] + dt * vel[i, 0]
            y = pos[i, 1] + dt * vel[i, 1]
            z = pos[i, 2] + dt * vel[i, 2]
            pos[i, 0] = x
            pos[i, 1] = y
            pos[i, 2] = z
            ux = x * inv_box - ref[i, 0]
            uy = y * inv_box - ref[i, 1]
            uz = z * inv_box - ref[i, 2]
            d = ux * ux + uy * uy + uz * uz
            if d > disp_sq:
                disp_sq_2 = disp_sq
                disp_sq = d
            elif d > disp_sq_2:
                disp_sq_2 = d
        if not math.isfinite(disp_sq):
            return FIRE_NOT_FINITE
        # the list rule of integrate.run_steps (the box is fixed here, but may differ from the build's)
        ratio = box / box_state[it.BOX_BUILD]
        allowed = ratio * skin + min(0.0, ratio - 1.0) * two_r_max
        if not (box * (math.sqrt(disp_sq) + math.sqrt(disp_sq_2)) < allowed):
            counters[it.NEED_REBUILD] = 1
        fire_count[C_NEED_FORCE] = 1
        fire_count[C_STEPS] += 1
        counters[it.STEPS] += 1


def minimize(state, fire: Fire = Fire(), should_stop=None, on_pause=None, resume=None) -> Minimized:
    """Minimise the elastic energy of `state` in place at fixed box (FIRE 2.0).

    Starts from rest (velocities zeroed) with dt = state.model.dt and returns with zero
    velocities and state.force the elastic force of the minimum. Convergence rule: module
    docstring. Pausing does not change the steps taken.

    Parameters
    ----------
    state : granjam.engine.EngineState
        The packing, minimised in place.
    fire : Fire
        Settings.
    should_stop : callable, optional
        Called every fire.stop_check_every FIRE steps, after on_pause; True interrupts.
    on_pause : callable, optional
        on_pause(params, count) with the minimiser's own state, params (N_FIRE,) float64
        and count (N_COUNT,) int64, to copy for a checkpoint; True interrupts.
    resume : tuple of numpy.ndarray, optional
        (params, count) copied at a pause, with `state` put back as it was then
        (engine.state.restore_arrays): the minimisation continues from there bit for bit,
        under this call's fire.max_steps (a cap may be raised between the two).

    Returns
    -------
    Minimized
        Steps, criterion met, forces, overlap and energy at the minimum.

    Raises
    ------
    MinimizationError
        At the step cap or on non-finite values.
    MinimizationInterrupted
        When on_pause or should_stop returns True; the state is left part-way.
    """
    from .state import rebuild_now

    if state.counters[it.PENDING]:
        raise RuntimeError("cannot minimise in the middle of a dynamics step")
    pausing = should_stop is not None or on_pause is not None
    if resume is not None:
        params = np.array(resume[0], dtype=np.float64)
        count = np.array(resume[1], dtype=np.int64)
        if params.shape != (N_FIRE,) or count.shape != (N_COUNT,):
            raise ValueError(f"resume: expected FIRE state arrays of shapes ({N_FIRE},), ({N_COUNT},)")
        count[C_MAX_STEPS] = fire.max_steps
        # the saved pause was taken already: the next is one interval on
        count[C_PAUSE_AT] = count[C_STEPS] + fire.stop_check_every if pausing else fire.max_steps + 1
    else:
        dt = state.model.dt
        params = np.zeros(N_FIRE)
        params[F_DT] = dt
        params[F_ALPHA] = fire.alpha0
        params[F_DT_MAX] = fire.dt_max * dt
        params[F_DT_MIN] = fire.dt_min * dt
        params[F_ALPHA0] = fire.alpha0
        params[F_INC] = fire.f_inc
        params[F_DEC] = fire.f_dec
        params[F_ALPHA_SHRINK] = fire.f_alpha
        params[F_FORCE_TOL] = fire.force_tol
        params[F_OVERLAP_TOL] = fire.overlap_tol
        count = np.zeros(N_COUNT, np.int64)
        count[C_NEED_FORCE] = 1
        count[C_N_DELAY] = fire.n_delay
        count[C_CHECK_EVERY] = fire.check_every
        count[C_MAX_STEPS] = fire.max_steps
        count[C_PAUSE_AT] = fire.stop_check_every if pausing else fire.max_steps + 1
        state.vel[:] = 0.0
    while True:
        particles = (state.pos, state.vel, state.force, state.radius, state.inv_mass, state.species, state.ids)
        nlist = (state.owner, state.neighbors, state.ref)
        status = fire_steps(particles, nlist, state.work, state.sim, state.box_state, state.counters, params, count)
        if status == FIRE_LIST_OVERFLOW:
            rebuild_now(state)  # grows the list until the build fits; the forces follow in fire_steps
            continue
        if status == FIRE_PAUSED:
            stop = bool(on_pause(params, count)) if on_pause is not None else False
            if stop or (should_stop is not None and should_stop()):
                raise MinimizationInterrupted(f"stopped on request after {int(count[C_STEPS])} FIRE steps")
            count[C_PAUSE_AT] += fire.stop_check_every
            continue
        break
    state.vel[:] = 0.0
    if status == FIRE_NOT_FINITE:
        raise MinimizationError(f"non-finite forces or positions after {int(count[C_STEPS])} FIRE steps")
    if status == FIRE_STEP_CAP:
        raise MinimizationError(
            f"FIRE did not converge within max_steps = {fire.max_steps}: max |F_i| = {params[F_MAX_FORCE]:.3g}, "
            f"mean contact force {params[F_MEAN_CONTACT]:.3g} (force_tol = {fire.force_tol:g}), "
            f"max overlap {params[F_MAX_OVERLAP]:.3g} (overlap_tol = {fire.overlap_tol:g})")
    return Minimized(steps=int(count[C_STEPS]), criterion=CRITERIA[int(count[C_CRITERION])],
                     max_force=float(params[F_MAX_FORCE]), mean_contact_force=float(params[F_MEAN_CONTACT]),
                     max_overlap=float(params[F_MAX_OVERLAP]), energy=float(params[F_ENERGY]))


@dataclass(frozen=True)
class MinimizedPacking:
    """Result of `minimize_packing`, arrays in the caller's particle order.

    Attributes
    ----------
    pos : numpy.ndarray
        (N, 3) float64 centres at the minimum in r_L, wrapped into [0, box).
    force : numpy.ndarray
        (N, 3) float64 elastic force at the minimum.
    box : float
        Box edge in r_L.
    info : Minimized
        Outcome of the minimisation.
    """

    pos: np.ndarray
    force: np.ndarray
    box: float
    info: Minimized


def minimize_packing(pos, radius, box: float, dt: float, *, species=None, kappa: float = 1.0, skin: float = 0.1,
                     fire: Fire = Fire()) -> MinimizedPacking:
    """FIRE-minimise one packing at fixed box (convergence rule: module docstring).

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) particle centres in r_L.
    radius : numpy.ndarray
        (N,) radii in r_L.
    box : float
        Edge L of the cubic periodic box in r_L.
    dt : float
        MD time step (e.g. RunParams.dt); FIRE's steps are multiples of it.
    species : numpy.ndarray, optional
        (N,) int8, 0 large and 1 small (default from the radii).
    kappa, skin : float
        Spring stiffness; Verlet skin in r_L.
    fire : Fire
        FIRE settings.

    Returns
    -------
    MinimizedPacking
        Positions and forces at the minimum, with the minimisation's outcome (MinimizationError
        at the step cap or on non-finite values).
    """
    from .state import Model, make_state

    model = Model(dt=float(dt), kappa=kappa, gamma_n=0.0, gamma_b=0.0, skin=skin)
    state = make_state(pos, np.zeros_like(np.asarray(pos, dtype=np.float64)), radius, float(box), model,
                       species=species, box_max=box)
    info = minimize(state, fire)
    return MinimizedPacking(pos=state.in_caller_order(np.mod(state.pos, state.box)),
                            force=state.in_caller_order(state.force), box=state.box, info=info)


__all__ = ["FORCE_ROUNDOFF", "OVERLAP_TOL", "Fire", "Minimized", "MinimizationError", "MinimizationInterrupted",
           "MinimizedPacking", "fire_steps", "minimize", "minimize_packing", "pair_statistics"]
