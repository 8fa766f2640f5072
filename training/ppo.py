"""PPO as the meta-policy trains with it: SB3's algorithm, its per-step Python overhead cut, bit for bit.

:func:`fast_ppo_update` (unchecked distributions, a lean gradient clip) and :data:`PPO_OPTIMIZER`
(foreach Adam), with :class:`training.rollout_policy.RolloutPolicy`, leave the trained weights
SB3's own (``tests/training/test_pipeline.py``); :class:`EpisodeLog` is the learning-curve callback.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import numpy as np

from training.config import ExperimentConfig
from wtp_meta.mdp import MetaEnv

Progress = Callable[[int], None]
"""Called with the number of PPO timesteps just completed."""


def set_single_thread() -> None:
    """One torch thread per process: faster than two here, and seeds run in parallel instead."""
    import torch

    torch.set_num_threads(1)


@contextlib.contextmanager
def fast_ppo_update():
    """Within the block, PPO's per-step Python overhead is cut without changing a bit (restored after).

    - torch distributions do not check their arguments. SB3 builds a ``Categorical`` for every
      PPO step and minibatch, and torch checks its logits and every sampled action against their
      constraints by default (docs/benchmarks.md, "Figures behind the code's choices"). The
      checks only raise on invalid input; a NaN logit still fails in the sampling.
    - ``torch.nn.utils.clip_grad_norm_``, which SB3's update calls after every minibatch, is
      :func:`_clip_grad_norm`: the same foreach kernels torch runs on CPU, without its grouping
      of the tensors by device and dtype.

    The trained weights are bit for bit those of SB3 without the block
    (``tests/training/test_pipeline.py``).
    """
    import torch
    from torch.distributions import Distribution

    before = Distribution._validate_args, torch.nn.utils.clip_grad_norm_
    Distribution.set_default_validate_args(False)
    torch.nn.utils.clip_grad_norm_ = _clip_grad_norm(before[1])
    try:
        yield
    finally:
        Distribution.set_default_validate_args(before[0])
        torch.nn.utils.clip_grad_norm_ = before[1]


def _clip_grad_norm(torch_clip: Callable[..., Any]) -> Callable[..., Any]:
    """``clip_grad_norm_`` for SB3's call (CPU tensors, 2-norm): torch's own steps, or torch's function otherwise."""
    import torch

    def clip(parameters: Any, max_norm: float, norm_type: float = 2.0, *args: Any, **kwargs: Any) -> Any:
        parameters = [parameters] if isinstance(parameters, torch.Tensor) else list(parameters)
        grads = [p.grad for p in parameters if p.grad is not None]
        if args or kwargs or float(norm_type) != 2.0 or not grads or any(g.device.type != "cpu" for g in grads):
            return torch_clip(parameters, max_norm, norm_type, *args, **kwargs)
        total_norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads, 2.0)), 2.0)
        torch._foreach_mul_(grads, torch.clamp(float(max_norm) / (total_norm + 1e-6), max=1.0))
        return total_norm

    return clip


PPO_OPTIMIZER = {"eps": 1e-5, "foreach": True}
"""The meta-policy's Adam: SB3's default (``eps`` 1e-5) with torch's foreach kernels, which torch
uses by default on GPUs only. The same arithmetic as the per-tensor loop, bit for bit
(``tests/training/test_pipeline.py``), at a third of its cost (cProfile of a Maze run)."""


def ppo_policy_kwargs(cfg: ExperimentConfig) -> dict[str, Any]:
    """The meta-policy's ``policy_kwargs``: SB3's default MLP (or ``net_width`` wide) and :data:`PPO_OPTIMIZER`."""
    widths = {} if cfg.net_width == 64 else {"net_arch": [cfg.net_width, cfg.net_width]}
    return {**widths, "optimizer_kwargs": dict(PPO_OPTIMIZER)}


def training_env(envs: list[MetaEnv], cfg: ExperimentConfig) -> Any:
    """What PPO trains on: the meta-envs (``cfg.n_envs`` of them) as SB3's VecEnv without its per-step copies
    (:class:`training.vec_env.MetaVecEnv`, SB3's ``Monitor`` + ``DummyVecEnv`` bit for bit), or
    (normalize_reward) that in SB3's VecNormalize scaling its rewards only."""
    from training.vec_env import MetaVecEnv

    vec = MetaVecEnv(envs)
    if not cfg.normalize_reward:
        return vec
    from stable_baselines3.common.vec_env import VecNormalize

    return VecNormalize(vec, norm_obs=False, norm_reward=True, gamma=cfg.gamma)


class EpisodeLog:
    """Collects, per training episode, ``[timestep, return, success, reactive %, mean uncertainty]``; reports progress."""

    REPORT_EVERY = 1024

    def __init__(self, progress: Progress | None = None) -> None:
        self.records: list[list[float]] = []
        self.progress = progress
        self._uncertainty: dict[int, list[float]] = {}
        """Per env of the VecEnv, the uncertainties of its episode so far."""
        self._reported = 0

    def callback(self):
        from stable_baselines3.common.callbacks import BaseCallback

        log_ref = self

        class _Callback(BaseCallback):
            def _on_step(self) -> bool:
                for index, info in enumerate(self.locals["infos"]):
                    uncertainty = log_ref._uncertainty.setdefault(index, [])
                    decision = info.get("decision")
                    if decision is not None:
                        uncertainty.append(decision.uncertainty)
                    summary = info.get("episode_summary")
                    if summary is not None:
                        decisions = max(summary.meta_steps, 1)
                        log_ref.records.append(
                            [
                                self.num_timesteps,
                                round(summary.episode_return, 3),
                                int(summary.success),
                                round(100.0 * summary.option_counts[0] / decisions, 2),
                                float(np.mean(uncertainty)) if uncertainty else 0.0,
                            ]
                        )
                        log_ref._uncertainty[index] = []
                if log_ref.progress is not None:  # in whole REPORT_EVERY steps (a VecEnv step is n_envs)
                    due = self.num_timesteps // log_ref.REPORT_EVERY * log_ref.REPORT_EVERY
                    if due > log_ref._reported:
                        log_ref.progress(due - log_ref._reported)
                        log_ref._reported = due
                return True

        return _Callback()
