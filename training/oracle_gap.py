"""Where a meta-policy loses return against the optimal meta-policy: decision by decision.

``python -m training.oracle_gap --run results/doorkey/runs/<tag>/seed_0 [--episodes 100]``
re-derives the run's models if they are not there (the record stays as it is), plays its first
evaluation episodes with the greedy meta-policy (the same episode seeds as the evaluation), and
at every decision state ``s`` computes, for each option ``a``, ``Q(s, a)``: the cost of the option
from ``s`` (its planning cost and executed steps, a plan with no action falling back to the
reactive step as in the meta-step) plus the optimal cost-to-go from the state it leads to
(:meth:`training.oracle.OracleSearch.optimum` from that state). The regret of a decision is
``Q(s, chosen) - min_a Q(s, a)``; along an episode the regrets add up to the episode's shortfall
against the oracle (exact: noise 0, deterministic options). It prints:

* the share of decisions that are optimal and the regret, overall and by task (ID or OOD);
* the confusion between the option chosen and the optimal options, weighted by regret;
* the regret by the reactive uncertainty at the decision (quartiles), and how often states with
  the same meta-observation need different options (the meta-observation cannot tell them apart:
  no policy of it can be optimal on both).

Only for the envs with an oracle (integer states, noise 0, planning cost alpha).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections import Counter, defaultdict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training.config import ExperimentConfig
from training.evaluation import has_oracle, memo_caches
from training.oracle import OracleSearch, PlanMemo, UnreachableGoalError, execute
from training.pipeline import ensure_bulk, make_meta_env
from training.ppo import set_single_thread
from wtp_meta.arbiter import episode_seed
from wtp_meta.mdp import MetaConfig
from wtp_reactive import ReactivePolicy
from wtp_sim import TaskEnv
from wtp_sim.interface.records import OPTIONS, REACTIVE, Action


@dataclass(frozen=True)
class Decision:
    """One decision of the played policy, with every option's value."""

    task: int
    variant: int
    in_distribution: bool
    chosen: int
    q: tuple[float, ...]
    """Cost of each option from the decision state, then optimally on (lower is better)."""
    uncertainty: float
    observation: tuple[float, ...]

    @property
    def dead_end(self) -> bool:
        """No option reaches the goal from here any more (Box Push: a box pushed where it cannot leave)."""
        return math.isinf(min(self.q))

    @property
    def into_dead_end(self) -> bool:
        """The chosen option leads where the goal is unreachable while another option does not."""
        return math.isinf(self.q[self.chosen]) and not self.dead_end

    @property
    def regret(self) -> float:
        """``Q(chosen) - min Q``; 0 in a dead end, infinite into one (the report counts those apart)."""
        return 0.0 if self.dead_end else self.q[self.chosen] - min(self.q)

    @property
    def optimal(self) -> frozenset[int]:
        best = min(self.q)
        return frozenset(a for a, v in enumerate(self.q) if v <= best + 1e-9)


