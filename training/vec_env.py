"""The one meta-env PPO trains on, as SB3's VecEnv, without SB3's per-step wrapping (bit for bit).

SB3 wraps a single gymnasium env in a ``Monitor`` and a ``DummyVecEnv``. Per step these copy the
observation into a buffer and out again, copy the reward into a float32 buffer, and deep-copy the
step's info dicts; the Monitor adds the episode's return and length to the info for SB3's console
log (``ep_info_buffer``), which the meta-policy's training does not log (its learning curve is
:class:`training.ppo.EpisodeLog`'s). :class:`SingleMetaVecEnv` does what ``DummyVecEnv`` does for
one env (the same reset seeds and options, the same float32 rewards, ``TimeLimit.truncated`` and
``terminal_observation`` in the infos, the automatic reset), handing out fresh arrays instead of
copies of its buffers and the step's info dict itself (each step makes a new one). The trained
weights and learning curves are SB3's own (``tests/training/test_pipeline.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn


class SingleMetaVecEnv(VecEnv):
    """``DummyVecEnv([lambda: env])`` for one env with a Box observation space (module docstring)."""

    def __init__(self, env: gym.Env) -> None:
        space = env.observation_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"SingleMetaVecEnv needs a Box observation space, got {space!r}")
        self.env = env
        self._dtype, self._shape = space.dtype, (1, *space.shape)
        super().__init__(1, space, env.action_space)
        self.metadata = env.metadata
        self._actions: np.ndarray | None = None

    def _batch(self, obs: Any) -> np.ndarray:
        """The observation as a new ``(1, ...)`` array of the space's dtype (DummyVecEnv's buffer cast)."""
        return np.array(obs, dtype=self._dtype).reshape(self._shape)

    def reset(self) -> VecEnvObs:
        options = {"options": self._options[0]} if self._options[0] else {}
        obs, self.reset_infos[0] = self.env.reset(seed=self._seeds[0], **options)
        self._reset_seeds()  # seeds and options are used once, as DummyVecEnv does
        self._reset_options()
        return self._batch(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_wait() without step_async()"
        obs, reward, terminated, truncated, info = self.env.step(self._actions[0])
        done = bool(terminated or truncated)
        info["TimeLimit.truncated"] = bool(truncated and not terminated)
        if done:
            info["terminal_observation"] = np.array(obs)  # a copy: the env may reuse its array
            obs, self.reset_infos[0] = self.env.reset()
        rewards = np.array([reward], dtype=np.float32)
        return self._batch(obs), rewards, np.array([done]), [info]

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.env, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for _ in self._indices(indices):
            setattr(self.env, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        return [getattr(self.env, method_name)(*method_args, **kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        from stable_baselines3.common import env_util

        return [env_util.is_wrapped(self.env, wrapper_class) for _ in self._indices(indices)]

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        found = self._get_indices(indices)
        chosen = list(found)
        if any(i != 0 for i in chosen):
            raise IndexError(f"SingleMetaVecEnv has one env (index 0), got indices {indices!r}")
        return chosen
