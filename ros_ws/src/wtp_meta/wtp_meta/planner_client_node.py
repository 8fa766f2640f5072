"""The arbiter's client of the planner: the ``/wtp/plan`` service and the ``/wtp/plan_action`` action.

Part of ``arbiter_node``, not a node of its own (the ``_node`` in the name marks a module that
imports ROS; tests/ros/test_layering.py). :class:`PlannerClient` turns the planner's answers into
:class:`~wtp_sim.interface.records.PlanOutcome` the same way for both: signed requests (:mod:`wtp_sim.interface.auth`),
a forged or replayed answer refused and counted, invalid actions ignored and counted, the planner
lost after a missing answer and back after the next one.

* Blocking planning (:class:`wtp_meta.mdp.RequestPlan`) calls the service (:meth:`PlannerClient.plan`):
  the agent waits for the plan, and a service call costs a tenth of an action goal's round trip
  (docs/ros_action.md).
* Asynchronous planning (:class:`~wtp_meta.mdp.StartPlan`, then :class:`~wtp_meta.mdp.AwaitPlan`)
  sends an action goal (:meth:`PlannerClient.start`), which the planner searches while the arbiter
  steps the world, and awaits it (:meth:`PlannerClient.outcome`) until ``plan_timeout`` after the
  start; in latency mode the arbiter acts once per control period until the goal's result is in
  (:meth:`PlannerClient.arrived_by`). One goal at a time; its acceptance and result arrive through done callbacks that fill one
  outcome future. A goal no longer needed is cancelled: the time ran out (the planner then counts as
  lost, as for the service), or the episode ended while the plan was made (``cancel``). It answers
  ``PlanOutcome.cancelled_by_requester``, which the episode's record counts (``cancellations``).
  While the planner is lost and its action reads not ready, a goal is still sent once every
  ``lost_planner_probe`` seconds (a probe; the decisions in between fall back at once): Fast DDS's
  readiness check can read false for a long while although the planner serves, and without the probe
  a planner marked lost at start would never get a goal again. An authentic answer brings the planner
  back, and so does the late result of a goal given up on if its search finished (not one the planner
  ended because it was cancelled: a planner too slow for ``plan_timeout`` stays lost).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.task import Future

from wtp_meta.arbiter.node_status import ArbiterStatus
from wtp_msgs.action import Plan as PlanAction
from wtp_msgs.srv import Plan
from wtp_sim.interface import auth, messages, topics
from wtp_sim.interface.records import Action, PlanOutcome

PLAN_FIELDS = ("env", "state", "horizon", "model", "delay", "sequence", "mac")
"""Fields a goal shares with ``srv/Plan``'s request (bags record goals as requests: one plan topic type)."""
RESULT_FIELDS = (
    "success",
    "message",
    "status",
    "actions",
    "action_dim",
    "nodes_expanded",
    "reaches_goal",
    "planning_time",
    "refused",
    "sequence",
    "mac",
)
"""Fields a result shares with ``srv/Plan``'s response."""


