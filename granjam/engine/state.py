"""The engine's Python layer: a simulation state over contiguous arrays, and `advance`.

`EngineState` owns the particle arrays (kept in the engine's locality order; `ids` maps
each slot back to the caller's particle index), the Verlet list and the scratch arrays
of the kernels. It grows the list when a kernel reports overflow and turns kernel status
codes into exceptions; it never loops over particles itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..params import particle_volume, species_from_radius
from . import integrate as it
from .forces import contact_pairs, virial_and_energy
from .neighbors import LIST_OK, grid_capacity


class EngineError(RuntimeError):
    """The integration became unstable (non-finite values)."""


@dataclass(frozen=True)
class Model:
    """Contact model and numerics of the engine (docs/design.md "Model", paper section 2).

    Parameters
    ----------
    dt : float
        Time step, > 0, in (rho r_L^3 / kappa)^(1/2) (e.g. RunParams.dt, t_c,min / 50).
    kappa : float
        Normal spring stiffness, > 0 (1 in the reduced units).
    gamma_n : float
        Normal dashpot coefficient, >= 0 (absolute, not relative to critical damping).
    gamma_b : float
        Background damping coefficient, >= 0: the force -gamma_b v on every particle.
    skin : float
        Verlet skin in r_L, > 0.
    sort_shift : tuple of float
        (3,) origin of the locality sort's cell grid, in units of its cell width
        2 r_S + skin, each in [0, 1). The default (0, 0, 0) is the engine's order; another
        origin orders the particle arrays otherwise at every list build, and with them every
        floating-point sum over particles, without changing the physics
        (RunParams.order_seed).

    Raises
    ------
    ValueError
        For dt, kappa or skin not > 0, a negative damping, or a sort_shift not of three
        values in [0, 1).
    """

    dt: float
    kappa: float = 1.0
    gamma_n: float = 0.038
    gamma_b: float = 0.038
    skin: float = 0.1
    sort_shift: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ("dt", "kappa", "skin"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)}")
        for name in ("gamma_n", "gamma_b"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        shift = tuple(self.sort_shift)
        if len(shift) != 3 or not all(0.0 <= float(x) < 1.0 for x in shift):
            raise ValueError(f"sort_shift: must be three values in [0, 1), got {self.sort_shift}")
        object.__setattr__(self, "sort_shift", tuple(float(x) for x in shift))


@dataclass
class EngineState:
    """Arrays of one packing in the engine's locality order; build it with `make_state`.

    Per-particle arrays are indexed by engine slot; `ids` maps each slot to the caller's
    particle index and `in_caller_order` re-orders an array back. The list and scratch
    fields (owner, neighbors, ref, work, sim, grid_sides) belong to the kernels.

    Attributes
    ----------
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L (wrapped into [0, box) at each list build).
    vel : numpy.ndarray
        (N, 3) float64 peculiar velocities in r_L per time unit.
    force : numpy.ndarray
        (N, 3) float64 force of the last completed step.
    radius : numpy.ndarray
        (N,) float64 radii in r_L.
    inv_mass : numpy.ndarray
        (N,) float64 inverse masses, 1 / (4/3 pi r^3) (unit density).
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    ids : numpy.ndarray
        (N,) int64 caller's index of each slot.
    model : Model
        Contact model and numerics.
    box_state : numpy.ndarray
        (2,) float64: the box edge now and at the last list build, in r_L.
    counters : numpy.ndarray
        int64 counters shared with the kernels (steps, rebuilds, list pairs, flags).
    """

    pos: np.ndarray
    vel: np.ndarray
    force: np.ndarray
    radius: np.ndarray
    inv_mass: np.ndarray
    species: np.ndarray
    ids: np.ndarray
    model: Model
    box_state: np.ndarray
    counters: np.ndarray = field(default_factory=lambda: np.zeros(it.N_COUNTERS, np.int64))
    owner: np.ndarray = None
    neighbors: np.ndarray = None
    ref: np.ndarray = None
    work: tuple = None
    sim: np.ndarray = None
    grid_sides: tuple = (1, 1)

    @property
    def n(self) -> int:
        """Number of particles N."""
        return self.pos.shape[0]

    @property
    def box(self) -> float:
        """Current box edge L in r_L."""
        return float(self.box_state[it.BOX])

    @property
    def steps(self) -> int:
        """Steps completed in total."""
        return int(self.counters[it.STEPS])

    @property
    def rebuilds(self) -> int:
        """Verlet list builds in total."""
        return int(self.counters[it.REBUILDS])

    @property
    def pairs(self) -> int:
        """Pairs in the current Verlet list."""
        return int(self.counters[it.PAIRS])

    @property
    def image_pairs(self) -> int:
        """Of which pairs across the box's faces (the minimum-image part of the list)."""
        return int(self.counters[it.IMAGE_PAIRS])

    def listed_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(owner, neighbor) of every pair in the current Verlet list, (pairs,) int64 each."""
        direct = self.pairs - self.image_pairs
        first_image = self.neighbors.shape[0] - self.image_pairs
        return (np.concatenate([self.owner[:direct], self.owner[first_image:]]),
                np.concatenate([self.neighbors[:direct], self.neighbors[first_image:]]))

    @property
    def mass(self) -> np.ndarray:
        """(N,) float64 particle masses."""
        return 1.0 / self.inv_mass

    @property
    def volume(self) -> float:
        """Total particle volume sum(4/3 pi r^3) in r_L^3."""
        return float(self.sim[it.VOLUME])

    @property
    def phi(self) -> float:
        """Packing fraction sum(4/3 pi r^3) / L^3."""
        return self.volume / self.box**3

    def in_caller_order(self, array: np.ndarray) -> np.ndarray:
        """Return a per-slot array re-ordered to the caller's particle order."""
        out = np.empty_like(array)
        out[self.ids] = array
        return out


