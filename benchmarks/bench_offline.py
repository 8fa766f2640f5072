"""Offline speed figures: meta-env steps/s per fixed option, world steps and observations, IK, planner latency.

Usage::

    python benchmarks/bench_offline.py [--envs boxpush,doorkey,fetch,maze,navigation] [--seconds 5]
    python benchmarks/bench_offline.py --reproduction results   # also report the reproduction wall time

The meta-env figures use an untrained (seeded) ensemble: its outputs do not change the cost of a
forward pass. Planner figures plan from every task's start state and from states along random
walks, with a cold cache (the offline bridge memoises plans; see ``PlanCache``), so they are the
cost of a search, not of a lookup. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from wtp_meta.mdp import MetaConfig, MetaEnv, NoPlanCache
from wtp_planner import plan_from
from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
from wtp_sim import env_class, env_names, make_env
from wtp_sim.interface.records import OPTIONS


def meta_steps_per_second(name: str, option: int, seconds: float, cached: bool) -> float:
    world = make_env(name)
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    plans = None if cached else NoPlanCache()  # cold: every plan decision searches, every state is forwarded
    env = MetaEnv(world, ensemble, MetaConfig.for_env(name), plan_cache=plans, cache_reactive=cached)
    steps, episode = 0, 0
    env.reset(seed=episode)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, terminated, truncated, _ = env.step(option)
        steps += 1
        if terminated or truncated:
            episode += 1
            env.reset(seed=episode)
    return steps / (time.perf_counter() - t0)


def planner_figures(name: str, walks: int = 20, walk_length: int = 10) -> dict[int, dict[str, float]]:
    env = make_env(name)
    rng = np.random.default_rng(0)
    starts = []
    for task in range(len(env.tasks)):
        env.reset(seed=task, options={"task": task})
        starts.append((env.task_index, env.variant_index, env.state))
    for w in range(walks):
        env.reset(seed=100 + w)
        for _ in range(int(rng.integers(1, walk_length))):
            env.step(env.random_action())
        starts.append((env.task_index, env.variant_index, env.state))
    out = {}
    for horizon in env_class(name).plan_horizons:
        times, nodes = [], []
        for task, variant, state in starts:
            result = plan_from(env, task, variant, state, horizon)
            times.append(result.planning_time_s)
            nodes.append(result.nodes_expanded)
        out[horizon] = {
            "mean_latency_ms": 1e3 * float(np.mean(times)),
            "p50_latency_ms": 1e3 * float(np.percentile(times, 50)),
            "p95_latency_ms": 1e3 * float(np.percentile(times, 95)),
            "p99_latency_ms": 1e3 * float(np.percentile(times, 99)),
            "nodes_per_s": float(np.sum(nodes) / np.sum(times)),
            "mean_nodes": float(np.mean(nodes)),
        }
    return out


def world_figures(name: str, steps: int = 2000) -> dict[str, float]:
    """World steps per second without and with building the observation, the observation's own cost,
    and a snapshot's (state vector and distance to the goal: what the sim node publishes per world step)."""
    env = make_env(name)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    actions = [env.random_action() for _ in range(steps)]
    t0 = time.perf_counter()
    for action in actions:
        _, terminated, truncated, _ = env.advance(action)
        if terminated or truncated:
            env.reset(seed=int(rng.integers(1 << 30)))
    without = steps / (time.perf_counter() - t0)
    timed = min(steps, 300)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for action in actions[:timed]:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset(seed=int(rng.integers(1 << 30)))
    with_observation = timed / (time.perf_counter() - t0)
    times, snapshots = [], []
    for task in range(min(len(env.tasks), 10)):
        env.reset(seed=task, options={"task": task})
        for _ in range(10):
            env.advance(env.random_action())
            t0 = time.perf_counter()
            env.snapshot(0, 0.0, False, False)
            snapshots.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            env.observation_for(env.task_index, env.variant_index, env.state)
            times.append(time.perf_counter() - t0)
    close = getattr(env, "close", None)
    if close is not None:
        close()
    return {
        "steps_per_s": without,
        "steps_per_s_with_observation": with_observation,
        "observation_p50_ms": 1e3 * float(np.percentile(times, 50)),
        "observation_p95_ms": 1e3 * float(np.percentile(times, 95)),
        "snapshot_p50_us": 1e6 * float(np.percentile(snapshots, 50)),
    }


def decision_figures(name: str, decisions: int = 2000) -> dict[str, float]:
    """Microseconds per greedy meta-policy decision (one observation): the direct path, and SB3's ``predict``.

    The untrained meta-policy of ``untrained_artefacts`` (saved and loaded as training does); the
    cost of the forward pass does not depend on the weights.
    """
    import tempfile

    from wtp_meta.arbiter import load_meta_policy
    from wtp_meta.bringup.artefacts import untrained_artefacts

    with tempfile.TemporaryDirectory() as folder:
        model = load_meta_policy(untrained_artefacts(Path(folder), name).meta_policy)
    size = model.observation_space.shape[0]
    observations = np.random.default_rng(0).uniform(0.0, 3.0, (decisions, size)).astype(np.float32)
    figures = {}
    for label, predict in (("direct", model.predict), ("sb3", model.policy.predict)):
        times = []
        for obs in observations:
            t0 = time.perf_counter()
            predict(obs, deterministic=True)
            times.append(time.perf_counter() - t0)
        figures[f"{label}_p50_us"] = 1e6 * float(np.percentile(times, 50))
    return figures


