"""ROS 2 node ``arbiter_node``: the trained meta-policy choosing between reacting and planning.

It runs ``episodes`` episodes of :class:`wtp_meta.arbiter.Arbiter` (all decision logic, cost
accounting and fallback rules live there) and exits. This node only performs the arbiter's
requests: ``/wtp/sim/reset`` and ``/wtp/sim/step`` service calls, waiting for the
``/wtp/reactive/action`` of a state, ``/wtp/plan`` calls, and publishing ``/wtp/meta/decision``
(MetaDecision) per meta-step and ``/wtp/episode`` (EpisodeSummary) per episode.

The episodes run as one coroutine on the node's executor: every service call is
``call_async`` awaited with a timer-based timeout, so no callback ever blocks and the
subscriptions keep being served while a plan is computed.

Parameters (MetaConfig fields default to ``MetaConfig.for_env(env)``):
    env (str): environment name (default ``maze``).
    meta_policy (str): path of the SB3 PPO ``meta_policy.zip``; required.
    alpha, horizons, history, ablation, planning_cost (``alpha`` | ``latency``),
    control_period (s): the meta-MDP settings (use those the policy was trained with).
    episodes (int): episodes to run before exiting (default 1).
    task (int): task of every episode; -1 draws it from the episode seed (default -1).
    seed (int): episode ``i`` uses seed ``seed + i`` (default 0).
    plan_timeout (s): wait for a plan before falling back to the reactive action (default 2).
    timeout (s): wait for a simulator answer or a reactive output before giving up (default 10).
    startup_timeout (s): wait for the simulator and the reactive node at start (default 30).
    planner_wait (s): wait for the planner at start; after that, a missing planner means
        fallback decisions (default 5).
    record_dir (str): folder for one MCAP bag per episode (``wtp_meta.recording``); empty: off.
    summary_path (str): write the episode records there as JSON when done; empty: off.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.task import Future
from rclpy.time import Time
from sensor_msgs.msg import Image

from wtp_meta.arbiter import (
    Arbiter,
    ArbiterError,
    ArbiterRun,
    AwaitReactive,
    DecisionRecord,
    EpisodeRecord,
    MetaPolicyFileError,
    PlanOutcome,
    Publish,
    ReactiveOutput,
    RequestPlan,
    ResetWorld,
    StepWorld,
    WorldSnapshot,
    episode_seed,
    load_meta_policy,
    plan_actions,
)
from wtp_meta.atomic import write_json
from wtp_meta.meta_env import MetaConfig
from wtp_msgs.msg import EpisodeSummary, MetaDecision, ReactiveAction, WorldState
from wtp_msgs.srv import Plan, ResetSim, StepSim
from wtp_planner.planner_node import PLAN_SERVICE
from wtp_reactive.reactive_node import ACTION_QOS, ACTION_TOPIC
from wtp_sim import check_env_name, make_env
from wtp_sim.sim_node import IMAGE_QOS, IMAGE_TOPIC, RESET_SERVICE, STATE_TOPIC, STEP_SERVICE

DECISION_TOPIC = "/wtp/meta/decision"
EPISODE_TOPIC = "/wtp/episode"
PLAN_REQUEST_TOPIC = "/wtp/plan/request"
PLAN_RESPONSE_TOPIC = "/wtp/plan/response"
DECISION_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
EPISODE_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""Summaries stay available to a monitor that connects late."""
DRAIN_TIMEOUT_S = 1.0
"""At an episode's end, how long to wait for the last reactive output and image to be recorded."""


