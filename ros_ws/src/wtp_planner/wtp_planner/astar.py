"""Depth-limited A* over any unit-cost search problem.

The planner knows only the :class:`SearchProblem` protocol, never an environment. One call,
:func:`plan`, searches from a start state to at most ``horizon`` actions deep and returns a
:class:`Plan`: the actions, whether they reach the goal, and what the search cost
(nodes expanded, wall time). Failure is a value (``status``), never a path that looks like success.

The rule when the goal lies deeper than the horizon
----------------------------------------------------
Nodes at depth ``horizon`` are never expanded; they are *frontier* nodes and compete in the
same priority queue as everything else, keyed by ``(f, h, order)`` with ``f = g + h``.

* A goal within the horizon is popped before any frontier node. The planner lifts the
  heuristic of every non-goal state to at least 1 (still admissible and consistent for unit
  costs), so a frontier node has ``f >= horizon + 1`` while a goal at depth ``g <= horizon`` has
  ``f = g``. Hence the returned plan is optimal whenever the goal is within reach.
* Otherwise the first frontier node popped is the depth-``horizon`` node with the smallest
  heuristic estimate (ties: first generated). The plan is the ``horizon`` actions leading to it
  (status ``HORIZON``).
* If the reachable space runs out before any node reaches the horizon (dead ends, tiny
  worlds), the plan leads to the generated node with the smallest heuristic (ties: shallower,
  then first generated); it is shorter than the horizon (status ``PARTIAL``). If that node is
  the start itself, the plan is empty (status ``FAILED``).
* ``max_expansions`` bounds the work; when it is hit the same rule as ``PARTIAL`` applies
  (status ``BUDGET``; the plan may then be empty, and ``success`` is False).

A heuristic of ``math.inf`` marks a dead end (e.g. a box pushed into a corner): such states
are pruned and never returned. Ties are broken by generation order, and successors are
generated in the order the problem yields them, so plans are deterministic.
"""

from __future__ import annotations

import enum
import heapq
import math
import time
from collections.abc import Generator, Hashable, Iterable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

S = TypeVar("S", bound=Hashable)
A = TypeVar("A")
A_co = TypeVar("A_co", covariant=True)


class SearchProblem(Protocol[S, A_co]):
    """What the planner needs of a world model. Every action costs one time step."""

    def successors(self, state: S) -> Iterable[tuple[A_co, S]]:
        """``(action, next_state)`` pairs in a fixed order; actions that change nothing may be omitted."""
        ...

    def is_goal(self, state: S) -> bool:
        """Whether ``state`` completes the task."""
        ...

    def heuristic(self, state: S) -> float:
        """Admissible, consistent lower bound on the steps to the goal; ``math.inf`` for a dead end."""
        ...


class PlanStatus(enum.Enum):
    """How a search ended (see the module docstring for the rule)."""

    GOAL = "goal"  # the actions reach the goal, optimally
    HORIZON = "horizon"  # goal deeper than the horizon: `horizon` actions toward the best frontier node
    PARTIAL = "partial"  # space exhausted before the horizon: fewer actions toward the best node
    BUDGET = "budget"  # max_expansions hit: actions toward the best node found so far
    FAILED = "failed"  # no action improves on the start (dead end, or no successors)
    BLOCKED = "blocked"  # the env can execute only a prefix of the found actions (wtp_planner.plan_from)


@dataclass(frozen=True)
class Plan(Generic[A]):
    """The result of one planner call.

    Attributes:
        actions: the actions to execute open loop, at most ``horizon`` of them.
        status: how the search ended.
        horizon: the depth limit the search was given.
        nodes_expanded: states whose successors were generated.
        nodes_generated: states pushed on the open list (start included).
        planning_time_s: wall time of the search in seconds (``time.perf_counter``).
    """

    actions: tuple[A, ...]
    status: PlanStatus
    horizon: int
    nodes_expanded: int
    nodes_generated: int
    planning_time_s: float

    @property
    def reaches_goal(self) -> bool:
        """Whether executing ``actions`` in the model reaches the goal."""
        return self.status is PlanStatus.GOAL

    @property
    def success(self) -> bool:
        """Whether the plan can be executed: it reaches the goal or has at least one action."""
        return self.status is PlanStatus.GOAL or len(self.actions) > 0


