"""Asynchronous planning in real time (planning_cost latency) through the composed ROS 2 graph.

Runs episodes of an env through the four nodes in this process (``run_composed``, as the graph
tests do) with ``planning async`` and ``planning_cost latency``, once per control period given,
on seeded untrained artefacts (whose meta-policy chooses plan options often; a trained policy
may never plan). Per plan option it reads the reactive steps the arbiter took while the goal ran
back from the decision's actions (the ticks: the shortest prefix after which the plan's timetable
runs; a lower bound, since a reactive step that equals the planned action of its tick hides that
tick) and prints, per control period, the median and largest ticks, ``ceil(round trip / period)``
for comparison (what the arbiter counts by construction, and what the gym bridge would count from
the same time; the graph test checks the exact count), the goals' round trips and the
cancellations (goals still running when the episode ended).

    scripts/ros_env.sh .venv/bin/python benchmarks/realtime_async.py [--env maze] [--periods 0.05,0.005,0.001]
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
from pathlib import Path

from wtp_meta.bringup.artefacts import untrained_artefacts
from wtp_meta.bringup.composed_node import run_composed


def ticks_of(decision) -> int:
    """The reactive steps before the plan's timetable took over (0 if the plan ran from its first action).

    Read from the actions, so a lower bound: a reactive action equal to the plan's for its tick counts as planned."""
    actions, planned = decision.actions, decision.plan.actions
    n = len(actions)
    return next(t for t in range(n + 1) if actions[t:] == planned[t:n])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="maze")
    parser.add_argument("--dynamics", default="moving", help="static or moving")
    parser.add_argument("--periods", default="0.05,0.005,0.001", help="comma-separated control periods, seconds")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=3, help="seed of the untrained artefacts and of the run")
    parser.add_argument("--domain-id", type=int, default=57, help="ROS_DOMAIN_ID of the graph (a private one)")
    args = parser.parse_args(argv)
    periods = [float(p) for p in args.periods.split(",")]
    print(f"# asynchronous planning, planning_cost latency, {args.env} ({args.dynamics}), {args.episodes} episodes")
    print()
    print("| control period (ms) | plans | ticks median / max | ceil(round trip / period) median / max | "
          "round trip median (ms) | cancellations | mean return |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as folder:
        files = untrained_artefacts(Path(folder), args.env, args.seed)
        for period in periods:
            params = {
                "sim": {"env": args.env, "dynamics": args.dynamics},
                "reactive": {"env": args.env, "ensemble": str(files.ensemble)},
                "planner": {"env": args.env, "dynamics": args.dynamics},
                "arbiter": {
                    "env": args.env,
                    "meta_policy": str(files.meta_policy),
                    "ensemble": str(files.ensemble),
                    "episodes": args.episodes,
                    "seed": args.seed,
                    "keep_decisions": True,
                    "dynamics": args.dynamics,
                    "planning": "async",
                    "planning_cost": "latency",
                    "control_period": period,
                },
            }
            run = run_composed(params, domain_id=args.domain_id, timeout_s=600.0)
            plans = [d for d in run.decisions if d.option != 0 and d.plan is not None and d.plan.actions]
            ticks = [ticks_of(d) for d in plans]
            bridge = [max(0, math.ceil(d.round_trip_s / period - 1e-3)) for d in plans]
            trips = [1e3 * d.round_trip_s for d in plans]
            cancelled = sum(e.cancellations for e in run.episodes)
            mean_return = statistics.mean(e.episode_return for e in run.episodes)
            print(
                f"| {1e3 * period:g} | {len(plans)} | {statistics.median(ticks):g} / {max(ticks)} | "
                f"{statistics.median(bridge):g} / {max(bridge)} | {statistics.median(trips):.1f} | {cancelled} | "
                f"{mean_return:.1f} |"
                if plans
                else f"| {1e3 * period:g} | 0 | - | - | - | {cancelled} | {mean_return:.1f} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