class ArbiterNode(Node):
    """The arbiter adapter; ``**kwargs`` go to ``rclpy.node.Node`` (context, parameter_overrides).

    ``finished`` is a future that completes with an :class:`~wtp_meta.arbiter.ArbiterRun` after
    the last episode, or with the exception that stopped the run.

    Raises:
        wtp_meta.arbiter.MetaPolicyFileError: the meta-policy is missing, corrupt or does not fit.
        ValueError: a parameter outside its valid range (the message names it).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_arbiter", **kwargs)
        name = check_env_name(str(self._param("env", "maze")))
        defaults = MetaConfig.for_env(name)
        config = MetaConfig(
            alpha=float(self._param("alpha", defaults.alpha)),
            horizons=tuple(int(k) for k in self._param("horizons", list(defaults.horizons))),
            history=int(self._param("history", defaults.history)),
            ablation=str(self._param("ablation", defaults.ablation)),
            planning_cost=str(self._param("planning_cost", defaults.planning_cost)),
            control_period=float(self._param("control_period", defaults.control_period)),
        )
        self.episodes = int(self._param("episodes", 1))
        task = int(self._param("task", -1))
        self.task = None if task < 0 else task
        self.seed = int(self._param("seed", 0))
        self.plan_timeout = float(self._param("plan_timeout", 2.0))
        self.timeout = float(self._param("timeout", 10.0))
        self.startup_timeout = float(self._param("startup_timeout", 30.0))
        self.planner_wait = float(self._param("planner_wait", 5.0))
        record_dir = str(self._param("record_dir", ""))
        self.summary_path = str(self._param("summary_path", ""))
        if self.episodes < 1 or min(self.plan_timeout, self.timeout, self.startup_timeout) <= 0:
            raise ValueError("episodes must be >= 1 and plan_timeout, timeout, startup_timeout > 0")
        policy_path = str(self._param("meta_policy", ""))
        if not policy_path:
            raise ValueError("parameter meta_policy (the path of a meta_policy.zip) is required")
        env = make_env(name)
        self.arbiter = Arbiter(
            name,
            load_meta_policy(policy_path),
            config,
            max_uncertainty=math.log(int(env.action_space.n)),
            distance_scale=env.distance_scale,
        )
        self.env_name = name
        self.record_dir = Path(record_dir) if record_dir else None
        self._is_image_env = len(env.observation_space.shape) == 3

        self._reset = self.create_client(ResetSim, RESET_SERVICE)
        self._step = self.create_client(StepSim, STEP_SERVICE)
        self._planner = self.create_client(Plan, PLAN_SERVICE)
        self._decision_pub = self.create_publisher(MetaDecision, DECISION_TOPIC, DECISION_QOS)
        self._episode_pub = self.create_publisher(EpisodeSummary, EPISODE_TOPIC, EPISODE_QOS)
        self.create_subscription(ReactiveAction, ACTION_TOPIC, self._on_reactive, ACTION_QOS)
        if self.record_dir is not None and self._is_image_env:
            self.create_subscription(Image, IMAGE_TOPIC, self._on_image, IMAGE_QOS, raw=True)

        self._reactive: dict[tuple[int, int], ReactiveOutput] = {}
        self._waiters: dict[tuple[int, int], Future] = {}
        self._bag: Any = None  # wtp_meta.recording.EpisodeBag of the episode being recorded
        self._bag_episode = -1
        self._images_in_bag = 0
        self.finished = Future()
        self._coroutine = self._run()
        self._start_timer = self.create_timer(0.0, self._start)
        self.get_logger().info(
            f"{name}: {self.episodes} episode(s), planning cost {config.planning_cost}, horizons {config.horizons}"
            + (f", recording to {self.record_dir}" if self.record_dir else "")
        )

    def _param(self, name: str, default: Any) -> Any:
        # dynamic typing: "-p alpha:=1" (an integer on the command line) must work as well as 1.0
        return self.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=True)).value

    # -- the run -------------------------------------------------------------------------------

    def _start(self) -> None:
        self.destroy_timer(self._start_timer)
        # A task of its own: a coroutine callback would hold the timer's callback group until the
        # run ends and could starve the service clients that share it.
        self.executor.create_task(self._coroutine)

    async def _run(self) -> None:
        try:
            await self._wait_for_graph()
            episodes = []
            for episode in range(self.episodes):
                episodes.append(await self._run_episode(episode))
            run = ArbiterRun(episodes, list(self.arbiter.decisions))
            if self.summary_path:
                write_json(self.summary_path, run.to_dict())
            self.finished.set_result(run)
        except Exception as exc:  # reported through `finished`; main() turns it into exit status 1
            self.get_logger().error(f"run stopped: {exc}")
            self.finished.set_exception(exc)

    async def _run_episode(self, episode: int) -> EpisodeRecord:
        steps = self.arbiter.run_episode(episode, self.task, episode_seed(self.seed, episode))
        bag = self._open_bag(episode)
        try:
            answer = None
            while True:
                try:
                    request = steps.send(answer)
                except StopIteration as stop:
                    record: EpisodeRecord = stop.value
                    break
                answer = await self._perform(request)
            if bag is not None:
                await self._drain(episode, record.steps)
        except BaseException:
            if bag is not None:
                bag.discard()  # a broken episode is not kept; earlier bags are complete
            raise
        finally:
            self._bag = None
        if bag is not None:
            bag.close()
        self.get_logger().info(
            f"episode {episode}: task {record.task}, return {record.episode_return:.2f}, {record.steps} steps, "
            f"{'success' if record.success else 'failure'}, options {list(record.option_counts)}, "
            f"fallbacks {record.fallbacks}"
        )
        return record

    async def _perform(self, request) -> Any:
        if isinstance(request, AwaitReactive):
            return await self._await_reactive(request.episode, request.step)
        if isinstance(request, StepWorld):
            response = await self._call(self._step, StepSim.Request(action=[float(request.action)]), self.timeout)
            return self._world(response, f"step with action {request.action}")
        if isinstance(request, RequestPlan):
            return await self._plan(request)
        if isinstance(request, ResetWorld):
            # Outputs of the new episode only exist once the reset is served, so nothing is lost.
            self._reactive.clear()
            reset = ResetSim.Request(
                episode=request.episode,
                task=request.task or 0,
                random_task=request.task is None,
                seed=request.seed,
            )
            return self._world(
                await self._call(self._reset, reset, self.timeout), f"reset of episode {request.episode}"
            )
        if isinstance(request, Publish):
            if isinstance(request.record, DecisionRecord):
                self._publish(DECISION_TOPIC, self._decision_pub, _decision_msg(request.record, self._now()))
            else:
                self._publish(EPISODE_TOPIC, self._episode_pub, _summary_msg(request.record, self._now()))
            return None
        raise ArbiterError(f"unknown arbiter request {request!r}")

    async def _plan(self, request: RequestPlan) -> PlanOutcome:
        t0 = time.perf_counter()
        if not self._planner.service_is_ready():
            return PlanOutcome.unanswered(f"planner unavailable: no {PLAN_SERVICE} server", time.perf_counter() - t0)
        plan_request = Plan.Request(env=self.env_name, state=list(request.state), horizon=request.horizon)
        self._record(PLAN_REQUEST_TOPIC, plan_request)
        response = await self._call(self._planner, plan_request, self.plan_timeout)
        waited = time.perf_counter() - t0
        if response is None:
            return PlanOutcome.unanswered(f"planner timed out after {self.plan_timeout:g} s", waited)
        self._record(PLAN_RESPONSE_TOPIC, response)
        searched = bool(response.status)
        return PlanOutcome(
            actions=plan_actions(list(response.actions), response.action_dim) if response.success else (),
            planning_time_s=_seconds(response.planning_time) if searched else waited,
            searched=searched,
            nodes_expanded=response.nodes_expanded,
            reaches_goal=response.reaches_goal,
            status=response.status,
            message=response.message,
            round_trip_s=waited,
        )

    def _world(self, response, what: str) -> WorldSnapshot:
        if response is None:
            raise ArbiterError(f"the simulator did not answer the {what} within {self.timeout:g} s")
        if not response.success:
            raise ArbiterError(f"the simulator refused the {what}: {response.message}")
        state: WorldState = response.state
        self._record(STATE_TOPIC, state)
        return WorldSnapshot(
            episode=state.episode,
            task=state.task,
            step=state.step,
            state=tuple(state.state),
            distance_to_goal=state.distance_to_goal,
            reward=state.reward,
            terminated=state.terminated,
            truncated=state.truncated,
            in_distribution=state.in_distribution,
        )

    # -- waiting without blocking -------------------------------------------------------------

    async def _wait(self, future: Future, timeout_s: float) -> bool:
        """Whether ``future`` completed within ``timeout_s`` (a one-shot timer, never a blocking spin)."""
        gate = Future()
        future.add_done_callback(lambda _: gate.done() or gate.set_result(True))
        timer = self.create_timer(timeout_s, lambda: gate.done() or gate.set_result(False))
        try:
            return bool(await gate)
        finally:
            self.destroy_timer(timer)

    async def _sleep(self, seconds: float) -> None:
        await self._wait(Future(), seconds)

    async def _call(self, client, request, timeout_s: float):
        future = client.call_async(request)
        if await self._wait(future, timeout_s):
            return future.result()
        client.remove_pending_request(future)
        return None

    async def _await_reactive(self, episode: int, step: int) -> ReactiveOutput:
        key = (episode, step)
        if key not in self._reactive:
            waiter = self._waiters.setdefault(key, Future())
            if not await self._wait(waiter, self.timeout):
                self._waiters.pop(key, None)
                raise ArbiterError(
                    f"no {ACTION_TOPIC} for episode {episode} step {step} within {self.timeout:g} s: "
                    "is reactive_node running on the same ROS_DOMAIN_ID?"
                )
        return self._reactive[key]

    async def _wait_for_graph(self) -> None:
        deadline = time.monotonic() + self.startup_timeout
        while not (self._reset.service_is_ready() and self._step.service_is_ready()):
            if time.monotonic() > deadline:
                raise ArbiterError(
                    f"{RESET_SERVICE} and {STEP_SERVICE} not available after {self.startup_timeout:g} s: "
                    "is sim_node running on the same ROS_DOMAIN_ID?"
                )
            await self._sleep(0.05)
        while self.count_publishers(ACTION_TOPIC) == 0 or self.count_subscribers(STATE_TOPIC) == 0:
            if time.monotonic() > deadline:
                raise ArbiterError(
                    f"no reactive_node on {STATE_TOPIC} -> {ACTION_TOPIC} after {self.startup_timeout:g} s"
                )
            await self._sleep(0.05)
        while self.record_dir is not None and self._is_image_env and self.count_publishers(IMAGE_TOPIC) == 0:
            if time.monotonic() > deadline:
                raise ArbiterError(
                    f"recording images, but nothing publishes {IMAGE_TOPIC} after {self.startup_timeout:g} s"
                )
            await self._sleep(0.05)
        planner_deadline = time.monotonic() + self.planner_wait
        while not self._planner.service_is_ready() and time.monotonic() < planner_deadline:
            await self._sleep(0.05)
        if not self._planner.service_is_ready():
            self.get_logger().warning(f"no {PLAN_SERVICE} server: plan decisions fall back to the reactive action")

    # -- subscriptions and recording -----------------------------------------------------------

    def _on_reactive(self, msg: ReactiveAction) -> None:
        key = (int(msg.episode), int(msg.step))
        if len(msg.action) != 1:
            self.get_logger().warning(f"ignoring a ReactiveAction with {len(msg.action)} action values")
            return
        self._reactive[key] = ReactiveOutput(int(msg.action[0]), float(msg.uncertainty))
        if self._bag is not None and key[0] == self._bag_episode:
            self._record(ACTION_TOPIC, msg)
        waiter = self._waiters.pop(key, None)
        if waiter is not None and not waiter.done():
            waiter.set_result(True)

    def _on_image(self, cdr: bytes) -> None:
        if self._bag is not None:
            self._bag.write_raw(IMAGE_TOPIC, cdr, self._now())
            self._images_in_bag += 1

    def _open_bag(self, episode: int):
        if self.record_dir is None:
            return None
        from wtp_meta.recording import EpisodeBag, episode_bag_path

        self._bag = EpisodeBag(
            episode_bag_path(self.record_dir, self.env_name, episode),
            custom_data={"recorder": "wtp_meta.arbiter_node", "clock": "system time of the arbiter"},
        )
        self._bag_episode, self._images_in_bag = episode, 0
        return self._bag

    async def _drain(self, episode: int, final_step: int) -> None:
        """Wait briefly for the messages of the episode's last state, so that the bag holds them."""
        deadline = time.monotonic() + DRAIN_TIMEOUT_S
        expected_images = final_step + 1 if self._is_image_env else 0
        while time.monotonic() < deadline and (
            (episode, final_step) not in self._reactive or self._images_in_bag < expected_images
        ):
            await self._sleep(0.01)

    def _record(self, topic: str, msg) -> None:
        if self._bag is not None:
            self._bag.write_raw(topic, serialize_message(msg), self._now())

    def _publish(self, topic: str, publisher, msg) -> None:
        self._record(topic, msg)
        publisher.publish(msg)

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    def destroy_node(self) -> None:
        # Ctrl-C mid-episode: unwind the run so an open bag is discarded instead of left half-written.
        self._coroutine.close()
        super().destroy_node()


