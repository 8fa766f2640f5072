"""PPO's update step with its gradients written out: SB3's losses and autograd's own kernels, bit for bit.

SB3's ``PPO.train`` runs, for each 64-sample minibatch, the policy's forward pass under autograd,
the clipped surrogate and value losses, ``loss.backward()``, the gradient clip and Adam. For the
meta-policy's two small tanh MLPs that is a few dozen tiny tensor operations whose cost is mostly
per-operation overhead: recording and walking autograd's graph, a ``Categorical``, the logger's
``.item()`` reads. :class:`MetaPPO` computes the same gradients without a graph: the forward pass
as :class:`training.rollout_policy.RolloutPolicy` runs it, then, node by node in the order
autograd visits them, the backward formula autograd applies, with the same ATen kernels on the
same operands (``tanh_backward``, ``mse_loss_backward``, the ``mm`` calls of ``addmm``'s formulas
in the operand layouts autograd picks for a ``Linear``, the ``sum_to`` reduction of the bias,
``min``'s even split of a tie and ``clamp``'s mask). The entropy term is left out only where it
is multiplied by ``ent_coef == 0``: autograd then adds zeros to the logits' gradient. The gradients,
and after the same clip and the same Adam the weights, are SB3's bit for bit
(``tests/training/test_ppo_update.py`` on minibatches with ties and clipped ratios,
``tests/training/test_pipeline.py`` on a whole training run).

Anything else (another architecture or action space, an entropy bonus, value clipping,
``target_kl``) runs SB3's own ``train``. The direct path records only ``train/n_updates`` and
``train/clip_range`` to SB3's logger, which the meta-policy's training never prints.
"""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.type_aliases import RolloutBufferSamples
from torch.nn import functional

from training.rollout_policy import Layers, RolloutPolicy

_MEAN = 1
"""``torch.nn._reduction``'s enum for ``reduction="mean"``, as ``F.mse_loss`` passes it to ATen."""


def forward_trace(x: torch.Tensor, layers: Layers) -> list[torch.Tensor]:
    """The input of every layer and, last, the output: ``trace[i]`` enters ``layers[i]``."""
    trace = [x]
    for layer in layers:
        x = torch.tanh(x) if layer is None else functional.linear(x, layer.weight, layer.bias)
        trace.append(x)
    return trace


def backward_trace(grad: torch.Tensor, layers: Layers, trace: list[torch.Tensor]) -> None:
    """Set each layer's ``weight.grad`` and ``bias.grad`` from the gradient of the output, as autograd would.

    A 2-D ``functional.linear`` is ``addmm(bias, x, weight.t())``. Autograd's formulas then give
    the weight (a column-major ``mat2``) ``grad.t().mm(x)`` (transposed twice: by
    ``mm_mat2_backward`` and by the ``t`` node), the row-major input ``grad.mm(weight)``, and the
    bias ``grad`` reduced by ``sum_to`` to its shape; a ``tanh`` its ``tanh_backward``. The
    network's input needs no gradient.
    """
    for i in reversed(range(len(layers))):
        layer = layers[i]
        if layer is None:
            grad = torch.ops.aten.tanh_backward(grad, trace[i + 1])
            continue
        layer.bias.grad = grad.sum([0], keepdim=True).view(layer.bias.shape)
        layer.weight.grad = grad.t().mm(trace[i])
        if i > 0:
            grad = grad.mm(layer.weight)


def surrogate_gradients(
    data: RolloutBufferSamples, policy: RolloutPolicy, clip_range: float, vf_coef: float, normalize_advantage: bool
) -> None:
    """Set the gradients of SB3's PPO loss (``ent_coef`` 0, no value clipping) on one minibatch."""
    actions = data.actions.long().flatten().unsqueeze(-1)
    with torch.no_grad():
        features = data.observations.float().flatten(1)  # preprocess_obs of a Box, then FlattenExtractor
        pi, vf = forward_trace(features, policy.pi_layers), forward_trace(features, policy.vf_layers)
        logits = pi[-1]
        lse = logits.logsumexp(dim=-1, keepdim=True)
        normalized = logits - lse  # Categorical(logits=...).logits
        log_prob = normalized.gather(-1, actions).squeeze(-1)  # its log_prob
        advantages = data.advantages
        if normalize_advantage and len(advantages) > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        ratio = torch.exp(log_prob - data.old_log_prob)
        surrogate = advantages * ratio
        clipped = advantages * torch.clamp(ratio, 1 - clip_range, 1 + clip_range)

        # policy_loss = -min(surrogate, clipped).mean(): NegBackward, MeanBackward, then min's split.
        grad = torch.full_like(ratio, -1.0) / ratio.numel()
        shared = torch.where(surrogate == clipped, grad / 2, grad)
        to_surrogate = shared.masked_fill(surrogate > clipped, 0)
        to_clipped = shared.masked_fill(surrogate < clipped, 0)
        in_range = (ratio >= 1 - clip_range).logical_and_(ratio <= 1 + clip_range)
        to_ratio = to_surrogate * advantages + torch.where(in_range, to_clipped * advantages, _zero(grad))
        to_log_prob = to_ratio * ratio  # ExpBackward: grad * result
        to_normalized = torch.zeros_like(normalized).scatter_add_(-1, actions, to_log_prob.unsqueeze(-1))
        to_lse = (-to_normalized).sum([1], keepdim=True)  # SubBackward's other, then sum_to
        to_logits = to_normalized + to_lse * (logits - lse).exp()  # LogsumexpBackward
        backward_trace(to_logits, policy.pi_layers, pi)

        # vf_coef * mse_loss(returns, values): MulBackward, then mse_loss's gradient for its target.
        values = vf[-1].flatten()
        to_values = torch.ops.aten.mse_loss_backward(torch.tensor(float(vf_coef)), values, data.returns, _MEAN)
        backward_trace(to_values.view(vf[-1].shape), policy.vf_layers, vf)


def _zero(like: torch.Tensor) -> torch.Tensor:
    return torch.scalar_tensor(0.0, dtype=like.dtype, device=like.device)


class MetaPPO(PPO):
    """SB3's ``PPO`` whose update computes the loss's gradients directly (:func:`surrogate_gradients`).

    ``flat``, when set (``ExperimentConfig.update == "flat"``), runs the update instead:
    :class:`training.flat_update.FlatUpdate`, the same losses in numpy, rounded differently.
    """

    flat: Any = None

    def direct_update(self) -> bool:
        """Whether :meth:`train` takes the direct path (else it is SB3's own)."""
        policy = self.policy
        return (
            isinstance(policy, RolloutPolicy)
            and policy.direct
            and float(self.ent_coef) == 0.0
            and self.clip_range_vf is None
            and self.target_kl is None
        )

    def train(self) -> None:
        if self.flat is not None:
            return self.flat.train(self)
        if not self.direct_update():
            return super().train()
        policy: Any = self.policy
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        clip_range = float(self.clip_range(self._current_progress_remaining))  # type: ignore[operator]
        for _ in range(self.n_epochs):
            for data in self.rollout_buffer.get(self.batch_size):
                surrogate_gradients(data, policy, clip_range, self.vf_coef, self.normalize_advantage)
                torch.nn.utils.clip_grad_norm_(policy.parameters(), self.max_grad_norm)
                policy.optimizer.step()
            self._n_updates += 1
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
