"""The floor of the graph's messages: the same message pattern through nodes that do no work (docs/ros.md).

Usage (the ROS environment is needed)::

    scripts/ros_env.sh .venv/bin/python benchmarks/ros_floor.py [--envs ENV,...] [--episodes 60] [--repeats 3]

For each env it plays the episodes of ``bench_ros.py`` (untrained fixed models, seed 3, the first
episode a warm-up) through the gym bridge without caches (the offline time per meta-step) and
through the composed graph, keeping the arbiter's decisions. Then it replays exactly the messages
those decisions sent (each reset, observation, camera image, reactive action, plan request and
response, step request and response, with the env's real message types and sizes) through four
null nodes whose callbacks only send prebuilt messages: once on one EventsExecutor (composed) and
once with the null sim, reactive node and planner each in its own process (processes).

The null graph's time per meta-step is what the messages alone cost on this rclpy and DDS: taking,
converting and dispatching them with nothing else to do. A graph that sends these messages cannot
get below ``1 + null / offline`` times the offline bridge, whatever its nodes compute (the "floor"
columns; the targets of issue 11 are 1.5x composed and 2.5x in processes). Each null graph is also
played with empty messages and no separate camera image ("smallest"): the floor of the calls and
topics themselves, whatever a redesign of the messages would put in them. The null graph's plan
round trip (its planner does not search) is the floor of the plan overhead (target 0.2 ms p50).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
import torch
from bench_ros import WARM_UP, graph_parameters, offline
from rclpy.context import Context
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.task import Future
from sensor_msgs.msg import Image

from wtp_meta.arbiter import load_meta_policy
from wtp_meta.bringup import command as bringup
from wtp_meta.bringup.artefacts import untrained_artefacts
from wtp_meta.bringup.processes import die_with_parent
from wtp_msgs.msg import Observation, ReactiveAction, WorldState
from wtp_msgs.srv import Plan, ResetSim, StepSim
from wtp_reactive import load_ensemble
from wtp_sim import env_class, env_names, make_env
from wtp_sim.interface import messages, topics
from wtp_sim.ros_coroutine import run_done_callbacks_inline

ROLES = ("sim", "reactive", "planner")


@dataclass(frozen=True)
class MetaStep:
    """The messages of one decision: a plan call returning ``plan_actions`` (or none), a step of ``actions``."""

    plan_actions: int | None
    actions: int
    last: bool
    """The episode's last meta-step: the sim publishes no observation after it."""


def pattern(decisions: list[Any]) -> list[list[MetaStep]]:
    """Per episode, the meta-steps of the arbiter's recorded decisions."""
    episodes: dict[int, list[MetaStep]] = {}
    for d in decisions:
        planned = d.plan is not None and not d.fallback_reason.startswith("planner")
        episodes.setdefault(d.episode, []).append(
            MetaStep(len(d.plan.actions) if planned else None, max(1, d.steps_executed), False)
        )
    out = []
    for _, steps in sorted(episodes.items()):
        steps[-1] = MetaStep(steps[-1].plan_actions, steps[-1].actions, True)
        out.append(steps)
    return out


