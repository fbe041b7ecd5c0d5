"""The compression protocol of one (delta, x_s, seed) run (paper section 2, docs/design.md "Protocol").

random placement at phi_ini (overlaps, random velocities) -> isotropic compression to
phi_0 -> relaxation at fixed box until the kinetic energy has decayed -> loading to
phi_max -> unloading (10x slower by default) back to phi_0.

Observables are sampled on the fixed grid phi = k * phi_step on both branches. Between
samples the engine runs whole ramps inside Numba; Python only samples, checks and
checkpoints. Every sample point is a *boundary*: the Verlet list is rebuilt there
whether or not a checkpoint is written, so a run resumed from a checkpoint repeats the
uninterrupted run bit for bit. Quasi-static runs also checkpoint inside long minimisations
(`_Run.minimise`): the last boundary, the minimisations finished since and the one under way.

protocol = "quasistatic" (docs/design.md "Quasi-static protocol"): the same placement and
compression to phi_0; then, instead of relaxation, loading and unloading at a rate, affine
steps of phi_step to every grid point, each followed by a FIRE 2.0 minimisation
(granjam.engine.fire), with the observables of the minimised states (contacts: overlaps
above engine.fire.OVERLAP_TOL). Where n_L or n_S changes by more than near_change over an
unloading interval, the interval is bisected per species (O'Hern et al., PRE 68, 011306
(2003)) down to phi_resolution, always decompressing from the jammed side of the bracket;
the bisection samples join the run's `fine` series, where the reductions' sub-grid phi_J
(`jamming.sharpest_step`) finds them. protocol = "quasistatic_unload" loads dynamically
instead (from the minimum at phi_0, at rate_load), minimises at phi_max and unloads as
"quasistatic" does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .analysis.contacts import contact_summary
from .analysis.order import CONFIGS, ELLS, q_tilde
from .engine import EngineError, Model, initial_forces, make_state, rebuild_now, run
from .engine.fire import OVERLAP_TOL, Fire, MinimizationError, MinimizationInterrupted, minimize
from .engine.state import contacts, energies_and_pressure, restore_arrays, snapshot_arrays
from .params import RunParams, box_length, radii_and_species, realised_x_s
from .provenance import code_version

PHASES = ("compress", "relax", "load", "unload")
BRANCHES = ("load", "unload")
SUMMARY_VARS = ("pressure", "kinetic_energy", "z", "overlap_mean", "overlap_max", "contacts_LL", "contacts_SS",
                "contacts_LS", "n_L", "n_S", "n_L_nr", "n_S_nr", "rattlers")
Q_VARS = tuple(f"q_{c}{ell}" for c in CONFIGS for ell in ELLS)
SERIES_VARS = SUMMARY_VARS + Q_VARS
FINE_VARS = ("phi", "pressure", "z", "n_L", "n_S", "n_L_nr", "n_S_nr")

#: a runaway: kinetic energy above this multiple of the energy put in at placement
RUNAWAY_FACTOR = 10.0

#: below this fraction of either species in contact a packing counts as unjammed (adaptive rate)
UNJAMMED_FRACTION = 0.1

#: steps of one compression or relaxation chunk (a checkpoint boundary)
CHUNK_STEPS = 2000
#: FIRE steps between stop() calls inside a minimisation (~2-10 s at N = 2000-6000): FIRE's default
STOP_CHECK_FIRE_STEPS = Fire.stop_check_every


class SimulationError(RuntimeError):
    """The run became unstable; says in which phase, at which step and phi."""

    def __init__(self, phase: str, step: int, phi: float, reason: str):
        self.phase, self.step, self.phi, self.reason = phase, step, phi, reason
        super().__init__(f"{reason} in phase {phase!r} at step {step}, phi = {phi:.6f}")


class RunInterrupted(RuntimeError):
    """The caller asked the run to stop (run_protocol's `stop`). A checkpoint was written
    first (at a boundary, or inside a minimisation: `where` says which) when the run has a
    checkpoint callback; the run resumes from its last checkpoint."""

    def __init__(self, phase: str, step: int, phi: float, where: str = "at a boundary"):
        self.phase, self.step, self.phi, self.where = phase, step, phi, where
        super().__init__(f"stopped on request in phase {phase!r} at step {step}, phi = {phi:.6f}, {where}")


@dataclass(frozen=True)
class Configuration:
    """A kept packing; arrays in particle-id order, positions wrapped into [0, box).

    Attributes
    ----------
    label : str
        "phi_max", "coarse", "jump_L", "below_jump_L", "jump_S" or "below_jump_S".
    branch : str
        "load" or "unload".
    phi : float
        Packing fraction.
    pos : numpy.ndarray
        (N, 3) float64 particle centres in r_L.
    radius : numpy.ndarray
        (N,) float64 radii in r_L (1 large, delta small).
    species : numpy.ndarray
        (N,) int8, 0 large and 1 small.
    box : float
        Edge of the cubic periodic box in r_L.
    q6 : numpy.ndarray
        (N,) float64 per-particle q_6 over all contacts (paper eq. 3 before the average).
    """

    label: str  # "phi_max", "coarse", "jump_L", "below_jump_L", "jump_S", "below_jump_S"
    branch: str
    phi: float
    pos: np.ndarray  # (N, 3) float64
    radius: np.ndarray  # (N,) float64
    species: np.ndarray  # (N,) int8
    box: float
    q6: np.ndarray  # (N,) float64, per-particle q_6 over all contacts


@dataclass(frozen=True)
class RunResult:
    """What one run of the protocol returns.

    Attributes
    ----------
    params : RunParams
        The run's resolved parameters.
    series : xarray.Dataset
        The scalar series (SERIES_VARS) over (branch, phi), phi on the grid k phi_step.
    configs : list of Configuration
        The kept configurations.
    stats : dict
        Cost and bookkeeping: steps, dt, wall_s, cpu_s (CPU seconds of the calling thread),
        particle_steps, rebuilds, code_version, ..., n_large, n_small and x_s_realised, the
        X_S of the rounded counts.
    fine : xarray.Dataset or None
        The unloading contact observables at every grid point and sub-sample, over dim
        "sample" in the order sampled (phi decreasing).
    """

    params: RunParams
    series: "object"
    configs: list
    stats: dict
    fine: "object" = None


def phi_grid(params: RunParams) -> np.ndarray:
    """The run's sample grid k * phi_step from phi_0 up to phi_max (both snapped inward)."""
    k0, k1 = grid_indices(params)
    return np.round(np.arange(k0, k1 + 1) * params.phi_step, 10)


def grid_indices(params: RunParams) -> tuple[int, int]:
    k0 = math.ceil(params.phi_0 / params.phi_step - 1e-9)
    k1 = math.floor(params.phi_max / params.phi_step + 1e-9)
    return k0, k1


def steps_per_sample(params: RunParams, rate: float) -> int:
    """Steps between two grid points at this rate (phi per unit time)."""
    return max(1, int(round(params.phi_step / (rate * params.dt))))


# --------------------------------------------------------------------------- state


def _place(params: RunParams):
    """Random placement at phi_ini with uniform velocities in [-v_ini, v_ini] (seeded)."""
    n_large, n_small = params.counts
    radius, species = radii_and_species(n_large, n_small, params.delta)
    box = box_length(radius, params.phi_ini)
    rng = np.random.default_rng(params.seed)
    pos = rng.uniform(0.0, box, (params.n, 3))
    vel = rng.uniform(-params.v_ini, params.v_ini, (params.n, 3))
    return pos, vel, radius, species, box


def engine_model(params: RunParams) -> Model:
    """The engine's contact model and numerics for a run: dt, kappa, gamma_n, gamma_b and the
    Verlet skin (params.skin: set by the spec, or `default_skin` of the scene)."""
    return Model(dt=params.dt, kappa=params.kappa, gamma_n=params.gamma_n, gamma_b=params.gamma_b, skin=params.skin)


class _Run:
    """Mutable bookkeeping of one protocol run (kept private: the API is run_protocol)."""

    def __init__(self, params: RunParams, progress, checkpoint, checkpoint_interval_s: float, stop=None):
        self.params = params
        self.progress = progress
        self.checkpoint = checkpoint
        self.stop = stop
        self.interval = checkpoint_interval_s
        self.grid = phi_grid(params)
        self.k0, self.k1 = grid_indices(params)
        self.series = {v: np.full((2, len(self.grid)), np.nan) for v in SERIES_VARS}
        self.configs: list[Configuration] = []
        self.best_drop = {"L": 0.0, "S": 0.0}
        self.previous: Configuration | None = None
        self.previous_fractions: tuple[float, float] | None = None
        self.phase = 0
        self.segment = 0
        self.relax_time = 0.0
        self.wall_before = 0.0
        self.t_start = time.perf_counter()
        # CPU seconds of the thread running the protocol (a Dask worker's other threads are not the run's)
        self.cpu_before = 0.0
        self.cpu_start = time.thread_time()
        self.last_checkpoint = time.perf_counter()
        self.energy_in = 0.0
        self.state = None
        n_compress = max(1, int(round((self.grid[0] - params.phi_ini) / (params.rate_compress * params.dt))))
        self.n_compress = n_compress
        self.n_load = steps_per_sample(params, params.rate_load)
        refine = params.refine
        self.n_unload = refine * max(1, int(round(steps_per_sample(params, params.rate_unload) / refine)))
        self.n_fast = refine * max(1, int(round(self.n_unload / params.adaptive_speedup / refine)))
        self.fine = {v: [] for v in FINE_VARS}
        self.slow_intervals = 0
        n_large, n_small = params.counts
        self.share = (max(n_large, 1) / params.n, max(n_small, 1) / params.n)
        relax_chunks = int(math.ceil(params.relax_max_time / (CHUNK_STEPS * params.dt)))
        n_samples = len(self.grid) - 1
        self.steps_estimate = n_compress + relax_chunks * CHUNK_STEPS // 4 + n_samples * (self.n_load + self.n_unload)
        # quasi-static unloading (both quasi-static protocols); quasi-static loading too
        self.quasistatic = params.protocol in ("quasistatic", "quasistatic_unload")
        self.quasistatic_load = params.protocol == "quasistatic"
        self.minimised = False  # is the current state a FIRE minimum? (contacts: overlaps above OVERLAP_TOL)
        self.fire = Fire(force_tol=params.fire_force_tol, max_steps=params.fire_max_steps,
                         stop_check_every=STOP_CHECK_FIRE_STEPS)
        self.qs_counts = np.zeros(3, np.int64)  # minimisations, FIRE steps, bisection points
        self.longest = np.zeros(2)  # FIRE steps of the longest minimisation and its phi
        # checkpoints inside a minimisation (quasi-static runs): the last boundary's checkpoint,
        # the minimisations finished since (their steps and end states) and, on resume, what
        # the checkpoint holds of them (docs/design.md "Quasi-static protocol", checkpoints)
        self.at_boundary: dict | None = None
        self.journal: list[tuple[int, dict]] = []
        self.replay: dict | None = None
        self.wrote_inside = False
        self.since_boundary = 0  # minimisations finished since the last boundary
        self.fine_resolution = params.phi_step / params.refine
        if self.quasistatic:
            self.fine_resolution = params.phi_step
            while self.fine_resolution > params.phi_resolution * (1.0 + 1e-9):
                self.fine_resolution /= 2.0

    # ---------------------------------------------------------------- helpers

    def fail(self, reason: str):
        raise SimulationError(PHASES[self.phase], self.state.steps, self.state.phi, reason)

    def advance(self, n_steps: int, phi_start: float, dphi: float, first: int) -> None:
        self.minimised = False
        try:
            run(self.state, n_steps, phi_start=phi_start, dphi=dphi, first=first)
        except EngineError:
            self.fail("non-finite positions or velocities")

    def report(self) -> None:
        if self.progress is not None:
            fraction = min(1.0, self.state.steps / max(1, self.steps_estimate))
            if self.quasistatic:  # the FIRE cost is not known ahead: progress along the phases
                n_samples = max(1, self.k1 - self.k0)
                done = {"compress": min(1.0, self.state.steps / max(1, self.n_compress)), "relax": 1.0,
                        "load": 1.0 + self.segment / n_samples, "unload": 2.0 + self.segment / n_samples}
                fraction = min(1.0, done.get(PHASES[min(self.phase, 3)], 3.0) / 3.0)
            self.progress(PHASES[self.phase], self.state.phi, fraction)

    def boundary(self, branch: int | None = None, k: int = 0) -> None:
        """A checkpoint boundary: rebuild the list, sample (on a branch), checkpoint when due."""
        rebuild_now(self.state)
        if branch is not None:
            self.sample(branch, k)
        self.report()
        if self.replay is not None:
            raise ValueError("resume: the checkpoint's minimisations do not match this run")
        self.since_boundary = 0
        stopping = self.stop is not None and self.stop()
        due = self.checkpoint is not None and (stopping or time.perf_counter() - self.last_checkpoint >= self.interval)
        saved = None
        if self.quasistatic and self.checkpoint is not None:
            # a checkpoint inside the next minimisations starts from this boundary
            saved = self.at_boundary = self.to_checkpoint()
            self.journal = []
        if due:
            self.checkpoint(saved if saved is not None else self.to_checkpoint())
            self.last_checkpoint = time.perf_counter()
        if stopping:
            raise RunInterrupted(PHASES[self.phase], self.state.steps, self.state.phi,
                                 "at a boundary" + ("; checkpoint written" if self.checkpoint is not None else ""))

    def measure(self):
        """Contacts and scalar observables of the current state (engine slot order)."""
        state = self.state
        pair_i, pair_j, overlap = contacts(state)
        if self.minimised:  # overlaps at round-off level are no contacts
            keep = overlap > OVERLAP_TOL
            pair_i, pair_j, overlap = pair_i[keep], pair_j[keep], overlap[keep]
        summary = contact_summary(pair_i, pair_j, overlap, state.species)
        summary.update(energies_and_pressure(state, pair_i, pair_j))
        if not all(math.isfinite(summary[v]) for v in ("pressure", "kinetic_energy")):
            self.fail("non-finite pressure or kinetic energy")
        if summary["kinetic_energy"] > RUNAWAY_FACTOR * self.energy_in:
            self.fail(f"runaway kinetic energy {summary['kinetic_energy']:.4g} (> {RUNAWAY_FACTOR} x the "
                      f"{self.energy_in:.4g} put in at placement; time step too large?)")
        if len(overlap):
            ratio = overlap / np.minimum(state.radius[pair_i], state.radius[pair_j])
            worst = float(ratio.max())
            if worst > self.params.overlap_limit and PHASES[self.phase] != "compress":
                self.fail(f"overlap {worst:.3g} x the smaller radius exceeds overlap_limit = {self.params.overlap_limit}")
        return pair_i, pair_j, summary

    def sample(self, branch: int, k: int) -> None:
        pair_i, pair_j, summary = self.measure()
        state = self.state
        table, q6 = q_tilde(state.pos, state.box, state.species, pair_i, pair_j)
        column = k - self.k0
        for v in SUMMARY_VARS:
            self.series[v][branch, column] = summary[v]
        for a, config in enumerate(CONFIGS):
            for b, ell in enumerate(ELLS):
                self.series[f"q_{config}{ell}"][branch, column] = table[a, b]
        if branch == 1:
            self.keep_unloading(k, summary, q6)
            self.fine_sample(float(self.grid[column]), summary)

    def snapshot(self, label: str, k: int, q6: np.ndarray) -> Configuration:
        s = self.state
        return Configuration(label=label, branch=BRANCHES[1], phi=float(self.grid[k - self.k0]),
                             pos=np.mod(s.in_caller_order(s.pos), s.box), radius=s.in_caller_order(s.radius),
                             species=s.in_caller_order(s.species), box=s.box, q6=s.in_caller_order(q6))

    def keep_unloading(self, k: int, summary: dict, q6: np.ndarray) -> None:
        """Keep phi_max, the coarse grid and the configurations around the largest drops."""
        current = self.snapshot("coarse", k, q6)
        every = max(1, int(round(self.params.keep_every / self.params.phi_step)))
        if k == self.k1:
            self.configs.append(_relabel(current, "phi_max"))
        elif (self.k1 - k) % every == 0:
            self.configs.append(current)
        fractions = (summary["n_L"], summary["n_S"])
        if self.previous is not None:
            for s, name in enumerate(("L", "S")):
                drop = self.previous_fractions[s] - fractions[s]
                if drop > self.best_drop[name]:
                    self.best_drop[name] = drop
                    self.configs = [c for c in self.configs if c.label not in (f"jump_{name}", f"below_jump_{name}")]
                    self.configs.append(_relabel(self.previous, f"jump_{name}"))
                    self.configs.append(_relabel(current, f"below_jump_{name}"))
        self.previous = current
        self.previous_fractions = fractions

    # ---------------------------------------------------------------- phases

    def start(self) -> None:
        pos, vel, radius, species, box = _place(self.params)
        model = engine_model(self.params)
        box_max = box_length(radius, self.params.phi_ini) * 1.01
        self.state = make_state(pos, vel, radius, box, model, species=species, box_max=box_max)
        initial_forces(self.state)
        pair_i, pair_j, _ = contacts(self.state)
        energies = energies_and_pressure(self.state, pair_i, pair_j)
        self.energy_in = energies["kinetic_energy"] + energies["elastic_energy"] + 1e-300

    def run_all(self) -> None:
        p = self.params
        while self.phase < len(PHASES):
            name = PHASES[self.phase]
            if name == "compress":
                first = self.segment * CHUNK_STEPS
                if first >= self.n_compress:
                    self.next_phase()
                    continue
                dphi = (self.grid[0] - p.phi_ini) / self.n_compress
                n = min(CHUNK_STEPS, self.n_compress - first)
                self.advance(n, p.phi_ini, dphi, first)
                self.measure()
                self.segment += 1
            elif name == "relax" and self.quasistatic:
                self.affine(self.grid[0])
                self.minimise()
                self.measure()
                self.report()
                self.next_phase()
                self.boundary(0, self.k0)
                continue
            elif name == "relax":
                if self.segment == 0:
                    # land exactly on the first grid point (the ramp's last step rounds)
                    self.state.box_state[0] = box_length(self.state.radius, self.grid[0])
                self.advance(CHUNK_STEPS, self.grid[0], 0.0, 0)
                self.relax_time += CHUNK_STEPS * p.dt
                self.segment += 1
                _, _, summary = self.measure()
                if summary["kinetic_energy"] / p.n < p.relax_ke or self.relax_time >= p.relax_max_time:
                    self.report()
                    self.next_phase()
                    self.boundary(0, self.k0)
                    continue
            elif name == "load":
                k = self.k0 + self.segment
                if k >= self.k1:
                    if self.quasistatic and not self.quasistatic_load:
                        self.minimise()  # quasistatic_unload: unload from the minimum at phi_max
                    self.next_phase()
                    self.boundary(1, self.k1)
                    continue
                if self.quasistatic_load:
                    self.affine(self.grid[k + 1 - self.k0])
                    self.minimise()
                else:
                    self.advance(self.n_load, self.grid[k - self.k0], p.phi_step / self.n_load, 0)
                self.segment += 1
                self.boundary(0, k + 1)
                continue
            else:  # unload
                k = self.k1 - self.segment
                if k <= self.k0:
                    self.phase += 1
                    break
                if self.quasistatic:
                    self.quasistatic_interval(k)
                else:
                    self.unload_interval(k)
                self.segment += 1
                self.boundary(1, k - 1)
                continue
            self.boundary()

    def near_transition(self, k: int) -> bool:
        """Is the unloading packing at grid point k near a transition? (RunParams docstring)"""
        p = self.params
        if p.adaptive_speedup == 1.0 and p.refine == 1:
            return True
        column = k - self.k0
        if k >= self.k1:
            return False
        above = [self.series[name][1][column + 1] / self.share[s] for s, name in enumerate(("n_L", "n_S"))]
        if max(above) < UNJAMMED_FRACTION:
            return False  # the last interval was already unjammed: contacts are transient
        pressure = self.series["pressure"][1]
        slope = (pressure[column + 1] - pressure[column]) / p.phi_step
        if slope > 0.0 and pressure[column] / slope < p.near_distance:
            return True
        for s, name in enumerate(("n_L", "n_S")):
            change = abs(self.series[name][1][column + 1] - self.series[name][1][column]) / self.share[s]
            if change > p.near_change:
                return True
        return False

    def unload_interval(self, k: int) -> None:
        """Unload from grid point k to k - 1: slowly with sub-samples near a transition."""
        p = self.params
        near = self.near_transition(k)
        n = self.n_unload if near else self.n_fast
        sub = p.refine if near else 1
        per = n // sub
        phi_k = self.grid[k - self.k0]
        for s in range(sub):
            self.advance(per, phi_k, -p.phi_step / n, s * per)
            if s < sub - 1:
                self.fine_sample(round(phi_k - (s + 1) * p.phi_step / sub, 12))
        self.slow_intervals += int(near)

    # ---------------------------------------------------------------- quasi-static

    def minimise(self) -> None:
        """FIRE-minimise the current state; with a checkpoint callback, checkpoints are
        written inside the minimisation too (each checkpoint interval, and on stop), so a
        minimisation longer than a session still finishes across several."""
        index = self.since_boundary
        resume = None
        if self.replay is not None:  # resuming from a checkpoint written inside a minimisation
            done = self.replay["journal"]
            if index < len(done):  # finished before that checkpoint: its end state, no FIRE steps
                steps, arrays = done[index]
                restore_arrays(self.state, arrays)
                self.finished_minimisation(steps)
                return
            if index != len(done):
                raise ValueError("resume: the checkpoint's minimisations do not match this run")
            restore_arrays(self.state, self.replay["arrays"])
            resume = self.replay["fire"]
            self.replay = None
        self.wrote_inside = False
        try:
            info = minimize(self.state, self.fire, on_pause=self.pause_minimisation, resume=resume)
        except MinimizationError as err:
            self.fail(str(err))
        except MinimizationInterrupted as err:
            written = "; checkpoint written" if self.wrote_inside else "; the run resumes from its last checkpoint"
            raise RunInterrupted(PHASES[self.phase], self.state.steps, self.state.phi,
                                 f"inside a minimisation ({err}){written}") from None
        self.finished_minimisation(info.steps)

    def finished_minimisation(self, steps: int) -> None:
        """Count a minimisation of `steps` FIRE steps and journal its end state."""
        self.qs_counts[0] += 1
        self.qs_counts[1] += steps
        if steps > self.longest[0]:
            self.longest[:] = (steps, self.state.phi)
        self.minimised = True
        self.since_boundary += 1
        if self.at_boundary is not None:
            self.journal.append((steps, snapshot_arrays(self.state)))

    def pause_minimisation(self, params: np.ndarray, count: np.ndarray) -> bool:
        """Every STOP_CHECK_FIRE_STEPS FIRE steps: report progress, checkpoint when due or
        asked to stop; True stops the run (RunInterrupted)."""
        self.report()
        stopping = self.stop is not None and self.stop()
        due = stopping or time.perf_counter() - self.last_checkpoint >= self.interval
        if self.checkpoint is not None and self.at_boundary is not None and due:
            self.checkpoint(self.inside_checkpoint(params, count))
            self.last_checkpoint = time.perf_counter()
            self.wrote_inside = True
        return stopping

    def inside_checkpoint(self, params: np.ndarray, count: np.ndarray) -> dict:
        """The last boundary's checkpoint, the minimisations finished since and the one under way."""
        out = dict(self.at_boundary)
        out["wall_s"] = np.array(self.wall_before + time.perf_counter() - self.t_start)
        out["cpu_s"] = np.array(self.cpu_before + time.thread_time() - self.cpu_start)
        out["inside/finished"] = np.array(len(self.journal))
        for i, (steps, arrays) in enumerate(self.journal):
            out[f"inside/{i}/steps"] = np.array(steps)
            for name, array in arrays.items():
                out[f"inside/{i}/{name}"] = array
        for name, array in snapshot_arrays(self.state).items():
            out[f"inside/now/{name}"] = array
        out["inside/now/fire_params"] = params.copy()
        out["inside/now/fire_count"] = count.copy()
        return out

    def affine(self, phi: float) -> None:
        """Scale positions and box affinely to packing fraction phi; rebuild the list."""
        state = self.state
        new_box = box_length(state.radius, phi)
        state.pos *= new_box / state.box
        state.box_state[0] = new_box
        rebuild_now(state)

    def save_state(self) -> tuple:
        s = self.state
        return tuple(a.copy() for a in (s.pos, s.vel, s.force, s.radius, s.inv_mass, s.species, s.ids, s.box_state))

    def restore_state(self, saved: tuple) -> None:
        s = self.state
        for target, value in zip((s.pos, s.vel, s.force, s.radius, s.inv_mass, s.species, s.ids, s.box_state), saved):
            target[...] = value
        rebuild_now(s)

    def quasistatic_interval(self, k: int) -> None:
        """Unload from grid point k to k - 1 by one affine step and a minimisation; bisect
        the interval for every species whose contact fraction changed by > near_change."""
        p = self.params
        column = k - self.k0
        upper = self.save_state()
        self.affine(self.grid[column - 1])
        self.minimise()
        _, _, lower_summary = self.measure()
        changed = [s for s, name in enumerate(("n_L", "n_S"))
                   if abs(lower_summary[name] - self.series[name][1][column]) / self.share[s] > p.near_change]
        if not changed:
            return
        lower = self.save_state()
        cache = {}
        for s in changed:
            self.bisect(s, k, upper, lower_summary, cache)
        self.restore_state(lower)

    def bisect(self, s: int, k: int, upper: tuple, lower_summary: dict, cache: dict) -> None:
        """Bracket the change of species s in (grid[k-1], grid[k]) to fine_resolution:
        each midpoint is reached by one affine step from the bracket's upper (jammed) end."""
        name = ("n_L", "n_S")[s]
        column = k - self.k0
        hi, lo = float(self.grid[column]), float(self.grid[column - 1])
        y_hi = self.series[name][1][column] / self.share[s]
        y_lo = lower_summary[name] / self.share[s]
        threshold = 0.5 * (y_hi + y_lo)
        side_hi = y_hi > threshold
        hi_state = upper
        while hi - lo > self.fine_resolution * (1.0 + 1e-6):
            mid = round(0.5 * (hi + lo), 12)
            if (hi, mid) in cache:
                summary, mid_state = cache[(hi, mid)]
            else:
                self.restore_state(hi_state)
                self.affine(mid)
                self.minimise()
                _, _, summary = self.measure()
                mid_state = self.save_state()
                cache[(hi, mid)] = (summary, mid_state)
                self.fine_sample(mid, summary)
                self.qs_counts[2] += 1
            if (summary[name] / self.share[s] > threshold) == side_hi:
                hi, hi_state = mid, mid_state
            else:
                lo = mid

    def fine_sample(self, phi: float, summary: dict | None = None) -> None:
        if summary is None:
            _, _, summary = self.measure()
        self.fine["phi"].append(phi)
        for v in FINE_VARS[1:]:
            self.fine[v].append(summary[v])

    def next_phase(self) -> None:
        self.phase += 1
        self.segment = 0

    # ---------------------------------------------------------------- checkpoints

    def to_checkpoint(self) -> dict:
        s = self.state
        out = {
            "format": np.array(1), "code_version": np.array(code_version()),
            "params": np.array(repr(sorted(self.params.identity().items()))),
            "pos": s.pos, "vel": s.vel, "force": s.force, "radius": s.radius, "species": s.species, "ids": s.ids,
            "box_state": s.box_state, "counters": s.counters,
            "phase": np.array(self.phase), "segment": np.array(self.segment), "relax_time": np.array(self.relax_time),
            "energy_in": np.array(self.energy_in), "best_drop": np.array([self.best_drop["L"], self.best_drop["S"]]),
            "wall_s": np.array(self.wall_before + time.perf_counter() - self.t_start),
            "cpu_s": np.array(self.cpu_before + time.thread_time() - self.cpu_start),
        }
        for v in SERIES_VARS:
            out[f"series/{v}"] = self.series[v]
        for v in FINE_VARS:
            out[f"fine/{v}"] = np.array(self.fine[v], dtype=np.float64)
        out["slow_intervals"] = np.array(self.slow_intervals)
        out["qs_counts"] = self.qs_counts
        out["qs_longest"] = self.longest
        if self.previous is not None:
            out["previous_fractions"] = np.array(self.previous_fractions)
            _put_config(out, "previous", self.previous)
        out["n_configs"] = np.array(len(self.configs))
        for c, config in enumerate(self.configs):
            _put_config(out, f"config{c}", config)
        return {k: np.array(v, copy=True) for k, v in out.items()}

    def from_checkpoint(self, saved: dict) -> None:
        params = repr(sorted(self.params.identity().items()))
        if str(saved["params"]) != params:
            raise ValueError("resume: the checkpoint was written for other run parameters")
        s = saved
        self.state = make_state(s["pos"], s["vel"], s["radius"], float(s["box_state"][0]), engine_model(self.params),
                                species=s["species"], force=s["force"], ids=s["ids"],
                                box_max=box_length(np.asarray(s["radius"]), self.params.phi_ini) * 1.01)
        self.state.box_state[:] = s["box_state"]
        self.phase, self.segment = int(s["phase"]), int(s["segment"])
        self.relax_time, self.energy_in = float(s["relax_time"]), float(s["energy_in"])
        self.best_drop = {"L": float(s["best_drop"][0]), "S": float(s["best_drop"][1])}
        self.wall_before = float(s["wall_s"])
        # a checkpoint written before CPU time was kept: its wall time bounds the CPU time of one thread
        self.cpu_before = float(s["cpu_s"]) if "cpu_s" in s else self.wall_before
        for v in SERIES_VARS:
            self.series[v] = np.array(s[f"series/{v}"])
        for v in FINE_VARS:
            self.fine[v] = [float(x) for x in s[f"fine/{v}"]]
        self.slow_intervals = int(s["slow_intervals"])
        if "qs_counts" in s:
            self.qs_counts = np.array(s["qs_counts"], dtype=np.int64)
        if "qs_longest" in s:  # older checkpoints: the longest of the minimisations after the resume
            self.longest = np.array(s["qs_longest"], dtype=np.float64)
        if "previous_fractions" in s:
            self.previous_fractions = tuple(float(x) for x in s["previous_fractions"])
            self.previous = _get_config(s, "previous")
        self.configs = [_get_config(s, f"config{c}") for c in range(int(s["n_configs"]))]
        # the list is not saved: rebuilding it from the boundary's (sorted, wrapped) state
        # reproduces the boundary's list exactly
        rebuild_now(self.state)
        # a checkpoint of an older engine may hold fewer counter slots; the list slots it
        # lacks are those of the rebuild just made
        saved_counters = np.asarray(s["counters"])
        self.state.counters[:saved_counters.shape[0]] = saved_counters
        inside = [k for k in s if k.startswith("inside/")]
        if self.quasistatic and self.checkpoint is not None:
            self.at_boundary = {k: np.array(v, copy=True) for k, v in s.items() if not k.startswith("inside/")}
        if inside:  # written inside a minimisation: replay the interval up to it
            names = {k.rsplit("/", 1)[1] for k in inside if k.startswith("inside/now/")} - {"fire_params", "fire_count"}

            def arrays(prefix):
                return {name: np.asarray(s[f"{prefix}/{name}"]) for name in names}

            finished = int(s["inside/finished"])
            self.replay = {"journal": [(int(s[f"inside/{i}/steps"]), arrays(f"inside/{i}")) for i in range(finished)],
                           "arrays": arrays("inside/now"),
                           "fire": (np.asarray(s["inside/now/fire_params"]), np.asarray(s["inside/now/fire_count"]))}

    def result(self):
        import xarray as xr

        p = self.params
        n_large, n_small = p.counts
        data = {v: (("branch", "phi"), self.series[v]) for v in SERIES_VARS}
        wall = self.wall_before + time.perf_counter() - self.t_start
        cpu = self.cpu_before + time.thread_time() - self.cpu_start
        stats = {"steps": self.state.steps, "dt": p.dt, "wall_s": wall, "cpu_s": cpu,
                 "particle_steps": self.state.steps * p.n,
                 "rebuilds": self.state.rebuilds, "code_version": code_version(),
                 "relax_time": self.relax_time, "steps_per_sample_load": self.n_load,
                 "steps_per_sample_unload": self.n_unload, "steps_per_sample_fast": self.n_fast,
                 "slow_intervals": self.slow_intervals, "unload_intervals": self.k1 - self.k0,
                 "n_large": n_large, "n_small": n_small, "x_s_realised": realised_x_s(n_large, n_small, p.delta)}
        if self.quasistatic:  # FIRE steps are counted in steps and particle_steps as well
            stats.update({"protocol": p.protocol, "minimizations": int(self.qs_counts[0]),
                          "fire_steps": int(self.qs_counts[1]), "bisection_points": int(self.qs_counts[2]),
                          "fire_steps_longest": int(self.longest[0]), "phi_longest_minimization": float(self.longest[1])})
        ds = xr.Dataset(data, coords={"branch": list(BRANCHES), "phi": self.grid})
        ds.attrs.update({k: v for k, v in p.to_dict().items()})
        ds.attrs.update({"dt": p.dt, "code_version": code_version(), "n_large": n_large, "n_small": n_small,
                         "x_s_realised": stats["x_s_realised"]})
        fine = xr.Dataset({v: ("sample", np.array(self.fine[v])) for v in FINE_VARS[1:]},
                          coords={"phi": ("sample", np.array(self.fine["phi"]))})
        fine.attrs["resolution"] = self.fine_resolution
        return RunResult(params=p, series=ds, configs=list(self.configs), stats=stats, fine=fine)


def _relabel(config: Configuration, label: str) -> Configuration:
    import dataclasses

    return dataclasses.replace(config, label=label)


def _put_config(out: dict, key: str, c: Configuration) -> None:
    out[f"{key}/label"] = np.array(c.label)
    out[f"{key}/branch"] = np.array(c.branch)
    out[f"{key}/phi"] = np.array(c.phi)
    out[f"{key}/box"] = np.array(c.box)
    for name in ("pos", "radius", "species", "q6"):
        out[f"{key}/{name}"] = getattr(c, name)


def _get_config(saved: dict, key: str) -> Configuration:
    return Configuration(label=str(saved[f"{key}/label"]), branch=str(saved[f"{key}/branch"]),
                         phi=float(saved[f"{key}/phi"]), box=float(saved[f"{key}/box"]),
                         pos=np.array(saved[f"{key}/pos"]), radius=np.array(saved[f"{key}/radius"]),
                         species=np.array(saved[f"{key}/species"]), q6=np.array(saved[f"{key}/q6"]))


def run_protocol(params: RunParams, progress=None, checkpoint=None, checkpoint_interval_s: float = 300.0,
                 resume: dict | None = None, stop=None) -> RunResult:
    """Run the full protocol for `params` and return its series and kept configurations.

    The protocol (paper section 2; docs/design.md "Protocol" and "Quasi-static protocol"):
    random placement at phi_ini, compression to phi_0, then loading to phi_max and unloading
    back to phi_0, with the observables sampled on the grid phi = k phi_step. A run resumed
    from one of its checkpoints (`resume`) returns bit for bit what the uninterrupted run
    returns (stats aside).

    Parameters
    ----------
    params : RunParams
        The run's parameters.
    progress : callable or None
        progress(phase, phi, fraction), called at every boundary and, in quasi-static runs,
        every STOP_CHECK_FIRE_STEPS FIRE steps of a minimisation.
    checkpoint : callable or None
        checkpoint(state), called with a dict of numpy arrays at a boundary once
        checkpoint_interval_s of wall time has passed since the last one (quasi-static runs:
        also inside a minimisation, every STOP_CHECK_FIRE_STEPS FIRE steps).
    checkpoint_interval_s : float
        Least wall-clock seconds between two checkpoints, >= 0.
    resume : dict or None
        A state that checkpoint was given, to continue from.
    stop : callable or None
        stop(), asked at every boundary and every STOP_CHECK_FIRE_STEPS steps of a
        minimisation; True makes the run write a checkpoint (when checkpoint is given) and
        raise RunInterrupted.

    Returns
    -------
    RunResult
        The series, the kept configurations, the cost and the fine series.

    Raises
    ------
    SimulationError
        When the run becomes unstable (non-finite values, runaway kinetic energy, an
        overlap beyond overlap_limit) or a minimisation exceeds fire_max_steps; it names
        the phase, the step and phi.
    RunInterrupted
        When stop() returned True.
    """
    if not isinstance(params, RunParams):
        raise TypeError(f"params: expected RunParams, got {type(params).__name__}")
    if checkpoint_interval_s < 0:
        raise ValueError(f"checkpoint_interval_s: must be >= 0, got {checkpoint_interval_s}")
    job = _Run(params, progress, checkpoint, checkpoint_interval_s, stop)
    if resume is None:
        job.start()
    else:
        job.from_checkpoint(resume)
    job.run_all()
    return job.result()