class OptionValues:
    """``Q(s, a)`` of every option at world states of one env (memoised cost-to-go and plans)."""

    def __init__(self, env: TaskEnv, reactive: ReactivePolicy, config: MetaConfig) -> None:
        self.env, self.reactive, self.config = env, reactive, config.resolved(env.name)
        self.plans = PlanMemo(env)
        self._actions: dict[tuple[int, int], dict[Hashable, Action]] = defaultdict(dict)
        """The ensemble's action by world state, per task and variant (a state alone does not say the layout)."""
        self._to_go: dict[tuple[int, int, Hashable], float] = {}

    def cost_to_go(self, task: int, variant: int, state: Hashable) -> float:
        """The optimal cost from ``state`` to the goal; infinite where no option sequence reaches it."""
        key = (task, variant, state)
        if key not in self._to_go:
            try:
                search = OracleSearch(
                    self.env,
                    self.reactive,
                    self.config,
                    task,
                    variant,
                    self.plans,
                    state,
                    self._actions[(task, variant)],
                )
                episode = search.optimum()
                self._to_go[key] = -episode.episode_return
            except UnreachableGoalError:
                self._to_go[key] = math.inf
        return self._to_go[key]

    def q_values(self, task: int, variant: int, state: Hashable) -> tuple[float, ...]:
        env = self.env
        reactive_actions = self._actions[(task, variant)]
        if state not in reactive_actions:
            reactive_actions[state] = self.reactive.act(env.observation_for(task, variant, state)).action
        values = []
        for option in range(len(OPTIONS)):
            planning, actions = 0.0, [reactive_actions[state]]
            if option != REACTIVE:
                horizon = self.config.horizon(option)
                planning = self.config.alpha * horizon
                actions = list(self.plans.actions(task, variant, state, horizon)) or actions  # empty: the fallback
            current, executed = execute(env, task, variant, state, actions)
            to_go = 0.0 if env.is_goal_state(task, variant, current) else self.cost_to_go(task, variant, current)
            values.append(planning + executed + to_go)
        return tuple(values)


def play(
    cfg: ExperimentConfig, acting: ReactivePolicy, choose: Callable[[np.ndarray], int], episodes: int, seed: int
) -> tuple[list[list[Decision]], list[float], list[float]]:
    """The decisions of ``episodes`` evaluation episodes; each episode's return and its oracle return."""
    meta = make_meta_env(cfg, acting, **memo_caches(cfg))
    values = OptionValues(make_env_like(meta.world), acting, cfg.meta_config())
    played, returns, optimal = [], [], []
    for i in range(episodes):
        observation, _ = meta.reset(seed=episode_seed(seed, i))
        world = meta.world
        task, variant = world.task_index, world.variant_index
        optimal.append(-values.cost_to_go(task, variant, world.state))
        decisions: list[Decision] = []
        total, done = 0.0, False
        while not done:
            option = int(choose(observation))
            q = values.q_values(task, variant, world.state)
            decisions.append(
                Decision(
                    task,
                    variant,
                    bool(world.in_distribution),
                    option,
                    q,
                    float(meta.reactive_output.uncertainty),
                    tuple(round(float(v), 4) for v in np.asarray(observation).ravel()),
                )
            )
            observation, reward, terminated, truncated, _ = meta.step(option)
            total += reward
            done = terminated or truncated
        played.append(decisions)
        returns.append(total)
    return played, returns, optimal


def make_env_like(world: TaskEnv) -> TaskEnv:
    """A second env of the same kind and settings, for the oracle's searches (the played one keeps its state)."""
    from wtp_sim import make_env

    return make_env(world.name, world.config)


