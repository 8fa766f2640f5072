"""Moving worlds (wtp_sim.moving): validation, reproducibility, the blocking rule, the two planner models."""

from __future__ import annotations

import pytest

from wtp_planner import plan_from
from wtp_sim import EnvConfig, EnvConfigError, env_class, make_env
from wtp_sim.moving import MovingWorld, step_movers

MOVING = ("maze", "navigation", "doorkey")


def moving(name: str, **kwargs) -> MovingWorld:
    env = make_env(name, EnvConfig(dynamics="moving", **kwargs))
    assert isinstance(env, MovingWorld)
    return env


def test_bad_dynamics_are_refused_naming_the_valid_ones():
    with pytest.raises(EnvConfigError, match="dynamics must be one of static, moving; got 'flying'"):
        EnvConfig(dynamics="flying")
    with pytest.raises(EnvConfigError, match="boxpush has no moving obstacles.*static"):
        make_env("boxpush", EnvConfig(dynamics="moving"))


@pytest.mark.parametrize("name", ["maze", "navigation", "boxpush", "doorkey"])
def test_a_static_world_is_the_env_class_itself(name):
    assert type(make_env(name, EnvConfig(dynamics="static"))) is env_class(name)
    assert type(make_env(name)) is env_class(name)


@pytest.mark.parametrize("name", MOVING)
def test_every_variant_has_movers_whose_routes_avoid_start_and_goal(name):
    env = moving(name)
    for task in range(len(env.tasks)):
        for variant in range(env.num_variants(task)):
            routes = env.routes(task, variant)
            assert len(routes) == 2 and all(len(route) >= 2 for route in routes)
            env.reset(options={"task": task, "variant": variant})
            start = env.agent_state
            assert not any(env.mover_overlaps(start, p) for route in routes for p in route)


def play(env: MovingWorld, seed: int, steps: int = 40) -> list:
    env.reset(seed=seed)
    states = [env.state]
    for _ in range(steps):
        env.step(env.random_action())
        states.append(env.state)
    return states


@pytest.mark.parametrize("name", MOVING)
def test_a_moving_episode_is_reproducible_from_its_seed(name):
    assert play(moving(name, noise=0.2), 5) == play(moving(name, noise=0.2), 5)
    starts = {play(moving(name), seed, 0)[0][1] for seed in range(8)}
    assert len(starts) > 1  # the movers' phases come from the episode seed


@pytest.mark.parametrize("name", MOVING)
def test_the_model_transition_is_the_env_step(name):
    env = moving(name)
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(30):
            before, action = env.state, env.validate_action(env.random_action())
            predicted = env.transition(env.task_index, env.variant_index, before, action)
            env.step(action)
            assert env.state == predicted


@pytest.mark.parametrize("name", MOVING)
def test_time_passes_without_the_agent(name):
    env = moving(name)
    env.reset(seed=1)
    agent, movers, steps = env.agent_state, env.state[1], env.steps
    env.pass_time(3)
    assert env.agent_state == agent and env.steps == steps
    assert env.state[1] != movers
    assert env.state == env.idle_state(env.task_index, env.variant_index, (agent, movers), 3)


def test_a_move_into_a_mover_is_blocked_like_a_wall_and_counts_as_a_collision():
    env = moving("maze")
    for seed in range(200):
        env.reset(seed=seed)
        obstacles = env.obstacles(env.task_index, env.variant_index, env.state[1])
        for action, (dr, dc) in enumerate(((-1, 0), (0, 1), (1, 0), (0, -1))):
            r, c = env.agent_state
            if (r + dr, c + dc) in obstacles:
                _, _, _, _, info = env.step(action)
                assert env.agent_state == (r, c) and info["collision"]
                return
    pytest.fail("no start next to a mover in 200 seeds")


def test_a_mover_turns_back_before_the_agent():
    route = ((1, 1), (1, 2), (1, 3))
    assert step_movers([route], ((1, 1),), lambda p: False) == ((2, 1),)
    assert step_movers([route], ((2, 1),), lambda p: False) == ((1, -1),)  # the route's end
    assert step_movers([route], ((1, 1),), lambda p: p == (1, 3)) == ((0, -1),)
    assert step_movers([((1, 1), (1, 2))], ((0, 1),), lambda p: p == (1, 2)) == ((0, -1),)  # nowhere to go


@pytest.mark.parametrize("name", MOVING)
def test_the_observation_shows_the_movers_in_the_static_shape(name):
    env = moving(name)
    static = make_env(name)
    env.reset(seed=2)
    static.reset(seed=2, options={"task": env.task_index, "variant": env.variant_index})
    seen, plain = env.observation_for(env.task_index, env.variant_index, env.state), static.observation()
    assert seen.shape == plain.shape and seen.dtype == plain.dtype
    (seen_walls, seen_rest), (plain_walls, plain_rest) = split_walls(name, seen), split_walls(name, plain)
    assert seen_walls.sum() > plain_walls.sum() and (seen_rest == plain_rest).all()


