"""Where a composed meta-step's time goes: wall time per meta-step of each node callback (docs/ros.md).

Usage (the ROS environment is needed)::

    scripts/ros_env.sh .venv/bin/python benchmarks/ros_callbacks.py [--env maze] [--episodes 21] [--repeats 2]

It plays the same episodes (untrained fixed models, seed 3, as ``bench_ros.py``) through the gym
bridge without caches and through the composed graph, with each node callback wrapped in a timer,
and prints per meta-step: the offline bridge's total and its ensemble ``act`` and meta-policy ``predict``,
then the composed graph's total, each callback (without the other callbacks it runs; the parts
below them inclusive), and what is left outside every callback (the executor taking messages and converting them). The first
composed run is a warm-up.
"""

from __future__ import annotations

import argparse
import collections
import functools
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from bench_ros import graph_parameters, offline

from wtp_meta.arbiter import MetaPolicyModel, load_meta_policy
from wtp_meta.arbiter_node import ArbiterNode
from wtp_meta.bringup import command as bringup
from wtp_meta.bringup.artefacts import untrained_artefacts
from wtp_planner import planner_node
from wtp_planner.planner_node import PlannerNode
from wtp_reactive import load_ensemble
from wtp_reactive.ensemble import ReactiveEnsemble
from wtp_reactive.reactive_node import ReactiveNode
from wtp_sim.ros_coroutine import CoroutineDriver
from wtp_sim.sim_node import SimNode

TOP_LEVEL: list[tuple[Any, str]] = [
    (SimNode, "_step"),
    (SimNode, "_reset"),
    (ReactiveNode, "_on_observation"),
    (ReactiveNode, "_on_image"),
    (CoroutineDriver, "_resume"),
    (ArbiterNode, "_on_reactive"),
    (CoroutineDriver, "_expire"),
    (PlannerNode, "_plan"),
]
"""The callbacks the executor calls; together with the time outside them they make the whole run."""
NESTED: list[tuple[Any, str]] = [
    (SimNode, "_publish_state"),
    (SimNode, "_publish_observation"),
    (ReactiveNode, "_act"),
    (ReactiveEnsemble, "act"),
    (MetaPolicyModel, "predict"),
    (planner_node, "plan_from"),
]
"""Parts of the callbacks above (and the two calls the offline bridge shares with them)."""

seconds: collections.defaultdict[str, float] = collections.defaultdict(float)
calls: dict[str, list[float]] = collections.defaultdict(list)
"""Per call, for the plan path: each call's time of ``PlannerNode._plan`` and of ``plan_from`` in it."""
PER_CALL = {"PlannerNode._plan", "wtp_planner.planner_node.plan_from"}
_open: list[float] = []  # per running top-level callback: the time of the top-level ones it called


def timed(cls: Any, name: str, exclusive: bool) -> None:
    """Wrap ``cls.name`` in a timer; ``exclusive``: leave out the time of top-level callbacks it calls.

    Callbacks call each other (a reactive action completes the arbiter's waiter, whose done
    callback continues the arbiter at once), so the top-level times are exclusive: they add up to
    the time spent inside callbacks, each counted once.
    """
    inner = getattr(cls, name)
    key = f"{cls.__name__}.{name}"

    @functools.wraps(inner)
    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        if exclusive:
            _open.append(0.0)
        try:
            return inner(*args, **kwargs)
        finally:
            elapsed = time.perf_counter() - t0
            if exclusive:
                seconds[key] += elapsed - _open.pop()
                if _open:
                    _open[-1] += elapsed
            else:
                seconds[key] += elapsed
            if key in PER_CALL:
                calls[key].append(elapsed)

    setattr(cls, name, wrapper)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="maze")
    parser.add_argument("--episodes", type=int, default=21)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    domain = 1 + os.getpid() % 100
    os.environ.update(bringup.graph_environment(domain))
    from wtp_meta.bringup.composed_node import run_composed

    for cls, name in TOP_LEVEL:
        timed(cls, name, exclusive=True)
    for cls, name in NESTED:
        timed(cls, name, exclusive=False)
    files = untrained_artefacts(Path(tempfile.mkdtemp(prefix="wtp_callbacks_")), args.env, seed=3)
    params = graph_parameters(args.env, files, args.episodes, 0)
    config = files.meta_config.resolved(args.env)
    ensemble, _ = load_ensemble(files.ensemble)
    policy = load_meta_policy(files.meta_policy)
    run_composed(params, domain_id=domain)  # warm-up
    print(f"# {args.env}: {args.episodes} episodes, ms per meta-step\n")
    for repeat in range(args.repeats):
        seconds.clear()
        records = offline(args.env, ensemble, policy, config, args.episodes, 0, False)
        steps = sum(r["meta_steps"] for r in records)
        total = sum(r["wall_time_s"] for r in records)
        print(
            f"repeat {repeat}: offline {1e3 * total / steps:.3f} (ensemble act "
            f"{1e3 * seconds['ReactiveEnsemble.act'] / steps:.3f}, meta-policy predict {1e3 * seconds['MetaPolicyModel.predict'] / steps:.3f})"
        )
        seconds.clear()
        calls.clear()
        run = run_composed(params, domain_id=domain)
        steps = sum(e.meta_steps for e in run.episodes)
        total = sum(e.wall_time_s for e in run.episodes)
        print(f"  composed {1e3 * total / steps:.3f} over {steps} meta-steps")
        for cls, name in TOP_LEVEL + NESTED:
            key = f"{cls.__name__}.{name}"
            print(f"    {key:32s} {1e3 * seconds[key] / steps:.3f}")
        inside = sum(seconds[f"{cls.__name__}.{name}"] for cls, name in TOP_LEVEL)
        print(f"    {'outside every callback':32s} {1e3 * (total - inside) / steps:.3f}")
        plans = [d for d in run.decisions if d.option != 0 and not d.fallback_reason.startswith("planner")]
        if plans:

            def p50(values) -> float:
                return 1e3 * statistics.median(values)

            print(
                f"  plan decisions {len(plans)}, p50 ms: round trip {p50([d.round_trip_s for d in plans]):.3f}, "
                f"server planning time {p50([d.planning_time_s for d in plans]):.3f}, round trip minus server "
                f"{p50([d.round_trip_s - d.planning_time_s for d in plans]):.3f}; the planner's callback "
                f"{p50(calls['PlannerNode._plan']):.3f}, plan_from in it {p50(calls['wtp_planner.planner_node.plan_from']):.3f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
