"""Run parameters and the model's small pure functions (paper section 2, docs/design.md "Model").

Everything is dimensionless: length in r_L (large radius = 1), mass in rho r_L^3 with
density 1, stiffness kappa = 1, time in sqrt(m_u / kappa).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

import numpy as np

#: species codes used everywhere (arrays of int8)
LARGE = 0
SMALL = 1

#: pair configurations whose contact times and restitution the model defines
PAIR_TYPES = ("LL", "SS", "LS")

#: monodisperse random-close-packing density used by the Furnas model (paper section 3)
PHI_MONO = 0.64

#: the largest time-step fraction of the smallest contact time that is accepted; the
#: linear spring alone goes unstable at dt = t_c * 2/pi, and accuracy is lost long before
DT_FRACTION_LIMIT = 0.1

#: the run protocols (RunParams.protocol): MD at finite rates, or FIRE minimisations
PROTOCOLS = ("dynamic", "quasistatic", "quasistatic_unload")

#: Verlet skin (r_L) of each standard benchmark scene, (delta, x_s, skin): the fastest skin
#: of the throughput-against-skin measurement `python benchmarks/skin_table.py`, whose
#: results are benchmarks/results/skin.json (its "table"; tests/test_skin.py checks that
#: this copy equals it). `default_skin` picks a row for any (delta, x_s).
SKIN_TABLE = (
    (1.0, 0.0, 0.15),
    (0.73, 0.4, 0.15),
    (0.15, 0.1, 0.035),
    (0.15, 0.4, 0.02),
)


class ParameterError(ValueError):
    """A run parameter is out of range; the message names the field."""

    def __init__(self, field_name: str, message: str):
        self.field = field_name
        super().__init__(f"{field_name}: {message}")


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


def default_skin(delta: float, x_s: float) -> float:
    """Verlet skin (r_L) for a (delta, x_s) packing, from the measured SKIN_TABLE.

    One species (x_s = 0, x_s = 1 or delta = 1): the monodisperse row, scaled by the
    particles' radius (1, or delta when x_s = 1). Two species: the bidisperse row nearest
    in delta, then in x_s. Used by RunParams when its skin is not set, and by
    `python -m granjam.bench`, so that the benchmark times the protocol's skin.
    """
    mono = [row for row in SKIN_TABLE if row[0] == 1.0 or row[1] == 0.0]
    if x_s <= 0.0 or delta >= 1.0:
        return mono[0][2]
    if x_s >= 1.0:
        return mono[0][2] * delta
    rows = [row for row in SKIN_TABLE if row not in mono]
    best = min(rows, key=lambda row: (round(abs(row[0] - delta), 9), round(abs(row[1] - x_s), 9)))
    return best[2]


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
    return np.where(x_s < furnas_x_star(phi_mono), furnas_lower(np.minimum(x_s, 0.999), phi_mono), furnas_upper(x_s, phi_mono))


def furnas_second_line(x_s, phi_mono: float = PHI_MONO):
    """The additional line from (X*_S, phi_J(X*_S)) to density one at X_S = 0 (paper section 3)."""
    x_star = furnas_x_star(phi_mono)
    top = phi_mono * (2.0 - phi_mono)
    x_s = np.asarray(x_s, dtype=np.float64)
    return np.where(x_s <= x_star, 1.0 - (1.0 - top) * x_s / x_star, np.nan)


#: nodes of the default phi bounds (docs/design.md "Jamming diagram"): phi_0 and phi_max
#: per (delta, x_s), from benchmarks/results/phi_bounds_rule.json, made by
#: `python benchmarks/phi_bounds_prescan.py --derive` from a measured pre-scan
#: (benchmarks/results/phi_bounds_prescan.json) and the N = 6000 runs of
#: benchmarks/results/paper_reproduction.json: phi_0 = phi_unjammed - 0.04,
#: phi_max = min(0.92, phi_jammed + 0.05), and 0.92 where a second line was seen (two
#: transitions, or a jamming range wider than 0.03); rows delta, columns x_s
BOUNDS_DELTA = (0.15, 0.2, 0.25, 0.3, 0.41, 0.5, 0.73, 1.0)
BOUNDS_X_S = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 0.9, 1.0)
BOUNDS_PHI_0 = (
    (0.600, 0.600, 0.670, 0.680, 0.700, 0.721, 0.677, 0.606, 0.606, 0.600),  # delta = 0.15
    (0.600, 0.634, 0.686, 0.670, 0.718, 0.708, 0.667, 0.626, 0.606, 0.600),  # delta = 0.2
    (0.600, 0.622, 0.656, 0.684, 0.696, 0.690, 0.662, 0.632, 0.622, 0.600),  # delta = 0.25
    (0.600, 0.624, 0.640, 0.676, 0.684, 0.676, 0.654, 0.628, 0.618, 0.600),  # delta = 0.3
    (0.600, 0.612, 0.624, 0.642, 0.648, 0.648, 0.636, 0.616, 0.610, 0.600),  # delta = 0.41
    (0.600, 0.606, 0.614, 0.624, 0.630, 0.628, 0.624, 0.614, 0.612, 0.600),  # delta = 0.5
    (0.600, 0.604, 0.600, 0.603, 0.606, 0.605, 0.604, 0.608, 0.604, 0.600),  # delta = 0.73
    (0.600, 0.600, 0.600, 0.600, 0.600, 0.600, 0.600, 0.600, 0.600, 0.600),  # delta = 1
)
BOUNDS_PHI_MAX = (
    (0.696, 0.920, 0.920, 0.920, 0.920, 0.822, 0.778, 0.698, 0.698, 0.696),  # delta = 0.15
    (0.696, 0.920, 0.920, 0.920, 0.814, 0.804, 0.762, 0.720, 0.698, 0.696),  # delta = 0.2
    (0.696, 0.920, 0.920, 0.782, 0.796, 0.786, 0.758, 0.726, 0.714, 0.696),  # delta = 0.25
    (0.696, 0.920, 0.920, 0.776, 0.782, 0.774, 0.750, 0.720, 0.710, 0.696),  # delta = 0.3
    (0.696, 0.920, 0.738, 0.742, 0.746, 0.746, 0.734, 0.716, 0.706, 0.696),  # delta = 0.41
    (0.696, 0.710, 0.716, 0.724, 0.730, 0.728, 0.722, 0.712, 0.704, 0.696),  # delta = 0.5
    (0.696, 0.698, 0.701, 0.704, 0.700, 0.706, 0.705, 0.700, 0.698, 0.696),  # delta = 0.73
    (0.696, 0.696, 0.696, 0.696, 0.696, 0.696, 0.696, 0.696, 0.696, 0.696),  # delta = 1
)


def default_phi_bounds(delta: float, x_s: float) -> tuple[float, float]:
    """Default (phi_0, phi_max) that bracket the transitions at (delta, x_s).

    Bilinear interpolation in the measured node table BOUNDS_* (delta in [0.15, 1],
    x_s in [0, 1]; delta below 0.15 takes the delta = 0.15 row), phi_0 rounded down and
    phi_max up to 0.001. The nodes hold the margins: 0.04 below the highest phi at which
    a fast (rate 1e-4) unloading was unjammed, 0.05 above the lowest phi at which it
    was jammed, phi_max at most 0.92 and 0.92 where the small particles jam apart (the
    second line, whose transition moves up at slower rates; docs/design.md "Jamming diagram").
    """
    d = min(max(float(delta), BOUNDS_DELTA[0]), BOUNDS_DELTA[-1])
    x = min(max(float(x_s), 0.0), 1.0)
    i = min(int(np.searchsorted(BOUNDS_DELTA, d, side="right")) - 1, len(BOUNDS_DELTA) - 2)
    j = min(int(np.searchsorted(BOUNDS_X_S, x, side="right")) - 1, len(BOUNDS_X_S) - 2)
    u = (d - BOUNDS_DELTA[i]) / (BOUNDS_DELTA[i + 1] - BOUNDS_DELTA[i])
    v = (x - BOUNDS_X_S[j]) / (BOUNDS_X_S[j + 1] - BOUNDS_X_S[j])

    def at(table):
        return ((1 - u) * (1 - v) * table[i][j] + u * (1 - v) * table[i + 1][j]
                + (1 - u) * v * table[i][j + 1] + u * v * table[i + 1][j + 1])

    phi_0 = math.floor(at(BOUNDS_PHI_0) * 1000 + 1e-6) / 1000
    phi_max = math.ceil(at(BOUNDS_PHI_MAX) * 1000 - 1e-6) / 1000
    return phi_0, phi_max


# --------------------------------------------------------------------------- run parameters


#: Fields that decide only whether a run fails, never what a finished run returns (a run
#: that finishes within a step cap is bit for bit the same under any larger cap). They
#: enter a run's identity (RunParams.identity: run id, checkpoints) at these fixed values,
#: the cap's default when ids were first made, so a spec that raises the cap keeps its
#: store: done runs stay done and failed ones resume from their last checkpoint.
LIMIT_FIELDS = {"fire_max_steps": 1_000_000}


# --------------------------------------------------------------------------- what each field means

#: units of the model (module docstring), as the field table and the store attributes write them
UNIT_TIME = "(rho r_L^3 / kappa)^(1/2)"
UNIT_RATE = "(kappa / (rho r_L^3))^(1/2)"  # packing fraction per unit time
UNIT_VELOCITY = "r_L (kappa / (rho r_L^3))^(1/2)"
UNIT_ENERGY = "kappa r_L^2"
UNIT_DAMPING = "(rho r_L^3 kappa)^(1/2)"  # force per velocity


@dataclass(frozen=True)
class ValueRange:
    """An interval of accepted values of a number; ``str()`` is how messages and the docs state it.

    Parameters
    ----------
    low, high : float or None
        The bounds; None: unbounded on that side.
    low_open, high_open : bool
        True when the bound itself is refused.
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value) -> bool:
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        if self.high is not None and (value >= self.high if self.high_open else value > self.high):
            return False
        return True

    def __str__(self) -> str:
        if self.low is not None and self.high is not None:
            return f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {self.high:g}"
        return "any"


