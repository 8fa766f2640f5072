"""Each node alone, in-process: bad requests are refused with a message and the node keeps serving."""

from __future__ import annotations

import math

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures("ros_ready")]

pytest.importorskip("rclpy", reason="rclpy is not importable: run via scripts/ros_env.sh")
pytest.importorskip("wtp_msgs.msg", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from ros_helpers import call, spin_until  # noqa: E402

from wtp_meta.arbiter_node import parameters_from  # noqa: E402
from wtp_msgs.msg import ReactiveAction, WorldState  # noqa: E402
from wtp_msgs.srv import Plan, ResetSim, StepSim  # noqa: E402
from wtp_planner import plan  # noqa: E402
from wtp_planner.planner_node import PLAN_SERVICE, PlannerNode  # noqa: E402
from wtp_reactive import load_ensemble  # noqa: E402
from wtp_reactive.reactive_node import ACTION_QOS, ACTION_TOPIC, ReactiveNode  # noqa: E402
from wtp_sim import make_env  # noqa: E402
from wtp_sim.sim_node import RESET_SERVICE, STATE_QOS, STATE_TOPIC, STEP_SERVICE, SimNode  # noqa: E402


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


def test_sim_refuses_bad_steps_and_leaves_the_state_unchanged(graph, ros_context):
    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"})))
    reset = client_node.create_client(ResetSim, RESET_SERVICE)
    step = client_node.create_client(StepSim, STEP_SERVICE)

    early = call(executor, step, StepSim.Request(action=[0.0]))
    assert not early.success and "reset first" in early.message

    refused = call(executor, reset, ResetSim.Request(episode=0, task=999, seed=0))
    assert not refused.success and "task must be an integer in [0, 19]" in refused.message

    started = call(executor, reset, ResetSim.Request(episode=7, task=2, seed=4))
    assert started.success and started.state.episode == 7 and started.state.task == 2 and started.state.step == 0
    for bad in ([4.0], [-1.0], [math.nan], [1.5], [], [1.0, 2.0]):
        answer = call(executor, step, StepSim.Request(action=bad))
        assert not answer.success, bad
        assert "[0, 3]" in answer.message, answer.message
        assert list(answer.state.state) == list(started.state.state) and answer.state.step == 0
    good = call(executor, step, StepSim.Request(action=[1.0]))
    assert good.success and good.state.step == 1 and good.state.reward == -1.0

    env = make_env("maze")  # walk to the goal, then one step too many
    call(executor, reset, ResetSim.Request(episode=8, task=2, seed=4))
    env.reset(seed=4, options={"task": 2})
    for action in plan(env.world_model(), env.state, 100).actions:
        last = call(executor, step, StepSim.Request(action=[float(action)]))
    assert last.success and last.state.terminated and last.state.distance_to_goal == 0.0
    over = call(executor, step, StepSim.Request(action=[0.0]))
    assert not over.success and "episode 8 is over" in over.message and over.state.step == last.state.step


def test_sim_random_task_reset_follows_the_seed(graph, ros_context):
    executor, client_node, add = graph
    add(SimNode(context=ros_context, parameter_overrides=parameters_from({"env": "doorkey"})))
    reset = client_node.create_client(ResetSim, RESET_SERVICE)
    env = make_env("doorkey")
    for seed in (0, 1, 2):
        answer = call(executor, reset, ResetSim.Request(random_task=True, seed=seed))
        env.reset(seed=seed)
        assert answer.success and answer.state.task == env.task_index
        assert list(answer.state.state) == env.state_vector()


def test_planner_rejects_bad_requests_and_keeps_serving(graph, ros_context):
    executor, client_node, add = graph
    add(PlannerNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze", "max_horizon": 10})))
    client = client_node.create_client(Plan, PLAN_SERVICE)
    env = make_env("maze")
    env.reset(seed=0, options={"task": 0, "variant": 0})
    good_state = env.state_vector()
    bad_requests = {
        "wrong length": (good_state[:-1], 4, "must have 4 entries"),
        "NaN": ([*good_state[:-1], math.nan], 4, "finite integer"),
        "out of range": ([99.0, *good_state[1:]], 4, "task must be in [0, 19]"),
        "horizon 0": (good_state, 0, "horizon must be in [1, 10]"),
        "horizon above max": (good_state, 11, "horizon must be in [1, 10]"),
    }
    for name, (state, horizon, expected) in bad_requests.items():
        answer = call(executor, client, Plan.Request(env="maze", state=state, horizon=horizon))
        assert not answer.success, name
        assert expected in answer.message, (name, answer.message)
        assert not answer.actions and answer.status == ""
    other_env = call(executor, client, Plan.Request(env="boxpush", state=good_state, horizon=4))
    assert not other_env.success and "serves env 'maze'" in other_env.message

    answer = call(executor, client, Plan.Request(env="maze", state=good_state, horizon=4))
    assert answer.success and answer.status in ("goal", "horizon") and answer.action_dim == 1
    assert 0 < len(answer.actions) <= 4 and answer.nodes_expanded > 0
    assert answer.planning_time.sec * 10**9 + answer.planning_time.nanosec > 0
    expected = tuple(float(a) for a in plan(env.world_model(), env.state, 4).actions)
    assert tuple(answer.actions) == expected


def test_reactive_node_publishes_the_ensemble_output_for_each_state(graph, ros_context, artefacts):
    executor, client_node, add = graph
    files = artefacts("maze")
    params = {"env": "maze", "ensemble": str(files.ensemble)}
    add(ReactiveNode(context=ros_context, parameter_overrides=parameters_from(params)))
    received: list[ReactiveAction] = []
    client_node.create_subscription(ReactiveAction, ACTION_TOPIC, received.append, ACTION_QOS)
    publisher = client_node.create_publisher(WorldState, STATE_TOPIC, STATE_QOS)
    env = make_env("maze")
    ensemble, _ = load_ensemble(files.ensemble)
    expected = []
    env.reset(seed=3, options={"task": 4})
    for step, action in enumerate([0, 1, 2, 3]):
        if step:
            env.step(action)
        publisher.publish(WorldState(env="maze", episode=2, step=env.steps, state=env.state_vector()))
        expected.append((2, env.steps, *ensemble.act(env.observation())))
    publisher.publish(WorldState(env="maze", episode=2, step=99, state=[1.0]))  # undecodable: ignored
    assert spin_until(executor, lambda: len(received) >= len(expected))
    spin_until(executor, lambda: len(received) > len(expected), timeout_s=0.3)
    got = [(m.episode, m.step, int(m.action[0]), m.uncertainty) for m in received]
    assert got == [(e, s, a, u) for e, s, a, u in expected]
