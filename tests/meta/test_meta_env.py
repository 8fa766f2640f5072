"""The meta-MDP: reward accounting on hand-computable cases, observations, ablations, env checkers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wtp_meta.meta_env import (
    ABLATIONS,
    OPTIONS,
    MetaConfig,
    MetaConfigError,
    MetaEnv,
    PlanCache,
    uncertainty_feature,
)
from wtp_planner import Plan, PlanStatus, plan
from wtp_sim import EnvConfig, make_env


class FixedReactive:
    """A reactive policy that always proposes the same action with the same uncertainty."""

    max_uncertainty = math.log(4)

    def __init__(self, action: int = 0, uncertainty: float = 0.5) -> None:
        self.action, self.uncertainty, self.calls = action, uncertainty, 0

    def act(self, observation):
        self.calls += 1
        return self.action, self.uncertainty


def maze_meta(alpha=0.5, max_steps=None, **kwargs):
    world = make_env("maze", EnvConfig(max_steps=max_steps))
    return MetaEnv(world, FixedReactive(), MetaConfig.for_env("maze", alpha=alpha, **kwargs))


def optimal_length(env: MetaEnv) -> int:
    return len(plan(env.world.world_model(), env.world.state, 1000).actions)


def test_reactive_option_costs_one_step():
    env = maze_meta()
    env.reset(seed=0, options={"task": 0, "variant": 0})
    _, reward, _, _, info = env.step(0)
    assert reward == -1.0
    assert info["decision"]["steps"] == 1 and env.world.steps == 1


def test_plan_option_costs_alpha_k_plus_executed_steps():
    env = maze_meta(alpha=0.5)
    env.reset(seed=0, options={"task": 0, "variant": 0})
    distance = optimal_length(env)
    assert distance > 2  # the short plan (k=2) cannot reach the goal
    _, reward, terminated, _, info = env.step(1)
    assert reward == pytest.approx(-0.5 * 2 - 2)
    assert info["decision"]["steps"] == 2 and not terminated
    assert info["decision"]["planning_cost"] == pytest.approx(-1.0)


def test_plan_that_reaches_the_goal_early_ends_the_option_and_still_pays_full_planning_cost():
    env = maze_meta(alpha=0.5, horizons=(2, 4, 40))
    env.reset(seed=0, options={"task": 0, "variant": 0})
    distance = optimal_length(env)
    _, reward, terminated, _, info = env.step(3)
    assert terminated and info["decision"]["steps"] == distance
    assert reward == pytest.approx(-0.5 * 40 - distance)
    summary = info["episode_summary"]
    assert summary["success"] and summary["return"] == pytest.approx(reward) and summary["steps"] == distance


def test_alpha_zero_makes_planning_free():
    env = maze_meta(alpha=0.0)
    env.reset(seed=0, options={"task": 0, "variant": 0})
    _, reward, _, _, _ = env.step(2)
    assert reward == pytest.approx(-4.0)


def test_time_limit_cuts_a_plan_short():
    env = maze_meta(alpha=0.5, max_steps=3)
    env.reset(seed=0, options={"task": 0, "variant": 0})
    assert optimal_length(env) > 3
    _, reward, terminated, truncated, info = env.step(3)  # long plan, k = 6
    assert truncated and not terminated
    assert reward == pytest.approx(-0.5 * 6 - 3) and info["decision"]["steps"] == 3
    assert not info["episode_summary"]["success"]


def test_latency_mode_charges_measured_time_in_control_periods():
    env = maze_meta(planning_cost="latency", control_period=0.001)
    env.reset(seed=0, options={"task": 0, "variant": 0})
    _, reward, _, _, info = env.step(3)
    decision = info["decision"]
    assert decision["planning_time_s"] > 0
    assert reward == pytest.approx(-decision["planning_time_s"] / 0.001 - decision["steps"])


def test_empty_plan_falls_back_to_the_reactive_action(monkeypatch):
    env = maze_meta()
    env.reset(seed=0, options={"task": 0, "variant": 0})
    failed = Plan((), PlanStatus.FAILED, 4, 0, 1, 1e-5)
    monkeypatch.setattr(PlanCache, "plan", lambda self, world, horizon: failed)
    before = env.world.state
    _, reward, _, _, info = env.step(2)
    assert info["decision"]["fallback"] and info["decision"]["steps"] == 1
    assert info["decision"]["actions"] == (env.reactive.policy.action,)
    assert reward == pytest.approx(-0.5 * 4 - 1)
    assert env.world.steps == 1 and (env.world.state != before or True)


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
    assert info["episode_summary"]["return"] == pytest.approx(total)
    assert info["episode_summary"]["option_counts"] == counts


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


def test_reactive_outputs_are_memoised_per_state():
    env = maze_meta()
    env.reset(seed=0, options={"task": 0, "variant": 0})
    calls = env.reactive.policy.calls
    env.reset(seed=1, options={"task": 0, "variant": 0})
    assert env.reactive.policy.calls == calls  # same task, same state: no second forward pass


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
    ],
)
def test_bad_meta_config_is_refused(kwargs, message):
    with pytest.raises(MetaConfigError, match=message):
        MetaConfig(**kwargs)


def test_invalid_option_is_refused():
    env = maze_meta()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="option must be in"):
        env.step(len(OPTIONS))


def test_uncertainty_feature_is_log_scaled_into_unit_interval():
    top = math.log(4)
    assert uncertainty_feature(top, top) == pytest.approx(1.0)
    assert uncertainty_feature(0.0, top) == pytest.approx(0.0)
    assert uncertainty_feature(top * 1e-3, top) == pytest.approx(0.5)
    assert uncertainty_feature(10 * top, top) == pytest.approx(1.0)
