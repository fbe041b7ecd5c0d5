"""What each RunParams field is: its unit, accepted values and meaning (FIELD_INFO), the table
RunParams validates against and docs/reference/spec-fields.md is generated from.

granjam.params re-exports every name, the import path the package uses.
"""

from __future__ import annotations

from dataclasses import dataclass

#: the largest time-step fraction of the smallest contact time that is accepted; the
#: linear spring alone goes unstable at dt = t_c * 2/pi, and accuracy is lost long before
DT_FRACTION_LIMIT = 0.1

#: the run protocols (RunParams.protocol): MD at finite rates, or FIRE minimisations
PROTOCOLS = ("dynamic", "quasistatic", "quasistatic_unload")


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
    "order_seed": FieldInfo("1", "order of the particle arrays inside the engine: 0 keeps the engine's order; "
                                 "k > 0 moves the origin of the engine's locality sort (which re-orders the "
                                 "particles by position at every list build) by numpy.random.default_rng(k)."
                                 "uniform(size=3) of its cell, so the physical start state and the physics are "
                                 "order_seed 0's and only the array order (the floating-point summation order "
                                 "the integrator and FIRE see) differs (docs/studies/path-dependence.md). Part of "
                                 "a run's identity only when > 0",
                            ValueRange(0),
                            constraint="at most 2**63 - 1 (stored as int64)"),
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
                                     "contact force (quasi-static)", POSITIVE,
                                default="1e-4 for the quasi-static protocols (as good as 1e-6 over ensembles "
                                        "at half the FIRE steps, docs/studies/path-dependence.md); 1e-6, unread, "
                                        "for dynamic"),
    "fire_max_steps": FieldInfo("1", "most FIRE steps of one minimisation before the run fails (quasi-static); "
                                     "not part of a run's identity: raising it keeps a store's done runs",
                                AT_LEAST_ONE),
    "phi_resolution": FieldInfo("1", "quasi-static unloading intervals where n_L or n_S changes by more than "
                                     "near_change are bisected down to this spacing in phi", POSITIVE),
}
