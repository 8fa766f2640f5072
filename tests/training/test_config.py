"""The experiment config carries the meta-MDP's settings under MetaConfig's names and defaults, validated once."""

from __future__ import annotations

import dataclasses

import pytest

from training.config import META_FIELDS, ConfigError, ExperimentConfig
from wtp_meta.mdp import MetaConfig


def test_every_meta_setting_is_a_field_of_the_experiment_config_with_the_same_default():
    experiment = {f.name: f.default for f in dataclasses.fields(ExperimentConfig)}
    for field in dataclasses.fields(MetaConfig):
        assert field.name in experiment, f"ExperimentConfig lacks the meta-MDP setting {field.name}"
        assert experiment[field.name] == field.default, field.name
    assert set(META_FIELDS) == {f.name for f in dataclasses.fields(MetaConfig)}


def test_meta_config_hands_every_setting_over():
    cfg = ExperimentConfig(env="maze", alpha=0.25, history=2, ablation="distance", interrupt=True, planning="async")
    meta = cfg.meta_config()
    assert all(getattr(meta, name) == getattr(cfg, name) for name in META_FIELDS)


@pytest.mark.parametrize(
    "setting, message",
    [
        (
            {"ablation": "colour"},
            "ablation must be one of none, distance, history, previous_action, uncertainty; got 'colour'",
        ),
        ({"planning_cost": "free"}, "planning_cost must be one of alpha, latency; got 'free'"),
        ({"alpha": -1.0}, "alpha must be a finite number >= 0, got -1.0"),
        ({"history": 0}, "history must be a positive integer, got 0"),
    ],
)
def test_a_bad_meta_setting_is_refused_by_the_experiment_config_with_metaconfigs_reason(setting, message):
    with pytest.raises(ConfigError) as caught:
        ExperimentConfig(env="maze", **setting)
    assert str(caught.value) == message
