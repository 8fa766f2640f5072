"""One meta-step, written once: run the chosen option, charge it, record it.

This is the option semantics of the paper, shared by the gym bridge (:class:`~wtp_meta.mdp.MetaEnv`,
which PPO trains on), the ROS arbiter (:class:`wtp_meta.arbiter.Arbiter`) and, through their
records, the recorders. It is written *sans-IO*: :func:`run_option` is a generator that yields
what it needs done and receives each answer through ``send``:

* :class:`RequestPlan` (plan options, blocking planning) -> a :class:`~wtp_sim.interface.records.PlanOutcome`;
* :class:`StartPlan` then :class:`AwaitPlan` (plan options, asynchronous planning) -> None, then the
  started search's :class:`~wtp_sim.interface.records.PlanOutcome`;
* :class:`ExecuteActions` -> an :class:`Execution` (the world let its ``idle_ticks`` pass, ran the
  actions in order and stopped early only when its episode ended);
* :class:`AnchorPlan` (``anchored`` planning) -> the index of the plan's action to go on from;
* :class:`OnPlan` (interruptible plans with ``deviation="plan"``) -> whether the agent is off the plan;
* :class:`PassTime` (asynchronous planning only) -> an :class:`Execution` of the reactive steps
  the agent took while the plan was being made; :class:`ActUntilPlanned` (asynchronous planning
  with ``planning_cost="latency"``) the same, for as long as the search runs.

Semantics, with ``u``, ``d`` the reactive uncertainty and distance at the decision state:

* ``0`` reactive: the reactive action runs for one world step. Cost -1.
* ``1, 2, 3`` short / medium / long plan of horizon ``k``: the planner searches from the current
  state, then the plan runs open loop. Cost ``-alpha * k`` (``planning_cost="alpha"``) or
  ``-planning_time / control_period`` (``"latency"``), plus -1 per executed world step, added in
  that order (so the same episode sums to the same float everywhere).
* Fallback: a plan option that yields no action (the planner found nothing better than the
  current state, refused the request, is unavailable or timed out) takes the reactive action for
  one step; it is still charged its planning cost (in latency mode the time waited for an answer),
  and the record says why (:func:`fallback_reason`).

Time passing while planning (issue 24; ``MetaConfig.planning``): a plan takes
``ceil(planning cost)`` world ticks (:meth:`MetaConfig.planning_ticks`). ``blocking`` (the
paper's model): the agent stands still meanwhile: the option's :class:`ExecuteActions` carries those
ticks (``idle_ticks``), and whoever answers it lets them pass before the actions run (in a static
world nothing changes, so every result is the paper setting's); the option is charged as above. ``async``: the agent keeps acting, one reactive
step per tick (:class:`PassTime`), and the plan, computed from the decision state, is a
timetable: its first actions were meant for the ticks already spent, so the rest of it (from
action ``ticks`` on) runs from wherever the agent is. The search is started (:class:`StartPlan`)
before the ticks and awaited after them (:class:`AwaitPlan`), so a driver can search while the
agent acts (the ROS arbiter sends an action goal); with ``planning_cost="alpha"`` the ticks are
known up front, and if the episode ends during them the plan is no longer needed
(``AwaitPlan(cancel=True)``: the driver may cancel a search still running; the record is not a
fallback). With ``"latency"`` the ticks are the planning time itself (:class:`ActUntilPlanned`):
the gym bridge, in simulated time, lets ``ceil(measured time / control period)`` ticks pass; the
ROS arbiter acts once per control period, in real time, until the goal's result is in (and
cancels it if the episode ends first). The option is charged -1 per world step,
reactive or planned, and no planning cost: the planning time is the ticks the agent spent acting,
not on top of them. A plan shorter than the ticks leaves nothing to run; an empty plan with no
ticks (alpha 0) falls back as above. ``anchored``: asynchronous planning whose plan, once in, goes
on from where the agent now is on it, not from the timetable's index (:class:`AnchorPlan`: the
action after the plan's predicted state nearest the agent, within the env's ``anchor_tolerance``;
nothing runs if the agent is off the plan); charged as ``async``.

:class:`EpisodeAccount` adds the records of one episode up into its
:class:`~wtp_sim.interface.records.EpisodeRecord`; :func:`drive` runs any such generator against a plain
``perform(request) -> answer`` function.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any, TypeVar

from wtp_meta.mdp.config import MetaConfig
from wtp_sim.interface.records import (
    OPTIONS,
    REACTIVE,
    Action,
    DecisionRecord,
    EpisodeRecord,
    PlanOutcome,
    ReactiveOutput,
    WorldSnapshot,
)


@dataclass(frozen=True)
class RequestPlan:
    """Plan from the current world state with this horizon; answered with a PlanOutcome (never an exception)."""

    horizon: int


@dataclass(frozen=True)
class StartPlan:
    """Asynchronous planning: start a search from the current world state with this horizon; answered with None."""

    horizon: int


@dataclass(frozen=True)
class AwaitPlan:
    """The outcome of the search :class:`StartPlan` started (a PlanOutcome, never an exception).

    ``cancel``: the plan is no longer needed (the episode ended while it was made); a driver whose
    search still runs may cancel it and answer ``PlanOutcome.cancelled_by_requester``.
    """

    cancel: bool = False


@dataclass(frozen=True)
class ExecuteActions:
    """Execute these world actions in order, stopping when the episode ends; answered with an Execution."""

    actions: tuple[Action, ...]
    planned: bool = False
    """The actions are a plan's (not the reactive action, nor a fallback to it)."""
    idle_ticks: int = 0
    """World ticks to pass first, the agent standing still: the planning time of blocking planning."""


