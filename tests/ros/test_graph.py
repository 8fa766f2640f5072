"""The composed graph in-process: same episodes as the gym bridge, messages that add up, fallbacks.

Each test runs the four nodes (or three, without the planner) on one executor in a fresh
context with :func:`wtp_meta.composed_node.run_composed`, plus a listener node for the
published MetaDecision and EpisodeSummary messages.
"""

from __future__ import annotations

import math
import threading
import time

import pytest
from conftest import GRAPH_TIMEOUT_S, POLICY_SEED

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures("ros_ready", "graph_key")]  # authenticated, as bringup runs it

pytest.importorskip("rclpy", reason="rclpy is not importable: run via scripts/ros_env.sh")
pytest.importorskip("wtp_msgs.msg", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from ros_helpers import offline_episode, spin_until  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from wtp_meta.arbiter import load_meta_policy  # noqa: E402
from wtp_meta.bringup.composed_node import run_composed  # noqa: E402
from wtp_meta.mdp import MetaConfig  # noqa: E402
from wtp_msgs.msg import EpisodeSummary, MetaDecision, Observation, ReactiveAction  # noqa: E402
from wtp_msgs.srv import Plan, ResetSim, StepSim  # noqa: E402
from wtp_planner.planner_node import PlannerNode  # noqa: E402
from wtp_reactive import load_ensemble  # noqa: E402
from wtp_sim import env_class, env_names  # noqa: E402
from wtp_sim.interface import topics  # noqa: E402
from wtp_sim.ros_runtime import parameters_from  # noqa: E402

CANDIDATES = [(1, 5), (0, 5), (2, 5), (3, 5), (1, 6)]
"""(task, seed) pairs tried, in order, for an episode that uses more than one option."""


class Listener(Node):
    """Collects what the arbiter publishes."""

    def __init__(self, context) -> None:
        super().__init__("test_listener", context=context)
        self.decisions: list[MetaDecision] = []
        self.summaries: list[EpisodeSummary] = []
        qos = QoSProfile(**topics.DECISION.qos.rclpy_kwargs())
        self.create_subscription(MetaDecision, topics.DECISION.name, self.decisions.append, qos)
        qos = QoSProfile(**topics.EPISODE.qos.rclpy_kwargs())
        self.create_subscription(EpisodeSummary, topics.EPISODE.name, self.summaries.append, qos)


def seconds(duration) -> float:
    return duration.sec + duration.nanosec * 1e-9


def graph_parameters(
    env: str, files, task: int, seed: int, planner: bool = True, dynamics: str = "static", **arbiter
) -> dict:
    params = {
        "sim": {"env": env, "dynamics": dynamics},
        "reactive": {"env": env, "ensemble": str(files.ensemble)},
        "arbiter": {
            "env": env,
            "meta_policy": str(files.meta_policy),
            "ensemble": str(files.ensemble),
            "task": task,
            "seed": seed,
            "keep_decisions": True,
            "dynamics": dynamics,
            **arbiter,
        },
    }
    if planner:
        params["planner"] = {"env": env, "dynamics": dynamics}
    return params


def run_graph(context, params, extra_nodes=()):
    """Run the composed graph; returns the arbiter's run and the listener (all messages received)."""
    listener = Listener(context)
    try:
        run = run_composed(params, context=context, extra_nodes=[listener, *extra_nodes], timeout_s=GRAPH_TIMEOUT_S)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(listener)
        assert spin_until(
            executor,
            lambda: len(listener.summaries) == len(run.episodes) and len(listener.decisions) == len(run.decisions),
        ), f"listener got {len(listener.decisions)}/{len(run.decisions)} decisions"
        executor.shutdown()
    finally:
        listener.destroy_node()
    return run, listener


def check_messages_add_up(listener: Listener) -> None:
    """sum(cost) == episode_return per episode; every planning decision has planning_time > 0."""
    for summary in listener.summaries:
        decisions = [d for d in listener.decisions if d.episode == summary.episode]
        assert sum(d.cost for d in decisions) == summary.episode_return
        assert summary.meta_steps == len(decisions) and summary.steps == sum(d.steps_executed for d in decisions)
        chosen = [d for d in decisions if not d.continued]  # a continued plan's step chose no option
        assert list(summary.option_counts) == [sum(d.option == o for d in chosen) for o in range(4)]
        assert summary.continues == len(decisions) - len(chosen)
        assert summary.interruptions == sum(d.interrupted for d in decisions)
        for d in chosen:
            if d.option != MetaDecision.REACTIVE:
                assert seconds(d.planning_time) > 0, d
                assert d.horizon > 0
            else:
                assert seconds(d.planning_time) == 0 and not d.fallback


def pick_episode(
    env: str, files, dynamics: str = "static", planning: str = "blocking", planner_model: str = "snapshot", **meta
):
    """A (task, seed) whose offline episode uses more than one option (and, in a moving world, has a
    step a mover blocked), with that episode (``meta``: more MetaConfig settings)."""
    ensemble, _ = load_ensemble(files.ensemble)
    policy = load_meta_policy(files.meta_policy)
    config = MetaConfig.for_env(env, planning=planning, planner_model=planner_model, **meta)
    first = None
    for task, seed in CANDIDATES:
        actions, summary, options = offline_episode(env, ensemble, policy, task, seed, config, dynamics)
        first = first or (task, seed, actions, summary, options)
        if len(set(options)) > 1 and (dynamics == "static" or summary.collisions):
            return task, seed, actions, summary, options
    return first


@pytest.mark.parametrize(
    ("env", "executor"),
    [*((env, "events") for env in env_names()), ("maze", "single")],  # and once on the fallback executor
)
def test_graph_episode_equals_the_gym_bridge(env, executor, artefacts, ros_context, tmp_path, monkeypatch):
    monkeypatch.setenv("WTP_EXECUTOR", executor)
    files = artefacts(env)
    task, seed, actions, offline, options = pick_episode(env, files)
    extra = {"record_dir": str(tmp_path / "bags"), "summary_path": str(tmp_path / "run.json")}
    run, listener = run_graph(ros_context, graph_parameters(env, files, task, seed, **extra))

    (episode,) = run.episodes
    assert [a for d in run.decisions for a in d.actions] == actions
    assert episode.episode_return == offline.episode_return  # exactly, not approximately
    assert (episode.steps, episode.success, episode.option_counts) == (
        offline.steps,
        offline.success,
        offline.option_counts,
    )
    assert episode.fallbacks == offline.fallbacks and episode.complete
    assert [d.option for d in run.decisions] == options
    (summary,) = listener.summaries
    assert summary.episode_return == offline.episode_return and summary.task == task
    check_messages_add_up(listener)
    check_bag(tmp_path / "bags", env, episode, run.decisions)


def assert_same_moving_episode(run, actions, options, offline) -> None:
    """The graph's one episode is the gym bridge's: actions, options, return, steps and collisions."""
    (episode,) = run.episodes
    assert [a for d in run.decisions for a in d.actions] == actions
    assert [d.option for d in run.decisions] == options
    assert (episode.episode_return, episode.steps, episode.collisions) == (
        offline.episode_return,
        offline.steps,
        offline.collisions,
    )


@pytest.mark.parametrize(
    ("planning", "planner_model"),
    [("blocking", "snapshot"), ("async", "snapshot"), ("anchored", "snapshot"), ("blocking", "predictive")],
)
def test_a_moving_world_graph_episode_equals_the_gym_bridge(planning, planner_model, artefacts, ros_context, tmp_path):
    """Maze with movers: the planner plans among the movers where the state vector says they are, the
    blocked steps are counted in the summary, the messages and the bag, all as the gym bridge does.
    Blocking: the plans' idle ticks pass in the simulator (StepSim.idle_ticks). Async: the plan is an
    action goal the planner searches while the arbiter takes the ticks' reactive steps. Predictive: the
    plan request says so, and with blocking planning carries the ticks the agent waits (its delay)."""
    from wtp_meta.recording import episode_bag_path
    from wtp_meta.replay.check import check as check_recorded
    from wtp_meta.replay.check import read_episode, recompute

    files = artefacts("maze")
    task, seed, actions, offline, options = pick_episode("maze", files, "moving", planning, planner_model)
    assert offline.collisions > 0 and len(set(options)) > 1, "no candidate episode plans and meets a mover"
    extra = {"record_dir": str(tmp_path / "bags"), "planning": planning, "planner_model": planner_model}
    run, listener = run_graph(ros_context, graph_parameters("maze", files, task, seed, dynamics="moving", **extra))
    (episode,) = run.episodes
    assert episode.fallbacks == offline.fallbacks, [d.fallback_reason for d in run.decisions if d.fallback]
    assert_same_moving_episode(run, actions, options, offline)
    (summary,) = listener.summaries
    assert summary.collisions == offline.collisions
    check_messages_add_up(listener)
    if planning == "blocking":  # async takes reactive steps inside plan options: more observations than decisions
        check_bag(tmp_path / "bags", "maze", episode, run.decisions)
    recorded = read_episode(episode_bag_path(tmp_path / "bags", "maze", episode.episode))
    assert recorded.custom_data["wtp.dynamics"] == "moving"
    stats = recompute(recorded)
    assert stats["collisions"] == offline.collisions and check_recorded(recorded, stats) == []


@pytest.mark.parametrize(
    ("planning", "deviation"), [("blocking", "step"), ("async", "step"), ("blocking", "plan"), ("anchored", "plan")]
)
def test_an_interrupting_meta_policy_runs_in_the_graph_as_in_the_gym_bridge(
    planning, deviation, ros_context, tmp_path, tmp_path_factory
):
    """Interruptible plans in a moving Maze: every world step of a plan is a meta-step whose decision the
    arbiter takes from the plan monitor's features (running, progress, steps left, and the deviation the
    simulator reports in WorldState.deviated); the policy continues or interrupts, as in the gym bridge:
    same decisions (continued, interrupted), same actions, same return, counted in the summary and bag.
    In both planning modes: with async planning a plan's goal goes to the planner's action while the
    agent takes the reactive steps of its planning ticks, and the plan then runs step by step. With the
    monitor's deviation from the plan the arbiter places the agent on the plan with its own world model."""
    from wtp_meta.bringup.artefacts import untrained_artefacts
    from wtp_meta.recording import episode_bag_path
    from wtp_meta.replay.check import check as check_recorded
    from wtp_meta.replay.check import read_episode, recompute

    meta = MetaConfig.for_env("maze", interrupt=True, planning=planning, deviation=deviation)
    files = untrained_artefacts(tmp_path_factory.mktemp("interrupting"), "maze", seed=POLICY_SEED, meta=meta)
    ensemble, policy = load_ensemble(files.ensemble)[0], load_meta_policy(files.meta_policy)
    for task, seed in CANDIDATES:  # an episode that continues plans and interrupts one (on a deviation)
        records: list = []
        actions, offline, _ = offline_episode("maze", ensemble, policy, task, seed, meta, "moving", records)
        # with async planning none of this policy's candidate episodes has a deviation: one that continues
        # plans is the case
        if offline.continues and (offline.interruptions and offline.steps < 60 or planning != "blocking"):
            break
    else:
        pytest.fail("no candidate episode continues and interrupts a plan")
    extra = {"record_dir": str(tmp_path / "bags"), "interrupt": True, "planning": planning, "deviation": deviation}
    run, listener = run_graph(ros_context, graph_parameters("maze", files, task, seed, dynamics="moving", **extra))
    (episode,) = run.episodes
    assert episode.fallbacks == offline.fallbacks, [d.fallback_reason for d in run.decisions if d.fallback]
    assert [(d.option, d.continued, d.interrupted, d.actions) for d in run.decisions] == [
        (d.option, d.continued, d.interrupted, d.actions) for d in records
    ]
    assert [a for d in run.decisions for a in d.actions] == actions
    assert (episode.episode_return, episode.continues, episode.interruptions, episode.collisions) == (
        offline.episode_return,
        offline.continues,
        offline.interruptions,
        offline.collisions,
    )
    (summary,) = listener.summaries
    assert (summary.continues, summary.interruptions) == (offline.continues, offline.interruptions)
    check_messages_add_up(listener)
    recorded = read_episode(episode_bag_path(tmp_path / "bags", "maze", episode.episode))
    stats = recompute(recorded)
    assert stats["continues"] == offline.continues and check_recorded(recorded, stats) == []


def test_an_async_plan_that_does_not_come_in_time_is_cancelled_and_counted(artefacts, ros_context, monkeypatch):
    """Asynchronous planning against a planner whose searches never end: every plan goal times out, is
    cancelled (the planner ends it CANCELED at its next slice), falls back, and is counted."""
    import wtp_planner.planner_node as planner_node

    def endless(*args, **kwargs):
        while True:
            time.sleep(0.001)
            yield 0

    monkeypatch.setattr(planner_node, "plan_from_in_slices", endless)
    files = artefacts("maze")
    task, seed, *_ = pick_episode("maze", files)
    # planner_wait 30 s: a planner not discovered before the first episode counts as lost, and then only one
    # probe goal a second is sent while Fast DDS's readiness check reads false (a loaded clean-clone CI run saw
    # no goal sent at 5 s, before the probe)
    params = graph_parameters(
        "maze", files, task, seed, planning="async", plan_timeout=0.2, lost_planner_timeout=0.05, planner_wait=30.0
    )
    run, listener = run_graph(ros_context, params)
    (episode,) = run.episodes
    plans = [d for d in run.decisions if d.option != 0]
    cancelled = [d for d in plans if d.plan_status == "cancelled"]
    assert plans and episode.complete and all(d.fallback for d in plans)
    # every goal that was sent timed out and was cancelled. A goal is not sent while the action server is not
    # ready: the arbiter waits for it before the first episode, but Fast DDS's readiness check (matched
    # endpoints against the graph's count) can read false for a while on a loaded machine (a clean-clone CI
    # run saw 16 of 22 plans so), so how many are sent is not the behaviour under test
    others = [d.fallback_reason for d in plans if d not in cancelled]
    assert all(reason.startswith("planner unavailable") for reason in others), others
    assert cancelled and all("goal cancelled" in d.fallback_reason for d in cancelled)
    (summary,) = listener.summaries
    assert episode.cancellations == summary.cancellations == len(cancelled) and summary.fallbacks == len(plans)


def test_a_planner_marked_lost_at_start_gets_a_probe_goal_and_comes_back(artefacts, ros_context, monkeypatch):
    """Asynchronous planning while the action's readiness check reads false all the time (Fast DDS does so for
    a while under load although the planner serves) and the planner was not seen before the first episode:
    the arbiter marks it lost, but still sends one goal every lost_planner_probe seconds; the planner answers
    it, counts as back, and from then on every plan goal is sent and answered."""
    from rclpy.action import ActionClient

    monkeypatch.setattr(ActionClient, "server_is_ready", lambda self: False)
    files = artefacts("maze")
    task, seed, *_ = pick_episode("maze", files)
    params = graph_parameters(
        "maze", files, task, seed, planning="async", plan_timeout=10.0, lost_planner_timeout=5.0, planner_wait=0.0
    )
    run, _ = run_graph(ros_context, params)
    (episode,) = run.episodes
    plans = [d for d in run.decisions if d.option != 0]
    answered = [i for i, d in enumerate(plans) if not d.fallback]
    assert episode.complete and answered, [d.fallback_reason for d in plans]
    # a probe sent before the action was discovered may go unanswered (then the next one follows a second
    # later); once one is answered, nothing falls back
    assert not any(d.fallback for d in plans[answered[0] :]), [d.fallback_reason for d in plans]
    assert all(d.fallback_reason.startswith(("planner unavailable", "planner timed out")) for d in plans[: answered[0]])


@pytest.mark.parametrize("control_period", [600.0, 0.01])
def test_async_planning_in_latency_mode_acts_in_real_time_until_the_plan_is_in(
    control_period, artefacts, ros_context, tmp_path
):
    """Asynchronous planning with planning_cost latency in the graph: the arbiter sends the goal and takes a
    reactive step in every control period that starts before the result is in, then runs the rest of the
    plan. With a 600 s period every goal's result is in before the first tick starts (a thousandth of a
    period, 0.6 s, after the goal), so the episode is the gym bridge's (which counts ceil(measured time /
    period - 0.001) = 0 ticks) action for action; with a 10 ms period a goal takes as many ticks as its
    round trip has periods (a few here), which only real time decides."""
    from wtp_meta.recording import episode_bag_path
    from wtp_meta.replay.check import check as check_recorded
    from wtp_meta.replay.check import read_episode, recompute

    files = artefacts("maze")
    meta = {"planning": "async", "planning_cost": "latency", "control_period": control_period}
    task, seed, actions, offline, options = pick_episode("maze", files, "moving", **meta)
    extra = {"record_dir": str(tmp_path / "bags"), "planner_wait": 30.0, **meta}  # see the timeout test below
    run, listener = run_graph(ros_context, graph_parameters("maze", files, task, seed, dynamics="moving", **extra))
    (episode,) = run.episodes
    plans = [d for d in run.decisions if d.option != 0 and d.plan is not None and d.plan.actions]
    assert episode.complete and plans
    ticks = []
    for d in plans:  # reactive steps while its plan was made, then the rest of the plan's timetable
        assert d.cost == -d.steps_executed  # -1 per world step and no planning cost: the time is the steps taken
        if d is run.decisions[-1]:
            continue  # the episode may have ended during it
        t = max(0, math.ceil(d.round_trip_s / control_period - 1e-3))  # the goal's round trip in ticks
        n, k = len(d.actions), len(d.plan.actions)
        assert n == max(t, k) and d.actions[t:] == d.plan.actions[t:n], (t, d)
        ticks.append(t)
    if control_period == 0.01:  # the agent acted while the goal ran (a goal's round trip: 2-23 ms, docs/moving.md)
        assert ticks and min(ticks) >= 1, ticks
    else:
        assert set(ticks) == {0}, ticks
        assert_same_moving_episode(run, actions, options, offline)
    check_messages_add_up(listener)
    recorded = read_episode(episode_bag_path(tmp_path / "bags", "maze", episode.episode))
    assert check_recorded(recorded, recompute(recorded)) == []


def check_bag(folder, env, episode, decisions) -> None:
    from rosbags.highlevel import AnyReader

    from wtp_meta.recording import episode_bag_path

    path = episode_bag_path(folder, env, episode.episode)
    with AnyReader([path]) as reader:
        messages = [(c.topic, reader.deserialize(raw, c.msgtype)) for c, _, raw in reader.messages()]
    counts = {t: sum(1 for topic, _ in messages if topic == t) for t, _ in messages}
    plans = sum(d.option != 0 for d in decisions)
    expected = {
        "/wtp/sim/state": episode.steps + 1,  # after the reset and every executed action
        "/wtp/sim/observation": episode.meta_steps,  # one per decision state
        "/wtp/reactive/action": episode.meta_steps,
        "/wtp/meta/decision": episode.meta_steps,
        "/wtp/episode": 1,
    }
    expected.update({topics.camera(name).name: episode.meta_steps for name in env_class(env).camera_names})
    if plans:
        expected.update({"/wtp/plan/request": plans, "/wtp/plan/response": plans})
    assert counts == expected
    costs = sum(m.cost for t, m in messages if t == "/wtp/meta/decision")
    (summary,) = [m for t, m in messages if t == "/wtp/episode"]
    assert costs == summary.episode_return == episode.episode_return


@pytest.mark.parametrize("planner", ["absent", "inactive"])
def test_without_a_planner_the_arbiter_falls_back_and_finishes(artefacts, ros_context, planner):
    """No planner node, or a managed planner that was never activated: to the arbiter the same."""
    files = artefacts("maze")
    task, seed, *_ = pick_episode("maze", files)
    params = graph_parameters("maze", files, task, seed, planner=planner == "inactive", planner_wait=0.2)
    if planner == "inactive":
        params["planner"]["autostart"] = False
    run, listener = run_graph(ros_context, params)
    plans = [d for d in listener.decisions if d.option != MetaDecision.REACTIVE]
    assert plans, "the test policy should choose to plan at least once"
    assert all(d.fallback and d.fallback_reason.startswith("planner unavailable") for d in plans)
    assert all(d.steps_executed == 1 for d in plans)
    alpha, horizons = 0.5, env_class("maze").plan_horizons
    assert all(d.cost == -alpha * horizons[d.option - 1] - 1.0 for d in plans)
    (summary,) = listener.summaries
    assert summary.fallbacks == len(plans) and summary.steps > 0
    check_messages_add_up(listener)


class SlowFirstPlanner(PlannerNode):
    """A planner that answers its first request only after ``delay_s``."""

    delay_s = 1.0

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.calls = 0

    def _plan(self, request, response):
        self.calls += 1
        if self.calls == 1:
            time.sleep(self.delay_s)
        return super()._plan(request, response)


def run_with_slow_first_plan(ros_context, files, task: int, seed: int, **arbiter):
    """The composed graph without its planner, plus a SlowFirstPlanner spun in its own thread.

    Returns the run, the listener, and the CPU time of this thread (the composed graph's executor)
    over the run.
    """
    planner = SlowFirstPlanner(context=ros_context, parameter_overrides=parameters_from({"env": "maze"}))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(planner)
    stop = threading.Event()

    def spin() -> None:  # the slow planner has its own thread, so the arbiter's timer can fire
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin)
    thread.start()
    try:
        cpu = time.thread_time()
        run, listener = run_graph(ros_context, graph_parameters("maze", files, task, seed, planner=False, **arbiter))
        cpu = time.thread_time() - cpu
    finally:
        stop.set()
        thread.join(timeout=10)
        executor.shutdown()
        planner.destroy_node()
    assert not thread.is_alive()
    return run, listener, cpu


