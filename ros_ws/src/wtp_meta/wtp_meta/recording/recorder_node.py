"""The arbiter's episode bags (ROS): what it sends and receives, and the sim's observation topics, raw.

One MCAP bag per episode (:mod:`wtp_meta.recording`): the arbiter writes its requests, answers
and decisions; this recorder also subscribes to the observation and camera topics (raw CDR, so
they are written as they arrived) and waits, at an episode's end, until the observation of every
decision state is in the bag.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image

from wtp_meta.arbiter import ArbiterError
from wtp_msgs.msg import Observation
from wtp_sim.interface import topics

DRAIN_TIMEOUT_S = 1.0
"""At an episode's end, how long to wait for the observation messages still in flight to be recorded."""


def _qos(topic: topics.Topic) -> QoSProfile:
    return QoSProfile(**topic.qos.rclpy_kwargs())


class EpisodeRecorder:
    """The arbiter's episode bags: what it sends and receives, and the sim's observation topics (raw)."""

    def __init__(self, node: Any, folder: Path) -> None:
        from wtp_meta.recording import EpisodeBag, episode_bag_path

        self._bag_type, self._path_of = EpisodeBag, episode_bag_path
        self.node, self.folder = node, folder
        self.bag: Any = None
        self.observations = 0
        cameras = node.env.camera_names
        self.sources = [topics.OBSERVATION.name, *(topics.camera(name).name for name in cameras)]
        node.create_subscription(
            Observation, topics.OBSERVATION.name, self._on_observation, _qos(topics.OBSERVATION), raw=True
        )
        for name in cameras:
            topic = topics.camera(name)
            node.create_subscription(Image, topic.name, self._writer(topic.name), _qos(topic), raw=True)

    def _writer(self, topic: str) -> Callable[[bytes], None]:
        def write(cdr: bytes) -> None:
            self.write(topic, cdr)

        return write

    def _on_observation(self, cdr: bytes) -> None:
        if self.bag is not None:
            self.write(topics.OBSERVATION.name, cdr)
            self.observations += 1

    def open(self, episode: int) -> None:
        self.bag = self._bag_type(
            self._path_of(self.folder, self.node.config.env, episode),
            custom_data={
                "recorder": "wtp_meta.arbiter_node",
                "clock": "system time of the arbiter",
                "wtp.dynamics": self.node.config.dynamics,
            },
        )
        self.observations = 0

    def write(self, topic: str, cdr: bytes) -> None:
        if self.bag is not None:
            self.bag.write_raw(topic, cdr, self.node.get_clock().now().nanoseconds)

    async def drain(self, decision_states: int, sleep) -> None:
        """Wait briefly until the observation of every decision state is in the bag."""
        deadline = time.monotonic() + DRAIN_TIMEOUT_S
        while self.observations < decision_states and time.monotonic() < deadline:
            await sleep(0.01)

    async def wait_for_sources(self, deadline: float, sleep) -> None:
        while any(self.node.count_publishers(topic) == 0 for topic in self.sources):
            if time.monotonic() > deadline:
                raise ArbiterError(f"recording, but nothing publishes {', '.join(self.sources)}")
            await sleep(0.05)

    def close(self) -> None:
        bag, self.bag = self.bag, None
        if bag is not None:
            bag.close()

    def discard(self) -> None:
        bag, self.bag = self.bag, None
        if bag is not None:
            bag.discard()
