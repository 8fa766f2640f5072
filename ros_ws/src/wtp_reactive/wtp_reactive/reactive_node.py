"""ROS 2 node ``reactive_node``: the pretrained ensemble's action and uncertainty for each decision state.

The simulator publishes the reactive observation of every decision state (``/wtp/sim/observation``
with the vector part and ``/wtp/sim/camera/<name>`` per camera, one stamp); this node assembles
it (:class:`wtp_reactive.assembly.ObservationAssembler`), runs the ensemble once, and publishes a
``/wtp/reactive/action`` ReactiveAction with the observation's stamp, episode and step, the
action (one element for a discrete action, the vector for a continuous one) and its uncertainty.
It renders nothing and rebuilds nothing: what the sim observed is what the policy sees.

Parameters: :class:`wtp_reactive.node_config.ReactiveNodeConfig` (``env``, ``ensemble``,
``torch_threads``). An observation that does not fit the ensemble, or a message that cannot be
decoded, is counted, logged once, and ignored; the node keeps serving. In an authenticated graph
(:mod:`wtp_sim.interface.auth`) a forged or replayed Observation, and an image whose digest is not the one
its Observation lists, are refused; each ReactiveAction is signed and carries the refused count.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np
import torch
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image

from wtp_msgs.msg import Observation, ReactiveAction
from wtp_reactive import ModelFileError, ReactiveEnsemble, load_ensemble
from wtp_reactive.assembly import AssembledObservation, ObservationAssembler
from wtp_reactive.node_config import ReactiveNodeConfig
from wtp_sim import env_class
from wtp_sim.interface import auth, messages, options, topics
from wtp_sim.ros_runtime import ManagedNode, publish_diagnostics, run_node


class ReactiveNode(ManagedNode):
    """The reactive-policy adapter, a managed node (configure loads the ensemble and reads the key,
    activate subscribes and publishes); ``**kwargs`` go to ``rclpy.node.Node``.

    Raises:
        wtp_reactive.ModelFileError: the ensemble file is missing or corrupt.
        ValueError: a bad parameter, or an ensemble that does not fit the env's observations.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_reactive", **kwargs)
        self.config = cfg = options.declare_parameters(self, ReactiveNodeConfig, ParameterDescriptor)
        if not cfg.ensemble:
            raise ValueError("parameter ensemble (the path of a reactive ensemble .pt file) is required")
        torch.set_num_threads(cfg.torch_threads)
        self.auth = auth.Authenticator(None)  # the run's, once configured
        self.assembler = ObservationAssembler()
        self.ignored = 0
        """Messages that could not be used (counted; the first one is logged)."""
        self.published = 0
        publish_diagnostics(self, self._status)

    ensemble: ReactiveEnsemble
    """The ensemble, loaded by configure (absent before and after cleanup)."""

    def configure(self) -> None:
        cfg = self.config
        self.auth = auth.node_authenticator(self.get_logger())
        cameras = env_class(cfg.env).camera_names
        ensemble, _ = load_ensemble(cfg.ensemble)
        images = [name for name, _ in ensemble.spec.image_inputs]
        if len(images) != len(cameras) or (len(images) > 1 and set(images) != set(cameras)):
            raise ValueError(f"ensemble {cfg.ensemble} takes cameras {images}; {cfg.env} has {list(cameras)}")
        self.ensemble = ensemble
        self.assembler = ObservationAssembler()

    def release(self) -> None:
        del self.ensemble

    def open_interface(self) -> list:
        cfg = self.config
        self.publisher = self.create_publisher(
            ReactiveAction, topics.REACTIVE_ACTION.name, QoSProfile(**topics.REACTIVE_ACTION.qos.rclpy_kwargs())
        )
        subscriptions = [
            self.create_subscription(
                Observation,
                topics.OBSERVATION.name,
                self._on_observation,
                QoSProfile(**topics.OBSERVATION.qos.rclpy_kwargs()),
            )
        ]
        for name in env_class(cfg.env).camera_names:
            topic = topics.camera(name)
            subscriptions.append(
                self.create_subscription(
                    Image, topic.name, self._image_callback(name), QoSProfile(**topic.qos.rclpy_kwargs())
                )
            )
        self.get_logger().info(f"reactive ensemble {cfg.ensemble} ({self.ensemble.spec.members} members) for {cfg.env}")
        return [self.publisher, *subscriptions]

    def _ignore(self, what: str) -> None:
        self.ignored += 1
        if self.ignored == 1:
            self.get_logger().warning(f"ignoring {what} (further ignored messages are only counted)")

    def _status(self) -> tuple[int, str, dict]:
        if not self.active:
            return 0, "inactive" if hasattr(self, "ensemble") else "unconfigured", {}
        values = {
            "actions published": self.published,
            "messages ignored as malformed": self.ignored,
            "observations dropped incomplete": self.assembler.dropped,
            "refused as forged or replayed": self.refused,
        }
        return (1 if self.refused or self.ignored else 0), f"{self.ensemble.spec.members}-member ensemble", values

    @property
    def refused(self) -> int:
        """Messages refused as not the simulator's: forged or replayed observations, and their images."""
        return self.auth.refused_total + self.assembler.refused

    def _on_observation(self, msg: Observation) -> None:
        reason = self.auth.check(msg, "observation")
        if reason:
            self._ignore(f"a {reason} {topics.OBSERVATION.name} message")
            return
        vector = np.asarray(msg.vector, dtype=np.float32)
        digests = bytes(msg.image_digests) if self.auth.enabled else None
        try:
            done = self.assembler.add_observation(
                messages.stamp_ns(msg.header),
                int(msg.episode),
                int(msg.step),
                tuple(msg.cameras),
                vector,
                None if digests is None else tuple(digests[i : i + 32] for i in range(0, len(digests), 32)),
            )
        except ValueError as exc:
            self._ignore(f"a {topics.OBSERVATION.name} message: {exc}")
            return
        if done is not None:
            self._act(done)

    def _image_callback(self, camera: str) -> Callable[[Image], None]:
        def callback(msg: Image) -> None:
            self._on_image(camera, msg)

        return callback

    def _on_image(self, camera: str, msg: Image) -> None:
        try:
            image = messages.image_array(msg)
        except ValueError as exc:
            self._ignore(f"an image on camera {camera}: {exc}")
            return
        digest = self.auth.digest(msg) if self.auth.enabled else b""
        done = self.assembler.add_image(messages.stamp_ns(msg.header), camera, image, digest)
        if done is not None:
            self._act(done)

    def _act(self, observation: AssembledObservation) -> None:
        try:
            output = self.ensemble.act(observation.parts)
        except ValueError as exc:  # a part of the wrong shape: not an observation of this env
            self._ignore(f"the observation of episode {observation.episode} step {observation.step}: {exc}")
            return
        fields = messages.reactive_action(output, observation.episode, observation.step, observation.stamp_ns)
        fields["refused"] = self.refused
        self.publisher.publish(self.auth.sign(messages.fill(ReactiveAction(), fields)))
        self.published += 1


def main(args: list[str] | None = None) -> int:
    """Spin the node until SIGINT or SIGTERM (``wtp_sim.ros_runtime.run_node``: 2 for a bad parameter)."""
    return run_node("wtp_reactive", ReactiveNode, (ModelFileError, ValueError), args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
