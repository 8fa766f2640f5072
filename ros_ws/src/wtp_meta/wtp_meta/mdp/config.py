"""Settings of the meta-MDP (one dataclass: every default and its help text live here)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from wtp_sim import PLANNER_MODELS, env_class
from wtp_sim.interface.records import OPTIONS

ABLATIONS = ("none", "distance", "history", "previous_action", "uncertainty")
"""Meta-observation components that can be removed (``none``: the full method)."""
PLANNING_COST_MODES = ("alpha", "latency")
"""``alpha``: a plan of horizon k costs alpha*k (the paper). ``latency``: its measured planning time in control periods."""


PLANNING_MODES = ("blocking", "async", "anchored")
"""While a plan is made (ceil of its planning cost in world ticks): ``blocking``, the agent stands still (the
paper); ``async``, it keeps acting reactively and the plan's remaining actions run after, as a timetable;
``anchored``, the same, but the plan goes on from where the agent now is on it (wtp_meta.mdp.option)."""


DEVIATION_MODES = ("step", "plan")
"""What the plan monitor's deviation entry says (interruptible plans): ``step``, the last step did other than its
action asked (noise changed it, a mover blocked it); ``plan``, the agent is not where the plan predicted it would
be by now (stays set once a step has put it off the plan)."""


MONITOR_FEATURES = 4
"""With interruptible plans: [a plan is running, its progress, its steps left / horizon, its last step deviated]."""
STALL_FEATURES = 1
"""With the stall feature: [world steps since the episode's distance last reached a new low, log-scaled]."""


WRITTEN_WHEN_SET = ("planning", "planner_model", "interrupt", "stall", "deviation")
"""Settings added after the committed runs (issue 24, issue 22): run manifests hold them only when not the default."""


TICK_FORGIVEN = 1e-3
"""The share of a world tick a planning cost may exceed a whole number of ticks by and still round down to it
(:meth:`MetaConfig.planning_ticks`); in real time (the arbiter's asynchronous planning in latency mode), tick n
starts ``n + TICK_FORGIVEN`` control periods after the goal was sent."""


class MetaConfigError(ValueError):
    """A meta-MDP setting outside its valid range."""


@dataclass(frozen=True)
class MetaConfig:
    """Settings of the meta-MDP."""

    alpha: float = 0.5
    """Planning cost per unit of plan horizon (planning_cost alpha); >= 0."""
    horizons: tuple[int, ...] | None = None
    """Short, medium and long plan horizons k; none: the env's plan_horizons (the paper's appendix table)."""
    history: int = 4
    """Meta-observations stacked in the meta-state (n; the history ablation forces 1)."""
    ablation: str = "none"
    """Meta-observation component removed: none, distance, history, previous_action or uncertainty."""
    planning_cost: str = "alpha"
    """Planning cost mode: alpha (alpha * k) or latency (measured planning time / control_period)."""
    control_period: float = 0.05
    """Seconds per world step, used by planning_cost latency."""
    planning: str = "blocking"
    """While planning (ceil(planning cost) world ticks): blocking, the agent stands still; async, it acts reactively
    and then runs the plan's actions meant for the ticks after; anchored, it acts reactively and then goes on from
    the plan's predicted state nearest to where it is (nothing, if it is off the plan)."""
    planner_model: str = "snapshot"
    """The planner's model of moving obstacles: snapshot (frozen at plan time) or predictive (their schedule)."""
    interrupt: bool = False
    """Interruptible plans: a plan runs one world step per meta-step, and at each the meta-policy continues it or
    chooses again (meta-action CONTINUE; the meta-observation gains the plan monitor's features)."""
    deviation: str = "step"
    """Interruptible plans: the monitor's deviation is the last step's (step: it did other than its action asked) or
    the plan's (plan: the agent is not at the state the plan predicted for now; docs/moving.md). Without interrupt
    it is set to step (nothing reports it)."""
    stall: bool = False
    """Not the paper's method (issue 22): the meta-observation gains one stall feature, the world steps since the
    episode's distance feature last reached a new low (log-scaled), so a stalled episode's meta-state changes while
    it stalls (wtp_meta.mdp.observation)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.alpha, (int, float)) and math.isfinite(self.alpha) and self.alpha >= 0):
            raise MetaConfigError(f"alpha must be a finite number >= 0, got {self.alpha!r}")
        if self.horizons is not None:
            horizons = tuple(self.horizons)
            if len(horizons) != 3 or any(isinstance(k, bool) or not isinstance(k, int) or k <= 0 for k in horizons):
                raise MetaConfigError(
                    f"horizons must be three positive integers (short, medium, long), got {self.horizons!r}"
                )
            object.__setattr__(self, "horizons", horizons)
        if not (isinstance(self.history, int) and self.history >= 1):
            raise MetaConfigError(f"history must be a positive integer, got {self.history!r}")
        if self.ablation not in ABLATIONS:
            raise MetaConfigError(f"ablation must be one of {', '.join(ABLATIONS)}; got {self.ablation!r}")
        if self.planning_cost not in PLANNING_COST_MODES:
            raise MetaConfigError(
                f"planning_cost must be one of {', '.join(PLANNING_COST_MODES)}; got {self.planning_cost!r}"
            )
        if not (isinstance(self.control_period, (int, float)) and self.control_period > 0):
            raise MetaConfigError(f"control_period must be a positive number of seconds, got {self.control_period!r}")
        if not math.isfinite(self.control_period):
            raise MetaConfigError(f"control_period must be finite, got {self.control_period!r}")
        if self.planning not in PLANNING_MODES:
            raise MetaConfigError(f"planning must be one of {', '.join(PLANNING_MODES)}; got {self.planning!r}")
        if self.planner_model not in PLANNER_MODELS:
            raise MetaConfigError(
                f"planner_model must be one of {', '.join(PLANNER_MODELS)}; got {self.planner_model!r}"
            )
        if not isinstance(self.interrupt, bool):
            raise MetaConfigError(f"interrupt must be true or false, got {self.interrupt!r}")
        if self.deviation not in DEVIATION_MODES:
            raise MetaConfigError(f"deviation must be one of {', '.join(DEVIATION_MODES)}; got {self.deviation!r}")
        if not self.interrupt:  # only a running plan's monitor reports it: without one, the settings are the same
            object.__setattr__(self, "deviation", "step")
        if not isinstance(self.stall, bool):
            raise MetaConfigError(f"stall must be true or false, got {self.stall!r}")
        if self.planner_model == "predictive" and self.planning_cost == "latency":
            raise MetaConfigError(
                "planner_model predictive needs planning_cost alpha: a predictive plan must know how many ticks its "
                "planning takes before it is made, and latency mode measures them afterwards"
            )

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON data (run manifests); the settings of :data:`WRITTEN_WHEN_SET` only when not the
        default.

        Those came after the committed runs (issue 24): left out at their defaults, the manifests
        saved before them stay unchanged and still match a request for the default settings.
        """
        data = dataclasses.asdict(self)
        for name in WRITTEN_WHEN_SET:
            if data[name] == getattr(MetaConfig, name):
                del data[name]
        return data

    @classmethod
    def for_env(cls, env_name: str, **overrides: Any) -> MetaConfig:
        """The config of ``env_name`` with ``overrides``, horizons resolved from the env."""
        return cls(**overrides).resolved(env_name)

    def resolved(self, env_name: str) -> MetaConfig:
        """This config with ``horizons`` filled in from the env's ``plan_horizons`` if unset."""
        if self.horizons is not None:
            return self
        return dataclasses.replace(self, horizons=tuple(env_class(env_name).plan_horizons))

    @property
    def asynchronous(self) -> bool:
        """The agent acts while a plan is made (``async`` or ``anchored``)."""
        return self.planning != "blocking"

    @property
    def places_agent_on_plan(self) -> bool:
        """Whether a driver must place the agent on a plan (AnchorPlan, OnPlan): ``anchored`` planning, or the
        monitor's deviation from the plan."""
        return self.planning == "anchored" or self.deviation == "plan"

    def horizon(self, option: int) -> int:
        """The plan horizon of a planning option (1, 2, 3)."""
        assert self.horizons is not None, "MetaConfig.horizons is unresolved: use MetaConfig.for_env"
        return int(self.horizons[option - 1])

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

    @property
    def monitor_features(self) -> int:
        """Plan-monitor entries at the end of the meta-observation (interruptible plans only)."""
        return MONITOR_FEATURES if self.interrupt else 0

    @property
    def stall_features(self) -> int:
        """Stall entries at the very end of the meta-observation (``stall`` only)."""
        return STALL_FEATURES if self.stall else 0

    @property
    def observation_size(self) -> int:
        """Length of the meta-observation."""
        return self.effective_history * self.features_per_step + self.monitor_features + self.stall_features

    @property
    def num_actions(self) -> int:
        """Meta-actions: the options, and CONTINUE with interruptible plans."""
        return len(OPTIONS) + int(self.interrupt)

    def planning_cost_of(self, horizon: int, planning_time_s: float) -> float:
        """The (positive) cost charged for planning: ``alpha * k`` or ``planning_time / control_period``."""
        if self.planning_cost == "alpha":
            return self.alpha * horizon
        return planning_time_s / self.control_period

    def planning_ticks(self, horizon: int, planning_time_s: float) -> int:
        """World ticks that pass while a plan is made: the planning cost rounded up (``ceil(alpha * k)``).

        A thousandth of a tick is forgiven (:data:`TICK_FORGIVEN`), so that float products such as
        ``0.1 * 30`` round to 3.
        """
        return max(0, math.ceil(self.planning_cost_of(horizon, planning_time_s) - TICK_FORGIVEN))

    def planning_delay(self, horizon: int) -> int:
        """Ticks between the decision and a plan's first action, as the planner models them.

        Blocking planning with the predictive model: the planner searches from the state after the
        planning ticks (the agent standing still). Otherwise 0: a snapshot plan is the decision
        state's, and an asynchronous plan is a timetable from the decision (wtp_meta.mdp.option).
        """
        if self.planning == "blocking" and self.planner_model == "predictive":
            return self.planning_ticks(horizon, 0.0)
        return 0
