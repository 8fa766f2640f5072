"""The arbiter's logic without ROS: same episodes as the gym bridge, the fallback and cost rules.

The arbiter is sans-IO, so these tests answer its requests with a plain function over a local
env, the planner and the ensemble; the ROS tests then only have to show the graph answers the
same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from ros_helpers import offline_episode

from wtp_meta.arbiter import (
    Arbiter,
    ArbiterError,
    AwaitReactive,
    MetaPolicyFileError,
    PlanOutcome,
    Publish,
    ReactiveOutput,
    RequestPlan,
    ResetWorld,
    StepWorld,
    WorldSnapshot,
    drive,
    episode_seed,
    load_meta_policy,
    plan_actions,
)
from wtp_meta.meta_env import MetaConfig
from wtp_planner import plan
from wtp_reactive import load_ensemble
from wtp_sim import make_env

ENVS = ("maze", "boxpush", "doorkey")


class LocalWorld:
    """Answers arbiter requests in-process; ``planner`` may be replaced to simulate outages."""

    def __init__(self, env_name: str, ensemble, planner=None) -> None:
        self.env = make_env(env_name)
        self.ensemble = ensemble
        self.planner = planner or self.search
        self.published: list = []

    def snapshot(self, reward=0.0, terminated=False, truncated=False) -> WorldSnapshot:
        env = self.env
        return WorldSnapshot(
            0,
            env.task_index,
            env.steps,
            tuple(env.state_vector()),
            env.distance_to_goal(),
            reward,
            terminated,
            truncated,
        )

    def search(self, request: RequestPlan) -> PlanOutcome:
        task, variant, state = self.env.decode_state_vector(request.state)
        result = plan(self.env.model_for(task, variant), state, request.horizon, 200_000)
        return PlanOutcome(
            tuple(result.actions),
            result.planning_time_s,
            nodes_expanded=result.nodes_expanded,
            status=result.status.value,
        )

    def __call__(self, request):
        if isinstance(request, ResetWorld):
            options = None if request.task is None else {"task": request.task}
            self.env.reset(seed=request.seed, options=options)
            return self.snapshot()
        if isinstance(request, AwaitReactive):
            return ReactiveOutput(*self.ensemble.act(self.env.observation()))
        if isinstance(request, RequestPlan):
            return self.planner(request)
        if isinstance(request, StepWorld):
            _, reward, terminated, truncated, _ = self.env.step(request.action)
            return self.snapshot(reward, terminated, truncated)
        assert isinstance(request, Publish)
        self.published.append(request.record)
        return None


def make_arbiter(env_name: str, policy, config: MetaConfig, ensemble) -> Arbiter:
    return Arbiter(env_name, policy, config, ensemble.max_uncertainty, make_env(env_name).distance_scale)


@pytest.mark.parametrize("env_name", ENVS)
def test_arbiter_episode_equals_the_gym_bridge(env_name, artefacts):
    files = artefacts(env_name)
    ensemble, _ = load_ensemble(files.ensemble)
    policy = load_meta_policy(files.meta_policy)
    config = MetaConfig.for_env(env_name)
    for task, seed in [(None, 11), (1, 5), (2, 7)]:
        actions, summary, _ = offline_episode(env_name, ensemble, policy, task, seed, config)
        offline_return = summary["return"]
        arbiter = make_arbiter(env_name, policy, config, ensemble)
        world = LocalWorld(env_name, ensemble)
        record = drive(arbiter.run_episode(0, task, episode_seed(seed, 0)), world)
        assert [a for d in arbiter.decisions for a in d.actions] == actions
        assert record.episode_return == offline_return  # exactly: same additions in the same order
        assert sum(d.cost for d in arbiter.decisions) == record.episode_return
        assert world.published == [*arbiter.decisions, record]
        assert record.steps == len(actions) and record.meta_steps == len(arbiter.decisions)


@dataclass
class ScriptedPolicy:
    """Chooses options from a list, then the reactive option; SB3's ``predict`` signature."""

    options: list[int]

    def predict(self, observation, deterministic=False):
        return (self.options.pop(0) if self.options else 0), None


