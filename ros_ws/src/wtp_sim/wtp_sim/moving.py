"""Moving worlds: obstacles that patrol on seeded, reproducible schedules (``EnvConfig.dynamics``).

Beyond the paper (issue 24), whose worlds are static during plan creation. With
``dynamics="moving"`` an env that supports it (``TaskEnv.moving_supported``) gets a few moving
obstacles ("movers") on top of its task. One mechanism for every such env, here; the env supplies
five small hooks (:class:`MovingHooks`): where the movers patrol, how the agent moves among
obstacles at given positions, whether a mover at a position would overlap the agent, the
observation with the obstacles drawn in, and its planning problem with the obstacles frozen.

Semantics
---------
* A mover patrols a *route*, a fixed sequence of positions (a straight run of cells, or of
  lattice spacings), back and forth, one position per world tick. Routes depend only on
  ``(task_seed, env, task, variant)`` (their own generator, so the task set and its fingerprint do
  not change); each mover's starting position on its route and its heading are drawn from the
  episode's generator at reset. An episode is therefore reproducible from its seed.
* The state is ``(agent state, movers)`` with ``movers`` a tuple of ``(index on route, heading)``
  per mover. That pair fixes every future position of a mover, so the state is Markov: the
  planner's and the reactive policy's memos keyed on the state stay exact, and the predictive
  planner can compute the schedule from the state alone.
* One tick: the agent's action is applied among the obstacles where they are (a move into a
  mover is blocked exactly as a move into a wall: the same rule for every method, never the end
  of the episode), then every mover advances. A mover whose next position would overlap the agent
  turns back (and moves the other way if it can), so agent and mover never deadlock. Routes of
  one task variant are disjoint and avoid the start and the goal.
* ``info["collision"]``: the step was blocked (or shortened) by a mover, i.e. its result differs
  from the same action with no movers.
* :meth:`MovingWorld.pass_time` runs ticks in which the agent stands still (planning time,
  ``wtp_meta.mdp``); they do not count toward the time limit, as planning time never did.

Planning (``wtp_planner.plan_from(model=...)``): ``snapshot`` plans among the obstacles frozen
where they are at plan time (a plan can go stale: a planned step into a mover is blocked at
execution); ``predictive`` searches over ``(agent node, movers)`` with the schedule known, the
movers advancing one tick per planned step (:class:`MovingProblem`): without noise its plans
never collide.

In ROS messages (``WorldState.state``, plan requests, bags) the movers follow the agent's state in
the flat vector, as ``(index, heading)`` pairs (:meth:`MovingWorld.state_vector`).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from typing import Any, Protocol

import numpy as np

from wtp_sim.base import TaskEnv
from wtp_sim.env_config import EnvConfigError
from wtp_sim.planning_problem import PlanningProblem
from wtp_sim.task_sets import stable_hash

Movers = tuple[tuple[int, int], ...]
"""Per mover ``(index on its route, heading +1 or -1)``."""
Route = tuple[Any, ...]
"""Positions a mover patrols, in order (cells or points; the env's ``mover_routes`` decides)."""

_ROUTE_SALT = 0x24
"""Keeps the routes' generator apart from the task generator (issue 24)."""


class MovingHooks(Protocol):
    """What an env with ``moving_supported = True`` implements (positions are the env's own kind)."""

    def mover_routes(self, task: int, variant: int, rng: np.random.Generator) -> tuple[Route, ...]:
        """Disjoint routes of at least 2 positions each, avoiding the start and goal, drawn from ``rng`` only."""
        ...

    def transition_among(self, task: int, variant: int, agent: Any, action: Any, obstacles: Sequence[Any]) -> Any:
        """The agent state after ``action`` with movers at ``obstacles`` (``()``: the static transition)."""
        ...

    def mover_overlaps(self, agent: Any, position: Any) -> bool:
        """Whether a mover at ``position`` would overlap the agent in state ``agent``."""
        ...

    def observation_among(self, task: int, variant: int, agent: Any, obstacles: Sequence[Any]) -> Any:
        """The reactive observation with the movers drawn in (the static observation's shape)."""
        ...

    def problem_among(self, task: int, variant: int, agent: Any, obstacles: Sequence[Any]) -> PlanningProblem:
        """The planning problem from ``agent`` with the movers frozen at ``obstacles`` as obstacles."""
        ...

    def put_agent(self, agent: Any) -> None:
        """Set the real env's agent state (the mixin computes it with :meth:`transition_among`)."""
        ...


def choose_routes(
    runs: Sequence[Route],
    path: set[Any],
    rng: np.random.Generator,
    count: int,
    fits: Callable[[set[Any], Route], bool] = lambda used, run: True,
) -> tuple[Route, ...]:
    """Up to ``count`` disjoint ``runs``: in a random order those that cross ``path`` first, then the
    others (where too few cross it); a run is taken if ``fits(positions already taken, run)``."""
    crossing = [run for run in runs if path.intersection(run)]
    others = [run for run in runs if not path.intersection(run)]
    pool = [crossing[int(i)] for i in rng.permutation(len(crossing))]
    pool += [others[int(i)] for i in rng.permutation(len(others))]
    chosen: list[Route] = []
    used: set[Any] = set()
    for run in pool:
        if used.isdisjoint(run) and fits(used, run):
            chosen.append(run)
            used.update(run)
            if len(chosen) == count:
                break
    return tuple(chosen)


def step_movers(routes: Sequence[Route], movers: Movers, blocked: Callable[[Any], bool]) -> Movers:
    """Every mover one position on (module docstring): turn at a route's end, or before ``blocked`` positions."""
    moved = []
    for route, (index, heading) in zip(routes, movers, strict=True):
        if not 0 <= index + heading < len(route):
            heading = -heading
        if blocked(route[index + heading]):
            heading = -heading
            target = index + heading
            if not 0 <= target < len(route) or blocked(route[target]):
                target = index
        else:
            target = index + heading
        moved.append((target, heading))
    return tuple(moved)


class MovingProblem:
    """The predictive planner's search problem: nodes ``(node of the frozen problem, movers)``.

    ``problem_at(movers)`` is the env's frozen problem with the movers at ``movers`` (all anchored
    at the same planning start, so their nodes agree); a planned step is a successor of the frozen
    problem at the current movers, after which the movers advance one tick around the agent's new
    position (``agent_at(node)``), exactly as the world steps. Goal and heuristic ignore the movers
    (they only block), so the heuristic stays admissible and consistent.
    """

    def __init__(
        self,
        problem_at: Callable[[Movers], Any],
        advance: Callable[[Any, Movers], Movers],
        start_movers: Movers,
    ) -> None:
        self._problem_at = problem_at
        self._advance = advance
        self._problems: dict[Movers, Any] = {}
        self._goal_problem = self.frozen(start_movers)

    def frozen(self, movers: Movers) -> Any:
        """The frozen problem with the movers at ``movers`` (memoised for this search)."""
        problem = self._problems.get(movers)
        if problem is None:
            problem = self._problems[movers] = self._problem_at(movers)
        return problem

    def successors(self, node: tuple[Hashable, Movers]) -> list[tuple[Any, tuple[Hashable, Movers]]]:
        inner, movers = node
        return [(a, (child, self._advance(child, movers))) for a, child in self.frozen(movers).successors(inner)]

    def is_goal(self, node: tuple[Hashable, Movers]) -> bool:
        return bool(self._goal_problem.is_goal(node[0]))

    def heuristic(self, node: tuple[Hashable, Movers]) -> float:
        return float(self._goal_problem.heuristic(node[0]))


class MovingWorld:
    """Mixin put before an env class by :func:`moving_class`: the env with its movers (module docstring).

    The env's own methods keep working on the agent's state; this mixin composes the full state
    ``(agent, movers)`` around them through the hooks of :class:`MovingHooks`.
    """

    _routes: tuple[Route, ...]
    _movers: Movers
    _collided: bool

    # -- routes and positions -------------------------------------------------------------------

    def routes(self: Any, task: int, variant: int) -> tuple[Route, ...]:
        """The movers' routes of a task variant (from their own seeded generator; memoised)."""
        cache = self.__dict__.setdefault("_route_cache", {})
        key = (task, variant)
        if key not in cache:
            seed = np.random.SeedSequence([self.config.task_seed, stable_hash(self.name), task, variant, _ROUTE_SALT])
            routes = tuple(tuple(route) for route in self.mover_routes(task, variant, np.random.default_rng(seed)))
            assert all(len(route) >= 2 for route in routes), f"{self.name}: a route needs at least 2 positions"
            cache[key] = routes
        return cache[key]

    def obstacles(self: Any, task: int, variant: int, movers: Movers) -> tuple[Any, ...]:
        """The movers' positions in ``movers``."""
        return tuple(route[i] for route, (i, _) in zip(self.routes(task, variant), movers, strict=True))

    def advance_movers(self: Any, task: int, variant: int, agent: Any, movers: Movers) -> Movers:
        """The movers one tick on, around the agent in state ``agent``."""
        return step_movers(self.routes(task, variant), movers, lambda p: self.mover_overlaps(agent, p))

    # -- the real env ---------------------------------------------------------------------------

    @property
    def agent_state(self: Any) -> Any:
        """The agent's part of the state (the static env's state)."""
        return super().state  # type: ignore[misc]

    @property
    def state(self: Any) -> tuple[Any, Movers]:
        return (self.agent_state, self._movers)

    def _load(self: Any, task: int, variant: int) -> None:
        super()._load(task, variant)  # type: ignore[misc]
        movers = []
        for route in self.routes(task, variant):
            index = int(self.np_random.integers(len(route)))
            heading = 1 if self.np_random.random() < 0.5 else -1
            movers.append((index, heading))
        self._movers = tuple(movers)
        self._collided = False

    def _apply(self: Any, action: Any) -> None:
        task, variant, agent = self.task_index, self.variant_index, self.agent_state
        moved = self.transition_among(task, variant, agent, action, self.obstacles(task, variant, self._movers))
        self._collided = moved != self.transition_among(task, variant, agent, action, ())
        self.put_agent(moved)
        self._movers = self.advance_movers(task, variant, moved, self._movers)

    def _info(self: Any, executed: Any, success: bool) -> dict[str, Any]:
        info = super()._info(executed, success)  # type: ignore[misc]
        info["collision"] = bool(executed is not None and self._collided)
        return info

    def agent_part(self: Any, state: tuple[Any, Movers]) -> Any:
        return state[0]

    def predicted_states(
        self: Any, task: int, variant: int, state: tuple[Any, Movers], actions: Sequence[Any], model: str = "snapshot"
    ) -> list[tuple[Any, Movers]]:
        """The snapshot model's prediction has the movers frozen where they are in ``state``; the predictive
        model's is the world's own (:meth:`transition`, the movers on their schedule)."""
        if model == "predictive":
            return super().predicted_states(task, variant, state, actions, model)  # type: ignore[misc]
        agent, movers = state
        obstacles = self.obstacles(task, variant, movers)
        states = [state]
        for action in actions:
            agent = self.transition_among(task, variant, agent, action, obstacles)
            states.append((agent, movers))
        return states

    def pass_time(self: Any, ticks: int) -> None:
        """``ticks`` world ticks in which the agent stands still and the movers move (planning time)."""
        for _ in range(ticks):
            self._movers = self.advance_movers(self.task_index, self.variant_index, self.agent_state, self._movers)

    def idle_state(self: Any, task: int, variant: int, state: tuple[Any, Movers], ticks: int) -> tuple[Any, Movers]:
        """``state`` after ``ticks`` ticks in which the agent stands still."""
        agent, movers = state
        for _ in range(ticks):
            movers = self.advance_movers(task, variant, agent, movers)
        return (agent, movers)

    # -- models ---------------------------------------------------------------------------------

    def transition(self: Any, task: int, variant: int, state: tuple[Any, Movers], action: Any) -> tuple[Any, Movers]:
        agent, movers = state
        moved = self.transition_among(task, variant, agent, action, self.obstacles(task, variant, movers))
        return (moved, self.advance_movers(task, variant, moved, movers))

    def is_goal_state(self: Any, task: int, variant: int, state: tuple[Any, Movers]) -> bool:
        return bool(super().is_goal_state(task, variant, state[0]))  # type: ignore[misc]

    def observation_for(self: Any, task: int, variant: int, state: tuple[Any, Movers]) -> Any:
        agent, movers = state
        return self.observation_among(task, variant, agent, self.obstacles(task, variant, movers))

    def planning_problem(self: Any, task: int, variant: int, state: tuple[Any, Movers]) -> PlanningProblem:
        """The snapshot model: the movers frozen where they are in ``state``."""
        agent, movers = state
        return self.problem_among(task, variant, agent, self.obstacles(task, variant, movers))

    def predictive_problem(self: Any, task: int, variant: int, state: tuple[Any, Movers]) -> PlanningProblem:
        """The predictive model: the movers' schedule in the search (:class:`MovingProblem`)."""
        agent, movers = state
        first = self.problem_among(task, variant, agent, self.obstacles(task, variant, movers))

        def problem_at(at: Movers) -> Any:
            return self.problem_among(task, variant, agent, self.obstacles(task, variant, at)).problem

        def advance(node: Hashable, at: Movers) -> Movers:
            return self.advance_movers(task, variant, first.env_state(node), at)

        def state_of(node: tuple[Hashable, Movers]) -> Any:
            return (first.env_state(node[0]), node[1])

        problem = MovingProblem(problem_at, advance, movers)
        return PlanningProblem(problem, (first.start, movers), to_env_actions=first.to_env_actions, state_of=state_of)

    def draw(self: Any, task: int, variant: int, states: Sequence[tuple[Any, Movers]]) -> Any:
        """The static env's frame and the agent's positions (the movers are not drawn)."""
        return super().draw(task, variant, [agent for agent, _ in states])  # type: ignore[misc]

    # -- flat state vectors (ROS messages, recordings) -------------------------------------------

    def state_vector(self: Any) -> list[float]:
        """``[task, variant, *encode_state(agent), *(index, heading) per mover]``."""
        flat = [float(value) for mover in self._movers for value in mover]
        return [
            float(self.task_index),
            float(self.variant_index),
            *map(float, self.encode_state(self.agent_state)),
            *flat,
        ]

    def decode_state_vector(self: Any, vector: Any) -> tuple[int, int, tuple[Any, Movers]]:
        """Inverse of :meth:`state_vector`: the static env's checks on its part, then the movers'.

        Raises:
            ValueError: what the static env refuses, or movers that do not fit the task variant's routes
                (their count, an index off a route, a heading other than +1 or -1).
        """
        try:
            values = [float(v) for v in vector]
        except (TypeError, ValueError):
            raise ValueError(f"{self.name}: state vector must be a list of numbers, got {vector!r}") from None
        agent_size = 2 + self.state_size
        task, variant, agent = super().decode_state_vector(values[:agent_size])  # type: ignore[misc]
        routes = self.routes(task, variant)
        rest = values[agent_size:]
        if len(rest) != 2 * len(routes):
            raise ValueError(
                f"{self.name} (moving): state vector must have {agent_size + 2 * len(routes)} entries "
                f"[task, variant, agent ({self.state_size}), index and heading of each of {len(routes)} movers], "
                f"got {len(values)}"
            )
        movers = []
        for number, (route, (index, heading)) in enumerate(
            zip(routes, zip(rest[::2], rest[1::2], strict=True), strict=True)
        ):
            if not (float(index).is_integer() and 0 <= index < len(route)):
                raise ValueError(
                    f"{self.name}: mover {number}'s index must be an integer in [0, {len(route) - 1}], got {index}"
                )
            if heading not in (1.0, -1.0):
                raise ValueError(f"{self.name}: mover {number}'s heading must be +1 or -1, got {heading}")
            movers.append((int(index), int(heading)))
        return task, variant, (agent, tuple(movers))


_CLASSES: dict[type, type] = {}


def moving_class(cls: type[TaskEnv]) -> type[TaskEnv]:
    """``cls`` with its movers (:class:`MovingWorld` first in the MRO); EnvConfigError if it has none."""
    if not cls.moving_supported:
        raise EnvConfigError(
            f"{cls.name} has no moving obstacles: dynamics 'moving' needs an env with moving_supported "
            f"(its valid dynamics: static)"
        )
    if cls not in _CLASSES:
        _CLASSES[cls] = type(f"Moving{cls.__name__}", (MovingWorld, cls), {"__doc__": cls.__doc__})
    return _CLASSES[cls]
