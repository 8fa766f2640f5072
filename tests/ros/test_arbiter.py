"""The arbiter's logic without ROS: same episodes as the gym bridge, the fallback and cost rules,
foreign states and lost nodes.

The arbiter is sans-IO, so these tests answer its requests with a plain function over a local
env, the planner and the ensemble; the ROS tests then only have to show the graph answers the
same way.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import pytest
from ros_helpers import offline_episode

from wtp_meta.arbiter import (
    Arbiter,
    ArbiterError,
    AwaitReactive,
    MetaPolicyFileError,
    NodeLostError,
    Publish,
    ResetWorld,
    episode_seed,
    load_meta_policy,
)
from wtp_meta.mdp import ExecuteActions, Execution, MetaConfig, RequestPlan, drive, plan_outcome
from wtp_planner import PlannerConfig
from wtp_reactive import load_ensemble
from wtp_sim import env_names, make_env
from wtp_sim.interface import messages
from wtp_sim.interface.records import EpisodeRecord, PlanOutcome

ENVS = env_names()


class LocalWorld:
    """Answers arbiter requests in-process; ``planner`` may be replaced to simulate outages."""

    def __init__(self, env_name: str, ensemble, planner=None) -> None:
        self.env = make_env(env_name)
        self.ensemble = ensemble
        self.planner = planner or (lambda request: plan_outcome(self.env, request.horizon, PlannerConfig()))
        self.episode = 0
        self.published: list = []

    def __call__(self, request):
        env = self.env
        if isinstance(request, ResetWorld):
            options = None if request.task is None else {"task": request.task}
            env.reset(seed=request.seed, options=options)
            self.episode = request.episode
            return env.snapshot(self.episode, 0.0, False, False)
        if isinstance(request, AwaitReactive):
            return self.ensemble.act(env.observation())
        if isinstance(request, RequestPlan):
            return self.planner(request)
        if isinstance(request, ExecuteActions):
            snapshots = []
            for action in request.actions:
                _, reward, terminated, truncated, _ = env.step(action)
                snapshots.append(env.snapshot(self.episode, reward, terminated, truncated))
                if terminated or truncated:
                    break
            last = snapshots[-1]
            return Execution(tuple(s.reward for s in snapshots), last.terminated, last.truncated, tuple(snapshots))
        assert isinstance(request, Publish)
        self.published.append(request.record)
        return None


def make_arbiter(env_name: str, policy, config: MetaConfig, ensemble) -> Arbiter:
    return Arbiter(env_name, policy, config, ensemble.uncertainty_scale, make_env(env_name).distance_scale)


@pytest.mark.parametrize("env_name", ENVS)
def test_arbiter_episode_equals_the_gym_bridge(env_name, artefacts):
    files = artefacts(env_name)
    ensemble, _ = load_ensemble(files.ensemble)
    policy = load_meta_policy(files.meta_policy)
    config = MetaConfig.for_env(env_name)
    for task, seed in [(None, 11), (1, 5), (2, 7)]:
        actions, summary, _ = offline_episode(env_name, ensemble, policy, task, seed, config)
        arbiter = make_arbiter(env_name, policy, config, ensemble)
        world = LocalWorld(env_name, ensemble)
        record = drive(arbiter.run_episode(0, task, episode_seed(seed, 0)), world)
        assert [a for d in arbiter.decisions for a in d.actions] == actions
        assert record.episode_return == summary.episode_return  # exactly: same additions in the same order
        assert [d for d in world.published if not isinstance(d, EpisodeRecord)] == arbiter.decisions
        assert world.published[-1] == record and record.complete and not record.invalid_reason
        assert record.steps == len(actions) and record.meta_steps == len(arbiter.decisions)


@dataclass
class ScriptedPolicy:
    """Chooses options from a list, then the reactive option; SB3's ``predict`` signature."""

    options: list[int]

    def predict(self, observation, deterministic=False):
        return (self.options.pop(0) if self.options else 0), None


@dataclass
class StallPolicy:
    """Reacts until the stall feature (the meta-observation's last entry) reaches ``limit``, then plans medium;
    keeps every meta-observation it is shown."""

    limit: float = 0.5
    seen: list = dataclasses.field(default_factory=list)

    def predict(self, observation, deterministic=False):
        self.seen.append(observation.copy())
        return (2 if observation[-1] >= self.limit else 0), None