def test_a_planner_timeout_falls_back_then_planning_resumes(artefacts, ros_context):
    files = artefacts("maze")
    task, seed, *_ = pick_episode("maze", files)
    run, listener, _ = run_with_slow_first_plan(ros_context, files, task, seed, plan_timeout=0.2)
    plans = [d for d in run.decisions if d.option != 0]
    assert plans[0].fallback and plans[0].fallback_reason == "planner timed out after 0.2 s"
    assert plans[0].planning_time_s >= 0.2
    assert any(not d.fallback for d in plans[1:]), "planning should resume after the timeout"
    check_messages_add_up(listener)


def test_an_arbiter_waiting_for_a_plan_leaves_its_core_idle(artefacts, ros_context, monkeypatch):
    """The episodes' coroutine sleeps while it waits (rclpy 7.1.6's own ``await future`` polls a core).

    The same episode is run twice, with a prompt planner and with one whose first answer takes 3 s:
    polling through the wait would add about 3 s of CPU to the second run, sleeping adds nothing.
    The difference is compared, not the run's own CPU, which is start-up (nodes, models) and the
    episode's steps and grows with the machine's load (0.7 s alone here, 1.06 s on a clean-clone
    CI run of f51b1bc, which failed a fixed 1 s bound).
    """
    files = artefacts("maze")
    task, seed, *_ = pick_episode("maze", files)
    monkeypatch.setattr(SlowFirstPlanner, "delay_s", 0.0)  # first, so one-off warm-up costs land here
    prompt, _, cpu_prompt = run_with_slow_first_plan(ros_context, files, task, seed, plan_timeout=5.0)
    delay = 3.0
    monkeypatch.setattr(SlowFirstPlanner, "delay_s", delay)
    run, listener, cpu = run_with_slow_first_plan(ros_context, files, task, seed, plan_timeout=5.0)
    first = next(d for d in run.decisions if d.option != 0)
    assert not first.fallback and first.round_trip_s >= delay
    assert [d.option for d in run.decisions] == [d.option for d in prompt.decisions]
    waiting = cpu - cpu_prompt
    assert waiting < delay / 3, (
        f"waiting {delay} s for a plan cost {waiting:.2f} s of CPU ({cpu:.2f} against {cpu_prompt:.2f})"
    )
    check_messages_add_up(listener)


