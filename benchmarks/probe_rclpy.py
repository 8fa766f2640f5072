"""The rclpy 7.1.6 facts the nodes are built around, measured (docs/ros.md "Executor").

Usage (the ROS environment is needed)::

    scripts/ros_env.sh .venv/bin/python benchmarks/probe_rclpy.py [--wait 2.0] [--calls 400]

1. CPU used while something waits: a future completed by a timer after ``--wait`` seconds, awaited
   by an executor task (``await future``) or continued from its done callback (what
   ``CoroutineDriver._resume`` does), spun with ``spin_once`` slices as every node's ``main()`` spins.
2. Plan-call overhead (round trip minus the planner's own time, p50 over ``--calls`` maze plans in
   one process on the EventsExecutor): with no timer, with a timeout timer created and destroyed per
   call (the arbiter before), and with one periodic watchdog (the arbiter now); then the watchdog
   with a 17 MB matrix product just before each call, as Navigation's and Fetch's ensemble forward
   pass runs just before a plan decision (does a cold cache explain their higher overhead?).
3. What one message costs through rclpy and Fast DDS with nothing else to do: two nodes on one
   EventsExecutor bounce a small ``ReactiveAction`` back and forth (``--hops`` messages, each
   published from the callback of the one before); a composed meta-step sends about five such
   messages (step request and response, observation, camera image, reactive action). Then the
   same with the other node in a second process (what processes mode pays per message).
4. Putting DoorKey's 453-float observation vector into an ``Observation``: rclpy's setter given the
   numpy array (element by element) against ``messages.fill`` (an ``array.array`` from its bytes).
5. Item 3 again under Fast DDS settings a node can be started with (``DDS_SETTINGS``: the builtin
   transports, the publication mode), each in a fresh interpreter, so the defaults are compared
   with what an operator could choose instead.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
import timeit

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.task import Future

from wtp_msgs.msg import Observation, ReactiveAction
from wtp_msgs.srv import Plan
from wtp_planner.planner_node import PlannerNode
from wtp_sim import make_env
from wtp_sim.interface import messages
from wtp_sim.ros_coroutine import destroy_timer
from wtp_sim.ros_runtime import parameters_from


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
    if mode in ("watchdog", "after a 17 MB matmul"):
        client_node.create_timer(0.01, lambda: None)  # the periodic timer's wake-ups are part of the cost
    executor = EventsExecutor(context=context)
    executor.add_node(planner)
    executor.add_node(client_node)
    overheads: list[float] = []
    sweep = None
    if mode == "after a 17 MB matmul":
        import torch

        sweep = (torch.ones(1, 1024), torch.ones(1024, 4096))  # 16.8 MB of float32, as Navigation's ensemble
    finished = Future()

    async def loop() -> None:
        while not client.service_is_ready():
            pause = Future()
            timer = client_node.create_timer(0.05, lambda p=pause: None if p.done() else p.set_result(True))
            await pause
            destroy_timer(client_node, timer)
        for i in range(calls + 50):
            if sweep is not None:  # what a 17 MB ensemble forward pass does to the caches just before a plan
                sweep[0] @ sweep[1]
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


def _bounce(node: Node, inbox: str, outbox: str) -> None:
    """Make ``node`` publish every message of ``inbox`` again on ``outbox``."""
    publisher = node.create_publisher(ReactiveAction, outbox, 10)
    node.create_subscription(ReactiveAction, inbox, publisher.publish, 10)


def message_hop(context: Context, hops: int, other_process: bool) -> float:
    """Mean microseconds per message of a ping-pong with a node on this executor or in another process."""
    ping = Node("probe_ping", context=context)
    to_pong = ping.create_publisher(ReactiveAction, "/probe/ping", 10)
    executor = EventsExecutor(context=context)
    executor.add_node(ping)
    pong: Node | None = None
    child: subprocess.Popen | None = None
    if other_process:
        child = subprocess.Popen([sys.executable, __file__, "--pong", str(context.get_domain_id())])
    else:
        pong = Node("probe_pong", context=context)
        _bounce(pong, "/probe/ping", "/probe/pong")
        executor.add_node(pong)
    finished = Future()
    count = [0]
    started = [0.0]
    warm_up = 100

    def on_pong(msg: ReactiveAction) -> None:
        count[0] += 1
        if count[0] == warm_up:
            started[0] = time.perf_counter()
        if count[0] >= warm_up + hops // 2:
            finished.set_result(time.perf_counter() - started[0])
            return
        to_pong.publish(msg)

    ping.create_subscription(ReactiveAction, "/probe/pong", on_pong, 10)
    try:
        deadline = time.monotonic() + 30.0
        while to_pong.get_subscription_count() == 0 or ping.count_publishers("/probe/pong") == 0:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError("the probe's ping and pong nodes did not match within 30 s")
        to_pong.publish(ReactiveAction(action=[1.0]))
        executor.spin_until_future_complete(finished, timeout_sec=120)
    finally:
        executor.shutdown()
        ping.destroy_node()
        if pong is not None:
            pong.destroy_node()
        if child is not None:
            child.terminate()
            child.wait(timeout=10)
    return 1e6 * finished.result() / (2 * (hops // 2))


def pong_main(domain: int) -> int:
    """``--pong DOMAIN``: the other process of the ping-pong (ends on SIGTERM)."""
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node("probe_pong", context=context)
    _bounce(node, "/probe/ping", "/probe/pong")
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    try:
        while context.ok():
            executor.spin_once(timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


DDS_SETTINGS: tuple[tuple[str, dict[str, str]], ...] = (
    ("defaults", {}),
    ("FASTDDS_BUILTIN_TRANSPORTS=SHM", {"FASTDDS_BUILTIN_TRANSPORTS": "SHM"}),
    ("FASTDDS_BUILTIN_TRANSPORTS=UDPv4", {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}),
    ("RMW_FASTRTPS_PUBLICATION_MODE=SYNCHRONOUS", {"RMW_FASTRTPS_PUBLICATION_MODE": "SYNCHRONOUS"}),
    ("RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS", {"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"}),
)
"""Environment settings of Fast DDS and rmw_fastrtps tried for item 5 (both sides of the hop get them)."""


def hops_main(hops: int) -> int:
    """``--hops-only``: print the microseconds per message in one executor and across processes, as JSON."""
    import json

    context = Context()
    rclpy.init(context=context, domain_id=1 + os.getpid() % 100)
    try:
        same, other = message_hop(context, hops, False), message_hop(context, hops, True)
    finally:
        rclpy.try_shutdown(context=context)
    print(json.dumps({"same": same, "other": other}))
    return 0


def dds_settings_table(hops: int) -> list[tuple[str, float, float]]:
    """``(setting, us same executor, us other process)`` for each of :data:`DDS_SETTINGS`."""
    import json

    rows = []
    for label, settings in DDS_SETTINGS:
        env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", **settings}
        out = subprocess.run(
            [sys.executable, __file__, "--hops-only", "--hops", str(hops)],
            env=env, capture_output=True, text=True, check=True, timeout=300,
        ).stdout  # fmt: skip
        figures = json.loads(out.strip().splitlines()[-1])
        rows.append((label, figures["same"], figures["other"]))
    return rows


def vector_fill_us(repeats: int = 2000) -> tuple[float, float]:
    """Microseconds to set a 453-float observation vector: rclpy's setter on the array, and ``messages.fill``."""
    import numpy as np

    vector = np.linspace(-1.0, 1.0, 453, dtype=np.float32)
    message = Observation()

    def setter() -> None:
        message.vector = vector

    def filled() -> None:
        messages.fill(message, {"vector": vector})

    return tuple(1e6 * timeit.timeit(f, number=repeats) / repeats for f in (setter, filled))  # type: ignore[return-value]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wait", type=float, default=2.0, help="seconds the probe future stays pending")
    parser.add_argument("--calls", type=int, default=400, help="timed plan calls per mode")
    parser.add_argument("--hops", type=int, default=4000, help="timed messages of the ping-pong")
    parser.add_argument("--pong", type=int, default=None, metavar="DOMAIN", help=argparse.SUPPRESS)
    parser.add_argument("--hops-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.pong is not None:
        return pong_main(args.pong)
    if args.hops_only:
        return hops_main(args.hops)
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
        for mode in ("none", "timer per call", "watchdog", "after a 17 MB matmul"):
            print(f"| {mode} | {plan_overhead(context, mode, args.calls):.3f} |")
        print(f"\n## One message node to node, EventsExecutor, {args.hops} messages (publish, take, callback)\n")
        print("| where the other node is | us per message |\n|---|---|")
        print(f"| same executor | {message_hop(context, args.hops, False):.1f} |")
        print(f"| another process | {message_hop(context, args.hops, True):.1f} |")
        setter, filled = vector_fill_us()
        print("\n## A 453-float observation vector into an Observation message\n")
        print(
            f"| how | us |\n|---|---|\n| rclpy's setter, numpy array | {setter:.1f} |\n| messages.fill | {filled:.1f} |"
        )
        print(f"\n## Item 3 under Fast DDS settings, {args.hops} messages, each setting in a fresh interpreter\n")
        print("| setting | us per message, same executor | us per message, another process |\n|---|---|---|")
        for label, same, other in dds_settings_table(args.hops):
            print(f"| {label} | {same:.1f} | {other:.1f} |")
    finally:
        rclpy.try_shutdown(context=context)
    return 0


if __name__ == "__main__":
    sys.exit(main())
