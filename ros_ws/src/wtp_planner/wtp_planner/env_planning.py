"""Planning from a state of an environment: the env supplies the search problem, A* searches it.

:func:`plan_from` is the one place every consumer (the gym bridge, the planner node, the
demonstration expert, the oracle) turns an env state into a plan of *env* actions: it asks the
env for its :class:`~wtp_sim.PlanningProblem` (a grid env's world model, a continuous env's
lattice anchored at the state), runs :func:`wtp_planner.plan` on it, and maps the found actions
to env actions (e.g. Cartesian moves to joint actions through inverse kinematics). A mapping that
fails (returns None) makes the plan ``FAILED`` with no actions; a mapping that can convert only a
prefix (Fetch: the inverse kinematics cannot reach a lattice point within one step, or an arm
link would hit something) makes it ``BLOCKED`` with that prefix, or ``FAILED`` if the prefix is
empty: never a partial plan that looks fine.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Hashable
from dataclasses import dataclass

from wtp_planner.astar import Plan, PlanStatus, plan
from wtp_sim import TaskEnv


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the planner."""

    max_expansions: int = 200_000
    """Search-node budget per plan call (a search that hits it ends with status ``budget``)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.max_expansions, int) and self.max_expansions > 0):
            raise ValueError(f"max_expansions must be a positive integer, got {self.max_expansions!r}")


def plan_from(
    env: TaskEnv, task: int, variant: int, state: Hashable, horizon: int, config: PlannerConfig | None = None
) -> Plan:
    """A plan of at most ``horizon`` env actions from ``state`` of task ``task`` variant ``variant``.

    ``planning_time_s`` covers the search and the action mapping.
    """
    config = config or PlannerConfig()
    t0 = time.perf_counter()
    problem = env.planning_problem(task, variant, state)
    result = plan(problem.problem, problem.start, horizon, config.max_expansions)
    actions = problem.env_actions(result.actions)
    elapsed = time.perf_counter() - t0
    if not actions and result.actions:
        actions = None
    if actions is None:
        return dataclasses.replace(result, actions=(), status=PlanStatus.FAILED, planning_time_s=elapsed)
    status = PlanStatus.BLOCKED if len(actions) < len(result.actions) else result.status
    return dataclasses.replace(result, actions=actions, status=status, planning_time_s=elapsed)