@dataclass(frozen=True)
class PassTime:
    """Asynchronous planning: the agent acts reactively for ``ticks`` world steps (fewer if the episode ends).

    Answered with an Execution whose ``actions`` are the reactive actions taken.
    """

    ticks: int


@dataclass(frozen=True)
class ActUntilPlanned:
    """Asynchronous planning with ``planning_cost="latency"``: the agent acts reactively, one step per tick,
    until the search :class:`StartPlan` started is done (fewer steps if the episode ends first).

    Answered with an Execution whose ``actions`` are the reactive actions taken. The gym bridge, in
    simulated time, takes ``ceil(measured planning time / control period)`` steps; the ROS arbiter, in
    real time, one per control period from the goal's sending (the first at once) while the goal runs.
    """

    horizon: int


@dataclass(frozen=True)
class AnchorPlan:
    """Anchored asynchronous planning: where the agent, after acting while the plan was made, now is on the plan
    ``actions`` (made from the state of the :class:`StartPlan`).

    Answered with the index of the action to go on from (``TaskEnv.anchor_index``; ``len(actions)``: off the
    plan, nothing to run). Both drivers answer it with the same env method on the same states.
    """

    actions: tuple[Action, ...]


@dataclass(frozen=True)
class OnPlan:
    """Interruptible plans with ``deviation="plan"``: whether the agent is now away from the state the plan
    ``actions`` (made from the state of the last plan request) predicted after its first ``index`` actions.

    Answered with a bool (``TaskEnv.off_plan``), True when off the plan; both drivers answer it with the same
    env method on the same states.
    """

    actions: tuple[Action, ...]
    index: int


@dataclass(frozen=True)
class Execution:
    """What executing actions did to the world.

    Attributes:
        rewards: the world reward of each executed action (fewer than sent if the episode ended).
        terminated: the goal was reached.
        truncated: the time limit was reached.
        snapshots: the world after each executed action, when the executor has them (the ROS graph).
        actions: the actions the executor chose itself (the reactive steps of :class:`PassTime`).
        deviations: per executed action, whether the world did other than the action asked (action noise
            changed it, or a moving obstacle blocked it; ``TaskEnv.deviated``): the gym bridge's with
            interruptible plans, the graph's from ``WorldState.deviated``.
    """

    rewards: tuple[float, ...]
    terminated: bool
    truncated: bool
    snapshots: tuple[WorldSnapshot, ...] = ()
    actions: tuple[Action, ...] = ()
    deviations: tuple[bool, ...] = ()

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


OptionRequest = RequestPlan | StartPlan | AwaitPlan | ExecuteActions | PassTime | ActUntilPlanned | AnchorPlan | OnPlan
OptionAnswer = PlanOutcome | Execution | int | None
"""None answers StartPlan; an int, AnchorPlan; a bool, OnPlan."""


class OptionError(ValueError):
    """A meta-action outside the option set."""


CONTINUE = len(OPTIONS)
"""Meta-action of interruptible plans (``MetaConfig.interrupt``): run the running plan's next action.
With no plan running it is the reactive option (:class:`wtp_meta.mdp.interrupt.PlanRunner`)."""


