"""The planner against hand-made search problems: optimality, the horizon rule, failure as a value."""

from __future__ import annotations

import math

import pytest

from wtp_planner import PlannerInputError, PlanStatus, plan


class Line:
    """States 0..n on a line, goal at n; action +1 / -1. Optional dead states and heuristic scale."""

    def __init__(self, n: int, dead: frozenset[int] = frozenset(), weight: float = 1.0) -> None:
        self.n, self.dead, self.weight, self.expanded = n, dead, weight, 0

    def successors(self, s: int):
        self.expanded += 1
        return [(a, s + a) for a in (1, -1) if 0 <= s + a <= self.n]

    def is_goal(self, s: int) -> bool:
        return s == self.n

    def heuristic(self, s: int) -> float:
        return math.inf if s in self.dead else self.weight * (self.n - s)


class Grid:
    """An open w x h grid with a goal; the heuristic is zero (uninformed), so ties matter."""

    def __init__(self, w: int, h: int, goal: tuple[int, int]) -> None:
        self.w, self.h, self.goal = w, h, goal

    def successors(self, s):
        x, y = s
        moves = [(0, (x + 1, y)), (1, (x, y + 1)), (2, (x - 1, y)), (3, (x, y - 1))]
        return [(a, c) for a, c in moves if 0 <= c[0] < self.w and 0 <= c[1] < self.h]

    def is_goal(self, s) -> bool:
        return s == self.goal

    def heuristic(self, s) -> float:
        return 0.0


def test_goal_within_horizon_is_found_optimally():
    result = plan(Line(6), 0, horizon=10)
    assert result.status is PlanStatus.GOAL and result.reaches_goal
    assert result.actions == (1,) * 6
    assert result.nodes_expanded >= 6 and result.planning_time_s > 0


def test_goal_beyond_horizon_returns_exactly_k_actions_toward_the_best_frontier_node():
    result = plan(Line(10), 0, horizon=4)
    assert result.status is PlanStatus.HORIZON and not result.reaches_goal
    assert result.actions == (1, 1, 1, 1) and result.success


def test_goal_exactly_at_the_horizon_is_preferred_over_frontier_nodes():
    result = plan(Grid(5, 5, (2, 2)), (0, 0), horizon=4)  # zero heuristic: every depth-4 node ties on f
    assert result.reaches_goal and len(result.actions) == 4


def test_dead_ends_are_pruned_and_a_fully_dead_start_fails():
    assert plan(Line(5, dead=frozenset({0})), 0, horizon=3).status is PlanStatus.FAILED
    blocked = plan(Line(5, dead=frozenset({2})), 0, horizon=4)  # only state 1 is reachable
    assert blocked.status is PlanStatus.PARTIAL and blocked.actions == (1,)


def test_budget_is_respected_and_reported():
    result = plan(Grid(30, 30, (29, 29)), (0, 0), horizon=100, max_expansions=50)
    assert result.status is PlanStatus.BUDGET and result.nodes_expanded == 50 and not result.reaches_goal


def test_start_at_goal_is_an_empty_successful_plan():
    result = plan(Line(3), 3, horizon=2)
    assert result.reaches_goal and result.actions == () and result.success


def test_deterministic_tie_breaking():
    a = plan(Grid(6, 6, (5, 5)), (0, 0), horizon=3)
    b = plan(Grid(6, 6, (5, 5)), (0, 0), horizon=3)
    assert a.actions == b.actions and a.nodes_expanded == b.nodes_expanded


@pytest.mark.parametrize("horizon", [0, -1, 2.5, True])
def test_bad_horizon_is_refused(horizon):
    with pytest.raises(PlannerInputError, match="plan horizon must be a positive integer"):
        plan(Line(3), 0, horizon=horizon)


@pytest.mark.parametrize("name", ["maze", "boxpush", "navigation"])
def test_a_sliced_search_yields_its_progress_and_returns_the_same_plan(name):
    """plan_from_in_slices (the action server's search) is plan_from, with the nodes expanded so far
    yielded every slice_expansions expansions, summed over the repairs."""
    from wtp_planner import plan_from, plan_from_in_slices
    from wtp_sim import make_env

    env = make_env(name)
    env.reset(seed=1)
    task, variant, state = env.task_index, env.variant_index, env.state
    whole = plan_from(env, task, variant, state, 12)
    search = plan_from_in_slices(env, task, variant, state, 12, slice_expansions=4)
    progress = []
    while True:
        try:
            progress.append(next(search))
        except StopIteration as stop:
            sliced = stop.value
            break
    assert sliced.actions == whole.actions and sliced.status == whole.status
    assert sliced.nodes_expanded == whole.nodes_expanded
    assert progress == sorted(progress) and len(progress) >= whole.nodes_expanded // 4 - 1
    assert all(n <= whole.nodes_expanded for n in progress)
