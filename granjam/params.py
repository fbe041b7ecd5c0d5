"""Run parameters (RunParams) and their measured defaults (default_skin, default_phi_bounds).

Everything is dimensionless: length in r_L (large radius = 1), mass in rho r_L^3 with
density 1, stiffness kappa = 1, time in sqrt(m_u / kappa). The model's pure functions
(granjam.model) and the field table (granjam.field_info) are re-exported here: granjam.params
is the import path of every name in __all__.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

import numpy as np

from . import calibration as _calibration
from .field_info import (
    DT_FRACTION_LIMIT,
    FIELD_INFO,
    PROTOCOLS,
    UNIT_DAMPING,
    UNIT_ENERGY,
    UNIT_RATE,
    UNIT_TIME,
    UNIT_VELOCITY,
    FieldInfo,
    ValueRange,
)
from .model import (
    LARGE,
    PAIR_TYPES,
    PHI_MONO,
    SMALL,
    SPECIES_RTOL,
    box_length,
    contact_time,
    effective_mass,
    furnas_lower,
    furnas_phi_j,
    furnas_second_line,
    furnas_upper,
    furnas_x_star,
    min_contact_time,
    pair_masses,
    pair_types_present,
    particle_counts,
    particle_volume,
    radii_and_species,
    realised_x_s,
    restitution,
    species_from_radius,
    sphere_mass,
)

#: Verlet skin (r_L) of each standard benchmark scene, (delta, x_s, skin): the fastest skin of
#: the throughput-against-skin measurement, read from the package data file
#: granjam/data/skin.json (written by studies/calibration/skin_table.py; granjam.calibration).
#: `default_skin` picks a row for any (delta, x_s).
SKIN_TABLE: tuple[tuple[float, float, float], ...] = tuple(tuple(row) for row in _calibration.values("skin")["table"])


class ParameterError(ValueError):
    """A run parameter is out of range; the message names the field."""

    def __init__(self, field_name: str, message: str):
        self.field = field_name
        super().__init__(f"{field_name}: {message}")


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


#: nodes of the default phi bounds (docs/design.md "Jamming diagram"): phi_0 and phi_max per
#: (delta, x_s), rows delta, columns x_s, read from the package data file
#: granjam/data/phi_bounds.json, which `python studies/calibration/phi_bounds_prescan.py --derive`
#: writes from a measured pre-scan (studies/results/phi_bounds_prescan.json) and the N = 6000
#: runs of studies/results/paper_reproduction.json: phi_0 = phi_unjammed - 0.04,
#: phi_max = min(0.92, phi_jammed + 0.05), and 0.92 where a second line was seen (two
#: transitions, or a jamming range wider than 0.03)
_BOUNDS = _calibration.values("phi_bounds")
BOUNDS_DELTA: tuple[float, ...] = tuple(_BOUNDS["delta"])
BOUNDS_X_S: tuple[float, ...] = tuple(_BOUNDS["x_s"])
BOUNDS_PHI_0: tuple[tuple[float, ...], ...] = tuple(tuple(row) for row in _BOUNDS["phi_0"])
BOUNDS_PHI_MAX: tuple[tuple[float, ...], ...] = tuple(tuple(row) for row in _BOUNDS["phi_max"])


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

#: Fields added after stores existed, {name: default}: at their default they are left out of
#: RunParams.to_dict() (and so of identity(), run ids, checkpoints, run records and store
#: attributes), so every run made before a field existed keeps its id and its records, and a
#: new default store equals one written before; from_dict fills them in again.
OMITTED_AT_DEFAULT = {"order_seed": 0}

#: fire_force_tol by protocol when a run does not set it. The quasi-static protocols converge
#: at max |F_i| <= 1e-4 x the mean contact force: over ensembles of 8 seeds at delta 0.15,
#: X_S 0.2 it gives phi_J^L and phi_J^S within 0.6 standard errors of 1e-6 at N = 1000 and
#: 2000, for 0.45-0.50x the FIRE steps (docs/studies/path-dependence.md). The dynamic
#: protocol never minimises; it keeps 1e-6, the value its run ids were made with, so that a
#: dynamic run's id and store do not move with the quasi-static default.
DEFAULT_FIRE_FORCE_TOL = {"dynamic": 1e-6, "quasistatic": 1e-4, "quasistatic_unload": 1e-4}


def default_fire_force_tol(protocol: str) -> float:
    """fire_force_tol of a run of `protocol` that does not set it (DEFAULT_FIRE_FORCE_TOL).

    Parameters
    ----------
    protocol : str
        One of PROTOCOLS.

    Returns
    -------
    float
        max |F_i| over the mean contact force at which a FIRE minimisation has converged.
    """
    return DEFAULT_FIRE_FORCE_TOL[protocol]


#: the largest order_seed (stored as int64, as seeds are)
_INT64_MAX = 2**63 - 1


@dataclass(frozen=True)
class RunParams:
    """All parameters of one (delta, x_s, seed) compression run, validated on creation.

    Every field is a keyword argument with a default. FIELD_INFO holds each field's unit,
    accepted values and meaning, and is the reference (the page "Spec fields" is made from
    it); the list below names the fields in short. Units are the model's (module docstring):
    length r_L, time T = (rho r_L^3 / kappa)^(1/2); rates are packing fraction per T.

    Parameters
    ----------
    n : int
        Number of particles N, large and small together.
    delta : float
        Size ratio r_S / r_L, in (0, 1].
    x_s : float
        Small-particle volume concentration X_S, in [0, 1].
    seed : int
        Seed of the random placement and initial velocities (replicas differ only in it).
    order_seed : int
        0 keeps the engine's particle order; k > 0 moves the origin of the engine's locality
        sort by a seeded fraction of its cell (protocol.skeleton.sort_shift): the same physical
        start state, another array order at every list build (and so another floating-point
        summation order for the integrator and FIRE).
    kappa : float
        Contact stiffness, kappa (1 sets the unit of force).
    gamma_n, gamma_b : float
        Normal dashpot and background damping coefficients, (rho r_L^3 kappa)^(1/2).
    dt_fraction : float
        Time step as a fraction of the smallest contact time, in (0, 0.1].
    phi_ini, phi_0, phi_max : float
        Packing fractions: the random placement, the lowest and the highest of the sample grid;
        phi_0 and phi_max default to `default_phi_bounds(delta, x_s)`.
    rate_compress, rate_load, rate_unload : float
        Rates of the compression to phi_0, the loading and the unloading, packing fraction per
        T; rate_unload defaults to rate_load / 10.
    phi_step : float
        Spacing of the sample grid phi = k phi_step (quasi-static: the affine step).
    v_ini : float
        Initial velocity components are uniform in [-v_ini, v_ini], r_L / T.
    relax_ke, relax_max_time : float
        The relaxation at phi_0 ends below this kinetic energy per particle (kappa r_L^2) or
        after this time (T).
    skin : float
        Verlet skin of the neighbour list, r_L; defaults to `default_skin(delta, x_s)`. It
        changes the cost of a run, not its result.
    overlap_limit, keep_every : float
        A run fails above this overlap (multiple of the smaller radius); spacing in phi of the
        kept configurations.
    adaptive_speedup, near_distance, near_change : float
        Adaptive unloading (dynamic): the speed-up away from transitions (1: fixed rate) and
        the two tests of being near one (distance in phi, change of the contact fractions).
    refine : int
        Sub-samples per grid interval near a transition (the run's fine series).
    protocol : str
        "dynamic", "quasistatic" or "quasistatic_unload" (PROTOCOLS).
    fire_force_tol, fire_max_steps, phi_resolution : float, int, float
        Quasi-static: FIRE's convergence (max |F_i| over the mean contact force; defaults to
        DEFAULT_FIRE_FORCE_TOL[protocol], 1e-4 for the quasi-static protocols), its step cap
        per minimisation (not part of a run's identity) and the bisection spacing in phi.

    Raises
    ------
    ParameterError
        When a field has the wrong type or is outside its accepted values; the error's
        `field` names it.

    Notes
    -----
    Adaptive unloading (granjam.protocol): away from a transition the unloading rate is
    raised by `adaptive_speedup`. The default rates (rate_unload 3e-5, loading 10x faster)
    and 4 sub-samples near transitions are justified by the speed-versus-error study
    (docs/studies/speed-vs-error.md): the adaptive option did not pay at delta >= 0.73. The
    packing counts as near a transition when the pressure, extrapolated linearly from the
    last two samples, vanishes within near_distance in phi, or when the fraction of large or
    of small particles in contact changed by more than near_change over the last grid
    interval.

    protocol = "quasistatic" (docs/design.md "Quasi-static protocol") replaces the
    relaxation, loading and unloading by affine steps of phi_step, each followed by a FIRE
    2.0 minimisation (max |F_i| <= fire_force_tol x the mean contact force, or no overlap
    above granjam.engine.fire.OVERLAP_TOL; at most fire_max_steps steps), and bisects every
    unloading interval where n_L or n_S changes by more than near_change down to
    phi_resolution. The rate and time-step fields then only drive the compression to phi_0
    (dt is FIRE's starting step; its largest is 10 dt). protocol = "quasistatic_unload"
    loads dynamically instead (at rate_load, from the minimised state at phi_0), minimises
    at phi_max and unloads as "quasistatic" does.
    """

    n: int = 6000
    delta: float = 1.0
    x_s: float = 0.0
    seed: int = 0
    order_seed: int = 0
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
    fire_force_tol: float | None = None
    fire_max_steps: int = 10_000_000
    phi_resolution: float = 1e-4

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "protocol":
                if value not in FIELD_INFO["protocol"].choices:
                    raise ParameterError("protocol", f"must be {FIELD_INFO['protocol'].valid}, got {value!r}")
            elif f.name in ("n", "seed", "order_seed", "refine", "fire_max_steps"):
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
        self._check_range("order_seed")
        if self.order_seed > _INT64_MAX:
            raise ParameterError("order_seed", f"must be at most 2**63 - 1 (stored as int64), got {self.order_seed}")
        if self.skin is None:
            set_("skin", default_skin(self.delta, self.x_s))
        if self.fire_force_tol is None:
            set_("fire_force_tol", default_fire_force_tol(self.protocol))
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
            counts = particle_counts(self.n, self.delta, self.x_s)
            return min_contact_time(self.delta, *counts, self.kappa, self.gamma_n)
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
        """Plain dict of every field (resolved defaults), for storage; the OMITTED_AT_DEFAULT
        fields only where they differ from their default (from_dict fills them in)."""
        return {k: v for k, v in dataclasses.asdict(self).items()
                if not (k in OMITTED_AT_DEFAULT and v == OMITTED_AT_DEFAULT[k])}

    def identity(self) -> dict:
        """to_dict() with the LIMIT_FIELDS at their fixed identity values: what a run's id
        and its checkpoints are keyed on, so raising a step cap reruns only failed runs. The
        OMITTED_AT_DEFAULT fields (order_seed) enter only away from their default, so the ids
        of runs made before them stay as they were."""
        return {**self.to_dict(), **LIMIT_FIELDS}

    @classmethod
    def from_dict(cls, values: dict) -> RunParams:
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

    def replace(self, **changes) -> RunParams:
        """A copy with the given fields changed, validated again."""
        return dataclasses.replace(self, **changes)


__all__ = [
    "LARGE", "SMALL", "PAIR_TYPES", "PROTOCOLS", "PHI_MONO", "DT_FRACTION_LIMIT", "SKIN_TABLE", "ParameterError",
    "RunParams", "LIMIT_FIELDS", "OMITTED_AT_DEFAULT", "DEFAULT_FIRE_FORCE_TOL", "FIELD_INFO", "FieldInfo",
    "ValueRange", "UNIT_TIME", "UNIT_RATE", "UNIT_VELOCITY", "UNIT_ENERGY", "UNIT_DAMPING",
    "particle_counts", "realised_x_s", "SPECIES_RTOL", "species_from_radius", "sphere_mass",
    "effective_mass", "contact_time", "restitution", "pair_masses",
    "pair_types_present", "min_contact_time", "default_skin", "default_fire_force_tol", "furnas_x_star",
    "furnas_lower", "furnas_upper",
    "furnas_phi_j", "furnas_second_line", "default_phi_bounds", "BOUNDS_DELTA", "BOUNDS_X_S", "radii_and_species",
    "box_length",
    "particle_volume",
]
