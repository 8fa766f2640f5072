"""PPO's update in numpy on one flat parameter vector: SB3's losses and Adam, not its rounding.

``--update flat`` (``ExperimentConfig.update``; the committed records use ``exact``,
:class:`training.ppo_update.MetaPPO`'s bit-for-bit path). For the meta-policy's two 64-wide tanh
MLPs and 64-sample minibatches, a torch update step is a few dozen tiny operations whose cost is
per-call overhead (about 0.9 ms a minibatch here, 320 minibatches per 2,048-step rollout:
docs/benchmarks.md). :class:`FlatUpdate` runs the same arithmetic as SB3's ``PPO.train`` at
``ent_coef`` 0 without value clipping or ``target_kl`` (the paper's settings):

* minibatches of ``batch_size`` drawn as SB3's ``RolloutBuffer.get`` draws them (one
  ``np.random.permutation`` of the flattened rollout per epoch, from the same global generator);
* per minibatch the advantages normalised (unbiased standard deviation + 1e-8), the clipped
  surrogate ``-mean(min(r A, clip(r) A))``, ``vf_coef * mse(returns, values)``, their gradients
  written out (:func:`loss_gradients`; ``min``'s tie, which holds whenever the ratio is inside the
  clip range, passes the whole gradient, as autograd's even split of it does);
* the gradient clipped to ``max_grad_norm`` (the 2-norm over all parameters, ``+1e-6``) and one
  Adam step (SB3's ``eps`` 1e-5, torch's bias-corrected update) on the flat vector at once.

The policy's parameters are views of that vector (:meth:`FlatUpdate.attach`), so the rollout's
torch sampling step reads the updated weights without a copy. Numpy's float32 kernels round
differently from torch's (the order of a matmul's sums, ``tanh``), so the weights drift from the
exact path's by rounding and then follow their own trajectory: the same algorithm, other
weights. ``tests/training/test_fast_training.py`` holds one minibatch's gradients and one update's
weights to the exact path's within float32 rounding.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from training.rollout_policy import Layers, RolloutPolicy


class FlatUpdateError(ValueError):
    """The policy or PPO settings are outside what the flat update computes."""


def _check(model: Any) -> None:
    policy = model.policy
    if not (isinstance(policy, RolloutPolicy) and policy.direct):
        raise FlatUpdateError("the flat update needs the default MLP policy on a Box observation and Discrete options")
    if float(model.ent_coef) != 0.0 or model.clip_range_vf is not None or model.target_kl is not None:
        raise FlatUpdateError(
            "the flat update computes PPO at ent_coef 0 without value clipping or target_kl "
            f"(got ent_coef {model.ent_coef}, clip_range_vf {model.clip_range_vf}, target_kl {model.target_kl}); "
            "use update=exact for those"
        )


class _Net:
    """One MLP (``Layers``: a Linear or None for tanh) as numpy views of the flat vector."""

    def __init__(self, layers: Layers, weights: dict[int, np.ndarray], grads: dict[int, np.ndarray]) -> None:
        self.steps: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None] = []
        for layer in layers:
            if layer is None:
                self.steps.append(None)
            else:
                w, b = id(layer.weight), id(layer.bias)
                self.steps.append((weights[w], weights[b], grads[w], grads[b]))

    def forward(self, x: np.ndarray) -> list[np.ndarray]:
        """The input of every layer and, last, the output."""
        trace = [x]
        for step in self.steps:
            x = np.tanh(x) if step is None else x @ step[0].T + step[1]
            trace.append(x)
        return trace

    def backward(self, grad: np.ndarray, trace: list[np.ndarray]) -> None:
        """Write each layer's weight and bias gradient (the network's input needs none)."""
        for i in reversed(range(len(self.steps))):
            step = self.steps[i]
            if step is None:
                out = trace[i + 1]
                grad = grad * (1.0 - out * out)
                continue
            weight, _bias, weight_grad, bias_grad = step
            np.matmul(grad.T, trace[i], out=weight_grad)
            np.sum(grad, axis=0, out=bias_grad)
            if i > 0:
                grad = grad @ weight


def loss_gradients(
    pi: _Net,
    vf: _Net,
    observations: np.ndarray,
    actions: np.ndarray,
    old_log_prob: np.ndarray,
    advantages: np.ndarray,
    returns: np.ndarray,
    clip_range: float,
    vf_coef: float,
    normalize_advantage: bool,
) -> None:
    """Write the gradients of SB3's PPO loss (``ent_coef`` 0, no value clipping) on one minibatch."""
    n = len(actions)
    rows = np.arange(n)
    trace_pi = pi.forward(observations)
    logits = trace_pi[-1]
    top = logits.max(axis=1, keepdims=True)
    shifted = logits - top
    exp = np.exp(shifted)
    total = exp.sum(axis=1, keepdims=True)
    log_prob = shifted[rows, actions] - np.log(total[:, 0])
    if normalize_advantage and n > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std(ddof=1) + 1e-8)
    ratio = np.exp(log_prob - old_log_prob)
    surrogate = advantages * ratio
    clipped = advantages * np.clip(ratio, 1.0 - clip_range, 1.0 + clip_range)
    in_range = (ratio >= 1.0 - clip_range) & (ratio <= 1.0 + clip_range)
    # d(-mean(min(surrogate, clipped)))/d ratio: through the surrogate where it is the smaller, through the
    # clipped term where the ratio is inside the range (there the two are equal and the whole gradient passes)
    passes = in_range | (surrogate < clipped)
    to_ratio = np.where(passes, advantages * np.float32(-1.0 / n), np.float32(0.0))
    to_log_prob = to_ratio * ratio
    to_logits = (exp / total) * -to_log_prob[:, None]
    to_logits[rows, actions] += to_log_prob
    pi.backward(to_logits.astype(np.float32, copy=False), trace_pi)
    trace_vf = vf.forward(observations)
    values = trace_vf[-1][:, 0]
    to_values = (np.float32(2.0 * vf_coef / n) * (values - returns))[:, None]
    vf.backward(to_values, trace_vf)


