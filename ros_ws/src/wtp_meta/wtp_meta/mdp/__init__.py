"""The meta-MDP: options and their costs, the meta-observation, and the gym bridge PPO trains on."""

from wtp_meta.mdp.bridge import MetaEnv
from wtp_meta.mdp.caches import NoPlanCache, PlanCache, ReactiveCache, plan_outcome
from wtp_meta.mdp.config import ABLATIONS, PLANNING_COST_MODES, PLANNING_MODES, MetaConfig, MetaConfigError
from wtp_meta.mdp.interrupt import PlanRunner, RunningPlan
from wtp_meta.mdp.observation import DISTANCE_CLIP, MetaObservationBuilder, stall_feature, uncertainty_feature
from wtp_meta.mdp.option import (
    CONTINUE,
    ActUntilPlanned,
    AnchorPlan,
    AwaitPlan,
    EpisodeAccount,
    ExecuteActions,
    Execution,
    OnPlan,
    OptionError,
    PassTime,
    RequestPlan,
    StartPlan,
    check_option,
    drive,
    fallback_reason,
    run_option,
)

__all__ = [
    "ABLATIONS",
    "CONTINUE",
    "DISTANCE_CLIP",
    "PLANNING_COST_MODES",
    "PLANNING_MODES",
    "ActUntilPlanned",
    "AnchorPlan",
    "AwaitPlan",
    "EpisodeAccount",
    "ExecuteActions",
    "Execution",
    "MetaConfig",
    "MetaConfigError",
    "MetaEnv",
    "MetaObservationBuilder",
    "NoPlanCache",
    "OnPlan",
    "OptionError",
    "PassTime",
    "PlanCache",
    "PlanRunner",
    "ReactiveCache",
    "RequestPlan",
    "RunningPlan",
    "StartPlan",
    "check_option",
    "drive",
    "fallback_reason",
    "plan_outcome",
    "run_option",
    "stall_feature",
    "uncertainty_feature",
]
