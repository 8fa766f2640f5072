"""Supervising the graph's nodes as child processes (what a launch file with ``respawn`` does).

Each node runs as ``python -m <module> --ros-args ...`` (the venv's interpreter, this process's
environment). The children:

* start in their own session, so a Ctrl-C at the terminal reaches only the supervisor, which
  then stops each child once (SIGINT, then SIGTERM, then SIGKILL after a grace period);
* die with the supervisor: each asks the kernel for SIGKILL when its parent dies
  (``prctl(PR_SET_PDEATHSIG)``), so even a SIGKILLed supervisor leaves no node behind;
* are respawned when one of the serving nodes (sim, planner, reactive) exits while the run goes
  on, with a log line each time (the arbiter falls back or ends the open episode incomplete
  meanwhile), within a restart budget per time window, as systemd's ``StartLimitBurst`` /
  ``StartLimitIntervalSec``: a node may be respawned ``respawn_burst`` times within any
  ``respawn_window`` seconds. A node that crashes once an hour never ends a long run; a crash
  loop (more restarts than that within the window) ends it with one line;
* never share a temporary file with the supervisor: the arbiter's episode records come back
  through a pipe;
* are managed: sim, planner and reactive start with ``autostart:=false`` and bringup's lifecycle
  manager (:mod:`wtp_meta.bringup.lifecycle_node`) configures and activates each through its
  lifecycle services, a respawned one again.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger("wtp_meta.bringup")

MANAGED_NODES: dict[str, str] = {"sim": "wtp_sim", "planner": "wtp_planner", "reactive": "wtp_reactive"}
"""Role -> ROS node name of the managed (lifecycle) nodes; the arbiter is a plain node that runs its episodes."""

NODE_MODULES: dict[str, str] = {
    "sim": "wtp_sim.sim_node",
    "planner": "wtp_planner.planner_node",
    "reactive": "wtp_reactive.reactive_node",
    "arbiter": "wtp_meta.arbiter_node",
}
"""Role -> module run as ``python -m MODULE --ros-args ...``, in start order (the arbiter last)."""
STOP_GRACE_S = 5.0
"""How long a child gets to exit after SIGINT (then SIGTERM) before it is killed."""
_PR_SET_PDEATHSIG = 1


class GraphError(RuntimeError):
    """The graph failed (a node could not be kept running, the arbiter failed, a timeout)."""


def die_with_parent() -> None:  # runs in the child between fork and exec
    # SIGKILL, not SIGTERM: a supervisor that died without stopping its children has nobody left
    # to report to, and a node blocked in rcl when the signal arrives (its Python handler cannot
    # run) once outlived a SIGTERM here. Bags are written atomically: a killed node loses only the
    # open episode's.
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def node_processes(domain_id: int) -> dict[int, str]:
    """Pid -> role of this project's node processes running on ROS domain ``domain_id`` (read from /proc)."""
    found: dict[int, str] = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmdline = (proc / "cmdline").read_bytes().decode(errors="replace")
            environ = (proc / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"ROS_DOMAIN_ID={domain_id}".encode() not in environ:
            continue
        for role, module in NODE_MODULES.items():
            if f"-m {module} " in f"{cmdline.replace(chr(0), ' ')} ":
                found[int(proc.name)] = role
    return found


def ros_args(parameters: Mapping[str, Any]) -> list[str]:
    """``--ros-args -p name:=value ...`` for a child process (empty strings and lists are left out)."""
    out = ["--ros-args"]
    for name, value in parameters.items():
        if value == "" or value == [] or value == ():
            continue
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (list, tuple)):
            text = "[" + ", ".join(map(str, value)) + "]"
        else:
            text = str(value)
        out += ["-p", f"{name}:={text}"]
    return out


