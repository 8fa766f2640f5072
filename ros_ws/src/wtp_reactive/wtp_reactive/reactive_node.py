"""ROS 2 node ``reactive_node``: the pretrained ensemble's action and uncertainty for every state.

For each ``/wtp/sim/state`` message it rebuilds the reactive observation from the state vector
(``TaskEnv.observation_for`` on the decoded ``(task, variant, state)``, the same code the
simulator uses) and publishes a ``/wtp/reactive/action`` ReactiveAction with the state's
header, episode and step, the ensemble action (one element) and its uncertainty (entropy of the
members' mean distribution, nats).

Parameters:
    env (str): environment name (default ``maze``); states of another env are ignored.
    ensemble (str): path of the ensemble file (``wtp_reactive.save_ensemble``); required.
    torch_threads (int): torch threads of this process (default 1: one small forward pass per
        state is fastest single-threaded, and the other nodes share the cores).
"""

from __future__ import annotations

import sys

import rclpy
import torch
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from wtp_msgs.msg import ReactiveAction, WorldState
from wtp_reactive import ModelFileError, load_ensemble
from wtp_sim import make_env
from wtp_sim.sim_node import STATE_QOS, STATE_TOPIC

ACTION_TOPIC = "/wtp/reactive/action"
ACTION_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""The arbiter waits for the output of every decision state: none may be lost."""


class ReactiveNode(Node):
    """The reactive-policy adapter; ``**kwargs`` go to ``rclpy.node.Node``.

    Raises:
        wtp_reactive.ModelFileError: the ensemble file is missing or corrupt.
        ValueError: the ensemble does not fit the env's observations or actions.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_reactive", **kwargs)
        name = self.declare_parameter("env", "maze").value
        path = self.declare_parameter("ensemble", "").value
        if not path:
            raise ValueError("parameter ensemble (the path of a reactive ensemble .pt file) is required")
        torch.set_num_threads(int(self.declare_parameter("torch_threads", 1).value))
        self.env = make_env(name)
        self.ensemble, _ = load_ensemble(path)
        spec = self.ensemble.spec
        if spec.observation_shape != self.env.observation_space.shape or spec.num_actions != self.env.action_space.n:
            raise ValueError(
                f"ensemble {path} is for observations {spec.observation_shape} and {spec.num_actions} actions; "
                f"{name} has {self.env.observation_space.shape} and {self.env.action_space.n}"
            )
        self.publisher = self.create_publisher(ReactiveAction, ACTION_TOPIC, ACTION_QOS)
        self.create_subscription(WorldState, STATE_TOPIC, self._on_state, STATE_QOS)
        self.get_logger().info(f"reactive ensemble {path} ({spec.members} members) for {name}")

    def _on_state(self, msg: WorldState) -> None:
        if msg.env != self.env.name:
            self.get_logger().warning(f"ignoring a state of env {msg.env!r} (this node serves {self.env.name!r})")
            return
        try:
            task, variant, state = self.env.decode_state_vector(msg.state)
        except ValueError as exc:
            self.get_logger().warning(f"ignoring an undecodable state: {exc}")
            return
        action, uncertainty = self.ensemble.act(self.env.observation_for(task, variant, state))
        self.publisher.publish(
            ReactiveAction(
                header=msg.header,
                episode=msg.episode,
                step=msg.step,
                action=[float(action)],
                uncertainty=float(uncertainty),
            )
        )


def main(args: list[str] | None = None) -> int:
    """Spin the node until Ctrl-C or an external shutdown (exit status 2 for a bad ensemble file)."""
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = ReactiveNode()
        except (ModelFileError, ValueError) as exc:
            rclpy.logging.get_logger("wtp_reactive").fatal(str(exc))
            return 2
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
