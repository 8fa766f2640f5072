"""Behaviour specific to the grid environments (Box Push, DoorKey, Maze)."""

from __future__ import annotations

import numpy as np
import pytest
from test_registry import GRID_ENVS, bfs_length

from wtp_sim import make_env


@pytest.mark.parametrize("name", GRID_ENVS)
def test_distance_feature_is_the_search_free_heuristic(name):
    env = make_env(name)
    rng = np.random.default_rng(0)
    for episode in range(20):
        env.reset(seed=episode)
        for _ in range(20):
            h = env.world_model().heuristic(env.state)
            if np.isfinite(h):
                assert env.distance_to_goal() == pytest.approx(h)
            if env.step(int(rng.integers(env.action_space.n)))[2]:
                break


def test_boxpush_has_irrecoverable_states():
    env = make_env("boxpush")
    rng = np.random.default_rng(1)
    dead = 0
    for episode in range(30):
        if dead >= 3:  # each check is a full breadth-first search of the layout
            break
        env.reset(seed=episode)
        for _ in range(30):
            env.step(int(rng.integers(4)))
            if np.isinf(env.world_model().heuristic(env.state)):
                dead += 1
                assert bfs_length(env.world_model(), env.state) is None  # really unsolvable
                break
    assert dead > 0


def test_boxpush_state_and_distance_are_those_of_its_grids():
    """The memoised state tuple follows every change of the grids, and the plain-integer distance equals
    the grid formula it replaced (numpy over the box and goal grids), on 24,000 states of noisy episodes."""
    from wtp_sim import EnvConfig

    def grid_distance(env):
        misplaced = np.argwhere(env._boxes & ~env._goals)
        if len(misplaced) == 0:
            return 0.0
        goals = np.argwhere(env._goals)
        to_goal = np.abs(misplaced[:, None, :] - goals[None, :, :]).sum(-1).min(1).sum()
        return float(to_goal + np.abs(misplaced - env._agent).sum(-1).min() - 1)

    env = make_env("boxpush", EnvConfig(noise=0.3))
    rng = np.random.default_rng(0)
    checked = 0
    for episode in range(400):
        env.begin(seed=episode)
        for _ in range(60):
            boxes = tuple(sorted((int(r), int(c)) for r, c in np.argwhere(env._boxes)))
            assert env.state == ((int(env._agent[0]), int(env._agent[1])), boxes)
            assert env.distance_to_goal() == grid_distance(env)
            checked += 1
            if env.advance(int(rng.integers(4)))[1]:
                break
    assert checked > 20_000


def test_boxpush_task_generation_keeps_solutions_of_12_to_40_steps():
    env = make_env("boxpush")
    for task in env.tasks:
        model = env.model_for(env.tasks.index(task), 0)
        assert 12 <= task.solution_length <= 40
        assert bfs_length(model, task.start) == task.solution_length


@pytest.mark.parametrize(
    "name, state, message",
    [
        ("maze", None, "is a wall"),
        ("boxpush", [1, 1, 1, 1, 2, 2, 3, 3], "distinct cells"),
        ("doorkey", None, "cannot stand in the wall"),
    ],
)
def test_invalid_states_are_refused(name, state, message):
    env = make_env(name)
    env.reset(seed=0, options={"task": 0})
    if state is None:  # a wall cell of task 0
        walls = env.tasks[0].walls
        row, col = next((r, c) for r in range(1, len(walls) - 1) for c in range(1, len(walls) - 1) if walls[r][c])
        vector = env.state_vector()
        if name == "maze":
            vector[2:4] = [float(row), float(col)]
        else:  # doorkey walls are [y][x]
            vector[2:4] = [float(col), float(row)]
    else:
        vector = [0.0, 0.0, *map(float, state)]
    with pytest.raises(ValueError, match=message):
        env.decode_state_vector(vector)
