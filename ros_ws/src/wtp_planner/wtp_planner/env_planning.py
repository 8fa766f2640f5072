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

Repair: when the problem can forbid a move (:attr:`wtp_sim.PlanningProblem.forbid`), a plan whose
conversion stops early has the first move that could not be executed removed from the search,
and the search runs again, up to :attr:`PlannerConfig.repairs` times. The first plan that
converts whole is returned; if none does, the executable prefix found whose end has the
smallest heuristic (ties: the longer, then the earlier search). Nodes and time are summed over
the searches.

Moving worlds (``wtp_sim.moving``): ``model="snapshot"`` plans on the env's
:meth:`~wtp_sim.TaskEnv.planning_problem` (the moving obstacles frozen at plan time),
``"predictive"`` on its :meth:`~wtp_sim.TaskEnv.predictive_problem` (their schedule known). In a
static world the two are the same problem.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Generator, Hashable
from dataclasses import dataclass

from wtp_planner.astar import Plan, PlanStatus, finish, plan_in_slices
from wtp_sim import PLANNER_MODELS, TaskEnv


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the planner."""

    max_expansions: int = 200_000
    """Search-node budget per search (a search that hits it ends with status ``budget``)."""
    repairs: int = 12
    """Searches after the first when a found plan cannot be executed whole (module docstring)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.max_expansions, int) and self.max_expansions > 0):
            raise ValueError(f"max_expansions must be a positive integer, got {self.max_expansions!r}")
        if not (isinstance(self.repairs, int) and not isinstance(self.repairs, bool) and self.repairs >= 0):
            raise ValueError(f"repairs must be a non-negative integer, got {self.repairs!r}")


def plan_from(
    env: TaskEnv,
    task: int,
    variant: int,
    state: Hashable,
    horizon: int,
    config: PlannerConfig | None = None,
    model: str = "snapshot",
) -> Plan:
    """A plan of at most ``horizon`` env actions from ``state`` of task ``task`` variant ``variant``.

    ``model``: how moving obstacles are modelled, ``snapshot`` or ``predictive`` (module docstring).
    ``planning_time_s`` covers the search and the action mapping.
    """
    return finish(plan_from_in_slices(env, task, variant, state, horizon, config, model))


def plan_from_in_slices(
    env: TaskEnv,
    task: int,
    variant: int,
    state: Hashable,
    horizon: int,
    config: PlannerConfig | None = None,
    model: str = "snapshot",
    slice_expansions: int = 0,
) -> Generator[int, None, Plan]:
    """:func:`plan_from` as a generator yielding the nodes expanded so far (over its repairs) after every
    ``slice_expansions`` expansions (:func:`wtp_planner.astar.plan_in_slices`); ``planning_time_s`` is
    then the wall time from the first slice to the result, whatever ran between the slices."""
    if model not in PLANNER_MODELS:
        raise ValueError(f"planner model must be one of {', '.join(PLANNER_MODELS)}; got {model!r}")
    config = config or PlannerConfig()
    t0 = time.perf_counter()
    problem = (env.planning_problem if model == "snapshot" else env.predictive_problem)(task, variant, state)
    best: tuple[tuple[float, int], Plan, tuple] | None = None
    expanded = generated = 0
    for _ in range(config.repairs + 1):
        search = plan_in_slices(problem.problem, problem.start, horizon, config.max_expansions, slice_expansions)
        while True:
            try:
                done = next(search)
            except StopIteration as stop:
                result = stop.value
                break
            yield expanded + done
        expanded, generated = expanded + result.nodes_expanded, generated + result.nodes_generated
        actions = problem.env_actions(result.actions)
        converted = () if actions is None else actions
        if (actions is not None and len(actions) == len(result.actions)) or problem.forbid is None:
            best = ((0.0, 0), result, converted)
            break
        rank = (_heuristic_after(problem.problem, problem.start, result.actions[: len(converted)]), -len(converted))
        if best is None or rank < best[0]:
            best = (rank, result, converted)
        if not problem.forbid(result.actions, len(converted)):
            break
    assert best is not None
    _, result, actions = best
    elapsed = time.perf_counter() - t0
    if not actions and result.actions:
        actions, status = (), PlanStatus.FAILED
    else:
        status = PlanStatus.BLOCKED if len(actions) < len(result.actions) else result.status
    return dataclasses.replace(
        result,
        actions=actions,
        status=status,
        nodes_expanded=expanded,
        nodes_generated=generated,
        planning_time_s=elapsed,
    )


def _heuristic_after(problem, start: Hashable, actions: tuple) -> float:
    """The search problem's heuristic at the node ``actions`` lead to from ``start`` (following its successors)."""
    node = start
    for action in actions:
        node = next(child for a, child in problem.successors(node) if a == action)
    return float(problem.heuristic(node))
