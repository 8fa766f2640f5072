"""``bringup``: model files checked before any node starts, the multi-process graph, Ctrl-C cleanup.

The checks of bad input need no ROS; the process tests run the real command (under
``scripts/ros_env.sh``) with a timeout on every wait.
"""

from __future__ import annotations

import argparse
import json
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

from wtp_meta import bringup
from wtp_meta.arbiter import load_meta_policy
from wtp_meta.meta_env import MetaConfig
from wtp_reactive import load_ensemble

ROOT = Path(__file__).resolve().parents[2]
PROCESS_TIMEOUT_S = 120.0
NODE_MODULES = tuple(bringup.NODE_MODULES.values())


@pytest.fixture
def no_graph(monkeypatch):
    """Fail the test if bringup starts any node, in either mode."""
    started = []
    monkeypatch.setattr(bringup, "_spawn", lambda *a, **k: started.append(a) or pytest.fail("a node was started"))
    monkeypatch.setattr(bringup, "run_composed_here", lambda *a, **k: pytest.fail("the composed graph was started"))
    return started


@pytest.mark.parametrize("mode", ["processes", "composed"])
def test_missing_ensemble_stops_bringup_before_any_node(artefacts, no_graph, capsys, tmp_path, mode):
    files = artefacts("maze")
    missing = tmp_path / "nothing.pt"
    argv = ["--env", "maze", "--ensemble", str(missing), "--meta-policy", str(files.meta_policy), "--mode", mode]
    assert bringup.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: reactive ensemble file not found: {missing}"]
    assert not no_graph


def test_corrupt_or_mismatched_models_stop_bringup(artefacts, no_graph, capsys, tmp_path):
    corrupt = tmp_path / "meta_policy.zip"
    corrupt.write_bytes(b"PK not really")
    argv = ["--env", "maze", "--ensemble", str(artefacts("maze").ensemble), "--meta-policy", str(corrupt)]
    assert bringup.main(argv) == 2
    assert "corrupt or unreadable" in capsys.readouterr().err
    # A boxpush ensemble does not fit maze observations.
    argv = ["--env", "maze", "--ensemble", str(artefacts("boxpush").ensemble), "--meta-policy", str(corrupt)]
    assert bringup.main(argv) == 2
    assert "but maze has (3, 11, 11)" in capsys.readouterr().err
    assert bringup.main(["--env", "maze", "--artefacts", str(tmp_path / "empty")]) == 2
    assert "no default-config run of maze" in capsys.readouterr().err


def test_the_command_exits_2_with_one_line(tmp_path):
    command = [sys.executable, "-m", "wtp_meta.bringup", "--env", "maze", "--ensemble", str(tmp_path / "x.pt")]
    command += ["--meta-policy", str(tmp_path / "y.zip")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S, cwd=ROOT)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"error: reactive ensemble file not found: {tmp_path / 'x.pt'}"]


def test_default_run_is_found_in_a_results_folder(tmp_path):
    def make_run(tag: str, **config):
        folder = tmp_path / "maze" / "runs" / tag / "seed_0"
        folder.mkdir(parents=True)
        full = {**bringup.DEFAULT_RUN, "horizons": [2, 4, 6], "planning_cost": "alpha", "timesteps": 100, **config}
        (folder / "config.json").write_text(json.dumps({"config": full, "seed": 0, "ensemble": f"ens_{tag}"}))
        return folder

    make_run("small", timesteps=100)
    big = make_run("big", timesteps=4096)
    make_run("noisy", noise=0.1, timesteps=10**6)
    make_run("latency", planning_cost="latency", control_period=0.05)
    found = bringup.find_default_run(tmp_path, "maze")
    assert found.meta_policy == big / "meta_policy.zip"
    assert found.ensemble == tmp_path / "maze" / "ensembles" / "ens_big.pt"
    assert bringup.find_default_run(tmp_path, "maze", "latency").meta_policy.parent.parent.name == "latency"
    assert bringup.find_default_run(tmp_path, "boxpush") is None


def test_ros_arguments_and_table_formatting():
    args = bringup.ros_args({"env": "maze", "alpha": 0.5, "horizons": [2, 4, 6], "on": True, "record_dir": ""})
    assert args == ["--ros-args", "-p", "env:=maze", "-p", "alpha:=0.5", "-p", "horizons:=[2, 4, 6]", "-p", "on:=true"]
    episode = {
        "episode": 0,
        "task": 3,
        "episode_return": -12.5,
        "steps": 10,
        "success": True,
        "option_counts": {"reactive": 4, "short": 1, "medium": 0, "long": 1},
        "fallbacks": 0,
    }
    table = bringup.summary_table([episode, {**episode, "episode": 1, "episode_return": -20.5, "success": False}])
    assert "| 0 | 3 | -12.50 | 10 | yes | 4 | 1 | 0 | 1 | 0 |" in table
    assert "| mean |  | -16.50 | 10.0 | 50% |" in table


# -- the real command, several processes ------------------------------------------------------------


def ros_environment() -> dict[str, str]:
    pytest.importorskip("rclpy", reason="rclpy is not importable: run via scripts/ros_env.sh")
    pytest.importorskip("wtp_msgs.msg", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")
    return dict(os.environ)


def node_processes(domain_id: int) -> list[int]:
    """Pids of node processes (of this project) running in ``domain_id``."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
            environ = (proc / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(m in cmdline for m in NODE_MODULES) and f"ROS_DOMAIN_ID={domain_id}".encode() in environ:
            pids.append(int(proc.name))
    return pids


@pytest.mark.ros
def test_processes_mode_runs_an_episode_like_the_gym_bridge(artefacts, tmp_path):
    env = ros_environment()
    files = artefacts("maze")
    domain = 100 - DOMAIN_ID % 50  # not the in-process tests' domain
    command = [sys.executable, "-m", "wtp_meta.bringup", "--env", "maze", "--episodes", "1", "--mode", "processes"]
    command += ["--ensemble", str(files.ensemble), "--meta-policy", str(files.meta_policy), "--task", "1"]
    command += ["--seed", "6", "--domain-id", str(domain), "--log-level", "warn", "--timeout", "90"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S, env=env, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-2000:]
    ensemble, _ = load_ensemble(files.ensemble)
    policy = load_meta_policy(files.meta_policy)
    _, summary, _ = offline_episode("maze", ensemble, policy, 1, 6, MetaConfig.for_env("maze"))
    row = f"| 0 | 1 | {summary['return']:.2f} | {summary['steps']} | {'yes' if summary['success'] else 'no'} |"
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
    command += ["--domain-id", str(domain), "--timeout", "90"]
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
        assert proc.wait(timeout=30) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    reader.join(timeout=10)
    assert not node_processes(domain), "bringup left node processes behind after Ctrl-C"


def test_bringup_arguments_parse():
    args = bringup.build_parser().parse_args(["--env", "maze"])
    assert isinstance(args, argparse.Namespace) and args.mode == "processes" and args.episodes == 5
