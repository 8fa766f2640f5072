"""DoorKey: the compact world model against the real MiniGrid env, its heuristic, and the env API."""

from __future__ import annotations

from collections import defaultdict, deque

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from minigrid.core.world_object import Door, Key
from minigrid.envs import DoorKeyEnv as MiniGridDoorKey

from wtp_planner.astar import PlanStatus, plan
from wtp_sim import EnvConfig, make_env
from wtp_sim.doorkey import OBS_SIZE, DoorKeyEnv
from wtp_sim.doorkey_model import DOOR_CLOSED, DOOR_LOCKED, DOOR_OPEN, DoorKeyTask

ACTIONS = range(6)
# Random-walk action distribution (left, right, forward, pickup, drop, toggle). Uniform random
# actions unlock the door about once in 2000 steps and hardly ever close it again, so the walk
# also takes pickup (toggle) with probability FRONT_BIAS when the real env shows the key (the
# door) in front of the agent: the door then cycles locked -> open <-> closed every few episodes.
ACTION_PROBS = np.array([0.2, 0.2, 0.35, 0.1, 0.05, 0.1])
FRONT_BIAS = 0.5


def scan_state(minigrid: MiniGridDoorKey) -> tuple:
    """The compact state read by scanning MiniGrid's grid (independent of DoorKeyEnv.state)."""
    key_pos, door_state = None, None
    for y in range(minigrid.height):
        for x in range(minigrid.width):
            obj = minigrid.grid.get(x, y)
            if isinstance(obj, Key):
                assert key_pos is None
                key_pos = (x, y)
            elif isinstance(obj, Door):
                assert door_state is None
                door_state = DOOR_OPEN if obj.is_open else (DOOR_LOCKED if obj.is_locked else DOOR_CLOSED)
    carrying = isinstance(minigrid.carrying, Key)
    assert carrying != (key_pos is not None), "the key is either carried or on the grid"
    x, y = (int(v) for v in minigrid.agent_pos)
    return (x, y, int(minigrid.agent_dir), carrying, key_pos, door_state)


def force_state(minigrid: MiniGridDoorKey, state: tuple) -> None:
    """Put a reset MiniGrid DoorKey env into the compact ``state`` (same layout)."""
    x, y, d, carrying, key_pos, door_state = state
    key = minigrid.carrying if isinstance(minigrid.carrying, Key) else None
    for j in range(minigrid.height):
        for i in range(minigrid.width):
            obj = minigrid.grid.get(i, j)
            if isinstance(obj, Key):
                key = obj
                minigrid.grid.set(i, j, None)
            elif isinstance(obj, Door):
                obj.is_locked = door_state == DOOR_LOCKED
                obj.is_open = door_state == DOOR_OPEN
    assert key is not None
    if carrying:
        minigrid.carrying, key.cur_pos = key, np.array([-1, -1])
    else:
        minigrid.carrying, key.cur_pos = None, key_pos
        minigrid.grid.set(*key_pos, key)
    minigrid.agent_pos, minigrid.agent_dir = (x, y), d


def plain_minigrid(task: DoorKeyTask) -> MiniGridDoorKey:
    """An unmodified MiniGrid DoorKey-8x8 env reset to ``task``'s layout."""
    minigrid = MiniGridDoorKey(size=8, max_steps=10**9)
    minigrid.reset(seed=task.layout_seed)
    return minigrid


def reachable_graph(model, start) -> dict[tuple, list[tuple]]:
    """Every state reachable from ``start`` -> its 6 successors under ``transition`` (no-ops kept)."""
    graph: dict[tuple, list[tuple]] = {}
    queue = deque([start])
    graph[start] = []
    while queue:
        state = queue.popleft()
        graph[state] = [model.transition(state, a) for a in ACTIONS]
        for child in graph[state]:
            if child not in graph:
                graph[child] = []
                queue.append(child)
    return graph


def distances_to_goal(graph: dict[tuple, list[tuple]], goal: tuple[int, int]) -> dict[tuple, int]:
    """Exact steps-to-goal of every state of ``graph``, by BFS backwards from the goal states."""
    parents: dict[tuple, list[tuple]] = defaultdict(list)
    for state, children in graph.items():
        for child in children:
            parents[child].append(state)
    dist = {s: 0 for s in graph if (s[0], s[1]) == goal}
    queue = deque(dist)
    while queue:
        state = queue.popleft()
        for parent in parents[state]:
            if parent not in dist:
                dist[parent] = dist[state] + 1
                queue.append(parent)
    return dist


def bfs_optimum(model, start, goal: tuple[int, int]) -> int:
    """Length of a shortest action sequence from ``start`` to the goal cell."""
    depth = {start: 0}
    queue = deque([start])
    while queue:
        state = queue.popleft()
        if (state[0], state[1]) == goal:
            return depth[state]
        for a in ACTIONS:
            child = model.transition(state, a)
            if child not in depth:
                depth[child] = depth[state] + 1
                queue.append(child)
    raise AssertionError("goal unreachable")