def test_latency_mode_charges_server_planning_time(artefacts, ros_context):
    files = artefacts("maze")
    task, seed, *_ = pick_episode("maze", files)
    params = graph_parameters("maze", files, task, seed, planning_cost="latency", control_period=0.001)
    run, listener = run_graph(ros_context, params)
    plans = [d for d in run.decisions if d.option != 0]
    assert plans and not any(d.fallback for d in plans)
    for d in plans:
        assert d.planning_time_s > 0
        assert d.cost == pytest.approx(-d.planning_time_s / 0.001 - d.steps_executed, rel=1e-12)
        assert d.round_trip_s >= d.planning_time_s  # the round trip contains the server's search
    for record, msg in zip(run.decisions, listener.decisions, strict=True):
        assert abs(seconds(msg.planning_time) - record.planning_time_s) < 1e-9 and msg.cost == record.cost
    check_messages_add_up(listener)


class Intruder(Node):
    """Another process on the domain without the run's key, mid-run: it forges well-formed messages
    of every episode-changing type (signed with a guessed key, or not at all) and replays every
    genuine observation, image and reactive action it sees."""

    def __init__(self, context, stranger) -> None:
        super().__init__("test_intruder", context=context)
        self.stranger = stranger
        self.action_pub = self.create_publisher(
            ReactiveAction, topics.REACTIVE_ACTION.name, QoSProfile(**topics.REACTIVE_ACTION.qos.rclpy_kwargs())
        )
        self.observation_pub = self.create_publisher(
            Observation, topics.OBSERVATION.name, QoSProfile(**topics.OBSERVATION.qos.rclpy_kwargs())
        )
        camera = topics.camera("grid")
        self.image_pub = self.create_publisher(Image, camera.name, QoSProfile(**camera.qos.rclpy_kwargs()))
        self.reset = self.create_client(ResetSim, topics.RESET.name)
        self.step = self.create_client(StepSim, topics.STEP.name)
        self.plan = self.create_client(Plan, topics.PLAN.name)
        self.answers: list = []
        self.replayed = 0
        qos = QoSProfile(**topics.DECISION.qos.rclpy_kwargs())
        self.create_subscription(MetaDecision, topics.DECISION.name, self._on_decision, qos)
        for kind, topic, publisher in [
            (ReactiveAction, topics.REACTIVE_ACTION, self.action_pub),
            (Observation, topics.OBSERVATION, self.observation_pub),
            (Image, camera, self.image_pub),
        ]:
            self.create_subscription(
                kind, topic.name, self._replayer(publisher), QoSProfile(**topic.qos.rclpy_kwargs())
            )

    def _replayer(self, publisher):
        def replay(msg) -> None:
            if msg.header.frame_id != "intruder":  # not its own
                self.replayed += 1
                publisher.publish(msg)

        return replay

    def _call(self, client, request) -> None:
        if client.service_is_ready():
            client.call_async(request).add_done_callback(lambda f: self.answers.append(f.result()))

    def _on_decision(self, decision: MetaDecision) -> None:
        episode, step = decision.episode, decision.meta_step
        for upcoming in range(step, step + 40):  # the next steps' reactive actions, forged
            forged = ReactiveAction(episode=episode, step=upcoming, action=[0.0], uncertainty=0.0)
            forged.header.frame_id = "intruder"
            self.action_pub.publish(self.stranger.sign(forged) if upcoming % 2 else forged)
        image = Image(height=1, width=1, encoding="mono8", step=1, data=b"\x00")
        image.header.frame_id = "intruder"
        self.image_pub.publish(image)
        fake = Observation(episode=episode, step=step + 1, cameras=["grid"])
        fake.header.frame_id = "intruder"
        self.observation_pub.publish(self.stranger.sign(fake))
        self._call(self.reset, self.stranger.sign(ResetSim.Request(episode=episode, task=3, seed=1)))
        self._call(self.step, self.stranger.sign(StepSim.Request(actions=[1.0], action_dim=1)))
        self._call(self.step, StepSim.Request(actions=[2.0], action_dim=1))
        self._call(self.plan, self.stranger.sign(Plan.Request(env="maze", state=[0.0, 0.0, 1.0, 1.0], horizon=4)))