def test_planner_unavailable_falls_back_and_charges_the_planning_cost(artefacts):
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    config = MetaConfig.for_env("maze", alpha=0.5)
    arbiter = make_arbiter("maze", ScriptedPolicy([3, 1]), config, ensemble)
    world = LocalWorld("maze", ensemble, planner=lambda r: PlanOutcome.unanswered("planner unavailable: test", 1e-6))
    record = drive(arbiter.run_episode(0, 0, 0), world)
    first, second = arbiter.decisions[:2]
    assert first.fallback and first.fallback_reason == "planner unavailable: test"
    assert first.cost == -0.5 * 6 - 1 and first.steps_executed == 1 and first.horizon == 6
    assert second.fallback and second.cost == -0.5 * 2 - 1
    assert first.planning_time_s > 0
    assert record.fallbacks == 2 and record.option_counts[3] == 1 and record.option_counts[1] == 1
    assert sum(d.cost for d in arbiter.decisions) == record.episode_return


def test_latency_mode_charges_measured_time_over_the_control_period(artefacts):
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    config = MetaConfig.for_env("maze", planning_cost="latency", control_period=0.01)
    responses = [
        PlanOutcome((1, 1), 0.002, nodes_expanded=3, status="horizon"),
        PlanOutcome.unanswered("planner timed out after 0.05 s", 0.05),
        PlanOutcome((), 0.001, status="failed", message="no action improves on the start state"),
        PlanOutcome((), 0.004, searched=False, message="horizon must be in [1, 3], got 6"),
    ]
    arbiter = make_arbiter("maze", ScriptedPolicy([1, 2, 3, 3]), config, ensemble)
    world = LocalWorld("maze", ensemble, planner=lambda r: responses.pop(0))
    record = drive(arbiter.run_episode(0, 0, 0), world)
    d = arbiter.decisions
    assert d[0].cost == pytest.approx(-0.2 - 2) and not d[0].fallback and d[0].steps_executed == 2
    assert d[1].cost == pytest.approx(-5.0 - 1) and d[1].fallback_reason.startswith("planner timed out")
    assert d[2].cost == pytest.approx(-0.1 - 1) and d[2].fallback_reason == "empty plan (status failed)"
    assert d[3].fallback_reason == "planner refused: horizon must be in [1, 3], got 6"
    assert sum(x.cost for x in d) == record.episode_return


def test_policy_of_the_wrong_shape_is_refused(artefacts):
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    policy = load_meta_policy(artefacts("maze").meta_policy)
    with pytest.raises(MetaPolicyFileError, match="history=2"):
        make_arbiter("maze", policy, MetaConfig.for_env("maze", history=2), ensemble)


def test_meta_policy_file_errors_are_clear(tmp_path):
    with pytest.raises(MetaPolicyFileError, match="not found"):
        load_meta_policy(tmp_path / "missing.zip")
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"not a zip")
    with pytest.raises(MetaPolicyFileError, match="corrupt or unreadable"):
        load_meta_policy(corrupt)


def test_plan_actions_from_a_flat_response():
    assert plan_actions([1.0, 3.0], 1) == (1, 3)
    assert plan_actions([], 0) == ()
    with pytest.raises(ArbiterError, match="action_dim 1"):
        plan_actions([1.0, 2.0], 2)
    with pytest.raises(ArbiterError, match="not an integer"):
        plan_actions([math.nan], 1)


def test_untrained_artefacts_are_deterministic(tmp_path):
    from wtp_meta.bringup import untrained_artefacts

    a = untrained_artefacts(tmp_path / "a", "maze", seed=3)
    b = untrained_artefacts(tmp_path / "b", "maze", seed=3)
    ea, _ = load_ensemble(a.ensemble)
    eb, _ = load_ensemble(b.ensemble)
    obs = np.zeros((1, 3, 11, 11), np.float32)
    assert np.array_equal(ea.predict(obs)[1], eb.predict(obs)[1])
    pa, pb = load_meta_policy(a.meta_policy), load_meta_policy(b.meta_policy)
    for x, y in zip(pa.policy.parameters(), pb.policy.parameters(), strict=True):
        assert torch.equal(x, y)
