"""wtp_planner: depth-limited A* over a generic search-problem protocol (no ROS imports)."""

from wtp_planner.astar import Plan, PlannerInputError, PlanStatus, SearchProblem, plan
from wtp_planner.env_planning import PlannerConfig, plan_from

__all__ = ["Plan", "PlanStatus", "PlannerConfig", "PlannerInputError", "SearchProblem", "plan", "plan_from"]
