"""Republish recorded bags on their topics (rclpy): the ``--republish`` part of :mod:`wtp_meta.replay`.

Every message goes out as its recorded CDR bytes (no decoding), on its recorded topic, with the
QoS the bag says was offered. Messages keep their original relative timing divided by ``rate``
(2.0 plays twice as fast); bags given together play one after another. Publishing happens in a
plain loop on the calling thread, not in a callback, so nothing else has to spin.
"""

from __future__ import annotations

import importlib
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

log = logging.getLogger(__name__)

DEFAULT_DEPTH = 10


def message_class(msgtype: str) -> type:
    """The rclpy message class of a ROS type name such as ``wtp_msgs/srv/Plan_Request``."""
    package, namespace, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(
            f"cannot import the ROS type {msgtype} ({exc}); run with the workspace sourced (scripts/ros_env.sh)"
        ) from None


def qos_profile(offered: Sequence[Any]) -> QoSProfile:
    """An rclpy QoS profile from a bag connection's ``offered_qos_profiles`` (rosbags ``Qos``)."""
    if not offered:
        return QoSProfile(depth=DEFAULT_DEPTH)
    qos = offered[0]
    return QoSProfile(
        history=HistoryPolicy[qos.history.name],
        depth=qos.depth or DEFAULT_DEPTH,
        reliability=ReliabilityPolicy[qos.reliability.name],
        durability=DurabilityPolicy[qos.durability.name],
    )


class BagRepublisher:
    """Publishes the messages of bags through one node (see the module docstring).

    Args:
        node: the node that owns the publishers.
        bags: bag directories, played in this order.
    """

    def __init__(self, node: Node, bags: Sequence[Path]) -> None:
        from rosbags.highlevel import AnyReader

        self.node = node
        self.bags = [Path(b) for b in bags]
        self._publishers: dict[tuple[str, str], Any] = {}
        for bag in self.bags:
            with AnyReader([bag]) as reader:
                for connection in reader.connections:
                    key = (connection.topic, connection.msgtype)
                    if key not in self._publishers:
                        self._publishers[key] = node.create_publisher(
                            message_class(connection.msgtype),
                            connection.topic,
                            qos_profile(getattr(connection.ext, "offered_qos_profiles", [])),
                        )

    @property
    def topics(self) -> list[str]:
        """The topics published to."""
        return sorted({topic for topic, _ in self._publishers})

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` until every publisher has a subscriber; whether they all do."""
        deadline = time.monotonic() + timeout_s
        while True:
            missing = [t for (t, _), p in self._publishers.items() if p.get_subscription_count() == 0]
            if not missing:
                return True
            if time.monotonic() >= deadline:
                log.warning("no subscriber after %.1f s on: %s", timeout_s, ", ".join(missing))
                return False
            time.sleep(0.01)

    def run(self, rate: float = 1.0) -> int:
        """Publish every message at its relative time divided by ``rate``; the number published."""
        from rosbags.highlevel import AnyReader

        if not rate > 0:
            raise ValueError(f"rate must be positive, got {rate}")
        published = 0
        for bag in self.bags:
            with AnyReader([bag]) as reader:
                start_wall, start_stamp = time.monotonic(), None
                for connection, stamp, raw in reader.messages():
                    if start_stamp is None:
                        start_stamp = stamp
                    delay = start_wall + (stamp - start_stamp) / 1e9 / rate - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    self._publishers[(connection.topic, connection.msgtype)].publish(bytes(raw))
                    published += 1
        return published


def republish(
    bags: Sequence[Path],
    rate: float = 1.0,
    *,
    context: Context | None = None,
    wait_for_subscribers_s: float = 0.0,
    node_name: str = "wtp_replay",
) -> int:
    """Republish ``bags`` through a new node in ``context`` (rclpy already initialised); messages sent."""
    node = Node(node_name, context=context)
    try:
        republisher = BagRepublisher(node, bags)
        if wait_for_subscribers_s > 0:
            republisher.wait_for_subscribers(wait_for_subscribers_s)
        return republisher.run(rate)
    finally:
        node.destroy_node()


def republish_main(bags: Sequence[Path], rate: float = 1.0, wait_for_subscribers_s: float = 0.0) -> None:
    """Initialise rclpy, republish, and always shut rclpy down (the ``replay --republish`` entry)."""
    context = Context()
    rclpy.init(context=context)
    try:
        count = republish(bags, rate, context=context, wait_for_subscribers_s=wait_for_subscribers_s)
        log.info("republished %d messages from %d bag(s)", count, len(bags))
    except ExternalShutdownException:
        pass
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
