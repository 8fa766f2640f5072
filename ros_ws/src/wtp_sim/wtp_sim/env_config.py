"""The settings every task environment shares (:class:`EnvConfig`) and the error for one out of range."""

from __future__ import annotations

from dataclasses import dataclass


class EnvConfigError(ValueError):
    """An environment setting outside its valid range."""


DYNAMICS = ("static", "moving")
"""``static``: the paper's worlds. ``moving``: obstacles patrol on seeded schedules (:mod:`wtp_sim.moving`)."""
PLANNER_MODELS = ("snapshot", "predictive")
"""How the planner models moving obstacles: frozen at plan time, or their known schedule (:mod:`wtp_sim.moving`)."""


@dataclass(frozen=True)
class EnvConfig:
    """Settings shared by every task environment."""

    id_fraction: float = 0.5
    """Fraction of the task set that is in-distribution for the reactive policy, in [0, 1]."""
    noise: float = 0.0
    """Action noise epsilon in [0, 1]: discrete envs, probability of a random action; continuous envs, variance of Gaussian noise on the action."""
    num_tasks: int = 20
    """Size of the task set."""
    task_seed: int = 0
    """Seed of the task-set generator (fixed so every machine sees the same tasks)."""
    max_steps: int | None = None
    """Episode time limit in world steps; None uses the environment's default_max_steps."""
    dynamics: str = "static"
    """static (the paper) or moving: obstacles patrol on seeded schedules (envs with moving_supported)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.id_fraction, (int, float)) and 0.0 <= self.id_fraction <= 1.0):
            raise EnvConfigError(f"id_fraction must be in [0, 1], got {self.id_fraction!r}")
        if not (isinstance(self.noise, (int, float)) and 0.0 <= self.noise <= 1.0):
            raise EnvConfigError(f"noise (epsilon) must be in [0, 1], got {self.noise!r}")
        if not (isinstance(self.num_tasks, int) and self.num_tasks >= 1):
            raise EnvConfigError(f"num_tasks must be a positive integer, got {self.num_tasks!r}")
        if self.max_steps is not None and not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise EnvConfigError(f"max_steps must be a positive integer or None, got {self.max_steps!r}")
        if self.dynamics not in DYNAMICS:
            raise EnvConfigError(f"dynamics must be one of {', '.join(DYNAMICS)}; got {self.dynamics!r}")

    @property
    def num_in_distribution(self) -> int:
        """Number of ID tasks: the first ``round(id_fraction * num_tasks)`` of the set."""
        return int(round(self.id_fraction * self.num_tasks))
