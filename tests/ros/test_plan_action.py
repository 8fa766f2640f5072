"""The planner's /wtp/plan_action: the service's plan, feedback while searching, cancel, preemption, refusals."""

from __future__ import annotations

import time

import pytest

pytest.importorskip("rclpy", reason="rclpy is not importable: run via scripts/ros_env.sh")
pytest.importorskip("wtp_msgs.action", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")

from action_msgs.msg import GoalStatus  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from ros_helpers import DISCOVERY_S, call, spin_until  # noqa: E402

import wtp_planner.planner_node as planner_node  # noqa: E402
from wtp_msgs.action import Plan as PlanAction  # noqa: E402
from wtp_msgs.srv import Plan as PlanService  # noqa: E402
from wtp_planner.astar import Plan, PlanStatus  # noqa: E402
from wtp_planner.planner_node import PlannerNode  # noqa: E402
from wtp_sim import make_env  # noqa: E402
from wtp_sim.interface import topics
from wtp_sim.ros_runtime import parameters_from  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture
def planner(ros_context):
    """An executor with a maze planner node and a client node holding an action client and a service client."""
    executor = SingleThreadedExecutor(context=ros_context)
    node = PlannerNode(context=ros_context, parameter_overrides=parameters_from({"env": "maze"}))
    client_node = Node("test_action_client", context=ros_context)
    for n in (node, client_node):
        executor.add_node(n)
    action = ActionClient(client_node, PlanAction, topics.PLAN_ACTION.name)
    service = client_node.create_client(PlanService, topics.PLAN.name)
    assert spin_until(executor, action.server_is_ready, DISCOVERY_S), "the action server is not up"
    yield executor, action, service
    action.destroy()
    for n in (client_node, node):
        n.destroy_node()
    executor.shutdown()


def maze_goal() -> PlanAction.Goal:
    env = make_env("maze")
    env.reset(seed=0, options={"task": 1, "variant": 0})
    return PlanAction.Goal(env="maze", state=env.state_vector(), horizon=8)


def send(executor, action, goal, feedback=None):
    future = action.send_goal_async(goal, feedback_callback=feedback)
    executor.spin_until_future_complete(future, timeout_sec=10)
    handle = future.result()
    assert handle is not None and handle.accepted
    return handle


def result_of(executor, handle, timeout_s: float = 20.0):
    future = handle.get_result_async()
    executor.spin_until_future_complete(future, timeout_sec=timeout_s)
    assert future.done(), "no result"
    return future.result()


def test_a_goal_gets_the_plan_the_service_gives(planner):
    executor, action, service = planner
    goal = maze_goal()
    answer = call(executor, service, PlanService.Request(env=goal.env, state=goal.state, horizon=goal.horizon))
    done = result_of(executor, send(executor, action, goal))
    assert done.status == GoalStatus.STATUS_SUCCEEDED
    assert done.result.success and list(done.result.actions) == list(answer.actions)
    assert done.result.status == answer.status and done.result.nodes_expanded == answer.nodes_expanded


def test_a_goal_the_service_would_refuse_is_aborted_with_the_same_message(planner):
    executor, action, service = planner
    goal = maze_goal()
    goal.horizon = 0
    done = result_of(executor, send(executor, action, goal))
    answer = call(executor, service, PlanService.Request(env="maze", state=goal.state, horizon=0))
    assert done.status == GoalStatus.STATUS_ABORTED and not done.result.success
    assert done.result.message == answer.message and "horizon must be in [1, " in answer.message


def slow_search(*_args, **_kwargs):
    """A stand-in search of about 3 s that yields after every 2 ms of work (as the real one does)."""
    expanded = 0
    end = time.perf_counter() + 3.0
    while time.perf_counter() < end:
        stop = time.perf_counter() + 0.002
        while time.perf_counter() < stop:
            pass
        expanded += 1
        yield expanded
    return Plan((), PlanStatus.FAILED, 8, expanded, expanded, 3.0)


def test_a_long_search_sends_feedback_and_ends_soon_after_a_cancel(planner, monkeypatch):
    monkeypatch.setattr(planner_node, "plan_from_in_slices", slow_search)
    executor, action, _ = planner
    feedback = []
    handle = send(executor, action, maze_goal(), feedback=feedback.append)
    spin_until(executor, lambda: len(feedback) >= 3, timeout_s=5)
    assert len(feedback) >= 3 and feedback[-1].feedback.nodes_expanded > 0
    asked = time.perf_counter()
    cancel = handle.cancel_goal_async()
    executor.spin_until_future_complete(cancel, timeout_sec=5)
    done = result_of(executor, handle)
    waited = time.perf_counter() - asked
    assert done.status == GoalStatus.STATUS_CANCELED and "cancelled after" in done.result.message
    assert waited < 1.5, f"the cancel took {waited:.2f} s of a 3 s search"  # measured 15-40 ms (docs/ros_action.md)


def test_a_newer_goal_preempts_the_one_still_searching(planner, monkeypatch):
    executor, action, _ = planner
    monkeypatch.setattr(planner_node, "plan_from_in_slices", slow_search)
    first = send(executor, action, maze_goal())
    spin_until(executor, lambda: False, timeout_s=0.2)
    second = send(executor, action, maze_goal())
    done = result_of(executor, first, timeout_s=5)
    assert done.status == GoalStatus.STATUS_ABORTED and "preempted by a newer goal" in done.result.message
    cancel = second.cancel_goal_async()
    executor.spin_until_future_complete(cancel, timeout_sec=5)
    assert result_of(executor, second).status == GoalStatus.STATUS_CANCELED


def lost_planners_client(planner):
    """The arbiter's PlannerClient on the fixture's client node, with the planner marked lost."""
    from wtp_meta.arbiter.node_status import ArbiterStatus
    from wtp_meta.planner_client_node import PlannerClient
    from wtp_sim.interface.auth import Authenticator

    executor, action, _ = planner
    node = next(n for n in executor.get_nodes() if n.get_name() == "test_action_client")
    status = ArbiterStatus(1, node.get_logger())
    client = PlannerClient(
        node, Authenticator(None), status, make_env("maze").decode_actions, lambda *a: None, (10.0, 10.0)
    )
    status.planner_gone("marked lost by the test")
    return executor, client, status


@pytest.mark.parametrize("search", ["finishes", "is cancelled"])
def test_a_late_result_brings_a_lost_planner_back_only_if_its_search_finished(planner, monkeypatch, search):
    """A goal given up on (its time ran out) whose search still finished shows the planner serves, so the
    planner counts as back; one the planner ended because it was cancelled does not (a planner too slow for
    plan_timeout stays lost)."""
    if search == "is cancelled":
        monkeypatch.setattr(planner_node, "plan_from_in_slices", slow_search)
    executor, client, status = lost_planners_client(planner)
    goal_state = maze_goal()
    client.start("maze", list(goal_state.state), goal_state.horizon)
    goal = client._goal
    assert spin_until(executor, lambda: goal.handle is not None, timeout_s=10), "the goal was not accepted"
    if search == "finishes":
        goal.abandoned = True  # given up on, and its cancel came too late: the search finishes
    else:
        goal.abandon()  # given up on and cancelled while the search runs
    spin_until(executor, lambda: not status.planner_lost, timeout_s=3)
    assert status.planner_lost == (search == "is cancelled")
    assert not goal.result.done()  # a late result is never used as the goal's outcome
