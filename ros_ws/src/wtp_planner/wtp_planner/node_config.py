"""Parameters of ``planner_node`` (ROS-free, so bringup and tests build them without ROS)."""

from __future__ import annotations

from dataclasses import dataclass

from wtp_planner.env_planning import PlannerConfig
from wtp_sim.env_config import EnvConfig


@dataclass(frozen=True)
class PlannerNodeConfig:
    """Parameters of the planner node."""

    env: str = "maze"
    """Environment whose planning problems are served (wtp_sim.env_names())."""
    dynamics: str = EnvConfig.dynamics
    """static, or moving: the world of the simulator (its state vectors carry the movers)."""
    max_horizon: int = 0
    """Largest plan horizon accepted; 0 means the env's episode time limit."""
    max_expansions: int = PlannerConfig.max_expansions
    """Search-node budget per plan call."""
