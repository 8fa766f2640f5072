"""ROS 2 node ``planner_node``: the depth-limited A* planner as the ``/wtp/plan`` service.

It plans on the exact world model of one environment: a request's ``state`` is a WorldState
state vector ``[task, variant, *state]``, decoded with ``TaskEnv.decode_state_vector``.

Parameters:
    env (str): environment whose world models are served (default ``maze``).
    max_horizon (int): largest horizon accepted; 0 means the env's episode limit (default 0).
    max_expansions (int): node budget per search (default 200000, as in the gym bridge).

Every request is answered and the node keeps serving. ``success=false`` with a message for a
state of the wrong length, a NaN or out-of-range entry, another env, a horizon of 0 or above
``max_horizon``; also (with ``status`` "failed") for a search that found no action.
``planning_time`` is the server's steady-clock time (``time.perf_counter_ns``) for decoding the
state and searching, and is set, with ``nodes_expanded``, whenever a search ran.
"""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from wtp_msgs.srv import Plan as PlanSrv
from wtp_planner import PlannerInputError, plan
from wtp_sim import make_env

PLAN_SERVICE = "/wtp/plan"


class PlannerNode(Node):
    """The planner adapter; ``**kwargs`` go to ``rclpy.node.Node`` (context, parameter_overrides)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_planner", **kwargs)
        name = self.declare_parameter("env", "maze").value
        self.env = make_env(name)
        self.max_horizon = int(self.declare_parameter("max_horizon", 0).value) or self.env.max_steps
        self.max_expansions = int(self.declare_parameter("max_expansions", 200_000).value)
        self.create_service(PlanSrv, PLAN_SERVICE, self._plan)
        self.get_logger().info(f"planning for {name} (horizon 1..{self.max_horizon})")

    def _plan(self, request: PlanSrv.Request, response: PlanSrv.Response) -> PlanSrv.Response:
        if request.env and request.env != self.env.name:
            response.message = f"this planner serves env {self.env.name!r}, not {request.env!r}"
            return response
        if not 1 <= request.horizon <= self.max_horizon:
            response.message = f"horizon must be in [1, {self.max_horizon}], got {request.horizon}"
            return response
        t0 = time.perf_counter_ns()
        try:
            task, variant, state = self.env.decode_state_vector(request.state)
            result = plan(self.env.model_for(task, variant), state, int(request.horizon), self.max_expansions)
        except (ValueError, PlannerInputError) as exc:
            response.message = str(exc)
            return response
        except Exception as exc:  # a server must answer and keep serving, whatever the request
            self.get_logger().error(f"planning failed on state {list(request.state)}: {exc!r}")
            response.message = f"internal planner error: {type(exc).__name__}: {exc}"
            return response
        elapsed = time.perf_counter_ns() - t0
        response.success = result.success
        response.status = result.status.value
        response.message = "" if result.success else "no action improves on the start state"
        response.actions = [float(a) for a in result.actions]
        response.action_dim = 1
        response.nodes_expanded = result.nodes_expanded
        response.reaches_goal = result.reaches_goal
        response.planning_time = Duration(nanoseconds=max(elapsed, 1)).to_msg()
        return response


def main(args: list[str] | None = None) -> int:
    """Spin the node until Ctrl-C or an external shutdown."""
    rclpy.init(args=args)
    node = None
    try:
        node = PlannerNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
