"""Frictionless linear spring-dashpot normal forces and background damping.

For an overlapping pair (overlap xi = r_i + r_j - |r_ij| > 0, minimum image)
    F_ij = (kappa xi - gamma_n v_n) n_hat,   n_hat = r_ij / |r_ij|,  v_n = (v_i - v_j) . n_hat
and on every particle the background force -gamma_b v_i (docs/design.md "Model"; paper
section 2). No tangential force, no rotation, no history.
"""

from __future__ import annotations

import math

import numba as nb

from .space import pair_displacement


@nb.njit(cache=True, nogil=True, error_model="numpy")
def compute_forces(pos, vel, radius, box, owner, neighbors, n_direct, n_image, kappa, gamma_n, gamma_b, force):
    """Total force on every particle from the half Verlet list.

    pos, vel, force : (N, 3) float64 (force is overwritten)
    owner, neighbors, n_direct, n_image : the list of `neighbors.build_list`
    """
    for i in range(pos.shape[0]):
        force[i, 0] = -gamma_b * vel[i, 0]
        force[i, 1] = -gamma_b * vel[i, 1]
        force[i, 2] = -gamma_b * vel[i, 2]
    add_pair_forces(pos, vel, radius, box, owner, neighbors, n_direct, n_image, kappa, gamma_n, 0.0, force)


@nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def listed_slot(k, n_direct, first_image):
    """Return the array slot of the k-th listed pair: the direct pairs first, then the image pairs.

    The image pairs fill the slots from first_image to the end (`neighbors.build_list`).
    """
    return k if k < n_direct else first_image + (k - n_direct)


@nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _add_pair(pos, vel, i, j, dx, dy, dz, contact, kappa, gamma_n, force, elastic):
    # the contact test is a select rather than a branch: with ~80 % of listed pairs in
    # contact, an unpredictable branch costs more than the arithmetic
    r = math.sqrt(dx * dx + dy * dy + dz * dz)
    inv_r = 1.0 / r
    if elastic:
        # gamma_n = 0 (FIRE): no velocity loads; kappa xi - 0 * v_n is kappa xi exactly
        f_n = kappa * (contact - r) * inv_r
    else:
        v_n = ((vel[i, 0] - vel[j, 0]) * dx + (vel[i, 1] - vel[j, 1]) * dy + (vel[i, 2] - vel[j, 2]) * dz) * inv_r
        f_n = (kappa * (contact - r) - gamma_n * v_n) * inv_r  # F_ij / |r_ij|
    f_n = f_n if r < contact else 0.0
    fx = f_n * dx
    fy = f_n * dy
    fz = f_n * dz
    force[i, 0] += fx
    force[i, 1] += fy
    force[i, 2] += fz
    force[j, 0] -= fx
    force[j, 1] -= fy
    force[j, 2] -= fz


@nb.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _pair_loops(pos, vel, radius, box, owner, neighbors, n_direct, n_image, kappa, gamma_n, force, uniform,
                uniform_contact, elastic):
    # inlined with `uniform` and `elastic` constants at each call site, so each copy is specialised
    for k in range(n_direct):
        i = owner[k]
        j = neighbors[k]
        contact = uniform_contact if uniform else radius[i] + radius[j]
        _add_pair(pos, vel, i, j, pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                  contact, kappa, gamma_n, force, elastic)
    inv_box = 1.0 / box
    for k in range(neighbors.shape[0] - n_image, neighbors.shape[0]):
        i = owner[k]
        j = neighbors[k]
        dx, dy, dz = pair_displacement(pos, i, j, box, inv_box)
        contact = uniform_contact if uniform else radius[i] + radius[j]
        _add_pair(pos, vel, i, j, dx, dy, dz, contact, kappa, gamma_n, force, elastic)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def add_pair_forces(pos, vel, radius, box, owner, neighbors, n_direct, n_image, kappa, gamma_n, uniform_contact,
                    force):
    """Add the spring-dashpot forces (module docstring; paper section 2) of the overlapping listed pairs.

    The list (`neighbors.build_list`) is walked flat, pair k = (owner[k], neighbors[k]):
    the direct pairs k < n_direct with the plain difference r_i - r_j, then the image
    pairs (the last n_image slots) with the minimum-image shift.
    uniform_contact : r_i + r_j when all particles have one radius (monodisperse), else 0.
    With one radius the loop skips the two radius loads per pair (the same numbers: r + r
    is exact), which is 4 % of the pass.
    """
    if uniform_contact > 0.0:
        _pair_loops(pos, vel, radius, box, owner, neighbors, n_direct, n_image, kappa, gamma_n, force, True,
                    uniform_contact, False)
    else:
        _pair_loops(pos, vel, radius, box, owner, neighbors, n_direct, n_image, kappa, gamma_n, force, False, 0.0,
                    False)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def add_elastic_forces(pos, radius, box, owner, neighbors, n_direct, n_image, kappa, uniform_contact, force):
    """Add the spring forces kappa xi n_hat of the overlapping listed pairs to `force`.

    This is `add_pair_forces` with gamma_n = 0, the same numbers bit for bit, without reading
    the velocities (a minimiser's forces: six loads per pair fewer).
    """
    if uniform_contact > 0.0:
        _pair_loops(pos, pos, radius, box, owner, neighbors, n_direct, n_image, kappa, 0.0, force, True,
                    uniform_contact, True)
    else:
        _pair_loops(pos, pos, radius, box, owner, neighbors, n_direct, n_image, kappa, 0.0, force, False, 0.0,
                    True)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def contact_pairs(pos, radius, box, owner, neighbors, n_direct, n_image, pair_i, pair_j, overlap):
    """Extract the overlapping pairs of the Verlet list (`neighbors.build_list`).

    pair_i, pair_j : (capacity,) int64 outputs, pair_i < pair_j; overlap : (capacity,)
    float64 output. Returns the pair count M (entries [:M] are valid), or -1 if capacity
    is too small.
    """
    inv_box = 1.0 / box
    m = 0
    capacity = pair_i.shape[0]
    first_image = neighbors.shape[0] - n_image
    for k in range(n_direct + n_image):
        slot = listed_slot(k, n_direct, first_image)
        i = owner[slot]
        j = neighbors[slot]
        dx, dy, dz = pair_displacement(pos, i, j, box, inv_box)
        r2 = dx * dx + dy * dy + dz * dz
        contact = radius[i] + radius[j]
        if r2 < contact * contact:
            if m >= capacity:
                return -1
            pair_i[m] = min(i, j)
            pair_j[m] = max(i, j)
            overlap[m] = contact - math.sqrt(r2)
            m += 1
    return m


@nb.njit(cache=True, nogil=True, error_model="numpy")
def virial_and_energy(pos, vel, radius, mass, box, pair_i, pair_j, kappa):
    """(virial sum  sum_pairs r_ij . F_ij^elastic, kinetic energy, elastic energy).

    The virial uses the spring part kappa xi only; the dashpot part vanishes in a static
    packing and is excluded so that the pressure is a property of the configuration.
    """
    inv_box = 1.0 / box
    virial = 0.0
    elastic = 0.0
    for k in range(pair_i.shape[0]):
        i = pair_i[k]
        j = pair_j[k]
        dx, dy, dz = pair_displacement(pos, i, j, box, inv_box)
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        xi = radius[i] + radius[j] - r
        virial += kappa * xi * r
        elastic += 0.5 * kappa * xi * xi
    kinetic = 0.0
    for i in range(pos.shape[0]):
        kinetic += 0.5 * mass[i] * (vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
    return virial, kinetic, elastic
