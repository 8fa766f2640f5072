"""Time passing while planning (issue 24): blocking and asynchronous planning, the planner's model, validation."""

from __future__ import annotations

import math

import pytest

from training.config import ConfigError, ExperimentConfig
from wtp_meta.mdp import (
    ActUntilPlanned,
    AnchorPlan,
    AwaitPlan,
    EpisodeAccount,
    ExecuteActions,
    Execution,
    MetaConfig,
    MetaConfigError,
    MetaEnv,
    PassTime,
    RequestPlan,
    StartPlan,
    drive,
    run_option,
)
from wtp_sim import EnvConfig, make_env
from wtp_sim.interface.records import PlanOutcome, ReactiveOutput


class FixedReactive:
    """A reactive option that always proposes the same action (as in test_mdp)."""

    uncertainty_scale = 1.0

    def __init__(self, action=1):
        self.action = action

    def act(self, observation):
        return ReactiveOutput(self.action, 0.1)


class Wandering:
    """A deterministic reactive option whose action depends on what it sees (movers included)."""

    uncertainty_scale = 1.0

    def act(self, observation):
        return ReactiveOutput(int(abs(float(observation.sum()) * 1000)) % 4, 0.1)


def episodes(name, meta, world=None, count=3, options=(0, 1, 2, 3)):
    """The decisions of fixed-option episodes: (option, seed) -> [DecisionRecord, ...]."""
    world = world or EnvConfig()
    out = {}
    for option in options:
        env = MetaEnv(make_env(name, world), Wandering() if name != "navigation" else FixedNav(), meta)
        for seed in range(count):
            env.reset(seed=seed)
            done, decisions = False, []
            while not done:
                _, _, terminated, truncated, info = env.step(option)
                decisions.append(info["decision"])
                done = terminated or truncated
            out[option, seed] = decisions
    return out


class FixedNav(FixedReactive):
    def __init__(self):
        super().__init__((0.02, -0.01))


def strip_times(decisions):
    return {
        key: [(d.option, d.cost, d.actions, d.steps_executed, d.fallback, d.plan_status) for d in value]
        for key, value in decisions.items()
    }


@pytest.mark.parametrize("name", ["maze", "boxpush", "navigation"])
def test_a_static_world_with_blocking_planning_is_todays_meta_mdp(name):
    count = 2 if name == "maze" else 1
    today = episodes(name, MetaConfig.for_env(name), count=count)
    explicit = MetaConfig.for_env(name, planning="blocking", planner_model="snapshot")
    spelled = episodes(name, explicit, EnvConfig(dynamics="static"), count=count)
    predictive = episodes(name, MetaConfig.for_env(name, planner_model="predictive"), count=count)
    assert strip_times(today) == strip_times(spelled) == strip_times(predictive)


@pytest.mark.parametrize("alpha", [0.5, 0.25, 0.3, 0.1])
def test_a_blocking_plan_lets_ceil_alpha_k_ticks_pass_while_the_agent_stands(alpha):
    world = make_env("maze", EnvConfig(dynamics="moving"))
    env = MetaEnv(world, FixedReactive(), MetaConfig.for_env("maze", alpha=alpha))
    ticks, at = [], []
    original = world.pass_time

    def counted(n):
        at.append((world.agent_state, world.steps))
        ticks.append(n)
        original(n)
        at.append((world.agent_state, world.steps))

    world.pass_time = counted
    env.reset(seed=4)
    start = (world.agent_state, world.steps)
    _, reward, *_ = env.step(2)  # medium, k = 4
    assert ticks == [math.ceil(alpha * 4 - 1e-3)] and at == [start, start]
    assert reward == pytest.approx(-alpha * 4 - world.steps)


def test_predictive_blocking_plans_are_made_for_the_state_after_the_ticks_and_never_collide():
    world = make_env("maze", EnvConfig(dynamics="moving"))
    env = MetaEnv(world, FixedReactive(), MetaConfig.for_env("maze", planner_model="predictive"))
    collisions = []
    env.on_world_step = lambda w, a, e, i: collisions.append(i["collision"])
    for seed in range(10):
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(2)
            done = terminated or truncated
    assert collisions and not any(collisions)


def scripted(option, outcome, config, rewards_per_step=-1.0, ends_after=None):
    """``run_option`` against a scripted driver; with ``ends_after`` the episode ends at that world step."""
    seen = []
    steps = [0]

    def execution(n, **kwargs):
        if ends_after is not None:
            n = min(n, ends_after - steps[0])
        steps[0] += n
        return Execution((rewards_per_step,) * n, ends_after == steps[0], False, **kwargs)

    def perform(request):
        seen.append(request)
        if isinstance(request, (RequestPlan, AwaitPlan)):
            return outcome
        if isinstance(request, StartPlan):
            return None
        if isinstance(request, PassTime):
            return execution(request.ticks, actions=(7,) * request.ticks)
        if isinstance(request, AnchorPlan):  # scripted: the agent is back on the plan after its second action
            return 2
        if isinstance(request, ActUntilPlanned):  # as the gym bridge: the outcome's measured time in ticks
            ticks = config.planning_ticks(request.horizon, outcome.planning_time_s)
            return execution(ticks, actions=(7,) * ticks)
        return execution(len(request.actions))

    record, _ = drive(run_option(option, ReactiveOutput(3, 0.2), 4.0, 0, 0, config), perform)
    return record, seen


