"""What the planner searches for one state of an env (:class:`PlanningProblem`): the env's side of the planner's interface."""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Any

from wtp_sim.interface.records import Action


@dataclass(frozen=True)
class PlanningProblem:
    """What the planner searches for one state: a search problem, its start node, and the action map.

    ``problem`` follows ``wtp_planner.SearchProblem`` (successors, is_goal, heuristic). Its actions
    are env actions unless ``to_env_actions`` is given: then a found action sequence is converted
    with it (e.g. Cartesian moves to joint actions); a conversion that fails returns None. Its
    nodes are env states unless ``state_of`` maps them (e.g. lattice indices to positions); the
    tests use it to hold the model to the env's own step.

    ``forbid`` makes the search repairable: when ``to_env_actions`` can convert only a prefix of
    a found plan (the move after it cannot be executed from where the prefix leaves the env),
    ``forbid(search_actions, i)`` removes the plan's ``i``-th move from the search problem (from
    the node it starts at) and returns whether it did; the planner then searches again.
    """

    problem: Any
    start: Hashable
    to_env_actions: Callable[[tuple[Any, ...]], tuple[Action, ...] | None] | None = None
    state_of: Callable[[Any], Any] | None = None
    forbid: Callable[[tuple[Any, ...], int], bool] | None = None

    def env_state(self, node: Any) -> Any:
        """The env state a search node stands for (None when there is no such map)."""
        if self.state_of is None:
            return node if self.to_env_actions is None else None
        return self.state_of(node)

    def env_actions(self, search_actions: tuple[Any, ...]) -> tuple[Action, ...] | None:
        """The env actions of a plan found on ``problem`` (None: they cannot be executed)."""
        if self.to_env_actions is None:
            return tuple(search_actions)
        return self.to_env_actions(search_actions)
