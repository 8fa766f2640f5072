"""ROS 2 graph figures: overhead per meta-step against the gym bridge, plan round trips, episodes/min.

Usage (the ROS environment is needed)::

    scripts/ros_env.sh .venv/bin/python benchmarks/bench_ros.py [--envs maze,boxpush,doorkey]
        [--episodes 10] [--repeats 3] [--artefacts results] [--no-processes] [--json FILE]

For every env, one run plays the same episodes (env seeds ``episode_seed(seed, i)``, tasks drawn from them, no
noise) four ways and checks that their returns agree. The first episode warms up (first calls,
caches, DDS matching) and is left out of the timings; the next ``--episodes`` are timed:

* offline, the gym bridge as training uses it (plan and reactive caches on);
* offline, without caches (every meta-step searches and runs the ensemble, as the graph does);
* through the composed graph (all nodes in this process, one executor), authenticated as
  bringup runs it (a per-run key: every episode-changing message signed and checked,
  ``wtp_sim.interface.auth``);
* the same without a key ("no key": nothing signed), so the difference is the MACs' cost;
* through the multi-process graph (bringup's processes mode, authenticated), and the same without
  a key (both skipped with ``--no-processes``).

Each graph with and without the key alternate which goes first from repeat to repeat: the first
of the two is the slower by up to a few milliseconds per meta-step on a loaded machine, so the
MACs' cost is fair only over an even number of repeats.

With ``--repeats R`` all of it is played R times: the tables sum the repeats, and ``--json`` writes
per env the median of the R ratios beside each repeat's (one run of Maze moves by 10-50%).
The MACs' cost per meta-step is the authenticated graph's time minus the keyless one's, per
repeat (composed and processes apart).

It prints, per env: mean wall time per meta-step of each way and the graph/offline ratios;
per plan horizon, p50 and p99 of the plan round trip seen by the arbiter and of the planner's
own server-side planning time; and episodes per minute through each graph. Episode times are
the arbiter's own (reset request to last answer), so node start-up is not counted. The nodes
log to stderr; the tables go to stdout.

Without ``--artefacts`` the models are untrained but fixed (``bringup.untrained_artefacts``):
their outputs do not change what a forward pass or a search costs, but their episodes are
longer than a trained policy's (more time-outs at the step limit).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from wtp_meta.arbiter import episode_seed, load_meta_policy
from wtp_meta.atomic import write_json
from wtp_meta.bringup import command as bringup
from wtp_meta.bringup.artefacts import Artefacts, choose_run, untrained_artefacts
from wtp_meta.bringup.processes import run_processes
from wtp_meta.mdp import MetaConfig, MetaEnv, NoPlanCache
from wtp_reactive import load_ensemble
from wtp_sim import EnvConfig, env_names, make_env
from wtp_sim.interface import auth
from wtp_sim.interface.records import OPTIONS

WARM_UP = 1
"""Episodes played first and left out of the timings (identical in every way; returns still compared)."""

RATIOS = (
    "composed_vs_offline",
    "processes_vs_offline",
    "plan_overhead_p50_ms",
    "mac_ms_per_meta_step",
    "processes_mac_ms_per_meta_step",
)
"""The per-repeat figures of :func:`ratios`, of which ``--json`` writes the medians."""

T = TypeVar("T")


def offline(env_name: str, ensemble, policy, config: MetaConfig, episodes: int, seed: int, cached: bool) -> list[dict]:
    """Per-episode records of the gym bridge (the same keys as ``EpisodeRecord.to_dict``)."""
    plans = None if cached else NoPlanCache()
    meta = MetaEnv(make_env(env_name), ensemble, config, plan_cache=plans, cache_reactive=cached)
    records = []
    for episode in range(episodes):
        t0 = time.perf_counter()
        obs, _ = meta.reset(seed=episode_seed(seed, episode), options={"episode": episode})
        while True:
            obs, _, terminated, truncated, info = meta.step(int(policy.predict(obs, deterministic=True)[0]))
            if terminated or truncated:
                summary = info["episode_summary"]
                break
        records.append({**summary.to_dict(), "wall_time_s": time.perf_counter() - t0})
    return records


def graph_parameters(env_name: str, files: Artefacts, episodes: int, seed: int) -> dict:
    bring = bringup.BringupConfig(env=env_name, episodes=episodes, seed=seed)
    timeouts = {"plan_timeout": 5.0, "startup_timeout": 120.0}
    params = bringup.node_parameters(bring, files, files.meta_config, timeouts)
    params["arbiter"]["keep_decisions"] = True
    return params


def figures(records: list[dict], warm_up: int) -> dict:
    """Totals over the episodes after the first ``warm_up`` (first calls, caches, DDS matching)."""
    timed = records[warm_up:]
    return {
        "wall_s": sum(e["wall_time_s"] for e in timed),
        "meta_steps": sum(e["meta_steps"] for e in timed),
        "steps": sum(e["steps"] for e in timed),
        "episodes": len(timed),
        "returns": [e["episode_return"] for e in records],
    }


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


@dataclass(frozen=True)
class Subject:
    """What one env's repeats play: its models, the meta-MDP settings and the graph's node parameters."""

    env: str
    ensemble: Any
    policy: Any
    config: MetaConfig
    params: dict
    episodes: int
    """Episodes per way, the warm-up ones included."""
    seed: int


def with_and_without_key(run: Callable[[], T], keyless_first: bool) -> tuple[T, T]:
    """``run()`` with the run's key and with :data:`auth.KEY_FILE_ENV` unset (nothing signed), in that
    order or the other; returns (authenticated, keyless)."""

    def keyless() -> T:
        key_file = os.environ.pop(auth.KEY_FILE_ENV)
        try:
            return run()
        finally:
            os.environ[auth.KEY_FILE_ENV] = key_file

    if keyless_first:
        unsigned = keyless()
        return run(), unsigned
    signed = run()
    return signed, keyless()


def play(subject: Subject, domain: int, run_composed, processes: bool, repeat: int = 0) -> tuple[dict, list[dict]]:
    """One repeat: the same episodes every way; returns the ways' figures and the composed graph's plans.

    The authenticated and the keyless graph alternate which goes first from repeat to repeat
    (the second of two runs in one process is faster: warm caches)."""
    s = subject

    def bridge(cached: bool) -> dict:
        return figures(offline(s.env, s.ensemble, s.policy, s.config, s.episodes, s.seed, cached), WARM_UP)

    ways = {"offline (cached)": bridge(True), "offline (no caches)": bridge(False)}
    run, unsigned = with_and_without_key(lambda: run_composed(s.params, domain_id=domain), repeat % 2 == 1)
    ways["graph (composed)"] = figures([e.to_dict() for e in run.episodes], WARM_UP)
    ways["graph (composed, no key)"] = figures([e.to_dict() for e in unsigned.episodes], WARM_UP)
    decisions = [
        {"horizon": d.horizon, "planning_time_s": d.planning_time_s, "round_trip_s": d.round_trip_s}
        for d in run.decisions
        if d.option != 0 and d.episode >= WARM_UP and not d.fallback_reason.startswith("planner")
    ]
    if processes:
        signed, keyless = with_and_without_key(
            lambda: run_processes(s.params, timeout_s=1800, log_level="warn"), repeat % 2 == 1
        )
        ways["graph (processes)"] = figures(signed["episodes"], WARM_UP)
        ways["graph (processes, no key)"] = figures(keyless["episodes"], WARM_UP)
    return ways, decisions


def merged(repeats: list[dict]) -> dict:
    """The figures of several repeats of one way as one (times and counts summed; returns of the first)."""
    out = {key: sum(r[key] for r in repeats) for key in ("wall_s", "meta_steps", "steps", "episodes")}
    out["returns"] = repeats[0]["returns"] if all(r["returns"] == repeats[0]["returns"] for r in repeats) else []
    return out


def ratios(ways: dict, decisions: list[dict]) -> dict[str, float | None]:
    """The figures ``--json`` writes, for one repeat."""

    def per_step(way: dict) -> float:
        return way["wall_s"] / way["meta_steps"]

    def mac_ms(graph: str) -> float | None:
        keyless = ways.get(f"graph ({graph}, no key)")
        return 1e3 * (per_step(ways[f"graph ({graph})"]) - per_step(keyless)) if keyless else None

    uncached = per_step(ways["offline (no caches)"])
    overheads = [1e3 * (d["round_trip_s"] - d["planning_time_s"]) for d in decisions]
    processes = ways.get("graph (processes)")
    return {
        "composed_vs_offline": per_step(ways["graph (composed)"]) / uncached,
        "processes_vs_offline": per_step(processes) / uncached if processes else None,
        "plan_overhead_p50_ms": percentile(overheads, 50) if overheads else None,
        "mac_ms_per_meta_step": mac_ms("composed"),
        "processes_mac_ms_per_meta_step": mac_ms("processes"),
    }


def spread(values: list[float | None], median: float | None) -> str:
    present = [v for v in values if v is not None]
    if median is None or not present:
        return "-"
    return f"{median:.2f} ({min(present):.2f}-{max(present):.2f})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default=",".join(env_names()), help="comma-separated env names (default: all)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per env and way")
    parser.add_argument(
        "--seed", type=int, default=0, help="run seed: episode i uses env seed episode_seed(SEED, i), as bringup does"
    )
    parser.add_argument("--artefacts", type=Path, default=None, help="results folder of 'training reproduce'")
    parser.add_argument("--no-processes", action="store_true", help="skip the multi-process graph")
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="play the episodes this many times each way; --json gives the median ratio of the repeats",
    )
    parser.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write per env {composed_vs_offline, processes_vs_offline, plan_overhead_p50_ms, mac_ms_per_meta_step, "
        "processes_mac_ms_per_meta_step} to FILE",
    )
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    summary: dict[str, dict[str, Any]] = {}
    torch.set_num_threads(1)
    domain = 1 + os.getpid() % 100
    os.environ.update(bringup.graph_environment(domain))
    from wtp_meta.bringup.composed_node import run_composed

    tmp = Path(tempfile.mkdtemp(prefix="wtp_bench_ros_"))
    os.environ[auth.KEY_FILE_ENV] = str(auth.create_key_file(tmp))  # as bringup does
    print(f"# ROS 2 graph benchmark ({platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()})")
    print(f"command: {' '.join(['benchmarks/bench_ros.py', *(argv if argv is not None else sys.argv[1:])])}")
    print(f"models: {'trained, from ' + str(args.artefacts) if args.artefacts else 'untrained (fixed seeds)'}\n")
    overhead_rows, latency_rows, rate_rows, ratio_rows = [], [], [], []
    for env_name in [e.strip() for e in args.envs.split(",") if e.strip()]:
        if args.artefacts:
            files = choose_run(args.artefacts, env_name, 0, MetaConfig(), EnvConfig())
        else:
            files = untrained_artefacts(tmp, env_name, seed=3)
        config = files.meta_config.resolved(env_name)
        ensemble, _ = load_ensemble(files.ensemble)
        policy = load_meta_policy(files.meta_policy)
        total = args.episodes + WARM_UP
        subject = Subject(
            env_name, ensemble, policy, config, graph_parameters(env_name, files, total, args.seed), total, args.seed
        )
        repeats = [play(subject, domain, run_composed, not args.no_processes, r) for r in range(args.repeats)]
        ways = {name: merged([r[0][name] for r in repeats]) for name in repeats[0][0]}
        decisions = [d for r in repeats for d in r[1]]
        per_repeat = [ratios(r[0], r[1]) for r in repeats]
        reference = ways["offline (cached)"]["returns"]
        agree = all(w["returns"] == reference for w in ways.values())
        base = ways["offline (cached)"]["wall_s"] / ways["offline (cached)"]["meta_steps"]
        uncached = ways["offline (no caches)"]["wall_s"] / ways["offline (no caches)"]["meta_steps"]
        for name, w in ways.items():
            per_step = w["wall_s"] / w["meta_steps"]
            rate = 60.0 * w["episodes"] / w["wall_s"]
            overhead_rows.append(
                f"| {env_name} | {name} | {w['meta_steps']} | {w['steps']} | {1e3 * per_step:.3f} | "
                f"{1e3 * w['wall_s'] / w['steps']:.3f} | {1e3 * (per_step - uncached):+.3f} | {per_step / base:.1f}x | "
                f"{per_step / uncached:.1f}x | {'yes' if w['returns'] == reference else 'NO'} |"
            )
            if name.startswith("graph"):
                rate_rows.append(
                    f"| {env_name} | {name} | {rate:.1f} | {statistics.mean(w['returns']) if w['returns'] else float('nan'):.2f} |"
                )
        summary[env_name] = {
            key: (statistics.median(values) if (values := [r[key] for r in per_repeat if r[key] is not None]) else None)
            for key in RATIOS
        }
        summary[env_name]["same_returns"] = float(agree)
        summary[env_name]["repeats"] = per_repeat
        if args.repeats > 1:
            ratio_rows.append(
                f"| {env_name} | "
                + " | ".join(spread([r[key] for r in per_repeat], summary[env_name][key]) for key in RATIOS)
                + " |"
            )
        for option, horizon in zip(OPTIONS[1:], config.horizons, strict=True):
            rows = [d for d in decisions if d["horizon"] == horizon]
            rt = [1e3 * d["round_trip_s"] for d in rows]
            server = [1e3 * d["planning_time_s"] for d in rows]
            latency_rows.append(
                f"| {env_name} | {option} (k={horizon}) | {len(rows)} | {percentile(rt, 50):.3f} | {percentile(rt, 99):.3f}"
                f" | {percentile(server, 50):.3f} | {percentile(server, 99):.3f} |"
            )
        if not agree:
            print(f"warning: {env_name}: the ways disagree on the episode returns", file=sys.stderr)
    print("## Wall time per meta-step (same episodes each way)\n")
    print(
        "| env | way | meta-steps | world steps | ms per meta-step | ms per world step | overhead ms per meta-step "
        "(vs no caches) | vs offline cached | vs offline no caches | same returns |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(overhead_rows))
    print("\n## Plan round trip (arbiter) vs server-side planning time, composed graph\n")
    print("| env | option | plans | round trip p50 ms | round trip p99 ms | server p50 ms | server p99 ms |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(latency_rows))
    print("\n## Episodes per minute through the graph (start-up excluded)\n")
    print("| env | graph | episodes/min | mean return |")
    print("|---|---|---|---|")
    print("\n".join(rate_rows))
    if ratio_rows:
        print(f"\n## Ratios over {args.repeats} repeats: median (min-max)\n")
        print(
            "| env | composed / offline | processes / offline | plan overhead p50 ms | MACs ms per meta-step "
            "(composed) | MACs ms per meta-step (processes) |"
        )
        print("|---|---|---|---|---|---|")
        print("\n".join(ratio_rows))
    if args.json is not None:
        write_json(args.json, {"machine": f"{platform.machine()}, {os.cpu_count()} cores", "envs": summary})
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
