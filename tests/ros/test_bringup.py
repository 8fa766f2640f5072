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
from pathlib import Path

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
def test_ctrl_c_stops_every_child(artefacts):
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50 - 1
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
        proc.send_signal(signal.SIGINT)
        try:
            status = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            alive = node_processes(domain)
            raise AssertionError(
                f"bringup still running 60 s after Ctrl-C; nodes alive: {alive}; its output ends:\n"
                + "".join(lines)[-3000:]
            ) from None
        assert status == 130, "".join(lines)[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    reader.join(timeout=10)
    assert not node_processes(domain), "bringup left node processes behind after Ctrl-C"
    text = "".join(lines)
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-3000:]
    assert "[FATAL]" not in text and "context is invalid" not in text, text[-3000:]  # no callback cut off mid-way


def start_bringup(
    files, domain: int, episodes: int, env: dict[str, str], extra: tuple[str, ...] = ()
) -> tuple[subprocess.Popen, list[str]]:
    command = [sys.executable, "-m", "wtp_meta.bringup", "--env", "maze", "--episodes", str(episodes)]
    command += ["--mode", "processes", "--ensemble", str(files.ensemble), "--meta-policy", str(files.meta_policy)]
    command += ["--domain-id", str(domain), "--run-timeout", "110", *extra]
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


@pytest.mark.ros
def test_a_killed_planner_is_respawned_the_run_completes_and_plans_again(artefacts):
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50 - 2
    proc, lines = start_bringup(files, domain, 25, env)
    try:
        wait_for_line(proc, lines, "episode 1:")
        os.kill(module_pid(domain, NODE_MODULES["planner"]), signal.SIGKILL)
        assert proc.wait(timeout=PROCESS_TIMEOUT_S) == 0, "".join(lines)[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    text = "".join(lines)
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
@pytest.mark.parametrize("spacing_s, ends", [(0.0, True), (2.5, False)], ids=["crash-loop", "spaced-kills"])
def test_the_respawn_budget_is_per_window(artefacts, spacing_s, ends):
    """Burst 2 in a 2 s window: three kills in quick succession are a crash loop that ends the run in
    one line; three kills 2.5 s apart are three separate failures, and the run finishes."""
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50 - 5 - int(spacing_s > 0)
    budget = ("--respawn-burst", "2", "--respawn-window", "2")
    proc, lines = start_bringup(files, domain, 400 if ends else 300, env, budget)
    try:
        wait_for_line(proc, lines, "episode 1:")
        kill_planner_repeatedly(domain, proc, 3, spacing_s)
        status = proc.wait(timeout=PROCESS_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    text = "".join(lines)
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    if ends:
        assert status == 1 and len(errors) == 1, text[-3000:]
        assert "crash loop: wtp_planner.planner_node exited" in errors[0] and "--respawn-burst 2" in errors[0], errors
    else:
        assert status == 0 and not errors, text[-3000:]
        assert text.count("respawning it (1 of 2 within 2 s)") == 3, text[-3000:]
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
