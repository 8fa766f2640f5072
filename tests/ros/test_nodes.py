"""Each node alone, in-process: bad requests are refused with a message and the node keeps serving."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures("ros_ready")]

pytest.importorskip("rclpy", reason="rclpy is not importable: run via scripts/ros_env.sh")
pytest.importorskip("wtp_msgs.msg", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from ros_helpers import DISCOVERY_S, call, spin_until  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from wtp_msgs.msg import Observation, ReactiveAction, WorldState  # noqa: E402
from wtp_msgs.srv import Plan, ResetSim, StepSim  # noqa: E402
from wtp_planner import plan  # noqa: E402
from wtp_planner.planner_node import PlannerNode  # noqa: E402
from wtp_reactive import EnsembleNet, load_ensemble, save_ensemble  # noqa: E402
from wtp_reactive.reactive_node import ReactiveNode  # noqa: E402
from wtp_sim import EnvConfig, make_env  # noqa: E402
from wtp_sim.interface import messages, topics  # noqa: E402
from wtp_sim.ros_runtime import parameters_from  # noqa: E402
from wtp_sim.sim_node import SimNode  # noqa: E402


def qos(topic):
    return QoSProfile(**topic.qos.rclpy_kwargs())


@pytest.fixture
def graph(ros_context):
    """An executor with a client node; tests add the node under test. Everything is torn down."""
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = [Node("test_client", context=ros_context)]
    executor.add_node(nodes[0])

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    yield executor, nodes[0], add
    for node in reversed(nodes):
        node.destroy_node()
    executor.shutdown()


def step_request(*actions, observe=False):
    return StepSim.Request(actions=[float(a) for a in actions], action_dim=1, observe=observe)


def test_sim_refuses_bad_steps_and_leaves_the_state_unchanged(graph, ros_context):
    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"})))
    reset = client_node.create_client(ResetSim, topics.RESET.name)
    step = client_node.create_client(StepSim, topics.STEP.name)

    early = call(executor, step, step_request(0))
    assert not early.success and "reset first" in early.message

    refused = call(executor, reset, ResetSim.Request(episode=0, task=999, seed=0))
    assert not refused.success and "task must be an integer in [0, 19]" in refused.message

    started = call(executor, reset, ResetSim.Request(episode=7, task=2, seed=4))
    assert started.success and started.state.episode == 7 and started.state.task == 2 and started.state.step == 0
    for bad in ([4.0], [-1.0], [math.nan], [math.inf], [1.5], [1.0, 9.0]):
        answer = call(executor, step, step_request(*bad))
        assert not answer.success, bad
        assert "[0, 3]" in answer.message, answer.message
        assert list(answer.state.state) == list(started.state.state) and answer.state.step == 0 and answer.executed == 0
    empty = call(executor, step, step_request())
    assert not empty.success and "no action" in empty.message
    wrong_dim = call(executor, step, StepSim.Request(actions=[1.0, 2.0], action_dim=2))
    assert not wrong_dim.success and "action_dim 2" in wrong_dim.message
    forever = call(executor, step, StepSim.Request(actions=[1.0], action_dim=1, idle_ticks=2**32 - 1))
    assert not forever.success and "idle_ticks must be in [0, 100] (the time limit), got 4294967295" in forever.message
    assert forever.executed == 0 and forever.state.step == 0
    good = call(executor, step, step_request(1))
    assert good.success and good.state.step == 1 and good.state.reward == -1.0 and good.executed == 1

    env = make_env("maze")  # the whole plan to the goal in one request, then one step too many
    call(executor, reset, ResetSim.Request(episode=8, task=2, seed=4))
    env.reset(seed=4, options={"task": 2})
    actions = plan(env.world_model(), env.state, 100).actions
    whole = call(executor, step, step_request(*actions, 0, 0))  # two extra actions: execution stops at the goal
    assert (
        whole.success
        and whole.executed == len(actions)
        and [s.step for s in whole.states] == list(range(1, len(actions) + 1))
    )
    assert whole.state.terminated and whole.state.distance_to_goal == 0.0
    over = call(executor, step, step_request(0))
    assert not over.success and "episode 8 is over" in over.message and over.state.step == whole.state.step


def test_sim_publishes_the_observation_of_decision_states_only(graph, ros_context):
    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"})))
    observations, images, states = [], [], []
    client_node.create_subscription(Observation, topics.OBSERVATION.name, observations.append, qos(topics.OBSERVATION))
    client_node.create_subscription(Image, topics.camera("grid").name, images.append, qos(topics.camera("grid")))
    client_node.create_subscription(WorldState, topics.STATE.name, states.append, qos(topics.STATE))
    reset = client_node.create_client(ResetSim, topics.RESET.name)
    step = client_node.create_client(StepSim, topics.STEP.name)
    call(executor, reset, ResetSim.Request(episode=1, task=3, seed=2))
    call(executor, step, step_request(0, 1, 2))  # inside an option: states only
    call(executor, step, step_request(3, observe=True))  # the end of an option: a decision state
    assert spin_until(executor, lambda: len(states) == 5 and len(observations) == 2 and len(images) == 2)
    assert [o.step for o in observations] == [0, 4] and list(observations[0].cameras) == ["grid"]
    env = make_env("maze")
    env.reset(seed=2, options={"task": 3})
    for a in (0, 1, 2, 3):
        env.step(a)
    assert np.array_equal(messages.image_array(images[1]), env.observation())  # exact, through the wire
    assert (
        messages.stamp_ns(images[1].header)
        == messages.stamp_ns(observations[1].header)
        == messages.stamp_ns(states[-1].header)
    )


def test_a_late_state_subscriber_gets_the_states_made_before_it_joined_in_order(graph, ros_context):
    # The sim publishes WorldState only while someone subscribes (publishing costs 10-25 us a state);
    # what it made meanwhile must still reach a subscriber that joins later, as the topic's
    # transient-local history promises, and before the states that follow.
    executor, client_node, add = graph
    sim = add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"})))
    reset = client_node.create_client(ResetSim, topics.RESET.name)
    step = client_node.create_client(StepSim, topics.STEP.name)
    call(executor, reset, ResetSim.Request(episode=1, task=3, seed=2))
    call(executor, step, step_request(0, 1, 2))
    assert sim.state_pub.get_subscription_count() == 0
    states: list[WorldState] = []
    client_node.create_subscription(WorldState, topics.STATE.name, states.append, qos(topics.STATE))
    assert spin_until(executor, lambda: len(states) == 4), [s.step for s in states]
    call(executor, step, step_request(3))
    assert spin_until(executor, lambda: len(states) == 5)
    assert [(s.episode, s.step) for s in states] == [(1, i) for i in range(5)]


def test_sim_random_task_reset_follows_the_seed(graph, ros_context):
    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "doorkey"})))
    reset = client_node.create_client(ResetSim, topics.RESET.name)
    env = make_env("doorkey")
    for seed in (0, 1, 2):
        answer = call(executor, reset, ResetSim.Request(random_task=True, seed=seed))
        env.reset(seed=seed)
        assert answer.success and answer.state.task == env.task_index
        assert list(answer.state.state) == env.state_vector()


def test_planner_rejects_bad_requests_and_keeps_serving(graph, ros_context):
    executor, client_node, add = graph
    add(PlannerNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze", "max_horizon": 10})))
    client = client_node.create_client(Plan, topics.PLAN.name)
    env = make_env("maze")
    env.reset(seed=0, options={"task": 0, "variant": 0})
    good_state = env.state_vector()
    walls = env.tasks[0].walls
    wall = next((r, c) for r in range(1, 10) for c in range(1, 10) if walls[r][c])
    bad_requests = {
        "wrong length": (good_state[:-1], 4, "must have 4 entries"),
        "NaN": ([*good_state[:-1], math.nan], 4, "finite integer"),
        "out of range": ([99.0, *good_state[1:]], 4, "task must be in [0, 19]"),
        "inside a wall": ([0.0, 0.0, float(wall[0]), float(wall[1])], 4, "is a wall of task 0"),
        "horizon 0": (good_state, 0, "horizon must be in [1, 10]"),
        "horizon above max": (good_state, 11, "horizon must be in [1, 10]"),
    }
    for name, (state, horizon, expected) in bad_requests.items():
        answer = call(executor, client, Plan.Request(env="maze", state=state, horizon=horizon))
        assert not answer.success, name
        assert expected in answer.message, (name, answer.message)
        assert not answer.actions and answer.status == ""
    psychic = call(executor, client, Plan.Request(env="maze", state=good_state, horizon=4, model="psychic"))
    assert (
        not psychic.success and "model must be one of snapshot, predictive (or empty), got 'psychic'" in psychic.message
    )
    late = call(executor, client, Plan.Request(env="maze", state=good_state, horizon=4, delay=11))
    assert not late.success and "delay must be in [0, 10] ticks, got 11" in late.message
    other_env = call(executor, client, Plan.Request(env="boxpush", state=good_state, horizon=4))
    assert not other_env.success and "serves env 'maze'" in other_env.message

    answer = call(executor, client, Plan.Request(env="maze", state=good_state, horizon=4))
    assert answer.success and answer.status in ("goal", "horizon") and answer.action_dim == 1
    assert 0 < len(answer.actions) <= 4 and answer.nodes_expanded > 0
    assert answer.planning_time.sec * 10**9 + answer.planning_time.nanosec > 0
    expected = tuple(float(a) for a in plan(env.world_model(), env.state, 4).actions)
    assert tuple(answer.actions) == expected


def test_the_planner_plans_with_the_requested_model_of_the_movers(graph, ros_context):
    """A moving Maze: ``model`` predictive searches with the movers' schedule and ``delay`` d plans from the
    state after d ticks of standing still, as the offline bridge's planner does (``PlanCache.plan``)."""
    from wtp_meta.mdp import NoPlanCache

    executor, client_node, add = graph
    moving = {"env": "maze", "dynamics": "moving"}
    add(PlannerNode(context=ros_context, parameter_overrides=parameters_from(moving)))
    client = client_node.create_client(Plan, topics.PLAN.name)
    env = make_env("maze", EnvConfig(dynamics="moving"))
    offline = NoPlanCache()
    differs = False
    for task in range(6):
        env.reset(seed=task, options={"task": task, "variant": 0})
        for model, delay in (("snapshot", 0), ("predictive", 0), ("predictive", 3)):
            request = Plan.Request(env="maze", state=env.state_vector(), horizon=6, model=model, delay=delay)
            answer = call(executor, client, request)
            expected = offline.plan(env, 6, model, delay)
            assert answer.success and tuple(answer.actions) == tuple(float(a) for a in expected.actions), (task, model)
        differs |= offline.plan(env, 6, "predictive", 3).actions != offline.plan(env, 6, "snapshot", 0).actions
    assert differs  # the models do plan differently on some of these tasks


