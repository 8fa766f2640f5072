"""Shared pytest settings: one torch thread (as in training), and no test may hang."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

torch.set_num_threads(1)


def pytest_collection_modifyitems(config, items) -> None:
    """Groups for ``pytest -n N --dist loadgroup`` (the default test run, Makefile ``test``).

    Every ROS test is in one group, so they run one after another in one worker, as in a serial
    run: their graphs' domains (``tests/ros/conftest.py``: one per run, bringup's derived from it)
    never overlap in time. Every other test is grouped by its file, so a module-scoped fixture
    (a tiny trained run, an env model) is made once, not once per worker. Without ``-n`` the groups
    change nothing.
    """
    for item in items:
        ros = item.get_closest_marker("ros") is not None or "tests/ros/" in item.nodeid
        item.add_marker(pytest.mark.xdist_group("ros" if ros else item.nodeid.split("::")[0]))
