"""The seeded generators: deterministic, well-formed, and close to the real train split."""

import numpy as np
import pytest

from tkheur.grid.generators import corner_connected, generate_maps
from tkheur.grid.maps import ENVS, load_dataset


@pytest.mark.parametrize("env", ENVS)
def test_generator_is_seeded_and_well_formed(env):
    a = generate_maps(env, 3, seed=5)
    b = generate_maps(env, 3, seed=5)
    c = generate_maps(env, 3, seed=6)
    assert all(m.shape == (201, 201) and m.dtype == bool for m in a)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))
    assert generate_maps(env, 1, seed=5, size=97)[0].shape == (97, 97)


def test_mazes_use_the_mirrored_query():
    for m in generate_maps("mazes", 20, seed=1):
        assert not corner_connected(m)
        assert corner_connected(m[::-1])  # (H-1, 0) to (0, W-1)


@pytest.mark.parametrize("env", ENVS)
def test_generators_match_real_train_split(data_dir, env):
    """Obstacle density within 0.02 of the real maps; share solvable corner to corner within 0.1."""
    real = load_dataset(data_dir, env, "train", limit=200)
    gen = generate_maps(env, 200, seed=0)
    dens = lambda ms: float(np.mean([1 - m.mean() for m in ms]))  # noqa: E731
    solv = lambda ms: float(np.mean([corner_connected(m) for m in ms]))  # noqa: E731
    assert abs(dens(gen) - dens(real)) < 0.02, (dens(gen), dens(real))
    assert abs(solv(gen) - solv(real)) <= 0.1, (solv(gen), solv(real))
