"""A/B of a benchmark: the same command on the code of a git ref ("before") and on the working tree ("after").

Usage::

    .venv/bin/python benchmarks/ab.py --ref REF [--rounds 1] -- COMMAND...
    scripts/ros_env.sh .venv/bin/python benchmarks/ab.py --ref REF -- .venv/bin/python benchmarks/bench_ros.py ...

The command runs a script from the working tree (so the benchmark script is the current one; not
``python -c``/``-m``, which put the working directory first on ``sys.path``); for
"before", the Python packages (``training`` and ``ros_ws/src/<pkg>``) come from a temporary
``git worktree`` of REF, put first on ``PYTHONPATH`` (after the ROS environment's own entries
when run under ``scripts/ros_env.sh``, which this script must then itself be run under, so the
child processes of bringup inherit it). The generated ROS messages are the working tree's build:
a REF whose ``wtp_msgs`` differ is refused. ``--rounds N`` alternates before/after N times. Each
output is printed under a heading; the worktree is removed at the end.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("wtp_sim", "wtp_planner", "wtp_reactive", "wtp_meta")
"""The pure-Python packages of ros_ws/src (wtp_msgs is generated code: taken from the build)."""


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ref", required=True, help="the git ref whose code is 'before' (e.g. HEAD~1)")
    parser.add_argument("--rounds", type=int, default=1, help="before/after pairs, alternating")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- then the benchmark command")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command or args.rounds < 1:
        parser.error("give a command after -- and --rounds >= 1")
    try:
        commit = git("rev-parse", "--verify", f"{args.ref}^{{commit}}").strip()
    except subprocess.CalledProcessError:
        parser.error(f"--ref {args.ref!r} is not a commit of this repository")
    if git("diff", "--name-only", commit, "--", "ros_ws/src/wtp_msgs").strip():
        parser.error(f"{args.ref} has other wtp_msgs definitions than the working tree: the build cannot serve both")
    with tempfile.TemporaryDirectory(prefix="wtp_ab_") as folder:
        tree = Path(folder) / "before"
        git("worktree", "add", "--detach", str(tree), commit)
        try:
            before = [str(tree), *(str(tree / "ros_ws" / "src" / pkg) for pkg in PACKAGES)]
            ways = {
                f"before ({args.ref} = {commit[:7]})": os.pathsep.join([*before, os.environ.get("PYTHONPATH", "")]),
                "after (working tree)": os.environ.get("PYTHONPATH", ""),
            }
            for round_ in range(args.rounds):
                for label, path in ways.items():
                    print(f"\n## {label}, round {round_ + 1}\n", flush=True)
                    status = subprocess.run(command, cwd=ROOT, env={**os.environ, "PYTHONPATH": path}).returncode
                    if status != 0:
                        print(f"error: the command exited with {status} ({label})", file=sys.stderr)
                        return status
        finally:
            git("worktree", "remove", "--force", str(tree))
    return 0


if __name__ == "__main__":
    sys.exit(main())
