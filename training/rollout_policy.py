"""SB3's default PPO policy with a cheaper rollout step: the same operations, fewer Python layers.

PPO calls ``policy(obs)`` once per environment step while it collects rollouts, one observation
at a time. SB3's ``ActorCriticPolicy.forward`` then dispatches through about a dozen ``nn.Module``
calls (extractor, two ``Sequential`` MLPs, the heads) and builds a ``CategoricalDistribution``
with a torch ``Categorical`` inside, to sample one action and read its log-probability; for one
observation that Python work costs more than the arithmetic. :class:`RolloutPolicy` runs the
same tensor operations in the same order (``float()``, ``flatten``, ``functional.linear`` / ``tanh`` per
layer, the value head, the logits normalised by ``logsumexp`` as ``Categorical`` does, its
``softmax`` probabilities, ``torch.multinomial`` with replacement, the ``gather`` of the
normalised logits), so the actions, values and log-probabilities, and the random numbers drawn,
are the same bit for bit; PPO's update step, ``evaluate_actions``, takes the same short cut (``tests/training/test_rollout_policy.py``), and so are the trained
weights (``tests/training/test_pipeline.py``). ``benchmarks/bench_training.py`` measures the gain
(docs/benchmarks.md).

Only the sampling step of the default architecture takes this path: a greedy call, another
action space, a separate feature extractor or layers other than ``Linear``/``Tanh`` go to SB3's
``forward`` (and ``evaluate_actions``). Everything else (``predict``, saving) is
SB3's own; a saved policy loads as a plain ``ActorCriticPolicy`` (``wtp_meta.arbiter``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import FlattenExtractor
from torch.nn import functional

Layers = list[torch.nn.Linear | None]
"""An MLP and its head as :func:`_layers` reads it: a ``Linear`` as itself, a ``Tanh`` as None."""


def _layers(*modules: torch.nn.Module) -> Layers | None:
    """The layers of an MLP and its head: a ``Linear`` (with bias) as itself, a ``Tanh`` as None;
    None if there is anything else."""
    layers: Layers = []
    for module in (m for part in modules for m in (part if isinstance(part, torch.nn.Sequential) else [part])):
        if type(module) is torch.nn.Linear and module.bias is not None:
            layers.append(module)
        elif type(module) is torch.nn.Tanh:
            layers.append(None)
        else:
            return None
    return layers


def _run(x: torch.Tensor, layers: Layers) -> torch.Tensor:
    for layer in layers:  # the weights are read at each call: loading or moving the policy replaces them
        x = torch.tanh(x) if layer is None else functional.linear(x, layer.weight, layer.bias)
    return x


class RolloutPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` (SB3's ``MlpPolicy``) whose sampling ``forward`` skips module dispatch."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        pi = _layers(self.mlp_extractor.policy_net, self.action_net)  # to the action logits
        vf = _layers(self.mlp_extractor.value_net, self.value_net)  # to the value
        self.direct = (
            isinstance(self.action_space, gym.spaces.Discrete)
            and self.share_features_extractor
            and type(self.features_extractor) is FlattenExtractor
            and isinstance(self.observation_space, gym.spaces.Box)
            and pi is not None
            and vf is not None
        )
        self.pi_layers, self.vf_layers = pi or [], vf or []
        """The layers to the action logits and to the value (empty when not ``direct``)."""

    def forward(
        self, obs: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if deterministic or not self.direct or obs.dim() < 2:
            return super().forward(obs, deterministic)
        features = obs.float().flatten(1)  # preprocess_obs of a Box, then FlattenExtractor
        values = _run(features, self.vf_layers)
        logits = _run(features, self.pi_layers)
        logits = logits - logits.logsumexp(dim=-1, keepdim=True)  # Categorical(logits=...).logits
        probs = torch.softmax(logits, dim=-1)  # its probs
        actions = torch.multinomial(probs.reshape(-1, logits.shape[-1]), 1, True).T.reshape(logits.shape[:-1])
        log_prob = logits.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
        return actions.reshape(-1), values, log_prob  # a Discrete action: SB3's reshape((-1, *shape))

    def evaluate_actions(
        self, obs: torch.Tensor | dict[str, torch.Tensor], actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """SB3's ``evaluate_actions`` (the PPO update's forward pass) without module dispatch.

        The same operations in the same order: the observation as ``extract_features`` leaves it,
        the two MLPs and their heads, and the log-probability and entropy of torch's
        ``Categorical`` over the logits, so the losses and their gradients are SB3's bit for bit.
        """
        if not self.direct or not isinstance(obs, torch.Tensor) or obs.dim() < 2:
            return super().evaluate_actions(obs, actions)
        features = obs.float().flatten(1)
        distribution = torch.distributions.Categorical(logits=_run(features, self.pi_layers))
        log_prob = distribution.log_prob(actions)
        values = _run(features, self.vf_layers)
        return values, log_prob, distribution.entropy()
