"""The quasi-static protocols (docs/design.md "Quasi-static protocol").

protocol = "quasistatic": the placement and compression of every run (granjam.protocol.skeleton);
then, instead of relaxation, loading and unloading at a rate, affine steps of phi_step to
every grid point, each followed by a FIRE 2.0 minimisation (granjam.engine.fire), with the
observables of the minimised states (contacts: overlaps above engine.fire.OVERLAP_TOL).
Where n_L or n_S changes by more than near_change over an unloading interval, the interval
is bisected per species (O'Hern et al., PRE 68, 011306 (2003)) down to phi_resolution,
always decompressing from the jammed side of the bracket; the bisection samples join the
run's `fine` series, where the reductions' sub-grid phi_J (`jamming.sharpest_step`) finds
them. protocol = "quasistatic_unload" loads dynamically instead (from the minimum at phi_0,
at rate_load), minimises at phi_max and unloads as "quasistatic" does.

Checkpoints are written inside long minimisations too: the last boundary's checkpoint, the
minimisations finished since and the one under way (granjam.protocol.checkpoint.Inside), so
that a minimisation longer than a session still finishes across several.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..engine import rebuild_now
from ..engine.fire import Fire, MinimizationError, MinimizationInterrupted, minimize
from ..engine.state import restore_arrays
from ..params import box_length
from .checkpoint import Checkpoint, Inside, restore_particles, snapshot
from .results import PHASES, RunInterrupted
from .skeleton import Run

#: FIRE steps between stop() calls inside a minimisation (~2-10 s at N = 2000-6000): FIRE's default
STOP_CHECK_FIRE_STEPS = Fire.stop_check_every


class QuasistaticRun(Run):
    """protocol = "quasistatic": affine steps and minimisations both ways, bisection unloading."""

    def __init__(self, params, progress, checkpoint, checkpoint_interval_s: float, stop=None):
        super().__init__(params, progress, checkpoint, checkpoint_interval_s, stop)
        self.fire = Fire(force_tol=params.fire_force_tol, max_steps=params.fire_max_steps,
                         stop_check_every=STOP_CHECK_FIRE_STEPS)
        # checkpoints inside a minimisation: the last boundary's checkpoint, the minimisations
        # finished since (their steps and end states) and, on resume, what the checkpoint holds of them
        self.at_boundary: Checkpoint | None = None
        self.journal: list[tuple[int, dict]] = []
        self.replay: Inside | None = None
        self.wrote_inside = False
        self.since_boundary = 0  # minimisations finished since the last boundary
        self.fine_resolution = params.phi_step
        while self.fine_resolution > params.phi_resolution * (1.0 + 1e-9):
            self.fine_resolution /= 2.0

    # ---------------------------------------------------------------- phase hooks

    def relax_step(self) -> bool:
        self.affine(self.grid[0])
        self.minimise()
        self.measure()
        return True

    def load_interval(self, k: int) -> None:
        self.affine(self.grid[k + 1 - self.k0])
        self.minimise()

    def unload_interval(self, k: int) -> None:
        """Unload from grid point k to k - 1 by one affine step and a minimisation; bisect
        the interval for every species whose contact fraction changed by > near_change."""
        p = self.params
        column = k - self.k0
        upper = snapshot(self.state)
        self.affine(self.grid[column - 1])
        self.minimise()
        _, _, lower_summary = self.measure()
        changed = [s for s, name in enumerate(("n_L", "n_S"))
                   if abs(lower_summary[name] - self.series[name][1][column]) / self.share[s] > p.near_change]
        if not changed:
            return
        lower = snapshot(self.state)
        cache = {}
        for s in changed:
            self.bisect(s, k, upper, lower_summary, cache)
        restore_particles(self.state, lower)

    def progress_fraction(self) -> float:
        # the FIRE cost is not known ahead: progress along the phases
        n_samples = max(1, self.k1 - self.k0)
        done = {"compress": min(1.0, self.state.steps / max(1, self.schedule.compress_steps)), "relax": 1.0,
                "load": 1.0 + self.segment / n_samples, "unload": 2.0 + self.segment / n_samples}
        return min(1.0, done.get(PHASES[min(self.phase, 3)], 3.0) / 3.0)

    def boundary_reached(self) -> None:
        if self.replay is not None:
            raise ValueError("resume: the checkpoint's minimisations do not match this run")
        self.since_boundary = 0

    def boundary_record(self) -> Checkpoint | None:
        if self.checkpoint is None:
            return None
        # a checkpoint inside the next minimisations starts from this boundary
        self.at_boundary = self.record()
        self.journal = []
        return self.at_boundary

    # ---------------------------------------------------------------- steps

    def affine(self, phi: float) -> None:
        """Scale positions and box affinely to packing fraction phi; rebuild the list."""
        state = self.state
        new_box = box_length(state.radius, phi)
        state.pos *= new_box / state.box
        state.box_state[0] = new_box
        rebuild_now(state)

    def bisect(self, s: int, k: int, upper: dict, lower_summary: dict, cache: dict) -> None:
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
                restore_particles(self.state, hi_state)
                self.affine(mid)
                self.minimise()
                _, _, summary = self.measure()
                mid_state = snapshot(self.state)
                cache[(hi, mid)] = (summary, mid_state)
                self.fine_sample(mid, summary)
                self.qs_counts[2] += 1
            if (summary[name] / self.share[s] > threshold) == side_hi:
                hi, hi_state = mid, mid_state
            else:
                lo = mid

    # ---------------------------------------------------------------- minimisations

    def minimise(self) -> None:
        """FIRE-minimise the current state; with a checkpoint callback, checkpoints are
        written inside the minimisation too (each checkpoint interval, and on stop), so a
        minimisation longer than a session still finishes across several."""
        index = self.since_boundary
        resume = None
        if self.replay is not None:  # resuming from a checkpoint written inside a minimisation
            done = self.replay.finished
            if index < len(done):  # finished before that checkpoint: its end state, no FIRE steps
                steps, arrays = done[index]
                restore_arrays(self.state, arrays)
                self.finished_minimisation(steps)
                return
            if index != len(done):
                raise ValueError("resume: the checkpoint's minimisations do not match this run")
            restore_arrays(self.state, self.replay.now)
            resume = (self.replay.fire_params, self.replay.fire_count)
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
            self.journal.append((steps, snapshot(self.state)))

    def pause_minimisation(self, params: np.ndarray, count: np.ndarray) -> bool:
        """Every STOP_CHECK_FIRE_STEPS FIRE steps: report progress, checkpoint when due or
        asked to stop; True stops the run (RunInterrupted)."""
        import time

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
        wall, cpu = self.elapsed()
        inside = Inside(finished=tuple(self.journal), now=snapshot(self.state), fire_params=params, fire_count=count)
        return dataclasses.replace(self.at_boundary, wall_s=wall, cpu_s=cpu, inside=inside).to_dict()

    # ---------------------------------------------------------------- checkpoints and result

    def restore(self, saved: Checkpoint) -> None:
        super().restore(saved)
        if self.checkpoint is not None:  # copies: the engine must not share the arrays it goes on to change
            state = {name: np.array(array, copy=True) for name, array in saved.state.items()}
            self.at_boundary = dataclasses.replace(saved, state=state, inside=None)
        self.replay = saved.inside  # written inside a minimisation: replay the interval up to it

    def stats(self) -> dict:
        """The stats of every run and the minimiser's counts (FIRE steps are in steps and particle_steps too)."""
        stats = super().stats()
        stats.update({"protocol": self.params.protocol, "minimizations": int(self.qs_counts[0]),
                      "fire_steps": int(self.qs_counts[1]), "bisection_points": int(self.qs_counts[2]),
                      "fire_steps_longest": int(self.longest[0]), "phi_longest_minimization": float(self.longest[1])})
        return stats


class QuasistaticUnloadRun(QuasistaticRun):
    """protocol = "quasistatic_unload": dynamic loading at rate_load, a minimisation at phi_max,
    quasi-static unloading."""

    def load_interval(self, k: int) -> None:
        self.ramp_load(k)

    def at_phi_max(self) -> None:
        self.minimise()  # unload from the minimum at phi_max
