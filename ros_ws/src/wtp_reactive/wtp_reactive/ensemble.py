"""The reactive policy: an ensemble of M networks evaluated in one batched forward call.

Architectures follow the paper's reactive-architecture table:

* ``vector`` (Box Push, DoorKey): FC(d_in -> 512) -> ReLU -> FC(512 -> 512) -> ReLU -> FC(512 -> d).
* ``image`` (Maze): Conv(C -> 16, 3x3) -> ReLU -> MaxPool(2) -> FC(n -> 512) -> ReLU -> FC(512 -> d).

where d is the number of discrete actions. The members share no parameters: each layer holds
a ``(M, in, out)`` weight stack (and the convolution is grouped by member), so all members run
in the same kernels. For discrete actions, each member outputs a categorical distribution
``p_i``; with ``P = mean_i p_i`` the ensemble action is ``argmax_j P(j)`` and the uncertainty is
the entropy ``-sum_j P(j) log P(j)`` (nats; at most ``log d``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

ARCHITECTURES = ("vector", "image")


@dataclass(frozen=True)
class EnsembleSpec:
    """Everything needed to rebuild an ensemble's shape."""

    architecture: str
    """``vector`` or ``image``."""
    observation_shape: tuple[int, ...]
    """Shape of one observation: ``(d_in,)`` for vector, ``(C, H, W)`` for image."""
    num_actions: int
    """Number of discrete actions d."""
    members: int = 4
    """Ensemble size M."""
    hidden: int = 512
    """Width of the hidden fully-connected layers."""

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"architecture must be one of {ARCHITECTURES}, got {self.architecture!r}")
        expected = 1 if self.architecture == "vector" else 3
        if len(self.observation_shape) != expected:
            raise ValueError(
                f"{self.architecture} ensemble needs a {expected}-d observation shape, got {self.observation_shape}"
            )
        if self.members < 1 or self.num_actions < 1:
            raise ValueError(f"members and num_actions must be positive, got {self.members}, {self.num_actions}")

    def to_dict(self) -> dict:
        return asdict(self)


class BatchedLinear(nn.Module):
    """M independent linear layers: ``(M, B, in) -> (M, B, out)`` (or ``(B, in)`` broadcast)."""

    def __init__(self, members: int, in_features: int, out_features: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.matmul(x, self.weight) + self.bias  # (B, in) broadcasts over members


class EnsembleNet(nn.Module):
    """The M members of one architecture; ``forward`` returns logits of shape ``(M, B, d)``."""

    def __init__(self, spec: EnsembleSpec) -> None:
        super().__init__()
        self.spec = spec
        m, hidden = spec.members, spec.hidden
        if spec.architecture == "vector":
            self.conv = None
            features = spec.observation_shape[0]
            self.fc = nn.ModuleList(
                [
                    BatchedLinear(m, features, hidden),
                    BatchedLinear(m, hidden, hidden),
                    BatchedLinear(m, hidden, spec.num_actions),
                ]
            )
        else:
            channels, height, width = spec.observation_shape
            self.conv = nn.Conv2d(m * channels, m * 16, kernel_size=3, groups=m)
            features = 16 * ((height - 2) // 2) * ((width - 2) // 2)
            self.fc = nn.ModuleList([BatchedLinear(m, features, hidden), BatchedLinear(m, hidden, spec.num_actions)])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Logits ``(M, B, d)`` for a shared batch ``(B, *obs_shape)`` or per-member ``(M, B, *obs_shape)``."""
        m = self.spec.members
        per_member = obs.dim() == len(self.spec.observation_shape) + 2
        if self.conv is not None:
            if per_member:  # member i's images go to convolution group i
                b = obs.shape[1]
                x = obs.transpose(0, 1).reshape(b, -1, *obs.shape[3:])
            else:
                b = obs.shape[0]
                x = obs.repeat(1, m, 1, 1)
            x = torch.max_pool2d(torch.relu(self.conv(x)), 2)  # (B, M*16, H', W')
            x = x.reshape(b, m, -1).transpose(0, 1)  # (M, B, n)
        else:
            x = obs
        for layer in self.fc[:-1]:
            x = torch.relu(layer(x))
        return self.fc[-1](x)


def mean_distribution(logits: torch.Tensor) -> torch.Tensor:
    """Average of the members' categorical distributions: ``(M, B, d) -> (B, d)``."""
    return torch.softmax(logits, dim=-1).mean(dim=0)


def entropy(probs: torch.Tensor) -> torch.Tensor:
    """Entropy in nats of each row of ``probs`` (``0 log 0 = 0``)."""
    return -(probs * torch.log(probs.clamp_min(1e-12))).sum(dim=-1)


class ReactiveEnsemble:
    """Inference wrapper: observations in, ensemble action and uncertainty out (numpy)."""

    def __init__(self, net: EnsembleNet) -> None:
        self.net = net.eval()
        self.spec = net.spec

    @property
    def max_uncertainty(self) -> float:
        """The largest possible uncertainty, ``log d`` (uniform mean distribution)."""
        return math.log(self.spec.num_actions)

    def predict(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Actions ``(B,)`` int64 and uncertainties ``(B,)`` float64 for a batch ``(B, *obs_shape)``."""
        obs = torch.as_tensor(np.asarray(observations, dtype=np.float32))
        if tuple(obs.shape[1:]) != self.spec.observation_shape:
            raise ValueError(
                f"observation batch must have shape (B, {', '.join(map(str, self.spec.observation_shape))}), "
                f"got {tuple(obs.shape)}"
            )
        with torch.inference_mode():
            probs = mean_distribution(self.net(obs))
            actions = probs.argmax(dim=-1)
            uncertainty = entropy(probs)
        return actions.numpy().astype(np.int64), uncertainty.numpy().astype(np.float64)

    def act(self, observation: np.ndarray) -> tuple[int, float]:
        """The ensemble action and uncertainty for one observation."""
        actions, uncertainty = self.predict(np.asarray(observation)[None])
        return int(actions[0]), float(uncertainty[0])
