"""benchmarks/task_lengths.py: the planner's solution lengths from the task starts (Maze: every start solved)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import task_lengths  # noqa: E402


def test_every_maze_start_is_solved_within_the_step_limit(capsys):
    lengths, tried = task_lengths.task_lengths("maze", 200_000)
    assert tried == 100 and len(lengths) == tried and 1 <= min(lengths) <= max(lengths) <= 100
    assert task_lengths.main(["--envs", "maze"]) == 0
    assert "| maze | 100 of 100 |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        task_lengths.main(["--envs", "mars"])
