"""RolloutPolicy: SB3's sampling step through fewer Python layers, the same numbers bit for bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from training.rollout_policy import RolloutPolicy


def _pair(net_arch=None, obs_size=12, options=4):
    space = gym.spaces.Box(0.0, 10.0, shape=(obs_size,), dtype=np.float32)
    kwargs = {} if net_arch is None else {"net_arch": net_arch}
    torch.manual_seed(7)
    reference = ActorCriticPolicy(space, gym.spaces.Discrete(options), lambda _: 3e-4, **kwargs)
    torch.manual_seed(7)
    fast = RolloutPolicy(space, gym.spaces.Discrete(options), lambda _: 3e-4, **kwargs)
    assert all(
        torch.equal(a, b) for a, b in zip(reference.state_dict().values(), fast.state_dict().values(), strict=True)
    )
    return reference, fast


@pytest.mark.parametrize("net_arch", [None, [32, 32], dict(pi=[16], vf=[8, 8])])
@pytest.mark.parametrize("batch", [1, 5])
def test_sampling_steps_equal_sb3s_bit_for_bit(net_arch, batch):
    reference, fast = _pair(net_arch)
    assert fast.direct
    generator = torch.Generator().manual_seed(1)
    observations = [torch.rand(batch, 12, generator=generator) * 10 for _ in range(300)]
    observations += [torch.zeros(batch, 12), torch.full((batch, 12), 1e6)]  # saturated tanh: logits near ties
    with torch.no_grad():
        torch.manual_seed(3)
        expected = [reference(obs) for obs in observations]
        torch.manual_seed(3)
        got = [fast(obs) for obs in observations]
    for want, have in zip(expected, got, strict=True):
        for a, b in zip(want, have, strict=True):
            assert a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
    torch.manual_seed(3)
    for obs in observations:
        reference(obs)
    after_reference = torch.rand(3)
    torch.manual_seed(3)
    for obs in observations:
        fast(obs)
    assert torch.equal(after_reference, torch.rand(3))  # both drew the same random numbers


def test_the_weights_are_read_at_each_call_and_other_calls_go_to_sb3():
    reference, fast = _pair()
    with torch.no_grad():
        for p in reference.parameters():
            p.add_(0.5)
    fast.load_state_dict(reference.state_dict())
    obs = torch.rand(2, 12)
    with torch.no_grad():
        torch.manual_seed(0)
        want = reference(obs)
        torch.manual_seed(0)
        have = fast(obs)
        assert all(torch.equal(a, b) for a, b in zip(want, have, strict=True))
        assert all(
            torch.equal(a, b)
            for a, b in zip(reference(obs, deterministic=True), fast(obs, deterministic=True), strict=True)
        )


def test_a_non_default_network_takes_sb3s_path():
    space = gym.spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32)
    relu = RolloutPolicy(space, gym.spaces.Discrete(2), lambda _: 3e-4, activation_fn=torch.nn.ReLU)
    assert not relu.direct
    actions, values, log_prob = relu(torch.rand(1, 3))
    assert actions.shape == (1,) and values.shape == (1, 1) and log_prob.shape == (1,)
