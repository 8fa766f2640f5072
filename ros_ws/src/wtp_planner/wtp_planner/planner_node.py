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

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from wtp_msgs.srv import Plan as PlanSrv
from wtp_planner import PlannerConfig, PlannerInputError, plan_from
from wtp_planner.node_config import PlannerNodeConfig
from wtp_sim import auth, make_env, messages, options, topics
from wtp_sim.records import PlanOutcome
from wtp_sim.shutdown import executor_kind, spin_until_stopped, stop_on_signals


class PlannerNode(Node):
    """The planner adapter; ``**kwargs`` go to ``rclpy.node.Node`` (context, parameter_overrides)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_planner", **kwargs)
        cfg = options.declare_parameters(self, PlannerNodeConfig, ParameterDescriptor)
        self.auth = auth.node_authenticator(self.get_logger())
        self.env = make_env(cfg.env)
        self.max_horizon = cfg.max_horizon or self.env.max_steps
        self.planner = PlannerConfig(max_expansions=cfg.max_expansions)
        self.create_service(PlanSrv, topics.PLAN.name, self._plan)
        self.get_logger().info(f"planning for {cfg.env} (horizon 1..{self.max_horizon})")

    def _plan(self, request: PlanSrv.Request, response: PlanSrv.Response) -> PlanSrv.Response:
        """Answer a plan request (authenticated: a forged or replayed one is refused, and counted)."""
        reason = self.auth.check(request, "plan")
        response = self._refuse(response, f"refused: a {reason} request") if reason else self._search(request, response)
        response.refused = self.auth.refused_total
        return self.auth.sign(response, sequence=request.sequence)

    def _search(self, request: PlanSrv.Request, response: PlanSrv.Response) -> PlanSrv.Response:
        dim = self.env.action_dim
        if request.env and request.env != self.env.name:
            return self._refuse(response, f"this planner serves env {self.env.name!r}, not {request.env!r}")
        if not 1 <= request.horizon <= self.max_horizon:
            return self._refuse(response, f"horizon must be in [1, {self.max_horizon}], got {request.horizon}")
        t0 = time.perf_counter_ns()
        try:
            task, variant, state = self.env.decode_state_vector(request.state)
            result = plan_from(self.env, task, variant, state, int(request.horizon), self.planner)
        except (ValueError, PlannerInputError) as exc:
            return self._refuse(response, str(exc))
        except Exception as exc:  # a server must answer and keep serving, whatever the request
            self.get_logger().error(f"planning failed on state {list(request.state)}: {exc!r}")
            return self._refuse(response, f"internal planner error: {type(exc).__name__}: {exc}")
        elapsed_s = max(time.perf_counter_ns() - t0, 1) * 1e-9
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
        outcome = PlanOutcome((), 0.0, searched=False, message=message)
        return messages.fill(response, messages.plan_response(outcome, self.env.action_dim))


def main(args: list[str] | None = None) -> int:
    """Spin the node until SIGINT, SIGTERM or an external shutdown (exit status 2 for a bad parameter)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    logger = rclpy.logging.get_logger("wtp_planner")
    node = None
    try:
        try:
            node = PlannerNode()
        except ValueError as exc:
            logger.fatal(str(exc))
            return 2
        executor = EventsExecutor() if executor_kind() == "events" else SingleThreadedExecutor()
        executor.add_node(node)
        spin_until_stopped(executor, stop, rclpy.ok)
    except ExternalShutdownException:
        pass
    except Exception:
        if not stop.requested:
            raise  # a failure while stopping (a callback publishing into the closed context) is no error
    finally:
        if stop.requested:
            logger.info(f"signal {stop.signal}: shut down")
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
