"""benchmarks/bench_auth.py runs and prints a figure per env (the figures themselves are not asserted)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros
pytest.importorskip("wtp_msgs.msg", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import bench_auth  # noqa: E402


def test_bench_auth_prints_a_cost_per_meta_step(capsys):
    assert bench_auth.main(["--envs", "maze,navigation", "--number", "3"]) == 0
    rows = [
        line for line in capsys.readouterr().out.splitlines() if line.startswith("| maze") or line.startswith("| nav")
    ]
    assert len(rows) == 2 and all(float(row.split("|")[2]) > 0 for row in rows)
    with pytest.raises(SystemExit):
        bench_auth.main(["--envs", "mars"])


def test_bench_auth_times_the_macs_inside_the_graph_and_puts_everything_back(capfd):
    import os

    from wtp_sim.interface import auth

    before = (dict(os.environ), dict(vars(auth.Authenticator)))
    assert (
        bench_auth.main(["--envs", "maze", "--number", "2", "--in-graph", "maze", "--episodes", "1", "--runs", "1"])
        == 0
    )
    out = capfd.readouterr().out
    rows = [line.split("|") for line in out.splitlines() if line.startswith("| sign |") or line.startswith("| check |")]
    assert {row[2].strip() for row in rows} >= {"StepSim_Request", "StepSim_Response", "Observation", "ReactiveAction"}
    assert "MACs per meta-step in the graph: median" in out
    assert (dict(os.environ), dict(vars(auth.Authenticator))) == before
