"""How an env handles the actions of its ``Discrete`` or ``Box`` action space (:class:`ActionRules`).

* Actions (:data:`wtp_sim.interface.records.Action`): an ``int`` for a ``Discrete`` action space, a tuple
  of floats for a ``Box`` one. A ``Box`` action must be finite and of the right length; it is
  clipped to the box (per axis). Anything else is refused with a ``ValueError`` naming the
  valid set, and the world does not change.
* Action noise ``epsilon``: ``Discrete``: with probability ``epsilon`` a uniformly random action
  replaces the chosen one. ``Box``: Gaussian noise of variance ``epsilon`` on the action
  *normalised to [-1, 1]* is added to each component (standard deviation ``sqrt(epsilon)`` times
  the component's half-range), then the action is clipped again. The paper adds "Gaussian noise
  with variance epsilon to the action" of envs whose actions are normalised (Gymnasium-Robotics'
  Fetch takes actions in [-1, 1]); on this repository's displacement and joint-step actions the
  same variance in raw units (0.1: standard deviation 0.32 against Navigation's largest move of
  0.035 and Fetch's joint steps of 0.10-0.40) turned every action into a random full step, and
  every method, planning included, failed nearly every Navigation episode.
  ``info["executed_action"]`` says what ran.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from wtp_sim.env_config import EnvConfig
from wtp_sim.interface.records import Action


class ActionRules(gym.Env):
    """The action handling every env shares (module docstring); :class:`wtp_sim.base.TaskEnv` builds on it.

    A subclass sets ``action_space`` and may override a method (Navigation's actions are a disc).
    """

    name: ClassVar[str]
    config: EnvConfig
    action_space: gym.spaces.Discrete | gym.spaces.Box

    @property
    def discrete(self) -> bool:
        """Whether actions are indices (``Discrete``) rather than float vectors (``Box``)."""
        return isinstance(self.action_space, gym.spaces.Discrete)

    @property
    def action_dim(self) -> int:
        """Floats per action on the wire: 1 for a discrete action, the box's length otherwise."""
        return 1 if isinstance(self.action_space, gym.spaces.Discrete) else int(self.action_space.shape[0])

    def validate_action(self, action: Any) -> Action:
        """``action`` as the env's action type, or ValueError naming the valid set (module docstring)."""
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            n = int(space.n)
            if isinstance(action, np.ndarray) and action.size == 1:
                action = action.reshape(()).item()
            elif isinstance(action, (list, tuple)) and len(action) == 1:
                action = action[0]
            if isinstance(action, (float, np.floating)) and math.isfinite(action) and float(action).is_integer():
                action = int(action)
            if isinstance(action, bool) or not isinstance(action, (int, np.integer)) or not 0 <= action < n:
                raise ValueError(f"{self.name}: action must be an integer in [0, {n - 1}], got {action!r}")
            return int(action)
        dim = int(space.shape[0])
        try:
            values = np.asarray(action, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ValueError(f"{self.name}: action must be {dim} finite numbers, got {action!r}") from None
        if values.shape != (dim,) or not np.all(np.isfinite(values)):
            raise ValueError(
                f"{self.name}: action must be {dim} finite numbers (clipped to [{space.low.min():g}, "
                f"{space.high.max():g}] per axis), got {action!r}"
            )
        return tuple(float(v) for v in np.clip(values, space.low, space.high))

    def _perturb(self, action: Action) -> Action:
        if isinstance(self.action_space, gym.spaces.Discrete):
            if self.np_random.random() < self.config.noise:
                return self.random_action()
            return action
        space = self.action_space
        half_range = (space.high - space.low) / 2.0  # noise on the action normalised to [-1, 1]
        noise = self.np_random.normal(0.0, math.sqrt(self.config.noise), size=self.action_dim) * half_range
        return tuple(float(v) for v in np.clip(np.asarray(action) + noise, space.low, space.high))

    def random_action(self) -> Action:
        """A uniformly random action drawn from the env's own generator."""
        space = self.action_space
        if isinstance(space, gym.spaces.Discrete):
            return int(self.np_random.integers(int(space.n)))
        return tuple(float(v) for v in self.np_random.uniform(space.low, space.high))

    def decode_actions(self, values: Sequence[float], action_dim: int) -> tuple[Action, ...]:
        """Actions from a message's flat ``float64[]`` and ``action_dim``, each validated.

        Raises:
            ValueError: a wrong ``action_dim``, a length that is not a multiple of it, or an
                invalid action (the message names it and the valid set).
        """
        values = list(values)
        if values and action_dim != self.action_dim:
            raise ValueError(f"{self.name}: actions have dimension {self.action_dim}, got action_dim {action_dim}")
        if len(values) % self.action_dim:
            raise ValueError(f"{self.name}: {len(values)} action values are not a multiple of {self.action_dim}")
        dim = self.action_dim
        return tuple(self.validate_action(values[i : i + dim]) for i in range(0, len(values), dim))