def split_walls(name: str, obs):
    """The observation's obstacle (wall) channel and the rest (DoorKey's flat vector: its first 8 x 8 entries)."""
    if name == "doorkey":
        from wtp_sim.doorkey import SIZE

        return obs[: SIZE * SIZE], obs[SIZE * SIZE :]
    return obs[0], obs[1:]


def execute(env: MovingWorld, actions) -> int:
    """Run actions; the number of collisions."""
    return sum(bool(env.step(a)[4]["collision"]) for a in actions)


@pytest.mark.parametrize("name", MOVING)
def test_a_snapshot_plan_can_be_blocked_where_the_predictive_plan_is_not(name):
    env = moving(name)
    horizon = env.plan_horizons[1]
    found = False
    for seed in range(60):
        env.reset(seed=seed)
        start = env.state
        snapshot = plan_from(env, env.task_index, env.variant_index, start, horizon)
        predictive = plan_from(env, env.task_index, env.variant_index, start, horizon, model="predictive")
        assert predictive.actions, f"seed {seed}: an empty predictive plan"
        if not execute(env, snapshot.actions):
            continue
        env.reset(seed=seed)
        assert env.state == start
        assert execute(env, predictive.actions) == 0  # the schedule is known: no collision
        found = True
        break
    assert found, "no snapshot plan collided in 60 episodes"


@pytest.mark.parametrize("name", MOVING)
def test_predictive_plans_never_collide_and_end_where_they_predict(name):
    env = moving(name)
    for seed in range(6):
        env.reset(seed=seed)
        start = env.state
        result = plan_from(env, env.task_index, env.variant_index, start, env.plan_horizons[1], model="predictive")
        predicted = start
        for action in result.actions:
            predicted = env.transition(env.task_index, env.variant_index, predicted, action)
        assert execute(env, result.actions) == 0 and env.state == predicted


def test_a_bad_planner_model_is_refused():
    env = moving("maze")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="planner model must be one of snapshot, predictive; got 'psychic'"):
        plan_from(env, env.task_index, env.variant_index, env.state, 4, model="psychic")


@pytest.mark.parametrize("name", MOVING)
def test_a_moving_state_travels_as_a_vector_and_comes_back_equal(name):
    env = moving(name)
    for seed in range(30):
        env.reset(seed=seed)
        for _ in range(seed % 7):
            env.step(env.action_space.sample())
        vector = env.state_vector()
        assert len(vector) == 2 + env.state_size + 2 * len(env.routes(env.task_index, env.variant_index))
        assert env.decode_state_vector(vector) == (env.task_index, env.variant_index, env.state)


def test_a_moving_state_vector_with_bad_movers_is_refused_naming_what_is_wrong():
    env = moving("maze")
    env.reset(seed=3)
    vector = env.state_vector()
    length = len(env.routes(env.task_index, env.variant_index)[0])
    with pytest.raises(ValueError, match="must have 8 entries .*2 movers.*got 6"):
        env.decode_state_vector(vector[:-2])
    with pytest.raises(ValueError, match=rf"mover 0's index must be an integer in \[0, {length - 1}\], got {length}"):
        env.decode_state_vector([*vector[:4], float(length), *vector[5:]])
    with pytest.raises(ValueError, match="mover 1's heading must be \\+1 or -1, got 0.0"):
        env.decode_state_vector([*vector[:7], 0.0])
    with pytest.raises(ValueError, match="state vector entry 2"):  # the static env's own checks on the agent
        env.decode_state_vector([vector[0], vector[1], 0.5, *vector[3:]])


def test_doorkey_movers_block_as_walls_would_in_minigrid():
    """The moving DoorKey's model against MiniGrid itself: every step of random play, MiniGrid stepped with
    walls on the movers' cells gives the state the mixin's step writes (blocked forwards and drops included)."""
    import numpy as np

    env = moving("doorkey")
    rng = np.random.default_rng(0)
    blocked = 0
    for seed in range(60):
        env.reset(seed=seed)
        task, variant = env.task_index, env.variant_index
        for _ in range(60):
            action, (agent, movers) = int(rng.integers(6)), env.state
            obstacles = env.obstacles(task, variant, movers)
            real = env.minigrid_step_among(action, obstacles)
            env.put_agent(agent)
            assert env.state == (agent, movers)
            _, _, terminated, _, info = env.step(action)
            assert env.agent_state == real, (seed, agent, action, obstacles)
            blocked += info["collision"]
            if terminated:
                break
    assert blocked > 0


def test_doorkey_routes_leave_every_task_solvable_around_them():
    """A DoorKey mover never walls the agent in: with both routes walled up, an optimal plan still exists."""
    from wtp_planner import PlanStatus, plan
    from wtp_sim.doorkey_model import BlockedDoorKeyModel

    env = moving("doorkey")
    for task in range(len(env.tasks)):
        walled = frozenset(cell for route in env.routes(task, 0) for cell in route)
        result = plan(BlockedDoorKeyModel(env.tasks[task], walled), env.tasks[task].start_state, env.max_steps)
        assert result.status is PlanStatus.GOAL, task
