"""Every registered environment against the gym API, its own planning model and the wire format.

Parametrised over ``wtp_sim.env_names()``: an env gets these tests by being registered
(docs/adding_an_env.md). Env-specific behaviour is tested in the env's own test module.
"""

from __future__ import annotations

import hashlib
import math
from collections import deque

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from wtp_planner import plan, plan_from
from wtp_sim import REGISTRY, EnvConfig, EnvConfigError, UnknownEnvError, env_class, env_names, make_env
from wtp_sim.interface import messages

ENVS = env_names()
GRID_ENVS = [name for name in ENVS if env_class(name).integer_state]


def random_walk_states(env, rng, episodes=6, steps=25):
    """(task, variant, state) tuples visited by random actions from task starts."""
    seen = []
    for episode in range(episodes):
        env.reset(seed=episode, options={"task": episode % len(env.tasks)})
        for _ in range(steps):
            seen.append((env.task_index, env.variant_index, env.state))
            if env.step(env.random_action())[2]:
                break
    return seen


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


def test_registry_names_ids_and_unknown_env_message():
    for name, entry in REGISTRY.items():
        assert env_class(name).name == name
        assert entry.gym_id in gym.registry
    with pytest.raises(UnknownEnvError, match="valid envs: " + ", ".join(ENVS)):
        make_env("mazee")


@pytest.mark.parametrize("name", ENVS)
def test_every_fact_is_declared_on_the_env(name):
    cls = env_class(name)
    assert cls.title and cls.task_horizon > 0 and cls.default_max_steps > 0 and cls.default_timesteps > 0
    assert len(cls.plan_horizons) == 3 and all(k > 0 for k in cls.plan_horizons)
    assert list(cls.plan_horizons) == sorted(cls.plan_horizons)
    assert cls.distance_scale > 0 and cls.demo_steps > 0 and cls.task_fingerprint


@pytest.mark.parametrize("name", ENVS)
def test_gymnasium_env_checker(name):
    check_env(make_env(name), skip_render_check=True)


@pytest.mark.parametrize("name", ENVS)
def test_task_set_is_the_same_on_every_machine(name):
    digest = hashlib.sha256(repr(make_env(name).tasks).encode()).hexdigest()[:16]
    assert digest == env_class(name).task_fingerprint


@pytest.mark.parametrize("name", ENVS)
def test_same_seed_same_episode_with_noise(name):
    def rollout():
        env = make_env(name, EnvConfig(noise=0.3))
        rng = np.random.default_rng(5)
        parts = [env.observation_parts(env.reset(seed=11)[0])]
        for _ in range(30):
            action = env.action_space.sample() if not env.discrete else int(rng.integers(env.action_space.n))
            if not env.discrete:
                action = np.asarray(rng.uniform(env.action_space.low, env.action_space.high))
            obs, *_ = env.step(action)
            parts.append(env.observation_parts(obs))
        return parts

    first, second = rollout(), rollout()
    for a, b in zip(first, second, strict=True):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("name", ENVS)
def test_begin_is_reset_without_the_observation(name):
    """``begin`` starts the same episode as ``reset`` (info, snapshots: state and distance, the generator
    after it: the noisy steps that follow) without building an observation; one built afterwards is
    ``reset``'s. (Building Fetch's observation sets the arm's joints to render: nothing may rely on it.)"""

    def episode(begin: bool):
        env = make_env(name, EnvConfig(noise=0.2))
        built = []
        observation_for = env.observation_for
        env.reset(seed=4, options={"task": 0})  # an earlier episode of the same task leaves its world behind
        for _ in range(3):
            env.advance(env.random_action())
        env.observation_for = lambda *a: built.append(a) or observation_for(*a)
        if begin:
            info = env.begin(seed=5, options={"task": 0})
            assert not built  # begin built no observation
            states = [env.snapshot(0, 0.0, False, False)]  # before any observation is built
            first = env.observation()
        else:
            first, info = env.reset(seed=5, options={"task": 0})
            states = [env.snapshot(0, 0.0, False, False)]
        for _ in range(8):
            env.advance(env.random_action())
            states.append(env.snapshot(0, 0.0, False, False))
        return env.observation_parts(first), info, states

    (reset_obs, reset_info, reset_states), (begun_obs, begun_info, begun_states) = episode(False), episode(True)
    assert begun_info == reset_info and begun_states == reset_states
    assert reset_obs.keys() == begun_obs.keys() and all(np.array_equal(reset_obs[k], begun_obs[k]) for k in reset_obs)