def _species_radii(radius: np.ndarray, species: np.ndarray) -> tuple[float, float]:
    r_large = float(radius[species == 0].max()) if np.any(species == 0) else float(radius.max())
    r_small = float(radius[species == 1].max()) if np.any(species == 1) else r_large
    return r_large, r_small


def make_state(pos, vel, radius, box: float, model: Model, species=None, force=None, ids=None,
               box_max: float | None = None) -> EngineState:
    """Copy the arrays into a fresh engine state (the list is built on the first step).

    Parameters
    ----------
    pos : numpy.ndarray
        (N, 3) particle centres in r_L.
    vel : numpy.ndarray
        (N, 3) velocities in r_L per time unit.
    radius : numpy.ndarray
        (N,) radii in r_L, > 0.
    box : float
        Edge L of the cubic periodic box in r_L; must exceed 2 (2 r_max + skin).
    model : Model
        Contact model and numerics.
    species : numpy.ndarray, optional
        (N,) int8, 0 large and 1 small; default `params.species_from_radius(radius)`.
    force : numpy.ndarray, optional
        (N, 3) force at the start (default zeros; see `initial_forces`).
    ids : numpy.ndarray, optional
        (N,) int64 caller's index of each particle (default 0 .. N-1).
    box_max : float, optional
        Largest box edge the state will see, sizing the cell grids (default 1.5 L).

    Returns
    -------
    EngineState
        A state owning copies of the arrays.

    Raises
    ------
    ValueError
        For arrays of the wrong shape, non-finite values, non-positive radii, species other
        than 0 and 1, or a box too small for the minimum image.
    """
    pos = np.ascontiguousarray(pos, dtype=np.float64).copy()
    n = pos.shape[0]
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos: expected shape (N, 3), got {pos.shape}")
    vel = np.ascontiguousarray(vel, dtype=np.float64).copy()
    if vel.shape != pos.shape:
        raise ValueError(f"vel: expected shape {pos.shape}, got {vel.shape}")
    radius = np.ascontiguousarray(radius, dtype=np.float64).copy()
    if radius.shape != (n,):
        raise ValueError(f"radius: expected shape ({n},), got {radius.shape}")
    if np.any(radius <= 0.0):
        raise ValueError("radius: all radii must be > 0")
    if species is None:
        species = species_from_radius(radius)
    species = np.ascontiguousarray(species, dtype=np.int8).copy()
    if species.shape != (n,) or np.any((species != 0) & (species != 1)):
        raise ValueError("species: expected (N,) values 0 (large) or 1 (small)")
    if not (box > 0.0 and math.isfinite(box)):
        raise ValueError(f"box: must be a positive finite edge length, got {box}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        raise ValueError("pos, vel: must be finite")
    r_large, r_small = _species_radii(radius, species)
    r_max = float(radius.max())
    if 2.0 * r_max + model.skin >= 0.5 * box:
        raise ValueError(
            f"box: edge {box:.4g} is too small for the minimum image with cut-off 2 r_max + skin = "
            f"{2 * r_max + model.skin:.4g} (need box > {2 * (2 * r_max + model.skin):.4g}: more particles)")
    force = np.zeros_like(pos) if force is None else np.ascontiguousarray(force, dtype=np.float64).copy()
    ids = np.arange(n, dtype=np.int64) if ids is None else np.ascontiguousarray(ids, dtype=np.int64).copy()
    volume = particle_volume(radius)
    sim = np.zeros(it.N_SIM)
    sim[it.DT] = model.dt
    sim[it.KAPPA] = model.kappa
    sim[it.GAMMA_N] = model.gamma_n
    sim[it.GAMMA_B] = model.gamma_b
    sim[it.SKIN] = model.skin
    sim[it.R_LARGE] = r_large
    sim[it.R_SMALL] = r_small
    sim[it.VOLUME] = volume
    sim[it.SORT_WIDTH] = 2.0 * min(r_large, r_small) + model.skin
    sim[it.R_MAX] = r_max
    sim[it.UNIFORM_CONTACT] = 2.0 * r_max if float(radius.min()) == r_max else 0.0
    for d in range(3):
        sim[it.SORT_SHIFT + d] = model.sort_shift[d] * sim[it.SORT_WIDTH]
    state = EngineState(pos=pos, vel=vel, force=force, radius=radius, inv_mass=1.0 / (4.0 / 3.0 * math.pi * radius**3),
                        species=species, ids=ids, model=model, box_state=np.array([box, box]), sim=sim)
    state.counters[it.NEED_REBUILD] = 1
    _allocate(state, box_max if box_max is not None else 1.5 * box)
    return state


def _allocate(state: EngineState, box_max: float, pairs_per_particle: float = 8.0) -> None:
    n = state.n
    side_l, side_s = grid_capacity(box_max, state.sim[it.R_LARGE], state.sim[it.R_SMALL], state.model.skin)
    sort_side = max(1, int(box_max / state.sim[it.SORT_WIDTH]))
    sort_side = min(sort_side, 128)
    state.grid_sides = (side_l, side_s)
    state.neighbors = np.zeros(max(16, int(pairs_per_particle * n)), np.int64)
    state.owner = np.zeros_like(state.neighbors)
    state.ref = np.zeros((n, 3))
    state.work = (
        np.zeros(n, np.int64),  # keys
        np.zeros(n, np.int64),  # order
        np.zeros(sort_side**3 + 1, np.int64),  # counts
        np.zeros(side_l**3 + 1, np.int64),
        np.zeros(n, np.int64),
        np.zeros(side_s**3 + 1, np.int64),
        np.zeros(n, np.int64),
        np.zeros(n, np.int64),  # cell_of
        np.zeros((n, 3)),
        np.zeros(n),
        np.zeros(n, np.int64),
        np.zeros(n, np.int8),
    )


#: the array fields of an EngineState (a list build re-sorts the per-particle ones)
_SNAPSHOT_FIELDS = ("pos", "vel", "force", "radius", "inv_mass", "species", "ids", "box_state", "counters",
                    "owner", "neighbors", "ref", "sim")


def snapshot_arrays(state: EngineState) -> dict:
    """Copy every array of `state` (list and scratch arrays included), by name.

    With `restore_arrays`, the state continues bit for bit as if never interrupted, where a
    rebuild (which re-sorts the particles) would not.

    Parameters
    ----------
    state : EngineState
        The state to copy.

    Returns
    -------
    dict
        {name: numpy.ndarray copy}: the array fields, work0 .. work11 and grid_sides.
    """
    out = {name: getattr(state, name).copy() for name in _SNAPSHOT_FIELDS}
    for i, array in enumerate(state.work):
        out[f"work{i}"] = array.copy()
    out["grid_sides"] = np.array(state.grid_sides, np.int64)
    return out


def restore_arrays(state: EngineState, saved: dict) -> None:
    """Put a `snapshot_arrays` dict back into `state` (copies; the list may differ in size).

    Parameters
    ----------
    state : EngineState
        The state to overwrite, in place.
    saved : dict
        A dict of `snapshot_arrays` (or one read back from a checkpoint).
    """
    for name in _SNAPSHOT_FIELDS:
        array = np.ascontiguousarray(saved[name]).copy()
        if name == "sim" and array.shape[0] < it.N_SIM:
            # a snapshot from before the sort-shift slots: those of the state's own model
            array = np.concatenate([array, state.sim[array.shape[0]:]])
        setattr(state, name, array)
    state.work = tuple(np.ascontiguousarray(saved[f"work{i}"]).copy() for i in range(len(state.work)))
    state.grid_sides = tuple(int(x) for x in saved["grid_sides"])


def _particles(state: EngineState) -> tuple:
    return (state.pos, state.vel, state.force, state.radius, state.inv_mass, state.species, state.ids)


def _nlist(state: EngineState) -> tuple:
    return (state.owner, state.neighbors, state.ref)


def _grow_list(state: EngineState) -> None:
    state.neighbors = np.zeros(int(state.neighbors.shape[0] * 1.6) + 16, np.int64)
    state.owner = np.zeros_like(state.neighbors)


def run(state: EngineState, n_steps: int, phi_start: float | None = None, dphi: float = 0.0, first: int = 0) -> None:
    """Advance global steps first .. first+n_steps-1 of the ramp phi_k = phi_start + (k+1) dphi.

    Velocity Verlet with an affine box change (`granjam.engine.integrate`); the box after
    step k follows from phi_k exactly, so a ramp split over calls gives the same result bit
    for bit. The Verlet list grows when it overflows.

    Parameters
    ----------
    state : EngineState
        The state to advance, in place.
    n_steps : int
        Number of steps.
    phi_start : float, optional
        Packing fraction the ramp starts from (default: the state's phi now).
    dphi : float
        Change of the packing fraction per step; 0 (default) holds the box fixed.
    first : int
        Global index of the first step of this call in the ramp.

    Raises
    ------
    EngineError
        On non-finite positions or velocities.
    """
    if phi_start is None:
        phi_start = state.phi
    last = first + int(n_steps)
    while first < last:
        status, done = it.run_steps(_particles(state), _nlist(state), state.work,
                                    state.sim, state.box_state, state.counters, float(phi_start), float(dphi),
                                    first, last)
        first += done
        if status == it.STEPS_LIST_OVERFLOW:
            _grow_list(state)
        elif status == it.STEPS_NOT_FINITE:
            raise EngineError(f"non-finite positions or velocities at step {state.steps}")


def rebuild_now(state: EngineState) -> None:
    """Force a list rebuild (wrap + locality sort) now; used at checkpoint boundaries.

    Parameters
    ----------
    state : EngineState
        The state, re-sorted in place (its slot order changes; `ids` follows).

    Raises
    ------
    RuntimeError
        In the middle of a step (forces of a drifted step not yet computed).
    """
    if state.counters[it.PENDING]:
        raise RuntimeError("cannot rebuild in the middle of a step")
    state.counters[it.NEED_REBUILD] = 1
    while it.rebuild(_particles(state), _nlist(state), state.work, state.sim,
                     state.box_state, state.counters) != LIST_OK:
        _grow_list(state)


def contacts(state: EngineState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every overlapping pair of the state, from its Verlet list.

    Parameters
    ----------
    state : EngineState
        The state (its list is rebuilt first when due).

    Returns
    -------
    pair_i, pair_j : numpy.ndarray
        (M,) int64 engine slot indices, i < j, sorted by (i, j).
    overlap : numpy.ndarray
        (M,) float64 overlaps r_i + r_j - |r_ij| > 0 in r_L.
    """
    if state.counters[it.NEED_REBUILD]:
        rebuild_now(state)
    capacity = max(16, state.n * 4)
    while True:
        pair_i = np.empty(capacity, np.int64)
        pair_j = np.empty(capacity, np.int64)
        overlap = np.empty(capacity)
        m = contact_pairs(state.pos, state.radius, state.box, state.owner, state.neighbors,
                          state.pairs - state.image_pairs, state.image_pairs, pair_i, pair_j, overlap)
        if m >= 0:
            # a canonical order, independent of how the list stores its pairs
            order = np.lexsort((pair_j[:m], pair_i[:m]))
            return pair_i[order], pair_j[order], overlap[order]
        capacity *= 2


def energies_and_pressure(state: EngineState, pair_i, pair_j) -> dict:
    """Kinetic and elastic energy and the virial pressure P = (2 E_kin + sum r_ij . F_ij) / (3 V).

    Parameters
    ----------
    state : EngineState
        The state.
    pair_i, pair_j : numpy.ndarray
        (M,) int64 contact pairs in engine slot indices (`contacts`).

    Returns
    -------
    dict
        {"kinetic_energy", "elastic_energy", "pressure"}: floats in the reduced units
        (energy kappa r_L^2, pressure kappa / r_L); the virial uses the elastic forces only.
    """
    virial, kinetic, elastic = virial_and_energy(state.pos, state.vel, state.radius, state.mass, state.box,
                                                 pair_i, pair_j, state.model.kappa)
    volume = state.box**3
    return {"kinetic_energy": kinetic, "elastic_energy": elastic, "pressure": (2.0 * kinetic + virial) / (3.0 * volume)}
