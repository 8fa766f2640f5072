"""The optimal meta-policy as a bound: the best return any meta-policy can get from a task start.

With no action noise the world, the planner and a trained ensemble are deterministic, so the
meta-MDP seen from the world state is a deterministic shortest-path problem. Its nodes are world
states; from a non-goal state ``s`` the edges are the options:

* reactive: cost 1, to ``transition(s, reactive_action(s))``;
* plan with horizon ``k``: cost ``alpha * k`` plus one per executed action, to the state the
  plan's actions lead to (execution stops at the goal, as in the meta-step). A plan with no action
  would fall back to the reactive step at a higher cost, so it adds no edge.

A* from the start state gives the exact optimum. Its heuristic (:mod:`training.oracle_heuristics`)
is admissible: every option runs at least one world step and costs at least one per step, so a
lower bound on the world steps to the goal bounds the cost. It is 0 for the integer-state envs,
where the search is Dijkstra's algorithm (the same pops as before the heuristic existed: a test
holds the episodes and expansion counts), and a distance over the largest move of one step for
Navigation and Fetch. The optimum is an upper bound on what any meta-policy can reach, including
one that sees the whole world state (the paper's meta-policy sees only the meta-observation), so
``(meta - best fixed) / (oracle - best fixed)`` is the share of the achievable gain a learned
meta-policy gets. With action noise (or the latency planning cost, whose charges are measured
times) the problem is not deterministic and no oracle is computed.

A continuous env is deterministic at noise 0 too, but every reactive action leads to a new state
(states are tuples of floats, memoised exactly) and the graph has no useful bound on its size:
:meth:`OracleSearch.bounded` stops after a budget of expansions and returns a certified interval
(:class:`OracleBound`): the best complete episode found (seeded with the four fixed options'
episodes) below, the smallest ``g + h`` on the open list above (no episode that has not been
found can do better, ``h`` being admissible); the two meet when the search finishes.
``training.oracle_bound`` adds it to a run's records. The path's world steps are checked against
the env's time limit for the exact optimum: truncation is not modelled (it would only ever lower
the optimum of a path that long).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Hashable
from dataclasses import dataclass

from training.oracle_heuristics import steps_lower_bound
from wtp_meta.mdp import MetaConfig
from wtp_planner import PlannerConfig, plan_from
from wtp_reactive import ReactivePolicy
from wtp_sim import TaskEnv
from wtp_sim.interface.records import OPTIONS, REACTIVE, Action


class UnreachableGoalError(RuntimeError):
    """No sequence of options reaches the goal from the state searched from."""


@dataclass(frozen=True)
class OracleEpisode:
    """The optimal meta-policy's episode from one task start."""

    episode_return: float
    steps: int
    option_counts: tuple[int, ...]
    expanded: int
    """World states whose options were evaluated."""


class PlanMemo:
    """Plans by ``(task, variant, state, horizon)``: they do not depend on the ensemble, so seeds share them."""

    def __init__(self, env: TaskEnv, config: PlannerConfig | None = None) -> None:
        self.env, self.config = env, config or PlannerConfig()
        self._plans: dict[tuple[Hashable, ...], tuple[Action, ...]] = {}

    def actions(self, task: int, variant: int, state: Hashable, horizon: int) -> tuple[Action, ...]:
        key = (task, variant, state, horizon)
        if key not in self._plans:
            self._plans[key] = plan_from(self.env, task, variant, state, horizon, self.config).actions
        return self._plans[key]


@dataclass(frozen=True)
class OracleBound:
    """A certified interval on the optimal meta-policy's return from one task start (A* stopped at a budget).

    ``lower`` is the return of the best complete episode found (the incumbent), ``upper`` the
    negated smallest ``g + h`` left on the open list (``h`` admissible: no episode can do better).
    ``exact`` when the search finished (the goal popped first, or nothing left below the
    incumbent): then ``lower == upper`` is the optimum.
    """

    lower: float
    upper: float
    exact: bool
    steps: int
    """World steps of the incumbent's episode."""
    option_counts: tuple[int, ...]
    """Options of the incumbent's episode."""
    expanded: int

    @property
    def mean(self) -> float:
        """The interval's midpoint (what Table 1 shows as the Oracle return when it is not exact)."""
        return (self.lower + self.upper) / 2.0


