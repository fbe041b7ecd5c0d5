"""Velocity-Verlet integration with an affine isotropic box change, many steps per call.

One step (dt, box edge changing from L to L' so that phi follows a prescribed ramp):
    v <- v + dt/2 F/m ;  x <- (x + v dt) L'/L   (affine remap; v is the peculiar velocity)
    [rebuild the Verlet list if any pair could have come within contact range]
    F <- F(x, v) ;  v <- v + dt/2 F/m
as in LAMMPS's velocity Verlet: the dashpot and background damping see the half-step
velocity. The packing fraction after global step k of a ramp is phi_start + (k + 1) dphi
and the box follows from it exactly, so splitting a ramp over calls (or resuming from a
checkpoint) changes nothing, bit for bit.

The list stays valid while L (d_1 + d_2) < s * skin + min(0, s - 1) * 2 r_max, with
d_1 >= d_2 the two largest reduced displacements |u - u_ref| (u = x / L, u_ref at the
last build) and s = L / L_build: a pair outside the list was at least r_i + r_j + skin
apart when built, the affine change scales that by s, and the peculiar motion of two
distinct particles can close at most L (d_1 + d_2) of it.
"""

from __future__ import annotations

import math

import numba as nb

from .forces import add_pair_forces
from .neighbors import LIST_OK, build_list, wrap_and_sort

# slots of the int64 `counters` array shared with the Python layer
STEPS = 0  # steps completed in total
REBUILDS = 1  # list builds in total
NEED_REBUILD = 2  # 1: build the list before anything else (start, resume, overflow)
PENDING = 3  # 1: the step after the last completed one has drifted; finish its forces
PAIRS = 4  # pairs in the current list, direct and image (neighbors.build_list)
IMAGE_PAIRS = 5  # of which image pairs (the last IMAGE_PAIRS slots of the list arrays)
N_COUNTERS = 6

# slots of the float64 `sim` array
DT = 0
KAPPA = 1
GAMMA_N = 2
GAMMA_B = 3
SKIN = 4
R_LARGE = 5  # grid radius of the large species
R_SMALL = 6  # grid radius of the small species
VOLUME = 7  # total particle volume
SORT_WIDTH = 8  # cell width of the locality sort
R_MAX = 9
UNIFORM_CONTACT = 10  # 2 r when every particle has radius r, else 0 (forces.add_pair_forces)
SORT_SHIFT = 11  # 11, 12, 13: origin of the locality sort's grid in r_L (Model.sort_shift)
N_SIM = 14

# slots of the float64 `box_state` array
BOX = 0
BOX_BUILD = 1

#: velocities below this (r_L per time unit) are set to zero so that no subnormal number
#: ever enters the arithmetic (squares and products with dt, masses and damping stay normal)
VELOCITY_FLOOR = 1e-150

#: return codes of run_steps
STEPS_OK = 0
STEPS_LIST_OVERFLOW = 1
STEPS_NOT_FINITE = 2


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _permute3(a, order, tmp):
    n = a.shape[0]
    for k in range(n):
        o = order[k]
        tmp[k, 0] = a[o, 0]
        tmp[k, 1] = a[o, 1]
        tmp[k, 2] = a[o, 2]
    for k in range(n):
        a[k, 0] = tmp[k, 0]
        a[k, 1] = tmp[k, 1]
        a[k, 2] = tmp[k, 2]


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _permute1(a, order, tmp):
    n = a.shape[0]
    for k in range(n):
        tmp[k] = a[order[k]]
    for k in range(n):
        a[k] = tmp[k]