class PlannerClient:
    """The planner's service and action, as the arbiter uses them (module docstring).

    Args:
        node: the arbiter node (its executor runs the callbacks).
        authenticator: signs the requests and checks the answers.
        status: the run's counts (refused and ignored answers, the planner lost and back).
        decode_actions: the env's ``decode_actions`` (checks an answer's actions).
        record: ``record(topic, message)`` puts a message into the episode's bag.
        timeouts: seconds to wait for a plan, and while the planner is lost (``plan_timeout``,
            ``lost_planner_timeout``).
        probe_interval_s: seconds between the goals sent while the planner is lost and its action reads not
            ready (``lost_planner_probe``; module docstring).
    """

    def __init__(
        self,
        node: Node,
        authenticator: auth.Authenticator,
        status: ArbiterStatus,
        decode_actions: Callable[[Sequence[float], int], Sequence[Action]],
        record: Callable[[topics.Topic, Any], None],
        timeouts: tuple[float, float],
        probe_interval_s: float = 1.0,
    ) -> None:
        self._timeouts = timeouts
        self._probe_interval_s = probe_interval_s
        self._probed_s: float | None = None  # when the last goal was sent while the planner was lost
        self._service = node.create_client(Plan, topics.PLAN.name)
        self._action = ActionClient(node, PlanAction, topics.PLAN_ACTION.name)
        self._auth, self._status, self._decode, self._record = authenticator, status, decode_actions, record
        self._goal: _Goal | None = None

    def ready(self, asynchronous: bool) -> bool:
        """Whether the planner's side the run uses is up: the action for asynchronous planning, else the
        service (discovered apart, so checked apart; waiting for both would let a late discovery of the
        unused one mark the planner lost at start).

        A service call falls back at once while the service reads not ready (and the planner counts as
        lost). An action goal falls back at once only while the planner is known to be lost (not there at
        start, or a request unanswered since its last answer), and even then one goal every
        ``lost_planner_probe`` seconds is sent (a probe); otherwise it is sent even when the action's
        readiness reads false: under load Fast DDS's check (matched endpoints against the graph's count)
        reads false for a while although the planner serves (a loaded clean-clone CI run saw 16 of 22
        plans fall back so), and a goal to a planner that is really gone costs one ``plan_timeout``
        before the planner counts as lost. The service keeps the immediate fallback:
        with it a killed planner costs nothing while bringup respawns it (the respawn tests' budget).
        """
        return bool(self._action.server_is_ready() if asynchronous else self._service.service_is_ready())

    def _timeout(self) -> float:
        return self._timeouts[1] if self._status.planner_lost else self._timeouts[0]

    def destroy(self) -> None:
        self._action.destroy()

    # -- blocking planning: the service ------------------------------------------------------------

    async def plan(
        self, call: Callable[..., Any], env: str, state: Any, horizon: int, model: str = "snapshot", delay: int = 0
    ) -> PlanOutcome:
        """One plan from the service; ``call(client, request, timeout_s)`` is the driver's awaited call
        (``model``, ``delay``: :func:`wtp_sim.interface.messages.plan_request`)."""
        t0, timeout_s = time.perf_counter(), self._timeout()
        if not self._service.service_is_ready():
            self._status.planner_gone(f"no {topics.PLAN.name} server")
            return PlanOutcome.unanswered(
                f"planner unavailable: no {topics.PLAN.name} server", time.perf_counter() - t0
            )
        request = self._auth.sign(
            messages.fill(Plan.Request(), messages.plan_request(env, state, horizon, model, delay))
        )
        self._record(topics.PLAN_REQUEST, request)
        response = await call(self._service, request, timeout_s)
        waited = time.perf_counter() - t0
        if response is None:
            self._status.planner_gone(f"no answer within {timeout_s:g} s")
            return PlanOutcome.unanswered(f"planner timed out after {timeout_s:g} s", waited)
        return self._outcome_of(response, request.sequence, waited, response)

    # -- asynchronous planning: the action ---------------------------------------------------------

    def start(self, env: str, state: Any, horizon: int, model: str = "snapshot") -> None:
        """Send the goal of a search from ``state`` (a state vector) with ``horizon`` and the planner ``model``
        (an asynchronous plan starts at the decision: no delay)."""
        self._goal = goal = _Goal(time.perf_counter())
        if self._status.planner_lost and not self._action.server_is_ready():
            if self._probed_s is not None and goal.started - self._probed_s < self._probe_interval_s:
                goal.finish(PlanOutcome.unanswered(f"planner unavailable: no {topics.PLAN_ACTION.name} server", 0.0))
                return
            self._probed_s = goal.started  # a probe: the readiness check can read false while the planner serves
        goal.request = self._auth.sign(
            messages.fill(PlanAction.Goal(), messages.plan_request(env, state, horizon, model))
        )
        self._record(topics.PLAN_REQUEST, _copy(goal.request, Plan.Request(), PLAN_FIELDS))
        self._action.send_goal_async(goal.request).add_done_callback(lambda sent: self._on_sent(goal, sent))

    async def arrived_by(self, wait: Callable[[Future, float], Any], offset_s: float) -> bool:
        """Whether the started goal's outcome is in ``offset_s`` after its sending (waits until then, or
        until it arrives). Also True past ``plan_timeout``: :meth:`outcome` then gives up on it."""
        goal = self._goal
        assert goal is not None, "arrived_by() without start()"
        limit = min(offset_s, self._timeout())
        while not goal.result.done() and goal.waited() < limit:
            # a stand-in woken by the outcome: the driver's watchdog cancels what it waits on at the timeout,
            # and the outcome itself must stay uncancelled for outcome()
            woken = Future()
            goal.result.add_done_callback(lambda _, woken=woken: woken.done() or woken.set_result(True))
            await wait(woken, limit - goal.waited())
        return goal.result.done() or goal.waited() >= self._timeout()

    def arrival_s(self) -> float:
        """Seconds from the started goal's sending to its outcome (to now, if it is not in: timed out)."""
        goal = self._goal
        assert goal is not None, "arrival_s() without start()"
        return goal.arrived_s if goal.arrived_s is not None else goal.waited()

    async def outcome(self, wait: Callable[[Future, float], Any], cancel: bool) -> PlanOutcome:
        """The started goal's outcome; cancels the goal when ``cancel`` (no longer needed) or past the timeout."""
        goal, self._goal, timeout_s = self._goal, None, self._timeout()
        assert goal is not None, "outcome() without start()"
        if not cancel:
            await wait(goal.result, max(timeout_s - goal.waited(), 0.0))
        if goal.result.done() and not goal.result.cancelled():
            outcome: PlanOutcome = goal.result.result()
            return outcome
        goal.abandon()  # cancels it now if accepted, else as soon as it is
        if cancel:
            return PlanOutcome.cancelled_by_requester(
                "cancelled: the episode ended while the plan was made", goal.waited()
            )
        self._status.planner_gone(f"no plan result within {timeout_s:g} s")
        return PlanOutcome.cancelled_by_requester(
            f"planner timed out after {timeout_s:g} s (goal cancelled)", goal.waited()
        )

    def _on_sent(self, goal: _Goal, sent: Future) -> None:
        handle = None if sent.cancelled() else sent.result()
        if handle is None or not handle.accepted:
            if not goal.result.done():
                goal.finish(PlanOutcome((), goal.waited(), searched=False, message="planner rejected the goal"))
            return
        goal.handle = handle
        if goal.abandoned:  # given up on before the planner accepted it
            handle.cancel_goal_async()
            return
        handle.get_result_async().add_done_callback(lambda done: self._on_result(goal, done))

    def _on_result(self, goal: _Goal, done: Future) -> None:
        if done.cancelled() or done.result() is None:
            return
        if goal.abandoned or goal.result.done():  # too late to be used; a search that finished shows the planner serves
            late = done.result()
            if late.status == GoalStatus.STATUS_SUCCEEDED and not self._auth.check(
                late.result, None, answers=goal.request.sequence
            ):
                self._status.planner_back()
            return
        waited = goal.waited()  # the round trip, and when the agent's ticks stop (before the answer is checked)
        goal.finish(self._outcome_of(done.result().result, goal.request.sequence, waited, None), waited)

    # -- both ------------------------------------------------------------------------------------

    def _outcome_of(self, answer: Any, sequence: int, waited: float, as_response: Any) -> PlanOutcome:
        """The outcome of an authentic answer to request ``sequence`` (a refused one counts as none)."""
        reason = self._auth.check(answer, None, answers=sequence)
        if reason:
            self._status.refuse(reason, "plan answer", self._auth.refused_total)
            return PlanOutcome.unanswered(f"a {reason} plan answer was refused", waited)
        self._status.refused["planner"] = int(answer.refused)
        self._status.planner_back()
        self._record(
            topics.PLAN_RESPONSE,
            as_response if as_response is not None else _copy(answer, Plan.Response(), RESULT_FIELDS),
        )
        try:
            return messages.plan_outcome(answer, self._decode, waited)
        except ValueError as exc:
            self._status.ignore(f"a plan response with invalid actions: {exc}")
            return PlanOutcome((), waited, searched=False, message=f"invalid plan actions: {exc}", round_trip_s=waited)


class _Goal:
    """One goal of asynchronous planning: its request, handle once accepted, and outcome future."""

    def __init__(self, started: float) -> None:
        self.started = started
        self.request: Any = None
        self.handle: Any = None
        self.result = Future()
        self.abandoned = False
        self.arrived_s: float | None = None
        """Seconds from the sending to the outcome, once it is in."""

    def waited(self) -> float:
        return time.perf_counter() - self.started

    def finish(self, outcome: PlanOutcome, arrived_s: float | None = None) -> None:
        self.arrived_s = self.waited() if arrived_s is None else arrived_s
        self.result.set_result(outcome)

    def abandon(self) -> None:
        """No longer needed: cancel it (a late acceptance or result of it is then ignored)."""
        self.abandoned = True
        if self.handle is not None:
            self.handle.cancel_goal_async()  # the planner stops at its next slice; its answer is not awaited


def _copy(source: Any, target: Any, fields: tuple[str, ...]) -> Any:
    for name in fields:
        setattr(target, name, getattr(source, name))
    return target
