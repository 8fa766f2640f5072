"""Task sets: the fixed, seeded tasks of an env class, the same on every machine (memoised per process)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from wtp_sim.base import TaskEnv


_TASK_SETS: dict[tuple[str, int, int], tuple[Any, ...]] = {}


def task_set(cls: type[TaskEnv], num_tasks: int, task_seed: int) -> tuple[Any, ...]:
    """The task set of an env class: one generator per (env, seed), independent of episode seeds (memoised)."""
    key = (cls.name, num_tasks, task_seed)
    if key not in _TASK_SETS:
        seed_seq = np.random.SeedSequence([task_seed, stable_hash(cls.name)])
        _TASK_SETS[key] = tuple(cls.generate_tasks(np.random.default_rng(seed_seq), num_tasks))
    return _TASK_SETS[key]


def stable_hash(text: str) -> int:
    # Python's hash() is salted per process; the task set must not be.
    value = 0
    for ch in text.encode():
        value = (value * 131 + ch) % (2**31 - 1)
    return value
