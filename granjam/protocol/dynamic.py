"""The dynamic protocol (paper section 2): relaxation, then loading and unloading at a rate.

After the compression (granjam.protocol.skeleton) the box is held at the first grid point
until the kinetic energy per particle is below relax_ke (or relax_max_time has passed);
the box is then ramped to phi_max at rate_load and back at rate_unload. Away from
transitions (`DynamicRun.near_transition`) unloading runs adaptive_speedup times faster;
near one it runs at rate_unload with refine sub-samples per interval in the fine series.
"""

from __future__ import annotations

from ..params import box_length
from .skeleton import Run

#: below this fraction of either species in contact a packing counts as unjammed (adaptive rate)
UNJAMMED_FRACTION = 0.1


class DynamicRun(Run):
    """protocol = "dynamic"."""

    def relax_step(self) -> bool:
        p = self.params
        chunk = self.schedule.chunk_steps
        if self.segment == 0:
            # land exactly on the first grid point (the ramp's last step rounds)
            self.state.box_state[0] = box_length(self.state.radius, self.grid[0])
        self.advance(chunk, self.grid[0], 0.0, 0)
        self.relax_time += chunk * p.dt
        self.segment += 1
        _, _, summary = self.measure()
        return summary["kinetic_energy"] / p.n < p.relax_ke or self.relax_time >= p.relax_max_time

    def load_interval(self, k: int) -> None:
        self.ramp_load(k)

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
        n = self.schedule.unload_steps if near else self.schedule.fast_steps
        sub = p.refine if near else 1
        per = n // sub
        phi_k = self.grid[k - self.k0]
        for s in range(sub):
            self.advance(per, phi_k, -p.phi_step / n, s * per)
            if s < sub - 1:
                self.fine_sample(round(phi_k - (s + 1) * p.phi_step / sub, 12))
        self.slow_intervals += int(near)
