"""The task-environment base class: one mechanism, small hooks per environment.

Every environment of the suite is a goal-reaching gymnasium env over a fixed, seeded *task
set*. A task is one layout (object configuration, start, goal); Maze tasks carry several
start/goal *variants*. The first ``round(id_fraction * num_tasks)`` tasks are in-distribution
(ID) for the reactive policy, the rest out-of-distribution (OOD). The task set depends only
on ``(env, num_tasks, task_seed)``, never on the episode seed, so it is the same on every
machine.

Shared semantics (subclasses only supply the hooks at the bottom):

* Reward: -1 per world step (one unit of time); the meta level adds planning costs.
* Termination: the goal is reached (``is_success``). Truncation: ``max_steps`` world steps.
* Action noise ``epsilon``: with probability ``noise`` a uniformly random action from
  ``action_space`` replaces the chosen one (``info["executed_action"]`` says which ran).
* All randomness comes from ``self.np_random`` (seeded by ``reset(seed=...)``).
* ``world_model()`` is an exact model of the current task's dynamics for the planner
  (compact hashable states, ``successors``, ``is_goal``, ``heuristic``) and ``state`` is the
  current state in that model.
* ``distance_to_goal()`` is the meta-observation's distance feature: computable in constant
  time without search (each env documents its definition).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, TypeVar

import gymnasium as gym
import numpy as np

S = TypeVar("S", bound=Hashable)


class EnvConfigError(ValueError):
    """An environment setting outside its valid range."""


@dataclass(frozen=True)
class EnvConfig:
    """Settings shared by every task environment."""

    id_fraction: float = 0.5
    """Fraction of the task set that is in-distribution for the reactive policy, in [0, 1]."""
    noise: float = 0.0
    """Action noise epsilon in [0, 1]: probability that a random action replaces the chosen one."""
    num_tasks: int = 20
    """Size of the task set."""
    task_seed: int = 0
    """Seed of the task-set generator (fixed so every machine sees the same tasks)."""
    max_steps: int | None = None
    """Episode time limit in world steps; None uses the environment's documented default."""

    def __post_init__(self) -> None:
        if not (isinstance(self.id_fraction, (int, float)) and 0.0 <= self.id_fraction <= 1.0):
            raise EnvConfigError(f"id_fraction must be in [0, 1], got {self.id_fraction!r}")
        if not (isinstance(self.noise, (int, float)) and 0.0 <= self.noise <= 1.0):
            raise EnvConfigError(f"noise (epsilon) must be in [0, 1], got {self.noise!r}")
        if not (isinstance(self.num_tasks, int) and self.num_tasks >= 1):
            raise EnvConfigError(f"num_tasks must be a positive integer, got {self.num_tasks!r}")
        if self.max_steps is not None and not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise EnvConfigError(f"max_steps must be a positive integer or None, got {self.max_steps!r}")

    @property
    def num_in_distribution(self) -> int:
        """Number of ID tasks: the first ``round(id_fraction * num_tasks)`` of the set."""
        return int(round(self.id_fraction * self.num_tasks))


