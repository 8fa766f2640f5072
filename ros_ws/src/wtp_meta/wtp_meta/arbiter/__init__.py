"""The meta-arbiter: the trained meta-policy running episodes of meta-steps (ROS-free logic).

``episodes`` holds the sans-IO episode loop (:class:`Arbiter`), ``policy_file`` the meta-policy's
model file (tensors and JSON only). The ROS adapter is ``wtp_meta.arbiter_node``; its parameters
are ``node_config``, its counts and ``/diagnostics`` status ``node_status``.
"""

from wtp_meta.arbiter.episodes import (
    Arbiter,
    ArbiterError,
    ArbiterRun,
    AwaitReactive,
    MetaPolicy,
    NodeLostError,
    Publish,
    Request,
    ResetWorld,
    episode_seed,
)
from wtp_meta.arbiter.policy_file import MetaPolicyFileError, MetaPolicyModel, load_meta_policy, save_meta_policy

__all__ = [
    "Arbiter",
    "ArbiterError",
    "ArbiterRun",
    "AwaitReactive",
    "NodeLostError",
    "MetaPolicy",
    "MetaPolicyFileError",
    "MetaPolicyModel",
    "Publish",
    "Request",
    "ResetWorld",
    "episode_seed",
    "load_meta_policy",
    "save_meta_policy",
]
