"""plan_from's repair: a found plan the env cannot execute whole has its failing move forbidden and is searched again."""

from __future__ import annotations

import numpy as np

from wtp_planner import PlannerConfig, PlanStatus, plan_from
from wtp_sim import PlanningProblem
from wtp_sim.lattice import BoxWorld, LatticeProblem

SPACING = 1.0


class LineEnv:
    """A 2-D lattice in free space from (0, 0) to a goal at (4, 0); the env cannot enter the nodes in ``walls``."""

    def __init__(self, walls: set[tuple[int, int]], repairable: bool = True) -> None:
        self.walls, self.repairable = walls, repairable
        self.conversions = 0

    def planning_problem(self, task, variant, state) -> PlanningProblem:
        world = BoxWorld((-10.0, -10.0), (10.0, 10.0), np.zeros((0, 2)), np.zeros((0, 2)))
        lattice = LatticeProblem(world, (0.0, 0.0), SPACING, (4.0, 0.0), 0.5)

        def convert(moves):
            self.conversions += 1
            node, done = (0, 0), []
            for move in moves:
                node = (node[0] + round(move[0]), node[1] + round(move[1]))
                if node in self.walls:
                    break
                done.append(move)
            return tuple(done)

        return PlanningProblem(
            lattice, (0, 0), to_env_actions=convert, forbid=lattice.block if self.repairable else None
        )


def path(actions) -> list[tuple[int, int]]:
    node, nodes = (0, 0), []
    for a in actions:
        node = (node[0] + round(a[0]), node[1] + round(a[1]))
        nodes.append(node)
    return nodes


WALL = {(2, y) for y in range(-2, 3)}
"""A wall across the straight line: the way round is over (2, 3) or (2, -3), 6 moves."""


def test_a_plan_through_nodes_the_env_cannot_enter_is_searched_again_around_them():
    env = LineEnv(WALL)
    result = plan_from(env, 0, 0, None, 10)
    assert result.status is PlanStatus.GOAL
    assert not WALL & set(path(result.actions)) and path(result.actions)[-1] == (4, 0)
    assert len(result.actions) == 6  # the lattice's shortest way round
    # the second blocked move into a node removes the node: at most 2 failed searches per wall node
    assert 2 <= env.conversions <= 1 + 2 * len(WALL)


def test_without_forbid_or_past_the_repair_budget_the_executable_prefix_is_returned_as_blocked():
    for env, config in ((LineEnv(WALL, repairable=False), None), (LineEnv(WALL), PlannerConfig(repairs=0))):
        result = plan_from(env, 0, 0, None, 10, config)
        assert result.status is PlanStatus.BLOCKED, result
        assert result.actions and not WALL & set(path(result.actions))
        assert env.conversions == 1


def test_a_bad_repair_budget_is_refused_with_the_reason():
    import pytest

    with pytest.raises(ValueError, match="repairs must be a non-negative integer"):
        PlannerConfig(repairs=-1)