def biased_random_action(env: DoorKeyEnv) -> int:
    """A random action from the env's generator, biased toward using the object in front."""
    front = env._minigrid.grid.get(*env._minigrid.front_pos)
    if isinstance(front, (Key, Door)) and env.np_random.random() < FRONT_BIAS:
        return 3 if isinstance(front, Key) else 5
    return int(env.np_random.choice(6, p=ACTION_PROBS))


@pytest.fixture(scope="module")
def env() -> DoorKeyEnv:
    return make_env("doorkey")


def test_model_transition_matches_real_minigrid_on_random_walks(env: DoorKeyEnv) -> None:
    door_states_seen: set[int] = set()
    closings = drops = pickups = steps = 0
    episode = 0
    while steps < 2000:
        task = episode % len(env.tasks)
        env.reset(seed=100 + episode, options={"task": task})
        plain = plain_minigrid(env.tasks[task])  # unmodified MiniGrid, stepped in lockstep
        model = env.world_model()
        state = env.state
        assert state == env.tasks[task].start_state == scan_state(env._minigrid) == scan_state(plain)
        done = False
        while not done:
            action = biased_random_action(env)
            predicted = model.transition(state, action)
            _, _, terminated, truncated, info = env.step(action)
            plain.step(action)
            assert info["executed_action"] == action
            assert env.state == predicted == scan_state(env._minigrid) == scan_state(plain), (
                f"task {task} step {env.steps}: action {action} from {state}"
            )
            assert model.heuristic(state) <= 1 + model.heuristic(predicted)
            assert terminated == model.is_goal(predicted)
            drops += state[3] and not predicted[3]
            pickups += predicted[3] and not state[3]
            closings += state[5] == DOOR_OPEN and predicted[5] == DOOR_CLOSED
            door_states_seen.add(predicted[5])
            state = predicted
            steps += 1
            done = terminated or truncated
        episode += 1
    assert door_states_seen == {DOOR_OPEN, DOOR_CLOSED, DOOR_LOCKED}
    assert closings >= 1 and drops >= 1 and pickups >= 1


@pytest.mark.parametrize("task", [0, 7, 13])
def test_model_transition_matches_minigrid_from_forced_states(env: DoorKeyEnv, task: int) -> None:
    """Every action from a sample of reachable states, set directly into an unmodified MiniGrid."""
    model = env.model_for(task, 0)
    states = sorted(reachable_graph(model, env.tasks[task].start_state), key=repr)
    rng = np.random.default_rng(task)
    minigrid = plain_minigrid(env.tasks[task])
    for index in rng.choice(len(states), size=150, replace=False):
        for action in ACTIONS:
            force_state(minigrid, states[index])
            assert scan_state(minigrid) == states[index]
            minigrid.step(action)
            assert scan_state(minigrid) == model.transition(states[index], action), (states[index], action)


def test_minigrid_rules_that_are_easy_to_get_wrong(env: DoorKeyEnv) -> None:
    task = env.tasks[0]
    model = env.model_for(0, 0)
    (dx, dy), (gx, gy) = task.door, task.goal
    facing_door = (dx - 1, dy, 0)  # left of the door, facing right
    in_door = (dx, dy, 0)
    # Toggling an open door while carrying the key closes it; it never locks again.
    assert model.transition((*facing_door, True, None, DOOR_OPEN), 5)[5] == DOOR_CLOSED
    assert model.transition((*facing_door, True, None, DOOR_CLOSED), 5)[5] == DOOR_OPEN
    # An unlocked door toggles without the key; a locked one needs it.
    assert model.transition((*facing_door, False, (1, 1), DOOR_CLOSED), 5)[5] == DOOR_OPEN
    locked = (*facing_door, False, (1, 1), DOOR_LOCKED)
    assert model.transition(locked, 5) == locked
    # The key cannot be dropped onto the door (even open) nor onto the goal.
    on_open_door = (*facing_door, True, None, DOOR_OPEN)
    assert model.transition(on_open_door, 4) == on_open_door
    on_goal = (gx - 1, gy, 0, True, None, DOOR_OPEN)
    assert model.transition(on_goal, 4) == on_goal
    # Standing in the doorway the agent may turn and drop the key beyond the wall.
    turned = model.transition((*in_door, True, None, DOOR_OPEN), 1)
    assert turned[2] == 1
    dropped = model.transition((*in_door, True, None, DOOR_OPEN), 4)
    assert dropped == (dx, dy, 0, False, (dx + 1, dy), DOOR_OPEN)
    minigrid = plain_minigrid(task)
    for state, action in [
        ((*facing_door, True, None, DOOR_OPEN), 5),
        (on_open_door, 4),
        (on_goal, 4),
        ((*in_door, True, None, DOOR_OPEN), 4),
        (locked, 5),
    ]:
        force_state(minigrid, state)
        minigrid.step(action)
        assert scan_state(minigrid) == model.transition(state, action), (state, action)


