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
def compute_forces(pos, vel, radius, box, owner, neighbors, n_pairs, kappa, gamma_n, gamma_b, force):
    """Total force on every particle from the half Verlet list.

    pos, vel, force : (N, 3) float64 (force is overwritten)
    owner, neighbors : pairs k < n_pairs of the half list from `neighbors.build_list`
    """
    for i in range(pos.shape[0]):
        force[i, 0] = -gamma_b * vel[i, 0]
        force[i, 1] = -gamma_b * vel[i, 1]
        force[i, 2] = -gamma_b * vel[i, 2]
    add_pair_forces(pos, vel, radius, box, owner, neighbors, n_pairs, kappa, gamma_n, force)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def add_pair_forces(pos, vel, radius, box, owner, neighbors, n_pairs, kappa, gamma_n, force):
    """Add the spring-dashpot forces of the overlapping listed pairs to `force`.

    The list is walked flat, pair k = (owner[k], neighbors[k]), and the contact test is a
    select rather than a branch: with ~80 % of listed pairs in contact, a short inner
    loop per particle and an unpredictable branch cost more than the arithmetic.
    """
    inv_box = 1.0 / box
    for k in range(n_pairs):
        i = owner[k]
        j = neighbors[k]
        dx, dy, dz = pair_displacement(pos, i, j, box, inv_box)
        contact = radius[i] + radius[j]
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        inv_r = 1.0 / r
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


@nb.njit(cache=True, nogil=True, error_model="numpy")
def contact_pairs(pos, radius, box, start, neighbors, pair_i, pair_j, overlap):
    """Extract the overlapping pairs of the Verlet list.

    pair_i, pair_j : (capacity,) int64 outputs; overlap : (capacity,) float64 output.
    Returns the pair count M (entries [:M] are valid), or -1 if capacity is too small.
    """
    n = pos.shape[0]
    inv_box = 1.0 / box
    m = 0
    capacity = pair_i.shape[0]
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            j = neighbors[k]
            dx, dy, dz = pair_displacement(pos, i, j, box, inv_box)
            r2 = dx * dx + dy * dy + dz * dz
            contact = radius[i] + radius[j]
            if r2 < contact * contact:
                if m >= capacity:
                    return -1
                if i < j:
                    pair_i[m] = i
                    pair_j[m] = j
                else:
                    pair_i[m] = j
                    pair_j[m] = i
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