def report(played: list[list[Decision]], returns: list[float], optimal: list[float]) -> str:
    every = [d for episode in played for d in episode]
    decisions = [d for d in every if not d.dead_end and not d.into_dead_end]
    lines = [f"episodes {len(played)}, decisions {len(every)}"]
    dead = [d for d in every if d.into_dead_end]
    if dead or len(decisions) < len(every):
        lines.append(
            f"decisions into a dead end (the goal unreachable after them, reachable before): {len(dead)}; "
            f"decisions in a dead end: {sum(d.dead_end for d in every)}; both are left out below"
        )
    lines.append(f"mean return {statistics.mean(returns):.2f}, oracle {statistics.mean(optimal):.2f}")
    regret = sum(d.regret for d in decisions)
    lines.append(
        f"optimal decisions {100 * sum(d.chosen in d.optimal for d in decisions) / len(decisions):.1f}%, "
        f"regret {regret / len(played):.2f} per episode"
    )
    lines.append("\n| tasks | decisions | optimal | regret per episode |\n|---|---|---|---|")
    for label, keep in (("in distribution", True), ("out of distribution", False)):
        part = [d for d in decisions if d.in_distribution == keep]
        if part:
            share = 100 * sum(d.chosen in d.optimal for d in part) / len(part)
            lines.append(f"| {label} | {len(part)} | {share:.1f}% | {sum(d.regret for d in part) / len(played):.2f} |")
    lines.append("\n| task | episodes' regret (sum) | decisions | optimal |\n|---|---|---|---|")
    by_task: dict[int, list[Decision]] = defaultdict(list)
    for d in decisions:
        by_task[d.task].append(d)
    for task, part in sorted(by_task.items(), key=lambda kv: -sum(d.regret for d in kv[1]))[:8]:
        share = 100 * sum(d.chosen in d.optimal for d in part) / len(part)
        lines.append(f"| {task} | {sum(d.regret for d in part):.1f} | {len(part)} | {share:.1f}% |")
    lines.append("\n| chosen -> an optimal option | decisions | regret (sum) |\n|---|---|---|")
    confusion: Counter[tuple[str, str]] = Counter()
    weight: defaultdict[tuple[str, str], float] = defaultdict(float)
    for d in decisions:
        if d.chosen not in d.optimal:
            key = (OPTIONS[d.chosen], "/".join(OPTIONS[a] for a in sorted(d.optimal)))
            confusion[key] += 1
            weight[key] += d.regret
    for key, lost in sorted(weight.items(), key=lambda kv: -kv[1])[:8]:
        lines.append(f"| {key[0]} -> {key[1]} | {confusion[key]} | {lost:.1f} |")
    quartiles = np.quantile([d.uncertainty for d in decisions], [0.25, 0.5, 0.75])
    lines.append("\n| reactive uncertainty | decisions | optimal | regret (sum) |\n|---|---|---|---|")
    bounds = [-np.inf, *quartiles, np.inf]
    for lo, hi in zip(bounds, bounds[1:], strict=False):
        part = [d for d in decisions if lo < d.uncertainty <= hi]
        if part:
            share = 100 * sum(d.chosen in d.optimal for d in part) / len(part)
            lines.append(f"| ({lo:.4g}, {hi:.4g}] | {len(part)} | {share:.1f}% | {sum(d.regret for d in part):.1f} |")
    groups: dict[tuple[float, ...], list[Decision]] = defaultdict(list)
    for d in decisions:
        groups[d.observation].append(d)
    shared = [g for g in groups.values() if len(g) > 1]
    aliased = [g for g in shared if not frozenset.intersection(*(d.optimal for d in g))]
    lost = sum(d.regret for g in aliased for d in g)
    lines.append(
        f"\nmeta-observations seen at more than one decision: {len(shared)}; of them {len(aliased)} need "
        f"options no single choice satisfies (regret there {lost:.1f} of {regret:.1f})"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.oracle_gap", description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a run's seed folder (holds config.json)")
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args(argv)
    config_path = args.run / "config.json"
    if not config_path.is_file():
        print(
            f"error: {config_path} not found: give a run's seed folder, e.g. results/maze/runs/<tag>/seed_0",
            file=sys.stderr,
        )
        return 2
    if args.episodes < 1:
        print("error: --episodes must be at least 1", file=sys.stderr)
        return 2
    saved: dict[str, Any] = json.loads(config_path.read_text())
    cfg, seed = ExperimentConfig.from_dict(saved["config"]), int(saved["seed"])
    if not has_oracle(cfg):
        print(
            f"error: {cfg.env} at noise {cfg.noise} ({cfg.planning_cost} planning cost) has no oracle", file=sys.stderr
        )
        return 2
    set_single_thread()
    out = args.run.parents[3]
    _, acting, model = ensure_bulk(out, cfg, seed)
    played, returns, optimal = play(
        cfg, acting, lambda o: int(model.predict(o, deterministic=True)[0]), args.episodes, seed
    )
    print(f"# {cfg.env} {args.run} (seed {seed}): the greedy meta-policy against the oracle\n")
    print(report(played, returns, optimal))
    return 0


if __name__ == "__main__":
    sys.exit(main())