class PlannerInputError(ValueError):
    """A planner call with an argument that cannot be searched (bad horizon, bad budget)."""


def plan(
    problem: SearchProblem[S, A],
    start: S,
    horizon: int,
    max_expansions: int = 1_000_000,
) -> Plan[A]:
    """Search from ``start`` to at most ``horizon`` actions deep.

    Args:
        problem: the world model.
        start: the state to plan from (hashable).
        horizon: the plan horizon k, the depth limit; must be a positive integer.
        max_expansions: upper bound on expanded nodes; must be positive.

    Returns:
        A :class:`Plan`. Inspect ``status``/``success``: an unreachable goal is not an exception.
    """
    return finish(plan_in_slices(problem, start, horizon, max_expansions))


R = TypeVar("R")


def finish(search: Generator[int, None, R]) -> R:
    """Run a sliced search (:func:`plan_in_slices`) to its end and return its result."""
    while True:
        try:
            next(search)
        except StopIteration as stop:
            return stop.value


def plan_in_slices(
    problem: SearchProblem[S, A],
    start: S,
    horizon: int,
    max_expansions: int = 1_000_000,
    slice_expansions: int = 0,
) -> Generator[int, None, Plan[A]]:
    """:func:`plan` as a generator that yields the nodes expanded so far after every ``slice_expansions``
    expansions (0: never), and returns the same :class:`Plan`: a caller can stop between slices (a
    preempted or cancelled search) or do other work there (a ROS action server's executor)."""
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon <= 0:
        raise PlannerInputError(f"plan horizon must be a positive integer, got {horizon!r}")
    if max_expansions <= 0:
        raise PlannerInputError(f"max_expansions must be positive, got {max_expansions!r}")
    t0 = time.perf_counter()

    def h_of(state: S) -> tuple[float, bool]:
        if problem.is_goal(state):
            return 0.0, True
        h = problem.heuristic(state)
        return (h if h >= 1.0 else 1.0), False

    h0, goal0 = h_of(start)
    if goal0:
        return Plan((), PlanStatus.GOAL, horizon, 0, 1, time.perf_counter() - t0)
    if math.isinf(h0):
        return Plan((), PlanStatus.FAILED, horizon, 0, 1, time.perf_counter() - t0)

    # Per generated node: parent index, action from parent, depth. Index 0 is the start.
    parents: list[int] = [-1]
    actions: list[A | None] = [None]
    depths: list[int] = [0]
    heur: list[float] = [h0]
    best_g: dict[S, int] = {start: 0}
    open_list: list[tuple[float, float, int, S]] = [(h0, h0, 0, start)]
    expanded = 0
    status = PlanStatus.PARTIAL
    result_index = -1

    while open_list:
        f, h, index, state = heapq.heappop(open_list)
        g = depths[index]
        if g > best_g.get(state, g):
            continue  # stale entry: a shorter path to this state was found later
        if h == 0.0:
            status, result_index = PlanStatus.GOAL, index
            break
        if g >= horizon:
            status, result_index = PlanStatus.HORIZON, index
            break
        if expanded >= max_expansions:
            status = PlanStatus.BUDGET
            break
        expanded += 1
        if slice_expansions and expanded % slice_expansions == 0:
            yield expanded
        child_g = g + 1
        for action, child in problem.successors(state):
            if child_g >= best_g.get(child, child_g + 1):
                continue
            child_h, _ = h_of(child)
            if math.isinf(child_h):
                continue
            best_g[child] = child_g
            child_index = len(parents)
            parents.append(index)
            actions.append(action)
            depths.append(child_g)
            heur.append(child_h)
            heapq.heappush(open_list, (child_g + child_h, child_h, child_index, child))

    if result_index < 0:
        # Exhausted (or budget): the best node generated, by (h, depth, order).
        result_index = min(range(len(heur)), key=lambda i: (heur[i], depths[i], i))
        if result_index == 0 and status is PlanStatus.PARTIAL:
            status = PlanStatus.FAILED
    path: list[A] = []
    i = result_index
    while i > 0:
        step = actions[i]
        assert step is not None  # only the start (index 0) has no action
        path.append(step)
        i = parents[i]
    path.reverse()
    return Plan(tuple(path), status, horizon, expanded, len(parents), time.perf_counter() - t0)
