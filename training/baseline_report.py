"""Per task: which fixed planning baseline fails, and how (no reactive policy involved).

``python -m training.baseline_report --env doorkey [--alpha 0.5]`` runs the always-short,
always-medium and always-long baselines from every task start (every variant in Maze; no noise,
so every episode is a deterministic function of the task) and prints per task and option whether
the episode reaches the goal, its steps and return, and for a failure how it fails: the plans
enter a loop (the first repeated state and the cycle length) or, rarely, keep moving until the
time limit. A plan that finds no action falls back to the reactive option, which this report
replaces by the planner's own first action for a horizon of 1 (so the report does not depend on
any ensemble); those decisions are counted.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from training.ppo import set_single_thread
from wtp_meta.mdp import MetaConfig, PlanCache
from wtp_sim import UnknownEnvError, env_class, make_env
from wtp_sim.interface.records import OPTIONS


@dataclass(frozen=True)
class BaselineEpisode:
    """One fixed-option episode from a task start."""

    task: int
    variant: int
    option: str
    success: bool
    steps: int
    episode_return: float
    empty_plans: int
    loop_start: int | None
    """World step at which the state first repeated (None: no state repeated)."""
    loop_length: int | None
    end_state: tuple


def run_baseline(
    env_name: str, task: int, variant: int, option: int, config: MetaConfig, plans: PlanCache
) -> BaselineEpisode:
    env = make_env(env_name)
    env.begin(seed=0, options={"task": task, "variant": variant})
    horizon = config.horizon(option)
    seen: dict[tuple, int] = {env.state: 0}
    loop: tuple[int, int] | None = None
    total, empty, done, success = 0.0, 0, False, False
    while not done:
        outcome = plans.plan(env, horizon)
        actions = outcome.actions
        total -= config.planning_cost_of(horizon, outcome.planning_time_s)
        if not actions:
            empty += 1
            actions = plans.plan(env, 1).actions or (env.random_action(),)
        for action in actions:
            _, reward, success, truncated, _ = env.step(action)
            total += reward
            if env.state in seen and loop is None:
                loop = (seen[env.state], env.steps - seen[env.state])
            seen.setdefault(env.state, env.steps)
            done = success or truncated
            if done:
                break
    return BaselineEpisode(
        task,
        variant,
        OPTIONS[option],
        bool(success),
        env.steps,
        total,
        empty,
        None if loop is None or success else loop[0],
        None if loop is None or success else loop[1],
        env.state,
    )


def report(env_name: str, alpha: float = MetaConfig.alpha) -> list[BaselineEpisode]:
    config = MetaConfig.for_env(env_name, alpha=alpha)
    env = make_env(env_name)
    plans = PlanCache()
    rows = []
    for task in range(len(env.tasks)):
        for variant in range(env.num_variants(task)):
            for option in (1, 2, 3):
                rows.append(run_baseline(env_name, task, variant, option, config, plans))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--alpha", type=float, default=MetaConfig.alpha)
    parser.add_argument("--failures-only", action="store_true", help="print only the episodes that fail")
    args = parser.parse_args(argv)
    set_single_thread()
    try:
        env_class(args.env)
    except UnknownEnvError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    rows = report(args.env, args.alpha)
    print("| task | variant | option | goal | steps | return | empty plans | how it fails | final state |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if args.failures_only and r.success:
            continue
        how = (
            ""
            if r.success
            else (
                f"loops from step {r.loop_start} (cycle {r.loop_length})"
                if r.loop_start is not None
                else "runs out of time"
            )
        )
        print(
            f"| {r.task} | {r.variant} | {r.option} | {'yes' if r.success else 'no'} | {r.steps} | {r.episode_return:.1f} | "
            f"{r.empty_plans} | {how} | {'' if r.success else r.end_state} |"
        )
    for option in OPTIONS[1:]:
        mine = [r for r in rows if r.option == option]
        failed = sorted({r.task for r in mine if not r.success})
        print(
            f"\n{option}: {len(mine) - sum(not r.success for r in mine)}/{len(mine)} reach the goal; failing tasks {failed}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
