"""Scripted meta-policies that measure what the meta-observation supports (docs/boxpush_gap.md).

``python -m training.diagnostics --env boxpush --ensemble E.pt [--episodes 300] [--seed 0]``
evaluates, on the same evaluation episodes as ``reproduce`` (``episode_seed(seed, i)``), with the
given ensemble and no learning:

* ``react first j, then long``: the reactive option for the first ``j`` decisions of an episode,
  then always the long plan (``j`` = 1, 2, 5, 10, all). This is what a policy near "always long"
  sees when it tries the reactive option a few times: if the return does not improve until ``j``
  covers whole episodes, single reactive choices carry no advantage (a plateau).
* ``sticky threshold theta``: the reactive option while the meta-observation's uncertainty feature
  stays at or below ``theta`` and no plan was chosen yet; from the first plan on, always the long
  plan. A policy an MLP on the meta-observation can represent (the previous option is in it).

It prints each policy's mean return and option shares beside always-long and the oracle's.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from training.evaluation import evaluate, fixed_option
from training.oracle import oracle_table
from training.ppo import set_single_thread
from wtp_meta.mdp import MetaConfig, MetaEnv
from wtp_reactive import ModelFileError, load_ensemble
from wtp_sim import UnknownEnvError, make_env
from wtp_sim.interface.records import OPTIONS, REACTIVE

LONG = len(OPTIONS) - 1


def react_first(j: int | None) -> Callable[[np.ndarray], int]:
    """Reactive for the first ``j`` decisions of each episode (None: always), then long."""
    decisions = {"n": 0}

    def choose(observation: np.ndarray) -> int:
        if not observation[2:].any():  # an empty history: a new episode
            decisions["n"] = 0
        decisions["n"] += 1
        return REACTIVE if j is None or decisions["n"] <= j else LONG

    return choose


def sticky_threshold(theta: float, features: int) -> Callable[[np.ndarray], int]:
    """Reactive while the newest uncertainty feature is <= theta and no plan was chosen yet, else long."""

    def choose(observation: np.ndarray) -> int:
        entries = observation.reshape(-1, features)
        previous = entries[0, 2:]
        planned_before = bool(previous[1:].any())
        return LONG if planned_before or entries[0, 0] > theta else REACTIVE

    return choose


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--ensemble", type=Path, required=True)
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (the episodes of that seed's eval)")
    args = parser.parse_args(argv)
    set_single_thread()
    try:
        ensemble, _ = load_ensemble(args.ensemble)
        meta = MetaEnv(make_env(args.env), ensemble, MetaConfig())
    except (ModelFileError, UnknownEnvError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    features = meta.config.features_per_step
    policies: dict[str, Callable[[np.ndarray], int]] = {"always long": fixed_option(LONG)}
    for j in (1, 2, 5, 10):
        policies[f"react first {j}, then long"] = react_first(j)
    policies["always reactive"] = react_first(None)
    for theta in (0.3, 0.4, 0.5, 0.6, 0.7):
        policies[f"sticky threshold {theta}"] = sticky_threshold(theta, features)
    print(f"| policy ({args.env}, {args.episodes} episodes of seed {args.seed}) | mean return | reactive % | long % |")
    print("|---|---|---|---|")
    tasks = None
    for name, choose in policies.items():
        result = evaluate(meta, choose, args.episodes, args.seed)
        tasks = result["tasks"]
        pct = result["option_pct"]
        print(f"| {name} | {result['mean_return']:.2f} | {pct['reactive']:.1f} | {pct['long']:.1f} |")
    table = oracle_table(make_env(args.env), ensemble, MetaConfig.for_env(args.env))
    oracle = float(np.mean([table[(t, v)].episode_return for t, v in tasks or []]))
    print(f"| oracle (optimal meta-policy, full state) | {oracle:.2f} | | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
