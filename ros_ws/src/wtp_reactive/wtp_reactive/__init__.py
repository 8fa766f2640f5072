"""wtp_reactive: the behaviour-cloned ensemble and its uncertainty score (no ROS imports)."""

from wtp_reactive.ensemble import (
    VECTOR,
    EnsembleNet,
    EnsembleSpec,
    Observation,
    ReactiveEnsemble,
    disagreement,
    entropy,
    mean_distribution,
    spec_for,
)
from wtp_reactive.policy import ReactivePolicy
from wtp_reactive.training import BCConfig, ModelFileError, load_ensemble, save_ensemble, train_behaviour_cloning

__all__ = [
    "VECTOR",
    "BCConfig",
    "EnsembleNet",
    "EnsembleSpec",
    "ModelFileError",
    "Observation",
    "ReactiveEnsemble",
    "ReactivePolicy",
    "disagreement",
    "entropy",
    "load_ensemble",
    "mean_distribution",
    "save_ensemble",
    "spec_for",
    "train_behaviour_cloning",
]
