"""wtp_planner: depth-limited A* over a generic search-problem protocol (no ROS imports)."""

from wtp_planner.astar import Plan, PlannerInputError, PlanStatus, SearchProblem, plan

__all__ = ["Plan", "PlanStatus", "PlannerInputError", "SearchProblem", "plan"]
