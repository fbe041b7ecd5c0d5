"""The largest sweep a spec may ask for (SpecLimits, the MAX_* defaults) and the estimated
core-hours bound, each checked by sweeps.spec.parse_spec before what it bounds is allocated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from granjam.params import RunParams
from sweeps.spec_toml import is_number, value_text

# The largest sweep a spec may ask for, checked before anything is allocated. A real study
# stays far below each (the committed specs: N <= 6000, <= 216 runs, <= 321 phi samples per
# branch, <= 30 estimated core-hours); a typo or a slipped exponent does not. [sweep] limits =
# {particles = ..., ...} raises (or lowers) them for one spec; `python -m sweeps.run --force`
# lifts them all.
#: particles per run (RunParams.n): the engine's arrays of 10^6 particles take a few GB
MAX_PARTICLES = 1_000_000
#: seeds per (delta, x_s)
MAX_SEEDS = 10_000
#: runs of the spec, grid and the most that x_s_refine may add together
MAX_RUNS = 100_000
#: phi grid points per branch of every run's stored series (the store's phi axis: from
#: phi_step and the lowest phi_0 and highest phi_max of the spec's runs)
MAX_SAMPLES = 1_000_000
#: estimated core-hours of all the spec's runs (granjam.cost.estimate_run; runs without a
#: cost model count 0), refinement points included as sweeps/estimate.py costs them
MAX_CORE_HOURS = 2_000.0
#: a seed is stored as an int64 coordinate: a hard bound that no limit lifts
MAX_SEED = 2**63 - 1


@dataclass(frozen=True)
class SpecLimits:
    """[sweep] limits: the largest sweep a spec may ask for (module constants MAX_*).

    Parameters
    ----------
    particles : int
        Particles per run (RunParams.n).
    seeds : int
        Seeds per (delta, x_s).
    runs : int
        Runs of the spec, grid and the most the refinement may add.
    samples : int
        phi grid points per branch of a run's stored series.
    core_hours : float
        Estimated core-hours of all runs (granjam.cost), in hours of one core.
    """

    particles: int = MAX_PARTICLES
    seeds: int = MAX_SEEDS
    runs: int = MAX_RUNS
    samples: int = MAX_SAMPLES
    core_hours: float = MAX_CORE_HOURS

    def over(self, key: str, value: str) -> str:
        """The message of a spec over limit `key` ("particles", ...): `value` (what the spec
        asks, in words), the limit, where it comes from and how to raise it."""
        limit = getattr(self, key)
        default = {f.name: f.default for f in fields(self)}[key]
        where = "[sweep] limits" if limit != default else f"sweeps.spec.MAX_{key.upper()}"
        shown = f"{limit:,}" if isinstance(limit, int) else f"{limit:,g}"
        return (f"{value}, above the limit of {shown} {key.replace('_', '-')} ({where}); raise it with "
                f"[sweep] limits = {{{key} = ...}} or run python -m sweeps.run with --force")


def parse_limits(value, fail) -> SpecLimits:
    """[sweep] limits: an inline table of SpecLimits fields, each raising (or lowering) one limit.

    Parameters
    ----------
    value
        The TOML value of [sweep] limits.
    fail : callable
        fail(message) raises the spec's error for the key (sweeps.spec.SpecError).

    Returns
    -------
    SpecLimits
    """
    if not isinstance(value, dict):
        fail(f"must be a table such as {{core_hours = 5000}}, got {value_text(value)}")
    names = [f.name for f in fields(SpecLimits)]
    unknown = sorted(set(value) - set(names))
    if unknown:
        fail(f"unknown key {unknown[0]!r} (allowed: {', '.join(names)})")
    for key, limit in value.items():
        if key == "core_hours":
            if not is_number(limit) or not math.isfinite(limit) or limit <= 0:
                fail(f"core_hours: must be a number of core-hours > 0, got {value_text(limit)}")
        elif not isinstance(limit, int) or isinstance(limit, bool) or limit < 1:
            fail(f"{key}: must be an integer >= 1, got {value_text(limit)}")
    return SpecLimits(**{k: (float(v) if k == "core_hours" else v) for k, v in value.items()})


class CostBound:
    """The estimated core-hours of a spec's runs against its limit (granjam.cost.estimate_run
    per (delta, x_s), times the seeds; each refinement point that may be added costed as the
    costliest grid run of its delta, the rule of sweeps/estimate.py). Refuses as soon as the
    sum is over the limit, so that a huge grid is not validated to the end first.

    Parameters
    ----------
    spec : sweeps.spec.SweepSpec
        The spec being validated (its seeds and x_s_refine).
    limits : SpecLimits
        Its limits.
    enforce : bool
        False: add and finish check nothing.
    refuse : callable
        refuse(message) raises the spec's error (sweeps.spec.SpecError of the key core_hours).
    """

    def __init__(self, spec, limits: SpecLimits, enforce: bool, refuse):
        self.spec, self.limits, self.enforce, self._refuse = spec, limits, enforce, refuse
        self.core_s = 0.0
        self.costliest: dict[float, float] = {}  # delta -> core-seconds of its costliest run

    def add(self, params: RunParams) -> None:
        """Count the runs of one (delta, x_s) cell, `params` at its first seed; refuse once over the limit."""
        if not self.enforce:
            return
        from granjam.cost import CostModelError, estimate_run

        try:
            core_s = estimate_run(params).core_s
        except CostModelError:
            return  # no cost model (an uncalibrated quasi-static point): the dry run says so
        except (OverflowError, ValueError, ZeroDivisionError) as err:
            self._refuse(f"the cost estimate of the run at delta={params.delta:g}, x_s={params.x_s:g} has no finite "
                         f"value ({type(err).__name__}: {err}): check the rates, dt_fraction and phi_step in [run]")
        self.core_s += core_s * len(self.spec.seeds)
        self.costliest[params.delta] = max(self.costliest.get(params.delta, 0.0), core_s)
        if not self.core_s / 3600.0 <= self.limits.core_hours:
            self._refuse(self.limits.over("core_hours", f"the runs are estimated at {hours_text(self.core_s)} "
                                                        "core-hours or more (granjam.cost)"))

    def finish(self) -> None:
        """After every cell: refuse when the runs and the most the refinement may add are over the limit."""
        refine = self.spec.x_s_refine
        if not self.enforce or refine is None:
            return
        per_delta = 2 * refine.levels * len(self.spec.seeds)
        total = self.core_s + sum(per_delta * c for c in self.costliest.values())
        if not total / 3600.0 <= self.limits.core_hours:
            self._refuse(self.limits.over("core_hours", "the runs and the most the refinement may add are estimated "
                                                        f"at {hours_text(total)} core-hours (granjam.cost)"))


def hours_text(core_s: float) -> str:
    hours = core_s / 3600.0
    return f"{hours:,.0f}" if hours >= 10 else f"{hours:.2g}"


def samples_text(low: float, high: float, phi_step: float, samples: float) -> str:
    shown = f"{samples:,.0f}" if samples < 1e15 else f"{samples:.3g}"
    return f"phi {low:g} to {high:g} in steps of {phi_step:g} gives {shown} samples per branch"


__all__ = ["MAX_CORE_HOURS", "MAX_PARTICLES", "MAX_RUNS", "MAX_SAMPLES", "MAX_SEED", "MAX_SEEDS", "CostBound",
           "SpecLimits", "hours_text", "parse_limits", "samples_text"]