@pytest.mark.parametrize("name", ENVS)
def test_truncation_at_the_time_limit(name):
    env = make_env(name, EnvConfig(max_steps=5))
    env.reset(seed=0)
    for t in range(5):
        # The planning model's worst successor: the move that takes the agent furthest from the goal.
        problem = env.planning_problem(env.task_index, env.variant_index, env.state)
        successors = list(problem.problem.successors(problem.start))
        action, _ = max(successors, key=lambda s: problem.problem.heuristic(s[1]))
        (action,) = problem.env_actions((action,)) or (env.random_action(),)
        _, _, terminated, truncated, _ = env.step(action)
        assert not terminated
        assert truncated == (t == 4)


@pytest.mark.parametrize("name", ENVS)
def test_the_planning_model_is_the_env_s_own_step(name):
    """Every successor the planner may take leads, in the real env, to the state the model predicts."""
    env = make_env(name)
    rng = np.random.default_rng(7)
    checked = blocked = attempts = 0
    for episode in range(8):
        env.reset(seed=episode, options={"task": episode % len(env.tasks)})
        for _ in range(20):
            problem = env.planning_problem(env.task_index, env.variant_index, env.state)
            successors = list(problem.problem.successors(problem.start))
            assert successors, f"{name}: no successor from {env.state}"
            search_action, node = successors[int(rng.integers(len(successors)))]
            actions = problem.env_actions((search_action,))
            attempts += 1
            assert actions is not None and len(actions) <= 1
            if not actions:  # only a mapped search (Fetch: IK, arm collisions) may be unable to execute a move
                assert problem.to_env_actions is not None, (name, search_action)
                blocked += 1
                env.step(env.random_action())
                continue
            _, reward, terminated, _, _ = env.step(actions[0])
            assert reward == -1.0
            expected = problem.env_state(node)
            if expected is not None:
                assert env.state == expected, (name, search_action)
                assert terminated == problem.problem.is_goal(node)
                checked += 1
            if terminated:
                break
    assert checked > 0 or not env.discrete
    assert blocked <= 0.05 * attempts, f"{name}: {blocked} of {attempts} moves could not be executed"


@pytest.mark.parametrize("name", ENVS)
def test_transition_is_the_env_s_own_step_for_any_action(name):
    env = make_env(name)
    for episode in range(6):
        env.reset(seed=episode, options={"task": episode % len(env.tasks)})
        for _ in range(30):
            state, action = env.state, env.validate_action(env.random_action())
            expected = env.transition(env.task_index, env.variant_index, state, action)
            terminated = env.step(action)[2]
            assert env.state == expected, (name, state, action)
            assert terminated == env.is_goal_state(env.task_index, env.variant_index, env.state)
            if terminated:
                break


@pytest.mark.parametrize("name", GRID_ENVS)
def test_grid_model_matches_env_on_random_actions_including_no_ops(name):
    env = make_env(name)
    rng = np.random.default_rng(7)
    steps = 0
    episode = 0
    while steps < 1000:
        env.reset(seed=episode, options={"task": episode % len(env.tasks)})
        episode += 1
        model = env.world_model()
        for _ in range(60):
            state = env.state
            action = int(rng.integers(env.action_space.n))
            _, _, terminated, _, info = env.step(action)
            assert info["executed_action"] == action  # no noise configured
            assert env.state == dict(model.successors(state)).get(action, state), (name, state, action)
            assert terminated == model.is_goal(env.state)
            steps += 1
            if terminated:
                break


@pytest.mark.parametrize("name", GRID_ENVS)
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


@pytest.mark.parametrize("name", ENVS)
def test_plans_of_every_horizon_are_executable(name):
    env = make_env(name)
    rng = np.random.default_rng(3)
    for task, variant, state in random_walk_states(env, rng, episodes=4, steps=10)[::3]:
        for horizon in env_class(name).plan_horizons:
            result = plan_from(env, task, variant, state, horizon)
            assert len(result.actions) <= horizon
            assert result.success == (len(result.actions) > 0 or result.reaches_goal)
            for action in result.actions:
                assert env.validate_action(action) == action


@pytest.mark.parametrize("name", ENVS)
def test_noise_replaces_or_perturbs_actions(name):
    env = make_env(name, EnvConfig(noise=0.5))
    env.reset(seed=3)
    changed = 0
    chosen = 0 if env.discrete else tuple(0.0 for _ in range(env.action_dim))
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(chosen)
        changed += info["executed_action"] != chosen
        if terminated or truncated:
            env.reset()
    if env.discrete:  # a random replacement equals the chosen action 1/n of the time
        expected = 300 * 0.5 * (1 - 1 / env.action_space.n)
        assert abs(changed - expected) < 0.25 * 300
    else:  # Gaussian noise of variance 0.5 changes every action
        assert changed == 300


