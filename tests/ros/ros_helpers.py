"""Helpers of the ROS 2 tests: the offline reference episode, bounded spinning and service calls.

Nothing here imports ROS: the executors and clients come from the callers.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from wtp_meta.arbiter import episode_seed
from wtp_meta.mdp import MetaConfig, MetaEnv
from wtp_sim import EnvConfig, make_env
from wtp_sim.interface.records import Action, EpisodeRecord


def offline_episode(
    env_name: str,
    ensemble,
    policy,
    task: int | None,
    seed: int,
    config: MetaConfig,
    dynamics: str = "static",
    records: list | None = None,
) -> tuple[list[Action], EpisodeRecord, list[int]]:
    """Episode 0 of a run with seed ``seed`` through the gym bridge (deterministic options).

    Returns the world actions, the episode record and the options. The env seed is
    ``episode_seed(seed, 0)``, the one the arbiter uses for its first episode. ``records``, if
    given, gets every decision record.
    """
    meta = MetaEnv(make_env(env_name, EnvConfig(dynamics=dynamics)), ensemble, config)
    options = {"episode": 0} if task is None else {"episode": 0, "task": task}
    obs, _ = meta.reset(seed=episode_seed(seed, 0), options=options)
    actions: list[Action] = []
    chosen = []
    while True:
        option = int(policy.predict(obs, deterministic=True)[0])
        obs, _, terminated, truncated, info = meta.step(option)
        chosen.append(option)
        actions += list(info["decision"].actions)
        if records is not None:
            records.append(info["decision"])
        if terminated or truncated:
            return actions, info["episode_summary"], chosen


def spin_until(executor, condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Spin ``executor`` until ``condition()`` holds or ``timeout_s`` passes; returns ``condition()``."""
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return condition()


# How long a test waits for a service or action server to read ready. Under load Fast DDS's readiness
# check can read false for over 10 s although the server is up (a lifecycle test saw it once, the plan
# action's fixture once with the machine 2x oversubscribed), and the bound costs nothing when the server is
# found at once.
DISCOVERY_S = 30.0


def call(executor, client, request, timeout_s: float = 10.0, discovery_s: float = DISCOVERY_S):
    """One service call, spun on ``executor`` (test code, never inside a callback); ``discovery_s``: DISCOVERY_S."""
    assert spin_until(executor, client.service_is_ready, discovery_s), f"service {client.srv_name} not available"
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=timeout_s)
    assert future.done(), f"no answer from {client.srv_name} within {timeout_s} s"
    return future.result()
