"""ROS 2 node ``sim_node``: one task environment behind explicit reset and step services.

There is no free-running clock: the world moves only when ``/wtp/sim/step`` is called, so an
episode is a deterministic function of its task, seed and actions.

Parameters:
    env (str): environment name (``wtp_sim.env_names()``), default ``maze``.
    id_fraction (float): fraction of in-distribution tasks, in [0, 1] (default 0.5).
    noise (float): action noise epsilon in [0, 1] (default 0).
    seed (int): seeds the node's generator once at start-up; a reset with a negative seed
        continues it (default 0).
    publish_image (bool): publish ``/wtp/sim/image`` for image envs (default true).

Services:
    ``/wtp/sim/reset`` (wtp_msgs/srv/ResetSim): new episode (task or a random task, seed).
    ``/wtp/sim/step`` (wtp_msgs/srv/StepSim): one action. A refused step (no episode yet, the
    episode is over, an action outside the action space, NaN, wrong dimension) answers
    ``success=false`` with a message naming the valid range and leaves the world unchanged.

Topics:
    ``/wtp/sim/state`` (wtp_msgs/msg/WorldState): after every reset and step (reliable,
    transient local, so a late subscriber still gets the current state).
    ``/wtp/sim/image`` (sensor_msgs/msg/Image, rgb8 from ``env.render()``): image envs only
    (envs whose reactive observation is an image), same header as the WorldState.
"""

from __future__ import annotations

import sys

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from wtp_msgs.msg import WorldState
from wtp_msgs.srv import ResetSim, StepSim
from wtp_sim import EnvConfig, make_env

STATE_TOPIC = "/wtp/sim/state"
IMAGE_TOPIC = "/wtp/sim/image"
RESET_SERVICE = "/wtp/sim/reset"
STEP_SERVICE = "/wtp/sim/step"

STATE_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""Every state must reach the reactive node, even one published before it matched."""
IMAGE_QOS = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class SimNode(Node):
    """The simulator adapter; ``**kwargs`` go to ``rclpy.node.Node`` (context, parameter_overrides)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_sim", **kwargs)
        name = self.declare_parameter("env", "maze").value
        config = EnvConfig(
            id_fraction=float(self.declare_parameter("id_fraction", 0.5).value),
            noise=float(self.declare_parameter("noise", 0.0).value),
        )
        seed = int(self.declare_parameter("seed", 0).value)
        publish_image = bool(self.declare_parameter("publish_image", True).value)
        self.env = make_env(name, config)
        self.env.reset(seed=seed)  # seeds the generator that negative-seed resets continue
        self.episode: int | None = None  # None until the first reset: steps are refused
        self.last_state: WorldState | None = None
        self.state_pub = self.create_publisher(WorldState, STATE_TOPIC, STATE_QOS)
        is_image_env = len(self.env.observation_space.shape) == 3
        self.image_pub = (
            self.create_publisher(Image, IMAGE_TOPIC, IMAGE_QOS) if publish_image and is_image_env else None
        )
        self.create_service(ResetSim, RESET_SERVICE, self._reset)
        self.create_service(StepSim, STEP_SERVICE, self._step)
        self.get_logger().info(f"serving {name} (noise {config.noise}, images {'on' if self.image_pub else 'off'})")

    def _reset(self, request: ResetSim.Request, response: ResetSim.Response) -> ResetSim.Response:
        options = None if request.random_task else {"task": int(request.task)}
        try:
            self.env.reset(seed=int(request.seed) if request.seed >= 0 else None, options=options)
        except ValueError as exc:  # EnvConfigError: task out of range
            response.success, response.message = False, str(exc)
            return response
        self.episode = int(request.episode)
        response.success, response.state = True, self._publish(0.0, False, False)
        return response

    def _step(self, request: StepSim.Request, response: StepSim.Response) -> StepSim.Response:
        if self.episode is None or self.last_state is None:
            response.success, response.message = False, f"no episode: call {RESET_SERVICE} first"
            return response
        if self.last_state.terminated or self.last_state.truncated:
            response.success = False
            response.message = f"episode {self.episode} is over: call {RESET_SERVICE} to start a new one"
            response.state = self.last_state
            return response
        try:
            _, reward, terminated, truncated, _ = self.env.step(np.asarray(request.action, dtype=np.float64))
        except ValueError as exc:  # validate_action names the valid range; nothing changed
            response.success, response.message, response.state = False, str(exc), self.last_state
            return response
        response.success, response.state = True, self._publish(reward, terminated, truncated)
        return response

    def _publish(self, reward: float, terminated: bool, truncated: bool) -> WorldState:
        env = self.env
        msg = WorldState(
            env=env.name,
            episode=self.episode,
            task=env.task_index,
            step=env.steps,
            state=env.state_vector(),
            distance_to_goal=float(env.distance_to_goal()),
            reward=float(reward),
            terminated=bool(terminated),
            truncated=bool(truncated),
            in_distribution=env.in_distribution,
        )
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = env.name
        self.state_pub.publish(msg)
        if self.image_pub is not None:
            rgb = np.ascontiguousarray(env.render(), dtype=np.uint8)
            height, width = rgb.shape[:2]
            image = Image(header=msg.header, height=height, width=width, encoding="rgb8", step=width * 3)
            image.data = rgb.tobytes()
            self.image_pub.publish(image)
        self.last_state = msg
        return msg


def main(args: list[str] | None = None) -> int:
    """Spin the node until Ctrl-C or an external shutdown."""
    rclpy.init(args=args)
    node = None
    try:
        node = SimNode()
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
