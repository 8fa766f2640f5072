"""ROS 2 node ``sim_node``: one task environment behind explicit reset and step services.

There is no free-running clock: the world moves only when ``/wtp/sim/step`` is called, so an
episode is a deterministic function of its task, seed and actions.

Parameters: :class:`wtp_sim.node_config.SimNodeConfig` (``env``, ``id_fraction``, ``noise``,
``dynamics``, ``seed``); the run's key from the file named by ``WTP_GRAPH_KEY_FILE`` (:mod:`wtp_sim.interface.auth`).

Services:
    ``/wtp/sim/reset`` (wtp_msgs/srv/ResetSim): new episode (task or a random task, seed); the
    observation of the start state is published.
    ``/wtp/sim/step`` (wtp_msgs/srv/StepSim): execute a sequence of actions (one for a reactive
    step, a whole plan for a plan option), stopping when the episode ends; with ``observe`` the
    observation of the state reached is published (a decision state). ``idle_ticks`` world ticks
    pass first with the agent standing still (blocking planning's time: moving obstacles move; a
    static world does not change); each state says whether a mover blocked its step. A refused request (forged
    or replayed, no episode yet, the episode is over, an action that is NaN, infinite, of the
    wrong dimension or outside the action space, idle ticks above the time limit) answers ``success=false`` with a message naming
    the valid range and executes nothing: every action is checked before the first one runs.
    Requests and answers are authenticated (:mod:`wtp_sim.interface.auth`); the step answer carries the
    count of refused requests.

Topics (names and QoS: :mod:`wtp_sim.interface.topics`):
    ``/wtp/sim/state`` (WorldState): after every reset and every executed action. While nobody
    subscribes the states are kept instead (as many as the topic's transient-local history holds)
    and go out in order when a subscriber matches, so a late subscriber gets what it would have got.
    ``/wtp/sim/observation`` (Observation) and ``/wtp/sim/camera/<name>`` (sensor_msgs/Image, one
    per camera of the env, same header stamp): the reactive observation of decision states only,
    so the reactive policy runs (and a camera renders) only where its output is used.
"""

from __future__ import annotations

import sys
from collections import deque

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import PublisherEventCallbacks, QoSPublisherMatchedInfo
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image

from wtp_msgs.msg import Observation, WorldState
from wtp_msgs.srv import ResetSim, StepSim
from wtp_sim import EnvConfig, make_env
from wtp_sim.base import TaskEnv
from wtp_sim.interface import auth, messages, options, topics
from wtp_sim.node_config import SimNodeConfig
from wtp_sim.ros_runtime import ManagedNode, publish_diagnostics, run_node


