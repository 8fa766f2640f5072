"""Evaluating a meta-policy and the fixed-option baselines: paired episodes, statistics, the oracle.

Every method plays the same episodes (episode ``i`` reset with ``episode_seed(seed, i)``); the
discrete envs' exact oracle (:mod:`training.oracle`) gives the best achievable return per episode.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from training.config import ExperimentConfig
from wtp_meta.arbiter import MetaPolicyModel, episode_seed
from wtp_meta.mdp import CONTINUE, PlanCache
from wtp_reactive import ReactiveEnsemble
from wtp_sim import env_class, make_env
from wtp_sim.interface.records import OPTIONS, REACTIVE


def evaluate(env: gym.Env, choose: Callable[[np.ndarray], int], episodes: int, seed: int) -> dict[str, Any]:
    """Run ``episodes`` episodes with ``choose(obs) -> meta-action``; per-method statistics.

    Episode ``i`` is reset with ``episode_seed(seed, i)`` for every method (a paired comparison);
    ``tasks`` lists each episode's ``[task, variant]``.
    """
    returns, successes, steps, tasks, interruptions, collisions = [], [], [], [], [], []
    counts = np.zeros(len(OPTIONS), dtype=np.int64)
    for episode in range(episodes):
        obs, info = env.reset(seed=episode_seed(seed, episode), options={"episode": episode})
        tasks.append([info["task"], info["variant"]])
        while True:
            obs, _, terminated, truncated, info = env.step(choose(obs))
            if terminated or truncated:
                summary = info["episode_summary"]
                returns.append(summary.episode_return)
                successes.append(summary.success)
                steps.append(summary.steps)
                counts += np.asarray(summary.option_counts)
                interruptions.append(summary.interruptions)
                collisions.append(summary.collisions)
                break
    result = method_statistics(returns, successes, steps, counts, tasks)
    # interruptible plans and moving worlds only: the paper's records have no such keys
    if any(interruptions):
        result["mean_interruptions"] = float(np.mean(interruptions))
    if any(collisions):
        result["mean_collisions"] = float(np.mean(collisions))
    return result


def method_statistics(
    returns: list[float], successes: list[bool], steps: list[int], counts: np.ndarray, tasks: list[list[int]]
) -> dict[str, Any]:
    """One method's evaluation record: mean return, success rate and steps, option shares, every return."""
    total = max(int(np.sum(counts)), 1)
    return {
        "mean_return": float(np.mean(returns)),
        "success_rate": float(np.mean(successes)),
        "mean_steps": float(np.mean(steps)),
        "option_pct": {name: 100.0 * float(c) / total for name, c in zip(OPTIONS, counts, strict=True)},
        "returns": [round(r, 4) for r in returns],
        "tasks": tasks,
    }


def fixed_option(option: int) -> Callable[[np.ndarray], int]:
    """The fixed-option baseline: always ``option``."""
    return lambda _observation: option


def plan_then_continue(option: int, replan_on_deviation: bool = False) -> Callable[[np.ndarray], int]:
    """A fixed option with interruptible plans (``MetaConfig.interrupt``): ``option``, then CONTINUE while its
    plan runs (the paper's fixed option); with ``replan_on_deviation`` a plan whose last step deviated is
    replaced by a new plan of the same horizon (the classical "replan when the plan is blocked" rule).

    Reads the plan monitor at the end of the meta-observation (``PlanRunner.monitor``).
    """

    def choose(observation: np.ndarray) -> int:
        running, deviated = observation[-4] == 1.0, observation[-1] == 1.0
        return CONTINUE if running and not (replan_on_deviation and deviated) else option

    return choose