def maze_reactive_node(graph, ros_context, artefacts, ensemble_file=None):
    """A Maze reactive node under test, the actions it publishes, and publishers of its inputs.

    ``ensemble_file``: the model file the node loads (default: the Maze artefacts' ensemble).
    """
    executor, client_node, add = graph
    ensemble_file = ensemble_file or artefacts("maze").ensemble
    node = add(
        ReactiveNode(
            context=ros_context, parameter_overrides=parameters_from({"env": "maze", "ensemble": str(ensemble_file)})
        )
    )
    received: list[ReactiveAction] = []
    client_node.create_subscription(
        ReactiveAction, topics.REACTIVE_ACTION.name, received.append, qos(topics.REACTIVE_ACTION)
    )
    observation_pub = client_node.create_publisher(Observation, topics.OBSERVATION.name, qos(topics.OBSERVATION))
    camera_pub = client_node.create_publisher(Image, topics.camera("grid").name, qos(topics.camera("grid")))
    return executor, node, received, observation_pub, camera_pub


def with_random_priors(path: Path, out: Path, scale: float = 3.0, unit: bool = False) -> Path:
    """The ensemble at ``path`` given randomized prior functions (``EnsembleSpec.prior_scale``), written to ``out``.

    ``unit``: a unit-scaled prior (``prior_unit``) whose gains are set to distinct values, as a calibration would.
    """
    ensemble, metadata = load_ensemble(path)
    torch.manual_seed(0)
    net = EnsembleNet(dataclasses.replace(ensemble.spec, prior_scale=scale, prior_unit=unit))
    net.load_state_dict({**net.state_dict(), **ensemble.net.state_dict()})  # its own weights, a fresh prior
    if unit:
        net.get_buffer("prior_gain").copy_(torch.linspace(5.0, 50.0, net.spec.members).view(-1, 1, 1))
    save_ensemble(net, out, metadata)
    return out


