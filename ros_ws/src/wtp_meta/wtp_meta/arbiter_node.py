"""ROS 2 node ``arbiter_node``: the trained meta-policy choosing between reacting and planning.

It runs ``episodes`` episodes of :class:`wtp_meta.arbiter.Arbiter` (all decision logic, cost
accounting and fallback rules live there and in :mod:`wtp_meta.mdp.option`) and exits. This node
only performs the arbiter's requests: ``/wtp/sim/reset`` and ``/wtp/sim/step`` calls (a whole plan
is one step request), waiting for the ``/wtp/reactive/action`` of a decision state, ``/wtp/plan``
calls (asynchronous planning: ``/wtp/plan_action`` goals, with reactive steps while the planner
searches; both through :mod:`wtp_meta.planner_client_node`), and publishing ``/wtp/meta/decision`` (MetaDecision)
per meta-step and ``/wtp/episode`` (EpisodeSummary) per episode. Messages are built with :mod:`wtp_sim.interface.messages`.

The episodes run as one coroutine on the node's executor (``wtp_sim.ros_coroutine.CoroutineDriver``):
every service call is ``call_async`` awaited with a deadline, so no callback ever blocks and the
subscriptions keep being served while a plan is computed.

Faults (docs/ros.md, "Faults and hostile input"): a planner that does not answer makes plan
decisions fall back to the reactive action; a simulator or reactive node that stops answering ends
the episode incomplete, and the run waits up to ``startup_timeout`` for it to be back (bringup
respawns it). Every ReactiveAction is validated and its signature checked
(:mod:`wtp_sim.interface.auth`); an invalid, foreign, forged or replayed one is counted and ignored.

Parameters: :class:`wtp_meta.arbiter.node_config.ArbiterNodeConfig`; the run's counts and the
``/diagnostics`` status: :class:`wtp_meta.arbiter.node_status.ArbiterStatus`.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Any

import torch
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message
from rclpy.task import Future

from wtp_meta.arbiter import (
    Arbiter,
    ArbiterError,
    ArbiterRun,
    AwaitReactive,
    NodeLostError,
    Publish,
    ResetWorld,
    episode_seed,
    load_meta_policy,
)
from wtp_meta.arbiter.node_config import ArbiterNodeConfig
from wtp_meta.arbiter.node_status import ArbiterStatus
from wtp_meta.atomic import write_json
from wtp_meta.mdp import (
    ActUntilPlanned,
    AnchorPlan,
    AwaitPlan,
    ExecuteActions,
    Execution,
    OnPlan,
    PassTime,
    RequestPlan,
    StartPlan,
)
from wtp_meta.mdp.config import TICK_FORGIVEN
from wtp_meta.planner_client_node import PlannerClient
from wtp_meta.recording.recorder_node import EpisodeRecorder
from wtp_msgs.msg import EpisodeSummary, MetaDecision, ReactiveAction
from wtp_msgs.srv import ResetSim, StepSim
from wtp_reactive import load_ensemble
from wtp_sim import EnvConfig, make_env
from wtp_sim.interface import auth, messages, options, topics
from wtp_sim.interface.records import Action, DecisionRecord, EpisodeRecord, ReactiveOutput, WorldSnapshot
from wtp_sim.ros_coroutine import CoroutineDriver
from wtp_sim.ros_runtime import publish_diagnostics, run_node


class _LostError(Exception):
    """A simulator or reactive node that did not answer in time."""


def _qos(topic: topics.Topic) -> QoSProfile:
    return QoSProfile(**topic.qos.rclpy_kwargs())


class ArbiterNode(Node):
    """The arbiter adapter; ``**kwargs`` go to ``rclpy.node.Node`` (context, parameter_overrides).

    ``finished`` is a future that completes with an :class:`~wtp_meta.arbiter.ArbiterRun` after
    the last episode, or with the exception that stopped the run.

    Raises:
        wtp_meta.arbiter.MetaPolicyFileError, wtp_reactive.ModelFileError: a missing, corrupt or
            unfitting model file.
        ValueError: a parameter outside its valid range (the message names it).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__("wtp_arbiter", **kwargs)
        self.config = cfg = options.declare_parameters(self, ArbiterNodeConfig, ParameterDescriptor)
        cfg.check_models()
        torch.set_num_threads(cfg.torch_threads)
        self.auth = auth.node_authenticator(self.get_logger())
        self.env = make_env(cfg.env)
        ensemble, _ = load_ensemble(cfg.ensemble)
        self.arbiter = Arbiter(
            cfg.env,
            load_meta_policy(cfg.meta_policy),
            cfg.meta_config(),
            ensemble.uncertainty_scale,
            self.env.distance_scale,
            keep_decisions=cfg.keep_decisions,
        )
        places = self.arbiter.config.places_agent_on_plan
        self._world_model = make_env(cfg.env, EnvConfig(dynamics=cfg.dynamics)) if places else None
        """Anchored planning, the plan monitor's deviation from the plan: the env with the run's dynamics, to place
        the agent on a plan (the planner's env)."""
        self._planned_from: tuple[int, int, Any] | None = None
        """``(task, variant, state)`` the last plan was made from, when the world model is needed."""
        self._reset = self.create_client(ResetSim, topics.RESET.name)
        self._step = self.create_client(StepSim, topics.STEP.name)
        self._decision_pub = self.create_publisher(MetaDecision, topics.DECISION.name, _qos(topics.DECISION))
        self._episode_pub = self.create_publisher(EpisodeSummary, topics.EPISODE.name, _qos(topics.EPISODE))
        self.create_subscription(
            ReactiveAction, topics.REACTIVE_ACTION.name, self._on_reactive, _qos(topics.REACTIVE_ACTION)
        )
        self.recorder = EpisodeRecorder(self, Path(cfg.record_dir)) if cfg.record_dir else None

        self.status = ArbiterStatus(cfg.episodes, self.get_logger())
        """What the run counts (ignored and refused messages, fallbacks) and whether the planner is lost."""
        timeouts = (cfg.plan_timeout, cfg.lost_planner_timeout)
        self._planner = PlannerClient(
            self, self.auth, self.status, self.env.decode_actions, self._record, timeouts, cfg.lost_planner_probe
        )
        """The planner's service (blocking planning) and action (asynchronous planning)."""
        self._episode: int | None = None
        self._world: WorldSnapshot | None = None
        self._reactive: dict[int, ReactiveOutput] = {}  # step -> output, for the running episode only
        self._decided: tuple[int, ReactiveOutput] | None = None  # the last state's output taken (asynchronous ticks)
        self._episodes_started = 0  # episodes are numbered 0, 1, ... in the order they run
        self._waiters: dict[int, Future] = {}
        self.finished = Future()
        self.driver = CoroutineDriver(self, self._run())
        self._await, self._sleep, self._call = self.driver.wait, self.driver.sleep, self.driver.call
        publish_diagnostics(self, self.status.diagnostics)
        meta = self.arbiter.config
        self.get_logger().info(
            f"{cfg.env}: {cfg.episodes} episode(s), planning cost {meta.planning_cost}, horizons {meta.horizons}"
            + (f", recording to {cfg.record_dir}" if cfg.record_dir else "")
        )

    # -- the run -------------------------------------------------------------------------------

    async def _run(self) -> None:
        cfg = self.config
        try:
            await self._wait_for_graph(cfg.startup_timeout, "at start-up")
            episodes: list[EpisodeRecord] = []
            for episode in range(cfg.episodes):
                record = await self._run_episode(episode)
                episodes.append(record)
                self.status.episode_finished(record)
                if not record.complete:
                    await self._wait_for_graph(cfg.startup_timeout, f"after episode {episode} was cut short")
            status = self.status
            run = ArbiterRun(episodes, list(self.arbiter.decisions), status.ignored_messages, dict(status.refused))
            if cfg.summary_path:
                write_json(cfg.summary_path, run.to_dict())
            self.finished.set_result(run)
        except Exception as exc:  # reported through `finished`; main() turns it into exit status 1
            self.get_logger().error(f"run stopped: {exc}")
            self.finished.set_exception(exc)

    async def _run_episode(self, episode: int) -> EpisodeRecord:
        cfg = self.config
        steps = self.arbiter.run_episode(episode, None if cfg.task < 0 else cfg.task, episode_seed(cfg.seed, episode))
        self._episode, self._world = episode, None
        self._episodes_started = episode + 1
        self._reactive.clear()
        if self.recorder is not None:
            self.recorder.open(episode)
        answer: Any = None
        lost: NodeLostError | None = None
        try:
            while True:
                try:
                    request = steps.throw(lost) if lost is not None else steps.send(answer)
                except StopIteration as stop:
                    record: EpisodeRecord = stop.value
                    break
                lost = None
                try:
                    answer = await self._perform(request)
                except _LostError as exc:
                    self.get_logger().error(f"episode {episode}: {exc}; the episode ends incomplete")
                    lost, answer = NodeLostError(str(exc)), None
            if self.recorder is not None:
                await self.recorder.drain(record.meta_steps, self._sleep)
        except BaseException:
            if self.recorder is not None:
                self.recorder.discard()  # a broken episode is not kept; earlier bags are complete
            raise
        if self.recorder is not None:
            self.recorder.close()
        self._episode = None
        self._reactive.clear()
        self.get_logger().info(
            f"episode {episode}: task {record.task}, return {record.episode_return:.2f}, {record.steps} steps, "
            f"{'success' if record.success else 'failure'}, options {list(record.option_counts)}, "
            f"fallbacks {record.fallbacks}"
            + ("" if record.complete else ", INCOMPLETE")
            + (f", invalid: {record.invalid_reason}" if record.invalid_reason and record.complete else "")
        )
        return record

    async def _perform(self, request: Any) -> Any:
        if isinstance(request, AwaitReactive):
            return await self._await_reactive(request.step)
        if isinstance(request, ExecuteActions):
            return await self._execute(request)
        meta = self.arbiter.config
        if isinstance(request, RequestPlan):
            assert self._world is not None
            delay = meta.planning_delay(request.horizon)
            state, env = self._world.state, self.config.env
            self._remember_plan_start(delay)
            return await self._planner.plan(self._call, env, state, request.horizon, meta.planner_model, delay)
        if isinstance(request, StartPlan):
            assert self._world is not None
            self._planner.start(self.config.env, self._world.state, request.horizon, meta.planner_model)
            self._remember_plan_start(0)
            return None
        if isinstance(request, (AnchorPlan, OnPlan)):  # where the agent is on the plan, by the planner's env
            assert self._world is not None and self._world_model is not None and self._planned_from is not None
            model, (task, variant, start) = self._world_model, self._planned_from
            _, _, now = model.decode_state_vector(self._world.state)
            if isinstance(request, AnchorPlan):
                return model.anchor_index(task, variant, start, request.actions, now, meta.planner_model)
            return model.off_plan(task, variant, start, request.actions, request.index, now, meta.planner_model)
        if isinstance(request, AwaitPlan):
            return await self._planner.outcome(self._await, request.cancel)
        if isinstance(request, PassTime):
            return await self._act_reactively(request.ticks)
        if isinstance(request, ActUntilPlanned):
            return await self._act_until_planned()
        if isinstance(request, ResetWorld):
            return await self._reset_world(request)
        if isinstance(request, Publish):
            self._publish(request.record)
            return None
        raise ArbiterError(f"unknown arbiter request {request!r}")

    def _remember_plan_start(self, delay: int) -> None:
        """The state a plan is made from (after ``delay`` idle ticks), when anchoring or the monitor needs it."""
        if self._world_model is not None and self._world is not None:
            task, variant, state = self._world_model.decode_state_vector(self._world.state)
            if delay:
                state = self._world_model.idle_state(task, variant, state, delay)
            self._planned_from = (task, variant, state)

    async def _reset_world(self, request: ResetWorld) -> WorldSnapshot:
        reset = ResetSim.Request(
            episode=request.episode,
            task=request.task or 0,
            random_task=request.task is None,
            seed=request.seed,
        )
        # A reset can be sent again (the same episode, task and seed): right after a respawn the dead
        # simulator's service can still look ready, and a request sent to it is never answered.
        deadline = time.monotonic() + max(self.config.startup_timeout, self.config.timeout)
        while (response := await self._call(self._reset, self.auth.sign(reset), self.config.timeout)) is None:
            if time.monotonic() >= deadline:
                raise _LostError(f"the simulator did not answer the reset within {self.config.timeout:g} s")
            self.get_logger().warning(f"the simulator did not answer the reset of episode {request.episode}: again")
        self._check_answer(response, reset, "simulator's reset")
        if not response.success:
            raise ArbiterError(f"the simulator refused the reset of episode {request.episode}: {response.message}")
        self._record(topics.STATE, response.state)
        self._world = messages.snapshot(response.state)
        return self._world

    async def _execute(self, request: ExecuteActions) -> Execution:
        dim = self.env.action_dim
        step = StepSim.Request(
            actions=messages.flatten_actions(request.actions, dim),
            action_dim=dim,
            observe=True,
            idle_ticks=request.idle_ticks,  # blocking planning's time passes in the world first
        )
        response = await self._call(self._step, self.auth.sign(step), self.config.timeout)
        if response is None:
            raise _LostError(f"the simulator did not answer a step within {self.config.timeout:g} s")
        self._check_answer(response, step, "simulator's step")
        self.status.refused["sim"] = int(response.refused)
        if not response.success:
            raise _LostError(f"the simulator refused the step ({response.message})")
        snapshots = []
        for state in response.states:
            self._record(topics.STATE, state)
            snapshots.append(messages.snapshot(state))
        if not snapshots:
            raise _LostError("the simulator answered a step without any state")
        self._world = snapshots[-1]
        last = snapshots[-1]
        deviations = tuple(s.deviated for s in snapshots)  # what an interruptible plan's monitor reads
        return Execution(
            tuple(s.reward for s in snapshots), last.terminated, last.truncated, tuple(snapshots), (), deviations
        )

    async def _act_reactively(self, ticks: int) -> Execution:
        """Asynchronous planning: one reactive step per tick while the planner searches (as the gym bridge)."""
        actions: list[Action] = []
        snapshots: list[WorldSnapshot] = []
        for _ in range(ticks):
            if await self._reactive_step(actions, snapshots):
                break
        return _meanwhile(actions, snapshots)

    async def _act_until_planned(self) -> Execution:
        """Asynchronous planning in latency mode, in real time: tick n starts n control periods after the goal
        was sent (plus the thousandth of a period ``planning_ticks`` forgives), and the agent takes a reactive
        step in every tick that starts before the plan is in, so a goal whose result comes t seconds after
        its sending costs ceil(t / control period) steps, the gym bridge's count for a search of t seconds.
        The steps are taken as their ticks start while the goal runs; ticks the graph could not keep up
        with (a step's round trip longer than a period) are caught up once the result is in, before the
        plan's timetable runs: the world here moves only when stepped."""
        period = self.arbiter.config.control_period
        actions: list[Action] = []
        snapshots: list[WorldSnapshot] = []
        while not await self._planner.arrived_by(self._await, (len(actions) + TICK_FORGIVEN) * period):
            if await self._reactive_step(actions, snapshots):
                return _meanwhile(actions, snapshots)
        due = max(0, math.ceil(self._planner.arrival_s() / period - TICK_FORGIVEN))
        while len(actions) < due:
            if await self._reactive_step(actions, snapshots):
                break
        return _meanwhile(actions, snapshots)

    async def _reactive_step(self, actions: list[Action], snapshots: list[WorldSnapshot]) -> bool:
        """One reactive step of the world while a plan is made, appended to ``actions`` and ``snapshots``;
        True if the episode ended."""
        assert self._world is not None
        step = self._world.step
        decided = self._decided
        reactive = decided[1] if decided is not None and decided[0] == step else await self._await_reactive(step)
        execution = await self._execute(ExecuteActions((reactive.action,)))
        actions.append(reactive.action)
        snapshots += execution.snapshots
        return execution.done

    def _check_answer(self, response: Any, request: Any, what: str) -> None:
        """Raise _LostError for an answer that is not the authentic one to ``request`` (it counts as none)."""
        reason = self.auth.check(response, None, answers=request.sequence)
        if reason:
            self.status.refuse(reason, what, self.auth.refused_total)
            raise _LostError(f"a {reason} answer stood in for the {what} (refused)")

    def _publish(self, record: DecisionRecord | EpisodeRecord) -> None:
        stamp = self.get_clock().now().nanoseconds
        if isinstance(record, DecisionRecord):
            if self.recorder is None and self._decision_pub.get_subscription_count() == 0:
                return  # volatile topic: a subscriber that is not matched now would not get it either
            msg = messages.fill(MetaDecision(), messages.meta_decision(record, stamp, self.env.action_dim))
            self._record(topics.DECISION, msg)
            self._decision_pub.publish(msg)
        else:
            msg = messages.fill(EpisodeSummary(), messages.episode_summary(record, stamp))
            self._record(topics.EPISODE, msg)
            self._episode_pub.publish(msg)

    def _record(self, topic: topics.Topic, msg: Any) -> None:
        if self.recorder is not None:
            self.recorder.write(topic.name, serialize_message(msg))

    async def _await_reactive(self, step: int) -> ReactiveOutput:
        if step not in self._reactive:
            waiter = self._waiters.setdefault(step, Future())
            arrived = await self._await(waiter, self.config.timeout)
            self._waiters.pop(step, None)
            if not arrived:
                raise _LostError(
                    f"no {topics.REACTIVE_ACTION.name} for step {step} within {self.config.timeout:g} s "
                    "(is reactive_node running on the same ROS_DOMAIN_ID?)"
                )
        output = self._reactive.pop(step)
        self._decided = (step, output)
        return output

    async def _wait_for_graph(self, timeout_s: float, when: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not (self._reset.service_is_ready() and self._step.service_is_ready()):
            if time.monotonic() > deadline:
                raise ArbiterError(
                    f"{topics.RESET.name} and {topics.STEP.name} not available {when} after {timeout_s:g} s: "
                    "is sim_node running on the same ROS_DOMAIN_ID?"
                )
            await self._sleep(0.05)
        while (
            self.count_publishers(topics.REACTIVE_ACTION.name) == 0
            or self.count_subscribers(topics.OBSERVATION.name) == 0
        ):
            if time.monotonic() > deadline:
                raise ArbiterError(
                    f"no reactive_node ({topics.OBSERVATION.name} -> {topics.REACTIVE_ACTION.name}) {when} "
                    f"after {timeout_s:g} s"
                )
            await self._sleep(0.05)
        if self.recorder is not None:
            await self.recorder.wait_for_sources(deadline, self._sleep)
        planner_deadline = time.monotonic() + self.config.planner_wait
        asynchronous = self.arbiter.config.asynchronous
        while not self._planner.ready(asynchronous) and time.monotonic() < planner_deadline:
            await self._sleep(0.05)
        if not self._planner.ready(asynchronous):
            served = topics.PLAN_ACTION.name if asynchronous else topics.PLAN.name
            self.status.planner_gone(f"no {served} server {when}")

    # -- subscriptions -----------------------------------------------------------------------------

    def _on_reactive(self, msg: ReactiveAction) -> None:
        reason = self.auth.check(msg, "reactive")
        if reason:
            self.status.refuse(reason, f"{topics.REACTIVE_ACTION.name} message", self.auth.refused_total)
            return
        try:
            episode, step = int(msg.episode), int(msg.step)
            if 0 <= episode < self._episodes_started and episode != self._episode:
                return  # our reactive node's late answer for a state of an earlier episode nobody needed: not foreign
            if episode != self._episode:
                raise ValueError(f"episode {episode} is not the running episode {self._episode}")
            output = messages.reactive_output(msg, self.env.decode_actions, self.env.action_dim)
        except ValueError as exc:
            self.status.ignore(f"a {topics.REACTIVE_ACTION.name} message: {exc}")
            return
        if step in self._reactive:
            self.status.ignore(f"a second {topics.REACTIVE_ACTION.name} for episode {episode} step {step}")
            return
        self._reactive[step] = output
        self.status.refused["reactive"] = int(msg.refused)
        if self.recorder is not None:
            self.recorder.write(topics.REACTIVE_ACTION.name, serialize_message(msg))
        waiter = self._waiters.get(step)
        if waiter is not None and not waiter.done():
            waiter.set_result(True)

    def destroy_node(self) -> None:
        # Ctrl-C mid-episode: unwind the run so an open bag is discarded instead of left half-written.
        self.driver.close()
        self._planner.destroy()
        super().destroy_node()


def _meanwhile(actions: list[Action], snapshots: list[WorldSnapshot]) -> Execution:
    """The reactive steps taken while a plan was made, as the option layer's Execution (none: nothing ran)."""
    if not snapshots:
        return Execution((), False, False)
    last = snapshots[-1]
    rewards = tuple(s.reward for s in snapshots)
    return Execution(rewards, last.terminated, last.truncated, tuple(snapshots), actions=tuple(actions))


def main(args: list[str] | None = None) -> int:
    """Run the episodes, then exit: 0 all finished, 1 the run stopped with an error, 2 a bad parameter
    or model file, 128 + n on signal n (130 for Ctrl-C; the open episode's bag is discarded)."""
    return run_node("wtp_arbiter", ArbiterNode, (RuntimeError, ValueError), args, finished=lambda node: node.finished)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
