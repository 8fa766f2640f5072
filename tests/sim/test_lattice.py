"""The lattice's vectorised neighbour test against the one-move slab test the envs step with."""

from __future__ import annotations

import numpy as np
import pytest

from wtp_sim.lattice import BoxWorld, unit_moves


@pytest.mark.parametrize("dimension", [2, 3])
def test_whole_moves_is_exactly_fraction_at_least_one(dimension):
    rng = np.random.default_rng(dimension)
    for trial in range(1500):
        count = int(rng.integers(0, 4))
        lower = rng.uniform(0.0, 0.8, (count, dimension))
        world = BoxWorld(
            [0.0] * dimension, [1.0] * dimension, lower, lower + rng.uniform(0.01, 0.3, (count, dimension))
        )
        start = rng.uniform(-0.05, 1.05, dimension)
        if count and trial % 3 == 0:
            start[0] = lower[0, 0]  # on a face: the open-set rule decides
        if trial % 4 == 0:
            start = np.round(start / 0.05) * 0.05  # on the lattice, where faces are met exactly
        deltas = unit_moves(dimension) * 0.05 * float(rng.choice([0.5, 1.0, 2.0]))
        expected = [world.fraction(tuple(start), tuple(d)) >= 1.0 for d in deltas]
        assert world.whole_moves(start, deltas).tolist() == expected
