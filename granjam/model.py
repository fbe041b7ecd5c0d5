"""The model's small pure functions (paper sections 2 and 3, docs/design.md "Model"): species,
particle counts, masses, contact time and restitution of the linear spring-dashpot, the
Furnas model of the jamming density, and the box of a packing.

Everything is dimensionless: length in r_L (large radius = 1), mass in rho r_L^3 with
density 1, stiffness kappa = 1, time in sqrt(m_u / kappa). granjam.params re-exports every
name, the import path the package uses.
"""

from __future__ import annotations

import math

import numpy as np

#: species codes used everywhere (arrays of int8)
LARGE = 0
SMALL = 1

#: pair configurations whose contact times and restitution the model defines
PAIR_TYPES = ("LL", "SS", "LS")

#: monodisperse random-close-packing density used by the Furnas model (paper section 3)
PHI_MONO = 0.64

def particle_counts(n: int, delta: float, x_s: float) -> tuple[int, int]:
    """(n_large, n_small) for N particles at size ratio delta and small volume fraction x_s.

    N_S / N_L = x_s / ((1 - x_s) delta^3), N_L + N_S = N (paper section 2); N_S is
    rounded to the nearest integer. x_s = 1 gives only small particles.
    """
    if x_s >= 1.0:
        return 0, n
    if x_s <= 0.0:
        return n, 0
    ratio = x_s / ((1.0 - x_s) * delta**3)
    n_small = int(round(n * ratio / (1.0 + ratio)))
    return n - n_small, n_small


def realised_x_s(n_large: int, n_small: int, delta: float) -> float:
    """Small-particle volume fraction X_S = N_S delta^3 / (N_L + N_S delta^3) of actual counts
    (paper section 2): the X_S a run has after `particle_counts` rounded N_S."""
    small = n_small * delta**3
    total = n_large + small
    return float(small / total) if total > 0 else 0.0


#: relative tolerance of `species_from_radius`: radii within it of the largest are large
SPECIES_RTOL = 1e-9


def species_from_radius(radius) -> np.ndarray:
    """Species (N,) int8 inferred from radii: LARGE (0) where the radius equals the largest
    radius to a relative SPECIES_RTOL, SMALL (1) elsewhere; all LARGE for one size.

    The one rule of the package (engine, contact search, granjam.analyze); radius : (N,)
    in r_L. Raises ValueError for non-finite or non-positive radii.
    """
    radius = np.asarray(radius, dtype=np.float64)
    if radius.ndim != 1:
        raise ValueError(f"radius: expected shape (N,), got {radius.shape}")
    if radius.size == 0:
        return np.empty(0, np.int8)
    if not (np.all(np.isfinite(radius)) and radius.min() > 0.0):
        raise ValueError("radius: must be finite and > 0")
    r_max = radius.max()
    return np.where(radius >= r_max * (1.0 - SPECIES_RTOL), LARGE, SMALL).astype(np.int8)


def sphere_mass(radius):
    """Mass 4/3 pi r^3 of a sphere of density 1 (radius: scalar or array, in r_L)."""
    return 4.0 / 3.0 * math.pi * np.asarray(radius, dtype=np.float64) ** 3


def effective_mass(m_i: float, m_j: float) -> float:
    """m_ij = m_i m_j / (m_i + m_j)."""
    return m_i * m_j / (m_i + m_j)


def contact_time(m_ij: float, kappa: float = 1.0, gamma_n: float = 0.038) -> float:
    """Contact duration t_c = pi / sqrt(kappa/m_ij - eta^2), eta = gamma_n / (2 m_ij).

    Raises ValueError when the contact is overdamped (no rebound).
    """
    eta = gamma_n / (2.0 * m_ij)
    omega_sq = kappa / m_ij - eta * eta
    if omega_sq <= 0.0:
        raise ValueError(f"overdamped contact: kappa/m_ij = {kappa / m_ij:.4g} <= eta^2 = {eta * eta:.4g}")
    return math.pi / math.sqrt(omega_sq)


