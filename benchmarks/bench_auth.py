"""The cost of the graph's message authentication (wtp_sim.interface.auth), per message and per meta-step.

Usage (the ROS environment is needed: the messages are wtp_msgs')::

    scripts/ros_env.sh .venv/bin/python benchmarks/bench_auth.py [--envs maze,boxpush,...] [--number 2000]
        [--profile N] [--in-graph ENV [--episodes 30] [--runs 6]]

For every env it builds the messages of one meta-step from the env's start state, as the nodes
do: the StepSim request and its answer (with one state for a reactive step, ``k`` states for a
plan of the env's medium horizon), the Observation with its image digests, the ReactiveAction,
the Plan request and answer, and the episode's ResetSim request and answer. The first table
gives, per message, the length of its canonical encoding and the time of encoding, signing and
checking it (for a camera image: encoding and digesting); each figure is the median of 5 runs of
``--number`` calls. The second adds them up as the graph spends them per meta-step (each message
signed once and checked once, each image digested twice: by the simulator for its Observation,
by the reactive node on receipt). ``--profile N`` also prints a cProfile of ``N`` rounds of
signing and checking every message of the last env.

Those are calls in a tight loop, with the caches warm. ``--in-graph ENV`` times the same calls
where they are made: it plays ``--episodes`` episodes of ENV through the composed graph
(authenticated, the untrained fixed models of ``bench_ros.py``, its warm-up episode first)
``--runs`` times after a warm-up run, with every ``sign``, ``check`` and ``digest`` of the nodes wrapped in a timer, and prints per
call and message type the calls per meta-step and the median time of a call, and the MACs' time
per meta-step of each run (the sum of those medians times the calls: medians, so that a call
preempted by another process does not count its wait). ``bench_ros.py`` measures the MACs from end
to end (its "no key" ways), where the run-to-run spread is larger than their cost.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import shutil
import statistics
import sys
import tempfile
import time
import timeit
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sensor_msgs.msg import Image

from wtp_msgs.msg import Observation, ReactiveAction, WorldState
from wtp_msgs.srv import Plan, ResetSim, StepSim
from wtp_sim import env_names, make_env
from wtp_sim.interface import auth, messages
from wtp_sim.interface.records import PlanOutcome, ReactiveOutput


def microseconds(call: Callable[[], Any], number: int) -> float:
    return 1e6 * statistics.median(timeit.repeat(call, number=number, repeat=5)) / number


@dataclass
class MetaStep:
    """The messages of one meta-step of an env, signed as the nodes sign them."""

    horizon: int
    images: list[Any]
    signed: dict[str, Any]
    """Signed messages by name, in the order they are sent."""
    reactive_step: tuple[str, ...]
    plan_step: tuple[str, ...]


def meta_step(env_name: str, signer: auth.Authenticator) -> MetaStep:
    env = make_env(env_name)
    env.begin(seed=0, options={"task": 0})
    state = messages.fill(WorldState(), messages.world_state(env.snapshot(0, -1.0, False, False), 1))
    parts = env.observation_parts(env.observation())
    images = [
        messages.fill(Image(), messages.image(parts[name], 1, name)) for name in env.camera_names if name in parts
    ]
    digests = b"".join(signer.digest(image) for image in images)
    cameras = [image.header.frame_id for image in images]
    observation = messages.fill(Observation(), messages.observation(0, 0, cameras, parts.get("vector"), 1, digests))
    action = env.action_space.sample()
    output = ReactiveOutput(int(action) if env.action_dim == 1 else tuple(float(v) for v in action), 0.1)
    dim, horizon = env.action_dim, env.plan_horizons[1]
    flat = [float(v) for v in messages.flatten_actions([output.action], dim)]
    plan = PlanOutcome((output.action,) * horizon, 1e-4, status="horizon")
    signed = {
        "ResetSim request": ResetSim.Request(episode=0, task=0, random_task=False, seed=1),
        "ResetSim answer": ResetSim.Response(success=True, state=state),
        "Observation": observation,
        "ReactiveAction": messages.fill(ReactiveAction(), messages.reactive_action(output, 0, 0, 1)),
        "StepSim request (1 action)": StepSim.Request(actions=flat, action_dim=dim, observe=True),
        "StepSim answer (1 state)": StepSim.Response(success=True, executed=1, states=[state], state=state),
        "Plan request": messages.fill(Plan.Request(), messages.plan_request(env_name, list(state.state), horizon)),
        f"Plan answer ({horizon} actions)": messages.fill(Plan.Response(), messages.plan_response(plan, dim)),
        f"StepSim request ({horizon} actions)": StepSim.Request(actions=flat * horizon, action_dim=dim, observe=True),
        f"StepSim answer ({horizon} states)": StepSim.Response(
            success=True, executed=horizon, states=[state] * horizon, state=state
        ),
    }
    for msg in signed.values():
        signer.sign(msg)
    names = list(signed)
    return MetaStep(horizon, images, signed, tuple(names[2:6]), tuple(names[2:4] + names[6:]))


def per_message(step: MetaStep, signer: auth.Authenticator, number: int) -> dict[str, dict[str, float]]:
    """Per message: encoded bytes and microseconds to encode, sign and check (images: encode and digest)."""
    costs: dict[str, dict[str, float]] = {}
    for name, msg in step.signed.items():
        costs[name] = {
            "bytes": len(auth.canonical(msg, skip="mac")),
            "canonical": microseconds(lambda msg=msg: auth.canonical(msg, skip="mac"), number),
            "sign": microseconds(lambda msg=msg: signer.sign(msg, msg.sequence), number),
            "check": microseconds(lambda msg=msg: signer.check(msg, None, answers=msg.sequence), number),
        }
    for image in step.images:
        costs[f"Image {image.header.frame_id}"] = {
            "bytes": len(auth.canonical(image)),
            "canonical": microseconds(lambda image=image: auth.canonical(image), number),
            "digest": microseconds(lambda image=image: signer.digest(image), number),
        }
    return costs


def meta_step_costs(step: MetaStep, costs: dict[str, dict[str, float]]) -> dict[str, float]:
    """Microseconds of MACs per reactive and per plan meta-step, from the per-message costs."""
    digests = sum(2 * c["digest"] for name, c in costs.items() if name.startswith("Image "))

    def total(names: tuple[str, ...]) -> float:
        return digests + sum(costs[name]["sign"] + costs[name]["check"] for name in names)

    return {"reactive_step_us": total(step.reactive_step), "plan_step_us": total(step.plan_step)}


def profile(step: MetaStep, signer: auth.Authenticator, rounds: int) -> None:
    def everything() -> None:
        for _ in range(rounds):
            for msg in step.signed.values():
                signer.sign(msg, msg.sequence)
                signer.check(msg, None, answers=msg.sequence)
            for image in step.images:
                signer.digest(image)

    profiler = cProfile.Profile()
    profiler.runcall(everything)
    pstats.Stats(profiler, stream=sys.stdout).sort_stats("tottime").print_stats(15)


def in_graph(env_name: str, episodes: int, runs: int) -> None:
    """Time every sign, check and digest of the nodes in the composed graph (module docstring)."""
    from bench_ros import WARM_UP, graph_parameters

    from wtp_meta.bringup import command as bringup
    from wtp_meta.bringup.artefacts import untrained_artefacts
    from wtp_meta.bringup.composed_node import run_composed

    domain = 1 + os.getpid() % 100
    saved = dict(os.environ)
    folder = Path(tempfile.mkdtemp(prefix="wtp_bench_auth_"))
    calls: dict[tuple[str, str], list[float]] = defaultdict(list)
    cls = auth.Authenticator
    original = {name: cls.__dict__[name] for name in ("sign", "check", "digest")}

    def timed(name: str, call: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return call(*args, **kwargs)
            finally:
                calls[name, type(args[0 if name == "digest" else 1]).__name__].append(time.perf_counter() - start)

        return wrapper

    per_run, meta_steps, wall = [], 0, 0.0
    medians: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    try:
        os.environ.update(bringup.graph_environment(domain))
        os.environ[auth.KEY_FILE_ENV] = str(auth.create_key_file(folder))  # as bringup does
        params = graph_parameters(env_name, untrained_artefacts(folder, env_name, seed=3), episodes + WARM_UP, 0)
        cls.sign, cls.check = timed("sign", cls.sign), timed("check", cls.check)
        cls.digest = staticmethod(timed("digest", original["digest"].__func__))
        for run_index in range(runs + 1):
            calls.clear()
            run = run_composed(params, domain_id=domain)
            steps = sum(e.meta_steps for e in run.episodes)
            if run_index == 0:  # warm-up
                continue
            if not all(e.complete for e in run.episodes) or any(run.refused.values()):
                raise RuntimeError(f"the graph did not run cleanly: {run.refused}")
            meta_steps += sum(e.meta_steps for e in run.episodes[WARM_UP:])
            wall += sum(e.wall_time_s for e in run.episodes[WARM_UP:])
            for key, durations in calls.items():
                medians[key].append((1e6 * statistics.median(durations), len(durations) / steps))
            per_run.append(sum(1e6 * statistics.median(d) * len(d) / steps for d in calls.values()))
    finally:
        for name, value in original.items():
            setattr(cls, name, value)
        os.environ.clear()
        os.environ.update(saved)
        shutil.rmtree(folder, ignore_errors=True)
    print(f"\n## In the composed graph: {env_name}, {runs} runs of {episodes} episodes after a warm-up run\n")
    print("| call | message | calls per meta-step | median us a call |\n|---|---|---|---|")
    for (name, kind), rows in sorted(medians.items()):
        per_call, count = statistics.median(r[0] for r in rows), statistics.median(r[1] for r in rows)
        print(f"| {name} | {kind} | {count:.2f} | {per_call:.1f} |")
    print(
        f"\nMACs per meta-step in the graph: median {statistics.median(per_run):.0f} us "
        f"({min(per_run):.0f}-{max(per_run):.0f} over the runs); the graph's wall time per meta-step "
        f"{1e3 * wall / meta_steps:.2f} ms (the episodes bench_ros.py times)"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default=",".join(env_names()), help=f"comma-separated, of {', '.join(env_names())}")
    parser.add_argument("--number", type=int, default=2000, help="calls per timing")
    parser.add_argument("--profile", type=int, default=0, metavar="N", help="cProfile N rounds of the last env")
    parser.add_argument("--in-graph", metavar="ENV", help="also time the MACs inside the composed graph of ENV")
    parser.add_argument("--episodes", type=int, default=30, help="with --in-graph: episodes per run")
    parser.add_argument("--runs", type=int, default=6, help="with --in-graph: timed runs (after one warm-up run)")
    args = parser.parse_args(argv)
    envs = [e for e in args.envs.split(",") if e]
    unknown = [e for e in envs if e not in env_names()]
    if args.in_graph is not None and args.in_graph not in env_names():
        unknown.append(args.in_graph)
    if unknown or args.number < 1 or args.episodes < 1 or args.runs < 1:
        parser.error(
            f"unknown env(s) {unknown} (valid: {', '.join(env_names())})"
            if unknown
            else "--number, --episodes and --runs must be at least 1"
        )
    signer = auth.Authenticator(os.urandom(auth.KEY_BYTES))
    steps = {env_name: meta_step(env_name, signer) for env_name in envs}
    costs = {env_name: per_message(step, signer, args.number) for env_name, step in steps.items()}
    print(
        "| message | env | encoded bytes | canonical us | sign us | check us | digest us |\n|---|---|---|---|---|---|---|"
    )
    for env_name, rows in costs.items():
        for name, c in rows.items():
            cells = [f"{c[key]:.1f}" if key in c else "-" for key in ("canonical", "sign", "check", "digest")]
            print(f"| {name} | {env_name} | {c['bytes']:.0f} | {' | '.join(cells)} |")
    print("\n| env | MACs per reactive meta-step, us | per plan meta-step (medium horizon k), us |\n|---|---|---|")
    for env_name, step in steps.items():
        total = meta_step_costs(step, costs[env_name])
        print(f"| {env_name} | {total['reactive_step_us']:.0f} | {total['plan_step_us']:.0f} (k={step.horizon}) |")
    if args.profile > 0:
        print(f"\n## cProfile: {args.profile} rounds of signing and checking every message of {envs[-1]}\n")
        profile(steps[envs[-1]], signer, args.profile)
    if args.in_graph is not None:
        in_graph(args.in_graph, args.episodes, args.runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