POSITIVE = ValueRange(0.0, low_open=True)
NON_NEGATIVE = ValueRange(0.0)
AT_LEAST_ONE = ValueRange(1)


@dataclass(frozen=True)
class FieldInfo:
    """What one RunParams field is: the field table FIELD_INFO holds one per field.

    Parameters
    ----------
    unit : str
        Its unit in the model's units ("1": a dimensionless number).
    meaning : str
        What it sets, with the paper section or design-document section.
    range : ValueRange or None
        The values RunParams accepts on their own (its validation states this range).
    choices : tuple of str
        The accepted values of a string field.
    constraint : str
        Rules that involve other fields.
    default : str
        How RunParams resolves a default of None.
    """

    unit: str
    meaning: str
    range: ValueRange | None = None
    choices: tuple[str, ...] = ()
    constraint: str = ""
    default: str = ""

    @property
    def valid(self) -> str:
        """The accepted values in words: the range or choices, then the constraint."""
        parts = [f"one of {', '.join(map(repr, self.choices))}"] if self.choices else []
        if self.range is not None:
            parts.append(str(self.range))
        if self.constraint:
            parts.append(self.constraint)
        return "; ".join(parts)


_PHI_BOUNDS_DEFAULT = "default_phi_bounds(delta, x_s): a measured node table (design.md \"Jamming diagram\")"