def baselines(cfg: ExperimentConfig) -> dict[str, Callable[[np.ndarray], int]]:
    """The fixed-option baselines of ``cfg``, by method name: one per option; with interruptible plans the
    plan options continue their plans, and each also has a replan-on-deviation variant (``<option>_replan``)."""
    if not cfg.interrupt:
        return {name: fixed_option(option) for option, name in enumerate(OPTIONS)}
    methods = {OPTIONS[REACTIVE]: fixed_option(REACTIVE)}
    for option in range(1, len(OPTIONS)):
        methods[OPTIONS[option]] = plan_then_continue(option)
    for option in range(1, len(OPTIONS)):
        methods[f"{OPTIONS[option]}_replan"] = plan_then_continue(option, replan_on_deviation=True)
    return methods


def greedy(model: MetaPolicyModel) -> Callable[[np.ndarray], int]:
    """The meta-policy's deterministic choice."""
    return lambda observation: int(model.predict(observation, deterministic=True)[0])


def has_oracle(cfg: ExperimentConfig) -> bool:
    """Whether the optimal meta-policy is computable: a deterministic, static world and planning cost,
    and a finite state graph. A continuous env has none: every reactive action leads to a new state;
    a moving world has none per task start: its movers' phases come from the episode seed."""
    return (
        cfg.noise == 0.0
        and cfg.dynamics == "static"
        and cfg.planning_cost == "alpha"
        and env_class(cfg.env).integer_state
    )


def has_oracle_bound(cfg: ExperimentConfig) -> bool:
    """Whether a continuous env's run has a certified oracle interval (``training.oracle_bound``):
    deterministic world and planning cost, a static world (moving obstacles' phases come from the
    episode seed), an admissible heuristic for the env, and the pretrained ensemble acting (no
    joint training, no worsening)."""
    from training.oracle_heuristics import SUPPORTED

    return (
        cfg.noise == 0.0
        and cfg.dynamics == "static"
        and cfg.planning_cost == "alpha"
        and cfg.env in SUPPORTED
        and not cfg.joint_training
        and cfg.worsen == 0.0
    )


def oracle_evaluation(cfg: ExperimentConfig, ensemble: ReactiveEnsemble, tasks: list[list[int]]) -> dict[str, Any]:
    """The optimal meta-policy (``training.oracle``) on the evaluation episodes ``[task, variant]``."""
    from training.oracle import oracle_table

    t0 = time.perf_counter()
    table = oracle_table(make_env(cfg.env, cfg.env_config()), ensemble, cfg.meta_config())
    episodes = [table[(task, variant)] for task, variant in tasks]
    counts = np.sum([e.option_counts for e in episodes], axis=0)
    returns = [e.episode_return for e in episodes]
    result = method_statistics(returns, [True] * len(episodes), [e.steps for e in episodes], counts, tasks)
    return {**result, "wall_time_s": time.perf_counter() - t0}


CONTINUOUS_MEMO = 50_000
"""Entries of each memo for a continuous env (plans and reactive outputs: tens of MB at most)."""


def memo_caches(cfg: ExperimentConfig) -> dict[str, Any]:
    """The bridge's memos for training and evaluating ``cfg`` (``MetaEnv`` arguments).

    An env with integer states memoises by default. A continuous env without noise is
    deterministic too (world, planner, ensemble), so a state reached again by the same options
    gets the same plan and reactive output: every episode of a task starts alike, and once the
    meta-policy settles, whole episodes repeat (a deterministic evaluation repeats all of them;
    docs/design.md, "Continuous envs: caches, tolerances", has the hit rate and the time saved).
    Both memos are turned on, bounded; with noise the states never repeat and nothing is memoised.
    Exact either way: a hit returns what the call would compute (``wtp_meta.mdp.caches``).
    """
    if env_class(cfg.env).integer_state or not memoises(cfg):
        return {}  # the bridge's default memoises integer states; noisy continuous states never repeat
    return {"plan_cache": PlanCache(max_entries=CONTINUOUS_MEMO), "cache_reactive": True}


def memoises(cfg: ExperimentConfig) -> bool:
    """Whether ``cfg``'s training and evaluation memoise plans and reactive outputs (:func:`memo_caches`):
    integer states always, continuous ones without noise."""
    return env_class(cfg.env).integer_state or cfg.noise == 0.0