def test_async_planning_acts_reactively_for_the_ticks_then_runs_the_rest_of_the_timetable():
    config = MetaConfig.for_env("maze", planning="async")
    outcome = PlanOutcome((1, 1, 2, 0), 0.001, status="horizon")
    record, seen = scripted(2, outcome, config)
    # the search starts before the ticks and is awaited after them: a driver can search while the agent acts
    assert seen == [StartPlan(4), PassTime(2), AwaitPlan(), ExecuteActions((2, 0), planned=True)]
    assert record.actions == (7, 7, 2, 0) and record.steps_executed == 4
    assert record.cost == -4.0  # the planning time is the ticks spent acting, not on top of them


def test_async_plans_shorter_than_the_ticks_leave_nothing_to_run():
    config = MetaConfig.for_env("maze", planning="async", alpha=1.0)
    record, seen = scripted(3, PlanOutcome((1, 2), 0.001, status="goal"), config)  # 6 ticks
    assert seen == [StartPlan(6), PassTime(6), AwaitPlan()]
    assert record.actions == (7,) * 6 and record.cost == -6.0


def test_async_with_no_ticks_and_an_empty_plan_falls_back_to_the_reactive_action():
    config = MetaConfig.for_env("maze", planning="async", alpha=0.0)
    record, seen = scripted(1, PlanOutcome((), 0.001, status="failed"), config)
    assert seen == [StartPlan(2), AwaitPlan(), ExecuteActions((3,), planned=False)]
    assert record.fallback and record.cost == -1.0


@pytest.mark.parametrize("outcome", [PlanOutcome((), 0.001, status="failed"), PlanOutcome((1, 2, 3), 0.001)])
def test_an_async_plan_the_episode_outlived_is_awaited_with_cancel_and_is_no_fallback(outcome):
    config = MetaConfig.for_env("maze", planning="async")
    record, seen = scripted(3, outcome, config, ends_after=2)  # long: 3 ticks; the episode ends at the 2nd
    assert seen == [StartPlan(6), PassTime(3), AwaitPlan(cancel=True)]
    assert record.actions == (7, 7) and record.steps_executed == 2 and not record.fallback


def test_latency_async_acts_until_the_plan_is_in_and_the_steps_it_took_are_the_ticks():
    config = MetaConfig.for_env("maze", planning="async", planning_cost="latency", control_period=0.01)
    record, seen = scripted(1, PlanOutcome((1, 2, 3, 0), 0.025, status="horizon"), config)
    assert seen == [StartPlan(2), ActUntilPlanned(2), AwaitPlan(), ExecuteActions((0,), planned=True)]
    assert record.actions == (7, 7, 7, 0) and record.cost == -4.0  # no planning cost on top of the ticks


def test_latency_async_whose_episode_ends_while_acting_awaits_the_plan_with_cancel():
    config = MetaConfig.for_env("maze", planning="async", planning_cost="latency", control_period=0.01)
    record, seen = scripted(1, PlanOutcome((1, 2, 3, 0), 0.025, status="horizon"), config, ends_after=2)
    assert seen == [StartPlan(2), ActUntilPlanned(2), AwaitPlan(cancel=True)]
    assert record.actions == (7, 7) and not record.fallback


def test_latency_async_in_the_bridge_takes_the_measured_time_in_reactive_steps():
    """Simulated time: a plan of horizon 4 that took t seconds is ceil(t / control period) reactive steps
    late, and the rest of it runs; the same episode the option layer's rule gives."""
    world = make_env("maze")
    config = MetaConfig.for_env("maze", planning="async", planning_cost="latency", control_period=1e-4)
    env = MetaEnv(world, Wandering(), config)
    env.reset(seed=3)
    _, reward, terminated, truncated, info = env.step(1)
    decision = info["decision"]
    ticks = config.planning_ticks(decision.horizon, decision.planning_time_s)
    assert ticks >= 1 and decision.steps_executed == world.steps and reward == -world.steps
    if not (terminated or truncated):
        assert decision.actions[ticks:] == decision.plan.actions[ticks:]


