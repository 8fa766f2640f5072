"""wtp_reactive: the behaviour-cloned ensemble and its uncertainty score (no ROS imports)."""

from wtp_reactive.ensemble import EnsembleNet, EnsembleSpec, ReactiveEnsemble, entropy, mean_distribution
from wtp_reactive.training import BCConfig, ModelFileError, load_ensemble, save_ensemble, train_behaviour_cloning

__all__ = [
    "BCConfig",
    "EnsembleNet",
    "EnsembleSpec",
    "ModelFileError",
    "ReactiveEnsemble",
    "entropy",
    "load_ensemble",
    "mean_distribution",
    "save_ensemble",
    "train_behaviour_cloning",
]
