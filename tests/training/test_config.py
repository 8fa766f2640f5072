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


def test_the_arbiter_node_declares_the_graphs_meta_settings_under_metaconfigs_names_and_defaults():
    from wtp_meta.arbiter.node_config import GRAPH_META_FIELDS, ArbiterNodeConfig

    node = {f.name: f.default for f in dataclasses.fields(ArbiterNodeConfig)}
    meta = {f.name: f.default for f in dataclasses.fields(MetaConfig)}
    assert set(GRAPH_META_FIELDS) <= set(meta) and set(GRAPH_META_FIELDS) <= set(node)
    for name in GRAPH_META_FIELDS:
        assert node[name] == (meta[name] if name != "horizons" else ()), name  # () stands for "the env's"
    assert set(meta) & set(node) == set(GRAPH_META_FIELDS)  # the rest the graph refuses, not declares
    wanted = MetaConfig.for_env("maze", alpha=0.25, history=2, planning="async", horizons=(1, 2, 3))
    config = ArbiterNodeConfig(**ArbiterNodeConfig.meta_parameters(wanted))
    assert config.meta_config() == wanted
    with pytest.raises(ValueError, match="history must be a positive integer, got 0"):
        ArbiterNodeConfig(history=0).meta_config()
