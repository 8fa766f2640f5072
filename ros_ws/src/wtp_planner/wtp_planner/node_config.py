"""Parameters of ``planner_node`` (ROS-free, so bringup and tests build them without ROS)."""

from __future__ import annotations

from dataclasses import dataclass

from wtp_planner.env_planning import PlannerConfig


@dataclass(frozen=True)
class PlannerNodeConfig:
    """Parameters of the planner node."""

    env: str = "maze"
    """Environment whose planning problems are served (wtp_sim.env_names())."""
    max_horizon: int = 0
    """Largest plan horizon accepted; 0 means the env's episode time limit."""
    max_expansions: int = PlannerConfig.max_expansions
    """Search-node budget per plan call."""