@nb.njit(cache=True, nogil=True, error_model="numpy")
def rebuild(particles, nlist, work, sim, box_state, counters):
    """Wrap, re-order for locality and rebuild the Verlet list. Returns a list status."""
    pos, vel, force, radius, inv_mass, species, ids = particles
    owner, neighbors, ref = nlist
    (keys, order, counts, cell_start_l, cell_items_l, cell_start_s, cell_items_s, cell_of, tmp3, tmp1, tmp_int,
     tmp_species) = work
    box = box_state[BOX]
    wrap_and_sort(pos, box, sim[SORT_WIDTH], sim[SORT_SHIFT], sim[SORT_SHIFT + 1], sim[SORT_SHIFT + 2], keys, order,
                  counts)
    _permute3(pos, order, tmp3)
    _permute3(vel, order, tmp3)
    _permute3(force, order, tmp3)
    _permute1(radius, order, tmp1)
    _permute1(inv_mass, order, tmp1)
    _permute1(ids, order, tmp_int)
    _permute1(species, order, tmp_species)
    status, n_direct, n_image = build_list(pos, radius, species, box, sim[SKIN], sim[R_LARGE], sim[R_SMALL],
                                           owner, neighbors, cell_start_l, cell_items_l, cell_start_s, cell_items_s,
                                           cell_of)
    if status != LIST_OK:
        counters[NEED_REBUILD] = 1
        return status
    inv_box = 1.0 / box
    for i in range(pos.shape[0]):
        ref[i, 0] = pos[i, 0] * inv_box
        ref[i, 1] = pos[i, 1] * inv_box
        ref[i, 2] = pos[i, 2] * inv_box
    box_state[BOX_BUILD] = box
    counters[NEED_REBUILD] = 0
    counters[REBUILDS] += 1
    counters[PAIRS] = n_direct + n_image
    counters[IMAGE_PAIRS] = n_image
    return LIST_OK


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _half_kick(vel, force, inv_mass, half):
    for i in range(vel.shape[0]):
        w = half * inv_mass[i]
        vel[i, 0] += w * force[i, 0]
        vel[i, 1] += w * force[i, 1]
        vel[i, 2] += w * force[i, 2]


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _finish_step(particles, nlist, sim, box_state, counters):
    pos, vel, force, radius, inv_mass, species, ids = particles
    owner, neighbors, ref = nlist
    # force already holds the background damping -gamma_b v (set during the drift)
    add_pair_forces(pos, vel, radius, box_state[BOX], owner, neighbors, counters[PAIRS] - counters[IMAGE_PAIRS],
                    counters[IMAGE_PAIRS], sim[KAPPA], sim[GAMMA_N], sim[UNIFORM_CONTACT], force)
    _half_kick(vel, force, inv_mass, 0.5 * sim[DT])