#: the meaning, unit and accepted values of every RunParams field (docs/reference/spec-fields.md is
#: generated from it; RunParams' validation messages state these ranges)
FIELD_INFO = {
    "n": FieldInfo("1", "number of particles N, large and small together (paper section 2)", ValueRange(2),
                   constraint="the box edge at phi_max must exceed 2 (2 r_max + skin), the minimum-image limit"),
    "delta": FieldInfo("1", "size ratio r_S / r_L of the small to the large radius (paper section 2)",
                       ValueRange(0.0, 1.0, low_open=True)),
    "x_s": FieldInfo("1", "volume concentration of small particles X_S = N_S delta^3 / (N_L + N_S delta^3); "
                          "N_S is rounded to the nearest integer (paper section 2)", ValueRange(0.0, 1.0)),
    "seed": FieldInfo("1", "seed of the random placement and initial velocities; runs that differ only in it "
                           "are replicas", ValueRange(0)),
    "kappa": FieldInfo("kappa", "stiffness of the linear spring F_n = kappa xi - gamma_n v_n of a contact with "
                                "overlap xi (paper section 2); 1 sets the unit of force", POSITIVE),
    "gamma_n": FieldInfo(UNIT_DAMPING, "normal dashpot coefficient of a contact (paper section 2)", NON_NEGATIVE,
                         constraint="no pair type present may be overdamped: (gamma_n / (2 m_ij))^2 < kappa / m_ij"),
    "gamma_b": FieldInfo(UNIT_DAMPING, "background damping: a force -gamma_b v on every particle (paper section 2)",
                         NON_NEGATIVE),
    "dt_fraction": FieldInfo("1", "time step dt as a fraction of the smallest contact time t_c,min of the pair "
                                  "types present; quasi-static protocols: FIRE's initial step",
                             ValueRange(0.0, DT_FRACTION_LIMIT, low_open=True)),
    "phi_ini": FieldInfo("1", "packing fraction of the random placement (overlaps allowed)",
                         ValueRange(0.0, 1.0, low_open=True, high_open=True), constraint="below phi_0"),
    "phi_0": FieldInfo("1", "lowest packing fraction: end of the compression, start of the loading and end of the "
                            "unloading; below the jamming densities", constraint="phi_ini < phi_0 < phi_max",
                       default=_PHI_BOUNDS_DEFAULT),
    "phi_max": FieldInfo("1", "highest packing fraction, where the loading turns into the unloading",
                         ValueRange(high=1.0, high_open=True), constraint="above phi_0",
                         default=_PHI_BOUNDS_DEFAULT),
    "rate_compress": FieldInfo(UNIT_RATE, "compression rate from phi_ini to phi_0, in packing fraction per unit "
                                          "time", POSITIVE),
    "rate_load": FieldInfo(UNIT_RATE, "loading rate from phi_0 to phi_max (dynamic and quasistatic_unload)",
                           POSITIVE),
    "rate_unload": FieldInfo(UNIT_RATE, "unloading rate from phi_max back to phi_0 (dynamic)", POSITIVE,
                             default="rate_load / 10, as in the paper"),
    "phi_step": FieldInfo("1", "spacing of the sample grid phi = k phi_step on both branches; quasi-static "
                               "protocols: the affine step", POSITIVE,
                          constraint="at most (phi_max - phi_0) / 4, so that at least 4 samples lie between them"),
    "v_ini": FieldInfo(UNIT_VELOCITY, "initial velocity components are uniform in [-v_ini, v_ini]", NON_NEGATIVE),
    "relax_ke": FieldInfo(UNIT_ENERGY, "the relaxation at phi_0 ends when the kinetic energy per particle falls "
                                       "below it (dynamic)", NON_NEGATIVE),
    "relax_max_time": FieldInfo(UNIT_TIME, "longest relaxation at phi_0 (dynamic)", POSITIVE),
    "skin": FieldInfo("r_L", "Verlet skin of the neighbour list; changes the cost of a run, not its result",
                      POSITIVE, default="default_skin(delta, x_s): the measured fastest skin of the nearest "
                                        "benchmark scene"),
    "overlap_limit": FieldInfo("1", "a run fails when an overlap exceeds this multiple of the smaller radius "
                                    "(after the compression)", POSITIVE),
    "keep_every": FieldInfo("1", "spacing in phi of the coarse kept configurations of the unloading", POSITIVE),
    "adaptive_speedup": FieldInfo("1", "the unloading runs this many times faster away from transitions; 1 is the "
                                       "fixed-rate protocol (dynamic)", ValueRange(1.0)),
    "near_distance": FieldInfo("1", "near a transition when the pressure extrapolated from the last two samples "
                                    "vanishes within this distance in phi (dynamic)", POSITIVE),
    "near_change": FieldInfo("1", "near a transition when the fraction of large or of small particles in contact "
                                  "changed by more than this over the last grid interval; quasi-static: unloading "
                                  "intervals with a larger change of n_L or n_S are bisected", POSITIVE),
    "refine": FieldInfo("1", "sub-samples of the contact observables per grid interval near a transition: the "
                             "run's fine series (dynamic)", AT_LEAST_ONE),
    "protocol": FieldInfo("", "dynamic: MD at finite rates; quasistatic: affine steps with a FIRE 2.0 minimisation "
                              "at every sample of both branches; quasistatic_unload: dynamic loading, quasi-static "
                              "unloading (design.md \"Quasi-static protocol\")", choices=PROTOCOLS),
    "fire_force_tol": FieldInfo("1", "a FIRE minimisation converges at max |F_i| <= fire_force_tol x the mean "
                                     "contact force (quasi-static)", POSITIVE),
    "fire_max_steps": FieldInfo("1", "most FIRE steps of one minimisation before the run fails (quasi-static); "
                                     "not part of a run's identity: raising it keeps a store's done runs",
                                AT_LEAST_ONE),
    "phi_resolution": FieldInfo("1", "quasi-static unloading intervals where n_L or n_S changes by more than "
                                     "near_change are bisected down to this spacing in phi", POSITIVE),
}


