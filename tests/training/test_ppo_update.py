"""MetaPPO's update: the gradients SB3's autograd computes, minibatch by minibatch, bit for bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import ActorCriticPolicy

from training.ppo import PPO_OPTIMIZER, fast_ppo_update
from training.ppo_update import MetaPPO
from training.rollout_policy import RolloutPolicy


def _quiet_logger() -> Logger:
    """No outputs: SB3's default logger makes an empty tempdir/SB3-<time> folder per run."""
    return Logger(folder=None, output_formats=[])


class _Bandit(gym.Env):
    """Observations in a box, rewards that depend on the action and the observation, short episodes."""

    def __init__(self, size: int = 7, options: int = 4) -> None:
        self.observation_space = gym.spaces.Box(-3.0, 3.0, shape=(size,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(options)
        self._obs = np.zeros(size, dtype=np.float32)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        self._obs = self.np_random.uniform(-3, 3, self._obs.shape).astype(np.float32)
        return self._obs, {}

    def step(self, action):
        reward = float(self._obs[int(action)] - 0.1 * int(action))
        self._t += 1
        self._obs = self.np_random.uniform(-3, 3, self._obs.shape).astype(np.float32)
        return self._obs, reward, self._t >= 5, False, {}


def _train(algorithm, policy, seed=0, record=None, **kwargs):
    env = _Bandit()
    env.reset(seed=seed)
    defaults = dict(n_steps=256, batch_size=64, n_epochs=4, learning_rate=3e-3, seed=seed, device="cpu")
    model = algorithm(policy, env, **{**defaults, **kwargs}, policy_kwargs={"optimizer_kwargs": dict(PPO_OPTIMIZER)})
    model.set_logger(_quiet_logger())
    with fast_ppo_update():
        clip = torch.nn.utils.clip_grad_norm_
        if record is not None:  # the gradients each optimiser step receives, after the clip

            def recorded(parameters, *args, **kw):
                parameters = list(parameters)
                norm = clip(parameters, *args, **kw)
                record.append([p.grad.clone() for p in parameters])
                return norm

            torch.nn.utils.clip_grad_norm_ = recorded
        try:
            model.learn(total_timesteps=512)
        finally:
            torch.nn.utils.clip_grad_norm_ = clip
    return model


def _same_weights(a, b) -> bool:
    want, have = a.policy.state_dict(), b.policy.state_dict()
    return want.keys() == have.keys() and all(torch.equal(want[k], have[k]) for k in want)


def test_the_direct_update_gives_sb3s_gradients_and_weights_bit_for_bit():
    reference, direct = [], []
    sb3 = _train(PPO, ActorCriticPolicy, record=reference)
    ours = _train(MetaPPO, RolloutPolicy, record=direct)
    assert ours.direct_update()
    assert len(reference) == len(direct) == 2 * 4 * 4  # 2 updates x 4 epochs x 4 minibatches
    for want, have in zip(reference, direct, strict=True):
        assert all(torch.equal(a, b) for a, b in zip(want, have, strict=True))
    assert _same_weights(sb3, ours)
    # The run went through both branches of the clipped objective and min's ties (every ratio is
    # exactly 1 in an update's first minibatch).
    assert sb3.logger.name_to_value["train/clip_fraction"] > 0.05


@pytest.mark.parametrize(
    "setting", [{"ent_coef": 0.01}, {"clip_range_vf": 0.2}, {"target_kl": 0.05}, {"normalize_advantage": False}]
)
def test_other_settings_train_as_sb3_does(setting):
    sb3 = _train(PPO, ActorCriticPolicy, **setting)
    ours = _train(MetaPPO, RolloutPolicy, **setting)
    assert ours.direct_update() == ("normalize_advantage" in setting)  # the others run SB3's own train
    assert _same_weights(sb3, ours)


def test_a_non_default_network_runs_sb3s_update():
    env = _Bandit()
    model = MetaPPO(RolloutPolicy, env, n_steps=64, batch_size=32, policy_kwargs={"activation_fn": torch.nn.ReLU})
    assert not model.direct_update()
    model.set_logger(_quiet_logger())
    model.learn(total_timesteps=64)