@pytest.mark.parametrize("prior", [False, True, "unit"], ids=["paper", "random-priors", "unit-scaled-priors"])
def test_reactive_node_answers_each_observation_once_and_ignores_foreign_ones(
    graph, ros_context, artefacts, tmp_path, prior
):
    """Also with an ensemble of randomized prior functions (issue 22): the node runs what the file holds."""
    ensemble_file = artefacts("maze").ensemble
    if prior:
        ensemble_file = with_random_priors(ensemble_file, tmp_path / "prior.pt", unit=prior == "unit")
    executor, node, received, observation_pub, camera_pub = maze_reactive_node(
        graph, ros_context, artefacts, ensemble_file
    )
    env = make_env("maze")
    ensemble, _ = load_ensemble(ensemble_file)
    plain, _ = load_ensemble(artefacts("maze").ensemble)
    assert (ensemble.net.prior is not None) == bool(prior) and ensemble.spec.prior_unit == (prior == "unit")
    expected, differs = [], False
    env.reset(seed=3, options={"task": 4})
    for step, action in enumerate([0, 1, 2, 3]):
        if step:
            env.step(action)
        stamp = 1_000 + step
        image = messages.image(env.observation(), stamp, "grid")
        camera_pub.publish(messages.fill(Image(), image))
        observation_pub.publish(messages.fill(Observation(), messages.observation(2, env.steps, ["grid"], None, stamp)))
        output = ensemble.act(env.observation())
        expected.append((2, env.steps, output.action, output.uncertainty))
        differs |= output != plain.act(env.observation())
    assert differs == bool(prior)  # the prior changes what the ensemble says
    bad = messages.image(np.zeros((3, 5, 5), np.float32), 9_999, "grid")  # wrong shape: counted, ignored
    camera_pub.publish(messages.fill(Image(), bad))
    observation_pub.publish(messages.fill(Observation(), messages.observation(2, 99, ["grid"], None, 9_999)))
    assert spin_until(executor, lambda: len(received) >= len(expected) and node.ignored == 1)
    spin_until(executor, lambda: len(received) > len(expected), timeout_s=0.3)
    got = [(m.episode, m.step, int(m.action[0]), m.uncertainty) for m in received]
    assert got == [(e, s, a, u) for e, s, a, u in expected]