def check_option(option: Any, interrupt: bool = False) -> int:
    """``option`` as a meta-action index (CONTINUE too if ``interrupt``), or OptionError naming the valid ones."""
    names = (*OPTIONS, "continue") if interrupt else OPTIONS
    try:
        index = int(option)
    except (TypeError, ValueError):
        index = -1
    if index != option or not 0 <= index < len(names):
        raise OptionError(f"option must be in [0, {len(names) - 1}] ({', '.join(names)}), got {option!r}")
    return index


def fallback_reason(outcome: PlanOutcome) -> str:
    """Why a plan option fell back to the reactive action."""
    if not outcome.answered:
        return outcome.message
    if not outcome.searched:
        return f"planner refused: {outcome.message}"
    return f"empty plan (status {outcome.status or 'failed'})"


def run_option(
    option: int,
    reactive: ReactiveOutput,
    distance: float,
    episode: int,
    meta_step: int,
    config: MetaConfig,
) -> Generator[OptionRequest, OptionAnswer, tuple[DecisionRecord, Execution]]:
    """Run one option from a decision state (module docstring); returns its record and execution.

    Args:
        option: the meta-action (validated with :func:`check_option` by the caller).
        reactive: the reactive output at the decision state.
        distance: the distance feature at the decision state (raw).
        episode: episode number (goes into the record).
        meta_step: index of this decision in its episode.
        config: the meta-MDP (resolved horizons).
    """
    record, execution, _, _ = yield from run_option_with_rest(
        option, reactive, distance, episode, meta_step, config, False
    )
    return record, execution


def run_option_with_rest(
    option: int,
    reactive: ReactiveOutput,
    distance: float,
    episode: int,
    meta_step: int,
    config: MetaConfig,
    first_step_only: bool,
) -> Generator[OptionRequest, OptionAnswer, tuple[DecisionRecord, Execution, tuple[Action, ...], int]]:
    """:func:`run_option`; with ``first_step_only`` a plan runs its first action only. Also returned: the
    plan's actions from the first one the agent runs (after asynchronous planning's ticks), which
    :class:`wtp_meta.mdp.interrupt.PlanRunner` continues, and how many of them this meta-step ran (the
    execution's steps without the reactive steps taken while planning)."""
    cost = 0.0
    horizon = nodes = 0
    planning_time_s = round_trip_s = 0.0
    reason = status = ""
    outcome: PlanOutcome | None = None
    actions: tuple[Action, ...] = (reactive.action,)
    meanwhile = Execution((), False, False)  # the reactive steps taken while planning (async)
    idle_ticks = 0  # the world ticks of planning, the agent standing still (blocking)
    if option != REACTIVE:
        horizon = config.horizon(option)
        if config.asynchronous:
            yield StartPlan(horizon)
            if config.planning_cost == "alpha":  # the ticks are known before the plan: act, then await it
                ticks = config.planning_ticks(horizon, 0.0)
                meanwhile = yield from _pass_time(ticks)
                outcome = yield from _await_plan(AwaitPlan(cancel=meanwhile.done))
            else:  # the ticks are the planning time itself: the agent acts until the plan is in
                acted = yield ActUntilPlanned(horizon)
                assert isinstance(acted, Execution), f"ActUntilPlanned needs an Execution, got {acted!r}"
                meanwhile = acted
                outcome = yield from _await_plan(AwaitPlan(cancel=meanwhile.done))
                ticks = len(meanwhile.rewards)  # the plan's actions meant for them are spent
            if config.planning == "anchored" and outcome.actions and not meanwhile.done:
                index = yield AnchorPlan(outcome.actions)
                assert isinstance(index, int), f"AnchorPlan must be answered with an int, got {index!r}"
                actions = outcome.actions[index:]
            else:
                actions = outcome.actions[ticks:]
        else:
            answer = yield RequestPlan(horizon)
            assert isinstance(answer, PlanOutcome), f"RequestPlan must be answered with a PlanOutcome, got {answer!r}"
            outcome = answer
            cost = -config.planning_cost_of(horizon, outcome.planning_time_s)
            idle_ticks = config.planning_ticks(horizon, outcome.planning_time_s)
            actions = outcome.actions
        planning_time_s, round_trip_s = outcome.planning_time_s, outcome.round_trip_s
        nodes, status = outcome.nodes_expanded, outcome.status
        if not outcome.actions and not meanwhile.done:  # a plan the episode outlived is no fallback
            reason = fallback_reason(outcome)
            if not meanwhile.rewards:
                actions = (reactive.action,)
    planned = outcome is not None and bool(outcome.actions) and bool(actions)
    pending = actions if planned else ()
    if meanwhile.done or not actions:
        execution = Execution((), meanwhile.terminated, meanwhile.truncated)
    else:
        to_run = actions[:1] if first_step_only and planned else actions
        executed_answer = yield ExecuteActions(to_run, planned=planned, idle_ticks=idle_ticks)
        assert isinstance(executed_answer, Execution), (
            f"ExecuteActions must be answered with an Execution, got {executed_answer!r}"
        )
        execution = executed_answer
    plan_steps = len(execution.rewards) if planned else 0
    for reward in (*meanwhile.rewards, *execution.rewards):
        cost += reward
    if meanwhile.rewards:
        actions = meanwhile.actions + actions[: len(execution.rewards)]
        execution = Execution(
            meanwhile.rewards + execution.rewards,
            execution.terminated,
            execution.truncated,
            meanwhile.snapshots + execution.snapshots,
        )
    executed = len(execution.rewards)
    record = DecisionRecord(
        episode=episode,
        meta_step=meta_step,
        option=option,
        horizon=horizon,
        uncertainty=reactive.uncertainty,
        distance=distance,
        cost=cost,
        planning_time_s=planning_time_s,
        steps_executed=executed,
        nodes_expanded=nodes,
        fallback=bool(reason),
        fallback_reason=reason,
        actions=actions[:executed],
        plan_status=status,
        round_trip_s=round_trip_s,
        plan=outcome,
    )
    return record, execution, pending, plan_steps


