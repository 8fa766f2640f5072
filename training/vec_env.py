"""The meta-envs PPO trains on, as SB3's VecEnv, without SB3's per-step wrapping (bit for bit).

SB3 wraps a single gymnasium env in a ``Monitor`` and a ``DummyVecEnv``. Per step these copy the
observation into a buffer and out again, copy the reward into a float32 buffer, and deep-copy the
step's info dicts; the Monitor adds the episode's return and length to the info for SB3's console
log (``ep_info_buffer``), which the meta-policy's training does not log (its learning curve is
:class:`training.ppo.EpisodeLog`'s). :class:`MetaVecEnv` does what ``DummyVecEnv`` does for
its envs (the same reset seeds and options, the same float32 rewards, ``TimeLimit.truncated`` and
``terminal_observation`` in the infos, the automatic reset), handing out fresh arrays instead of
copies of its buffers and the step's info dict itself (each step makes a new one). The trained
weights and learning curves are SB3's own (``tests/training/test_pipeline.py``).

With N envs (``ExperimentConfig.n_envs``), PPO collects ``n_steps / N`` steps from each per rollout,
with one batched policy call per step of all N. Meta-envs that share one reactive memo
(``training.pipeline.training_meta_envs``) run their options in turn and then get the reactive
outputs at the states they reached in one batch (``ReactiveCache.act_in_many``): the ensemble's
weights are read once per step of all N, not once per env (equal up to the rounding of the batched
matrix products, so other weights than N single calls would give; deterministic all the same).
Env ``i`` of a run seeded ``s`` is first reset with seed ``s + SEED_STRIDE * i`` (SB3 uses
``s + i``, which would give seed 0's second env the task stream of seed 1's first), so env 0
starts as the single env does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from wtp_meta.mdp import MetaEnv
from wtp_meta.mdp.caches import ReactiveCache

SEED_STRIDE = 1_000_003
"""Env ``i`` of :class:`MetaVecEnv` is seeded ``seed + SEED_STRIDE * i`` (a prime far beyond any run's seed)."""


class MetaVecEnv(VecEnv):
    """``DummyVecEnv`` over meta-envs with one Box observation space, without its copies (module docstring)."""

    def __init__(self, envs: Sequence[gym.Env]) -> None:
        if not envs:
            raise ValueError("MetaVecEnv needs at least one env")
        space = envs[0].observation_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"MetaVecEnv needs a Box observation space, got {space!r}")
        if any(e.observation_space != space or e.action_space != envs[0].action_space for e in envs):
            raise ValueError("MetaVecEnv's envs must share their observation and action spaces")
        self.envs = list(envs)
        self._dtype, self._shape = space.dtype, space.shape
        super().__init__(len(self.envs), space, envs[0].action_space)
        self.metadata = envs[0].metadata
        self._actions: np.ndarray | None = None
        self._meta = [e for e in self.envs if isinstance(e, MetaEnv)]
        shared = 1 < len(self._meta) == self.num_envs and all(e.reactive is self._meta[0].reactive for e in self._meta)
        self._shared: ReactiveCache | None = self._meta[0].reactive if shared else None
        """The reactive memo all the envs share, which answers their reactive outputs in one batch (None: one
        env, or envs of their own: each steps on its own)."""

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        seeds = super().seed(seed)  # SB3's seed + i, and its draw of a seed for None
        base = seeds[0]
        assert base is not None
        self._seeds = [base + SEED_STRIDE * i for i in range(self.num_envs)]
        return self._seeds

    def _batch(self, observations: Sequence[Any]) -> np.ndarray:
        """The observations as a new ``(N, ...)`` array of the space's dtype (DummyVecEnv's buffer cast)."""
        return np.array(observations, dtype=self._dtype).reshape((self.num_envs, *self._shape))

    def reset(self) -> VecEnvObs:
        resets = [
            (i, {"seed": self._seeds[i], **({"options": self._options[i]} if self._options[i] else {})})
            for i in range(self.num_envs)
        ]
        observations = self._reset_each(resets)
        self._reset_seeds()  # seeds and options are used once, as DummyVecEnv does
        self._reset_options()
        return self._batch(observations)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        assert self._actions is not None, "step_wait() without step_async()"
        if self._shared is None:
            steps = [env.step(self._actions[i]) for i, env in enumerate(self.envs)]
        else:  # every option first, then the reactive outputs at the states they left in one batch
            for i, meta in enumerate(self._meta):
                meta.begin_step(self._actions[i])
            outputs = self._shared.act_in_many([meta.world for meta in self._meta])
            steps = [meta.end_step(out) for meta, out in zip(self._meta, outputs, strict=True)]
        observations, rewards, dones, infos = [], [], [], []
        for obs, reward, terminated, truncated, info in steps:
            done = bool(terminated or truncated)
            info["TimeLimit.truncated"] = bool(truncated and not terminated)
            if done:
                info["terminal_observation"] = np.array(obs)  # a copy: the env may reuse its array
            observations.append(obs)
            rewards.append(reward)
            dones.append(done)
            infos.append(info)
        finished = [i for i, done in enumerate(dones) if done]
        for i, obs in zip(finished, self._reset_each([(i, {}) for i in finished]), strict=True):
            observations[i] = obs
        return self._batch(observations), np.array(rewards, dtype=np.float32), np.array(dones), infos

    def _reset_each(self, resets: list[tuple[int, dict[str, Any]]]) -> list[Any]:
        """Reset env ``i`` with these ``reset`` arguments for each ``(i, arguments)``; their first observations."""
        if self._shared is None:
            observations = []
            for i, arguments in resets:
                obs, self.reset_infos[i] = self.envs[i].reset(**arguments)
                observations.append(obs)
            return observations
        for i, arguments in resets:
            self._meta[i].begin_reset(**arguments)
        outputs = self._shared.act_in_many([self._meta[i].world for i, _ in resets])
        observations = []
        for (i, _), out in zip(resets, outputs, strict=True):
            obs, self.reset_infos[i] = self._meta[i].end_reset(out)
            observations.append(obs)
        return observations

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.envs[i], attr_name) for i in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for i in self._get_indices(indices):
            setattr(self.envs[i], attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        return [getattr(self.envs[i], method_name)(*method_args, **kwargs) for i in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        from stable_baselines3.common import env_util

        return [env_util.is_wrapped(self.envs[i], wrapper_class) for i in self._get_indices(indices)]
