"""Frictionless linear spring-dashpot normal forces and background damping.

For an overlapping pair (overlap xi = r_i + r_j - |r_ij| > 0, minimum image)
    F_ij = (kappa xi - gamma_n v_n) n_hat,   n_hat = r_ij / |r_ij|,  v_n = (v_i - v_j) . n_hat
and on every particle the background force -gamma_b v_i (DESIGN.md "Model"; paper
section 2). No tangential force, no rotation, no history.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .space import nearest_image


@nb.njit(cache=True, nogil=True)
def compute_forces(pos, vel, radius, box, start, neighbors, kappa, gamma_n, gamma_b, force):
    """Total force on every particle from the half Verlet list.

    pos, vel, force : (N, 3) float64 (force is overwritten)
    start, neighbors : CSR half list from `neighbors.build_list`
    Returns the number of overlapping pairs.
    """
    for i in range(pos.shape[0]):
        force[i, 0] = -gamma_b * vel[i, 0]
        force[i, 1] = -gamma_b * vel[i, 1]
        force[i, 2] = -gamma_b * vel[i, 2]
    return add_pair_forces(pos, vel, radius, box, start, neighbors, kappa, gamma_n, force)


@nb.njit(cache=True, nogil=True)
def add_pair_forces(pos, vel, radius, box, start, neighbors, kappa, gamma_n, force):
    """Add the spring-dashpot forces of all overlapping listed pairs to `force`."""
    n = pos.shape[0]
    half_box = 0.5 * box
    n_contacts = 0
    for i in range(n):
        xi = pos[i, 0]
        yi = pos[i, 1]
        zi = pos[i, 2]
        vxi = vel[i, 0]
        vyi = vel[i, 1]
        vzi = vel[i, 2]
        ri = radius[i]
        fxi = 0.0
        fyi = 0.0
        fzi = 0.0
        for k in range(start[i], start[i + 1]):
            j = neighbors[k]
            dx = nearest_image(xi - pos[j, 0], box, half_box)
            dy = nearest_image(yi - pos[j, 1], box, half_box)
            dz = nearest_image(zi - pos[j, 2], box, half_box)
            r2 = dx * dx + dy * dy + dz * dz
            contact = ri + radius[j]
            if r2 < contact * contact:
                r = math.sqrt(r2)
                inv_r = 1.0 / r
                nx = dx * inv_r
                ny = dy * inv_r
                nz = dz * inv_r
                v_n = (vxi - vel[j, 0]) * nx + (vyi - vel[j, 1]) * ny + (vzi - vel[j, 2]) * nz
                f_n = kappa * (contact - r) - gamma_n * v_n
                fx = f_n * nx
                fy = f_n * ny
                fz = f_n * nz
                fxi += fx
                fyi += fy
                fzi += fz
                force[j, 0] -= fx
                force[j, 1] -= fy
                force[j, 2] -= fz
                n_contacts += 1
        force[i, 0] += fxi
        force[i, 1] += fyi
        force[i, 2] += fzi
    return n_contacts


@nb.njit(cache=True, nogil=True)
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
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            dz = pos[i, 2] - pos[j, 2]
            dx -= box * np.rint(dx * inv_box)
            dy -= box * np.rint(dy * inv_box)
            dz -= box * np.rint(dz * inv_box)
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


@nb.njit(cache=True, nogil=True)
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
        dx = pos[i, 0] - pos[j, 0]
        dy = pos[i, 1] - pos[j, 1]
        dz = pos[i, 2] - pos[j, 2]
        dx -= box * np.rint(dx * inv_box)
        dy -= box * np.rint(dy * inv_box)
        dz -= box * np.rint(dz * inv_box)
        r = math.sqrt(dx * dx + dy * dy + dz * dz)
        xi = radius[i] + radius[j] - r
        virial += kappa * xi * r
        elastic += 0.5 * kappa * xi * xi
    kinetic = 0.0
    for i in range(pos.shape[0]):
        kinetic += 0.5 * mass[i] * (vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)
    return virial, kinetic, elastic
