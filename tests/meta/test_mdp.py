"""The meta-MDP: the one meta-step's semantics, the gym bridge's accounting, observations, ablations."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wtp_meta.mdp import (
    ABLATIONS,
    EpisodeAccount,
    ExecuteActions,
    Execution,
    MetaConfig,
    MetaConfigError,
    MetaEnv,
    NoPlanCache,
    OptionError,
    PlanCache,
    RequestPlan,
    check_option,
    drive,
    run_option,
    stall_feature,
    uncertainty_feature,
)
from wtp_planner import plan
from wtp_sim import EnvConfig, make_env
from wtp_sim.interface.records import OPTIONS, PlanOutcome, ReactiveOutput


class FixedReactive:
    """A reactive policy that always proposes the same action with the same uncertainty."""

    uncertainty_scale = math.log(4)

    def __init__(self, action: int = 0, uncertainty: float = 0.5) -> None:
        self.action, self.uncertainty, self.calls = action, uncertainty, 0

    def act(self, observation):
        self.calls += 1
        return ReactiveOutput(self.action, self.uncertainty)


def maze_meta(alpha=0.5, max_steps=None, **kwargs):
    world = make_env("maze", EnvConfig(max_steps=max_steps))
    return MetaEnv(world, FixedReactive(), MetaConfig.for_env("maze", alpha=alpha, **kwargs))


def optimal_length(env: MetaEnv) -> int:
    return len(plan(env.world.world_model(), env.world.state, 1000).actions)


# -- the meta-step on its own ---------------------------------------------------------------------


def scripted(option, plan_answer=None, rewards=(-1.0,), config=None):
    """Run one option against scripted answers; returns (record, requests seen)."""
    config = config or MetaConfig.for_env("maze", alpha=0.5)
    seen = []

    def perform(request):
        seen.append(request)
        if isinstance(request, RequestPlan):
            return plan_answer
        return Execution(tuple(rewards[: len(request.actions)]), False, False)

    record, _ = drive(run_option(option, ReactiveOutput(3, 0.2), 4.0, 7, 2, config), perform)
    return record, seen


def test_a_reactive_option_executes_the_reactive_action_once_for_minus_one():
    record, seen = scripted(0)
    assert seen == [ExecuteActions((3,))]
    assert (record.cost, record.steps_executed, record.actions, record.horizon) == (-1.0, 1, (3,), 0)
    assert (record.episode, record.meta_step, record.uncertainty, record.distance) == (7, 2, 0.2, 4.0)
    assert record.plan is None and not record.fallback


def test_a_plan_option_charges_alpha_k_then_one_per_executed_step():
    outcome = PlanOutcome((1, 1, 2, 0), 0.001, nodes_expanded=9, status="horizon")
    record, seen = scripted(2, outcome, rewards=(-1.0, -1.0, -1.0, -1.0))
    # blocking planning: the plan's ceil(alpha * k) = 2 ticks pass (the agent standing still) before it runs
    assert seen == [RequestPlan(4), ExecuteActions((1, 1, 2, 0), planned=True, idle_ticks=2)]
    assert record.cost == -0.5 * 4 - 4 and record.steps_executed == 4 and record.plan is outcome
    assert (record.nodes_expanded, record.plan_status, record.planning_time_s) == (9, "horizon", 0.001)


def test_an_episode_that_ends_inside_a_plan_still_pays_the_whole_planning_cost():
    record, _ = scripted(3, PlanOutcome((1,) * 6, 0.001, status="horizon"), rewards=(-1.0, -1.0))
    assert record.cost == -0.5 * 6 - 2 and record.actions == (1, 1) and record.steps_executed == 2


@pytest.mark.parametrize(
    "outcome, reason",
    [
        (PlanOutcome((), 1e-4, status="failed"), "empty plan (status failed)"),
        (PlanOutcome((), 1e-4, searched=False, message="horizon must be in [1, 3]"), "planner refused: horizon"),
        (PlanOutcome.unanswered("planner timed out after 2 s", 2.0), "planner timed out after 2 s"),
    ],
)
def test_a_plan_without_actions_falls_back_to_the_reactive_action_and_says_why(outcome, reason):
    record, seen = scripted(1, outcome)
    assert (
        seen[-1] == ExecuteActions((3,), idle_ticks=1) and record.fallback and record.fallback_reason.startswith(reason)
    )
    assert record.cost == -0.5 * 2 - 1 and record.steps_executed == 1


def test_latency_mode_charges_the_planning_time_in_control_periods():
    config = MetaConfig.for_env("maze", planning_cost="latency", control_period=0.01)
    record, _ = scripted(1, PlanOutcome((1, 2), 0.002), rewards=(-1.0, -1.0), config=config)
    assert record.cost == pytest.approx(-0.2 - 2)
    record, _ = scripted(1, PlanOutcome.unanswered("planner timed out after 0.05 s", 0.05), config=config)
    assert record.cost == pytest.approx(-5.0 - 1)


def test_options_are_checked():
    assert check_option(np.int64(2)) == 2
    for bad in (4, -1, 1.5, "long", None):
        with pytest.raises(OptionError, match="option must be in"):
            check_option(bad)


def test_the_episode_account_adds_records_in_order():
    account = EpisodeAccount()
    first, _ = scripted(0)
    second, _ = scripted(1, PlanOutcome((), 1e-4, status="failed"))
    account.add(first)
    account.add(second)
    record = account.record("maze", 3, 5, 11, False)
    assert record.episode_return == -1.0 + (-0.5 * 2 - 1) and record.steps == 2 and record.meta_steps == 2
    assert record.option_counts == (1, 1, 0, 0) and record.fallbacks == 1 and record.complete


# -- the gym bridge ------------------------------------------------------------------------------


def test_reactive_option_costs_one_step():
    env = maze_meta()
    env.reset(seed=0, options={"task": 0, "variant": 0})
    _, reward, _, _, info = env.step(0)
    assert reward == -1.0 and info["decision"].steps_executed == 1 and env.world.steps == 1


def test_plan_option_costs_alpha_k_plus_executed_steps():
    env = maze_meta(alpha=0.5)
    env.reset(seed=0, options={"task": 0, "variant": 0})
    assert optimal_length(env) > 2  # the short plan (k=2) cannot reach the goal
    _, reward, terminated, _, info = env.step(1)
    assert reward == pytest.approx(-0.5 * 2 - 2) and info["decision"].steps_executed == 2 and not terminated


def test_plan_that_reaches_the_goal_early_ends_the_option_and_still_pays_full_planning_cost():
    env = maze_meta(alpha=0.5, horizons=(2, 4, 40))
    env.reset(seed=0, options={"task": 0, "variant": 0})
    distance = optimal_length(env)
    _, reward, terminated, _, info = env.step(3)
    assert terminated and info["decision"].steps_executed == distance
    assert reward == pytest.approx(-0.5 * 40 - distance)
    summary = info["episode_summary"]
    assert summary.success and summary.episode_return == pytest.approx(reward) and summary.steps == distance


def test_time_limit_cuts_a_plan_short():
    env = maze_meta(alpha=0.5, max_steps=3)
    env.reset(seed=0, options={"task": 0, "variant": 0})
    assert optimal_length(env) > 3
    _, reward, terminated, truncated, info = env.step(3)  # long plan, k = 6
    assert truncated and not terminated
    assert reward == pytest.approx(-0.5 * 6 - 3) and info["decision"].steps_executed == 3
    assert not info["episode_summary"].success


def test_empty_plan_falls_back_to_the_reactive_action(monkeypatch):
    env = maze_meta()
    env.reset(seed=0, options={"task": 0, "variant": 0})
    failed = PlanOutcome((), 1e-5, status="failed")
    monkeypatch.setattr(PlanCache, "plan", lambda self, world, horizon, *model_and_delay: failed)
    before = env.world.state
    expected = dict(env.world.world_model().successors(before)).get(env.reactive.policy.action, before)
    _, reward, _, _, info = env.step(2)
    assert info["decision"].fallback and info["decision"].steps_executed == 1
    assert info["decision"].actions == (env.reactive.policy.action,)
    assert reward == pytest.approx(-0.5 * 4 - 1)
    assert env.world.steps == 1 and env.world.state == expected  # the reactive action ran, once


def test_episode_return_is_the_sum_of_meta_rewards_and_counts_options():
    env = maze_meta()
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    total, counts = 0.0, [0, 0, 0, 0]
    while True:
        option = int(rng.integers(4))
        counts[option] += 1
        _, reward, terminated, truncated, info = env.step(option)
        total += reward
        if terminated or truncated:
            break
    assert info["episode_summary"].episode_return == total  # same additions in the same order
    assert list(info["episode_summary"].option_counts) == counts


def test_meta_observation_layout_history_and_previous_option():
    env = maze_meta()
    obs, _ = env.reset(seed=0, options={"task": 0, "variant": 0})
    assert obs.shape == (4 * 6,)
    u = 1 + math.log10(0.5 / math.log(4)) / 6
    d = env.world.distance_to_goal() / env.world.distance_scale
    np.testing.assert_allclose(obs[:6], [u, d, 0, 0, 0, 0], rtol=1e-6)
    assert not obs[6:].any()  # zero padding before any history exists
    obs, *_ = env.step(2)
    np.testing.assert_allclose(obs[2:6], [0, 0, 1, 0])  # newest entry: previous option = medium
    np.testing.assert_allclose(obs[6:8], [u, d], rtol=1e-6)  # the older entry moved back
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize(
    "ablation, size", [("none", 24), ("distance", 20), ("history", 6), ("previous_action", 8), ("uncertainty", 20)]
)
def test_ablations_drop_one_component(ablation, size):
    env = maze_meta(ablation=ablation)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (size,) == env.observation_space.shape


def test_meta_env_passes_gymnasium_and_sb3_checkers():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    for ablation in ABLATIONS:
        gym_check(maze_meta(ablation=ablation), skip_render_check=True)
    sb3_check(maze_meta(), warn=True)


def test_reactive_outputs_are_memoised_per_state_and_plans_per_state_and_horizon():
    env = maze_meta()
    env.reset(seed=0, options={"task": 0, "variant": 0})
    calls = env.reactive.policy.calls
    env.reset(seed=1, options={"task": 0, "variant": 0})
    assert env.reactive.policy.calls == calls  # same task, same state: no second forward pass
    env.step(2)
    misses = env.plans.misses
    env.reset(seed=1, options={"task": 0, "variant": 0})
    env.step(2)
    assert env.plans.misses == misses and env.plans.hits >= 1


def test_without_caches_every_call_is_computed():
    world = make_env("maze")
    reactive = FixedReactive()
    env = MetaEnv(world, reactive, MetaConfig(), plan_cache=NoPlanCache(), cache_reactive=False)
    for _ in range(2):
        env.reset(seed=1, options={"task": 0, "variant": 0})
        env.step(2)
    assert reactive.calls == 4 and env.plans.misses == 2


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"alpha": -0.1}, "alpha must be"),
        ({"alpha": float("nan")}, "alpha must be"),
        ({"horizons": (0, 4, 6)}, "horizons must be three positive integers"),
        ({"horizons": (2, 4)}, "horizons must be three"),
        ({"ablation": "colour"}, "ablation must be one of none, distance"),
        ({"planning_cost": "flops"}, "planning_cost must be one of alpha, latency"),
        ({"history": 0}, "history must be a positive integer"),
        ({"control_period": 0.0}, "control_period must be a positive number"),
        ({"stall": "yes"}, "stall must be true or false, got 'yes'"),
    ],
)
def test_bad_meta_config_is_refused(kwargs, message):
    with pytest.raises(MetaConfigError, match=message):
        MetaConfig(**kwargs)


def test_horizons_default_to_the_env_s_table():
    assert MetaConfig.for_env("maze").horizons == (2, 4, 6)
    assert MetaConfig.for_env("boxpush").horizons == (5, 10, 15)
    assert maze_meta().config.horizons == (2, 4, 6)


def test_invalid_option_is_refused():
    env = maze_meta()
    env.reset(seed=0)
    with pytest.raises(OptionError, match="option must be in"):
        env.step(len(OPTIONS))


def test_uncertainty_feature_is_log_scaled_into_unit_interval():
    top = math.log(4)
    assert uncertainty_feature(top, top) == pytest.approx(1.0)
    assert uncertainty_feature(0.0, top) == pytest.approx(0.0)
    assert uncertainty_feature(top * 1e-3, top) == pytest.approx(0.5)
    assert uncertainty_feature(10 * top, top) == pytest.approx(1.0)


def test_the_stall_feature_is_log_scaled_and_saturates():
    assert stall_feature(0) == 0.0
    assert stall_feature(1) == pytest.approx(1 / 8)
    assert stall_feature(15) == pytest.approx(0.5)
    assert stall_feature(255) == pytest.approx(1.0) and stall_feature(10_000) == 1.0
    values = [stall_feature(s) for s in range(300)]
    assert values == sorted(values)


@pytest.mark.parametrize("action", [0, 1, 2, 3])
def test_the_stall_feature_counts_world_steps_since_the_distance_last_fell_to_a_new_low(action):
    """Recomputed from the decision states' distances and step counts alone; plans (several world steps per
    decision) and a reactive action that walks into a wall both occur."""
    world = make_env("maze", EnvConfig(max_steps=80))
    env = MetaEnv(world, FixedReactive(action=action), MetaConfig.for_env("maze", stall=True))
    plain = MetaEnv(make_env("maze", EnvConfig(max_steps=80)), FixedReactive(action=action), MetaConfig.for_env("maze"))
    obs, _ = env.reset(seed=3, options={"task": 4, "variant": 0})
    plain_obs, _ = plain.reset(seed=3, options={"task": 4, "variant": 0})
    assert obs.shape == (25,) == env.observation_space.shape and plain_obs.shape == (24,)
    lowest, lowest_at, seen = math.inf, 0, []
    options = [0] * 20 + [1, 0, 0, 3] + [0] * 40
    for option in options:
        distance, steps = world.distance_to_goal(), world.steps
        if distance < lowest - 1e-9:
            lowest, lowest_at = distance, steps
        assert obs[-1] == pytest.approx(stall_feature(steps - lowest_at))
        np.testing.assert_array_equal(obs[:-1], plain_obs)  # the paper's meta-observation, then the feature
        seen.append(steps - lowest_at)
        obs, _, terminated, truncated, _ = env.step(option)
        plain_obs, *_ = plain.step(option)
        if terminated or truncated:
            break
    assert max(seen) > 0


def test_the_stall_feature_starts_again_at_zero_in_every_episode():
    env = MetaEnv(make_env("maze"), FixedReactive(action=0), MetaConfig.for_env("maze", stall=True))
    env.reset(seed=0, options={"task": 0, "variant": 0})
    for _ in range(30):
        obs, *_ = env.step(0)
    assert obs[-1] > 0
    obs, _ = env.reset(seed=0, options={"task": 0, "variant": 0})
    assert obs[-1] == 0.0
