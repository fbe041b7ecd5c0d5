"""A run's checkpoint: one typed record (`Checkpoint`) and its dict of numpy arrays.

The dict (`Checkpoint.to_dict`) is what run_protocol's checkpoint callback receives and
what the sweep store saves as .npz; `Checkpoint.from_dict` reads it back, older layouts
included (no cpu_s, qs_counts or qs_longest; fewer engine counter slots). `problem` says
why a dict cannot resume a run at all; `Checkpoint.check` rejects one of another run.

Engine state has one snapshot form, granjam.engine.state.snapshot_arrays: a checkpoint at a
boundary keeps its particle arrays (STATE_KEYS; the list is rebuilt on resume, which
reproduces the boundary's exactly), one inside a minimisation keeps whole snapshots
(docs/design.md "Quasi-static protocol", checkpoints).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from ..engine import rebuild_now
from ..engine.state import snapshot_arrays
from ..params import RunParams
from .results import FINE_VARS, SERIES_VARS, Configuration

#: the layout version a checkpoint records
FORMAT = 1
#: the engine arrays of a boundary checkpoint (a snapshot less the list and scratch arrays)
STATE_KEYS = ("pos", "vel", "force", "radius", "species", "ids", "box_state", "counters")
#: the particle arrays and box a rebuild needs to reproduce a snapshot's list
PARTICLE_KEYS = ("pos", "vel", "force", "radius", "inv_mass", "species", "ids", "box_state")
#: what every checkpoint holds (older ones included), besides series/<v>, fine/<v> and the configurations
KEYS = ("params",) + STATE_KEYS + ("phase", "segment", "relax_time", "energy_in", "best_drop", "wall_s",
                                   "slow_intervals", "n_configs")
#: what it holds per kept configuration (config<c>/<name>, and previous/<name> where previous_fractions is)
CONFIG_KEYS = ("label", "branch", "phi", "box", "pos", "radius", "species", "q6")
#: arrays of a checkpoint whose every value must be finite (a NaN or inf state cannot go on)
FINITE_KEYS = ("pos", "vel", "force", "radius", "box_state")
#: the FIRE arrays of a minimisation under way (inside/now/<name>)
_FIRE_KEYS = ("fire_params", "fire_count")


def identity(params: RunParams) -> str:
    """The text a checkpoint records of the run it belongs to (its identity, sorted)."""
    return repr(sorted(params.identity().items()))


def snapshot(state) -> dict:
    """The one snapshot form of engine state: granjam.engine.state.snapshot_arrays (copies)."""
    return snapshot_arrays(state)


def restore_particles(state, saved: Mapping) -> None:
    """Put a snapshot's particles and box back into `state` (in place) and rebuild its list.

    Unlike restore_arrays, the engine's counters run on, as the step count of a run must.
    """
    for name in PARTICLE_KEYS:
        getattr(state, name)[...] = saved[name]
    rebuild_now(state)


@dataclass(frozen=True)
class Inside:
    """The part of a checkpoint written inside a minimisation.

    Attributes
    ----------
    finished : tuple of (int, dict)
        (FIRE steps, snapshot) of every minimisation finished since the checkpoint's boundary.
    now : dict
        Snapshot of the minimisation under way.
    fire_params, fire_count : numpy.ndarray
        FIRE's own state at the pause (granjam.engine.fire.minimize's resume).
    """

    finished: tuple
    now: Mapping
    fire_params: np.ndarray
    fire_count: np.ndarray

    def to_dict(self) -> dict:
        out = {"inside/finished": np.array(len(self.finished))}
        for i, (steps, arrays) in enumerate(self.finished):
            out[f"inside/{i}/steps"] = np.array(steps)
            for name, array in arrays.items():
                out[f"inside/{i}/{name}"] = array
        for name, array in self.now.items():
            out[f"inside/now/{name}"] = array
        out["inside/now/fire_params"] = self.fire_params.copy()
        out["inside/now/fire_count"] = self.fire_count.copy()
        return out

    @classmethod
    def from_dict(cls, saved: Mapping) -> Inside | None:
        keys = [k for k in saved if k.startswith("inside/")]
        if not keys:
            return None
        names = {k.rsplit("/", 1)[1] for k in keys if k.startswith("inside/now/")} - set(_FIRE_KEYS)

        def arrays(prefix):
            return {name: np.asarray(saved[f"{prefix}/{name}"]) for name in names}

        finished = tuple((int(saved[f"inside/{i}/steps"]), arrays(f"inside/{i}"))
                         for i in range(int(saved["inside/finished"])))
        return cls(finished=finished, now=arrays("inside/now"), fire_params=np.asarray(saved["inside/now/fire_params"]),
                   fire_count=np.asarray(saved["inside/now/fire_count"]))


@dataclass(frozen=True)
class Checkpoint:
    """Everything a run needs to go on bit for bit from a boundary (or inside a minimisation).

    Attributes
    ----------
    params : str
        `identity` of the run's parameters.
    state : dict
        The engine arrays STATE_KEYS at the boundary.
    phase, segment : int
        Index into PHASES and the step of that phase (chunk or grid interval) reached.
    relax_time, energy_in : float
        Relaxation time so far; the energy put in at placement (the runaway check's scale).
    best_drop : tuple of float
        Largest drop of n_L and n_S between two unloading grid points so far.
    wall_s : float
        Wall seconds of the run so far.
    series : dict
        {SERIES_VARS name: (2, P) float64 array}.
    fine : dict
        {FINE_VARS name: (M,) float64 array}.
    slow_intervals : int
        Unloading intervals run slowly so far.
    configs : tuple of Configuration
        The configurations kept so far.
    previous, previous_fractions : Configuration and tuple of float, or None
        The last unloading grid point's packing and (n_L, n_S).
    cpu_s : float or None
        CPU seconds of the run so far (None: a checkpoint written before they were kept).
    qs_counts, qs_longest : numpy.ndarray or None
        (minimisations, FIRE steps, bisection points) and (FIRE steps, phi) of the longest
        minimisation (None: an older checkpoint).
    inside : Inside or None
        Written inside a minimisation: what was done since the boundary.
    format : int
        Layout version (FORMAT).
    code_version : str
        granjam.provenance.code_version() of the code that wrote it.
    """

    params: str
    state: Mapping
    phase: int
    segment: int
    relax_time: float
    energy_in: float
    best_drop: tuple
    wall_s: float
    series: Mapping
    fine: Mapping
    slow_intervals: int
    configs: tuple = ()
    previous: Configuration | None = None
    previous_fractions: tuple | None = None
    cpu_s: float | None = None
    qs_counts: np.ndarray | None = None
    qs_longest: np.ndarray | None = None
    inside: Inside | None = None
    format: int = FORMAT
    code_version: str = field(default="")

    def check(self, params: RunParams) -> None:
        """Raise ValueError("resume: ...") unless this checkpoint was written for `params`."""
        if self.params != identity(params):
            raise ValueError("resume: the checkpoint was written for other run parameters")

    def to_dict(self) -> dict:
        """The checkpoint as a flat dict of numpy arrays (copies), the layout stores keep.

        Returns
        -------
        dict
            {key: numpy.ndarray}; keys as `KEYS`, "series/<v>", "fine/<v>", "config<c>/<name>",
            "previous/<name>" and "inside/..." (see the module docstring).
        """
        out = {"format": np.array(self.format), "code_version": np.array(self.code_version),
               "params": np.array(self.params)}
        out.update({name: self.state[name] for name in STATE_KEYS})
        out.update({"phase": np.array(self.phase), "segment": np.array(self.segment),
                    "relax_time": np.array(self.relax_time), "energy_in": np.array(self.energy_in),
                    "best_drop": np.array(self.best_drop, dtype=np.float64), "wall_s": np.array(self.wall_s)})
        if self.cpu_s is not None:
            out["cpu_s"] = np.array(self.cpu_s)
        for v in SERIES_VARS:
            out[f"series/{v}"] = self.series[v]
        for v in FINE_VARS:
            out[f"fine/{v}"] = np.array(self.fine[v], dtype=np.float64)
        out["slow_intervals"] = np.array(self.slow_intervals)
        if self.qs_counts is not None:
            out["qs_counts"] = self.qs_counts
        if self.qs_longest is not None:
            out["qs_longest"] = self.qs_longest
        if self.previous is not None:
            out["previous_fractions"] = np.array(self.previous_fractions)
            _put_config(out, "previous", self.previous)
        out["n_configs"] = np.array(len(self.configs))
        for c, config in enumerate(self.configs):
            _put_config(out, f"config{c}", config)
        if self.inside is not None:
            out.update(self.inside.to_dict())
        return {k: np.array(v, copy=True) for k, v in out.items()}

    @classmethod
    def from_dict(cls, saved: Mapping) -> Checkpoint:
        """Read a checkpoint dict (this layout or an older one; `problem` says what it must hold).

        Parameters
        ----------
        saved : mapping
            {key: array-like}, as `to_dict` wrote it or an .npz of it read back.

        Returns
        -------
        Checkpoint
        """
        s = saved
        previous = fractions = None
        if "previous_fractions" in s:
            fractions = tuple(float(x) for x in s["previous_fractions"])
            previous = _get_config(s, "previous")
        return cls(
            params=str(s["params"]), state={name: np.asarray(s[name]) for name in STATE_KEYS},
            phase=int(s["phase"]), segment=int(s["segment"]), relax_time=float(s["relax_time"]),
            energy_in=float(s["energy_in"]), best_drop=(float(s["best_drop"][0]), float(s["best_drop"][1])),
            wall_s=float(s["wall_s"]), cpu_s=float(s["cpu_s"]) if "cpu_s" in s else None,
            series={v: np.array(s[f"series/{v}"]) for v in SERIES_VARS},
            fine={v: np.array(s[f"fine/{v}"], dtype=np.float64) for v in FINE_VARS},
            slow_intervals=int(s["slow_intervals"]),
            qs_counts=np.array(s["qs_counts"], dtype=np.int64) if "qs_counts" in s else None,
            qs_longest=np.array(s["qs_longest"], dtype=np.float64) if "qs_longest" in s else None,
            previous=previous, previous_fractions=fractions,
            configs=tuple(_get_config(s, f"config{c}") for c in range(int(s["n_configs"]))),
            inside=Inside.from_dict(s),
            format=int(s["format"]) if "format" in s else FORMAT,
            code_version=str(s["code_version"]) if "code_version" in s else "",
        )


def problem(saved: Mapping) -> str:
    """Why a checkpoint dict cannot resume a run; "" when it can.

    Checks the keys `Checkpoint.from_dict` reads (series/<v>, fine/<v>, each kept
    configuration, the minimisation under way) and that the state (positions, velocities,
    forces, radii, box) is finite. Whether it is this run's checkpoint is `Checkpoint.check`'s
    question (ValueError("resume: ...") from run_protocol).

    Parameters
    ----------
    saved : mapping
        {key: array-like}.

    Returns
    -------
    str
        The problem in a few words, or "".
    """
    keys = list(KEYS) + [f"series/{v}" for v in SERIES_VARS] + [f"fine/{v}" for v in FINE_VARS]
    try:
        keys += [f"config{c}/{name}" for c in range(int(saved["n_configs"])) for name in CONFIG_KEYS]
    except (KeyError, TypeError, ValueError):
        pass  # n_configs itself is missing or not a number: named below
    if "previous_fractions" in saved:
        keys += [f"previous/{name}" for name in CONFIG_KEYS]
    if any(k.startswith("inside/") for k in saved):  # written inside a minimisation (quasi-static runs)
        keys += ["inside/finished", "inside/now/fire_params", "inside/now/fire_count"]
        try:
            keys += [f"inside/{i}/steps" for i in range(int(saved["inside/finished"]))]
        except (KeyError, TypeError, ValueError):
            pass
    missing = [k for k in keys if k not in saved]
    if missing:
        return f"misses {len(missing)} key(s): {', '.join(missing[:6])}{', ...' if len(missing) > 6 else ''}"
    for name in FINITE_KEYS:
        try:
            values = np.asarray(saved[name], dtype=np.float64)
        except (TypeError, ValueError):
            return f"{name} is not numeric"
        if not np.isfinite(values).all():
            return f"{name} holds {int(np.size(values) - np.isfinite(values).sum())} NaN or inf value(s)"
    return ""


def _put_config(out: dict, key: str, c: Configuration) -> None:
    out[f"{key}/label"] = np.array(c.label)
    out[f"{key}/branch"] = np.array(c.branch)
    out[f"{key}/phi"] = np.array(c.phi)
    out[f"{key}/box"] = np.array(c.box)
    for name in ("pos", "radius", "species", "q6"):
        out[f"{key}/{name}"] = getattr(c, name)


def _get_config(saved: Mapping, key: str) -> Configuration:
    return Configuration(label=str(saved[f"{key}/label"]), branch=str(saved[f"{key}/branch"]),
                         phi=float(saved[f"{key}/phi"]), box=float(saved[f"{key}/box"]),
                         pos=np.array(saved[f"{key}/pos"]), radius=np.array(saved[f"{key}/radius"]),
                         species=np.array(saved[f"{key}/species"]), q6=np.array(saved[f"{key}/q6"]))
