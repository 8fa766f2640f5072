"""Soak the multi-process graph: N episodes through bringup, each node's memory and CPU at warm-up and at the end.

Usage (the ROS environment is needed; a command, not a test)::

    scripts/ros_env.sh .venv/bin/python benchmarks/soak_ros.py --env maze --episodes 1000 [--record]
        [--artefacts results] [--warm-up 50]

It starts ``python -m wtp_meta.bringup --mode processes`` on a private ROS domain, follows its
"episode N:" lines, and samples the resident set size (``VmRSS``) of every node process of that
domain: once ``--warm-up`` episodes have finished and at the last episode. It prints per node the
RSS at warm-up, at the end and the growth, the CPU time it used per meta-step after warm-up (user +
system, all its threads), the episodes per minute after warm-up, and, with
``--record``, checks every bag with the replay checker (returns recomputed from the bags). A node
that grows more than ``--limit-mb`` after warm-up makes the exit status 1.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from wtp_meta.bringup.processes import NODE_MODULES, node_processes

ROOT = Path(__file__).resolve().parents[1]
EPISODE_LINE = re.compile(r"episode \d+: task \d+, return.*options \[([\d, ]*)\]")
"""The arbiter's log line at the end of every episode (its option counts add up to the meta-steps)."""
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def node_pids(domain: int) -> dict[str, int]:
    """Role -> pid of this project's node processes running in ``domain``."""
    return {role: pid for pid, role in node_processes(domain).items()}


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of a process so far (all its threads)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="maze")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--warm-up", type=int, default=50, help="episodes before the first memory sample")
    parser.add_argument("--artefacts", type=Path, default=None, help="results folder (default: untrained models)")
    parser.add_argument("--record", action="store_true", help="record every episode and check the bags at the end")
    parser.add_argument("--limit-mb", type=float, default=5.0, help="largest acceptable growth after warm-up")
    args = parser.parse_args(argv)
    if not 0 < args.warm_up < args.episodes:
        parser.error("--warm-up must be between 0 and --episodes")
    domain = 60 + os.getpid() % 40  # away from the tests (1-100 by pid) as far as the valid range allows
    work = Path(tempfile.mkdtemp(prefix="wtp_soak_"))
    command = [sys.executable, "-m", "wtp_meta.bringup", "--env", args.env, "--episodes", str(args.episodes)]
    command += ["--mode", "processes", "--domain-id", str(domain), "--log-level", "info"]  # info: the episode lines
    command += ["--run-timeout", str(max(600, 3 * args.episodes))]
    if args.artefacts is not None:
        command += ["--artefacts", str(args.artefacts)]
    else:
        from wtp_meta.bringup.artefacts import untrained_artefacts

        files = untrained_artefacts(work, args.env, seed=3)
        command += ["--ensemble", str(files.ensemble), "--meta-policy", str(files.meta_policy)]
    bags = work / "bags"
    if args.record:
        command += ["--record-dir", str(bags)]
    print(f"soak: {' '.join(command[1:])}", flush=True)
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    done = {"episodes": 0, "meta_steps": 0}
    output: list[str] = []

    def follow() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            output.append(line)
            match = EPISODE_LINE.search(line)
            if match:
                done["meta_steps"] += sum(int(c) for c in match.group(1).split(",") if c.strip())
                done["episodes"] += 1

    reader = threading.Thread(target=follow, daemon=True)
    reader.start()
    warm: dict[str, float | None] = {}
    last: dict[str, float | None] = {}
    warm_cpu: dict[str, float | None] = {}
    last_cpu: dict[str, float | None] = {}
    warm_time = 0.0
    warm_meta_steps = last_meta_steps = 0
    try:
        while proc.poll() is None:
            pids = node_pids(domain)
            if not warm and done["episodes"] >= args.warm_up and pids:
                warm = {role: rss_mb(pid) for role, pid in pids.items()}
                warm_cpu = {role: cpu_s(pid) for role, pid in pids.items()}
                warm_time = time.monotonic()
                warm_episodes, warm_meta_steps = done["episodes"], done["meta_steps"]
            for role, pid in pids.items():  # the last sample of each node while it ran
                value, cpu = rss_mb(pid), cpu_s(pid)
                if value is not None and done["episodes"] < args.episodes:
                    last[role], last_cpu[role] = value, cpu
                    last_meta_steps = done["meta_steps"]
            time.sleep(0.5)
    except KeyboardInterrupt:
        proc.terminate()
    proc.wait()
    reader.join(timeout=10)
    end_time = time.monotonic()
    if proc.returncode != 0:
        print("".join(output[-40:]))
        print(f"soak: bringup exited with status {proc.returncode}")
        return 1
    print(f"\n{done['episodes']} episodes of {args.env}; memory (VmRSS, MB) and CPU per node:\n")
    print("| node | after warm-up | end | growth | CPU ms per meta-step after warm-up |")
    print("|---|---|---|---|---|")
    meta_steps = last_meta_steps - warm_meta_steps if warm else 0
    worst = 0.0
    for role in NODE_MODULES:
        a, b = warm.get(role), last.get(role)
        growth = (b - a) if a is not None and b is not None else float("nan")
        worst = max(worst, growth if growth == growth else 0.0)
        c0, c1 = warm_cpu.get(role), last_cpu.get(role)
        cpu = 1e3 * (c1 - c0) / meta_steps if c0 is not None and c1 is not None and meta_steps > 0 else float("nan")
        print(
            f"| {role} | {a if a is not None else float('nan'):.1f} | {b if b is not None else float('nan'):.1f} | "
            f"{growth:+.1f} | {cpu:.3f} |"
        )
    if warm:
        rate = 60.0 * (done["episodes"] - warm_episodes) / max(end_time - warm_time, 1e-9)
        print(f"\nepisodes per minute after warm-up: {rate:.1f}")
        timed = done["meta_steps"] - warm_meta_steps
        if timed > 0:
            print(f"wall time per meta-step after warm-up: {1e3 * (end_time - warm_time) / timed:.3f} ms")
    status = 0 if worst <= args.limit_mb else 1
    print(
        f"largest growth after warm-up: {worst:+.1f} MB (limit {args.limit_mb} MB): {'ok' if status == 0 else 'TOO MUCH'}"
    )
    if args.record:
        check = subprocess.run([sys.executable, "-m", "wtp_meta.replay", str(bags)], capture_output=True, text=True)
        print(check.stdout.strip().splitlines()[-1] if check.stdout.strip() else check.stderr.strip()[-500:])
        status = status or check.returncode
    return status


if __name__ == "__main__":
    sys.exit(main())