def start_continuous_nodes(graph, ros_context, env: str):
    """Sim and planner nodes for ``env``, clients for reset/step/plan, and the reset episode's start."""
    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": env})))
    add(PlannerNode(context=ros_context, parameter_overrides=parameters_from({"env": env})))
    clients = [
        client_node.create_client(kind, topic.name) for kind, topic in [(StepSim, topics.STEP), (Plan, topics.PLAN)]
    ]
    reset = client_node.create_client(ResetSim, topics.RESET.name)
    started = call(executor, reset, ResetSim.Request(episode=0, task=0, seed=0))
    return executor, clients[0], clients[1], started


def check_bad_actions_are_refused(executor, step, started, cases) -> None:
    for actions, dim, message in cases:
        answer = call(executor, step, StepSim.Request(actions=actions, action_dim=dim))
        assert not answer.success and message in answer.message, (actions, answer.message)
        assert list(answer.state.state) == list(started.state.state)


def test_navigation_nodes_refuse_bad_actions_and_positions(graph, ros_context):
    executor, step, planner, started = start_continuous_nodes(graph, ros_context, "navigation")
    check_bad_actions_are_refused(
        executor,
        step,
        started,
        [
            ([math.nan, 0.0], 2, "2 finite numbers"),
            ([math.inf, 0.0], 2, "2 finite numbers"),
            ([0.01], 1, "action_dim 1"),
            ([0.01, 0.0, 0.02], 2, "not a multiple of 2"),
        ],
    )
    moved = call(executor, step, StepSim.Request(actions=[0.5, -0.5], action_dim=2))  # clipped to the step bound
    assert moved.success and moved.executed == 1
    env = make_env("navigation")
    x0, y0, x1, y1 = env.tasks[0].boxes[0]
    for state, message in [
        ([0.0, 0.0, 1.5, 0.5], "outside the arena"),
        ([0.0, 0.0, (x0 + x1) / 2, (y0 + y1) / 2], "inside"),
    ]:
        answer = call(executor, planner, Plan.Request(env="navigation", state=state, horizon=5))
        assert not answer.success and message in answer.message, answer.message
    good = call(executor, planner, Plan.Request(env="navigation", state=list(moved.state.state), horizon=5))
    assert good.success and good.action_dim == 2 and len(good.actions) == 10


