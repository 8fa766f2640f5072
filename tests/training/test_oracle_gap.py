"""training.oracle_gap: decision regrets add up to the shortfall against the oracle, exactly."""

from __future__ import annotations

import numpy as np
import pytest

from training.config import ExperimentConfig
from training.evaluation import fixed_option
from training.oracle import oracle_table
from training.oracle_gap import play, report
from wtp_sim import make_env
from wtp_sim.interface.records import ReactiveOutput


class LayoutPolicy:
    """A reactive policy whose action depends on the whole observation (the layout too), as a trained one's does."""

    def __init__(self, actions: int) -> None:
        self.actions = actions

    @property
    def uncertainty_scale(self) -> float:
        return 1.0

    def act(self, observation) -> ReactiveOutput:
        value = float(np.asarray(observation, dtype=np.float64).sum())
        return ReactiveOutput(int(round(value * 7919)) % self.actions, 0.1)


@pytest.mark.parametrize(("env_name", "option"), [("maze", 3), ("maze", 0), ("doorkey", 2)])
def test_regrets_add_up_to_the_shortfall_against_the_oracle(env_name, option):
    world = make_env(env_name)
    policy = LayoutPolicy(int(world.action_space.n))
    cfg = ExperimentConfig(env=env_name)
    played, returns, optimal = play(cfg, policy, fixed_option(option), 20, 0)
    table = oracle_table(make_env(env_name), policy, cfg.meta_config())  # from the task starts, independently
    for decisions, episode_return, best in zip(played, returns, optimal, strict=True):
        assert best == pytest.approx(table[(decisions[0].task, decisions[0].variant)].episode_return, abs=1e-9)
        assert all(d.chosen == option and d.regret >= -1e-9 for d in decisions)
        if episode_return > -world.max_steps:  # not truncated: the telescoping sum is exact
            assert sum(d.regret for d in decisions) == pytest.approx(best - episode_return, abs=1e-6)
        assert best >= episode_return - 1e-9
    text = report(played, returns, optimal)
    assert "optimal decisions" in text and "meta-observations seen at more than one decision" in text