def test_anchored_async_planning_goes_on_from_where_the_agent_is_on_the_plan():
    config = MetaConfig.for_env("maze", planning="anchored", alpha=0.75)
    outcome = PlanOutcome((1, 1, 2, 0, 3), 0.001, status="horizon")
    record, seen = scripted(2, outcome, config)  # medium, k 4: 3 ticks; the timetable would go on from action 3
    assert seen == [
        StartPlan(4),
        PassTime(3),
        AwaitPlan(),
        AnchorPlan((1, 1, 2, 0, 3)),
        ExecuteActions((2, 0, 3), planned=True),
    ]
    assert record.actions == (7, 7, 7, 2, 0, 3) and record.cost == -6.0  # charged as async: -1 per world step
    # an episode outlived, or an empty plan, asks for no anchor
    _, seen = scripted(2, outcome, config, ends_after=2)
    assert seen == [StartPlan(4), PassTime(3), AwaitPlan(cancel=True)]
    record, seen = scripted(2, PlanOutcome((), 0.001, status="failed"), config)
    assert not any(isinstance(r, AnchorPlan) for r in seen) and record.fallback


def test_the_anchor_is_the_predicted_state_nearest_the_agent_or_nothing_off_the_plan():
    from wtp_planner import plan_from

    world = make_env("maze", EnvConfig(dynamics="moving"))
    world.reset(seed=3)
    task, variant, start = world.task_index, world.variant_index, world.state
    plan = plan_from(world, task, variant, start, 6).actions  # a plan of the snapshot model
    assert len(plan) >= 3
    predicted = world.predicted_states(task, variant, start, plan)
    movers = start[1]
    assert all(state[1] == movers for state in predicted)  # the snapshot model freezes the movers
    assert predicted[1][0] == world.transition_among(
        task, variant, start[0], plan[0], world.obstacles(task, variant, movers)
    )
    for j in range(len(plan)):
        now = (predicted[j][0], world.advance_movers(task, variant, predicted[j][0], movers))  # the movers moved on
        assert world.anchor_index(task, variant, start, plan, now) == j
    assert world.anchor_index(task, variant, start, plan, predicted[-1]) == len(plan)  # at its end: nothing left
    walls = world.tasks[task].walls
    on_plan = {state[0] for state in predicted}
    off = next(
        (r, c) for r, row in enumerate(walls) for c, wall in enumerate(row) if not wall and (r, c) not in on_plan
    )
    assert world.anchor_index(task, variant, start, plan, (off, movers)) == len(plan)
    # the predictive model's prediction is the world's own transition, movers on their schedule
    exact = world.predicted_states(task, variant, start, plan, "predictive")
    assert exact[1] == world.transition(task, variant, start, plan[0])


@pytest.mark.parametrize("model", ["snapshot", "predictive"])
def test_off_plan_answers_as_the_prefix_prediction_and_predicts_a_plan_once(model, monkeypatch):
    """The monitor with ``deviation plan`` asks after every step; the answer is the state the plan's first
    ``index`` actions predict, computed once per plan (it was predicted anew from the start each time)."""
    from wtp_planner import plan_from

    world = make_env("maze", EnvConfig(dynamics="moving"))
    world.reset(seed=3)
    task, variant, start = world.task_index, world.variant_index, world.state
    plan = tuple(plan_from(world, task, variant, start, 6, model=model).actions)
    assert len(plan) >= 3
    predicted = world.predicted_states(task, variant, start, plan, model)
    calls = []
    original = type(world).predicted_states

    def counted(self, *args, **kwargs):
        calls.append(len(args[3]))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(type(world), "predicted_states", counted)
    movers = start[1]
    for index in range(len(plan) + 1):
        prefix = original(world, task, variant, start, plan[:index], model)[-1]
        assert prefix == predicted[index]
        for now in (prefix, (predicted[0][0], movers), (predicted[-1][0], movers)):
            expected = now[0] != prefix[0]
            assert world.off_plan(task, variant, start, plan, index, now, model) is expected
    assert calls == [len(plan)]  # one prediction of the whole plan
    other = tuple(plan[:-1])  # another plan (another object): predicted afresh
    assert world.off_plan(task, variant, start, other, 1, predicted[1], model) is False
    assert calls == [len(plan), len(other)]


def test_navigation_anchors_within_half_a_lattice_spacing_of_a_predicted_position():
    world = make_env("navigation")
    world.reset(seed=1)
    task, variant, start = world.task_index, world.variant_index, world.state
    plan = ((0.025, 0.0), (0.025, 0.0), (0.0, 0.025))
    predicted = world.predicted_states(task, variant, start, plan)
    assert world.anchor_tolerance == 0.0125
    if predicted[2] != (predicted[1][0] + 0.025, predicted[1][1]):
        pytest.skip("the start of this task has a wall within two steps east")
    assert world.anchor_index(task, variant, start, plan, (predicted[1][0] + 0.01, predicted[1][1])) == 1
    assert world.anchor_index(task, variant, start, plan, (predicted[1][0] + 0.015, predicted[1][1])) == 2
    assert world.anchor_index(task, variant, start, plan, (predicted[1][0], predicted[1][1] + 0.013)) == len(plan)


