"""Registry-driven tests: every environment of the suite against its own world model and the gym API."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from wtp_planner import plan
from wtp_sim import EnvConfig, EnvConfigError, UnknownEnvError, env_names, make_env

DISCRETE_ENVS = ["boxpush", "doorkey", "maze"]


def model_next(model, state, action):
    """The model's transition: successors omit no-op actions, which leave the state unchanged."""
    return dict(model.successors(state)).get(action, state)


def bfs_length(model, start) -> int | None:
    """Independent breadth-first search: the optimal number of steps to a goal, or None."""
    seen = {start}
    queue = deque([(start, 0)])
    while queue:
        state, depth = queue.popleft()
        if model.is_goal(state):
            return depth
        for _, nxt in model.successors(state):
            if nxt not in seen:
                seen.add(nxt)
                queue.append((nxt, depth + 1))
    return None


def test_registry_names_and_unknown_env_message():
    assert set(DISCRETE_ENVS) <= set(env_names())
    with pytest.raises(UnknownEnvError, match="valid envs: .*maze"):
        make_env("mazee")


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_gymnasium_env_checker(name):
    check_env(make_env(name), skip_render_check=True)


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_model_matches_env_on_random_steps(name):
    env = make_env(name)
    rng = np.random.default_rng(7)
    steps, changed = 0, 0
    episode = 0
    while steps < 1200:
        env.reset(seed=episode, options={"task": episode % len(env.tasks)})
        episode += 1
        model = env.world_model()
        for _ in range(60):
            state = env.state
            action = int(rng.integers(env.action_space.n))
            _, reward, terminated, _, info = env.step(action)
            assert reward == -1.0
            assert info["executed_action"] == action  # no noise configured
            assert env.state == model_next(model, state, action), (name, state, action)
            assert terminated == model.is_goal(env.state)
            changed += env.state != state
            steps += 1
            if terminated:
                break
    assert changed > steps // 4  # the walk really moved


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_planner_is_optimal_on_every_task(name):
    env = make_env(name)
    for task in range(len(env.tasks)):
        for variant in range(env.num_variants(task)):
            env.reset(options={"task": task, "variant": variant})
            model, start = env.world_model(), env.state
            optimum = bfs_length(model, start)
            assert optimum is not None, f"{name} task {task} variant {variant} is unsolvable"
            result = plan(model, start, horizon=optimum + 5)
            assert result.reaches_goal and len(result.actions) == optimum
            for action in result.actions:  # and the plan works in the real env
                _, _, terminated, _, _ = env.step(action)
            assert terminated


@pytest.mark.parametrize("name", DISCRETE_ENVS)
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


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_same_seed_same_episode_with_noise(name):
    def rollout():
        env = make_env(name, EnvConfig(noise=0.3))
        obs, _ = env.reset(seed=11)
        trace = [obs]
        for t in range(40):
            obs, *_ = env.step(t % env.action_space.n)
            trace.append(obs)
        return np.stack(trace)

    np.testing.assert_array_equal(rollout(), rollout())


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_noise_replaces_actions_at_the_configured_rate(name):
    env = make_env(name, EnvConfig(noise=0.5))
    env.reset(seed=3)
    replaced = 0
    for _ in range(400):
        _, _, terminated, truncated, info = env.step(0)
        replaced += info["executed_action"] != 0
        if terminated or truncated:
            env.reset()
    # A random replacement equals the chosen action 1/n of the time.
    expected = 400 * 0.5 * (1 - 1 / env.action_space.n)
    assert abs(replaced - expected) < 0.25 * 400


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_truncation_at_the_time_limit(name):
    env = make_env(name, EnvConfig(max_steps=5))
    env.reset(seed=0)
    model = env.world_model()
    # Find an action that never reaches the goal in 5 steps: spin in place where possible.
    for t in range(5):
        _, _, terminated, truncated, _ = env.step(
            min(range(env.action_space.n), key=lambda a: -model.heuristic(model_next(model, env.state, a)))
        )
        assert not terminated
        assert truncated == (t == 4)


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_task_split_follows_id_fraction(name):
    for fraction, expected in [(0.0, 0), (0.25, 5), (0.5, 10), (1.0, 20)]:
        env = make_env(name, EnvConfig(id_fraction=fraction))
        assert env.in_distribution_tasks == tuple(range(expected))
    assert make_env(name).tasks == make_env(name).tasks  # same task set every time


@pytest.mark.parametrize(
    "kwargs, message",
    [({"id_fraction": 1.5}, "id_fraction must be in"), ({"noise": -0.1}, "noise"), ({"max_steps": 0}, "max_steps")],
)
def test_bad_env_config_is_refused(kwargs, message):
    with pytest.raises(EnvConfigError, match=message):
        EnvConfig(**kwargs)


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_invalid_action_and_task_are_refused_with_valid_range(name):
    env = make_env(name)
    env.reset(seed=0)
    before = env.state
    for bad in (-1, env.action_space.n, 1.5, float("nan"), "up"):
        with pytest.raises(ValueError, match=r"action must be an integer in \[0, "):
            env.step(bad)
    assert env.state == before
    with pytest.raises(EnvConfigError, match="task must be an integer"):
        env.reset(options={"task": 99})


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


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_render_returns_an_image(name):
    env = make_env(name, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_state_vector_round_trip_and_bad_vectors(name):
    env = make_env(name)
    rng = np.random.default_rng(2)
    for episode in range(10):
        env.reset(seed=episode)
        for _ in range(15):
            assert env.decode_state_vector(env.state_vector()) == (env.task_index, env.variant_index, env.state)
            if env.step(int(rng.integers(env.action_space.n)))[2]:
                break
    good = env.state_vector()
    for bad, message in [
        (good[:-1], "must have"),
        ([*good[:-1], float("nan")], "finite integer"),
        ([99.0, *good[1:]], "task must be in"),
        ([good[0], good[1], *([-5.0] * env.state_size)], name),
    ]:
        with pytest.raises(ValueError, match=message):
            env.decode_state_vector(bad)


# Fingerprints of the default task sets. The task set must be the same on every machine; if a
# dependency change (numpy's generator, MiniGrid's layouts) alters it, every stored result is
# about different tasks: this test says so instead of letting it pass silently.
TASK_SET_FINGERPRINTS = {"boxpush": "eac0ba1fc91614d7", "doorkey": "cf6739de927866f5", "maze": "fe7cd2cbec51e371"}


@pytest.mark.parametrize("name", DISCRETE_ENVS)
def test_task_set_is_the_same_on_every_machine(name):
    import hashlib

    digest = hashlib.sha256(repr(make_env(name).tasks).encode()).hexdigest()[:16]
    assert digest == TASK_SET_FINGERPRINTS[name]
