"""The reactive policy while the meta-policy trains: joint training, and a deliberately worsened ensemble.

Joint training (the paper's joint-training experiment and hyperparameter table): every world step
of a plan option puts the pair (observation of the state the plan was executed from, the
planner's action) into a buffer of the last 10,000 pairs; every 2,048 PPO steps (one rollout) all
ensemble members are behaviour-cloned on the whole buffer for 3 epochs, batch 64, learning rate
1e-4, with one Adam optimiser kept across updates. The ensemble is fixed between two updates, so
the meta-env's reactive memo holds only within one rollout: the trainer empties it at every
update. Plans do not depend on the ensemble, so the plan memo stays as in every other run. Both
are exact: the same policy and ensemble weights with the memos as without
(``tests/training/test_experiments.py``); without the memos Box Push would search again the
plan calls that are repeats, most of them (``train.json: plan_cache``; docs/benchmarks.md).

Worsening (beyond the paper): :func:`degrade` adds Gaussian noise to every weight of the
ensemble, of ``level`` times that tensor's standard deviation (seeded), to model a reactive policy
that becomes worse after the meta-policy has converged.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import torch

from wtp_meta.mdp import MetaEnv
from wtp_reactive import BCConfig, EnsembleNet, ReactiveEnsemble, train_behaviour_cloning
from wtp_sim import TaskEnv
from wtp_sim.interface.records import Action

BUFFER_SIZE = 10_000
JOINT_BC = BCConfig(epochs=3, batch_size=64, learning_rate=1e-4)


class JointTrainer:
    """Collects the planner's state-action pairs from a meta-env and behaviour-clones the ensemble on them."""

    def __init__(self, ensemble: ReactiveEnsemble, env: MetaEnv, seed: int) -> None:
        self.ensemble = ensemble
        self.net: EnsembleNet = ensemble.net
        self.seed = seed
        self.buffer: deque[tuple[dict[str, np.ndarray], Action]] = deque(maxlen=BUFFER_SIZE)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=JOINT_BC.learning_rate)
        self.updates = 0
        self.env = env
        env.before_planned_step = self._collect

    def _collect(self, world: TaskEnv, action: Action) -> None:
        parts = world.observation_parts(world.observation())
        self.buffer.append(({k: np.asarray(v, np.float32) for k, v in parts.items()}, action))

    def update(self) -> list[float]:
        """One joint-training update on the whole buffer (nothing happens while it is empty)."""
        if len(self.buffer) < JOINT_BC.batch_size:
            return []
        names = list(self.buffer[0][0])
        observations = {name: np.stack([obs[name] for obs, _ in self.buffer]) for name in names}
        actions = np.asarray([a for _, a in self.buffer])
        self.updates += 1
        losses = train_behaviour_cloning(
            self.net, observations, actions, JOINT_BC, seed=self.seed * 1_000 + self.updates, optimizer=self.optimizer
        )
        self.net.eval()
        self.env.reactive.clear()  # its outputs were those of the ensemble before this update
        return losses

    def callback(self) -> Any:
        """An SB3 callback that calls :meth:`update` at the end of every rollout (every ``n_steps`` = 2,048)."""
        from stable_baselines3.common.callbacks import BaseCallback

        trainer = self

        class _JointCallback(BaseCallback):
            def _on_step(self) -> bool:
                return True

            def _on_rollout_end(self) -> None:
                trainer.update()

        return _JointCallback()


def degrade(net: EnsembleNet, level: float, seed: int) -> EnsembleNet:
    """A copy of ``net`` with Gaussian noise of ``level`` x (each tensor's std) added to every parameter."""
    copy = EnsembleNet(net.spec)
    copy.load_state_dict(net.state_dict())
    generator = torch.Generator().manual_seed(10_007 * seed + 17)
    with torch.no_grad():
        for parameter in copy.parameters():
            scale = float(parameter.std()) if parameter.numel() > 1 else float(parameter.abs().mean())
            noise = torch.randn(parameter.shape, generator=generator) * (level * scale)
            parameter.add_(noise.to(parameter.dtype))
    return copy.eval()
