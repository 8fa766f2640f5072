"""Fixtures of the ROS 2 tests: tiny artefacts, a fresh rclpy context per test, a private domain.

ROS test modules are marked ``ros`` and skip themselves (``pytest.importorskip`` plus the
``ros_ready`` fixture) with the reason when rclpy or the built ``wtp_msgs`` cannot be used,
e.g. outside ``scripts/ros_env.sh``. Tests that need no ROS (layering, the arbiter logic,
bringup's helpers) never skip.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

DOMAIN_ID = 1 + os.getpid() % 100
"""One ROS domain per test run (other runs on this machine use other pids)."""
WAIT_S = 10.0
"""Upper bound of any single wait in these tests."""
GRAPH_TIMEOUT_S = 60.0
"""Upper bound of one in-process graph run."""
POLICY_SEED = 3
"""Seed of the untrained test artefacts: its PPO policy uses reactive and planning options."""


@pytest.fixture(scope="session")
def artefacts(tmp_path_factory):
    """Untrained but fixed model files per env (``bringup.untrained_artefacts``), made once."""
    from wtp_meta.bringup.artefacts import untrained_artefacts

    folder: Path = tmp_path_factory.mktemp("artefacts")
    cache: dict = {}

    def get(env: str):
        if env not in cache:
            cache[env] = untrained_artefacts(folder, env, seed=POLICY_SEED)
        return cache[env]

    return get


@pytest.fixture(scope="session")
def ros_ready():
    """Skip unless wtp_msgs' typesupport loads (it needs LD_LIBRARY_PATH from ``setup.sh`` at start-up)."""
    try:
        from rclpy.serialization import serialize_message

        from wtp_msgs.msg import WorldState

        serialize_message(WorldState())
    except Exception as exc:
        pytest.skip(f"ROS 2 workspace not usable ({type(exc).__name__}: {exc}): run via scripts/ros_env.sh")


@pytest.fixture
def ros_context(ros_ready):
    """A fresh, initialised rclpy context on the test run's domain; shut down afterwards."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def graph_key(tmp_path, monkeypatch, ros_ready):
    """This test's run key: a 0600 file named in WTP_GRAPH_KEY_FILE (nodes made now read it), and an
    Authenticator with it (the test signing as the run's own sender would)."""
    from wtp_sim.interface import auth

    path = auth.create_key_file(tmp_path)
    monkeypatch.setenv(auth.KEY_FILE_ENV, str(path))
    return auth.Authenticator(auth.read_key_file(path))


@pytest.fixture
def stranger(ros_ready):
    """An Authenticator with a guessed key: what an intruder who does not have the run's key can sign."""
    from wtp_sim.interface import auth

    return auth.Authenticator(os.urandom(auth.KEY_BYTES))