@nb.njit(cache=True, nogil=True, error_model="numpy")
def run_steps(particles, nlist, work, sim, box_state, counters, phi_start, dphi, first, last):
    """Advance global steps first .. last-1 of a ramp phi_k = phi_start + (k + 1) dphi.

    particles : (pos, vel, force, radius, inv_mass, species, ids), (N, 3) / (N,) arrays
    nlist : (owner, neighbors, ref) Verlet list (`neighbors.build_list`) and reduced positions at its build
    work : scratch arrays of `workspace`; sim : float64 parameters (slots above)
    box_state : [box, box at last build]; counters : int64 bookkeeping (slots above)
    dphi = 0 keeps the box fixed. Returns (status, steps completed in this call); on
    STEPS_LIST_OVERFLOW the caller enlarges the list and calls again from first + done.
    """
    pos, vel, force, radius, inv_mass, species, ids = particles
    owner, neighbors, ref = nlist
    n = pos.shape[0]
    dt = sim[DT]
    half = 0.5 * dt
    skin = sim[SKIN]
    two_r_max = 2.0 * sim[R_MAX]
    gamma_b = sim[GAMMA_B]
    volume = sim[VOLUME]
    done = 0
    if counters[NEED_REBUILD] == 1:
        if rebuild(particles, nlist, work, sim, box_state, counters) != LIST_OK:
            return STEPS_LIST_OVERFLOW, done
    if counters[PENDING] == 1:
        _finish_step(particles, nlist, sim, box_state, counters)
        counters[PENDING] = 0
        counters[STEPS] += 1
        done += 1
    # the closing half-kick v <- v + dt/2 F/m of a step is fused into the next step's
    # opening kick-drift pass (one pass over the particles less per step): `owed` says that
    # vel still holds the previous step's half-step velocity. The arithmetic is the same,
    # in the same order, as two separate passes, so results do not depend on where calls end.
    owed = False
    for k in range(first + done, last):
        box = box_state[BOX]
        if dphi != 0.0:
            new_box = (volume / (phi_start + (k + 1) * dphi)) ** (1.0 / 3.0)
        else:
            new_box = box
        scale = new_box / box
        inv_new = 1.0 / new_box
        disp_sq = 0.0  # the largest squared reduced displacement since the build
        disp_sq_2 = 0.0  # the second largest
        finite = True
        for i in range(n):
            w = half * inv_mass[i]
            vx = vel[i, 0]
            vy = vel[i, 1]
            vz = vel[i, 2]
            if owed:
                vx += w * force[i, 0]
                vy += w * force[i, 1]
                vz += w * force[i, 2]
            vx += w * force[i, 0]
            vy += w * force[i, 1]
            vz += w * force[i, 2]
            # below jamming the damping drives free velocities towards zero exponentially;
            # once subnormal, every operation on them takes a slow microcode path (4x
            # slower runs measured); |v| < VELOCITY_FLOOR is zero for all purposes
            # (a NaN fails the comparison and passes through to the finiteness check)
            vx = 0.0 if abs(vx) < VELOCITY_FLOOR else vx
            vy = 0.0 if abs(vy) < VELOCITY_FLOOR else vy
            vz = 0.0 if abs(vz) < VELOCITY_FLOOR else vz
            vel[i, 0] = vx
            vel[i, 1] = vy
            vel[i, 2] = vz
            force[i, 0] = -gamma_b * vx
            force[i, 1] = -gamma_b * vy
            force[i, 2] = -gamma_b * vz
            x = (pos[i, 0] + vx * dt) * scale
            y = (pos[i, 1] + vy * dt) * scale
            z = (pos[i, 2] + vz * dt) * scale
            pos[i, 0] = x
            pos[i, 1] = y
            pos[i, 2] = z
            ux = x * inv_new - ref[i, 0]
            uy = y * inv_new - ref[i, 1]
            uz = z * inv_new - ref[i, 2]
            d = ux * ux + uy * uy + uz * uz
            if d != d:  # NaN: stop before a non-finite position reaches the cell grids
                finite = False
            if d > disp_sq:
                disp_sq_2 = disp_sq
                disp_sq = d
            elif d > disp_sq_2:
                disp_sq_2 = d
        box_state[BOX] = new_box
        ratio = new_box / box_state[BOX_BUILD]
        allowed = ratio * skin + min(0.0, ratio - 1.0) * two_r_max
        if not finite or not math.isfinite(disp_sq):
            counters[PENDING] = 1
            return STEPS_NOT_FINITE, done
        if not (new_box * (math.sqrt(disp_sq) + math.sqrt(disp_sq_2)) < allowed):
            if rebuild(particles, nlist, work, sim, box_state, counters) != LIST_OK:
                counters[PENDING] = 1
                return STEPS_LIST_OVERFLOW, done
        # force holds the background damping -gamma_b v (set during the drift)
        add_pair_forces(pos, vel, radius, box_state[BOX], owner, neighbors, counters[PAIRS] - counters[IMAGE_PAIRS],
                        counters[IMAGE_PAIRS], sim[KAPPA], sim[GAMMA_N], sim[UNIFORM_CONTACT], force)
        owed = True
        counters[STEPS] += 1
        done += 1
    if owed:
        _half_kick(vel, force, inv_mass, half)
    return STEPS_OK, done