@dataclass(frozen=True)
class RunParams:
    """All parameters of one (delta, x_s, seed) compression run, validated on creation.

    Every field is a keyword argument with a default; FIELD_INFO holds the unit, accepted
    values and meaning of each (the reference page "Spec fields" is made from it). Rates are
    packing-fraction changes per unit (dimensionless) time. phi_0 and phi_max default to
    `default_phi_bounds(delta, x_s)`; rate_unload defaults to rate_load / 10; skin (Verlet
    skin, r_L) defaults to `default_skin(delta, x_s)`, the measured fastest skin of the
    nearest benchmark scene (benchmarks/results/skin.json); it changes the cost of a run,
    not its physics (the list always holds every contact).

    Adaptive unloading (granjam.protocol): away from a transition the unloading rate is
    raised by `adaptive_speedup` (1 = the fixed-rate protocol, the default). The default
    rates (rate_unload 3e-5, loading 10x faster) and 4 sub-samples near transitions are
    justified by the speed-versus-error study (docs/studies/speed-vs-error.md): the
    adaptive option did not pay at delta >= 0.73. The packing counts as near
    a transition when the pressure, extrapolated linearly from the last two samples,
    vanishes within near_distance in phi, or when the fraction of large or of small
    particles in contact changed by more than near_change over the last grid interval.
    Near a transition each grid interval is also split into `refine` sub-samples of the
    contact observables (the run's `fine` series).

    protocol = "quasistatic" (granjam.protocol, docs/design.md "Quasi-static protocol")
    replaces the relaxation, loading and unloading by affine steps of phi_step, each
    followed by a FIRE 2.0 minimisation (max |F_i| <= fire_force_tol x the mean contact
    force, or no overlap above granjam.engine.fire.OVERLAP_TOL; at most fire_max_steps
    steps), and bisects every unloading interval where n_L or n_S changes by more than
    near_change down to phi_resolution. The rate and time-step fields then only drive the
    compression to phi_0 (dt is FIRE's starting step; its largest is 10 dt).
    protocol = "quasistatic_unload" loads dynamically instead (at rate_load, from the
    minimised state at phi_0), minimises at phi_max and unloads as "quasistatic" does: the
    quasi-static loading's minimisations, through the loading's own jamming region, are
    three quarters of that protocol's FIRE steps (docs/design.md "Quasi-static protocol").

    Raises
    ------
    ParameterError
        When a field has the wrong type or is outside its accepted values; the error's
        `field` names it.
    """

    n: int = 6000
    delta: float = 1.0
    x_s: float = 0.0
    seed: int = 0
    kappa: float = 1.0
    gamma_n: float = 0.038
    gamma_b: float = 0.038
    dt_fraction: float = 0.02
    phi_ini: float = 0.3
    phi_0: float | None = None
    phi_max: float | None = None
    rate_compress: float = 1e-3
    rate_load: float = 3e-4
    rate_unload: float | None = None
    phi_step: float = 1e-3
    v_ini: float = 1.0
    relax_ke: float = 1e-8
    relax_max_time: float = 2000.0
    skin: float | None = None
    overlap_limit: float = 1.0
    keep_every: float = 0.01
    adaptive_speedup: float = 1.0
    near_distance: float = 0.01
    near_change: float = 0.03
    refine: int = 4
    protocol: str = "dynamic"
    fire_force_tol: float = 1e-6
    fire_max_steps: int = 10_000_000
    phi_resolution: float = 1e-4

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "protocol":
                if value not in FIELD_INFO["protocol"].choices:
                    raise ParameterError("protocol", f"must be {FIELD_INFO['protocol'].valid}, got {value!r}")
            elif f.name in ("n", "seed", "refine", "fire_max_steps"):
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                    raise ParameterError(f.name, f"must be an integer, got {value!r}")
                set_(f.name, int(value))
            elif value is not None:
                if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                    raise ParameterError(f.name, f"must be a number, got {value!r}")
                value = float(value)
                if not math.isfinite(value):
                    raise ParameterError(f.name, f"must be finite, got {value!r}")
                set_(f.name, value)
        self._check_range("delta", "size ratio ")
        self._check_range("x_s", "small-particle volume concentration ")
        if self.n not in FIELD_INFO["n"].range:
            raise ParameterError("n", f"need at least {FIELD_INFO['n'].range.low} particles, got {self.n}")
        self._check_range("seed")
        if self.skin is None:
            set_("skin", default_skin(self.delta, self.x_s))
        for name in ("kappa", "rate_compress", "rate_load", "phi_step", "skin", "overlap_limit", "keep_every",
                     "relax_max_time", "gamma_n", "gamma_b", "v_ini", "relax_ke", "fire_force_tol", "phi_resolution",
                     "fire_max_steps"):
            self._check_range(name)
        self._check_range("refine", "sub-samples per grid interval ")
        self._check_range("adaptive_speedup", suffix=" (1 = fixed rate)")
        self._check_range("near_distance")
        self._check_range("near_change")
        if self.dt_fraction not in FIELD_INFO["dt_fraction"].range:
            t_c = self._contact_time_min_or_nan()
            raise ParameterError(
                "dt_fraction",
                f"time step must be {FIELD_INFO['dt_fraction'].range} of the smallest contact time "
                f"t_c,min = {t_c:.4g}; {self.dt_fraction} gives dt = {self.dt_fraction * t_c:.4g}, "
                f"the limit is dt = {DT_FRACTION_LIMIT * t_c:.4g}",
            )
        phi_0, phi_max = default_phi_bounds(self.delta, self.x_s)
        if self.phi_0 is None:
            set_("phi_0", phi_0)
        if self.phi_max is None:
            set_("phi_max", phi_max)
        if self.rate_unload is None:
            set_("rate_unload", self.rate_load / 10.0)
        self._check_range("rate_unload")
        self._check_range("phi_ini")
        if not self.phi_ini < self.phi_0:
            raise ParameterError("phi_0", f"must exceed phi_ini = {self.phi_ini}, got {self.phi_0}")
        if not self.phi_0 < self.phi_max:
            raise ParameterError("phi_0", f"must be below phi_max = {self.phi_max}, got {self.phi_0}")
        self._check_range("phi_max")
        if self.phi_step > (self.phi_max - self.phi_0) / 4:
            raise ParameterError("phi_step", f"{self.phi_step} leaves fewer than 4 samples between phi_0 and phi_max")
        n_large, n_small = self.counts
        try:
            min_contact_time(self.delta, n_large, n_small, self.kappa, self.gamma_n)
        except ValueError as err:
            raise ParameterError("gamma_n", str(err)) from None
        # the minimum image needs a box edge above twice the largest cut-off at phi_max
        radius, _ = radii_and_species(n_large, n_small, self.delta)
        need = 2.0 * (2.0 * float(radius.max()) + self.skin)
        box_min = box_length(radius, self.phi_max)
        if box_min <= need:
            raise ParameterError("n", f"{self.n} particles give a box edge {box_min:.3g} at phi_max = {self.phi_max}, "
                                      f"below the minimum-image limit {need:.3g}; use more particles")

    def _check_range(self, name: str, prefix: str = "", suffix: str = "") -> None:
        """Raise a ParameterError naming `name` when its value is outside FIELD_INFO[name].range."""
        value = getattr(self, name)
        if value not in FIELD_INFO[name].range:
            raise ParameterError(name, f"{prefix}must be {FIELD_INFO[name].range}{suffix}, got {value}")

    def _contact_time_min_or_nan(self) -> float:
        try:
            return min_contact_time(self.delta, *particle_counts(self.n, self.delta, self.x_s), self.kappa, self.gamma_n)
        except ValueError:
            return float("nan")

    @property
    def counts(self) -> tuple[int, int]:
        """(n_large, n_small)."""
        return particle_counts(self.n, self.delta, self.x_s)

    @property
    def r_small(self) -> float:
        """Radius of a small particle in r_L (= delta)."""
        return self.delta

    @property
    def contact_time_min(self) -> float:
        """Smallest contact time t_c of the pair types present, in (rho r_L^3 / kappa)^(1/2)."""
        return min_contact_time(self.delta, *self.counts, self.kappa, self.gamma_n)

    @property
    def dt(self) -> float:
        """Time step: dt_fraction of the smallest contact time among the pair types present."""
        return self.dt_fraction * self.contact_time_min

    def to_dict(self) -> dict:
        """Plain dict of every field (resolved defaults), for storage."""
        return dataclasses.asdict(self)

    def identity(self) -> dict:
        """to_dict() with the LIMIT_FIELDS at their fixed identity values: what a run's id
        and its checkpoints are keyed on, so raising a step cap reruns only failed runs."""
        return {**self.to_dict(), **LIMIT_FIELDS}

    @classmethod
    def from_dict(cls, values: dict) -> "RunParams":
        """Build from a mapping of field names to values.

        Parameters
        ----------
        values : dict
            {field name: value}; fields left out take their defaults.

        Returns
        -------
        RunParams

        Raises
        ------
        ParameterError
            For an unknown key (naming it) or an invalid value.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ParameterError(unknown[0], f"unknown run parameter (known: {', '.join(sorted(known))})")
        return cls(**values)

    def replace(self, **changes) -> "RunParams":
        """A copy with the given fields changed, validated again."""
        return dataclasses.replace(self, **changes)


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


__all__ = [
    "LARGE", "SMALL", "PAIR_TYPES", "PROTOCOLS", "PHI_MONO", "DT_FRACTION_LIMIT", "SKIN_TABLE", "ParameterError",
    "RunParams", "LIMIT_FIELDS", "FIELD_INFO", "FieldInfo", "ValueRange", "UNIT_TIME", "UNIT_RATE", "UNIT_VELOCITY",
    "UNIT_ENERGY", "UNIT_DAMPING",
    "particle_counts", "realised_x_s", "SPECIES_RTOL", "species_from_radius", "sphere_mass",
    "effective_mass", "contact_time", "restitution", "pair_masses",
    "pair_types_present", "min_contact_time", "default_skin", "furnas_x_star", "furnas_lower", "furnas_upper",
    "furnas_phi_j", "furnas_second_line", "default_phi_bounds", "BOUNDS_DELTA", "BOUNDS_X_S", "radii_and_species",
    "box_length",
    "particle_volume",
]