def _seconds(duration) -> float:
    return duration.sec + duration.nanosec * 1e-9


def _duration(seconds: float):
    return Duration(nanoseconds=round(seconds * 1e9)).to_msg()


def _decision_msg(record: DecisionRecord, stamp_ns: int) -> MetaDecision:
    msg = MetaDecision(
        episode=record.episode,
        meta_step=record.meta_step,
        option=record.option,
        horizon=record.horizon,
        uncertainty=record.uncertainty,
        distance=record.distance,
        cost=record.cost,
        planning_time=_duration(record.planning_time_s),
        steps_executed=record.steps_executed,
        nodes_expanded=record.nodes_expanded,
        fallback=record.fallback,
        fallback_reason=record.fallback_reason,
    )
    msg.header.stamp = _stamp(stamp_ns)
    return msg


def _summary_msg(record: EpisodeRecord, stamp_ns: int) -> EpisodeSummary:
    msg = EpisodeSummary(
        env=record.env,
        episode=record.episode,
        task=record.task,
        episode_return=record.episode_return,
        steps=record.steps,
        meta_steps=record.meta_steps,
        success=record.success,
        option_counts=list(record.option_counts),
        fallbacks=record.fallbacks,
    )
    msg.header.stamp = _stamp(stamp_ns)
    return msg


def _stamp(stamp_ns: int):
    return Time(nanoseconds=stamp_ns).to_msg()


def parameters_from(values: dict[str, Any]) -> list[Parameter]:
    """``parameter_overrides`` for a node from plain values (ints, floats, strings, bools, lists)."""
    return [Parameter(name, value=value) for name, value in values.items()]


def main(args: list[str] | None = None) -> int:
    """Run the episodes, then exit: 0 when all finished, 1 when the run stopped with an error."""
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        try:
            node = ArbiterNode()
        except (MetaPolicyFileError, ValueError) as exc:  # bad parameter or model file: one clear line
            rclpy.logging.get_logger("wtp_arbiter").fatal(str(exc))
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin_until_future_complete(node.finished)
        if node.finished.exception() is not None:
            status = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 130
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv))