@pytest.mark.parametrize("env_name", ENVS)
def test_arbiter_with_the_stall_feature_sees_and_does_what_the_gym_bridge_does(env_name, artefacts):
    ensemble, _ = load_ensemble(artefacts(env_name).ensemble)
    config = MetaConfig.for_env(env_name, stall=True)
    offline, graph = StallPolicy(), StallPolicy()
    actions, summary, chosen = offline_episode(env_name, ensemble, offline, 1, 5, config)
    arbiter = make_arbiter(env_name, graph, config, ensemble)
    record = drive(arbiter.run_episode(0, 1, episode_seed(5, 0)), LocalWorld(env_name, ensemble))
    assert len(graph.seen) == len(offline.seen) and all(
        (a == b).all() for a, b in zip(graph.seen, offline.seen, strict=True)
    )
    assert [a for d in arbiter.decisions for a in d.actions] == actions
    assert record.episode_return == summary.episode_return
    assert 2 in chosen  # the untrained ensemble stalls somewhere in every env, and the feature makes it plan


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


def test_a_foreign_reset_mid_episode_ends_it_as_invalid(artefacts):
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    arbiter = make_arbiter("maze", ScriptedPolicy([0, 0, 0]), MetaConfig.for_env("maze"), ensemble)
    world = LocalWorld("maze", ensemble)
    calls = {"n": 0}

    def perform(request):
        answer = world(request)
        if isinstance(request, ExecuteActions):
            calls["n"] += 1
            if calls["n"] == 2:  # another client reset the simulator in between: step numbers restart
                world.env.reset(seed=99)
                world.env.step(0)
                snapshot = world.env.snapshot(5, -1.0, False, False)
                return dataclasses.replace(answer, snapshots=(snapshot,))
        return answer

    record = drive(arbiter.run_episode(0, 0, 0), perform)
    assert not record.success and record.complete and record.meta_steps == 2
    assert "another client reset or stepped it" in record.invalid_reason


def test_a_lost_simulator_ends_the_episode_incomplete_and_its_summary_is_still_published(artefacts):
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    arbiter = make_arbiter("maze", ScriptedPolicy([0, 0]), MetaConfig.for_env("maze"), ensemble)
    world = LocalWorld("maze", ensemble)
    episode = arbiter.run_episode(0, 0, 0)
    request = episode.send(None)
    steps = 0
    while True:
        if isinstance(request, ExecuteActions) and steps == 1:
            request = episode.throw(NodeLostError("the simulator did not answer a step within 10 s"))
            continue
        steps += isinstance(request, ExecuteActions)
        try:
            request = episode.send(world(request))
        except StopIteration as stop:
            record = stop.value
            break
    assert not record.complete and not record.success and record.meta_steps == 1
    assert record.invalid_reason.startswith("the simulator did not answer") and world.published[-1] == record


def test_a_simulator_lost_at_the_reset_gives_a_summary_that_fits_its_message(artefacts):
    """The task of an episode whose reset went unanswered is not known: -1 in the record, UNKNOWN_TASK on the wire."""
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    arbiter = make_arbiter("maze", ScriptedPolicy([0]), MetaConfig.for_env("maze"), ensemble)
    episode = arbiter.run_episode(0, None, 7)
    request = episode.send(None)
    assert isinstance(request, ResetWorld)
    published = episode.throw(NodeLostError("the simulator did not answer the reset within 10 s"))
    record = published.record
    with pytest.raises(StopIteration):
        episode.send(None)
    assert not record.complete and record.task == -1 and record.seed == 7 and record.meta_steps == 0
    fields = messages.episode_summary(record, 0)
    assert fields["task"] == messages.UNKNOWN_TASK == 2**32 - 1  # EpisodeSummary.task is uint32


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


def test_an_invalid_option_from_the_policy_stops_the_arbiter(artefacts):
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    arbiter = make_arbiter("maze", ScriptedPolicy([7]), MetaConfig.for_env("maze"), ensemble)
    with pytest.raises(ArbiterError, match="invalid option"):
        drive(arbiter.run_episode(0, 0, 0), LocalWorld("maze", ensemble))


def test_an_execution_without_snapshots_breaks_the_protocol(artefacts):
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    arbiter = make_arbiter("maze", ScriptedPolicy([0]), MetaConfig.for_env("maze"), ensemble)
    world = LocalWorld("maze", ensemble)

    def perform(request):
        answer = world(request)
        return dataclasses.replace(answer, snapshots=()) if isinstance(request, ExecuteActions) else answer

    with pytest.raises(ArbiterError, match="world snapshot of every executed action"):
        drive(arbiter.run_episode(0, 0, 0), perform)