class TaskEnv(gym.Env, Generic[S]):
    """Base class of the suite; see the module docstring for the shared semantics.

    Subclasses set the class attributes and implement the hooks. ``reset`` accepts
    ``options={"task": i, "variant": j}`` to choose the task (default: uniform over the whole
    task set) and the start/goal variant (default: uniform over the task's variants).
    """

    name: ClassVar[str]
    """Short name used everywhere (CLI, results, ROS parameter)."""
    default_max_steps: ClassVar[int]
    """Default episode time limit in world steps."""
    distance_scale: ClassVar[float]
    """Typical magnitude of ``distance_to_goal`` at a start state, for normalisation."""
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None) -> None:
        self.config = config if config is not None else EnvConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise EnvConfigError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.tasks: tuple[Any, ...] = _task_set(type(self), self.config.num_tasks, self.config.task_seed)
        self.in_distribution_tasks: tuple[int, ...] = tuple(range(self.config.num_in_distribution))
        self.max_steps = self.config.max_steps or self.default_max_steps
        self.task_index = 0
        self.variant_index = 0
        self.steps = 0

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        task = options.get("task")
        if task is None:
            task = int(self.np_random.integers(len(self.tasks)))
        if not (isinstance(task, (int, np.integer)) and 0 <= task < len(self.tasks)):
            raise EnvConfigError(f"task must be an integer in [0, {len(self.tasks) - 1}], got {task!r}")
        num_variants = self.num_variants(int(task))
        variant = options.get("variant")
        if variant is None:
            variant = int(self.np_random.integers(num_variants)) if num_variants > 1 else 0
        if not (isinstance(variant, (int, np.integer)) and 0 <= variant < num_variants):
            raise EnvConfigError(
                f"variant must be an integer in [0, {num_variants - 1}] for task {task}, got {variant!r}"
            )
        self.task_index, self.variant_index, self.steps = int(task), int(variant), 0
        self._load(self.task_index, self.variant_index)
        return self.observation(), self._info(None, self.is_success())

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = self.validate_action(action)
        executed = action
        if self.config.noise > 0.0 and self.np_random.random() < self.config.noise:
            executed = self.random_action()
        self._apply(executed)
        self.steps += 1
        terminated = self.is_success()
        truncated = (not terminated) and self.steps >= self.max_steps
        return self.observation(), -1.0, terminated, truncated, self._info(executed, terminated)

    def _info(self, executed: Any, success: bool) -> dict[str, Any]:
        # Kept cheap: it is built on every world step. The distance feature is not in here
        # (nothing per step needs it); call distance_to_goal() where it is wanted.
        return {
            "task": self.task_index,
            "variant": self.variant_index,
            "in_distribution": self.task_index in self.in_distribution_tasks,
            "executed_action": executed,
            "success": success,
        }

    def validate_action(self, action: Any) -> Any:
        """Return ``action`` as the env's action type, or raise ValueError naming the valid set."""
        assert isinstance(self.action_space, gym.spaces.Discrete)
        n = int(self.action_space.n)
        if isinstance(action, np.ndarray) and action.size == 1:
            action = action.reshape(()).item()
        if isinstance(action, (float, np.floating)) and math.isfinite(action) and float(action).is_integer():
            action = int(action)
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)) or not 0 <= action < n:
            raise ValueError(f"{self.name}: action must be an integer in [0, {n - 1}], got {action!r}")
        return int(action)

    def random_action(self) -> Any:
        """A uniformly random action drawn from the env's own generator."""
        assert isinstance(self.action_space, gym.spaces.Discrete)
        return int(self.np_random.integers(int(self.action_space.n)))

    @property
    def in_distribution(self) -> bool:
        """Whether the current task is in-distribution for the reactive policy."""
        return self.task_index in self.in_distribution_tasks

    def world_model(self) -> Any:
        """The exact world model (a ``SearchProblem``) of the current task."""
        return self.model_for(self.task_index, self.variant_index)

    # -- flat state vectors (ROS messages, recordings) ---------------------------------------

    def state_vector(self) -> list[float]:
        """``[task, variant, *encode_state(state)]``: everything a planner needs, as floats."""
        return [float(self.task_index), float(self.variant_index), *map(float, self.encode_state(self.state))]

    def decode_state_vector(self, vector: Any) -> tuple[int, int, S]:
        """Inverse of :meth:`state_vector`: ``(task, variant, state)``.

        Raises:
            ValueError: wrong length, a non-finite or non-integer entry, or a task, variant or
                state outside this env (the message names what was wrong).
        """
        values = [float(v) for v in vector]
        expected = 2 + self.state_size
        if len(values) != expected:
            raise ValueError(
                f"{self.name}: state vector must have {expected} entries [task, variant, ...], got {len(values)}"
            )
        for i, v in enumerate(values):
            if not math.isfinite(v) or not float(v).is_integer():
                raise ValueError(f"{self.name}: state vector entry {i} must be a finite integer value, got {v}")
        task, variant = int(values[0]), int(values[1])
        if not 0 <= task < len(self.tasks):
            raise ValueError(f"{self.name}: task must be in [0, {len(self.tasks) - 1}], got {task}")
        if not 0 <= variant < self.num_variants(task):
            raise ValueError(f"{self.name}: variant must be in [0, {self.num_variants(task) - 1}], got {variant}")
        return task, variant, self.decode_state([int(v) for v in values[2:]])

    # -- hooks -----------------------------------------------------------------------------

    @classmethod
    def generate_tasks(cls, rng: np.random.Generator, count: int) -> list[Any]:
        """``count`` solvable tasks drawn from ``rng`` (the only randomness allowed)."""
        raise NotImplementedError

    def num_variants(self, task: int) -> int:
        """Start/goal variants of a task (Maze: 5; others: 1)."""
        return 1

    def model_for(self, task: int, variant: int) -> Any:
        """The world model of one task variant (cached by subclasses where useful)."""
        raise NotImplementedError

    def _load(self, task: int, variant: int) -> None:
        """Put the real environment at the start of ``tasks[task]`` variant ``variant``."""
        raise NotImplementedError

    def _apply(self, action: Any) -> None:
        """Advance the real environment by one executed action."""
        raise NotImplementedError

    @property
    def state(self) -> S:
        """The current state, in the world model's compact hashable form."""
        raise NotImplementedError

    def is_success(self) -> bool:
        """Whether the goal is reached."""
        raise NotImplementedError

    def distance_to_goal(self) -> float:
        """Search-free distance feature for the meta-observation (documented per env)."""
        raise NotImplementedError

    def observation(self) -> np.ndarray:
        """The reactive policy's observation of the current state."""
        return self.observation_for(self.task_index, self.variant_index, self.state)

    def observation_for(self, task: int, variant: int, state: S) -> np.ndarray:
        """The reactive policy's observation of any model state of any task (no stepping).

        Lets a consumer that only receives state vectors (the ROS reactive node) rebuild the
        observation with the same code the simulator uses.
        """
        raise NotImplementedError

    state_size: ClassVar[int]
    """Length of :meth:`encode_state`."""

    def encode_state(self, state: S) -> list[int]:
        """The model state as ``state_size`` integers."""
        raise NotImplementedError

    def decode_state(self, values: list[int]) -> S:
        """Inverse of :meth:`encode_state`; raises ValueError for a value outside the env."""
        raise NotImplementedError


@functools.lru_cache(maxsize=64)
def _task_set(cls: type[TaskEnv], num_tasks: int, task_seed: int) -> tuple[Any, ...]:
    # One generator per (env, seed): independent of the episode seed and of the process.
    seed_seq = np.random.SeedSequence([task_seed, _stable_hash(cls.name)])
    return tuple(cls.generate_tasks(np.random.default_rng(seed_seq), num_tasks))


def _stable_hash(text: str) -> int:
    # Python's hash() is salted per process; the task set must not be.
    value = 0
    for ch in text.encode():
        value = (value * 131 + ch) % (2**31 - 1)
    return value