class SimNode(ManagedNode):
    """The simulator adapter, a managed node (``wtp_sim.ros_runtime.ManagedNode``: configure makes the
    env and reads the key, activate offers the services and topics); ``**kwargs`` go to
    ``rclpy.node.Node`` (context, parameter_overrides)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_sim", **kwargs)
        self.config = options.declare_parameters(self, SimNodeConfig, ParameterDescriptor)
        self.auth = auth.Authenticator(None)  # the run's, once configured
        self.episode: int | None = None  # None until the first reset: steps are refused
        self.last_state: WorldState | None = None
        self.done = False
        # States are published only while someone subscribes; the ones made meanwhile wait here (as
        # many as the topic's transient-local history keeps) and go out, in order, before the next
        # one or when a subscriber matches: a late subscriber gets what it would have got anyway.
        self._unsent: deque[WorldState] = deque(maxlen=topics.STATE.qos.depth)
        self.answered = {"accepted": 0, "refused": 0}
        """Reset and step requests answered, by outcome (a refusal names its reason in the answer)."""
        publish_diagnostics(self, self._status)

    env: TaskEnv
    """The world, made by configure (absent before and after cleanup)."""

    def configure(self) -> None:
        cfg = self.config
        self.auth = auth.node_authenticator(self.get_logger())
        self.env = make_env(cfg.env, EnvConfig(id_fraction=cfg.id_fraction, noise=cfg.noise, dynamics=cfg.dynamics))
        self.env.begin(seed=cfg.seed)  # seeds the generator that negative-seed resets continue
        self.episode, self.last_state, self.done = None, None, False

    def release(self) -> None:
        del self.env
        self._unsent.clear()

    def open_interface(self) -> list:
        cfg = self.config
        self.state_pub = self.create_publisher(
            WorldState,
            topics.STATE.name,
            QoSProfile(**topics.STATE.qos.rclpy_kwargs()),
            event_callbacks=PublisherEventCallbacks(matched=self._on_state_matched),
        )
        self.observation_pub = self.create_publisher(
            Observation, topics.OBSERVATION.name, QoSProfile(**topics.OBSERVATION.qos.rclpy_kwargs())
        )
        self.camera_pubs = {
            name: self.create_publisher(
                Image, topics.camera(name).name, QoSProfile(**topics.camera(name).qos.rclpy_kwargs())
            )
            for name in self.env.camera_names
        }
        services = [
            self.create_service(ResetSim, topics.RESET.name, self._reset),
            self.create_service(StepSim, topics.STEP.name, self._step),
        ]
        self.get_logger().info(
            f"serving {cfg.env} ({cfg.dynamics}, noise {cfg.noise}, cameras {list(self.camera_pubs) or 'none'}"
            f"{', authenticated' if self.auth.enabled else ''})"
        )
        return [*services, self.state_pub, self.observation_pub, *self.camera_pubs.values()]

    def _refused(self, request: ResetSim.Request | StepSim.Request) -> str:
        reason = self.auth.check(request, "requests")  # resets and steps: one sender, one sequence
        return f"refused: a {reason} request (not from this run's arbiter)" if reason else ""

    def _status(self) -> tuple[int, str, dict]:
        if not self.active:
            return 0, "inactive" if hasattr(self, "env") else "unconfigured", {"episode": self.episode}
        values = {
            "episode": self.episode,
            "step": self.env.steps if self.episode is not None else 0,
            "requests accepted": self.answered["accepted"],
            "requests refused": self.answered["refused"],
            "refused as forged or replayed": self.auth.summary(),
        }
        return (1 if self.auth.refused_total else 0), f"serving {self.env.name}", values

    def _answer(self, request, response):
        self.answered["accepted" if response.success else "refused"] += 1
        response.sequence = request.sequence
        return self.auth.sign(response, sequence=request.sequence)

    def _reset(self, request: ResetSim.Request, response: ResetSim.Response) -> ResetSim.Response:
        return self._answer(request, self._do_reset(request, response))

    def _step(self, request: StepSim.Request, response: StepSim.Response) -> StepSim.Response:
        response = self._do_step(request, response)
        response.refused = self.auth.refused_total
        return self._answer(request, response)

    def _do_reset(self, request: ResetSim.Request, response: ResetSim.Response) -> ResetSim.Response:
        response.message = self._refused(request)
        if response.message:
            return response
        options_ = None if request.random_task else {"task": int(request.task)}
        try:
            self.env.begin(seed=int(request.seed) if request.seed >= 0 else None, options=options_)
        except ValueError as exc:  # EnvConfigError: task out of range
            response.message = str(exc)
            return response
        self.episode, self.done = int(request.episode), False
        response.state = self._publish_state(0.0, False, False)
        self._publish_observation()
        response.success = True
        return response

    def _do_step(self, request: StepSim.Request, response: StepSim.Response) -> StepSim.Response:
        response.message = self._refused(request)
        if response.message:
            return response
        if self.episode is None or self.last_state is None:
            response.message = f"no episode: call {topics.RESET.name} first"
            return response
        response.state = self.last_state
        if self.done:
            response.message = f"episode {self.episode} is over: call {topics.RESET.name} to start a new one"
            return response
        try:
            actions = self.env.decode_actions(request.actions, int(request.action_dim))
            if not actions:
                raise ValueError("no action to execute")
            if request.idle_ticks > self.env.max_steps:
                raise ValueError(
                    f"idle_ticks must be in [0, {self.env.max_steps}] (the time limit), got {request.idle_ticks}"
                )
        except ValueError as exc:  # names the valid range; nothing ran
            response.message = str(exc)
            return response
        if request.idle_ticks:
            self.env.pass_time(int(request.idle_ticks))
        states = []
        for action in actions:
            reward, terminated, truncated, info = self.env.advance(action)
            deviated = self.env.deviated(action, info)
            states.append(self._publish_state(reward, terminated, truncated, bool(info.get("collision")), deviated))
            if terminated or truncated:
                self.done = True
                break
        if request.observe and not self.done:
            self._publish_observation()
        response.success, response.executed, response.states, response.state = True, len(states), states, states[-1]
        return response

    def _publish_state(
        self, reward: float, terminated: bool, truncated: bool, collision: bool = False, deviated: bool = False
    ) -> WorldState:
        assert self.episode is not None
        snapshot = self.env.snapshot(self.episode, reward, terminated, truncated, collision, deviated)
        msg = messages.fill(WorldState(), messages.world_state(snapshot, self.get_clock().now().nanoseconds))
        self._unsent.append(msg)
        if self.state_pub.get_subscription_count() > 0:  # else it waits: publishing costs (docs/ros.md "Third pass")
            self._flush_states()
        self.last_state = msg
        return msg

    def _flush_states(self) -> None:
        while self._unsent:
            self.state_pub.publish(self._unsent.popleft())

    def _on_state_matched(self, info: QoSPublisherMatchedInfo) -> None:
        if info.current_count > 0:
            self._flush_states()

    def _publish_observation(self) -> None:
        """The observation of the current (decision) state: the vector part, then one image per camera."""
        assert self.episode is not None and self.last_state is not None
        parts = self.env.observation_parts(self.env.observation())
        stamp = messages.stamp_ns(self.last_state.header)
        cameras = [name for name in self.env.camera_names if name in parts]
        images = [messages.fill(Image(), messages.image(parts[name], stamp, name)) for name in cameras]
        digests = b"".join(self.auth.digest(image) for image in images) if self.auth.enabled else b""
        fields = messages.observation(self.episode, self.env.steps, cameras, parts.get("vector"), stamp, digests)
        for name, image in zip(cameras, images, strict=True):
            self.camera_pubs[name].publish(image)
        self.observation_pub.publish(self.auth.sign(messages.fill(Observation(), fields)))


def main(args: list[str] | None = None) -> int:
    """Spin the node until SIGINT or SIGTERM (``wtp_sim.ros_runtime.run_node``: 2 for a bad parameter)."""
    return run_node("wtp_sim", SimNode, (ValueError,), args)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
