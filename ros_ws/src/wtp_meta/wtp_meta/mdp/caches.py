"""Memo caches of the gym bridge: the planner and the reactive policy are deterministic functions.

Both are keyed on the exact world state ``(task, variant, state)``: with the world, the planner
and the ensemble deterministic, a repeated state gets the same plan and the same reactive output,
so memoising changes no result, only speed (``docs/design.md``). The reactive cache must be
off while the ensemble keeps learning (joint training). A continuous env's (Navigation, Fetch)
states are floats, so the bridge memoises nothing there by default (``MetaEnv``). Without noise
they are deterministic all the same: a state reached again by the same options (every episode of
a task starts alike; a settled meta-policy repeats whole episodes) gets the same plan and
reactive output, so training and evaluation turn both memos on there, bounded
(``training.evaluation.memo_caches``): the same returns, a fraction of the searches and renders.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any

from wtp_planner import PlannerConfig, plan_from
from wtp_reactive import ReactivePolicy
from wtp_sim import TaskEnv
from wtp_sim.interface.records import PlanOutcome, ReactiveOutput


def plan_outcome(
    env: TaskEnv, horizon: int, config: PlannerConfig, model: str = "snapshot", state: Hashable | None = None
) -> PlanOutcome:
    """Plan from ``state`` (default: the env's current state) with ``wtp_planner.plan_from`` as the meta-step's PlanOutcome.

    ``model``: the planner's model of moving obstacles (``snapshot`` or ``predictive``).
    """
    start = env.state if state is None else state
    result = plan_from(env, env.task_index, env.variant_index, start, horizon, config, model)
    return PlanOutcome(
        actions=result.actions,
        planning_time_s=result.planning_time_s,
        nodes_expanded=result.nodes_expanded,
        reaches_goal=result.reaches_goal,
        status=result.status.value,
    )


class PlanCache:
    """Memoises the planner on ``(task, variant, state, horizon)``.

    A hit returns the outcome exactly as first computed, its measured ``planning_time_s``
    included, so latency-mode costs stay the real cost of computing that plan once.
    ``max_entries`` bounds the memory: when it is reached the cache starts afresh.
    """

    def __init__(self, config: PlannerConfig | None = None, max_entries: int = 500_000) -> None:
        if max_entries < 1:
            raise ValueError(f"max_entries must be at least 1, got {max_entries}")
        self.config = config or PlannerConfig()
        self.max_entries = max_entries
        self.hits = 0
        self.misses = 0
        self._plans: dict[tuple[Hashable, ...], PlanOutcome] = {}

    def plan(self, env: TaskEnv, horizon: int, model: str = "snapshot", delay: int = 0) -> PlanOutcome:
        """The plan from the env's state, or (``delay`` ticks) from that state after the agent stood still so long.

        Memoised on the state planned from, the horizon and the ``model`` (``snapshot``, ``predictive``).
        """
        state = env.idle_state(env.task_index, env.variant_index, env.state, delay) if delay else env.state
        key = (env.task_index, env.variant_index, state, horizon, model)
        cached = self._plans.get(key)
        if cached is not None:
            self.hits += 1
            return cached
        self.misses += 1
        outcome = plan_outcome(env, horizon, self.config, model, state)
        if len(self._plans) >= self.max_entries:
            self._plans.clear()
        self._plans[key] = outcome
        return outcome


class NoPlanCache(PlanCache):
    """Plans every call afresh (benchmarks, planners that are not deterministic)."""

    def plan(self, env: TaskEnv, horizon: int, model: str = "snapshot", delay: int = 0) -> PlanOutcome:
        self.misses += 1
        state = env.idle_state(env.task_index, env.variant_index, env.state, delay) if delay else env.state
        return plan_outcome(env, horizon, self.config, model, state)


class ReactiveCache:
    """The reactive option of the bridge, optionally memoised on ``(task, variant, state)``.

    ``hits`` and ``misses`` count the memoised calls (none while it is off).
    """

    def __init__(self, policy: ReactivePolicy, enabled: bool = True, max_entries: int = 500_000) -> None:
        self.policy = policy
        self.enabled = enabled
        self.max_entries = max_entries
        self.hits = 0
        self.misses = 0
        self._outputs: dict[tuple[Any, ...], ReactiveOutput] = {}

    @property
    def uncertainty_scale(self) -> float:
        return self.policy.uncertainty_scale

    def act_in(self, env: TaskEnv) -> ReactiveOutput:
        """The reactive output at the env's current state."""
        if not self.enabled:
            return self.policy.act(env.observation())
        key = (env.task_index, env.variant_index, env.state)
        out = self._outputs.get(key)
        if out is not None:
            self.hits += 1
        else:
            self.misses += 1
            out = self.policy.act(env.observation())
            self._remember(key, out)
        return out

    def _remember(self, key: tuple[Any, ...], out: ReactiveOutput) -> None:
        """Memoise ``out`` for ``key``, starting afresh when ``max_entries`` is reached."""
        if len(self._outputs) >= self.max_entries:
            self._outputs.clear()
        self._outputs[key] = out

    def act_in_many(self, envs: list[TaskEnv]) -> list[ReactiveOutput]:
        """:meth:`act_in` for several envs, the outputs not memoised computed in one batch when the policy
        can (``act_many``; a state that occurs twice is computed once). Counted as that many :meth:`act_in` calls."""
        act_many = getattr(self.policy, "act_many", None)
        if act_many is None:
            return [self.act_in(env) for env in envs]
        keys = [(env.task_index, env.variant_index, env.state) for env in envs]
        outputs: list[ReactiveOutput | None] = [self._outputs.get(key) if self.enabled else None for key in keys]
        missing: dict[Any, list[int]] = {}
        for i, (key, out) in enumerate(zip(keys, outputs, strict=True)):
            if out is None:
                missing.setdefault(key if self.enabled else i, []).append(i)
        if self.enabled:
            self.hits += len(envs) - len(missing)
            self.misses += len(missing)
        if missing:
            computed = act_many([envs[indices[0]].observation() for indices in missing.values()])
            for (key, indices), out in zip(missing.items(), computed, strict=True):
                for i in indices:
                    outputs[i] = out
                if self.enabled:
                    self._remember(key, out)
        return [out for out in outputs if out is not None]

    def clear(self) -> None:
        """Forget every memoised output (the policy changed; the counts go on)."""
        self._outputs.clear()
