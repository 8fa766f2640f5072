"""The optimal meta-policy as a bound: the best return any meta-policy can get from a task start.

With no action noise the world, the planner and a trained ensemble are deterministic, so the
meta-MDP seen from the world state is a deterministic shortest-path problem. Its nodes are world
states; from a non-goal state ``s`` the edges are the options:

* reactive: cost 1, to ``transition(s, reactive_action(s))``;
* plan with horizon ``k``: cost ``alpha * k`` plus one per executed action, to the state the
  plan's actions lead to (execution stops at the goal, as in the meta-step). A plan with no action
  would fall back to the reactive step at a higher cost, so it adds no edge.

Dijkstra's algorithm from the start state gives the exact optimum. It is an upper bound on what
any meta-policy can reach, including one that sees the whole world state (the paper's meta-policy
sees only the meta-observation), so ``(meta - best fixed) / (oracle - best fixed)`` is the share
of the achievable gain a learned meta-policy gets. With action noise (or the latency planning
cost, whose charges are measured times) the problem is not deterministic and no oracle is
computed, nor for a continuous env, where every reactive action leads to a new state and the graph
has no bound. The path's world steps are checked against the env's time limit: truncation is not
modelled (it would only ever lower the optimum of a path that long).
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Hashable
from dataclasses import dataclass

from wtp_meta.mdp import MetaConfig
from wtp_planner import PlannerConfig, plan_from
from wtp_reactive import ReactivePolicy
from wtp_sim import TaskEnv
from wtp_sim.records import OPTIONS, REACTIVE, Action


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


def optimal_episode(
    env: TaskEnv,
    reactive: ReactivePolicy,
    config: MetaConfig,
    task: int,
    variant: int,
    plans: PlanMemo,
    start: Hashable | None = None,
    reactive_actions: dict[Hashable, Action] | None = None,
) -> OracleEpisode:
    """Dijkstra over world states from the start of ``task`` / ``variant``, or from the world state
    ``start`` of that task (module docstring). ``reactive_actions`` memoises the ensemble's action
    per state across calls."""
    if config.planning_cost != "alpha":
        raise ValueError("the oracle needs deterministic planning costs (planning_cost alpha)")
    config = config.resolved(env.name)
    env.begin(seed=0, options={"task": task, "variant": variant})
    start = env.state if start is None else start
    reactive_actions = {} if reactive_actions is None else reactive_actions
    counter = itertools.count()
    best: dict[Hashable, float] = {start: 0.0}
    came: dict[Hashable, tuple[Hashable, int, int]] = {}  # state -> (previous state, option, steps of the edge)
    steps_to: dict[Hashable, int] = {start: 0}
    heap: list[tuple[float, int, Hashable]] = [(0.0, next(counter), start)]
    expanded = 0
    while heap:
        cost, _, state = heapq.heappop(heap)
        if cost > best[state]:
            continue
        if env.is_goal_state(task, variant, state):
            return _episode(state, cost, came, steps_to, expanded, env.max_steps)
        expanded += 1
        if state not in reactive_actions:
            reactive_actions[state] = reactive.act(env.observation_for(task, variant, state)).action
        edges = [(REACTIVE, 0.0, [reactive_actions[state]])]  # (option, planning cost, actions)
        for option in range(1, len(OPTIONS)):
            horizon = config.horizon(option)
            actions = plans.actions(task, variant, state, horizon)
            if actions:
                edges.append((option, config.alpha * horizon, list(actions)))
        for option, planning, edge_actions in edges:
            current, executed = execute(env, task, variant, state, edge_actions)
            total = cost + planning + executed
            if total < best.get(current, float("inf")):
                best[current] = total
                came[current] = (state, option, executed)
                steps_to[current] = steps_to[state] + executed
                heapq.heappush(heap, (total, next(counter), current))
    raise UnreachableGoalError(f"{env.name} task {task} variant {variant}: the goal is unreachable with the options")


def execute(env: TaskEnv, task: int, variant: int, state: Hashable, actions: list[Action]) -> tuple[Hashable, int]:
    """The state ``actions`` lead to from ``state`` and how many ran: execution stops at the goal, as in the meta-step."""
    executed = 0
    for action in actions:
        state = env.transition(task, variant, state, action)
        executed += 1
        if env.is_goal_state(task, variant, state):
            break
    return state, executed


def _episode(goal, cost, came, steps_to, expanded, max_steps) -> OracleEpisode:
    counts = [0] * len(OPTIONS)
    state = goal
    while state in came:
        state, option, _ = came[state]
        counts[option] += 1
    steps = steps_to[goal]
    if steps > max_steps:
        raise RuntimeError(f"the optimal path takes {steps} world steps, beyond the time limit {max_steps}")
    return OracleEpisode(-cost, steps, tuple(counts), expanded)


def oracle_table(
    env: TaskEnv, reactive: ReactivePolicy, config: MetaConfig, plans: PlanMemo | None = None
) -> dict[tuple[int, int], OracleEpisode]:
    """The optimal episode of every task start (every variant), by ``(task, variant)``."""
    plans = plans or PlanMemo(env)
    return {
        (task, variant): optimal_episode(env, reactive, config, task, variant, plans)
        for task in range(len(env.tasks))
        for variant in range(env.num_variants(task))
    }
