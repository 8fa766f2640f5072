"""The planner's action against its service: round trip minus the server's planning time, per call.

Starts ``planner_node`` as its own process (as bringup does, in a private domain, keyless) and, from
this process, sends the same plan requests of one env both ways: ``/wtp/plan`` service calls and
``/wtp/plan_action`` goals (send to result). Requests are the task starts of the env at one horizon,
cycled; the first ``--warm-up`` of each kind are left out. Prints the median and p90 of the round
trip and of the round trip minus the server's own ``planning_time`` (the transport and rclpy's
overhead), per way, and optionally writes them as JSON.

    scripts/ros_env.sh .venv/bin/python benchmarks/bench_plan_action.py [--env maze] [--calls 200]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from wtp_meta.bringup import command as bringup
from wtp_msgs.action import Plan as PlanAction
from wtp_msgs.srv import Plan as PlanService
from wtp_sim import make_env
from wtp_sim.interface import topics

ROOT = Path(__file__).resolve().parents[1]


def seconds(duration) -> float:
    return duration.sec + duration.nanosec * 1e-9


def quantiles(values: list[float]) -> dict[str, float]:
    ordered = sorted(values)
    return {
        "median_ms": round(1e3 * statistics.median(ordered), 3),
        "p90_ms": round(1e3 * ordered[int(0.9 * (len(ordered) - 1))], 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="maze")
    parser.add_argument("--horizon", type=int, default=0, help="plan horizon (0: the env's medium horizon)")
    parser.add_argument("--calls", type=int, default=200, help="timed calls per way")
    parser.add_argument("--warm-up", type=int, default=10)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    env = make_env(args.env)
    horizon = args.horizon or env.plan_horizons[1]
    states = []
    for task in range(len(env.tasks)):
        env.reset(seed=0, options={"task": task})
        states.append(env.state_vector())
    domain = 1 + os.getpid() % 100
    child_env = {**os.environ, **bringup.graph_environment(domain)}
    child_env.pop("WTP_GRAPH_KEY_FILE", None)
    planner = subprocess.Popen(
        [sys.executable, "-m", "wtp_planner.planner_node", "--ros-args", "-p", f"env:={args.env}"],
        env=child_env,
        cwd=ROOT,
        stderr=subprocess.DEVNULL,
    )
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("bench_plan_action", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    service = node.create_client(PlanService, topics.PLAN.name)
    action = ActionClient(node, PlanAction, topics.PLAN_ACTION.name)
    figures: dict[str, dict[str, list[float]]] = {
        "service": {"round": [], "over": []},
        "action": {"round": [], "over": []},
    }
    try:
        deadline = time.monotonic() + 60
        while not (service.service_is_ready() and action.server_is_ready()) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        if not (service.service_is_ready() and action.server_is_ready()):
            raise RuntimeError("the planner did not come up within 60 s")
        errors: list[str] = []

        async def timed_calls() -> (
            None
        ):  # awaiting the futures in a task: spin_until_future_complete adds ~15 ms a call here
            for i in range(args.warm_up + args.calls):
                state = states[i % len(states)]
                t0 = time.perf_counter()
                answer = await service.call_async(PlanService.Request(env=args.env, state=state, horizon=horizon))
                t1 = time.perf_counter()
                handle = await action.send_goal_async(PlanAction.Goal(env=args.env, state=state, horizon=horizon))
                done = await handle.get_result_async()
                t2 = time.perf_counter()
                if not (answer.success and done.result.success and list(answer.actions) == list(done.result.actions)):
                    errors.append(f"the service and the action planned differently from task {i % len(states)}")
                    return
                if i >= args.warm_up:
                    for way, took, result in (("service", t1 - t0, answer), ("action", t2 - t1, done.result)):
                        figures[way]["round"].append(took)
                        figures[way]["over"].append(took - seconds(result.planning_time))

        task = executor.create_task(timed_calls())
        executor.spin_until_future_complete(task, timeout_sec=600)
        if errors or not task.done():
            raise RuntimeError(errors[0] if errors else "the calls did not finish within 600 s")
    finally:
        action.destroy()
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        planner.terminate()
        planner.wait(timeout=10)
    summary = {
        way: {"round_trip": quantiles(f["round"]), "minus_server_time": quantiles(f["over"])}
        for way, f in figures.items()
    }
    print(
        f"{args.env}, horizon {horizon}, {args.calls} calls per way (after {args.warm_up}), planner in its own process\n"
    )
    print("| way | round trip median / p90 ms | minus the server's planning time median / p90 ms |\n|---|---|---|")
    for way, s in summary.items():
        rt, ov = s["round_trip"], s["minus_server_time"]
        print(f"| {way} | {rt['median_ms']} / {rt['p90_ms']} | {ov['median_ms']} / {ov['p90_ms']} |")
    if args.json:
        args.json.write_text(
            json.dumps({"env": args.env, "horizon": horizon, "calls": args.calls, **summary}, indent=2)
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
