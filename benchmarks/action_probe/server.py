"""Probe action server: fake preemptible search as a wtp_msgs/action/Plan server,
plus a wtp_msgs/srv/Plan service with the same trivial work for comparison.

usage: server.py EXECUTOR MODE [--group reentrant|default]
  EXECUTOR: single | multi | events
  MODE:     sync | async          (execute callback plain function or coroutine)
Goal.horizon = work in ms (0 = trivial). Work is done in 5 ms busy slices;
feedback every ~50 ms; cancel checked after every slice.
Result.message = JSON with server-side monotonic timestamps (ns) for the probe.
"""

import json
import sys
import time

import rclpy
from builtin_interfaces.msg import Duration
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

from wtp_msgs.action import Plan as PlanAction
from wtp_msgs.srv import Plan as PlanSrv

EXE, MODE = sys.argv[1], sys.argv[2]
GROUP = "reentrant"
if "--group" in sys.argv:
    GROUP = sys.argv[sys.argv.index("--group") + 1]
SLICE = 0.005
FB_EVERY = 0.050
now = time.monotonic_ns


def busy(sec):
    end = time.perf_counter() + sec
    x = 0
    while time.perf_counter() < end:
        x += 1
    return x


def dur(ns):
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class Yield:
    """Awaitable that gives the executor one turn. In rclpy 7.1.6 a coroutine that only
    yields does not wake a SingleThreadedExecutor blocked in wait(): trigger its guard."""

    def __init__(self, executor):
        self.executor = executor

    def __await__(self):
        if "--no-wake" not in sys.argv:
            self.executor.wake()
        yield


rclpy.init()
node = rclpy.create_node("probe_planner")
if EXE == "single":
    executor = SingleThreadedExecutor()
elif EXE == "multi":
    executor = MultiThreadedExecutor()
elif EXE == "events":
    from rclpy.experimental import EventsExecutor

    executor = EventsExecutor()
else:
    raise SystemExit("bad executor")
if "--add-first" in sys.argv:
    executor.add_node(node)  # reproduces the EventsExecutor problem
cb_group = ReentrantCallbackGroup() if GROUP == "reentrant" else None
stamps = {}  # goal uuid -> cancel callback time
active = {"gh": None}  # --preempt: the goal being searched; a newer goal aborts it
preempted = set()


def accepted_cb(gh):
    old = active["gh"]
    if old is not None and old.is_active:
        preempted.add(bytes(old.goal_id.uuid))
    active["gh"] = gh
    gh.execute()


def cancel_cb(goal_handle):
    stamps[bytes(goal_handle.goal_id.uuid)] = now()
    return CancelResponse.ACCEPT


def goal_cb(goal_request):
    return GoalResponse.ACCEPT


def make_result(gh, t0, status, nodes, observed=0):
    t1 = now()
    r = PlanAction.Result()
    r.success = status == "goal"
    r.status = status
    r.nodes_expanded = nodes
    r.planning_time = dur(t1 - t0)
    r.sequence = gh.request.sequence
    r.message = json.dumps(
        {"t_exec0": t0, "t_exec1": t1, "t_observed": observed, "t_cancel_cb": stamps.pop(bytes(gh.goal_id.uuid), 0)}
    )
    return r


def execute_sync(gh):
    t0 = now()
    work = gh.request.horizon / 1000.0
    nodes = 0
    last_fb = time.perf_counter()
    end = last_fb + work
    while time.perf_counter() < end:
        if gh.is_cancel_requested:
            t_obs = now()
            gh.canceled()
            return make_result(gh, t0, "canceled", nodes, t_obs)
        if bytes(gh.goal_id.uuid) in preempted:
            t_obs = now()
            preempted.discard(bytes(gh.goal_id.uuid))
            gh.abort()
            return make_result(gh, t0, "preempted", nodes, t_obs)
        busy(SLICE)
        nodes += 1
        if time.perf_counter() - last_fb >= FB_EVERY:
            last_fb = time.perf_counter()
            gh.publish_feedback(PlanAction.Feedback(nodes_expanded=nodes, elapsed=dur(now() - t0)))
    gh.succeed()
    return make_result(gh, t0, "goal", nodes)


async def execute_async(gh):
    t0 = now()
    work = gh.request.horizon / 1000.0
    nodes = 0
    last_fb = time.perf_counter()
    end = last_fb + work
    y = Yield(executor)
    while time.perf_counter() < end:
        if gh.is_cancel_requested:
            t_obs = now()
            gh.canceled()
            return make_result(gh, t0, "canceled", nodes, t_obs)
        if bytes(gh.goal_id.uuid) in preempted:
            t_obs = now()
            preempted.discard(bytes(gh.goal_id.uuid))
            gh.abort()
            return make_result(gh, t0, "preempted", nodes, t_obs)
        busy(SLICE)
        nodes += 1
        if time.perf_counter() - last_fb >= FB_EVERY:
            last_fb = time.perf_counter()
            gh.publish_feedback(PlanAction.Feedback(nodes_expanded=nodes, elapsed=dur(now() - t0)))
        await y
    gh.succeed()
    return make_result(gh, t0, "goal", nodes)


def srv_cb(req, resp):
    t0 = now()
    resp.success = True
    resp.status = "goal"
    resp.sequence = req.sequence
    resp.planning_time = dur(now() - t0)
    return resp


server = (
    None
    if "--no-action" in sys.argv
    else ActionServer(
        node,
        PlanAction,
        "plan_action",
        execute_callback=execute_sync if MODE == "sync" else execute_async,
        goal_callback=goal_cb,
        cancel_callback=cancel_cb,
        **({"handle_accepted_callback": accepted_cb} if "--preempt" in sys.argv else {}),
        callback_group=cb_group,
        **(
            {"result_timeout": int(sys.argv[sys.argv.index("--result-timeout") + 1])}
            if "--result-timeout" in sys.argv
            else {}
        ),
    )
)
service = node.create_service(PlanSrv, "plan", srv_cb, callback_group=cb_group)
# EventsExecutor (7.1.6) only sees entities that exist when the node is added: add it last.
if "--add-first" not in sys.argv:
    executor.add_node(node)
print(f"server ready exe={EXE} mode={MODE} group={GROUP}", flush=True)
try:
    if EXE == "events" and "--plain-spin" not in sys.argv:
        # rclpy 7.1.6 EventsExecutor: spin() / spin_once() without timeout never runs
        # callbacks here (timers, services); spin_once with a finite timeout works.
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.5)
    else:
        executor.spin()
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