class Prebuilt:
    """The env's real messages, built once: world states, an observation and its images, an action."""

    def __init__(self, env_name: str, smallest: bool = False) -> None:
        env = make_env(env_name)
        env.begin(seed=0)
        snap = env.snapshot(0, -1.0, False, False)
        parts = env.observation_parts(env.observation())
        cameras = [name for name in env.camera_names if name in parts]
        self.dim = env.action_dim
        self.action = [0.0] * self.dim
        self.smallest = smallest
        if smallest:  # the same calls and topics with empty messages, and no separate images
            self.state, self.images, self.observation = WorldState(), [], Observation()
        else:
            self.state = messages.fill(WorldState(), messages.world_state(snap, 1))
            self.images = [messages.fill(Image(), messages.image(parts[name], 1, name)) for name in cameras]
            self.observation = messages.fill(Observation(), messages.observation(0, 0, cameras, parts.get("vector"), 1))
        self.reactive = messages.fill(
            ReactiveAction(),
            {"header": messages.header(1), "episode": 0, "step": 0, "action": self.action, "uncertainty": 0.1},
        )
        self.env_name = env_name
        self._steps: dict[int, StepSim.Response] = {}
        self._plans: dict[int, Plan.Response] = {}
        self._step_requests: dict[tuple[int, bool], StepSim.Request] = {}
        self._plan_requests: dict[int, Plan.Request] = {}

    def step_response(self, n: int) -> StepSim.Response:
        if n not in self._steps:
            states = [] if self.smallest else [self.state] * n
            self._steps[n] = StepSim.Response(success=True, executed=n, states=states, state=self.state)
        return self._steps[n]

    def plan_response(self, n: int) -> Plan.Response:
        if n not in self._plans:
            response = Plan.Response(success=n > 0, status="found", action_dim=self.dim, nodes_expanded=1)
            if not self.smallest:
                response.actions = self.action * n
            self._plans[n] = response
        return self._plans[n]

    def step_request(self, n: int, last: bool) -> StepSim.Request:
        key = (n, last)
        if key not in self._step_requests:
            actions = self.action * (1 if self.smallest else n)
            self._step_requests[key] = StepSim.Request(actions=actions, action_dim=self.dim, observe=not last)
        return self._step_requests[key]

    def plan_request(self, n: int) -> Plan.Request:
        """The null planner answers with ``horizon`` actions: the recorded plan's length, not its horizon."""
        if n not in self._plan_requests:
            fields = {"horizon": n} if self.smallest else messages.plan_request(self.env_name, self.state.state, n)
            self._plan_requests[n] = messages.fill(Plan.Request(), fields)
        return self._plan_requests[n]


def qos(topic: topics.Topic) -> QoSProfile:
    return QoSProfile(**topic.qos.rclpy_kwargs())