def _pass_time(ticks: int) -> Generator[OptionRequest, OptionAnswer, Execution]:
    """The reactive steps of ``ticks`` ticks of asynchronous planning (none for 0 ticks)."""
    if not ticks:
        return Execution((), False, False)
    passed = yield PassTime(ticks)
    assert isinstance(passed, Execution), f"PassTime must be answered with an Execution, got {passed!r}"
    return passed


def _await_plan(request: AwaitPlan) -> Generator[OptionRequest, OptionAnswer, PlanOutcome]:
    answer = yield request
    assert isinstance(answer, PlanOutcome), f"AwaitPlan must be answered with a PlanOutcome, got {answer!r}"
    return answer


class EpisodeAccount:
    """Adds up the decision records of one episode (return in the order of the decisions)."""

    def __init__(self) -> None:
        self.episode_return = 0.0
        self.steps = 0
        self.meta_steps = 0
        self.option_counts = [0] * len(OPTIONS)
        self.fallbacks = 0
        self.continues = 0
        self.interruptions = 0
        self.cancellations = 0

    def add(self, record: DecisionRecord) -> None:
        self.episode_return += record.cost
        self.steps += record.steps_executed
        self.meta_steps += 1
        if record.continued:  # a running plan's next step: not a decision for an option
            self.continues += 1
        else:
            self.option_counts[record.option] += 1
        self.interruptions += int(record.interrupted)
        self.fallbacks += int(record.fallback)
        self.cancellations += int(record.plan is not None and record.plan.cancelled)

    def record(
        self,
        env: str,
        episode: int,
        task: int,
        seed: int,
        success: bool,
        wall_time_s: float = 0.0,
        complete: bool = True,
        invalid_reason: str = "",
        collisions: int = 0,
    ) -> EpisodeRecord:
        """The episode's :class:`~wtp_sim.interface.records.EpisodeRecord`."""
        return EpisodeRecord(
            env=env,
            episode=episode,
            task=task,
            seed=seed,
            episode_return=self.episode_return,
            steps=self.steps,
            meta_steps=self.meta_steps,
            success=success,
            option_counts=tuple(self.option_counts),
            fallbacks=self.fallbacks,
            wall_time_s=wall_time_s,
            complete=complete,
            invalid_reason=invalid_reason,
            continues=self.continues,
            interruptions=self.interruptions,
            collisions=collisions,
            cancellations=self.cancellations,
        )


R = TypeVar("R")


def drive(generator: Generator[Any, Any, R], perform: Callable[[Any], Any]) -> R:
    """Run a sans-IO generator to its end with a synchronous ``perform(request) -> answer``."""
    answer = None
    while True:
        try:
            request = generator.send(answer)
        except StopIteration as stop:
            return stop.value
        answer = perform(request)
