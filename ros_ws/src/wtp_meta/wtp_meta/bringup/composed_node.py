"""The whole graph composed in one process: the four nodes on one executor (``wtp_sim.interface.shutdown.executor_kind``).

This is what ``bringup --mode composed`` and the in-process tests run. Nodes talk through the
same topics and services as separate processes would (intra-process, no discovery needed). It is
the one module that imports other packages' node modules: composing them is its job.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from wtp_meta.arbiter import ArbiterRun
from wtp_meta.arbiter_node import ArbiterNode
from wtp_planner.planner_node import PlannerNode
from wtp_reactive.reactive_node import ReactiveNode
from wtp_sim.interface.shutdown import StopRequest, spin_until_stopped
from wtp_sim.ros_runtime import make_executor, parameters_from
from wtp_sim.sim_node import SimNode

NODE_CLASSES: dict[str, Callable[..., Node]] = {
    "sim": SimNode,
    "planner": PlannerNode,
    "reactive": ReactiveNode,
    "arbiter": ArbiterNode,
}
"""Role -> node class, in start order (the arbiter last: it starts the episodes)."""


class GraphTimeoutError(TimeoutError):
    """The arbiter did not finish its episodes in time."""


def run_composed(
    parameters: Mapping[str, Mapping[str, Any]],
    *,
    context: Context | None = None,
    domain_id: int | None = None,
    extra_nodes: Sequence[Node] = (),
    timeout_s: float | None = None,
) -> ArbiterRun:
    """Start the nodes named in ``parameters`` (roles of :data:`NODE_CLASSES`), run the arbiter's episodes.

    Args:
        parameters: role -> that node's parameters. The arbiter is required; leave a role out
            to run without it (e.g. no planner).
        context: an initialised rclpy context to use (a test's own); None creates one and shuts
            it down at the end.
        domain_id: ROS domain of a context created here (None: ``ROS_DOMAIN_ID``).
        extra_nodes: further nodes of ``context`` to spin on the same executor (e.g. a listener).
        timeout_s: give up after this many seconds (None: wait for the arbiter).

    Returns:
        The arbiter's run. Raises the exception that stopped the arbiter, or GraphTimeoutError.
    """
    if "arbiter" not in parameters:
        raise ValueError("the composed graph needs an 'arbiter' entry in parameters")
    unknown = set(parameters) - set(NODE_CLASSES)
    if unknown:
        raise ValueError(f"unknown node roles {sorted(unknown)}; valid roles: {', '.join(NODE_CLASSES)}")
    own_context = context is None
    if context is None:
        context = Context()
        rclpy.init(context=context, domain_id=domain_id)
    nodes: list[Node] = []
    executor = make_executor(context)
    try:
        for role, cls in NODE_CLASSES.items():
            if role in parameters:
                nodes.append(cls(context=context, parameter_overrides=parameters_from(dict(parameters[role]))))
        for node in [*nodes, *extra_nodes]:
            executor.add_node(node)
        arbiter = nodes[-1]
        assert isinstance(arbiter, ArbiterNode)
        deadline = math.inf if timeout_s is None else time.monotonic() + timeout_s
        try:
            # Spun as every node's main() spins, so the composed graph behaves (and is tested) like
            # the processes; rclpy's own SIGINT handler shuts the context down here.
            spin_until_stopped(
                executor,
                StopRequest(),
                lambda: context.ok() and not arbiter.finished.done() and time.monotonic() < deadline,
            )
        except ExternalShutdownException:  # rclpy's SIGINT handler shut the context down: Ctrl-C
            raise KeyboardInterrupt from None
        if not arbiter.finished.done():
            raise GraphTimeoutError(f"the arbiter did not finish within {timeout_s} s")
        return arbiter.finished.result()
    finally:
        for node in extra_nodes:
            executor.remove_node(node)
        for node in reversed(nodes):
            node.destroy_node()
        executor.shutdown()
        if own_context:
            rclpy.try_shutdown(context=context)
