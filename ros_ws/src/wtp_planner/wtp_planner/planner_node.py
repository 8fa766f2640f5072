"""ROS 2 node ``planner_node``: the depth-limited planner as the ``/wtp/plan`` service and the
``/wtp/plan_action`` action.

A request's ``state`` is a WorldState state vector ``[task, variant, *state]``, decoded and checked
with ``TaskEnv.decode_state_vector`` (a vector that is not a valid state of the env, e.g. an agent
inside a wall, is refused); the plan comes from :func:`wtp_planner.plan_from` on the env's planning
problem and travels as env actions, flattened with the env's ``action_dim``.

Parameters: :class:`wtp_planner.node_config.PlannerNodeConfig` (``env``, ``dynamics``,
``max_horizon``, ``max_expansions``). In a moving world the state vector carries the movers, and the
request's ``model`` says how the planner sees them (:mod:`wtp_sim.moving`): ``snapshot`` (or empty),
frozen where they are; ``predictive``, their schedule known. A ``delay`` of d ticks plans from the
state after the agent stood still d ticks (predictive blocking planning: ``MetaConfig.planning_delay``).

Every request is answered and the node keeps serving. ``success=false`` with a message for a
state of the wrong length, a NaN or out-of-range entry, an invalid state, another env, a horizon
of 0 or above ``max_horizon``, an unknown model or a delay above ``max_horizon``; also (with ``status`` "failed") for a search that found no action.
``planning_time`` is the server's steady-clock time for decoding the state and searching.
Requests and answers are authenticated (:mod:`wtp_sim.interface.auth`): a forged or replayed request is
refused (``success=false``, "refused: ..."), and every answer carries the count of refused ones.

The action (``wtp_msgs/action/Plan``: the service's request as the goal, its answer as the
result) searches in slices of about 5 ms, giving the executor a turn between them
(``YieldToExecutor``; docs/ros_action.md): feedback (nodes expanded, elapsed time) about every
50 ms; a cancel request is accepted and ends the goal CANCELED at the next slice; a newer goal
preempts (aborts) the one still searching. A goal the service would refuse is aborted with the
same message. The arbiter sends goals for asynchronous planning (:mod:`wtp_meta.planner_client_node`).
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.action import ActionServer, CancelResponse

from wtp_msgs.action import Plan as PlanAction
from wtp_msgs.srv import Plan as PlanSrv
from wtp_planner import PlannerConfig, PlannerInputError, finish, plan_from_in_slices
from wtp_planner.astar import Plan as SearchResult
from wtp_planner.node_config import PlannerNodeConfig
from wtp_sim import PLANNER_MODELS, EnvConfig, make_env
from wtp_sim.base import TaskEnv
from wtp_sim.interface import auth, messages, options, topics
from wtp_sim.interface.records import PlanOutcome
from wtp_sim.ros_coroutine import YieldToExecutor
from wtp_sim.ros_runtime import ManagedNode, percentiles, publish_diagnostics, run_node

SLICE_S = 0.005
"""Longest stretch of an action goal's search between two turns of the executor (seconds)."""
SLICE_EXPANSIONS = 32
"""Expansions between two looks at the clock during an action goal's search."""
FEEDBACK_PERIOD_S = 0.05
"""Seconds between two feedback messages of an action goal."""
RESULT_TIMEOUT_S = 10
"""Seconds a finished goal's result is kept for its client (rclpy's default keeps it 900 s)."""


class _RefusedError(Exception):
    """A plan request that is not searched; the message says why."""


