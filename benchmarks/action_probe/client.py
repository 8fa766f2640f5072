"""Probe action client (separate process from server.py).

usage: client.py [--exe single|events] [--n 200] [--k 3] [--tag NAME]
The executor spins in a background thread; the main thread sends requests and waits
on threading.Events set by future done-callbacks (timeouts detect stalls).
Prints one JSON line with the figures.
"""

import argparse
import json
import statistics
import threading
import time

import rclpy
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.executors import SingleThreadedExecutor

from wtp_msgs.action import Plan as PlanAction
from wtp_msgs.srv import Plan as PlanSrv

ap = argparse.ArgumentParser()
ap.add_argument("--exe", default="single")
ap.add_argument("--n", type=int, default=200)
ap.add_argument("--k", type=int, default=3)
ap.add_argument("--tag", default="")
ap.add_argument("--preempt", type=int, default=0, help="preemption trials: goal A 2 s, goal B (0 work) 200 ms later")
ap.add_argument(
    "--mode", default="coro", help="coro: one coroutine task on the executor; thread: spin in a thread, block on Events"
)
args = ap.parse_args()
now = time.monotonic_ns
MS = 1e-6

rclpy.init()
node = rclpy.create_node("probe_client")
if args.exe == "events":
    from rclpy.experimental import EventsExecutor

    ex = EventsExecutor()
else:
    ex = SingleThreadedExecutor()
ex.add_node(node)
ac = ActionClient(node, PlanAction, "plan_action")
sc = node.create_client(PlanSrv, "plan")
stalls = []


def log(*a):
    import sys

    print(f"[{time.monotonic():.3f}]", *a, file=sys.stderr, flush=True)


async def wait_thread(fut, timeout, what):
    ev = threading.Event()
    fut.add_done_callback(lambda f: ev.set())
    t0 = time.monotonic()
    if not ev.wait(timeout):
        stalls.append(what)
        return None
    d = time.monotonic() - t0
    if d > 1.0 and "result_long" not in what:
        stalls.append(f"{what}:slow {d:.2f}s")
    return fut.result()


async def wait_coro(fut, timeout, what):
    # await the future directly; a one-shot timer cancels it on timeout
    t0 = time.monotonic()
    timer = node.create_timer(timeout, lambda: fut.cancel())
    try:
        await fut
    finally:
        timer.cancel()
        node.destroy_timer(timer)
    if fut.cancelled():
        stalls.append(what)
        return None
    d = time.monotonic() - t0
    if d > 1.0 and "result_long" not in what:
        stalls.append(f"{what}:slow {d:.2f}s")
    return fut.result()


async def sleep_thread(sec):
    time.sleep(sec)


async def sleep_coro(sec):
    from rclpy.task import Future

    f = Future()
    timer = node.create_timer(sec, lambda: f.done() or f.set_result(True))
    await f
    timer.cancel()
    node.destroy_timer(timer)


def dsec(d):
    return d.sec * 1_000_000_000 + d.nanosec


def goal(work_ms, seq):
    return PlanAction.Goal(
        env="nav", state=[0.1 * i for i in range(10)], horizon=work_ms, sequence=seq, mac=list(range(32))
    )