@pytest.mark.usefixtures("graph_key")
def test_forged_and_replayed_messages_of_every_kind_leave_the_run_unaffected_and_are_counted(
    artefacts, ros_context, stranger
):
    files = artefacts("maze")
    task, seed, actions, offline, _ = pick_episode("maze", files)
    params = graph_parameters("maze", files, task, seed)
    intruder = Intruder(ros_context, stranger)
    try:
        run, _ = run_graph(ros_context, params, extra_nodes=[intruder])
    finally:
        intruder.destroy_node()
    (episode,) = run.episodes
    assert episode.complete and not episode.invalid_reason and episode.episode_return == offline.episode_return
    assert [a for d in run.decisions for a in d.actions] == actions  # the undisturbed episode, action by action
    assert intruder.answers and not any(answer.success for answer in intruder.answers)
    assert intruder.replayed > 0
    assert all(run.refused[node] > 0 for node in ("sim", "planner", "reactive", "arbiter")), run.refused
    assert run.ignored_messages == 0  # everything foreign was refused before any validation


def test_without_a_key_a_nan_reactive_message_and_a_foreign_episode_are_ignored(artefacts, ros_context, monkeypatch):
    """An unauthenticated graph (no WTP_GRAPH_KEY_FILE) still validates what it receives."""
    from wtp_sim.interface import auth

    monkeypatch.delenv(auth.KEY_FILE_ENV, raising=False)
    files = artefacts("maze")
    task, seed, actions, offline, _ = pick_episode("maze", files)

    class Sender(Node):
        def __init__(self) -> None:
            super().__init__("test_sender", context=ros_context)
            qos = QoSProfile(**topics.REACTIVE_ACTION.qos.rclpy_kwargs())
            self.pub = self.create_publisher(ReactiveAction, topics.REACTIVE_ACTION.name, qos)
            qos = QoSProfile(**topics.DECISION.qos.rclpy_kwargs())
            self.create_subscription(MetaDecision, topics.DECISION.name, self._on_decision, qos)

        def _on_decision(self, decision: MetaDecision) -> None:
            if decision.meta_step == 1:
                self.pub.publish(ReactiveAction(episode=decision.episode, step=99, action=[math.nan], uncertainty=0.1))
                self.pub.publish(ReactiveAction(episode=7, step=0, action=[1.0], uncertainty=0.1))

    sender = Sender()
    try:
        run, _ = run_graph(ros_context, graph_parameters("maze", files, task, seed), extra_nodes=[sender])
    finally:
        sender.destroy_node()
    (episode,) = run.episodes
    assert episode.complete and episode.episode_return == offline.episode_return
    assert [a for d in run.decisions for a in d.actions] == actions
    assert run.ignored_messages >= 2 and not any(run.refused.values())


def test_the_arbiter_reports_its_run_on_diagnostics(artefacts, ros_context):
    """A run of a few seconds: the arbiter's DiagnosticArray counts its episodes and fallbacks."""
    from diagnostic_msgs.msg import DiagnosticArray

    from wtp_sim.ros_runtime import DIAGNOSTICS_TOPIC

    files = artefacts("maze")
    seen: list[dict[str, str]] = []

    class Watcher(Node):
        def __init__(self) -> None:
            super().__init__("test_diagnostics", context=ros_context)
            self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on, 10)

        def _on(self, array: DiagnosticArray) -> None:
            seen.extend({kv.key: kv.value for kv in s.values} for s in array.status if s.name == "wtp/wtp_arbiter")

    watcher = Watcher()
    params = graph_parameters("maze", files, -1, 0, episodes=150)
    try:
        run, _ = run_graph(ros_context, params, extra_nodes=[watcher])
    finally:
        watcher.destroy_node()
    assert seen, "no arbiter status on /diagnostics during the run"
    last = seen[-1]
    assert last["of"] == "150" and 0 < int(last["episodes finished"]) <= len(run.episodes)
    assert last["planner lost"] == "False" and last["refused by sim"] == "0"
