"""The optimal meta-policy: Dijkstra's optimum equals an independent value iteration, and bounds every policy."""

from __future__ import annotations

import pytest
import torch

from training.oracle import OracleSearch, PlanMemo
from wtp_meta.mdp import MetaConfig, MetaEnv
from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
from wtp_sim import make_env


def ensemble(env, seed=0):
    torch.manual_seed(seed)
    return ReactiveEnsemble(EnsembleNet(spec_for(env.observation_shapes(), env.action_space)))


def value_iteration(env, reactive, config, task, variant, plans):
    """Exact optimum by Bellman iteration over every state the options reach (independent of Dijkstra)."""
    start = env.reset(seed=0, options={"task": task, "variant": variant}) and env.state
    edges, frontier, seen = {}, [start], {start}
    while frontier:
        state = frontier.pop()
        if env.is_goal_state(task, variant, state):
            continue
        out = []
        candidates = [(0.0, [reactive.act(env.observation_for(task, variant, state)).action])]
        for option in (1, 2, 3):
            k = config.horizon(option)
            actions = plans.actions(task, variant, state, k)
            if actions:
                candidates.append((config.alpha * k, list(actions)))
        for planning, actions in candidates:
            current, executed = state, 0
            for action in actions:
                current = env.transition(task, variant, current, action)
                executed += 1
                if env.is_goal_state(task, variant, current):
                    break
            out.append((planning + executed, current))
            if current not in seen:
                seen.add(current)
                frontier.append(current)
        edges[state] = out
    value = {s: (0.0 if env.is_goal_state(task, variant, s) else float("inf")) for s in seen}
    for _ in range(len(seen) + 1):
        changed = False
        for state, out in edges.items():
            best = min(cost + value[nxt] for cost, nxt in out)
            if best < value[state] - 1e-12:
                value[state], changed = best, True
        if not changed:
            break
    return -value[start]


@pytest.mark.parametrize("name, tasks", [("maze", [(0, 0), (3, 2), (7, 4)]), ("doorkey", [(0, 0), (5, 0)])])
def test_dijkstra_finds_the_value_iteration_optimum_and_bounds_every_fixed_option(name, tasks):
    env = make_env(name)
    reactive = ensemble(env)
    config = MetaConfig.for_env(name)
    plans = PlanMemo(env)
    for task, variant in tasks:
        best = OracleSearch(env, reactive, config, task, variant, plans).optimum()
        assert best.episode_return == pytest.approx(value_iteration(env, reactive, config, task, variant, plans))
        assert sum(best.option_counts) > 0
        meta = MetaEnv(make_env(name), reactive, config)
        for option in range(4):  # no fixed policy beats the bound
            meta.reset(seed=0, options={"task": task, "variant": variant})
            while True:
                _, _, terminated, truncated, info = meta.step(option)
                if terminated or truncated:
                    break
            assert info["episode_summary"].episode_return <= best.episode_return + 1e-9


def test_the_oracle_needs_a_deterministic_planning_cost():
    env = make_env("maze")
    with pytest.raises(ValueError, match="planning_cost alpha"):
        OracleSearch(env, ensemble(env), MetaConfig(planning_cost="latency"), 0, 0, PlanMemo(env))
