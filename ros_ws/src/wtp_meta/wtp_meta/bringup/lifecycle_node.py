"""bringup's lifecycle manager: brings every managed node to active through its lifecycle services.

In processes mode bringup starts sim, planner and reactive with ``autostart:=false`` (they wait,
unconfigured) and this manager, a node of its own in the bringup process, calls
``/<node>/change_state`` on each: configure, then activate, as ``ros2 lifecycle set`` would. A
respawned node is managed again from the start. It never blocks: :meth:`LifecycleManager.spin_once`
advances every pending node by what has arrived (the supervisor's loop calls it). It is driven
by the node's state: each step first asks ``/<node>/get_state``, sends the transition only from
the state it starts from, and asks again after the answer; a request not answered within
``RETRY_S`` is replaced by a new state query. So a transition is never sent twice (rclpy 7.1.6's
lifecycle node dies on a transition that is not valid in its state), and right after a respawn,
when the dead process's services can still look ready and never answer, it simply asks again.
A node found in any other state is recorded in ``failures`` (its log says why): that ends the run.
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
    ("configure", Transition.TRANSITION_CONFIGURE, State.PRIMARY_STATE_UNCONFIGURED, State.PRIMARY_STATE_INACTIVE),
    ("activate", Transition.TRANSITION_ACTIVATE, State.PRIMARY_STATE_INACTIVE, State.PRIMARY_STATE_ACTIVE),
)
"""Each step: its name, the transition, the state it starts from and the state it ends in."""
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
            if future is None:  # ask where the node is
                if get.service_is_ready():
                    self._pending[name] = (step, get.call_async(GetState.Request()), now, get)
                continue
            if not future.done():
                if now - sent > RETRY_S:  # a dead process's service: ask again
                    client.remove_pending_request(future)
                    self._pending[name] = (step, None, 0.0, None)
                continue
            answer = future.result()
            if isinstance(answer, ChangeState.Response):  # carried out or not: see where the node is now
                self._pending[name] = (step, None, 0.0, None)
                continue
            _, transition, source, target = STEPS[step]
            state = answer.current_state.id
            if state == source:
                request = ChangeState.Request()
                request.transition.id = transition
                self._pending[name] = (step, change.call_async(request), now, change)
            elif state == target and step + 1 < len(STEPS):
                self._pending[name] = (step + 1, None, 0.0, None)
            elif state == target:
                del self._pending[name]
                self.activated[name] = self.activated.get(name, 0) + 1
            else:
                self.failures.append(f"{name}: {STEPS[step][0]} failed (its log says why)")
                del self._pending[name]

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
