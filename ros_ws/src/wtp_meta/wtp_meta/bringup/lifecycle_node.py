"""bringup's lifecycle manager: brings every managed node to active through its lifecycle services.

In processes mode bringup starts sim, planner and reactive with ``autostart:=false`` (they wait,
unconfigured) and this manager, a node of its own in the bringup process, calls
``/<node>/change_state`` on each: configure, then activate, as ``ros2 lifecycle set`` would. A
respawned node is managed again from the start. It never blocks: :meth:`LifecycleManager.spin_once`
advances every pending node by what has arrived (the supervisor's loop calls it). A request not
answered within ``RETRY_S`` is sent again: right after a respawn the old process's service can
still look ready, and a request to it is never answered. A refused transition is checked against
the node's state (a repeated request the node had already carried out is refused too) and, if
the node is not where it should be, recorded in ``failures`` (the node's log says why): that ends
the run.
"""

from __future__ import annotations

import time
from typing import Any

import rclpy
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

STEPS = (
    ("configure", Transition.TRANSITION_CONFIGURE, State.PRIMARY_STATE_INACTIVE),
    ("activate", Transition.TRANSITION_ACTIVATE, State.PRIMARY_STATE_ACTIVE),
)
"""Each step: its name, the transition, and the state the node is in once it is done."""
RETRY_S = 1.0


class LifecycleManager:
    """Drives named managed nodes to active (module docstring); ``close()`` when done."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)  # on ROS_DOMAIN_ID, which bringup has set
        self.node = Node("wtp_lifecycle_manager", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients: dict[str, tuple[Any, Any]] = {}  # node -> (change_state, get_state) clients
        self._pending: dict[str, tuple[int, Any, float, Any]] = {}  # node -> (step, future or None, sent at, client)
        self.activated: dict[str, int] = {}
        """How many times each node was brought to active."""
        self.failures: list[str] = []

    def manage(self, name: str) -> None:
        """Bring node ``name`` (again) from unconfigured to active."""
        if name not in self._clients:
            self._clients[name] = (
                self.node.create_client(ChangeState, f"/{name}/change_state"),
                self.node.create_client(GetState, f"/{name}/get_state"),
            )
        self._pending[name] = (0, None, 0.0, None)

    @property
    def settled(self) -> bool:
        return not self._pending

    def spin_once(self) -> None:
        self.executor.spin_once(timeout_sec=0.0)
        now = time.monotonic()
        for name, (step, future, sent, client) in list(self._pending.items()):
            change, get = self._clients[name]
            if future is None:
                if change.service_is_ready():
                    request = ChangeState.Request()
                    request.transition.id = STEPS[step][1]
                    self._pending[name] = (step, change.call_async(request), now, change)
                continue
            if not future.done():
                if now - sent > RETRY_S:  # a dead process's service: ask again
                    client.remove_pending_request(future)
                    self._pending[name] = (step, None, 0.0, None)
                continue
            answer = future.result()
            if isinstance(answer, GetState.Response):  # after a refusal: is the node where it should be?
                if answer.current_state.id != STEPS[step][2]:
                    self.failures.append(f"{name}: {STEPS[step][0]} failed (its log says why)")
                    del self._pending[name]
                    continue
            elif not answer.success:
                self._pending[name] = (step, get.call_async(GetState.Request()), now, get)
                continue
            if step + 1 < len(STEPS):
                self._pending[name] = (step + 1, None, 0.0, None)
            else:
                del self._pending[name]
                self.activated[name] = self.activated.get(name, 0) + 1

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
