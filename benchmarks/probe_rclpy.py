"""Two rclpy 7.1.6 facts the arbiter is built around, measured (docs/ros.md "Executor").

Usage (the ROS environment is needed)::

    scripts/ros_env.sh .venv/bin/python benchmarks/probe_rclpy.py [--wait 2.0] [--calls 400]

1. CPU used while something waits: a future completed by a timer after ``--wait`` seconds, awaited
   by an executor task (``await future``) or continued from its done callback (what
   ``ArbiterNode._resume`` does), spun with ``spin_once`` slices as every node's ``main()`` spins.
2. Plan-call overhead (round trip minus the planner's own time, p50 over ``--calls`` maze plans in
   one process on the EventsExecutor): with no timer, with a timeout timer created and destroyed per
   call (the arbiter before), and with one periodic watchdog (the arbiter now).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.task import Future

from wtp_meta.arbiter_node import destroy_timer, parameters_from
from wtp_msgs.srv import Plan
from wtp_planner.planner_node import PlannerNode
from wtp_sim import make_env, messages


def waiting_cpu(context: Context, kind: str, wait_s: float) -> float:
    """Process CPU seconds while one future is awaited for ``wait_s`` (``kind``: how, on which executor)."""
    node = Node(f"probe_wait_{kind.replace('-', '_')}", context=context)
    executor = SingleThreadedExecutor(context=context) if kind == "task-single" else EventsExecutor(context=context)
    executor.add_node(node)
    future, done = Future(), Future()
    node.create_timer(wait_s, lambda: None if future.done() else future.set_result(True))
    if kind.startswith("task"):

        async def waiter() -> None:
            await future
            done.set_result(True)

        executor.create_task(waiter)
    else:
        future.add_done_callback(lambda _: done.set_result(True))
    cpu = time.process_time()
    while not done.done():
        executor.spin_once(timeout_sec=0.2)
    cpu = time.process_time() - cpu
    executor.shutdown()
    node.destroy_node()
    return cpu


def plan_overhead(context: Context, mode: str, calls: int) -> float:
    """p50 of (round trip - server planning time) in ms over ``calls`` plan requests."""
    env = make_env("maze")
    env.reset(seed=0)
    state = env.snapshot(0, 0.0, False, False).state
    planner = PlannerNode(context=context, parameter_overrides=parameters_from({"env": "maze"}))
    client_node = Node("probe_client_" + mode.replace(" ", "_"), context=context)
    client = client_node.create_client(Plan, "/wtp/plan")
    if mode == "watchdog":
        client_node.create_timer(0.01, lambda: None)  # the periodic timer's wake-ups are part of the cost
    executor = EventsExecutor(context=context)
    executor.add_node(planner)
    executor.add_node(client_node)
    overheads: list[float] = []
    finished = Future()

    async def loop() -> None:
        while not client.service_is_ready():
            pause = Future()
            timer = client_node.create_timer(0.05, lambda p=pause: None if p.done() else p.set_result(True))
            await pause
            destroy_timer(client_node, timer)
        for i in range(calls + 50):
            t0 = time.perf_counter()
            future = client.call_async(messages.fill(Plan.Request(), messages.plan_request("maze", state, 4)))
            timer = client_node.create_timer(2.0, future.cancel) if mode == "timer per call" else None
            await future
            if timer is not None:
                destroy_timer(client_node, timer)
            if i >= 50:  # warm-up left out
                overheads.append(time.perf_counter() - t0 - messages.seconds(future.result().planning_time))
        finished.set_result(True)

    executor.create_task(loop)
    executor.spin_until_future_complete(finished, timeout_sec=120)
    executor.shutdown()
    planner.destroy_node()
    client_node.destroy_node()
    return 1e3 * statistics.median(overheads)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wait", type=float, default=2.0, help="seconds the probe future stays pending")
    parser.add_argument("--calls", type=int, default=400, help="timed plan calls per mode")
    args = parser.parse_args(argv)
    context = Context()
    rclpy.init(context=context, domain_id=1 + os.getpid() % 100)
    try:
        print(f"## CPU while waiting {args.wait:g} s (spin_once slices)\n")
        print("| how the wait is awaited | executor | CPU s |\n|---|---|---|")
        for kind, label, executor in (
            ("task-events", "task `await future`", "EventsExecutor"),
            ("task-single", "task `await future`", "SingleThreadedExecutor"),
            ("callback-events", "done callback (the arbiter)", "EventsExecutor"),
        ):
            print(f"| {label} | {executor} | {waiting_cpu(context, kind, args.wait):.3f} |")
        print(f"\n## Plan-call overhead, maze, {args.calls} calls, EventsExecutor, one process\n")
        print("| timeout mechanism | round trip - server time, p50 ms |\n|---|---|")
        for mode in ("none", "timer per call", "watchdog"):
            print(f"| {mode} | {plan_overhead(context, mode, args.calls):.3f} |")
    finally:
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == "__main__":
    sys.exit(main())
