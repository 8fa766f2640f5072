"""wtp_planner: depth-limited A* over a generic search-problem protocol (no ROS imports)."""

from wtp_planner.astar import Plan, PlannerInputError, PlanStatus, SearchProblem, finish, plan, plan_in_slices
from wtp_planner.env_planning import PlannerConfig, plan_from, plan_from_in_slices

__all__ = [
    "Plan",
    "PlanStatus",
    "PlannerConfig",
    "PlannerInputError",
    "SearchProblem",
    "finish",
    "plan",
    "plan_from",
    "plan_from_in_slices",
    "plan_in_slices",
]