def test_fetch_nodes_refuse_bad_joint_actions_and_states_outside_the_limits(graph, ros_context):
    executor, step, planner, started = start_continuous_nodes(graph, ros_context, "fetch")
    check_bad_actions_are_refused(
        executor,
        step,
        started,
        [
            ([math.nan] + [0.0] * 6, 7, "7 finite numbers"),
            ([0.0] * 6 + [-math.inf], 7, "7 finite numbers"),
            ([0.01, 0.02], 2, "action_dim 2"),
            ([0.0] * 8, 7, "not a multiple of 7"),
        ],
    )
    start = list(started.state.state)
    beyond = [*start[:3], 2.5, *start[4:]]  # shoulder_lift (state entry 1 after task, variant) beyond 1.518 rad
    answer = call(executor, planner, Plan.Request(env="fetch", state=beyond, horizon=5))
    assert not answer.success and "outside the joint limits" in answer.message, answer.message
    good = call(executor, planner, Plan.Request(env="fetch", state=start, horizon=5))
    assert good.success and good.action_dim == 7 and len(good.actions) == 35
    moved = call(executor, step, StepSim.Request(actions=list(good.actions[:7]), action_dim=7))
    assert moved.success and list(moved.state.state) != start


def test_destroy_timer_leaves_nothing_behind_in_the_callback_group(ros_context):
    """destroy_timer (used by the arbiter) forgets the timer; rclpy alone would keep its weakref forever."""
    from wtp_sim.ros_coroutine import destroy_timer

    node = Node("timer_probe", context=ros_context)
    try:
        group = node.default_callback_group
        before = len(group.entities)
        for _ in range(200):
            destroy_timer(node, node.create_timer(10.0, lambda: None))
        assert len(group.entities) == before
        leaky = node.create_timer(10.0, lambda: None)
        node.destroy_timer(leaky)
        assert len(group.entities) == before + 1  # what destroy_timer alone leaves (rclpy 7.1.6)
    finally:
        node.destroy_node()


def test_sim_and_planner_answer_only_the_run_s_signed_requests_and_each_only_once(
    graph, ros_context, graph_key, stranger
):
    """Unsigned, wrongly keyed and replayed resets, steps and plan requests are refused and counted;
    the answers to the genuine ones are signed for them."""
    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"})))
    add(PlannerNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"})))
    reset = client_node.create_client(ResetSim, topics.RESET.name)
    step = client_node.create_client(StepSim, topics.STEP.name)
    planner = client_node.create_client(Plan, topics.PLAN.name)

    def answered(client, request, signer=graph_key):
        answer = call(executor, client, signer.sign(request) if signer is not None else request)
        return answer, graph_key.check(answer, None, answers=request.sequence)

    unsigned, check = answered(reset, ResetSim.Request(episode=0, task=1, seed=0), signer=None)
    assert not unsigned.success and "forged" in unsigned.message and check == ""  # the refusal is signed too
    guessed, _ = answered(reset, ResetSim.Request(episode=0, task=1, seed=0), signer=stranger)
    assert not guessed.success and "forged" in guessed.message
    genuine = graph_key.sign(ResetSim.Request(episode=0, task=1, seed=0))
    started = call(executor, reset, genuine)
    assert started.success and graph_key.check(started, None, answers=genuine.sequence) == ""
    replayed = call(executor, reset, genuine)  # the very same signed request again
    assert not replayed.success and "replayed" in replayed.message
    moved, check = answered(step, step_request(1))
    assert moved.success and check == "" and moved.state.step == 1 and moved.refused == 3
    stolen, _ = answered(step, step_request(1), signer=stranger)
    assert not stolen.success and stolen.refused == 4 and stolen.executed == 0
    assert answered(step, step_request(1))[0].state.step == 2  # the refused step did not run

    state = list(started.state.state)
    request = messages.fill(Plan.Request(), messages.plan_request("maze", state, 4))
    plan_answer, check = answered(planner, request)
    assert plan_answer.success and check == "" and plan_answer.refused == 0
    again = call(executor, planner, request)  # replayed
    forged, _ = answered(planner, messages.fill(Plan.Request(), messages.plan_request("maze", state, 4)), stranger)
    assert not again.success and "replayed" in again.message and not forged.success and forged.refused == 2


def test_reactive_node_acts_only_on_signed_observations_with_their_own_images(
    graph, ros_context, artefacts, graph_key, stranger
):
    """A forged or replayed Observation gets no action; an image whose digest the Observation does not
    list is refused even when it arrives first; every ReactiveAction is signed and counts the refusals."""
    executor, node, received, observation_pub, camera_pub = maze_reactive_node(graph, ros_context, artefacts)
    env = make_env("maze")
    ensemble, _ = load_ensemble(artefacts("maze").ensemble)
    env.reset(seed=3, options={"task": 4})
    stamp = 5_000
    genuine_image = messages.fill(Image(), messages.image(env.observation(), stamp, "grid"))
    other = make_env("maze")
    other.reset(seed=3, options={"task": 9})
    forged_image = messages.fill(Image(), messages.image(other.observation(), stamp, "grid"))
    digest = graph_key.digest(genuine_image)
    observation = graph_key.sign(
        messages.fill(Observation(), messages.observation(2, env.steps, ["grid"], None, stamp, digest))
    )
    camera_pub.publish(forged_image)  # first: it waits as a candidate, and is refused at assembly
    camera_pub.publish(genuine_image)
    observation_pub.publish(
        stranger.sign(messages.fill(Observation(), messages.observation(2, 0, ["grid"], None, stamp, digest)))
    )
    observation_pub.publish(observation)
    assert spin_until(executor, lambda: len(received) == 1)
    observation_pub.publish(observation)  # replayed
    camera_pub.publish(genuine_image)
    spin_until(executor, lambda: len(received) > 1, timeout_s=0.5)
    (action,) = received
    expected = ensemble.act(env.observation())
    assert (action.episode, action.step, int(action.action[0])) == (2, 0, expected.action)
    assert action.uncertainty == pytest.approx(expected.uncertainty, abs=1e-12)
    assert (
        graph_key.check(action, "reactive") == "" and action.refused == 2
    )  # the stranger's Observation, the forged image
    assert node.refused == 3  # and the replay, after the action went out


def test_parameters_are_read_only_and_a_set_is_refused_with_the_reason(graph, ros_context):
    """Nodes read their parameters once, so setting one later (what ``ros2 param set`` does, through
    the parameter service) is refused, naming the parameter."""
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, SetParameters

    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze", "noise": 0.1})))
    setter = client_node.create_client(SetParameters, "/wtp_sim/set_parameters")
    value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=5.0)  # also out of [0, 1]
    answer = call(executor, setter, SetParameters.Request(parameters=[ParameterMsg(name="noise", value=value)]))
    (result,) = answer.results
    assert not result.successful and "read-only" in result.reason and "noise" in result.reason
    describe = client_node.create_client(DescribeParameters, "/wtp_sim/describe_parameters")
    (noise,) = call(executor, describe, DescribeParameters.Request(names=["noise"])).descriptors
    assert noise.read_only and "[0, 1]" in noise.description