def ik_figures(targets: int = 100) -> dict[str, float]:
    """Fetch's inverse kinematics: cold solves from the start posture and warm 5 cm steps (time and error)."""
    from wtp_sim.arm import START_Q, FetchArm
    from wtp_sim.fetch import ACTION_BOUND, MAX_BOXES, STEP, WORKSPACE

    arm = FetchArm(MAX_BOXES, 64, ACTION_BOUND, STEP)
    rng = np.random.default_rng(0)
    (x0, y0, z0), (x1, y1, z1) = WORKSPACE
    cold, warm, errors, failures = [], [], [], 0
    for _ in range(targets):
        target = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(z0, z1)])
        t0 = time.perf_counter()
        q, error, ok = arm.ik(START_Q, target, bounded=False)
        cold.append(time.perf_counter() - t0)
        errors.append(error)
        failures += int(not ok)
        step = target + rng.choice([-STEP, 0.0, STEP], size=3)
        t0 = time.perf_counter()
        _, error, ok = arm.ik(q, step)
        warm.append(time.perf_counter() - t0)
        errors.append(error)
        failures += int(not ok)
    return {
        "cold_p50_ms": 1e3 * float(np.percentile(cold, 50)),
        "cold_max_ms": 1e3 * float(np.max(cold)),
        "warm_p50_ms": 1e3 * float(np.percentile(warm, 50)),
        "max_error_m": float(np.max(errors)),
        "failures": float(failures),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default=",".join(env_names()), help="comma-separated env names (default: all)")
    parser.add_argument("--seconds", type=float, default=4.0, help="measuring time per (env, option)")
    parser.add_argument("--reproduction", type=Path, default=None, help="results folder of a reproduction to report")
    args = parser.parse_args()
    torch.set_num_threads(1)
    envs = [e for e in args.envs.split(",") if e]
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, torch threads 1\n"
    )
    print(
        "## Meta-env steps per second (fixed option; cached = plan and reactive memo on, cold = every call computed)\n"
    )
    print("| env | " + " | ".join(f"{o} cached | {o} cold" for o in OPTIONS) + " |")
    print("|---|" + "---|" * (2 * len(OPTIONS)))
    for name in envs:
        cells = []
        for option in range(len(OPTIONS)):
            cells.append(f"{meta_steps_per_second(name, option, args.seconds, True):.0f}")
            cells.append(f"{meta_steps_per_second(name, option, args.seconds, False):.0f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\n## World steps (random actions) and observations\n")
    print(
        "| env | steps/s (no observation) | steps/s (with observation) | observation p50 ms | observation p95 ms "
        "| snapshot p50 us |"
    )
    print("|---|---|---|---|---|---|")
    for name in envs:
        w = world_figures(name)
        print(
            f"| {name} | {w['steps_per_s']:.0f} | {w['steps_per_s_with_observation']:.0f} | "
            f"{w['observation_p50_ms']:.3f} | {w['observation_p95_ms']:.3f} | {w['snapshot_p50_us']:.1f} |"
        )
    if "fetch" in envs:
        ik = ik_figures()
        print(
            f"\nFetch IK (100 workspace targets): cold solve from the start posture p50 {ik['cold_p50_ms']:.2f} ms "
            f"(max {ik['cold_max_ms']:.2f} ms), warm 5 cm step p50 {ik['warm_p50_ms']:.2f} ms, largest error "
            f"{ik['max_error_m']:.1e} m, {ik['failures']:.0f} failures"
        )
    print("\n## Greedy meta-policy decision (one observation, untrained policy)\n")
    print("| env | direct path p50 us | SB3 predict p50 us |\n|---|---|---|")
    for name in envs:
        d = decision_figures(name)
        print(f"| {name} | {d['direct_p50_us']:.0f} | {d['sb3_p50_us']:.0f} |")
    print("\n## Planner (cold, from task starts and random-walk states)\n")
    print("| env | horizon | mean latency ms | p50 ms | p95 ms | p99 ms | nodes expanded / s | mean nodes |")
    print("|---|---|---|---|---|---|---|---|")
    for name in envs:
        for horizon, f in planner_figures(name).items():
            print(
                f"| {name} | {horizon} | {f['mean_latency_ms']:.2f} | {f['p50_latency_ms']:.2f} | "
                f"{f['p95_latency_ms']:.2f} | {f['p99_latency_ms']:.2f} | {f['nodes_per_s']:.0f} | {f['mean_nodes']:.0f} |"
            )
    if args.reproduction is not None:
        print("\n## Reproduction wall time\n")
        for name in envs:
            path = args.reproduction / name / "summary.json"
            if path.exists():
                s = json.loads(path.read_text())
                stages = s.get("stage_time_s", {})
                compute = (
                    sum(t for times in stages.values() for t in times if t is not None) if stages else float("nan")
                )
                print(
                    f"- {name}: seeds {s['seeds']}, {s['episodes_per_seed']} episodes/seed: wall time of the last "
                    f"reproduce invocation {s['wall_time_s'] / 60:.1f} min (short if it reused finished work); "
                    f"compute recorded by its stages {compute / 60:.1f} core-min ({s['machine']})"
                )


if __name__ == "__main__":
    main()
