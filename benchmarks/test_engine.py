"""Engine throughput on the standard scenes (granjam.bench): particle-steps per second.

The same measurement as ``python -m granjam.bench`` at a small N: each round builds the
engine state from the scene's relaxed configuration, takes 20 untimed steps (compiled
kernels, warm caches), then times ``--bench-steps`` steps at fixed box with the engine
model of a default protocol run of that (delta, x_s) (``granjam.bench.protocol_model``).
"""

from __future__ import annotations

import numpy as np
import pytest

from granjam.bench import SCENES, config_scene, protocol_model
from granjam.engine import initial_forces, make_state, run


@pytest.mark.benchmark(group="engine")
@pytest.mark.parametrize("scene", sorted(SCENES))
def test_engine_steps(benchmark, figures, scene_configs, bench_steps, scene):
    config = scene_configs(scene)
    delta, x_s, n_large, n_small = config_scene(config)
    model = protocol_model(delta, x_s, n_large, n_small)
    species = np.asarray(config["species"], dtype=np.int8)

    def setup():
        state = make_state(config["pos"], config["vel"], config["radius"], float(config["box"]), model,
                           species=species)
        initial_forces(state)
        run(state, 20)
        return (state, bench_steps), {}

    benchmark.pedantic(run, setup=setup, rounds=3, iterations=1)
    n = len(species)
    figures.per_second("particle_steps_per_s", n * bench_steps, "particle-steps/s")