@dataclass
class Supervisor:
    """Starts, watches, respawns and stops the node processes of one run (module docstring)."""

    parameters: Mapping[str, Mapping[str, Any]]
    log_level: str = "info"
    respawn_burst: int = 3
    respawn_window: float = 60.0
    children: dict[str, subprocess.Popen] = field(default_factory=dict)
    respawns: dict[str, list[float]] = field(default_factory=dict)
    """Per node, the monotonic times of its respawns."""
    manager: Any = None
    """The lifecycle manager (``wtp_meta.bringup.lifecycle_node.LifecycleManager``) of the managed nodes."""

    def spawn(self, role: str, extra: Mapping[str, Any] | None = None, pass_fds: Sequence[int] = ()) -> None:
        managed = role in MANAGED_NODES and self.manager is not None
        parameters = {**self.parameters[role], **(extra or {}), **({"autostart": False} if managed else {})}
        command = [sys.executable, "-m", NODE_MODULES[role], *ros_args(parameters), "--log-level", self.log_level]
        self.children[role] = subprocess.Popen(
            command, env=dict(os.environ), start_new_session=True, preexec_fn=die_with_parent, pass_fds=tuple(pass_fds)
        )
        if managed:
            self.manager.manage(MANAGED_NODES[role])

    def watch(self) -> None:
        """Advance the managed nodes' transitions; respawn a serving node that exited, within the budget;
        GraphError for a crash loop or a transition that failed."""
        if self.manager is not None:
            self.manager.spin_once()
            if self.manager.failures:
                raise GraphError(f"a managed node did not come up: {self.manager.failures[0]}")
        for role, child in list(self.children.items()):
            if role == "arbiter" or child.poll() is None:
                continue
            now = time.monotonic()
            recent = [t for t in self.respawns.get(role, []) if now - t < self.respawn_window]
            if len(recent) >= self.respawn_burst:
                raise GraphError(
                    f"crash loop: {NODE_MODULES[role]} exited with status {child.returncode} after {len(recent)} "
                    f"respawn(s) within {self.respawn_window:g} s (--respawn-burst {self.respawn_burst} "
                    f"--respawn-window {self.respawn_window:g})"
                )
            self.respawns[role] = [*recent, now]
            log.warning(
                "%s exited with status %s: respawning it (%d of %d within %g s)",
                NODE_MODULES[role],
                child.returncode,
                len(recent) + 1,
                self.respawn_burst,
                self.respawn_window,
            )
            self.spawn(role)

    def stop(self) -> None:
        """SIGINT every child still running, then SIGTERM, then SIGKILL the stragglers."""
        running = [c for c in self.children.values() if c.poll() is None]
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            for child in running:
                if child.poll() is None:
                    child.send_signal(sig)
            deadline = time.monotonic() + STOP_GRACE_S
            for child in running:
                try:
                    child.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
            running = [c for c in running if c.poll() is None]
            if not running:
                return


def run_processes(
    parameters: Mapping[str, Mapping[str, Any]],
    timeout_s: float | None = None,
    log_level: str = "info",
    respawn_burst: int = 3,
    respawn_window: float = 60.0,
) -> dict[str, Any]:
    """Each node in its own child process (module docstring); returns the arbiter's run
    (``ArbiterRun.to_dict()``: the episode records, the refused and ignored message counts)."""
    from wtp_meta.bringup.lifecycle_node import LifecycleManager

    manager = LifecycleManager()
    supervisor = Supervisor(parameters, log_level, respawn_burst, respawn_window, manager=manager)
    read_end, write_end = os.pipe()
    try:
        for role in NODE_MODULES:
            if role == "arbiter":
                supervisor.spawn(role, {"summary_path": f"/dev/fd/{write_end}"}, pass_fds=(write_end,))
            elif role in parameters:
                supervisor.spawn(role)
        os.close(write_end)
        write_end = -1
        chunks: list[bytes] = []
        pipe = os.fdopen(read_end, "rb")
        read_end = -1
        reader = threading.Thread(target=lambda: chunks.append(pipe.read()), daemon=True)  # never blocks the arbiter
        reader.start()
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        arbiter = supervisor.children["arbiter"]
        while arbiter.poll() is None:
            supervisor.watch()
            if deadline is not None and time.monotonic() > deadline:
                raise GraphError(f"the episodes did not finish within {timeout_s:g} s")
            time.sleep(0.05)
        reader.join(timeout=STOP_GRACE_S)
        pipe.close()
        data = b"".join(chunks)
        if arbiter.returncode != 0 or not data:
            raise GraphError(f"arbiter_node exited with status {arbiter.returncode}")
        return json.loads(data)
    finally:
        supervisor.stop()
        manager.close()
        for fd in (read_end, write_end):
            if fd >= 0:
                os.close(fd)
