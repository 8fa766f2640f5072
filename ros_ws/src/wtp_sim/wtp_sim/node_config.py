"""Parameters of ``sim_node`` (ROS-free, so bringup and tests build them without ROS)."""

from __future__ import annotations

from dataclasses import dataclass

from wtp_sim.env_config import EnvConfig


@dataclass(frozen=True)
class SimNodeConfig:
    """Parameters of the simulator node."""

    env: str = "maze"
    """Environment served (wtp_sim.env_names())."""
    id_fraction: float = EnvConfig.id_fraction
    """Fraction of in-distribution tasks, in [0, 1]."""
    noise: float = EnvConfig.noise
    """Action noise epsilon in [0, 1]."""
    dynamics: str = EnvConfig.dynamics
    """static, or moving (obstacles on seeded schedules: wtp_sim.moving; the env must support it)."""
    seed: int = 0
    """Seeds the node's generator once at start-up; a reset with a negative seed continues it."""
