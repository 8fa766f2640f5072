"""Behaviour cloning of the ensemble, and its model file.

Every member is trained on the same (observation, action) pairs, with cross-entropy for a
categorical head and mean squared error for a regression head, but from its own random
initialisation and with its own minibatch order, which is what makes members disagree off the
training distribution. All members step together: one forward, one loss (the sum of the
members' mean losses), one optimiser step.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from wtp_reactive.ensemble import EnsembleNet, EnsembleSpec, Observation, ReactiveEnsemble

FILE_FORMAT = "wtp-reactive-ensemble/2"
READABLE_FORMATS = ("wtp-reactive-ensemble/1", FILE_FORMAT)
"""Format 1 (one unnamed input, categorical head) is still read."""


class ModelFileError(RuntimeError):
    """A model file that is missing, unreadable, or not a wtp reactive ensemble."""


@dataclass(frozen=True)
class BCConfig:
    """Behaviour-cloning hyperparameters (paper: 30 epochs, batch 64, cross-entropy or MSE)."""

    epochs: int = 30
    """Passes over the data set."""
    batch_size: int = 64
    """Minibatch size per member."""
    learning_rate: float = 1e-3
    """Adam learning rate (the paper gives none for pretraining; 1e-4 for joint training)."""
    bootstrap: bool = False
    """Bootstrapped ensemble (issue 22's improvement rows, not the paper's method): each member is
    fit on its own resample of the data set, ``N`` states drawn with replacement once (about 63% of
    them distinct), so members disagree more where the data are thin. Off: every member sees every
    state, in its own order (the paper)."""


def train_behaviour_cloning(
    net: EnsembleNet,
    observations: Observation,
    actions: np.ndarray,
    config: BCConfig | None = None,
    seed: int = 0,
    optimizer: torch.optim.Optimizer | None = None,
) -> list[float]:
    """Fit every member to ``actions`` (cross-entropy or MSE, by the head), in place.

    Args:
        net: the ensemble to train.
        observations: ``(N, *shape)`` float array, or named parts of ``N`` rows each.
        actions: ``(N,)`` integer labels in ``[0, d)`` (categorical) or ``(N, a)`` targets (regression).
        config: epochs, batch size, learning rate.
        seed: seeds the members' minibatch orders.
        optimizer: reuse an optimiser across calls (joint training); default a fresh Adam.

    Returns:
        The mean training loss of each epoch.
    """
    config = config or BCConfig()
    inputs = ReactiveEnsemble(net).tensors(observations)
    parts = {net.spec.inputs[0][0]: inputs} if isinstance(inputs, torch.Tensor) else inputs
    n = len(next(iter(parts.values())))
    if n == 0:
        return []
    if len(actions) != n:
        raise ValueError(f"observations and actions differ in length: {n} vs {len(actions)}")
    spec = net.spec
    if spec.head == "categorical":
        labels = torch.as_tensor(np.asarray(actions, dtype=np.int64))
        if labels.min() < 0 or labels.max() >= spec.action_dim:
            raise ValueError(f"action labels must lie in [0, {spec.action_dim - 1}]")
    else:
        labels = torch.as_tensor(np.asarray(actions, dtype=np.float32))
        if tuple(labels.shape[1:]) != (spec.action_dim,):
            raise ValueError(f"regression targets must have shape (N, {spec.action_dim}), got {tuple(labels.shape)}")
    m = spec.members
    # The fused CPU kernel makes the optimiser step ~2x cheaper than the default for-each path.
    optimizer = optimizer or torch.optim.Adam(net.parameters(), lr=config.learning_rate, fused=True)
    generator = torch.Generator().manual_seed(seed)
    net.train()
    history = []
    batches = max(1, n // config.batch_size)
    samples = member_samples(n, m, generator) if config.bootstrap else None
    for _ in range(config.epochs):
        orders = torch.stack([torch.randperm(n, generator=generator) for _ in range(m)])  # (M, N)
        if samples is not None:  # each member's epoch runs over its own resample, in a fresh order
            orders = torch.gather(samples, 1, orders)
        total = 0.0
        for b in range(batches):
            idx = orders[:, b * config.batch_size : (b + 1) * config.batch_size]  # (M, B)
            batch = {name: tensor[idx] for name, tensor in parts.items()}  # per-member minibatches
            out = net(batch)  # (M, B, d)
            if spec.head == "categorical":
                loss = nn.functional.cross_entropy(out.reshape(-1, out.shape[-1]), labels[idx].reshape(-1)) * m
            else:
                loss = nn.functional.mse_loss(out, labels[idx]) * m
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) / m
        history.append(total / batches)
    net.eval()
    return history


def member_samples(n: int, members: int, generator: torch.Generator) -> torch.Tensor:
    """``(members, n)`` row indices: per member, ``n`` draws with replacement from ``range(n)`` (a bootstrap resample)."""
    return torch.randint(0, n, (members, n), generator=generator)


def save_ensemble(net: EnsembleNet, path: str | os.PathLike, metadata: dict[str, Any] | None = None) -> None:
    """Write the ensemble to ``path`` atomically (a crash leaves the old file or none)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FILE_FORMAT,
        "spec": net.spec.to_dict(),
        "state_dict": net.state_dict(),
        "metadata": metadata or {},
    }
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(payload, handle)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_ensemble(path: str | os.PathLike) -> tuple[ReactiveEnsemble, dict[str, Any]]:
    """Read an ensemble written by :func:`save_ensemble`; returns it and its metadata.

    Raises:
        ModelFileError: the file is missing, truncated, or not a wtp ensemble.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"reactive ensemble file not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt archive
        raise ModelFileError(f"reactive ensemble file {path} is corrupt or unreadable ({type(exc).__name__})") from exc
    if not isinstance(payload, dict) or payload.get("format") not in READABLE_FORMATS:
        raise ModelFileError(f"{path} is not a wtp reactive ensemble (expected format {FILE_FORMAT!r})")
    try:
        net = EnsembleNet(EnsembleSpec.from_dict(payload["spec"]))
        net.load_state_dict(payload["state_dict"])
    except Exception as exc:
        raise ModelFileError(f"reactive ensemble file {path} does not match its own spec ({exc})") from exc
    return ReactiveEnsemble(net), dict(payload.get("metadata", {}))
