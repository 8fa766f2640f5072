"""The cost of the graph's message authentication (wtp_sim.auth), per message and per meta-step.

Usage (the ROS environment is needed: the messages are wtp_msgs')::

    scripts/ros_env.sh .venv/bin/python benchmarks/bench_auth.py [--envs maze,boxpush,...] [--number 2000]

For every env it builds the messages of one meta-step from the env's start state, as the nodes
do: the StepSim request and its answer (with one state for a reactive step, ``k`` states for a
plan of the env's medium horizon), the Observation with its image digests, the ReactiveAction,
and for a plan step the Plan request and answer. It times signing and checking each (the median
of 5 runs of ``--number`` calls) and adds them up as the graph spends them per meta-step (each
message signed once and checked once, each image digested twice). ``bench_ros.py`` measures the
same from end to end (its "no key" way), where run-to-run noise is larger than this cost.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import timeit
from typing import Any

from sensor_msgs.msg import Image

from wtp_msgs.msg import Observation, ReactiveAction, WorldState
from wtp_msgs.srv import Plan, StepSim
from wtp_sim import auth, env_names, make_env, messages
from wtp_sim.records import PlanOutcome, ReactiveOutput


def microseconds(call, number: int) -> float:
    return 1e6 * statistics.median(timeit.repeat(call, number=number, repeat=5)) / number


def sign_and_check(signer: auth.Authenticator, msg: Any, number: int) -> float:
    signer.sign(msg)
    return microseconds(lambda: signer.sign(msg), number) + microseconds(
        lambda: signer.check(msg, None, answers=msg.sequence), number
    )


def meta_step_costs(env_name: str, number: int) -> dict[str, float]:
    signer = auth.Authenticator(os.urandom(auth.KEY_BYTES))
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
    reactive = messages.fill(ReactiveAction(), messages.reactive_action(output, 0, 0, 1))
    dim, horizon = env.action_dim, env.plan_horizons[1]
    flat = [float(v) for v in messages.flatten_actions([output.action], dim)]
    common = sign_and_check(signer, observation, number) + sign_and_check(signer, reactive, number)
    common += 2 * sum(microseconds(lambda image=image: signer.digest(image), number) for image in images)
    step = StepSim.Request(actions=flat, action_dim=dim, observe=True)
    answer = StepSim.Response(success=True, executed=1, states=[state], state=state)
    reactive_step = common + sign_and_check(signer, step, number) + sign_and_check(signer, answer, number)
    plan_request = messages.fill(Plan.Request(), messages.plan_request(env_name, list(state.state), horizon))
    plan_answer = messages.fill(
        Plan.Response(), messages.plan_response(PlanOutcome((output.action,) * horizon, 1e-4, status="horizon"), dim)
    )
    steps = StepSim.Request(actions=flat * horizon, action_dim=dim, observe=True)
    answers = StepSim.Response(success=True, executed=horizon, states=[state] * horizon, state=state)
    plan_step = common + sum(sign_and_check(signer, m, number) for m in (plan_request, plan_answer, steps, answers))
    return {"reactive_step_us": reactive_step, "plan_step_us": plan_step, "horizon": horizon}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default=",".join(env_names()), help=f"comma-separated, of {', '.join(env_names())}")
    parser.add_argument("--number", type=int, default=2000, help="calls per timing")
    args = parser.parse_args(argv)
    envs = [e for e in args.envs.split(",") if e]
    unknown = [e for e in envs if e not in env_names()]
    if unknown or args.number < 1:
        parser.error(f"unknown env(s) {unknown} (valid: {', '.join(env_names())})" if unknown else "--number >= 1")
    print("| env | MACs per reactive meta-step, us | per plan meta-step (medium horizon k), us |\n|---|---|---|")
    for env_name in envs:
        costs = meta_step_costs(env_name, args.number)
        print(f"| {env_name} | {costs['reactive_step_us']:.0f} | {costs['plan_step_us']:.0f} (k={costs['horizon']}) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
