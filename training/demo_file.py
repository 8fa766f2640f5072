"""The demonstrations file (``<env>/demos/<demo_tag>.npz``): its three splits, written and read.

Split ``s`` is stored as ``s_obs.<part>`` (one array per observation part), ``s_actions`` and
``s_tasks``, compressed, without pickles.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from training.demonstrations import Demonstrations
from wtp_meta.atomic import write_with

SPLITS = ("train", "held_out_id", "held_out_ood")


def write_demonstrations(path: Path, splits: dict[str, Demonstrations]) -> None:
    """Write the splits to ``path`` atomically."""
    arrays = {}
    for split, demos in splits.items():
        arrays.update({f"{split}_obs.{part}": values for part, values in demos.observations.items()})
        arrays.update({f"{split}_actions": demos.actions, f"{split}_tasks": demos.tasks})
    write_with(path, lambda tmp: _savez(tmp, arrays))


def _savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as handle:
        np.savez_compressed(handle, allow_pickle=False, **arrays)


def read_demonstrations(path: Path, env) -> dict[str, Demonstrations]:
    """The splits of the file at ``path``; ``env`` names the one observation part of files written before
    observations had named parts."""
    with np.load(path) as data:
        out = {}
        for split in SPLITS:
            prefix = f"{split}_obs."
            parts = {key[len(prefix) :]: data[key] for key in data.files if key.startswith(prefix)}
            if not parts:  # files written before observations had named parts: one unnamed part
                (name,) = env.observation_shapes()
                parts = {name: data[f"{split}_obs"]}
            out[split] = Demonstrations(parts, data[f"{split}_actions"], data[f"{split}_tasks"])
        return out