@pytest.mark.parametrize("task", range(20))
def test_heuristic_is_admissible_and_consistent_on_every_reachable_state(env: DoorKeyEnv, task: int) -> None:
    model = env.model_for(task, 0)
    goal = env.tasks[task].goal
    graph = reachable_graph(model, env.tasks[task].start_state)
    dist = distances_to_goal(graph, goal)
    assert len(dist) == len(graph), "the goal is reachable from every reachable state (no dead ends)"
    for state, children in graph.items():
        h = model.heuristic(state)
        assert 0.0 <= h <= dist[state], (state, h, dist[state])
        assert (h == 0.0) == model.is_goal(state)
        for child in children:
            assert h <= 1.0 + model.heuristic(child), (state, child)


def test_planner_finds_the_bfs_optimum_and_the_plan_works_in_the_real_env(env: DoorKeyEnv) -> None:
    for task in range(len(env.tasks)):
        env.reset(seed=task, options={"task": task})
        model = env.world_model()
        start = env.state
        result = plan(model, start, 200)
        assert result.status is PlanStatus.GOAL, (task, result.status)
        assert len(result.actions) == bfs_optimum(model, start, env.tasks[task].goal), task
        assert 0 < env.distance_to_goal() <= len(result.actions)
        for i, action in enumerate(result.actions):
            _, reward, terminated, truncated, info = env.step(action)
            assert reward == -1.0 and not truncated
            assert terminated == (i == len(result.actions) - 1), (task, i)
        assert info["success"] and env.is_success() and env.distance_to_goal() == 0.0


def test_same_seed_same_observations_even_with_action_noise() -> None:
    config = EnvConfig(noise=0.3)
    runs = []
    for _ in range(2):
        env = make_env("doorkey", config)
        obs, info = env.reset(seed=123)
        trace = [(obs, info["task"])]
        for _ in range(60):
            obs, _, terminated, truncated, info = env.step(env.random_action())
            trace.append((obs, info["executed_action"]))
            if terminated or truncated:
                break
        runs.append(trace)
    assert len(runs[0]) == len(runs[1])
    for (obs_a, extra_a), (obs_b, extra_b) in zip(*runs, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert extra_a == extra_b


@pytest.mark.parametrize("max_steps", [None, 7])
def test_truncation_at_max_steps(max_steps: int | None) -> None:
    env = make_env("doorkey", EnvConfig(max_steps=max_steps))
    limit = max_steps or DoorKeyEnv.default_max_steps
    assert limit == (7 if max_steps else 250)
    env.reset(seed=0, options={"task": 0})
    for step in range(1, limit + 1):
        _, _, terminated, truncated, _ = env.step(0)  # turning never reaches the goal
        assert not terminated
        assert truncated == (step == limit)


def test_task_set_is_fixed_by_config_and_seeds_are_distinct() -> None:
    first, second = make_env("doorkey"), make_env("doorkey")
    assert first.tasks == second.tasks
    assert len(first.tasks) == 20
    assert len({t.layout_seed for t in first.tasks}) == 20
    assert make_env("doorkey", EnvConfig(task_seed=1)).tasks != first.tasks
    # A task is what MiniGrid generates for its seed.
    for task in first.tasks[:5]:
        assert scan_state(plain_minigrid(task)) == task.start_state


def test_observation_layout(env: DoorKeyEnv) -> None:
    obs, _ = env.reset(seed=0, options={"task": 2})
    assert obs.shape == (OBS_SIZE,) == (453,) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    task = env.tasks[2]
    image, direction, carrying = obs[:448].reshape(7, 8, 8), obs[448:452], obs[452]
    wall, key, goal, locked, closed, opened, agent = image
    np.testing.assert_array_equal(wall, np.array(task.walls, dtype=np.float32))
    assert key[task.key[1], task.key[0]] == 1 and key.sum() == 1
    assert goal[task.goal[1], task.goal[0]] == 1 and goal.sum() == 1
    assert locked[task.door[1], task.door[0]] == 1 and locked.sum() == 1
    assert closed.sum() == opened.sum() == 0
    assert agent[task.agent_start[1], task.agent_start[0]] == 1 and agent.sum() == 1
    assert direction[task.agent_start_dir] == 1 and direction.sum() == 1
    assert carrying == 0
    # While carried, the key leaves the image and sets the carrying flag.
    force_state(env._minigrid, (*task.agent_start, 3, True, None, DOOR_OPEN))
    obs = env.observation()
    assert obs[448 + 3] == 1 and obs[452] == 1
    assert obs[64:128].sum() == 0 and obs[5 * 64 + task.door[1] * 8 + task.door[0]] == 1


def test_gymnasium_api_and_render() -> None:
    env = gym.make("wtp/DoorKey-v0", render_mode="rgb_array").unwrapped
    assert isinstance(env, DoorKeyEnv)
    check_env(env, skip_render_check=False)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    assert isinstance(env.action_space, gym.spaces.Discrete) and env.action_space.n == 6
    with pytest.raises(ValueError, match="integer in \\[0, 5\\]"):
        env.step(6)


def test_the_fixed_planning_baselines_reach_the_goal_on_every_task() -> None:
    """With the key-aware heuristic no depth-limited plan stops beside the locked door without the key."""
    from training.baseline_report import report

    failed = [(r.task, r.option, r.end_state) for r in report("doorkey") if not r.success]
    assert failed == []
