"""How long each env's tasks are: the planner's solution length from every task start, beside the horizons.

Usage::

    .venv/bin/python benchmarks/task_lengths.py [--envs boxpush,...] [--max-expansions 2000000]

For every task and start/goal variant of an env (noise 0), the planner searches from the start
with the env's whole step limit as horizon and a large node budget: with an admissible heuristic
its plan length is the optimal number of world steps in the discrete envs, and the lattice's
optimal path for Navigation and Fetch (executed through the env's own step rule; a plan cut short
by the arm's collision check is counted as not reaching the goal). Prints a Markdown table:
min / median / max plan length of the tasks it solves, how many it solves, and the env's task
horizon and plan horizons (the paper's appendix reads the task horizon as roughly a task's
solution length, and sets the plan horizons to 15/30/50% of it).
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parents[1]))
from wtp_planner import PlannerConfig, plan_from  # noqa: E402
from wtp_sim import env_names, make_env  # noqa: E402


def task_lengths(env_name: str, max_expansions: int) -> tuple[list[int], int]:
    """Plan lengths of the starts whose plan reaches the goal, and the number of starts tried."""
    env = make_env(env_name)
    config = PlannerConfig(max_expansions=max_expansions)
    lengths, tried = [], 0
    for task in range(len(env.tasks)):
        for variant in range(env.num_variants(task)):
            env.begin(seed=0, options={"task": task, "variant": variant})
            tried += 1
            result = plan_from(env, task, variant, env.state, env.max_steps, config)
            if result.reaches_goal:
                lengths.append(len(result.actions))
    return lengths, tried


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default=",".join(env_names()), help=f"comma-separated, of {', '.join(env_names())}")
    parser.add_argument("--max-expansions", type=int, default=2_000_000, help="search-node budget per start")
    args = parser.parse_args(argv)
    envs = [e for e in args.envs.split(",") if e]
    unknown = [e for e in envs if e not in env_names()]
    if unknown or args.max_expansions < 1:
        parser.error(
            f"unknown env(s) {unknown} (valid: {', '.join(env_names())})" if unknown else "--max-expansions >= 1"
        )
    print("| env | starts solved | optimal length min / median / max | task horizon | plan horizons |")
    print("|---|---|---|---|---|")
    for env_name in envs:
        lengths, tried = task_lengths(env_name, args.max_expansions)
        env = make_env(env_name)
        spread = f"{min(lengths)} / {statistics.median(lengths):g} / {max(lengths)}" if lengths else "-"
        horizons = "/".join(str(h) for h in env.plan_horizons)
        print(f"| {env_name} | {len(lengths)} of {tried} | {spread} | {env.task_horizon} | {horizons} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