class OracleSearch:
    """A* over world states with the options as edges (module docstring), from the start of ``task``
    / ``variant`` or from the world state ``start`` of that task; ``reactive_actions`` memoises the
    ensemble's action per state across searches (plans are memoised in ``plans``).

    :meth:`optimum` runs to the end: the exact optimum. :meth:`bounded` stops after a budget of
    expansions: a certified interval.
    """

    def __init__(
        self,
        env: TaskEnv,
        reactive: ReactivePolicy,
        config: MetaConfig,
        task: int,
        variant: int,
        plans: PlanMemo,
        start: Hashable | None = None,
        reactive_actions: dict[Hashable, Action] | None = None,
    ) -> None:
        if config.planning_cost != "alpha":
            raise ValueError("the oracle needs deterministic planning costs (planning_cost alpha)")
        self.env, self.reactive, self.config = env, reactive, config.resolved(env.name)
        self.task, self.variant, self.plans = task, variant, plans
        env.begin(seed=0, options={"task": task, "variant": variant})
        self.start = env.state if start is None else start
        self.reactive_actions = {} if reactive_actions is None else reactive_actions
        self.h = steps_lower_bound(env)
        self.counter = itertools.count()
        self.best: dict[Hashable, float] = {self.start: 0.0}
        self.came: dict[
            Hashable, tuple[Hashable, int, int]
        ] = {}  # state -> (previous state, option, steps of the edge)
        self.steps_to: dict[Hashable, int] = {self.start: 0}
        start_f = 0.0 + self.h(task, variant, self.start)
        self.heap: list[tuple[float, int, float, Hashable]] = [(start_f, next(self.counter), 0.0, self.start)]
        self.expanded = 0
        self.goal: Hashable | None = None
        self.upper = math.inf
        """Cost of the best complete episode known (a found goal or a seeded fixed option's episode)."""
        self.seeded: tuple[int, tuple[int, ...]] | None = None
        """Steps and option counts of the seeded incumbent, while it is the best known."""

    def optimum(self) -> OracleEpisode:
        """The exact optimum: A* with the env's admissible heuristic, which is 0 for the
        integer-state envs (Dijkstra's algorithm)."""
        if not self.run(budget=None):
            raise UnreachableGoalError(self._unreachable("with the options"))
        return self.episode()

    def bounded(self, budget: int) -> OracleBound:
        """The certified interval on the optimum after at most ``budget`` expansions in all
        (:class:`OracleBound`). The incumbent starts as the best of the four fixed options' episodes
        from the same state (the baselines; cheap, their states are memoised), and the search prunes
        what cannot beat it."""
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
            raise ValueError(f"the oracle's budget is a number of expansions, at least 1; got {budget!r}")
        for option in range(len(OPTIONS)):
            self.seed_fixed(option)
        finished = self.run(budget)
        if math.isinf(self.upper):
            raise UnreachableGoalError(self._unreachable(f"within {budget} expansions"))
        lower_cost = self.upper if finished else min(self.upper, self.open_bound())
        steps, counts = self.incumbent_path()
        return OracleBound(-self.upper, -lower_cost, lower_cost >= self.upper, steps, counts, self.expanded)

    def _unreachable(self, how: str) -> str:
        return f"{self.env.name} task {self.task} variant {self.variant}: no episode reaches the goal {how}"

    def reactive_action(self, state: Hashable) -> Action:
        if state not in self.reactive_actions:
            observation = self.env.observation_for(self.task, self.variant, state)
            self.reactive_actions[state] = self.reactive.act(observation).action
        return self.reactive_actions[state]

    def edges(self, state: Hashable) -> list[tuple[int, float, list[Action]]]:
        """``(option, planning cost, actions)`` of every option at ``state`` (a plan with no action adds none)."""
        edges = [(REACTIVE, 0.0, [self.reactive_action(state)])]
        for option in range(1, len(OPTIONS)):
            horizon = self.config.horizon(option)
            actions = self.plans.actions(self.task, self.variant, state, horizon)
            if actions:
                edges.append((option, self.config.alpha * horizon, list(actions)))
        return edges

    def seed_fixed(self, option: int) -> None:
        """Make the fixed ``option``'s episode from the start the incumbent if it is the best known
        (a plan with no action falls back to the reactive step, as in the meta-step)."""
        env, state, cost, steps = self.env, self.start, 0.0, 0
        counts = [0] * len(OPTIONS)
        while steps < env.max_steps:
            planning, actions = 0.0, [self.reactive_action(state)]
            if option != REACTIVE:
                horizon = self.config.horizon(option)
                planning = self.config.alpha * horizon
                actions = list(self.plans.actions(self.task, self.variant, state, horizon)) or actions
            state, executed = execute(env, self.task, self.variant, state, actions)
            cost, steps = cost + planning + executed, steps + executed
            counts[option] += 1
            if env.is_goal_state(self.task, self.variant, state):
                if cost < self.upper:
                    self.upper, self.seeded = cost, (steps, tuple(counts))
                return

    def run(self, budget: int | None) -> bool:
        """Expand until the goal pops (True), the open list empties (True when an incumbent exists:
        nothing left can beat it) or ``budget`` expansions were made in all (False)."""
        env, task, variant, heap, best = self.env, self.task, self.variant, self.heap, self.best
        while heap:
            if budget is not None and self.expanded >= budget:
                return False
            f, _, cost, state = heapq.heappop(heap)
            if cost > best[state]:
                continue
            if env.is_goal_state(task, variant, state):
                self.goal, self.upper, self.seeded = state, cost, None
                return True
            self.expanded += 1
            for option, planning, edge_actions in self.edges(state):
                current, executed = execute(env, task, variant, state, edge_actions)
                total = cost + planning + executed
                if total < best.get(current, math.inf):
                    f_next = total + self.h(task, variant, current)
                    if f_next > self.upper:
                        continue  # cannot beat the incumbent
                    best[current] = total
                    self.came[current] = (state, option, executed)
                    self.steps_to[current] = self.steps_to[state] + executed
                    heapq.heappush(heap, (f_next, next(self.counter), total, current))
                    if total < self.upper and env.is_goal_state(task, variant, current):
                        self.goal, self.upper, self.seeded = current, total, None
        return not math.isinf(self.upper)

    def open_bound(self) -> float:
        """The smallest ``g + h`` on the open list (stale entries dropped): no unfinished episode costs less."""
        heap, best = self.heap, self.best
        while heap and heap[0][2] > best[heap[0][3]]:
            heapq.heappop(heap)
        return heap[0][0] if heap else math.inf

    def incumbent_path(self) -> tuple[int, tuple[int, ...]]:
        """World steps and option counts of the best known episode."""
        if self.seeded is not None:
            return self.seeded
        counts = [0] * len(OPTIONS)
        state = self.goal
        while state in self.came:
            state, option, _ = self.came[state]
            counts[option] += 1
        return self.steps_to[self.goal], tuple(counts)

    def episode(self) -> OracleEpisode:
        steps, counts = self.incumbent_path()
        if steps > self.env.max_steps:
            raise RuntimeError(
                f"the optimal path takes {steps} world steps, beyond the time limit {self.env.max_steps}"
            )
        return OracleEpisode(-self.upper, steps, counts, self.expanded)


def execute(env: TaskEnv, task: int, variant: int, state: Hashable, actions: list[Action]) -> tuple[Hashable, int]:
    """The state ``actions`` lead to from ``state`` and how many ran: execution stops at the goal, as in the meta-step.

    Each action is validated first, as the env's step does (Navigation shortens a reactive
    displacement longer than its reach; a no-op for the actions of the other envs)."""
    executed = 0
    for action in actions:
        state = env.transition(task, variant, state, env.validate_action(action))
        executed += 1
        if env.is_goal_state(task, variant, state):
            break
    return state, executed


def oracle_table(
    env: TaskEnv, reactive: ReactivePolicy, config: MetaConfig, plans: PlanMemo | None = None
) -> dict[tuple[int, int], OracleEpisode]:
    """The optimal episode of every task start (every variant), by ``(task, variant)``."""
    plans = plans or PlanMemo(env)
    return {
        (task, variant): OracleSearch(env, reactive, config, task, variant, plans).optimum()
        for task in range(len(env.tasks))
        for variant in range(env.num_variants(task))
    }
