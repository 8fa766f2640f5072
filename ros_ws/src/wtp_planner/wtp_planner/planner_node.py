"""ROS 2 node ``planner_node``: the depth-limited planner as the ``/wtp/plan`` service.

A request's ``state`` is a WorldState state vector ``[task, variant, *state]``, decoded and checked
with ``TaskEnv.decode_state_vector`` (a vector that is not a valid state of the env, e.g. an agent
inside a wall, is refused); the plan comes from :func:`wtp_planner.plan_from` on the env's planning
problem and travels as env actions, flattened with the env's ``action_dim``.

Parameters: :class:`wtp_planner.node_config.PlannerNodeConfig` (``env``, ``max_horizon``,
``max_expansions``).

Every request is answered and the node keeps serving. ``success=false`` with a message for a
state of the wrong length, a NaN or out-of-range entry, an invalid state, another env, a horizon
of 0 or above ``max_horizon``; also (with ``status`` "failed") for a search that found no action.
``planning_time`` is the server's steady-clock time for decoding the state and searching.
Requests and answers are authenticated (:mod:`wtp_sim.auth`): a forged or replayed request is
refused (``success=false``, "refused: ..."), and every answer carries the count of refused ones.
"""

from __future__ import annotations

import sys
import time
from collections import deque

from rcl_interfaces.msg import ParameterDescriptor

from wtp_msgs.srv import Plan as PlanSrv
from wtp_planner import PlannerConfig, PlannerInputError, plan_from
from wtp_planner.node_config import PlannerNodeConfig
from wtp_sim import auth, make_env, messages, options, topics
from wtp_sim.base import TaskEnv
from wtp_sim.records import PlanOutcome
from wtp_sim.ros_runtime import ManagedNode, percentiles, publish_diagnostics, run_node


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
        self.env = make_env(self.config.env)
        self.max_horizon = self.config.max_horizon or self.env.max_steps

    def release(self) -> None:
        self.env = None

    def open_interface(self) -> list:
        self.get_logger().info(f"planning for {self.config.env} (horizon 1..{self.max_horizon})")
        return [self.create_service(PlanSrv, topics.PLAN.name, self._plan)]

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
        env = self._env()
        dim = env.action_dim
        if request.env and request.env != env.name:
            return self._refuse(response, f"this planner serves env {env.name!r}, not {request.env!r}")
        if not 1 <= request.horizon <= self.max_horizon:
            return self._refuse(response, f"horizon must be in [1, {self.max_horizon}], got {request.horizon}")
        t0 = time.perf_counter_ns()
        try:
            task, variant, state = env.decode_state_vector(request.state)
            result = plan_from(env, task, variant, state, int(request.horizon), self.planner)
        except (ValueError, PlannerInputError) as exc:
            return self._refuse(response, str(exc))
        except Exception as exc:  # a server must answer and keep serving, whatever the request
            self.get_logger().error(f"planning failed on state {list(request.state)}: {exc!r}")
            return self._refuse(response, f"internal planner error: {type(exc).__name__}: {exc}")
        elapsed_s = max(time.perf_counter_ns() - t0, 1) * 1e-9
        self.latencies_ms.append(1e3 * elapsed_s)
        outcome = PlanOutcome(
            actions=result.actions,
            planning_time_s=elapsed_s,
            nodes_expanded=result.nodes_expanded,
            reaches_goal=result.reaches_goal,
            status=result.status.value,
            message="" if result.success else "no action improves on the start state",
        )
        return messages.fill(response, messages.plan_response(outcome, dim))

    def _refuse(self, response: PlanSrv.Response, message: str) -> PlanSrv.Response:
        self.bad_requests += not message.startswith("refused: a ")  # forged/replayed ones are counted by auth
        outcome = PlanOutcome((), 0.0, searched=False, message=message)
        return messages.fill(response, messages.plan_response(outcome, self._env().action_dim))


def main(args: list[str] | None = None) -> int:
    """Spin the node until SIGINT or SIGTERM (``wtp_sim.ros_runtime.run_node``: 2 for a bad parameter)."""
    return run_node("wtp_planner", PlannerNode, (ValueError,), args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