class FlatUpdate:
    """SB3's PPO update (module docstring) on a flat float32 vector that the policy's parameters view."""

    def __init__(self, model: Any) -> None:
        _check(model)
        policy: RolloutPolicy = model.policy
        params = list(policy.parameters())
        sizes = [p.numel() for p in params]
        self.theta = np.concatenate([p.detach().numpy().ravel() for p in params]).astype(np.float32)
        self.grad = np.zeros_like(self.theta)
        self.m = np.zeros_like(self.theta)
        self.v = np.zeros_like(self.theta)
        self.t = 0
        offsets = np.cumsum([0, *sizes])
        weights = {
            id(p): self.theta[a:b].reshape(p.shape) for p, a, b in zip(params, offsets[:-1], offsets[1:], strict=True)
        }
        grads = {
            id(p): self.grad[a:b].reshape(p.shape) for p, a, b in zip(params, offsets[:-1], offsets[1:], strict=True)
        }
        self.pi = _Net(policy.pi_layers, weights, grads)
        self.vf = _Net(policy.vf_layers, weights, grads)
        self.params, self.views = params, [weights[id(p)] for p in params]
        self.attach()

    def attach(self) -> None:
        """Make the policy's parameters views of the flat vector (the sampling step then reads its weights)."""
        with torch.no_grad():
            for param, view in zip(self.params, self.views, strict=True):
                param.data = torch.from_numpy(view)

    def detach(self) -> None:
        """Give every parameter its own storage again (before saving, or training on with another update)."""
        with torch.no_grad():
            for param in self.params:
                param.data = param.data.clone()

    def train(self, model: Any) -> None:
        """One PPO update from ``model.rollout_buffer`` (the body of ``PPO.train``)."""
        buffer = model.rollout_buffer
        size = buffer.buffer_size * buffer.n_envs

        def flat(array: np.ndarray) -> np.ndarray:
            """Env-major rows, as SB3's ``swap_and_flatten`` (which ``RolloutBuffer.get`` applies in place once)."""
            rows = array if buffer.generator_ready else array.swapaxes(0, 1)
            return rows.reshape(size, -1).astype(np.float32, copy=False)

        observations = flat(buffer.observations)
        actions = flat(buffer.actions).reshape(size).astype(np.int64)
        old_log_prob, advantages, returns = (
            flat(array).reshape(size) for array in (buffer.log_probs, buffer.advantages, buffer.returns)
        )
        clip_range = float(model.clip_range(model._current_progress_remaining))
        lr = float(model.lr_schedule(model._current_progress_remaining))
        beta1, beta2 = (float(b) for b in model.policy.optimizer.defaults["betas"])
        eps = float(model.policy.optimizer.defaults["eps"])
        for _ in range(model.n_epochs):
            indices = np.random.permutation(size)  # RolloutBuffer.get's draw
            for start in range(0, size, model.batch_size):
                batch = indices[start : start + model.batch_size]
                loss_gradients(
                    self.pi,
                    self.vf,
                    observations[batch],
                    actions[batch],
                    old_log_prob[batch],
                    advantages[batch],
                    returns[batch],
                    clip_range,
                    float(model.vf_coef),
                    bool(model.normalize_advantage),
                )
                self._clip(float(model.max_grad_norm))
                self._adam(lr, beta1, beta2, eps)
            model._n_updates += 1
        model.logger.record("train/n_updates", model._n_updates, exclude="tensorboard")
        model.logger.record("train/clip_range", clip_range)

    def _clip(self, max_norm: float) -> None:
        """Scale the gradient down to 2-norm ``max_norm`` (``clip_grad_norm_``: ``max_norm / (norm + 1e-6)``, at most 1)."""
        norm = float(np.sqrt(np.dot(self.grad, self.grad)))
        scale = min(max_norm / (norm + 1e-6), 1.0)
        if scale < 1.0:
            self.grad *= np.float32(scale)

    def _adam(self, lr: float, beta1: float, beta2: float, eps: float) -> None:
        """One Adam step on the flat vector (torch's bias-corrected form, no weight decay)."""
        grad = self.grad
        self.t += 1
        self.m *= np.float32(beta1)
        self.m += np.float32(1.0 - beta1) * grad
        self.v *= np.float32(beta2)
        self.v += np.float32(1.0 - beta2) * (grad * grad)
        step = lr / (1.0 - beta1**self.t)
        denom = np.sqrt(self.v) / np.float32(np.sqrt(1.0 - beta2**self.t)) + np.float32(eps)
        self.theta -= np.float32(step) * (self.m / denom)