def test_every_serving_node_publishes_its_status_on_diagnostics(graph, ros_context, artefacts):
    """sim, planner and reactive each publish a DiagnosticArray at 1 Hz with the numbers an operator
    watches: requests, plan latency percentiles, refusals."""
    from diagnostic_msgs.msg import DiagnosticArray

    from wtp_sim.ros_runtime import DIAGNOSTICS_PERIOD_S, DIAGNOSTICS_TOPIC

    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"})))
    add(PlannerNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"})))
    files = artefacts("maze")
    add(
        ReactiveNode(
            context=ros_context, parameter_overrides=parameters_from({"env": "maze", "ensemble": str(files.ensemble)})
        )
    )
    statuses: dict[str, dict[str, str]] = {}

    def on_diagnostics(array: DiagnosticArray) -> None:
        for status in array.status:
            statuses[status.name] = {kv.key: kv.value for kv in status.values}

    client_node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 10)
    reset = client_node.create_client(ResetSim, topics.RESET.name)
    planner = client_node.create_client(Plan, topics.PLAN.name)
    started = call(executor, reset, ResetSim.Request(episode=0, task=1, seed=0))
    request = messages.fill(Plan.Request(), messages.plan_request("maze", list(started.state.state), 4))
    for _ in range(3):
        assert call(executor, planner, request).success
    assert not call(executor, planner, messages.fill(Plan.Request(), messages.plan_request("maze", [1.0], 4))).success
    wanted = {"wtp/wtp_sim", "wtp/wtp_planner", "wtp/wtp_reactive"}
    assert spin_until(
        executor,
        lambda: wanted <= set(statuses) and statuses["wtp/wtp_planner"].get("plans") == "3",
        timeout_s=3 * DIAGNOSTICS_PERIOD_S + 2,
    ), statuses
    assert statuses["wtp/wtp_sim"]["requests accepted"] == "1" and statuses["wtp/wtp_sim"]["episode"] == "0"
    planner_status = statuses["wtp/wtp_planner"]
    assert float(planner_status["plan latency p95 ms"]) >= float(planner_status["plan latency p50 ms"]) > 0
    assert planner_status["bad requests refused"] == "1" and planner_status["refused as forged or replayed"] == "none"
    assert statuses["wtp/wtp_reactive"]["actions published"] == "1"  # the reset's observation


