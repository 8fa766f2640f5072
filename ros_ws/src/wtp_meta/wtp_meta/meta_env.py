"""The meta-MDP as a gymnasium env: the gym bridge PPO trains on.

At each meta-step the meta-policy picks an option:

* ``0`` reactive: the ensemble's action runs for one world step. Reward -1.
* ``1, 2, 3`` short / medium / long plan of horizon ``k`` (per-env table): the planner searches
  from the current state, then the plan runs open loop. Reward ``-alpha * k`` for planning
  (``planning_cost="alpha"``, the paper's proxy) or ``-planning_time / control_period``
  (``planning_cost="latency"``, the measured search time in control periods), plus -1 per
  executed world step. The option ends early only when the world episode ends. A plan with no
  action (the planner found nothing better than the current state, e.g. a dead end) falls
  back to the reactive action for one step; ``info["fallback"]`` says so.

Meta-observation (newest first, ``history`` entries, zero-padded at the episode start)::

    [uncertainty_feature(u), min(distance / distance_scale, 4), one_hot(previous option)]

``u`` is the ensemble uncertainty (entropy of the mean distribution, nats) at the current
state. Its feature is on a log scale, ``1 + log10(max(u / log(d_actions), 1e-6)) / 6`` in
[0, 1]: ensemble entropies on familiar states are orders of magnitude below those on novel
states but both are small against ``log d`` (e.g. 0.003 vs 0.14 nats in DoorKey), and a linear
scale would hand PPO a difference of a few hundredths. ``distance`` is the env's search-free distance
feature divided by the env's typical start distance and clipped at 4; the previous option is a
one-hot over the four options (all zero before the first decision). The ablations drop one
component: ``distance``, ``previous_action``, ``uncertainty``, or ``history`` (history = 1).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from wtp_planner import Plan, plan
from wtp_sim import TaskEnv

OPTIONS = ("reactive", "short", "medium", "long")
ABLATIONS = ("none", "distance", "history", "previous_action", "uncertainty")
PLANNING_COST_MODES = ("alpha", "latency")
DEFAULT_HORIZONS: dict[str, tuple[int, int, int]] = {
    "boxpush": (5, 10, 15),
    "doorkey": (4, 8, 12),
    "fetch": (5, 10, 15),
    "maze": (2, 4, 6),
    "navigation": (5, 10, 15),
}
"""Short / medium / long plan horizons per env (the paper's appendix table)."""
DISTANCE_CLIP = 4.0


class MetaConfigError(ValueError):
    """A meta-MDP setting outside its valid range."""


@dataclass(frozen=True)
class MetaConfig:
    """Settings of the meta-MDP."""

    alpha: float = 0.5
    """Planning cost per unit of search depth (``planning_cost="alpha"``); >= 0."""
    horizons: tuple[int, int, int] = (5, 10, 15)
    """Short, medium and long plan horizons k (positive integers)."""
    history: int = 4
    """Number n of meta-observations stacked (the ``history`` ablation forces 1)."""
    ablation: str = "none"
    """Component dropped from the meta-observation; one of ``ABLATIONS``."""
    planning_cost: str = "alpha"
    """``alpha`` (cost alpha*k) or ``latency`` (measured planning time / control_period)."""
    control_period: float = 0.05
    """Seconds per world step, used only by ``planning_cost="latency"``."""
    max_expansions: int = 200_000
    """Planner node budget per call."""

    def __post_init__(self) -> None:
        if not (isinstance(self.alpha, (int, float)) and math.isfinite(self.alpha) and self.alpha >= 0):
            raise MetaConfigError(f"alpha must be a finite number >= 0, got {self.alpha!r}")
        if len(self.horizons) != 3 or any(
            isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k <= 0 for k in self.horizons
        ):
            raise MetaConfigError(
                f"horizons must be three positive integers (short, medium, long), got {self.horizons!r}"
            )
        if not (isinstance(self.history, int) and self.history >= 1):
            raise MetaConfigError(f"history must be a positive integer, got {self.history!r}")
        if self.ablation not in ABLATIONS:
            raise MetaConfigError(f"ablation must be one of {', '.join(ABLATIONS)}; got {self.ablation!r}")
        if self.planning_cost not in PLANNING_COST_MODES:
            raise MetaConfigError(
                f"planning_cost must be one of {', '.join(PLANNING_COST_MODES)}; got {self.planning_cost!r}"
            )
        if not (self.control_period > 0 and math.isfinite(self.control_period)):
            raise MetaConfigError(f"control_period must be a positive number of seconds, got {self.control_period!r}")

    @classmethod
    def for_env(cls, env_name: str, **overrides: Any) -> MetaConfig:
        """The default config of ``env_name`` (its horizon table), with ``overrides``."""
        overrides.setdefault("horizons", DEFAULT_HORIZONS[env_name])
        return cls(**overrides)

    @property
    def effective_history(self) -> int:
        return 1 if self.ablation == "history" else self.history

    @property
    def features_per_step(self) -> int:
        return (
            (0 if self.ablation == "uncertainty" else 1)
            + (0 if self.ablation == "distance" else 1)
            + (0 if self.ablation == "previous_action" else len(OPTIONS))
        )


class MetaObservationBuilder:
    """Builds the meta-observation (module docstring) from per-decision features.

    Shared by the gym bridge and the ROS arbiter so both see identical meta-states.
    """

    def __init__(self, config: MetaConfig, max_uncertainty: float, distance_scale: float) -> None:
        self.config = config
        self.max_uncertainty = max_uncertainty
        self.distance_scale = distance_scale
        self.size = config.effective_history * config.features_per_step
        self._history: deque[np.ndarray] = deque(maxlen=config.effective_history)

    def reset(self) -> None:
        """Forget the history (episode start)."""
        self._history.clear()

    def features(self, uncertainty: float, distance: float, previous_option: int | None) -> np.ndarray:
        """One meta-observation entry ``[u, d, one_hot(previous option)]`` minus the ablated part."""
        cfg = self.config
        parts: list[float] = []
        if cfg.ablation != "uncertainty":
            parts.append(uncertainty_feature(uncertainty, self.max_uncertainty))
        if cfg.ablation != "distance":
            parts.append(min(distance / self.distance_scale, DISTANCE_CLIP))
        if cfg.ablation != "previous_action":
            one_hot = [0.0] * len(OPTIONS)
            if previous_option is not None:
                one_hot[previous_option] = 1.0
            parts.extend(one_hot)
        return np.asarray(parts, dtype=np.float32)

    def push(self, uncertainty: float, distance: float, previous_option: int | None) -> np.ndarray:
        """Add the newest entry and return the stacked meta-observation (newest first)."""
        self._history.appendleft(self.features(uncertainty, distance, previous_option))
        padding = [np.zeros(self.config.features_per_step, np.float32)] * (self._history.maxlen - len(self._history))
        return np.concatenate([*self._history, *padding])


UNCERTAINTY_FLOOR = 1e-6


def uncertainty_feature(uncertainty: float, max_uncertainty: float) -> float:
    """The log-scaled uncertainty in [0, 1] (module docstring)."""
    ratio = min(max(uncertainty / max_uncertainty, UNCERTAINTY_FLOOR), 1.0)
    return 1.0 + math.log10(ratio) / -math.log10(UNCERTAINTY_FLOOR)


def planning_cost(config: MetaConfig, horizon: int, planning_time_s: float) -> float:
    """The (positive) cost charged for planning: ``alpha * k`` or ``planning_time / control_period``."""
    if config.planning_cost == "alpha":
        return config.alpha * horizon
    return planning_time_s / config.control_period


class ReactivePolicy(Protocol):
    """What the meta-MDP needs of the reactive option."""

    max_uncertainty: float

    def act(self, observation: np.ndarray) -> tuple[int, float]:
        """Action and uncertainty for one observation."""
        ...


@dataclass
class PlanCache:
    """Memoises the deterministic planner on ``(task, variant, state, horizon)``.

    A hit returns the plan exactly as first computed, its measured ``planning_time_s``
    included, so latency-mode costs stay the real cost of computing that plan once.
    """

    max_expansions: int = 200_000
    max_entries: int = 500_000
    hits: int = 0
    misses: int = 0
    _plans: dict[tuple, Plan] = field(default_factory=dict)

    def plan(self, env: TaskEnv, horizon: int) -> Plan:
        key = (env.task_index, env.variant_index, env.state, horizon)
        cached = self._plans.get(key)
        if cached is not None:
            self.hits += 1
            return cached
        self.misses += 1
        result = plan(env.world_model(), env.state, horizon, max_expansions=self.max_expansions)
        if len(self._plans) >= self.max_entries:
            self._plans.clear()
        self._plans[key] = result
        return result


class CachedReactive:
    """Memoises the reactive policy on ``(task, variant, state)`` (its observation is a function of it)."""

    def __init__(self, policy: ReactivePolicy, max_entries: int = 500_000) -> None:
        self.policy = policy
        self.max_uncertainty = policy.max_uncertainty
        self.max_entries = max_entries
        self._outputs: dict[tuple, tuple[int, float]] = {}

    def act_in(self, env: TaskEnv) -> tuple[int, float]:
        key = (env.task_index, env.variant_index, env.state)
        out = self._outputs.get(key)
        if out is None:
            out = self.policy.act(env.observation())
            if len(self._outputs) >= self.max_entries:
                self._outputs.clear()
            self._outputs[key] = out
        return out


class MetaEnv(gym.Env):
    """The meta-MDP over a world env, the planner and the reactive ensemble (see module docstring).

    Args:
        world: the world environment (a :class:`wtp_sim.TaskEnv`).
        reactive: the reactive option (anything with ``act`` and ``max_uncertainty``).
        config: the meta-MDP settings.
        plan_cache: shared planner memo (pass one to share it between envs); None makes one.
        cache_reactive: memoise the reactive policy per state (disable when it keeps learning).

    ``on_world_step``, if set, is called as ``on_world_step(world, action, executed, world_info)``
    after every world step (recording, visualisation); it must not change the world.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        world: TaskEnv,
        reactive: ReactivePolicy,
        config: MetaConfig | None = None,
        plan_cache: PlanCache | None = None,
        cache_reactive: bool = True,
    ) -> None:
        self.world = world
        self.config = config if config is not None else MetaConfig.for_env(world.name)
        self.reactive = CachedReactive(reactive) if cache_reactive else _Uncached(reactive)
        self.plans = plan_cache if plan_cache is not None else PlanCache(self.config.max_expansions)
        self.builder = MetaObservationBuilder(self.config, self.reactive.max_uncertainty, world.distance_scale)
        self.observation_space = gym.spaces.Box(0.0, DISTANCE_CLIP, shape=(self.builder.size,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(len(OPTIONS))
        self._previous_option: int | None = None
        self._reactive_output: tuple[int, float] = (0, 0.0)
        self._distance = 0.0  # distance feature of the current state, computed once per meta-step
        self._episode: dict[str, Any] = {}
        self.on_world_step: Callable[[TaskEnv, Any, Any, dict[str, Any]], None] | None = None

    # -- meta-observation ------------------------------------------------------------------

    def _observation(self) -> np.ndarray:
        self._reactive_output = self.reactive.act_in(self.world)
        self._distance = self.world.distance_to_goal()
        return self.builder.push(self._reactive_output[1], self._distance, self._previous_option)

    @property
    def reactive_uncertainty(self) -> float:
        """The ensemble uncertainty at the current state (raw nats)."""
        return self._reactive_output[1]

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.world.reset(seed=seed, options=options)
        self.builder.reset()
        self._previous_option = None
        self._episode = {
            "return": 0.0,
            "steps": 0,
            "meta_steps": 0,
            "option_counts": [0] * len(OPTIONS),
            "fallbacks": 0,
        }
        obs = self._observation()
        return obs, self._info(None)

    def step(self, option: int):
        option = int(option)
        if not 0 <= option < len(OPTIONS):
            raise ValueError(f"option must be in [0, {len(OPTIONS) - 1}] ({', '.join(OPTIONS)}), got {option}")
        reactive_action = self._reactive_output[0]
        decision: dict[str, Any] = {
            "option": option,
            "horizon": 0,
            "planning_cost": 0.0,
            "fallback": False,
            "nodes_expanded": 0,
            "planning_time_s": 0.0,
            "plan_status": None,
        }
        if option == 0:
            actions: tuple = (reactive_action,)
        else:
            horizon = int(self.config.horizons[option - 1])
            result = self.plans.plan(self.world, horizon)
            cost = planning_cost(self.config, horizon, result.planning_time_s)
            decision.update(
                horizon=horizon,
                planning_cost=-cost,
                nodes_expanded=result.nodes_expanded,
                planning_time_s=result.planning_time_s,
                plan_status=result.status.value,
            )
            actions = result.actions
            if not actions:
                actions, decision["fallback"] = (reactive_action,), True
        reward = decision["planning_cost"]
        terminated = truncated = False
        executed = []
        for action in actions:
            _, world_reward, terminated, truncated, world_info = self.world.step(action)
            executed.append(world_info["executed_action"])
            if self.on_world_step is not None:
                self.on_world_step(self.world, action, world_info["executed_action"], world_info)
            reward += world_reward
            if terminated or truncated:
                break
        decision.update(actions=tuple(actions[: len(executed)]), executed_actions=tuple(executed), steps=len(executed))
        ep = self._episode
        ep["return"] += reward
        ep["steps"] += len(executed)
        ep["meta_steps"] += 1
        ep["option_counts"][option] += 1
        ep["fallbacks"] += int(decision["fallback"])
        self._previous_option = option
        obs = self._observation()
        info = self._info(decision)
        info["reward"] = reward
        if terminated or truncated:
            info["episode_summary"] = {**ep, "option_counts": list(ep["option_counts"]), "success": bool(terminated)}
        return obs, float(reward), bool(terminated), bool(truncated), info

    def _info(self, decision: dict[str, Any] | None) -> dict[str, Any]:
        return {
            "decision": decision,
            "task": self.world.task_index,
            "variant": self.world.variant_index,
            "in_distribution": self.world.in_distribution,
            "uncertainty": self._reactive_output[1],
            "distance": self._distance,
        }


class _Uncached:
    """Adapter giving an uncached reactive policy the ``act_in(env)`` call."""

    def __init__(self, policy: ReactivePolicy) -> None:
        self.policy = policy
        self.max_uncertainty = policy.max_uncertainty

    def act_in(self, env: TaskEnv) -> tuple[int, float]:
        return self.policy.act(env.observation())
