"""Interruptible plans (``MetaConfig.interrupt``; issue 24, docs/moving.md): a plan that runs one world
step per meta-step, which the meta-policy continues (:data:`~wtp_meta.mdp.option.CONTINUE`) or
interrupts by choosing an option. Built on :mod:`wtp_meta.mdp.option`'s meta-step, so the bridge and
the arbiter share it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Generator
from dataclasses import dataclass

from wtp_meta.mdp.config import MetaConfig
from wtp_meta.mdp.option import (
    CONTINUE,
    ExecuteActions,
    Execution,
    OnPlan,
    OptionAnswer,
    OptionRequest,
    run_option,
    run_option_with_rest,
)
from wtp_sim.interface.records import REACTIVE, Action, DecisionRecord, ReactiveOutput


@dataclass
class RunningPlan:
    """A plan being executed one world step per meta-step (interruptible plans)."""

    option: int
    horizon: int
    actions: tuple[Action, ...]
    """The plan's actions from the first one the agent runs on (after asynchronous planning's ticks, or its anchor)."""
    executed: int = 0
    deviated: bool = False
    """The monitor's deviation (``MetaConfig.deviation``): the last executed action's outcome differed from the
    action asked (:attr:`Execution.deviations`), or the agent is off the plan's predicted states."""
    plan: tuple[Action, ...] = ()
    """The whole plan as the planner made it (``actions`` is a suffix of it)."""

    @property
    def index(self) -> int:
        """How many of the whole plan's actions the agent is, by the plan, past now."""
        return len(self.plan) - len(self.actions) + self.executed

    @property
    def left(self) -> int:
        return len(self.actions) - self.executed


class PlanRunner:
    """Runs meta-steps, with plans that can be interrupted if ``config.interrupt`` (else :func:`run_option`).

    Interruptible plans (Sutton, Precup and Singh 1999's interruption of options; issue 24): a plan
    option plans and is charged as usual, but runs only its first action; while actions of it are
    left, every meta-step is a decision again. :data:`CONTINUE` runs the next action, charged -1 per
    world step and nothing else (the record's ``continued`` is set and its option is the plan's);
    any option interrupts the plan (the rest is dropped) and runs from the current state as a fresh
    decision (its record's ``interrupted`` is set). CONTINUE with no plan running is the reactive
    option. A policy that always continues gets the paper's returns (one world step per meta-step
    instead of one plan per meta-step). :meth:`monitor` is what the meta-observation adds.
    """

    def __init__(self, config: MetaConfig) -> None:
        self.config = config
        self.running: RunningPlan | None = None

    def reset(self) -> None:
        """Episode start: no plan runs."""
        self.running = None

    def monitor(self) -> tuple[float, ...]:
        """``[running, progress, steps left / horizon, last step deviated]`` of the running plan (zeros if none).

        "Deviated" (``MetaConfig.deviation``): ``step``, the world did other than the plan's action asked
        (action noise changed it, a moving obstacle blocked it), so the plan's later steps start from a state
        it did not plan for; ``plan``, the agent is not at the state the plan predicted for now (:class:`OnPlan`),
        which stays so once a step has put it off the plan.
        """
        plan = self.running
        if plan is None:
            return (0.0, 0.0, 0.0, 0.0)
        progress = plan.executed / len(plan.actions)
        return (1.0, progress, plan.left / plan.horizon, float(plan.deviated))

    def step(
        self, action: int, reactive: ReactiveOutput, distance: float, episode: int, meta_step: int
    ) -> Generator[OptionRequest, OptionAnswer, tuple[DecisionRecord, Execution]]:
        """One meta-step for meta-action ``action`` (validated with ``check_option(action, interrupt)``)."""
        config = self.config
        if not config.interrupt:
            return (yield from run_option(action, reactive, distance, episode, meta_step, config))
        plan = self.running
        if action == CONTINUE and plan is not None:
            record, execution = yield from _continue(plan, reactive, distance, episode, meta_step)
            plan_steps = len(execution.rewards)
        else:
            option = REACTIVE if action == CONTINUE else action
            record, execution, pending, plan_steps = yield from run_option_with_rest(
                option, reactive, distance, episode, meta_step, config, True
            )
            if plan is not None:
                record = dataclasses.replace(record, interrupted=True)
            whole = record.plan.actions if record.plan is not None else pending
            plan = RunningPlan(option, record.horizon, pending, plan=whole) if pending else None
        if plan is not None:
            plan.executed += plan_steps  # not the reactive steps of asynchronous planning's ticks
            if config.deviation == "plan" and plan_steps and plan.left > 0 and not execution.done:
                off = yield OnPlan(plan.plan, plan.index)
                assert isinstance(off, bool), f"OnPlan must be answered with a bool, got {off!r}"
                plan.deviated = off
            else:
                plan.deviated = bool(execution.deviations) and execution.deviations[-1]
        self.running = plan if plan is not None and plan.left > 0 and not execution.done else None
        return record, execution


def _continue(
    plan: RunningPlan, reactive: ReactiveOutput, distance: float, episode: int, meta_step: int
) -> Generator[OptionRequest, OptionAnswer, tuple[DecisionRecord, Execution]]:
    """The running plan's next action, as a meta-step of its own (:class:`PlanRunner`)."""
    action = plan.actions[plan.executed]
    answer = yield ExecuteActions((action,), planned=True)
    assert isinstance(answer, Execution), f"ExecuteActions must be answered with an Execution, got {answer!r}"
    cost = 0.0
    for reward in answer.rewards:
        cost += reward
    record = DecisionRecord(
        episode=episode,
        meta_step=meta_step,
        option=plan.option,
        horizon=plan.horizon,
        uncertainty=reactive.uncertainty,
        distance=distance,
        cost=cost,
        planning_time_s=0.0,
        steps_executed=len(answer.rewards),
        nodes_expanded=0,
        fallback=False,
        fallback_reason="",
        actions=(action,)[: len(answer.rewards)],
        continued=True,
    )
    return record, answer