def null_node(role: str, context: Context, built: Prebuilt) -> Node:
    """A node of ``role`` with the real topics and services whose callbacks only send prebuilt messages."""
    node = Node(f"floor_{role}", context=context)
    if role == "sim":
        obs_pub = node.create_publisher(Observation, topics.OBSERVATION.name, qos(topics.OBSERVATION))
        cams = [
            node.create_publisher(Image, topics.camera(i.header.frame_id).name, qos(topics.camera(i.header.frame_id)))
            for i in built.images
        ]

        def observe() -> None:
            for pub, image in zip(cams, built.images, strict=True):
                pub.publish(image)
            obs_pub.publish(built.observation)

        def reset(request: ResetSim.Request, response: ResetSim.Response) -> ResetSim.Response:
            observe()
            return ResetSim.Response(success=True, state=built.state)

        def step(request: StepSim.Request, response: StepSim.Response) -> StepSim.Response:
            if request.observe:
                observe()
            return built.step_response(len(request.actions) // built.dim)

        node.create_service(ResetSim, topics.RESET.name, reset)
        node.create_service(StepSim, topics.STEP.name, step)
    elif role == "reactive":
        pub = node.create_publisher(ReactiveAction, topics.REACTIVE_ACTION.name, qos(topics.REACTIVE_ACTION))
        node.create_subscription(
            Observation, topics.OBSERVATION.name, lambda _: pub.publish(built.reactive), qos(topics.OBSERVATION)
        )
        for image in built.images:
            topic = topics.camera(image.header.frame_id)
            node.create_subscription(Image, topic.name, lambda _: None, qos(topic))
    elif role == "planner":
        node.create_service(Plan, topics.PLAN.name, lambda req, _: built.plan_response(int(req.horizon)))
    else:
        raise ValueError(f"unknown role {role!r}; valid roles: {', '.join(ROLES)}")
    return node


class NullArbiter:
    """Sends the recorded pattern: reset, then per meta-step wait for the reactive action, plan, step."""

    def __init__(self, context: Context, built: Prebuilt, episodes: list[list[MetaStep]]) -> None:
        self.node = Node("floor_arbiter", context=context)
        self.built, self.episodes = built, episodes
        self.reset_client = self.node.create_client(ResetSim, topics.RESET.name)
        self.step_client = self.node.create_client(StepSim, topics.STEP.name)
        self.plan_client = self.node.create_client(Plan, topics.PLAN.name)
        self.node.create_subscription(
            ReactiveAction, topics.REACTIVE_ACTION.name, self._on_reactive, qos(topics.REACTIVE_ACTION)
        )
        self.finished = Future()
        self.wall: list[float] = []
        self.plan_round_trips: list[float] = []
        self._episode = self._step = 0
        self._reactive = self._answered = False
        self._t0 = 0.0

    def ready(self) -> bool:
        return all(c.service_is_ready() for c in (self.reset_client, self.step_client, self.plan_client)) and (
            self.node.count_subscribers(topics.OBSERVATION.name) > 0
        )

    def start(self) -> None:
        self._t0 = time.perf_counter()
        self._step, self._reactive, self._answered = 0, False, False
        self._call(self.reset_client, ResetSim.Request(), self._on_answer)

    @staticmethod
    def _call(client: Any, request: Any, done: Any) -> None:
        """A service call whose done callback runs as the response is taken, as the arbiter's do."""
        future = client.call_async(request)
        run_done_callbacks_inline(future)
        future.add_done_callback(done)

    def _on_reactive(self, _: ReactiveAction) -> None:
        self._reactive = True
        self._maybe_decide()

    def _on_answer(self, _: Future) -> None:
        self._answered = True
        self._maybe_decide()

    def _maybe_decide(self) -> None:
        if not (self._reactive and self._answered):
            return
        self._reactive = self._answered = False
        meta = self.episodes[self._episode][self._step]
        if meta.plan_actions is None:
            self._send_step(meta)
            return
        t0 = time.perf_counter()

        def planned(_: Future) -> None:
            self.plan_round_trips.append(time.perf_counter() - t0)
            self._send_step(meta)

        self._call(self.plan_client, self.built.plan_request(meta.plan_actions), planned)

    def _send_step(self, meta: MetaStep) -> None:
        request = self.built.step_request(meta.actions, meta.last)
        self._call(self.step_client, request, self._on_stepped if meta.last else self._on_answer)
        self._step += 1

    def _on_stepped(self, _: Future) -> None:
        """The episode's last step was answered: no observation follows."""
        self.wall.append(time.perf_counter() - self._t0)
        self._episode += 1
        if self._episode == len(self.episodes):
            self.finished.set_result(True)
        else:
            self.start()


def serve(role: str, env_name: str, smallest: bool) -> int:
    """A child process of the processes-mode null graph: one null node until the parent ends it."""
    context = Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    executor.add_node(null_node(role, context, Prebuilt(env_name, smallest)))
    try:
        while context.ok():
            executor.spin_once(timeout_sec=0.2)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    return 0


def null_run(env_name: str, episodes: list[list[MetaStep]], processes: bool, smallest: bool) -> NullArbiter:
    """Play ``episodes`` through the null graph; returns the arbiter with its timings."""
    built = Prebuilt(env_name, smallest)
    context = Context()
    rclpy.init(context=context)
    executor = EventsExecutor(context=context)
    children: list[subprocess.Popen] = []
    nodes = []
    try:
        if processes:
            for role in ROLES:
                children.append(
                    subprocess.Popen(
                        [
                            sys.executable,
                            __file__,
                            "--serve",
                            role,
                            "--envs",
                            env_name,
                            *(["--smallest"] if smallest else []),
                        ],
                        env=os.environ,
                        preexec_fn=die_with_parent,  # no null node outlives a killed benchmark
                    )
                )
        else:
            nodes = [null_node(role, context, built) for role in ROLES]
        arbiter = NullArbiter(context, built, episodes)
        for node in [*nodes, arbiter.node]:
            executor.add_node(node)
        deadline = time.monotonic() + 60
        while not arbiter.ready():
            if time.monotonic() > deadline:
                raise RuntimeError(f"{env_name}: the null graph did not come up within 60 s")
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.5)  # let every subscription match before the first message
        arbiter.start()
        while not arbiter.finished.done():
            executor.spin_once(timeout_sec=0.2)
        return arbiter
    finally:
        for child in children:
            child.terminate()
        for child in children:
            child.wait(timeout=10)
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    discrete = ",".join(name for name in env_names() if env_class(name).integer_state)
    parser.add_argument(
        "--envs", default=discrete, help=f"comma-separated (default: the integer-state envs, {discrete})"
    )
    parser.add_argument("--episodes", type=int, default=60, help="timed episodes per env (one more warms up)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--serve", choices=ROLES, help=argparse.SUPPRESS)
    parser.add_argument("--smallest", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve:
        return serve(args.serve, args.envs, args.smallest)
    if args.episodes < 1 or args.repeats < 1:
        parser.error("--episodes and --repeats must be at least 1")
    torch.set_num_threads(1)
    domain = 1 + os.getpid() % 100
    os.environ.update(bringup.graph_environment(domain))
    from wtp_meta.bringup.composed_node import run_composed

    tmp = Path(tempfile.mkdtemp(prefix="wtp_ros_floor_"))
    print(f"# The graph's messages with no work (benchmarks/ros_floor.py {' '.join(argv or sys.argv[1:])})\n")
    print(
        "ms per meta-step; x = times the offline bridge without caches; floor = 1 + null / offline; "
        "'smallest': the same calls and topics with empty messages and no separate camera images\n"
    )
    print(
        "| env | offline ms | composed ms (x) | null composed ms (floor x) | the same, smallest (floor x) | "
        "null processes ms (floor x) | the same, smallest (floor x) | null plan round trip p50 ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for env_name in [e.strip() for e in args.envs.split(",") if e.strip()]:
        files = untrained_artefacts(tmp, env_name, seed=3)
        config = files.meta_config.resolved(env_name)
        ensemble, _ = load_ensemble(files.ensemble)
        policy = load_meta_policy(files.meta_policy)
        total = args.episodes + WARM_UP
        params = graph_parameters(env_name, files, total, 0)
        rows: list[list[float]] = []
        for _ in range(args.repeats):
            records = offline(env_name, ensemble, policy, config, total, 0, False)[WARM_UP:]
            steps = sum(r["meta_steps"] for r in records)
            row = [sum(r["wall_time_s"] for r in records) / steps]
            run = run_composed(params, domain_id=domain)
            row.append(sum(e.wall_time_s for e in run.episodes[WARM_UP:]) / steps)
            episodes = pattern(list(run.decisions))
            assert sum(len(e) for e in episodes[WARM_UP:]) == steps, "the pattern is not the timed episodes"
            plans = []
            for processes in (False, True):
                for smallest in (False, True):
                    null = null_run(env_name, episodes, processes, smallest)
                    row.append(sum(null.wall[WARM_UP:]) / steps)
                    if not processes and not smallest:
                        plans = null.plan_round_trips
            row.append(statistics.median(plans) if plans else float("nan"))
            rows.append(row)
        off, composed, *nulls, plan = (statistics.median(r[i] for r in rows) for i in range(len(rows[0])))
        cells = " | ".join(f"{1e3 * t:.3f} ({1 + t / off:.2f})" for t in nulls)
        print(
            f"| {env_name} | {1e3 * off:.3f} | {1e3 * composed:.3f} ({composed / off:.2f}) | {cells} | {1e3 * plan:.3f} |",
            flush=True,
        )
    print(f"\nmedians of {args.repeats} repeats, {args.episodes} timed episodes each")
    return 0


if __name__ == "__main__":
    sys.exit(main())
