"""``bringup`` for real: the supervised multi-process graph, respawn, Ctrl-C and SIGKILL cleanup.

The process tests run the real command (under ``scripts/ros_env.sh``) with a timeout on every
wait. The checks of bad input need no ROS and live in ``tests/meta/test_bringup_command.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from conftest import DOMAIN_ID
from ros_helpers import offline_episode

from wtp_meta.arbiter import load_meta_policy
from wtp_meta.bringup import processes
from wtp_meta.bringup.processes import NODE_MODULES
from wtp_meta.mdp import MetaConfig
from wtp_reactive import load_ensemble

ROOT = Path(__file__).resolve().parents[2]
PROCESS_TIMEOUT_S = 120.0


# -- the real command, several processes ------------------------------------------------------------


def ros_environment() -> dict[str, str]:
    pytest.importorskip("rclpy", reason="rclpy is not importable: run via scripts/ros_env.sh")
    pytest.importorskip("wtp_msgs.msg", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")
    return dict(os.environ)


def node_processes(domain_id: int) -> list[int]:
    """Pids of node processes (of this project) running in ``domain_id``."""
    return sorted(processes.node_processes(domain_id))


@pytest.mark.ros
def test_processes_mode_runs_an_episode_like_the_gym_bridge(artefacts, tmp_path):
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50  # not the in-process tests' domain
    command = [sys.executable, "-m", "wtp_meta.bringup", "--env", "maze", "--episodes", "1", "--mode", "processes"]
    command += ["--ensemble", str(files.ensemble), "--meta-policy", str(files.meta_policy), "--task", "1"]
    command += ["--seed", "6", "--domain-id", str(domain), "--log-level", "warn", "--run-timeout", "90"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S, env=env, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    ensemble, _ = load_ensemble(files.ensemble)
    policy = load_meta_policy(files.meta_policy)
    _, summary, _ = offline_episode("maze", ensemble, policy, 1, 6, MetaConfig.for_env("maze"))
    row = f"| 0 | 1 | {summary.episode_return:.2f} | {summary.steps} | {'yes' if summary.success else 'no'} |"
    assert row in result.stdout, result.stdout
    assert "1 episode(s) in" in result.stdout
    assert not node_processes(domain), "bringup left node processes behind"


@pytest.mark.ros
@pytest.mark.parametrize("stop, expected", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_every_child(artefacts, stop, expected):
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50 - 1 - 10 * (stop == signal.SIGTERM)
    command = [sys.executable, "-m", "wtp_meta.bringup", "--env", "maze", "--episodes", "1000", "--mode", "processes"]
    command += ["--ensemble", str(files.ensemble), "--meta-policy", str(files.meta_policy)]
    command += ["--domain-id", str(domain), "--run-timeout", "90"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + PROCESS_TIMEOUT_S
        while not any("episode 0:" in line for line in lines) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert any("episode 0:" in line for line in lines), "".join(lines)[-2000:]
        assert len(node_processes(domain)) == 4
        proc.send_signal(stop)
        try:
            status = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            alive = node_processes(domain)
            raise AssertionError(
                f"bringup still running 60 s after {stop.name}; nodes alive: {alive}; its output ends:\n"
                + "".join(lines)[-3000:]
            ) from None
        assert status == expected, "".join(lines)[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    reader.join(timeout=10)
    assert not node_processes(domain), f"bringup left node processes behind after {stop.name}"
    text = "".join(lines)
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-3000:]
    assert "[FATAL]" not in text and "context is invalid" not in text, text[-3000:]  # no callback cut off mid-way


def start_bringup(
    files, domain: int, episodes: int, env: dict[str, str], extra: tuple[str, ...] = (), run_timeout_s: float = 110.0
) -> tuple[subprocess.Popen, list[str]]:
    command = [sys.executable, "-m", "wtp_meta.bringup", "--env", "maze", "--episodes", str(episodes)]
    command += ["--mode", "processes", "--ensemble", str(files.ensemble), "--meta-policy", str(files.meta_policy)]
    command += ["--domain-id", str(domain), "--run-timeout", f"{run_timeout_s:g}", *extra]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    return proc, lines


def wait_for_line(proc: subprocess.Popen, lines: list[str], text: str) -> None:
    deadline = time.monotonic() + PROCESS_TIMEOUT_S
    while not any(text in line for line in lines) and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert any(text in line for line in lines), "".join(lines)[-3000:]


def module_pid(domain: int, module: str) -> int:
    for pid in node_processes(domain):
        if module in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace"):
            return pid
    raise AssertionError(f"no {module} process in domain {domain}")


def run_killing_once(files, role: str, domain: int, episodes: int, extra: tuple[str, ...] = ()) -> str:
    """bringup's output for a Maze run whose ``role`` node is SIGKILLed once, after episode 1 (the run must succeed)."""
    env = ros_environment()
    proc, lines = start_bringup(files, domain, episodes, env, extra)
    try:
        wait_for_line(proc, lines, "episode 1:")
        os.kill(module_pid(domain, NODE_MODULES[role]), signal.SIGKILL)
        assert proc.wait(timeout=PROCESS_TIMEOUT_S) == 0, "".join(lines)[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    return "".join(lines)


@pytest.mark.ros
def test_a_killed_planner_is_respawned_the_run_completes_and_plans_again(artefacts):
    domain = 100 - DOMAIN_ID % 50 - 2
    text = run_killing_once(artefacts("maze"), "planner", domain, 25)
    assert "respawning it (1 of 3 within 60 s)" in text, text[-3000:]
    rows = [
        line.split("|") for line in text.splitlines() if line.startswith("| ") and line.split("|")[1].strip().isdigit()
    ]
    assert len(rows) == 25, text[-3000:]
    header = [h.strip() for h in next(line for line in text.splitlines() if line.startswith("| episode")).split("|")]
    column = {name: i for i, name in enumerate(header)}
    last = rows[-1]
    plans = sum(int(last[column[o]]) for o in ("short", "medium", "long"))
    assert plans > 0 and int(last[column["fallbacks"]]) == 0, "the respawned planner is not used again"
    assert all(row[column["status"]].strip() == "complete" for row in rows)
    assert not node_processes(domain)


def kill_planner_repeatedly(domain: int, proc: subprocess.Popen, kills: int, spacing_s: float) -> None:
    """SIGKILL the planner ``kills`` times, each time once its respawn is up and ``spacing_s`` after the last kill."""
    killed: set[int] = set()
    last = 0.0
    for _ in range(kills):
        deadline = time.monotonic() + PROCESS_TIMEOUT_S
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                pid = module_pid(domain, NODE_MODULES["planner"])
            except AssertionError:
                pid = None
            if pid is not None and pid not in killed and time.monotonic() - last >= spacing_s:
                os.kill(pid, signal.SIGKILL)
                killed.add(pid)
                last = time.monotonic()
                break
            time.sleep(0.05)


@pytest.mark.ros
@pytest.mark.parametrize("spacing_s, ends", [(0.0, True), (3.5, False)], ids=["crash-loop", "spaced-kills"])
def test_the_respawn_budget_is_per_window(artefacts, spacing_s, ends):
    """The default budget's shape (3 respawns per window) with a 6 s window: the planner killed 5
    times as fast as it comes back is a crash loop that ends the run in one line; killed 5 times
    3.5 s apart (at most 2 respawns in any window) it is five separate failures, and the run finishes."""
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50 - 5 - int(spacing_s > 0)
    budget = ("--respawn-burst", "3", "--respawn-window", "6")
    # The spaced run must outlast five respawns: on a loaded machine (two training jobs beside the test
    # workers) each new planner process took long enough that 300 episodes missed a 110 s run timeout.
    run_timeout_s = PROCESS_TIMEOUT_S if ends else 3 * PROCESS_TIMEOUT_S
    proc, lines = start_bringup(files, domain, 1000 if ends else 300, env, budget, run_timeout_s)
    try:
        wait_for_line(proc, lines, "episode 1:")
        kill_planner_repeatedly(domain, proc, 5, spacing_s)
        status = proc.wait(timeout=run_timeout_s + 30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    text = "".join(lines)
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    if ends:
        assert status == 1 and len(errors) == 1, text[-3000:]
        assert "crash loop: wtp_planner.planner_node exited" in errors[0] and "--respawn-burst 3" in errors[0], errors
    else:
        assert status == 0 and not errors, text[-3000:]
        respawns = [line for line in text.splitlines() if "respawning it (" in line]
        crashes = text[text.find("Traceback") :][:3000] if "Traceback" in text else ""
        assert len(respawns) == 5 and "(3 of 3" not in text, "\n".join(respawns) + "\n" + crashes
    assert not node_processes(domain)


@pytest.mark.ros
def test_a_sigkilled_bringup_leaves_no_node_alive(artefacts):
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50 - 3
    proc, lines = start_bringup(files, domain, 1000, env)
    try:
        wait_for_line(proc, lines, "episode 0:")
        assert len(node_processes(domain)) == 4
        proc.kill()
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.monotonic() + 10
    while node_processes(domain) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not node_processes(domain), "nodes outlived their SIGKILLed supervisor"


@contextmanager
def node_in_domain(domain: int, name: str) -> Iterator[tuple[Any, Any]]:
    """A test node and its executor on ROS domain ``domain`` (a bringup's graph), shut down after."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = Node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def node_parameter_values(domain: int, node_names: list[str]) -> dict[str, list[str]]:
    """Every parameter of the named nodes, as text, read through the standard parameter services."""
    from rcl_interfaces.srv import GetParameters, ListParameters
    from ros_helpers import call

    values: dict[str, list[str]] = {}
    with node_in_domain(domain, "test_parameter_reader") as (node, executor):
        for name in node_names:
            listed = call(
                executor, node.create_client(ListParameters, f"/{name}/list_parameters"), ListParameters.Request()
            )
            names = list(listed.result.names)
            got = call(
                executor,
                node.create_client(GetParameters, f"/{name}/get_parameters"),
                GetParameters.Request(names=names),
            )
            values[name] = [f"{n}={v}" for n, v in zip(names, got.values, strict=True)]
    return values


@pytest.mark.ros
def test_no_parameter_and_no_command_line_of_the_graph_holds_key_material(artefacts, monkeypatch):
    """The key is only in a 0600 file named by an environment variable; the parameter services and
    /proc/<pid>/cmdline of every child show none of it, and the file is gone after the run."""
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50 - 7
    proc, lines = start_bringup(files, domain, 1000, env)
    try:
        wait_for_line(proc, lines, "episode 1:")
        pids = node_processes(domain)
        assert len(pids) == 4
        key_files = set()
        for pid in pids:
            environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
            (entry,) = [e for e in environ if e.startswith(b"WTP_GRAPH_KEY_FILE=")]
            key_files.add(entry.split(b"=", 1)[1].decode())
        (key_file,) = key_files  # one key for the whole graph
        assert (Path(key_file).stat().st_mode & 0o777) == 0o600 and (Path(key_file).parent.stat().st_mode & 0o077) == 0
        key = Path(key_file).read_text().strip()
        assert len(key) == 64
        for pid in [*pids, proc.pid]:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
            assert key not in cmdline and key[:16] not in cmdline and "token" not in cmdline, cmdline
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        values = node_parameter_values(domain, ["wtp_sim", "wtp_planner", "wtp_reactive", "wtp_arbiter"])
        assert all(values.values()), values  # each node answered with its parameters
        text = repr(values)
        assert key not in text and key[:16] not in text and "token" not in text, text
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert not Path(key_file).parent.exists(), "bringup left its key behind"


def kill_simulator_mid_episode(domain: int, proc: subprocess.Popen, after_episode: int) -> None:
    """SIGKILL the simulator while an episode after ``after_episode`` is in progress.

    Killed as soon as the arbiter logs an episode's end, the simulator often dies between two
    episodes: the arbiter then sends the next reset again, the respawned simulator answers it, and no episode
    is lost (a correct outcome, but not the one under test). So this watches ``/wtp/sim/state``,
    stops the simulator (SIGSTOP) at a state past the reset and not terminal, lets the states it had
    already published arrive, and kills it only if the last of them is still mid-episode (else it
    lets it go on and waits for the next such state). The arbiter's next step then goes unanswered."""
    from rclpy.qos import QoSProfile

    from wtp_msgs.msg import WorldState
    from wtp_sim.interface import topics

    def mid_episode(state: WorldState) -> bool:
        return state.episode > after_episode and state.step >= 1 and not (state.terminated or state.truncated)

    states: list[WorldState] = []
    with node_in_domain(domain, "test_state_watcher") as (node, executor):
        node.create_subscription(
            WorldState, topics.STATE.name, states.append, QoSProfile(**topics.STATE.qos.rclpy_kwargs())
        )
        deadline = time.monotonic() + PROCESS_TIMEOUT_S
        while time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
            if not (states and mid_episode(states[-1])):
                continue
            pid = module_pid(domain, NODE_MODULES["sim"])
            os.kill(pid, signal.SIGSTOP)
            settle = time.monotonic() + 0.5
            while time.monotonic() < settle:
                executor.spin_once(timeout_sec=0.05)
            if mid_episode(states[-1]):
                os.kill(pid, signal.SIGKILL)
                return
            os.kill(pid, signal.SIGCONT)
        raise AssertionError(
            f"the simulator was never seen mid-episode ({len(states)} states, last {states[-1] if states else None})"
        )


@pytest.mark.ros
def test_a_killed_simulator_leaves_one_incomplete_episode_outside_the_mean(artefacts):
    domain = 100 - DOMAIN_ID % 50 - 8
    env = ros_environment()
    proc, lines = start_bringup(artefacts("maze"), domain, 12, env, ("--timeout", "2"))
    try:
        kill_simulator_mid_episode(domain, proc, after_episode=1)  # subscribed from the start: runs are short
        assert proc.wait(timeout=PROCESS_TIMEOUT_S) == 0, "".join(lines)[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    text = "".join(lines)
    table = [line for line in text.splitlines() if line.startswith("| ")]
    statuses = [row.split("|")[-2].strip() for row in table[1:-1]]  # below the header, above the mean
    assert len(statuses) == 12 and statuses.count("complete") == 11, "\n".join(table)
    (lost,) = [s for s in statuses if s != "complete"]
    assert lost.startswith("incomplete"), lost
    assert table[-1].startswith("| mean of 11 complete") and "11 complete, 1 incomplete" in table[-1], table[-1]
    assert "refused as forged or replayed: sim 0, planner 0, reactive 0, arbiter 0" in text