class PlannerNode(ManagedNode):
    """The planner adapter, a managed node (``wtp_sim.ros_runtime.ManagedNode``: configure makes the
    env's planning problem and reads the key, activate offers ``/wtp/plan``); ``**kwargs`` go to
    ``rclpy.node.Node`` (context, parameter_overrides)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_planner", **kwargs)
        self.config = options.declare_parameters(self, PlannerNodeConfig, ParameterDescriptor)
        self.auth = auth.Authenticator(None)  # the run's, once configured
        self.env: TaskEnv | None = None
        self.max_horizon = 0
        self.planner = PlannerConfig(max_expansions=self.config.max_expansions)
        self.latencies_ms: deque[float] = deque(maxlen=1000)
        """Server-side planning time of the last 1,000 searches (ms)."""
        self.bad_requests = 0
        publish_diagnostics(self, self._status)

    def configure(self) -> None:
        self.auth = auth.node_authenticator(self.get_logger())
        self.env = make_env(self.config.env, EnvConfig(dynamics=self.config.dynamics))
        self.max_horizon = self.config.max_horizon or self.env.max_steps

    def release(self) -> None:
        self.env = None

    def open_interface(self) -> list:
        self.get_logger().info(f"planning for {self.config.env} (horizon 1..{self.max_horizon})")
        self._searching: Any = None  # the action goal being searched (a newer one preempts it)
        action = ActionServer(
            self,
            PlanAction,
            topics.PLAN_ACTION.name,
            execute_callback=self._execute_goal,
            cancel_callback=lambda _goal: CancelResponse.ACCEPT,
            handle_accepted_callback=self._accepted,
            result_timeout=RESULT_TIMEOUT_S,
        )
        return [self.create_service(PlanSrv, topics.PLAN.name, self._plan), action]

    def _env(self) -> TaskEnv:
        assert self.env is not None, "the planner serves only once configured"
        return self.env

    def _plan(self, request: PlanSrv.Request, response: PlanSrv.Response) -> PlanSrv.Response:
        """Answer a plan request (authenticated: a forged or replayed one is refused, and counted)."""
        reason = self.auth.check(request, "plan")
        response = self._refuse(response, f"refused: a {reason} request") if reason else self._search(request, response)
        response.refused = self.auth.refused_total
        return self.auth.sign(response, sequence=request.sequence)

    def _status(self) -> tuple[int, str, dict]:
        p50, p95 = percentiles(self.latencies_ms, 50, 95)
        values = {
            "plans": len(self.latencies_ms),
            "plan latency p50 ms": f"{p50:.3f}",
            "plan latency p95 ms": f"{p95:.3f}",
            "bad requests refused": self.bad_requests,
            "refused as forged or replayed": self.auth.summary(),
        }
        if not self.active:
            return 0, "inactive" if self.env is not None else "unconfigured", values
        return (1 if self.auth.refused_total else 0), f"planning for {self.config.env}", values

    def _search(self, request: PlanSrv.Request, response: PlanSrv.Response) -> PlanSrv.Response:
        t0 = time.perf_counter_ns()
        try:
            result = finish(self._slices(request, 0))
        except _RefusedError as exc:
            return self._refuse(response, str(exc))
        return self._answer(response, result, max(time.perf_counter_ns() - t0, 1) * 1e-9)

    def _slices(self, request: Any, slice_expansions: int) -> Any:
        """The checked request's search as a sliced generator (``plan_from_in_slices``); _RefusedError says why not."""
        env = self._env()
        if request.env and request.env != env.name:
            raise _RefusedError(f"this planner serves env {env.name!r}, not {request.env!r}")
        if not 1 <= request.horizon <= self.max_horizon:
            raise _RefusedError(f"horizon must be in [1, {self.max_horizon}], got {request.horizon}")
        model = request.model or "snapshot"
        if model not in PLANNER_MODELS:
            raise _RefusedError(f"model must be one of {', '.join(PLANNER_MODELS)} (or empty), got {model!r}")
        if request.delay > self.max_horizon:
            raise _RefusedError(f"delay must be in [0, {self.max_horizon}] ticks, got {request.delay}")
        try:
            task, variant, state = env.decode_state_vector(request.state)
        except ValueError as exc:
            raise _RefusedError(str(exc)) from None
        if request.delay:  # predictive blocking planning: the plan starts after the agent stood still so long
            state = env.idle_state(task, variant, state, int(request.delay))
        return self._safely(
            plan_from_in_slices(env, task, variant, state, int(request.horizon), self.planner, model, slice_expansions),
            request,
        )

    def _safely(self, search: Any, request: Any) -> Any:
        """``search``, its errors turned into _RefusedError (a server answers and keeps serving, whatever the request)."""
        try:
            return (yield from search)
        except (ValueError, PlannerInputError) as exc:
            raise _RefusedError(str(exc)) from None
        except Exception as exc:
            self.get_logger().error(f"planning failed on state {list(request.state)}: {exc!r}")
            raise _RefusedError(f"internal planner error: {type(exc).__name__}: {exc}") from None

    def _answer(self, response: Any, result: SearchResult, elapsed_s: float) -> Any:
        self.latencies_ms.append(1e3 * elapsed_s)
        outcome = PlanOutcome(
            actions=result.actions,
            planning_time_s=elapsed_s,
            nodes_expanded=result.nodes_expanded,
            reaches_goal=result.reaches_goal,
            status=result.status.value,
            message="" if result.success else "no action improves on the start state",
        )
        return messages.fill(response, messages.plan_response(outcome, self._env().action_dim))

    # -- the action ------------------------------------------------------------------------------

    def _accepted(self, goal: Any) -> None:
        self._searching = goal  # the goal searched before it sees it is no longer the newest: it aborts
        goal.execute()

    async def _execute_goal(self, goal: Any) -> PlanAction.Result:
        """Search one goal in slices (module docstring); its result, signed like a service answer."""
        request, result = goal.request, PlanAction.Result()
        reason = self.auth.check(request, "plan")
        t0 = time.perf_counter()
        try:
            if reason:
                raise _RefusedError(f"refused: a {reason} request")
            search = self._slices(request, SLICE_EXPANSIONS)
            turn = feedback = t0
            while True:
                try:
                    nodes = next(search)
                except StopIteration as stop:
                    self._answer(result, stop.value, max(time.perf_counter() - t0, 1e-9))
                    goal.succeed()
                    break
                now = time.perf_counter()
                if now - feedback >= FEEDBACK_PERIOD_S:
                    feedback = now
                    fields = {"nodes_expanded": nodes, "elapsed": messages.duration(now - t0)}
                    goal.publish_feedback(messages.fill(PlanAction.Feedback(), fields))
                if now - turn >= SLICE_S:
                    await YieldToExecutor(self.executor)
                    turn = time.perf_counter()
                    if goal.is_cancel_requested or self._searching is not goal:
                        cancelled = goal.is_cancel_requested
                        if cancelled:
                            goal.canceled()
                        else:
                            goal.abort()
                        self._refuse(
                            result, f"{'cancelled' if cancelled else 'preempted by a newer goal'} after {nodes} nodes"
                        )
                        break
        except _RefusedError as exc:
            self._refuse(result, str(exc))
            goal.abort()
        result.refused = self.auth.refused_total
        return self.auth.sign(result, sequence=request.sequence)

    def _refuse(self, response: PlanSrv.Response, message: str) -> PlanSrv.Response:
        self.bad_requests += not message.startswith("refused: a ")  # forged/replayed ones are counted by auth
        outcome = PlanOutcome((), 0.0, searched=False, message=message)
        return messages.fill(response, messages.plan_response(outcome, self._env().action_dim))


def main(args: list[str] | None = None) -> int:
    """Spin the node until SIGINT or SIGTERM (``wtp_sim.ros_runtime.run_node``: 2 for a bad parameter)."""
    return run_node("wtp_planner", PlannerNode, (ValueError,), args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