@pytest.mark.parametrize("role", ["sim", "planner", "reactive"])
def test_managed_nodes_go_through_their_lifecycle_and_serve_only_while_active(graph, ros_context, artefacts, role):
    """configure / activate / deactivate / cleanup through the lifecycle services, as ``ros2 lifecycle
    set`` drives them: the node's service or topic exists only while it is active."""
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    executor, client_node, add = graph
    files = artefacts("maze")
    kinds = {
        "sim": (SimNode, {}, "wtp_sim", lambda: client_node.count_publishers(topics.OBSERVATION.name)),
        "planner": (PlannerNode, {}, "wtp_planner", lambda: int(planner.service_is_ready())),
        "reactive": (
            ReactiveNode,
            {"ensemble": str(files.ensemble)},
            "wtp_reactive",
            lambda: client_node.count_publishers(topics.REACTIVE_ACTION.name),
        ),
    }
    cls, extra, name, serving = kinds[role]
    planner = client_node.create_client(Plan, topics.PLAN.name)
    node = add(
        cls(context=ros_context, parameter_overrides=parameters_from({"env": "maze", "autostart": False, **extra}))
    )
    change = client_node.create_client(ChangeState, f"/{name}/change_state")
    get = client_node.create_client(GetState, f"/{name}/get_state")

    def state() -> int:
        return call(executor, get, GetState.Request()).current_state.id

    def transition(kind: int) -> bool:
        request = ChangeState.Request()
        request.transition.id = kind
        return call(executor, change, request).success

    assert state() == State.PRIMARY_STATE_UNCONFIGURED and not spin_until(executor, lambda: serving() > 0, 0.3)
    assert transition(Transition.TRANSITION_CONFIGURE) and state() == State.PRIMARY_STATE_INACTIVE
    assert not spin_until(executor, lambda: serving() > 0, 0.3)  # configured, not serving
    # A transition not valid in this state (a second configure) is refused by the guarded service
    # callback instead of raising out of the executor (rclpy 7.1.6), called here as the executor would.
    (guarded,) = [srv for srv in node.services if srv.srv_name.endswith("/change_state")]
    request = ChangeState.Request()
    request.transition.id = Transition.TRANSITION_CONFIGURE
    assert not guarded.callback(request, ChangeState.Response()).success
    assert state() == State.PRIMARY_STATE_INACTIVE
    assert transition(Transition.TRANSITION_ACTIVATE) and state() == State.PRIMARY_STATE_ACTIVE
    assert spin_until(executor, lambda: serving() > 0, DISCOVERY_S)
    assert transition(Transition.TRANSITION_DEACTIVATE) and state() == State.PRIMARY_STATE_INACTIVE
    assert spin_until(executor, lambda: serving() == 0, DISCOVERY_S)
    assert transition(Transition.TRANSITION_CLEANUP) and state() == State.PRIMARY_STATE_UNCONFIGURED
    assert transition(Transition.TRANSITION_CONFIGURE) and transition(Transition.TRANSITION_ACTIVATE)
    assert spin_until(executor, lambda: serving() > 0, DISCOVERY_S)  # and back


def test_a_managed_node_whose_configure_fails_stays_unconfigured_and_says_why(graph, ros_context, tmp_path):
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    executor, client_node, add = graph
    missing = tmp_path / "missing.pt"
    node = add(
        ReactiveNode(
            context=ros_context,
            parameter_overrides=parameters_from({"env": "maze", "ensemble": str(missing), "autostart": False}),
        )
    )
    request = ChangeState.Request()
    request.transition.id = Transition.TRANSITION_CONFIGURE
    assert not call(executor, client_node.create_client(ChangeState, "/wtp_reactive/change_state"), request).success
    got = call(executor, client_node.create_client(GetState, "/wtp_reactive/get_state"), GetState.Request())
    assert got.current_state.id == State.PRIMARY_STATE_UNCONFIGURED and str(missing) in str(node.failure)
