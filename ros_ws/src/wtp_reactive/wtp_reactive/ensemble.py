"""The reactive policy: an ensemble of M networks evaluated in one batched forward call.

Architectures follow the paper's reactive-architecture table (d = number of discrete actions,
a = length of a continuous action):

* ``vector`` (Box Push, DoorKey): FC(d_in -> 512) -> ReLU -> FC(512 -> 512) -> ReLU -> FC(512 -> d).
* ``image`` (Maze): Conv(C -> 16, 3x3) -> ReLU -> MaxPool(2) -> FC(n -> 512) -> ReLU -> FC(512 -> d).
* ``image_cont`` (Navigation, Fetch): [Conv(3x3, padding 1) -> ReLU -> MaxPool(2)] x 3 ->
  AdaptiveAvgPool(8x8) -> FC(n -> 1024) -> ReLU -> FC(1024 -> 512) -> ReLU -> FC(512 -> a) -> Tanh,
  scaled by the action bound. Several cameras of one size are stacked along the channels into the
  one CNN; a vector part of the observation joins the CNN features before the first FC layer.

The members share no parameters: each fully-connected layer holds an ``(M, in, out)`` weight
stack, so all members run in the same kernels; the ``image`` convolution is grouped by member.
The ``image_cont`` convolutions are one small CNN per member, run in turn in the channels-last
memory layout: on CPU that trains faster than the grouped convolution, whose backward pass is
slow there (benchmarks/bench_offline.py; docs/benchmarks.md, "Figures behind the code's choices").

Heads and uncertainty (the paper's two definitions):

* ``categorical`` (discrete actions): member i outputs a distribution ``p_i``; with
  ``P = mean_i p_i`` the action is ``argmax_j P(j)`` and the uncertainty the entropy
  ``-sum_j P(j) log P(j)`` (nats; at most ``log d``).
* ``regression`` (continuous actions): member i outputs a mean ``mu_i``; the action is
  ``mean_i mu_i`` and the uncertainty ``sum_j Var_i[mu_ij]`` (population variance over the
  members; at most ``sum_j bound_j^2``).

The largest possible uncertainty is the ensemble's ``uncertainty_scale``, stored in its model
file: the meta-observation normalises by it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from wtp_sim.interface.records import ReactiveOutput

ARCHITECTURES = ("vector", "image", "image_cont")
HEADS = ("categorical", "regression")
VECTOR = "vector"
"""Name of the vector part of an observation (``TaskEnv.observation_parts``)."""

Observation = np.ndarray | Mapping[str, np.ndarray]
"""One observation (or a batch): an array for a single-part observation, else named parts."""


@dataclass(frozen=True)
class EnsembleSpec:
    """Everything needed to rebuild an ensemble's shape."""

    architecture: str
    """``vector``, ``image`` or ``image_cont`` (module docstring)."""
    inputs: tuple[tuple[str, tuple[int, ...]], ...]
    """Named observation parts and their shapes: ``(C, H, W)`` for a camera, ``(d,)`` for ``vector``."""
    action_dim: int
    """Discrete: the number of actions d. Continuous: the length a of an action."""
    head: str = "categorical"
    """``categorical`` (discrete actions, cross-entropy) or ``regression`` (continuous, MSE)."""
    action_bound: tuple[float, ...] = ()
    """Regression: the tanh output is scaled by these per-dimension bounds (the action box)."""
    members: int = 4
    """Ensemble size M."""
    hidden: int = 512
    """Width of the hidden fully-connected layers of ``vector`` and ``image``."""
    conv_channels: tuple[int, ...] = (8, 8, 8)
    """``image_cont``: output channels of the three convolutions."""
    uncertainty_scale: float = field(default=0.0)
    """The largest possible uncertainty (``log d`` or ``sum bound^2``); 0 means: computed from the spec."""
    prior_scale: float = 0.0
    """Randomized prior functions (Osband et al. 2018; issue 22's improvement rows, not the paper's
    method): each member's pre-head output gains ``prior_scale`` times that of its own fixed, randomly
    initialised copy of the architecture, which no training changes, so members keep disagreeing
    where the data do not pull them together. 0: no prior (the paper), and the spec's dict and the
    model file are as before."""
    prior_unit: bool = False
    """The prior in units of its own spread: each member's prior output is scaled, once, before
    training (:meth:`EnsembleNet.calibrate_prior`), to a standard deviation of 1 over the training
    states, so ``prior_scale`` is the prior's size in those units whatever the layers'
    initialisation makes of the inputs (docs/oracle_gap.md measured a raw prior at about 1% of
    the trained output on DoorKey). False: the raw prior, and the spec's dict is as before."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "inputs", tuple((str(n), tuple(int(s) for s in shape)) for n, shape in self.inputs))
        object.__setattr__(self, "action_bound", tuple(float(b) for b in self.action_bound))
        object.__setattr__(self, "conv_channels", tuple(int(c) for c in self.conv_channels))
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"architecture must be one of {ARCHITECTURES}, got {self.architecture!r}")
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {self.head!r}")
        if self.members < 1 or self.action_dim < 1:
            raise ValueError(f"members and action_dim must be positive, got {self.members}, {self.action_dim}")
        if not self.inputs:
            raise ValueError("an ensemble needs at least one input")
        images = self.image_inputs
        vectors = [shape for name, shape in self.inputs if name == VECTOR]
        if any(len(shape) != 3 for _, shape in images) or any(len(shape) != 1 for shape in vectors):
            raise ValueError(f"camera inputs are (C, H, W) and the '{VECTOR}' input is (d,), got {self.inputs}")
        if self.architecture == "vector" and (images or len(vectors) != 1):
            raise ValueError(f"the vector architecture takes one '{VECTOR}' input, got {self.inputs}")
        if self.architecture != "vector" and not images:
            raise ValueError(f"the {self.architecture} architecture needs a camera input, got {self.inputs}")
        if self.architecture == "image" and (len(images) != 1 or vectors):
            raise ValueError(f"the image architecture takes one camera input, got {self.inputs}")
        if len({shape[1:] for _, shape in images}) > 1:
            raise ValueError(f"cameras of one ensemble must share one image size, got {images}")
        if self.head == "regression":
            if len(self.action_bound) != self.action_dim or min(self.action_bound, default=0.0) <= 0:
                raise ValueError(f"a regression head needs {self.action_dim} positive action bounds")
        if self.architecture == "image_cont" and len(self.conv_channels) != 3:
            raise ValueError(f"image_cont has three convolutions, got conv_channels {self.conv_channels}")
        if not (math.isfinite(self.prior_scale) and self.prior_scale >= 0.0):
            raise ValueError(f"prior_scale must be a finite number >= 0, got {self.prior_scale!r}")
        if self.prior_unit is not False and (self.prior_unit is not True or not self.prior_scale):
            raise ValueError(f"prior_unit is true or false, and true needs prior_scale > 0, got {self.prior_unit!r}")
        if self.uncertainty_scale <= 0.0:
            scale = math.log(self.action_dim) if self.head == "categorical" else sum(b * b for b in self.action_bound)
            object.__setattr__(self, "uncertainty_scale", float(scale) if scale > 0 else 1.0)

    @property
    def image_inputs(self) -> list[tuple[str, tuple[int, ...]]]:
        return [(name, shape) for name, shape in self.inputs if name != VECTOR]

    @property
    def single_input(self) -> bool:
        return len(self.inputs) == 1

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["inputs"] = [[name, list(shape)] for name, shape in self.inputs]
        if not self.prior_scale:  # files without a prior stay byte for byte as before the field existed
            del data["prior_scale"]
        if not self.prior_unit:
            del data["prior_unit"]
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EnsembleSpec:
        """Inverse of :meth:`to_dict`; also reads the first file format (one unnamed input)."""
        values = dict(data)
        if "observation_shape" in values:  # format 1: one input, categorical head
            shape = tuple(values.pop("observation_shape"))
            values["inputs"] = [["image" if len(shape) == 3 else VECTOR, list(shape)]]
            values["action_dim"] = values.pop("num_actions")
        values["inputs"] = tuple((name, tuple(shape)) for name, shape in values["inputs"])
        return cls(**values)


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
    """The M members of one architecture; ``forward`` returns ``(M, B, action_dim)``.

    Categorical heads return logits; regression heads return the bounded action means.
    """

    def __init__(self, spec: EnsembleSpec) -> None:
        super().__init__()
        self.spec = spec
        m, hidden = spec.members, spec.hidden
        self.conv: nn.Conv2d | None = None
        self.convs: nn.ModuleList | None = None
        """``image_cont``: per member, its three convolutions."""
        images = spec.image_inputs
        vector_size = sum(shape[0] for name, shape in spec.inputs if name == VECTOR)
        if spec.architecture == "vector":
            widths = [vector_size, hidden, hidden, spec.action_dim]
        elif spec.architecture == "image":
            channels, height, width = images[0][1]
            self.conv = nn.Conv2d(m * channels, m * 16, kernel_size=3, groups=m)
            widths = [16 * ((height - 2) // 2) * ((width - 2) // 2), hidden, spec.action_dim]
        else:
            channels = sum(shape[0] for _, shape in images)
            sizes = [channels, *spec.conv_channels]
            self.convs = nn.ModuleList(
                nn.ModuleList(nn.Conv2d(a, b, kernel_size=3, padding=1) for a, b in zip(sizes, sizes[1:], strict=False))
                for _ in range(m)
            )
            for conv in self.convs.modules():
                if isinstance(conv, nn.Conv2d):
                    conv.weight.data = conv.weight.data.contiguous(memory_format=torch.channels_last)
            widths = [spec.conv_channels[-1] * 64 + vector_size, 1024, 512, spec.action_dim]
        self.fc = nn.ModuleList(BatchedLinear(m, a, b) for a, b in zip(widths, widths[1:], strict=False))
        if spec.head == "regression":
            self.register_buffer("bound", torch.tensor(spec.action_bound, dtype=torch.float32))
        self.prior: EnsembleNet | None = None
        """The fixed random prior (``spec.prior_scale > 0``), made after the members' own layers, so
        those start as the prior-free ensemble's of the same seed; its parameters never train."""
        if spec.prior_scale:
            self.prior = EnsembleNet(dataclasses.replace(spec, prior_scale=0.0, prior_unit=False)).requires_grad_(False)
        if spec.prior_unit:
            self.register_buffer("prior_gain", torch.ones(m, 1, 1))

    @torch.no_grad()
    def calibrate_prior(self, obs: torch.Tensor | Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``prior_unit``: scale each member's prior output to a standard deviation of 1 over ``obs``.

        The standard deviation is over the states and outputs of the member's raw prior (a member
        whose prior is constant there keeps a gain of 1). Called once, before training; the gains
        are a buffer of the model file. Returns them, shape ``(M,)``.
        """
        if not self.spec.prior_unit or self.prior is None:
            raise ValueError("calibrate_prior needs an ensemble with prior_unit true")
        spread = self.prior.body(obs).flatten(1).std(dim=1)
        gain = torch.where(spread > 0, 1.0 / spread, torch.ones_like(spread))
        self.get_buffer("prior_gain").copy_(gain.view(-1, 1, 1))
        return gain

    def forward(self, obs: torch.Tensor | Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Outputs ``(M, B, action_dim)`` for a shared batch ``(B, ...)`` or per-member batches ``(M, B, ...)``.

        ``obs`` is a tensor for a single-input ensemble, else a mapping from input names to tensors.
        """
        out = self.body(obs)
        if self.prior is not None:
            prior = self.prior.body(obs)
            if self.spec.prior_unit:
                prior = prior * self.get_buffer("prior_gain")
            out = out + self.spec.prior_scale * prior
        if self.spec.head == "regression":
            out = torch.tanh(out) * self.get_buffer("bound")
        return out

    def body(self, obs: torch.Tensor | Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The members' outputs before the head's squashing: logits, or the pre-tanh action means."""
        spec = self.spec
        parts = {spec.inputs[0][0]: obs} if isinstance(obs, torch.Tensor) else dict(obs)
        first_name, first_shape = spec.inputs[0]
        per_member = parts[first_name].dim() == len(first_shape) + 2
        if spec.architecture == "vector":
            x = parts[VECTOR]  # (B, in) broadcasts over the members' weight stacks
        else:
            x = self._cnn(torch.cat([parts[n] for n, _ in spec.image_inputs], dim=-3), per_member)
            if VECTOR in parts:
                vector = parts[VECTOR]
                vector = vector if per_member else vector.unsqueeze(0).expand(spec.members, *vector.shape)
                x = torch.cat([x, vector], dim=-1)
        for layer in self.fc[:-1]:
            x = torch.relu(layer(x))
        return self.fc[-1](x)

    def _cnn(self, images: torch.Tensor, per_member: bool) -> torch.Tensor:
        m = self.spec.members
        if self.convs is not None:  # image_cont: one CNN per member, channels last
            features = []
            for i, member in enumerate(self.convs):
                assert isinstance(member, nn.ModuleList)
                x = (images[i] if per_member else images).contiguous(memory_format=torch.channels_last)
                for conv in member:
                    x = torch.max_pool2d(torch.relu(conv(x)), 2)
                features.append(nn.functional.adaptive_avg_pool2d(x, 8).flatten(1))
            return torch.stack(features)  # (M, B, n)
        if per_member:  # member i's images go to convolution group i
            b = images.shape[1]
            x = images.transpose(0, 1).reshape(b, -1, *images.shape[3:])
        else:
            b = images.shape[0]
            x = images.repeat(1, m, 1, 1)
        assert self.conv is not None
        x = torch.max_pool2d(torch.relu(self.conv(x)), 2)
        return x.reshape(b, m, -1).transpose(0, 1)  # (M, B, n)


def mean_distribution(logits: torch.Tensor) -> torch.Tensor:
    """Average of the members' categorical distributions: ``(M, B, d) -> (B, d)``."""
    return torch.softmax(logits, dim=-1).mean(dim=0)


def entropy(probs: torch.Tensor) -> torch.Tensor:
    """Entropy in nats of each row of ``probs`` (``0 log 0 = 0``)."""
    return -(probs * torch.log(probs.clamp_min(1e-12))).sum(dim=-1)


def disagreement(means: torch.Tensor) -> torch.Tensor:
    """Sum over action dimensions of the members' variance: ``(M, B, a) -> (B,)``."""
    return means.var(dim=0, unbiased=False).sum(dim=-1)


class ReactiveEnsemble:
    """Inference wrapper: observations in, ensemble action and uncertainty out (numpy).

    Satisfies :class:`wtp_reactive.ReactivePolicy`.
    """

    def __init__(self, net: EnsembleNet) -> None:
        self.net = net.eval()
        self.spec = net.spec

    @property
    def uncertainty_scale(self) -> float:
        """The largest possible uncertainty (stored in the model file)."""
        return self.spec.uncertainty_scale

    def tensors(self, observations: Observation) -> torch.Tensor | dict[str, torch.Tensor]:
        """A batch of observations as the network's input, shapes checked against the spec."""
        spec = self.spec
        if not isinstance(observations, Mapping):
            if not spec.single_input:
                raise ValueError(f"this ensemble takes named parts {[n for n, _ in spec.inputs]}, got one array")
            observations = {spec.inputs[0][0]: observations}
        elif spec.single_input and len(observations) == 1:
            observations = {spec.inputs[0][0]: next(iter(observations.values()))}
        out: dict[str, torch.Tensor] = {}
        for name, shape in spec.inputs:
            if name not in observations:
                raise ValueError(f"observation lacks the part {name!r}; it has {sorted(observations)}")
            tensor = torch.as_tensor(np.asarray(observations[name], dtype=np.float32))
            if tuple(tensor.shape[1:]) != shape:
                raise ValueError(
                    f"observation part {name!r} must have shape (B, {', '.join(map(str, shape))}), "
                    f"got {tuple(tensor.shape)}"
                )
            out[name] = tensor
        return out[spec.inputs[0][0]] if spec.single_input else out

    def predict(self, observations: Observation) -> tuple[np.ndarray, np.ndarray]:
        """Actions and uncertainties ``(B,)`` float64 for a batch.

        Actions are ``(B,)`` int64 for a categorical head, ``(B, a)`` float32 for a regression head.
        """
        inputs = self.tensors(observations)
        with torch.inference_mode():
            out = self.net(inputs)
            if self.spec.head == "categorical":
                probs = mean_distribution(out)
                return probs.argmax(dim=-1).numpy().astype(np.int64), entropy(probs).numpy().astype(np.float64)
            return out.mean(dim=0).numpy(), disagreement(out).numpy().astype(np.float64)

    def act(self, observation: Observation) -> ReactiveOutput:
        """The ensemble action and uncertainty for one observation."""
        batch: Observation
        if isinstance(observation, Mapping):
            batch = {k: np.asarray(v)[None] for k, v in observation.items()}
        else:
            batch = np.asarray(observation)[None]
        return self._outputs(*self.predict(batch))[0]

    def act_many(self, observations: list[Observation]) -> list[ReactiveOutput]:
        """:meth:`act` for several observations in one forward pass (the network's weights read once, not once
        each; equal to one call each up to the rounding of the batched matrix products)."""
        batch: Observation
        if observations and isinstance(observations[0], Mapping):
            batch = {k: np.stack([np.asarray(o[k]) for o in observations]) for k in observations[0]}
        else:
            batch = np.stack([np.asarray(o) for o in observations])
        return self._outputs(*self.predict(batch))

    def _outputs(self, actions: np.ndarray, uncertainty: np.ndarray) -> list[ReactiveOutput]:
        if self.spec.head == "categorical":
            return [ReactiveOutput(int(a), float(u)) for a, u in zip(actions, uncertainty, strict=True)]
        return [ReactiveOutput(tuple(float(v) for v in a), float(u)) for a, u in zip(actions, uncertainty, strict=True)]


def spec_for(
    observation_parts: Mapping[str, tuple[int, ...]],
    action_space: Any,
    members: int = 4,
    prior_scale: float = 0.0,
    prior_unit: bool = False,
) -> EnsembleSpec:
    """The paper's architecture for an env's observation parts and action space.

    Discrete actions: ``image`` for one camera, ``vector`` otherwise. Continuous actions:
    ``image_cont`` (a regression head bounded by the action box).
    """
    inputs = tuple((name, tuple(int(s) for s in shape)) for name, shape in observation_parts.items())
    has_camera = any(name != VECTOR for name in observation_parts)
    if hasattr(action_space, "n"):
        architecture = "image" if has_camera else "vector"
        return EnsembleSpec(
            architecture, inputs, int(action_space.n), members=members, prior_scale=prior_scale, prior_unit=prior_unit
        )
    bound = tuple(float(b) for b in np.maximum(np.abs(action_space.low), np.abs(action_space.high)))
    return EnsembleSpec(
        "image_cont",
        inputs,
        len(bound),
        head="regression",
        action_bound=bound,
        members=members,
        prior_scale=prior_scale,
        prior_unit=prior_unit,
    )
