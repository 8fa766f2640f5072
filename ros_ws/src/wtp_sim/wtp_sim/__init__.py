"""wtp_sim: the environment suite, its seeded task sets and exact world models (no ROS imports).

Environments are looked up by their short name (``boxpush``, ``doorkey``, ``maze``, ...) with
:func:`make_env`, or through gymnasium as ``wtp/<Name>-v0``. Entry points are strings, so an
environment's heavy dependencies (minigrid, mujoco) load only when it is used.
"""

from __future__ import annotations

import importlib

import gymnasium as gym

from wtp_sim.base import EnvConfig, EnvConfigError, TaskEnv

ENV_ENTRY_POINTS: dict[str, str] = {
    "boxpush": "wtp_sim.boxpush:BoxPushEnv",
    "doorkey": "wtp_sim.doorkey:DoorKeyEnv",
    "maze": "wtp_sim.maze:MazeEnv",
}
"""Short name -> ``module:Class`` of every environment of the suite."""

GYM_IDS: dict[str, str] = {
    "boxpush": "wtp/BoxPush-v0",
    "doorkey": "wtp/DoorKey-v0",
    "maze": "wtp/Maze-v0",
}


class UnknownEnvError(ValueError):
    """An environment name that is not part of the suite."""


def env_names() -> list[str]:
    """The valid environment names, sorted."""
    return sorted(ENV_ENTRY_POINTS)


def check_env_name(name: str) -> str:
    """Return ``name`` if it is a valid environment name, else raise UnknownEnvError."""
    if name not in ENV_ENTRY_POINTS:
        raise UnknownEnvError(f"unknown env {name!r}; valid envs: {', '.join(env_names())}")
    return name


def env_class(name: str) -> type[TaskEnv]:
    """The environment class registered under ``name``."""
    module, _, cls = ENV_ENTRY_POINTS[check_env_name(name)].partition(":")
    return getattr(importlib.import_module(module), cls)


def make_env(name: str, config: EnvConfig | None = None, render_mode: str | None = None) -> TaskEnv:
    """Build the environment ``name`` with ``config`` (defaults: :class:`EnvConfig`)."""
    return env_class(name)(config, render_mode=render_mode)


for _name, _gym_id in GYM_IDS.items():
    if _gym_id not in gym.registry:
        gym.register(id=_gym_id, entry_point=ENV_ENTRY_POINTS[_name])

__all__ = [
    "ENV_ENTRY_POINTS",
    "GYM_IDS",
    "EnvConfig",
    "EnvConfigError",
    "TaskEnv",
    "UnknownEnvError",
    "check_env_name",
    "env_class",
    "env_names",
    "make_env",
]
