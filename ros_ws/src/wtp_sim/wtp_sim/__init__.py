"""wtp_sim: the environment suite, its seeded task sets and exact world models (no ROS imports).

Environments are registered once, in :data:`REGISTRY` (short name -> entry point and gymnasium
id); everything else about an env (plan horizons, time limit, PPO budget, title, distance scale,
cameras, drawing) is a class attribute or method of the env class, found through
:func:`env_class`. Entry points are strings, so an environment's heavy dependencies (minigrid,
mujoco) load only when it is used. ``docs/adding_an_env.md`` walks through adding one.

Besides the environments, ``wtp_sim`` is the root of the project's dependency order and holds
the graph's ROS-free interface in :mod:`wtp_sim.interface` (records, topics, message fields,
options and parameters, authentication, signal handling).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import gymnasium as gym

from wtp_sim.base import TaskEnv
from wtp_sim.env_config import DYNAMICS, PLANNER_MODELS, EnvConfig, EnvConfigError
from wtp_sim.planning_problem import PlanningProblem


@dataclass(frozen=True)
class EnvEntry:
    """One environment of the suite: where its class lives and its gymnasium id."""

    entry_point: str
    """``module:Class``."""
    gym_id: str
    """Registered with ``gymnasium.register`` (``gymnasium.make(gym_id)`` builds the env)."""


REGISTRY: dict[str, EnvEntry] = {
    "boxpush": EnvEntry("wtp_sim.boxpush:BoxPushEnv", "wtp/BoxPush-v0"),
    "doorkey": EnvEntry("wtp_sim.doorkey:DoorKeyEnv", "wtp/DoorKey-v0"),
    "fetch": EnvEntry("wtp_sim.fetch:FetchEnv", "wtp/Fetch-v0"),
    "maze": EnvEntry("wtp_sim.maze:MazeEnv", "wtp/Maze-v0"),
    "navigation": EnvEntry("wtp_sim.navigation:NavigationEnv", "wtp/Navigation-v0"),
}
"""Short name -> entry of every environment of the suite (the one place an env is registered)."""


class UnknownEnvError(ValueError):
    """An environment name that is not part of the suite."""


def env_names() -> list[str]:
    """The valid environment names, sorted."""
    return sorted(REGISTRY)


def check_env_name(name: str) -> str:
    """Return ``name`` if it is a valid environment name, else raise UnknownEnvError."""
    if name not in REGISTRY:
        raise UnknownEnvError(f"unknown env {name!r}; valid envs: {', '.join(env_names())}")
    return name


def env_class(name: str) -> type[TaskEnv]:
    """The environment class registered under ``name``."""
    module, _, cls = REGISTRY[check_env_name(name)].entry_point.partition(":")
    return getattr(importlib.import_module(module), cls)


def make_env(name: str, config: EnvConfig | None = None, render_mode: str | None = None) -> TaskEnv:
    """Build the environment ``name`` with ``config`` (defaults: :class:`EnvConfig`)."""
    return env_class(name)(config, render_mode=render_mode)


for _entry in REGISTRY.values():
    if _entry.gym_id not in gym.registry:
        gym.register(id=_entry.gym_id, entry_point=_entry.entry_point)

__all__ = [
    "DYNAMICS",
    "PLANNER_MODELS",
    "REGISTRY",
    "EnvConfig",
    "EnvConfigError",
    "EnvEntry",
    "PlanningProblem",
    "TaskEnv",
    "UnknownEnvError",
    "check_env_name",
    "env_class",
    "env_names",
    "make_env",
]