def test_anchored_planning_in_the_bridge_runs_the_plan_from_the_agents_place_on_it():
    """Moving Maze, long plans: every plan decision took its ticks' reactive steps and then ran the plan's
    actions from the anchor the env computes for the state they left, so the decision's actions are the
    reactive ones and then a suffix of the plan."""
    world = make_env("maze", EnvConfig(dynamics="moving"))
    config = MetaConfig.for_env("maze", planning="anchored")
    env = MetaEnv(world, Wandering(), config)
    runs = anchored = 0
    for seed in range(6):
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(3)
            done = terminated or truncated
            decision = info["decision"]
            ticks = config.planning_ticks(decision.horizon, 0.0)
            plan = decision.plan.actions
            if done or not plan or len(decision.actions) < ticks:
                continue
            rest = decision.actions[ticks:]
            assert not rest or rest == plan[len(plan) - len(rest) :]  # a suffix of the plan, from its anchor
            runs += 1
            anchored += rest != plan[ticks:]  # the timetable would have run other actions
    assert runs > 10 and anchored > 0


def test_a_cancelled_search_is_counted_per_episode():
    account = EpisodeAccount()
    config = MetaConfig.for_env("maze", planning="async")
    for outcome in (PlanOutcome.cancelled_by_requester("timed out", 0.3), PlanOutcome((1,), 0.001)):
        record, _ = scripted(1, outcome, config)
        account.add(record)
    summary = account.record("maze", 0, 1, 0, False)
    assert summary.cancellations == 1 and summary.to_dict()["cancellations"] == 1
    assert "cancellations" not in EpisodeAccount().record("maze", 0, 1, 0, False).to_dict()


def test_async_planning_in_the_bridge_takes_reactive_steps_while_planning():
    world = make_env("maze", EnvConfig(dynamics="moving"))
    env = MetaEnv(world, Wandering(), MetaConfig.for_env("maze", planning="async"))
    env.reset(seed=3)
    _, reward, terminated, truncated, info = env.step(2)
    decision = info["decision"]
    assert decision.steps_executed == world.steps and reward == -world.steps
    assert decision.steps_executed >= 2 or terminated or truncated


def test_a_moving_episode_of_the_meta_mdp_is_reproducible():
    config = MetaConfig.for_env("maze", planning="async", planner_model="predictive")
    first = episodes("maze", config, EnvConfig(dynamics="moving", noise=0.1), count=2, options=(0, 2))
    again = episodes("maze", config, EnvConfig(dynamics="moving", noise=0.1), count=2, options=(0, 2))
    assert strip_times(first) == strip_times(again)


def test_bad_planning_settings_are_refused_naming_the_valid_ones():
    with pytest.raises(MetaConfigError, match="planning must be one of blocking, async, anchored; got 'later'"):
        MetaConfig(planning="later")
    with pytest.raises(MetaConfigError, match="planner_model must be one of snapshot, predictive; got 'psychic'"):
        MetaConfig(planner_model="psychic")
    with pytest.raises(MetaConfigError, match="predictive needs planning_cost alpha"):
        MetaConfig(planner_model="predictive", planning_cost="latency")
    with pytest.raises(ConfigError, match="dynamics must be one of static, moving"):
        ExperimentConfig(env="maze", dynamics="wobbly")
    with pytest.raises(ConfigError, match="boxpush has no moving obstacles"):
        ExperimentConfig(env="boxpush", dynamics="moving")
    with pytest.raises(ConfigError, match="planning must be one of"):
        ExperimentConfig(env="maze", planning="sometimes")


def test_the_run_and_demonstration_tags_name_a_moving_world_and_leave_the_default_alone():
    default = ExperimentConfig(env="maze")
    assert ExperimentConfig(env="maze", dynamics="static", planning="blocking").run_tag() == default.run_tag()
    moving = ExperimentConfig(env="maze", dynamics="moving", planning="async", planner_model="predictive")
    assert "moving_async_predictive" in moving.run_tag() and moving.demo_tag().endswith("_moving")
    assert not moving.is_default() and default.is_default()
    assert moving.env_config().dynamics == "moving"
    assert (moving.meta_config().planning, moving.meta_config().planner_model) == ("async", "predictive")
    # config.json, the summaries and the run manifests of the committed records stay as they were
    assert not {"planning", "planner_model"} & set(default.meta_config().to_dict())
    assert moving.meta_config().to_dict()["planning"] == "async"
    assert not {"dynamics", "planning", "planner_model"} & set(default.to_dict())
    assert moving.to_dict()["dynamics"] == "moving" and ExperimentConfig.from_dict(moving.to_dict()) == moving
