"""The meta-policy's model file: tensors and plain JSON only, so loading runs no code from the file.

Stable-Baselines3's own ``PPO.save`` / ``PPO.load`` pickle part of the model (spaces, schedules,
buffers) into the zip's ``data`` entry, and unpickling a crafted file runs its payload. So the
meta-policy is saved here as a ``torch.save`` file of the policy network's ``state_dict`` plus
JSON-able metadata, and read back with ``torch.load(weights_only=True)`` (PyTorch's restricted
unpickler: tensors, numbers, strings, lists and dicts only). The network is rebuilt from the
metadata (observation size, number of options, the SB3 ``ActorCriticPolicy`` architecture), never
from anything pickled.

Zips written by ``PPO.save`` before this format existed are still read, the same way: only the
weights (``policy.pth``, weights-only) and the plain JSON fields of ``data``; the pickled fields
are never unpickled, and a zip with entries or fields beyond SB3's standard ones, or with
non-default ``policy_kwargs``, is refused.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from wtp_meta.atomic import write_with
from wtp_sim.interface.records import OPTIONS

FILE_FORMAT = "wtp-meta-policy/1"
SB3_ENTRIES = frozenset(
    {
        "data",
        "policy.pth",
        "pytorch_variables.pth",
        "policy.optimizer.pth",
        "_stable_baselines3_version",
        "system_info.txt",
    }
)
"""The entries of a ``PPO.save`` zip (SB3 2.x)."""
SB3_DATA_FIELDS = frozenset(
    {
        "policy_class", "verbose", "policy_kwargs", "num_timesteps", "_total_timesteps", "_num_timesteps_at_start",
        "seed", "action_noise", "start_time", "learning_rate", "tensorboard_log", "_last_obs", "_last_episode_starts",
        "_last_original_obs", "_episode_num", "use_sde", "sde_sample_freq", "_current_progress_remaining",
        "_stats_window_size", "ep_info_buffer", "ep_success_buffer", "_n_updates", "observation_space",
        "action_space", "n_envs", "n_steps", "gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm",
        "rollout_buffer_class", "rollout_buffer_kwargs", "batch_size", "n_epochs", "clip_range", "clip_range_vf",
        "normalize_advantage", "target_kl", "lr_schedule",
    }
)  # fmt: skip
"""The fields of a PPO ``data`` entry (SB3 2.9); anything else in a legacy zip is refused."""


class MetaPolicyFileError(RuntimeError):
    """A meta-policy file that is missing, unreadable, or not a wtp meta-policy."""


class MetaPolicyModel:
    """A loaded meta-policy: SB3's ``predict`` on the rebuilt ``ActorCriticPolicy``.

    Attributes:
        policy: the SB3 ``ActorCriticPolicy`` (weights loaded, eval mode).
        observation_space: the meta-observation space it was trained on.
        metadata: the JSON metadata saved with it.
    """

    def __init__(self, policy: Any, metadata: Mapping[str, Any]) -> None:
        self.policy = policy
        self.observation_space = policy.observation_space
        self.metadata = dict(metadata)

    def predict(self, observation: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, None]:
        """The option for a meta-observation (SB3's ``predict`` signature and result).

        The greedy choice for one observation, what the arbiter and every evaluation ask for, takes
        a direct path through the same layers and operations as SB3's ``predict`` (features, actor
        MLP, action logits, the ``Categorical``'s normalised probabilities, argmax), so it chooses
        the same option, bit for bit: without SB3's per-call ``set_training_mode`` walk over the
        modules and the ``Categorical`` it builds (less than half the time a decision: docs/benchmarks.md,
        ``benchmarks/bench_offline.py``). Anything else (a batch, sampling, a wrong shape, whose
        error SB3 words) goes to SB3.
        """
        if deterministic and np.shape(observation) == self.observation_space.shape:
            return self._greedy(observation), None
        action, _ = self.policy.predict(observation, deterministic=deterministic)
        return action, None

    @torch.no_grad()
    def _greedy(self, observation: np.ndarray) -> np.ndarray:
        policy = self.policy  # in eval mode since loading (and the MLP has no dropout or batch norm)
        obs = torch.as_tensor(observation, dtype=torch.float32).unsqueeze(0)
        latent = policy.mlp_extractor.forward_actor(policy.extract_features(obs, policy.pi_features_extractor))
        logits = policy.action_net(latent)
        probs = torch.softmax(logits - logits.logsumexp(dim=-1, keepdim=True), dim=-1)  # Categorical(logits).probs
        return probs.argmax(dim=-1).numpy().reshape(())


def _build_policy(observation_size: int, options: int, net_arch: list[int] | None) -> Any:
    from stable_baselines3.common.policies import ActorCriticPolicy

    from wtp_meta.mdp.observation import DISTANCE_CLIP

    space = gym.spaces.Box(0.0, DISTANCE_CLIP, shape=(observation_size,), dtype=np.float32)
    with torch.random.fork_rng(devices=[]):  # the initial weights are overwritten: leave torch's RNG alone
        return ActorCriticPolicy(space, gym.spaces.Discrete(options), lambda _: 0.0, net_arch=net_arch)


def save_meta_policy(policy: Any, path: str | os.PathLike, metadata: Mapping[str, Any] | None = None) -> None:
    """Write an SB3 ``ActorCriticPolicy`` (default architecture) to ``path`` atomically.

    ``metadata`` must be JSON-serialisable (it is stored as JSON text).
    """
    observation_size = int(policy.observation_space.shape[0])
    net_arch = policy.net_arch
    if isinstance(net_arch, dict):  # SB3's default form: the same layers for policy and value
        net_arch = net_arch["pi"] if net_arch.get("pi") == net_arch.get("vf") else None
    payload = {
        "format": FILE_FORMAT,
        "observation_size": observation_size,
        "options": int(policy.action_space.n),
        "net_arch": [int(w) for w in net_arch] if net_arch is not None else None,
        "state_dict": {k: v.detach().cpu() for k, v in policy.state_dict().items()},
        "metadata_json": json.dumps(dict(metadata or {}), sort_keys=True),
    }
    write_with(path, lambda tmp: torch.save(payload, tmp))


def load_meta_policy(path: str | os.PathLike) -> MetaPolicyModel:
    """Read a meta-policy written by :func:`save_meta_policy` (or a legacy ``PPO.save`` zip).

    Raises:
        MetaPolicyFileError: the file is missing, corrupt, of another format, or a zip with
            anything beyond SB3's standard content.
    """
    path = Path(path)
    if not path.is_file():
        raise MetaPolicyFileError(f"meta-policy file not found: {path}")
    if zipfile.is_zipfile(path) and not _is_torch_zip(path):
        return _load_sb3_zip(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt or crafted file
        raise MetaPolicyFileError(
            f"meta-policy file {path} is corrupt or unreadable: not a complete meta_policy.pt written by "
            f"training ({type(exc).__name__}); make it again with 'python -m training train'"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FILE_FORMAT:
        raise MetaPolicyFileError(f"{path} is not a wtp meta-policy (expected format {FILE_FORMAT!r})")
    try:
        metadata = json.loads(payload.get("metadata_json", "{}"))
        net_arch = payload.get("net_arch")
        widths = None if net_arch is None else [int(w) for w in net_arch]
        return _restore(
            payload["state_dict"], int(payload["observation_size"]), int(payload["options"]), metadata, widths
        )
    except MetaPolicyFileError:
        raise
    except Exception as exc:
        raise MetaPolicyFileError(f"meta-policy file {path} does not match its own header ({exc})") from None


def _is_torch_zip(path: Path) -> bool:
    # torch.save writes a zip too; its entries live under one "<archive>/" folder with data.pkl.
    with zipfile.ZipFile(path) as archive:
        return any(name.endswith("/data.pkl") for name in archive.namelist())


def _restore(
    state_dict: Mapping[str, Any], observation_size: int, options: int, metadata: Any, net_arch: list[int] | None = None
) -> MetaPolicyModel:
    if options not in (len(OPTIONS), len(OPTIONS) + 1):  # + CONTINUE: interruptible plans (MetaConfig.interrupt)
        raise MetaPolicyFileError(
            f"a meta-policy chooses among {len(OPTIONS)} options ({len(OPTIONS) + 1} with interruptible plans), "
            f"this one among {options}"
        )
    if not isinstance(metadata, dict):
        raise MetaPolicyFileError("meta-policy metadata must be a JSON object")
    policy = _build_policy(observation_size, options, net_arch)
    try:
        policy.load_state_dict(dict(state_dict))
    except (RuntimeError, KeyError, TypeError) as exc:
        raise MetaPolicyFileError(f"the weights do not fit SB3's default MLP policy ({str(exc)[:200]})") from None
    policy.set_training_mode(False)
    return MetaPolicyModel(policy, metadata)


def _load_sb3_zip(path: Path) -> MetaPolicyModel:
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            extra = sorted(names - SB3_ENTRIES)
            if extra or "data" not in names or "policy.pth" not in names:
                raise MetaPolicyFileError(
                    f"{path} is not a plain Stable-Baselines3 PPO zip (unexpected entries {extra}, or no data/policy.pth): "
                    "refusing to read it"
                )
            data = json.loads(archive.read("data"))  # plain JSON: the ':serialized:' pickles stay unread
            weights = archive.read("policy.pth")
    except MetaPolicyFileError:
        raise
    except (zipfile.BadZipFile, OSError, ValueError, KeyError) as exc:
        raise MetaPolicyFileError(
            f"meta-policy file {path} is corrupt or unreadable ({type(exc).__name__}: {exc})"
        ) from None
    unknown = sorted(set(data) - SB3_DATA_FIELDS) if isinstance(data, dict) else ["<not an object>"]
    if unknown:
        raise MetaPolicyFileError(f"{path}: unexpected fields {unknown} in the zip's data entry: refusing to read it")
    if data.get("policy_kwargs") not in ({}, None):
        raise MetaPolicyFileError(f"{path}: non-default policy_kwargs cannot be rebuilt without unpickling")
    try:
        state_dict = torch.load(io.BytesIO(weights), map_location="cpu", weights_only=True)
        observation_size = int(state_dict["mlp_extractor.policy_net.0.weight"].shape[1])
        options = int(state_dict["action_net.weight"].shape[0])
    except Exception as exc:
        raise MetaPolicyFileError(
            f"{path}: policy.pth is corrupt or not an SB3 MLP policy ({type(exc).__name__})"
        ) from None
    metadata = {"source": "legacy Stable-Baselines3 zip", "num_timesteps": data.get("num_timesteps")}
    return _restore(state_dict, observation_size, options, metadata)
