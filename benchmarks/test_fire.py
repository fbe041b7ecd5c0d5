"""FIRE minimisation (granjam.engine.fire.minimize) on the standard scenes: FIRE particle-steps per second.

Each round minimises a scene's relaxed configuration from rest at fixed box, with the
protocol's engine model and its dashpots off (what the quasi-static protocols do), for at
most ``FIRE_STEPS`` FIRE steps: the cap is the expected end on these over-jammed scenes,
so every round does the same deterministic work. Compilation is outside the timing (one
warm-up round).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from granjam.bench import SCENES, config_scene, protocol_model
from granjam.engine import make_state
from granjam.engine.fire import Fire, MinimizationError, minimize

#: FIRE steps per round at most
FIRE_STEPS = 2000


def _minimise(state) -> int:
    """FIRE steps taken: all of them when the cap ends the minimisation."""
    try:
        return minimize(state, Fire(max_steps=FIRE_STEPS)).steps
    except MinimizationError:
        return FIRE_STEPS


@pytest.mark.benchmark(group="fire")
@pytest.mark.parametrize("scene", sorted(SCENES))
def test_fire_steps(benchmark, figures, scene_configs, scene):
    config = scene_configs(scene)
    delta, x_s, n_large, n_small = config_scene(config)
    model = dataclasses.replace(protocol_model(delta, x_s, n_large, n_small), gamma_n=0.0, gamma_b=0.0)
    species = np.asarray(config["species"], dtype=np.int8)
    pos, radius, box = config["pos"], config["radius"], float(config["box"])

    def setup():
        return (make_state(pos, np.zeros_like(pos), radius, box, model, species=species),), {}

    steps = benchmark.pedantic(_minimise, setup=setup, rounds=3, iterations=1, warmup_rounds=1)
    figures("fire_steps", steps, "FIRE steps")
    figures.per_second("fire_particle_steps_per_s", len(species) * steps, "particle-steps/s")