@pytest.mark.parametrize("name", ENVS)
def test_task_split_follows_id_fraction(name):
    for fraction, expected in [(0.0, 0), (0.25, 5), (0.5, 10), (1.0, 20)]:
        env = make_env(name, EnvConfig(id_fraction=fraction))
        assert env.in_distribution_tasks == tuple(range(expected))


@pytest.mark.parametrize(
    "kwargs, message",
    [({"id_fraction": 1.5}, "id_fraction must be in"), ({"noise": -0.1}, "noise"), ({"max_steps": 0}, "max_steps")],
)
def test_bad_env_config_is_refused(kwargs, message):
    with pytest.raises(EnvConfigError, match=message):
        EnvConfig(**kwargs)


@pytest.mark.parametrize("name", ENVS)
def test_invalid_actions_are_refused_with_the_valid_range_and_change_nothing(name):
    env = make_env(name)
    env.reset(seed=0)
    before = env.state
    if env.discrete:
        bad = [-1, env.action_space.n, 1.5, float("nan"), "up", [0, 1]]
        pattern = r"action must be an integer in \[0, "
    else:
        dim = env.action_dim
        bad = [[float("nan")] * dim, [math.inf] * dim, [0.0] * (dim + 1), "up", []]
        pattern = rf"action must be {dim} finite numbers"
    for action in bad:
        with pytest.raises(ValueError, match=pattern):
            env.step(action)
        with pytest.raises(ValueError):
            env.decode_actions([float("nan")] * env.action_dim, env.action_dim)
    assert env.state == before and env.steps == 0
    with pytest.raises(EnvConfigError, match="task must be an integer"):
        env.reset(options={"task": 99})


@pytest.mark.parametrize("name", ENVS)
def test_actions_round_trip_through_the_wire_format(name):
    env = make_env(name)
    env.reset(seed=1)
    actions = tuple(env.validate_action(env.random_action()) for _ in range(5))
    flat = messages.flatten_actions(actions, env.action_dim)
    assert env.decode_actions(flat, env.action_dim) == actions
    with pytest.raises(ValueError):
        env.decode_actions(flat[:-1] if env.action_dim > 1 else [*flat, 0.5], env.action_dim)


@pytest.mark.parametrize("name", ENVS)
def test_state_vector_round_trip_and_bad_vectors(name):
    env = make_env(name)
    rng = np.random.default_rng(2)
    for task, variant, state in random_walk_states(env, rng, episodes=5, steps=15):
        env_state = (task, variant, state)
        vector = [float(task), float(variant), *map(float, env.encode_state(state))]
        assert env.decode_state_vector(vector) == env_state
    good = env.state_vector()
    for bad, message in [
        (good[:-1], "must have"),
        ([*good[:-1], float("nan")], "finite"),
        ([99.0, *good[1:]], "task must be in"),
        ([0.5, *good[1:]], "finite integer"),
        ([good[0], good[1], *([-5.0] * env.state_size)], name),
    ]:
        with pytest.raises(ValueError, match=message):
            env.decode_state_vector(bad)


@pytest.mark.parametrize("name", ENVS)
def test_observation_parts_have_the_declared_shapes_and_survive_the_wire(name):
    env = make_env(name)
    obs, _ = env.reset(seed=4)
    parts = env.observation_parts(obs)
    assert {k: v.shape for k, v in parts.items()} == env.observation_shapes()
    assert set(parts) - {"vector"} == set(env.camera_names)
    for camera in env.camera_names:
        fields = messages.image(parts[camera], 1234, camera)

        class Message:  # what image_array reads of a sensor_msgs/Image
            pass

        message = Message()
        for key, value in fields.items():
            setattr(message, key, value)
        decoded = messages.image_array(message)
        assert decoded.dtype == np.float32 and np.array_equal(decoded, parts[camera]), camera


@pytest.mark.parametrize("name", ENVS)
def test_draw_gives_a_frame_and_one_point_per_state(name):
    env = make_env(name)
    rng = np.random.default_rng(0)
    visited = random_walk_states(env, rng, episodes=1, steps=10)
    task, variant, _ = visited[0]
    frame, points = env.draw(task, variant, [state for _, _, state in visited])
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert points.shape == (len(visited), 2)
    assert (points >= 0).all() and (points[:, 0] <= frame.shape[1]).all() and (points[:, 1] <= frame.shape[0]).all()


@pytest.mark.parametrize("name", ENVS)
def test_render_returns_an_image(name):
    env = make_env(name, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
