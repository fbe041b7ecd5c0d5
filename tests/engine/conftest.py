import numpy as np
import pytest

from granjam.params import box_length, particle_counts, radii_and_species


def random_packing(n, delta, x_s, phi, seed, v_scale=0.0):
    """Random (overlapping) placement: pos, vel, radius, species, box."""
    n_large, n_small = particle_counts(n, delta, x_s)
    radius, species = radii_and_species(n_large, n_small, delta)
    box = box_length(radius, phi)
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, box, (n, 3))
    vel = rng.normal(0.0, v_scale, (n, 3))
    return pos, vel, radius, species, box


@pytest.fixture
def packing_factory():
    return random_packing