async def main():
    global out
    out = {"tag": args.tag, "client_exe": args.exe}

    # warm-up
    for i in range(5):
        gh = await wait(ac.send_goal_async(goal(0, i)), 5, "warm_goal")
        log("warm goal", i, gh is not None and gh.accepted)
        if gh:
            r = await wait(gh.get_result_async(), 5, "warm_result")
            log("warm result", i, r is not None and r.status)
        await wait(
            sc.call_async(
                PlanSrv.Request(
                    env="nav", state=[0.1 * i for i in range(10)], horizon=0, sequence=i, mac=list(range(32))
                )
            ),
            5,
            "warm_srv",
        )

    log("warm-up done", stalls)
    # 1. trivial goals: send_goal_async -> result, minus server execute time
    rt, ovh, acc, to_exec, from_exec = [], [], [], [], []
    for i in range(args.n):
        t0 = now()
        gh = await wait(ac.send_goal_async(goal(0, i)), 5, f"goal{i}")
        if gh is None or not gh.accepted:
            continue
        ta = now()
        res = await wait(gh.get_result_async(), 5, f"result{i}")
        t1 = now()
        if res is None:
            continue
        rt.append((t1 - t0) * MS)
        acc.append((ta - t0) * MS)
        ovh.append((t1 - t0 - dsec(res.result.planning_time)) * MS)
        st = json.loads(res.result.message)
        to_exec.append((st["t_exec0"] - t0) * MS)
        from_exec.append((t1 - st["t_exec1"]) * MS)

    log("goals done", len(rt), stalls[-3:])
    # 2. plain service calls, same payload
    srv = []
    for i in range(args.n):
        req = PlanSrv.Request(env="nav", state=[0.1 * i for i in range(10)], horizon=0, sequence=i, mac=list(range(32)))
        t0 = now()
        r = await wait(sc.call_async(req), 5, f"srv{i}")
        t1 = now()
        if r is not None:
            srv.append((t1 - t0) * MS)

    def q(xs, p):
        xs = sorted(xs)
        return round(xs[min(len(xs) - 1, int(p * len(xs)))], 3) if xs else None

    out["goal_roundtrip_ms"] = {"median": q(rt, 0.5), "p90": q(rt, 0.9), "p99": q(rt, 0.99), "n": len(rt)}
    out["goal_rt_first20_last20_ms"] = [q(rt[:20], 0.5), q(rt[-20:], 0.5)]
    out["goal_overhead_ms"] = {"median": q(ovh, 0.5), "p90": q(ovh, 0.9)}
    out["goal_accept_ms"] = {"median": q(acc, 0.5)}
    out["send_to_exec_start_ms"] = {"median": q(to_exec, 0.5)}
    out["exec_end_to_result_ms"] = {"median": q(from_exec, 0.5)}
    out["srv_roundtrip_ms"] = {"median": q(srv, 0.5), "p90": q(srv, 0.9), "p99": q(srv, 0.99), "n": len(srv)}

    log("srv done", len(srv))
    # 3. cancel trials: 2 s goal, cancel 200 ms after acceptance
    trials = []
    for k in range(args.k):
        fb = []
        gh = await wait(
            ac.send_goal_async(goal(2000, 1000 + k), feedback_callback=lambda m, fb=fb: fb.append(now())),
            5,
            f"long_goal{k}",
        )
        if gh is None:
            continue
        now()
        rfut = gh.get_result_async()
        await sleep(0.2)
        t_c = now()
        cres = await wait(gh.cancel_goal_async(), 10, f"cancel{k}")
        t_cr = now()
        res = await wait(rfut, 10, f"result_long{k}")
        t_res = now()
        tr = {
            "cancel_resp_ms": round((t_cr - t_c) * MS, 2),
            "cancel_return_code": None if cres is None else cres.return_code,
            "goals_canceling": None if cres is None else len(cres.goals_canceling),
        }
        if res is not None:
            st = json.loads(res.result.message)
            tr["status"] = {
                GoalStatus.STATUS_CANCELED: "CANCELED",
                GoalStatus.STATUS_SUCCEEDED: "SUCCEEDED",
                GoalStatus.STATUS_ABORTED: "ABORTED",
            }.get(res.status, res.status)
            tr["cancel_to_canceled_ms"] = round((t_res - t_c) * MS, 2)
            tr["cancel_to_server_cb_ms"] = round((st["t_cancel_cb"] - t_c) * MS, 2) if st["t_cancel_cb"] else None
            tr["cancel_to_exec_observed_ms"] = round((st["t_observed"] - t_c) * MS, 2) if st["t_observed"] else None
            tr["exec_ms"] = round((st["t_exec1"] - st["t_exec0"]) * MS, 1)
            tr["nodes"] = res.result.nodes_expanded
        before = [t for t in fb if t < t_c]
        tr["feedback_before_cancel"] = len(before)
        if len(before) > 1:
            gaps = [(b - a) * MS for a, b in zip(before, before[1:], strict=False)]
            tr["feedback_gap_ms_median"] = round(statistics.median(gaps), 1)
            tr["feedback_gap_ms_max"] = round(max(gaps), 1)
        trials.append(tr)
        log("trial", tr)
    out["cancel_trials"] = trials
    pre = []
    for k in range(args.preempt):
        gha = await wait(ac.send_goal_async(goal(2000, 2000 + k)), 5, f"preA{k}")
        ra = gha.get_result_async()
        await sleep(0.2)
        t_b = now()
        ghb = await wait(ac.send_goal_async(goal(0, 3000 + k)), 5, f"preB{k}")
        rb = ghb.get_result_async()
        resa = await wait(ra, 10, f"result_long_preA{k}")
        t_a = now()
        resb = await wait(rb, 10, f"result_long_preB{k}")
        t_bb = now()
        sa = json.loads(resa.result.message) if resa else {}
        pre.append(
            {
                "A_status": resa and resa.status,
                "A_result_status": resa and resa.result.status,
                "B_status": resb and resb.status,
                "sendB_to_A_result_ms": round((t_a - t_b) * MS, 1),
                "sendB_to_A_observed_ms": round((sa.get("t_observed", 0) - t_b) * MS, 1),
                "sendB_to_B_result_ms": round((t_bb - t_b) * MS, 1),
            }
        )
        log("preempt", pre[-1])
    out["preempt_trials"] = pre
    out["stalls"] = stalls
    return out


if args.mode == "thread":
    wait, sleep = wait_thread, sleep_thread
    spin_thread = threading.Thread(
        target=lambda: [ex.spin_once(timeout_sec=0.5) for _ in iter(rclpy.ok, False)], daemon=True
    )
    spin_thread.start()
    assert ac.wait_for_server(timeout_sec=10.0), "no action server"
    assert sc.wait_for_service(timeout_sec=10.0), "no service"
    c = main()
    try:
        c.send(None)
    except StopIteration:
        pass
else:
    wait, sleep = wait_coro, sleep_coro
    assert ac.wait_for_server(timeout_sec=10.0), "no action server"
    assert sc.wait_for_service(timeout_sec=10.0), "no service"
    task = ex.create_task(main())
    while not task.done():
        ex.spin_once(timeout_sec=0.5)
out["client_mode"] = args.mode
print(json.dumps(out), flush=True)
rclpy.try_shutdown()
if args.mode == "thread":
    spin_thread.join(2.0)
