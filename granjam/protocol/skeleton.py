"""The run skeleton every protocol shares: placement, compression, sampling, boundaries, checkpoints.

A run walks PHASES = compress, relax, load, unload. The compression (random placement at
phi_ini, then chunks of CHUNK_STEPS steps of an isotropic ramp to the first grid point) and
the sampling are common; a protocol (granjam.protocol.dynamic, granjam.protocol.quasistatic)
is a subclass of `Run` that says how to relax, how to reach the next grid point loading and
how to unload one grid interval.

Every sample point is a *boundary*: the Verlet list is rebuilt there whether or not a
checkpoint is written, so a run resumed from a checkpoint repeats the uninterrupted run bit
for bit.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..analysis.contacts import contact_summary
from ..analysis.order import CONFIGS, ELLS, q_tilde
from ..engine import EngineError, Model, initial_forces, make_state, rebuild_now, run
from ..engine.fire import OVERLAP_TOL
from ..engine.state import contacts, energies_and_pressure
from ..params import RunParams, box_length, radii_and_species, realised_x_s
from ..provenance import code_version
from .checkpoint import STATE_KEYS, Checkpoint, identity, snapshot
from .results import (
    BRANCHES,
    FINE_VARS,
    PHASES,
    SERIES_VARS,
    SUMMARY_VARS,
    Configuration,
    RunInterrupted,
    RunResult,
    SimulationError,
    datasets,
)
from .schedule import Schedule

#: a runaway: kinetic energy above this multiple of the energy put in at placement
RUNAWAY_FACTOR = 10.0


def place(params: RunParams):
    """Random placement at phi_ini with uniform velocities in [-v_ini, v_ini] (seeded).

    Parameters
    ----------
    params : RunParams
        The run's parameters (n, counts, delta, phi_ini, v_ini, seed, order_seed).

    Returns
    -------
    tuple
        pos (N, 3), vel (N, 3), radius (N,), species (N,) int8, box (float), in r_L units,
        large particles first. order_seed does not enter: it orders the arrays inside the
        engine (`engine_model`).
    """
    n_large, n_small = params.counts
    radius, species = radii_and_species(n_large, n_small, params.delta)
    box = box_length(radius, params.phi_ini)
    rng = np.random.default_rng(params.seed)
    pos = rng.uniform(0.0, box, (params.n, 3))
    vel = rng.uniform(-params.v_ini, params.v_ini, (params.n, 3))
    return pos, vel, radius, species, box


def sort_shift(order_seed: int) -> tuple[float, float, float]:
    """Origin of the engine's locality sort for an order seed, in sort cells (Model.sort_shift).

    Parameters
    ----------
    order_seed : int
        RunParams.order_seed, >= 0.

    Returns
    -------
    tuple of float
        (0, 0, 0) for 0, the engine's own order; for k > 0 three values in [0, 1) drawn by
        numpy.random.default_rng(k).uniform(size=3).
    """
    if not order_seed:
        return (0.0, 0.0, 0.0)
    return tuple(float(x) for x in np.random.default_rng(order_seed).uniform(size=3))


def engine_model(params: RunParams) -> Model:
    """The engine's contact model and numerics for a run: dt, kappa, gamma_n, gamma_b, the
    Verlet skin (params.skin: set by the spec, or `default_skin` of the scene) and the
    origin of the locality sort (`sort_shift` of params.order_seed)."""
    return Model(dt=params.dt, kappa=params.kappa, gamma_n=params.gamma_n, gamma_b=params.gamma_b, skin=params.skin,
                 sort_shift=sort_shift(params.order_seed))


class Run:
    """Mutable bookkeeping of one protocol run; subclasses implement the phase hooks
    `relax_step`, `load_interval`, `at_phi_max` and `unload_interval`."""

    def __init__(self, params: RunParams, progress, checkpoint, checkpoint_interval_s: float, stop=None):
        self.params = params
        self.progress = progress
        self.checkpoint = checkpoint
        self.stop = stop
        self.interval = checkpoint_interval_s
        self.schedule = Schedule.of(params)
        self.grid = self.schedule.phi
        self.k0, self.k1 = self.schedule.k_first, self.schedule.k_last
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
        self.fine = {v: [] for v in FINE_VARS}
        self.slow_intervals = 0
        n_large, n_small = params.counts
        self.share = (max(n_large, 1) / params.n, max(n_small, 1) / params.n)
        self.qs_counts = np.zeros(3, np.int64)  # minimisations, FIRE steps, bisection points
        self.longest = np.zeros(2)  # FIRE steps of the longest minimisation and its phi
        self.minimised = False  # is the current state a FIRE minimum? (contacts: overlaps above OVERLAP_TOL)
        self.fine_resolution = params.phi_step / params.refine

    # ---------------------------------------------------------------- phase hooks

    def relax_step(self) -> bool:
        """One step of the relaxation at the first grid point; True when the phase is done."""
        raise NotImplementedError

    def load_interval(self, k: int) -> None:
        """Load from grid point k to k + 1."""
        raise NotImplementedError

    def at_phi_max(self) -> None:
        """What follows the last loading interval, before the sample at phi_max (nothing by default)."""

    def unload_interval(self, k: int) -> None:
        """Unload from grid point k to k - 1."""
        raise NotImplementedError

    def progress_fraction(self) -> float:
        """The fraction of the run done, for progress reports (of the steps estimated ahead)."""
        s = self.schedule
        estimate = s.compress_steps + s.relax_chunks_max * s.chunk_steps // 4 + s.intervals * (
            s.load_steps + s.unload_steps)
        return min(1.0, self.state.steps / max(1, estimate))

    def boundary_reached(self) -> None:
        """Called at every boundary before its checkpoint (nothing by default)."""

    def boundary_record(self) -> Checkpoint | None:
        """The checkpoint of this boundary when the protocol keeps one anyway (None by default)."""
        return None

    # ---------------------------------------------------------------- the run

    def start(self) -> None:
        """Place the particles and compute their forces (a run not resumed)."""
        pos, vel, radius, species, box = place(self.params)
        model = engine_model(self.params)
        box_max = box_length(radius, self.params.phi_ini) * 1.01
        self.state = make_state(pos, vel, radius, box, model, species=species, box_max=box_max)
        initial_forces(self.state)
        pair_i, pair_j, _ = contacts(self.state)
        energies = energies_and_pressure(self.state, pair_i, pair_j)
        self.energy_in = energies["kinetic_energy"] + energies["elastic_energy"] + 1e-300

    def run_all(self) -> None:
        """Walk the phases from where the run stands to the end of unloading."""
        while self.phase < len(PHASES):
            name = PHASES[self.phase]
            if name == "compress":
                if not self.compress_chunk():
                    continue
            elif name == "relax":
                if self.relax_step():
                    self.report()
                    self.next_phase()
                    self.boundary(0, self.k0)
                    continue
            elif name == "load":
                k = self.k0 + self.segment
                if k >= self.k1:
                    self.at_phi_max()
                    self.next_phase()
                    self.boundary(1, self.k1)
                    continue
                self.load_interval(k)
                self.segment += 1
                self.boundary(0, k + 1)
                continue
            else:  # unload
                k = self.k1 - self.segment
                if k <= self.k0:
                    self.phase += 1
                    break
                self.unload_interval(k)
                self.segment += 1
                self.boundary(1, k - 1)
                continue
            self.boundary()

    def compress_chunk(self) -> bool:
        """One chunk of the compression ramp from phi_ini to the first grid point; False (and the
        next phase) once the ramp is done."""
        p, s = self.params, self.schedule
        first = self.segment * s.chunk_steps
        if first >= s.compress_steps:
            self.next_phase()
            return False
        dphi = (self.grid[0] - p.phi_ini) / s.compress_steps
        n = min(s.chunk_steps, s.compress_steps - first)
        self.advance(n, p.phi_ini, dphi, first)
        self.measure()
        self.segment += 1
        return True

    def ramp_load(self, k: int) -> None:
        """Load dynamically from grid point k to k + 1 at rate_load."""
        n = self.schedule.load_steps
        self.advance(n, self.grid[k - self.k0], self.params.phi_step / n, 0)

    def next_phase(self) -> None:
        self.phase += 1
        self.segment = 0

    # ---------------------------------------------------------------- helpers

    def fail(self, reason: str):
        raise SimulationError(PHASES[self.phase], self.state.steps, self.state.phi, reason)

    def advance(self, n_steps: int, phi_start: float, dphi: float, first: int) -> None:
        """Run steps first .. first + n_steps - 1 of the ramp phi_start + (k + 1) dphi in the engine."""
        self.minimised = False
        try:
            run(self.state, n_steps, phi_start=phi_start, dphi=dphi, first=first)
        except EngineError:
            self.fail("non-finite positions or velocities")

    def report(self) -> None:
        if self.progress is not None:
            self.progress(PHASES[self.phase], self.state.phi, self.progress_fraction())

    def boundary(self, branch: int | None = None, k: int = 0) -> None:
        """A checkpoint boundary: rebuild the list, sample (on a branch), checkpoint when due."""
        rebuild_now(self.state)
        if branch is not None:
            self.sample(branch, k)
        self.report()
        self.boundary_reached()
        stopping = self.stop is not None and self.stop()
        due = self.checkpoint is not None and (stopping or time.perf_counter() - self.last_checkpoint >= self.interval)
        saved = self.boundary_record()
        if due:
            self.checkpoint((saved if saved is not None else self.record()).to_dict())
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
                self.fail(f"overlap {worst:.3g} x the smaller radius exceeds "
                          f"overlap_limit = {self.params.overlap_limit}")
        return pair_i, pair_j, summary

    def sample(self, branch: int, k: int) -> None:
        """Sample the series at grid point k of a branch (0 loading, 1 unloading)."""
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

    def configuration(self, label: str, k: int, q6: np.ndarray) -> Configuration:
        """The current packing at unloading grid point k, in particle-id order."""
        s = self.state
        return Configuration(label=label, branch=BRANCHES[1], phi=float(self.grid[k - self.k0]),
                             pos=np.mod(s.in_caller_order(s.pos), s.box), radius=s.in_caller_order(s.radius),
                             species=s.in_caller_order(s.species), box=s.box, q6=s.in_caller_order(q6))

    def keep_unloading(self, k: int, summary: dict, q6: np.ndarray) -> None:
        """Keep phi_max, the coarse grid and the configurations around the largest drops."""
        current = self.configuration("coarse", k, q6)
        every = max(1, int(round(self.params.keep_every / self.params.phi_step)))
        if k == self.k1:
            self.configs.append(current.relabelled("phi_max"))
        elif (self.k1 - k) % every == 0:
            self.configs.append(current)
        fractions = (summary["n_L"], summary["n_S"])
        if self.previous is not None:
            for s, name in enumerate(("L", "S")):
                drop = self.previous_fractions[s] - fractions[s]
                if drop > self.best_drop[name]:
                    self.best_drop[name] = drop
                    self.configs = [c for c in self.configs if c.label not in (f"jump_{name}", f"below_jump_{name}")]
                    self.configs.append(self.previous.relabelled(f"jump_{name}"))
                    self.configs.append(current.relabelled(f"below_jump_{name}"))
        self.previous = current
        self.previous_fractions = fractions

    def fine_sample(self, phi: float, summary: dict | None = None) -> None:
        """Add the current state's contact observables at phi to the fine series."""
        if summary is None:
            _, _, summary = self.measure()
        self.fine["phi"].append(phi)
        for v in FINE_VARS[1:]:
            self.fine[v].append(summary[v])

    # ---------------------------------------------------------------- checkpoints

    def elapsed(self) -> tuple[float, float]:
        """(wall, CPU) seconds of the run so far, earlier sessions included."""
        return (self.wall_before + time.perf_counter() - self.t_start,
                self.cpu_before + time.thread_time() - self.cpu_start)

    def record(self) -> Checkpoint:
        """The checkpoint of the run at this boundary (copies of everything)."""
        arrays = snapshot(self.state)
        wall, cpu = self.elapsed()
        return Checkpoint(
            params=identity(self.params), state={name: arrays[name] for name in STATE_KEYS},
            phase=self.phase, segment=self.segment, relax_time=self.relax_time, energy_in=self.energy_in,
            best_drop=(self.best_drop["L"], self.best_drop["S"]), wall_s=wall, cpu_s=cpu,
            series={v: self.series[v].copy() for v in SERIES_VARS},
            fine={v: np.array(self.fine[v], dtype=np.float64) for v in FINE_VARS},
            slow_intervals=self.slow_intervals, qs_counts=self.qs_counts.copy(), qs_longest=self.longest.copy(),
            previous=self.previous, previous_fractions=self.previous_fractions, configs=tuple(self.configs),
            code_version=code_version())

    def restore(self, saved: Checkpoint) -> None:
        """Continue from a checkpoint of this run (ValueError "resume: ..." if it is another's)."""
        saved.check(self.params)
        s = saved.state
        self.state = make_state(s["pos"], s["vel"], s["radius"], float(s["box_state"][0]), engine_model(self.params),
                                species=s["species"], force=s["force"], ids=s["ids"],
                                box_max=box_length(np.asarray(s["radius"]), self.params.phi_ini) * 1.01)
        self.state.box_state[:] = s["box_state"]
        self.phase, self.segment = saved.phase, saved.segment
        self.relax_time, self.energy_in = saved.relax_time, saved.energy_in
        self.best_drop = {"L": saved.best_drop[0], "S": saved.best_drop[1]}
        self.wall_before = saved.wall_s
        # a checkpoint written before CPU time was kept: its wall time bounds the CPU time of one thread
        self.cpu_before = saved.cpu_s if saved.cpu_s is not None else self.wall_before
        for v in SERIES_VARS:
            self.series[v] = np.array(saved.series[v])
        for v in FINE_VARS:
            self.fine[v] = [float(x) for x in saved.fine[v]]
        self.slow_intervals = saved.slow_intervals
        if saved.qs_counts is not None:
            self.qs_counts = np.array(saved.qs_counts, dtype=np.int64)
        if saved.qs_longest is not None:  # older checkpoints: the longest of the minimisations after the resume
            self.longest = np.array(saved.qs_longest, dtype=np.float64)
        if saved.previous is not None:
            self.previous_fractions = saved.previous_fractions
            self.previous = saved.previous
        self.configs = list(saved.configs)
        # the list is not saved: rebuilding it from the boundary's (sorted, wrapped) state
        # reproduces the boundary's list exactly
        rebuild_now(self.state)
        # a checkpoint of an older engine may hold fewer counter slots; the list slots it
        # lacks are those of the rebuild just made
        saved_counters = np.asarray(s["counters"])
        self.state.counters[:saved_counters.shape[0]] = saved_counters

    # ---------------------------------------------------------------- result

    def stats(self) -> dict:
        """Cost and bookkeeping of the finished run (RunResult.stats)."""
        p, s = self.params, self.schedule
        n_large, n_small = p.counts
        wall, cpu = self.elapsed()
        return {"steps": self.state.steps, "dt": p.dt, "wall_s": wall, "cpu_s": cpu,
                "particle_steps": self.state.steps * p.n,
                "rebuilds": self.state.rebuilds, "code_version": code_version(),
                "relax_time": self.relax_time, "steps_per_sample_load": s.load_steps,
                "steps_per_sample_unload": s.unload_steps, "steps_per_sample_fast": s.fast_steps,
                "slow_intervals": self.slow_intervals, "unload_intervals": s.intervals,
                "n_large": n_large, "n_small": n_small, "x_s_realised": realised_x_s(n_large, n_small, p.delta)}

    def result(self) -> RunResult:
        """The RunResult of the finished run."""
        stats = self.stats()
        series, fine = datasets(self.params, self.grid, self.series, self.fine, self.fine_resolution, stats,
                                code_version())
        return RunResult(params=self.params, series=series, configs=list(self.configs), stats=stats, fine=fine)