def restitution(m_ij: float, kappa: float = 1.0, gamma_n: float = 0.038) -> float:
    """Normal coefficient of restitution e_ij = exp(-eta t_c) (paper section 2)."""
    eta = gamma_n / (2.0 * m_ij)
    return math.exp(-eta * contact_time(m_ij, kappa, gamma_n))


def pair_masses(delta: float) -> dict[str, float]:
    """Effective masses m_LL, m_SS, m_LS for size ratio delta."""
    m_large = 4.0 / 3.0 * math.pi
    m_small = m_large * delta**3
    return {
        "LL": effective_mass(m_large, m_large),
        "SS": effective_mass(m_small, m_small),
        "LS": effective_mass(m_large, m_small),
    }


def pair_types_present(n_large: int, n_small: int) -> tuple[str, ...]:
    """The pair configurations that can occur with these particle counts."""
    present = []
    if n_large >= 2:
        present.append("LL")
    if n_small >= 2:
        present.append("SS")
    if n_large >= 1 and n_small >= 1:
        present.append("LS")
    return tuple(present)


def min_contact_time(delta: float, n_large: int, n_small: int, kappa: float = 1.0, gamma_n: float = 0.038) -> float:
    """Smallest t_c among the pair types present (sets the time step)."""
    masses = pair_masses(delta)
    return min(contact_time(masses[p], kappa, gamma_n) for p in pair_types_present(n_large, n_small))


# --------------------------------------------------------------------------- Furnas model


def furnas_x_star(phi_mono: float = PHI_MONO) -> float:
    """X*_S = (1 - phi_m) / (2 - phi_m), where the Furnas branches meet (paper section 3)."""
    return (1.0 - phi_mono) / (2.0 - phi_mono)


def furnas_lower(x_s, phi_mono: float = PHI_MONO):
    """Large-dominated branch phi_J = phi_m / (1 - X_S), valid for X_S < X*_S."""
    return phi_mono / (1.0 - np.asarray(x_s, dtype=np.float64))


def furnas_upper(x_s, phi_mono: float = PHI_MONO):
    """Both-species branch phi_J = phi_m / (phi_m + (1 - phi_m) X_S)."""
    return phi_mono / (phi_mono + (1.0 - phi_mono) * np.asarray(x_s, dtype=np.float64))


def furnas_phi_j(x_s, phi_mono: float = PHI_MONO):
    """First-transition Furnas line: lower branch below X*_S, upper branch above."""
    x_s = np.asarray(x_s, dtype=np.float64)
    return np.where(x_s < furnas_x_star(phi_mono), furnas_lower(np.minimum(x_s, 0.999), phi_mono),
                    furnas_upper(x_s, phi_mono))


def furnas_second_line(x_s, phi_mono: float = PHI_MONO):
    """The additional line from (X*_S, phi_J(X*_S)) to density one at X_S = 0 (paper section 3)."""
    x_star = furnas_x_star(phi_mono)
    top = phi_mono * (2.0 - phi_mono)
    x_s = np.asarray(x_s, dtype=np.float64)
    return np.where(x_s <= x_star, 1.0 - (1.0 - top) * x_s / x_star, np.nan)


def radii_and_species(n_large: int, n_small: int, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """radius (N,) float64 and species (N,) int8 (0 large, 1 small), large first."""
    species = np.concatenate([np.full(n_large, LARGE, np.int8), np.full(n_small, SMALL, np.int8)])
    radius = np.where(species == LARGE, 1.0, delta).astype(np.float64)
    return radius, species


def box_length(radius: np.ndarray, phi: float) -> float:
    """Cubic box edge L such that the particle volume fraction is phi."""
    return (particle_volume(radius) / phi) ** (1.0 / 3.0)


def particle_volume(radius: np.ndarray) -> float:
    """Total sphere volume sum(4/3 pi r^3), exactly rounded (math.fsum): independent of the
    particle order, so that a re-ordered (checkpointed) state gives the same box bit for bit."""
    return math.fsum((4.0 / 3.0 * math.pi * np.asarray(radius, dtype=np.float64) ** 3).tolist())
