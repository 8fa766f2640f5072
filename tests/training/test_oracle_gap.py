"""training.oracle_gap: decision regrets add up to the shortfall against the oracle, exactly."""

from __future__ import annotations

import pytest
import torch

from training.config import ExperimentConfig
from training.evaluation import fixed_option
from training.oracle_gap import play, report
from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
from wtp_sim import make_env


@pytest.mark.parametrize(("env_name", "option"), [("maze", 3), ("maze", 0), ("doorkey", 2)])
def test_regrets_add_up_to_the_shortfall_against_the_oracle(env_name, option):
    world = make_env(env_name)
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    cfg = ExperimentConfig(env=env_name)
    played, returns, optimal = play(cfg, ensemble, fixed_option(option), 6, 0)
    for decisions, episode_return, best in zip(played, returns, optimal, strict=True):
        assert all(d.chosen == option and d.regret >= -1e-9 for d in decisions)
        if episode_return > -world.max_steps:  # not truncated: the telescoping sum is exact
            assert sum(d.regret for d in decisions) == pytest.approx(best - episode_return, abs=1e-6)
        assert best >= episode_return - 1e-9
    text = report(played, returns, optimal)
    assert "optimal decisions" in text and "meta-observations seen at more than one decision" in text
