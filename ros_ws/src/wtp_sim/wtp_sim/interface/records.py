"""The typed content of every message of the graph, as plain frozen dataclasses (no ROS).

``wtp_sim`` is the root of the project's dependency order (every other package imports it and it
imports none of them), so the records that travel between the nodes are defined here, once: the
simulator's :class:`WorldSnapshot`, the reactive policy's :class:`ReactiveOutput`, the planner's
answer as the arbiter sees it (:class:`PlanOutcome`), and the arbiter's :class:`DecisionRecord`
and :class:`EpisodeRecord`. The gym bridge puts the same records into its ``info``; the ROS
nodes convert them to and from messages with :mod:`wtp_sim.interface.messages`; the recorder writes them
into bags. Field names follow the message fields; ``*_s`` fields are seconds (``Duration``
fields of the message without the suffix).

An action is an ``int`` (discrete action spaces) or a tuple of floats (continuous ones):
:data:`Action`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

DiscreteAction = int
ContinuousAction = tuple[float, ...]
Action = DiscreteAction | ContinuousAction
"""One world action: an index for ``Discrete`` action spaces, a float vector for ``Box`` ones."""


class Immutable:
    """A record is immutable all the way down (frozen, with tuples, numbers and strings), so a copy is itself.

    SB3's ``DummyVecEnv`` deep-copies every step's ``info``, which holds a :class:`DecisionRecord`
    (and its :class:`PlanOutcome`): field by field, a notable share of a training step
    (docs/benchmarks.md, "Figures behind the code's choices"; ``benchmarks/bench_training.py``).
    """

    __slots__ = ()

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


OPTIONS: tuple[str, ...] = ("reactive", "short", "medium", "long")
"""The meta-actions, in the order of ``MetaDecision.option`` (0 = reactive; 1, 2, 3 plan short / medium / long)."""
REACTIVE = 0
"""Index of the reactive option."""


@dataclass(frozen=True)
class WorldSnapshot(Immutable):
    """The world after a reset or a step (``wtp_msgs/msg/WorldState``)."""

    env: str
    episode: int
    task: int
    step: int
    """World steps since the reset."""
    state: tuple[float, ...]
    """``[task, variant, *encoded state]`` (``TaskEnv.state_vector``)."""
    distance_to_goal: float
    reward: float
    """Reward of the step that led here (0 after a reset)."""
    terminated: bool
    truncated: bool
    in_distribution: bool
    collision: bool = False
    """A moving obstacle blocked (or shortened) the step that led here (``info["collision"]``)."""
    deviated: bool = False
    """The step that led here did other than its action asked (``TaskEnv.deviated``: noise or a mover)."""

    @property
    def done(self) -> bool:
        """Whether the world episode is over."""
        return self.terminated or self.truncated


@dataclass(frozen=True)
class ReactiveOutput(Immutable):
    """The reactive policy's action and uncertainty for one state (``wtp_msgs/msg/ReactiveAction``)."""

    action: Action
    uncertainty: float
    """Ensemble disagreement: entropy of the mean distribution (nats) or sum of variances of the means."""


@dataclass(frozen=True)
class PlanOutcome(Immutable):
    """What came back for a plan request (the content of a ``Plan`` response, as the arbiter sees it).

    Attributes:
        actions: the plan (empty when the planner found none, refused, or did not answer).
        planning_time_s: the planner's own steady-clock search time when a search ran, else the
            time the arbiter waited for an answer (seconds, > 0).
        answered: False when the planner was unavailable or timed out.
        searched: True when the planner ran a search (its ``planning_time`` is then meaningful).
        nodes_expanded: search nodes expanded.
        reaches_goal: whether the plan ends at the goal (in the planner's model).
        status: how the search ended (``wtp_planner.PlanStatus`` value), empty without a search;
            ``"cancelled"`` when the requester cancelled the search (:meth:`cancelled_by_requester`).
        message: the planner's message, or why there was no answer.
        round_trip_s: request-to-answer wall time seen by the requester (seconds).
    """

    actions: tuple[Action, ...]
    planning_time_s: float
    answered: bool = True
    searched: bool = True
    nodes_expanded: int = 0
    reaches_goal: bool = False
    status: str = ""
    message: str = ""
    round_trip_s: float = 0.0

    @classmethod
    def unanswered(cls, reason: str, waited_s: float) -> PlanOutcome:
        """No answer: the planner is unavailable (``waited_s`` about 0) or timed out."""
        return cls((), waited_s, answered=False, searched=False, message=reason, round_trip_s=waited_s)

    @classmethod
    def cancelled_by_requester(cls, reason: str, waited_s: float) -> PlanOutcome:
        """No plan: the requester cancelled the search (it timed out, or the plan was no longer needed)."""
        return cls(
            (), waited_s, answered=False, searched=False, status="cancelled", message=reason, round_trip_s=waited_s
        )

    @property
    def cancelled(self) -> bool:
        """Whether the requester cancelled the search (:meth:`cancelled_by_requester`)."""
        return self.status == "cancelled"


@dataclass(frozen=True)
class DecisionRecord(Immutable):
    """One meta-step (``wtp_msgs/msg/MetaDecision``)."""

    episode: int
    meta_step: int
    option: int
    """Index into :data:`OPTIONS`."""
    horizon: int
    """Plan horizon k (0 for the reactive option)."""
    uncertainty: float
    """Reactive uncertainty at the decision state (raw, not the meta-observation feature)."""
    distance: float
    """Distance feature at the decision state (raw)."""
    cost: float
    """Reward charged for this option: the planning cost plus -1 per executed world step."""
    planning_time_s: float
    """0 for the reactive option; see :class:`PlanOutcome` for plan options."""
    steps_executed: int
    nodes_expanded: int
    fallback: bool
    fallback_reason: str
    actions: tuple[Action, ...]
    """The world actions executed, in order."""
    plan_status: str = ""
    round_trip_s: float = 0.0
    plan: PlanOutcome | None = None
    """The planner's answer for a plan option (None for the reactive option)."""
    continued: bool = False
    """Interruptible plans: this meta-step ran the next action of a running plan (``option`` is the plan's)."""
    interrupted: bool = False
    """Interruptible plans: this decision dropped the rest of a running plan."""

    @property
    def option_name(self) -> str:
        return OPTIONS[self.option]


@dataclass(frozen=True)
class EpisodeRecord(Immutable):
    """One finished episode (``wtp_msgs/msg/EpisodeSummary``)."""

    env: str
    episode: int
    task: int
    seed: int
    episode_return: float
    steps: int
    meta_steps: int
    success: bool
    option_counts: tuple[int, ...]
    """Decisions per option, in the order of :data:`OPTIONS`."""
    fallbacks: int
    wall_time_s: float = 0.0
    """Wall time of the episode as seen by whoever ran it (seconds)."""
    complete: bool = True
    """False when the episode was cut short by a failure of the graph (a lost node)."""
    invalid_reason: str = ""
    """Why the episode is not a valid episode of its run (empty: valid)."""
    continues: int = 0
    """Interruptible plans: meta-steps that continued a running plan (not counted in ``option_counts``)."""
    interruptions: int = 0
    """Interruptible plans: decisions that dropped the rest of a running plan."""
    collisions: int = 0
    """Moving worlds: world steps a moving obstacle blocked (``info["collision"]``; the gym bridge counts them)."""
    cancellations: int = 0
    """Plan searches the requester cancelled (the ROS arbiter's action goals: timed out, or no longer needed)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, option counts by name (``continues``, ``interruptions``, ``collisions`` and
        ``cancellations`` only when not zero)."""
        data: dict[str, Any] = {
            "env": self.env,
            "episode": self.episode,
            "task": self.task,
            "seed": self.seed,
            "episode_return": self.episode_return,
            "steps": self.steps,
            "meta_steps": self.meta_steps,
            "success": self.success,
            "option_counts": dict(zip(OPTIONS, self.option_counts, strict=True)),
            "fallbacks": self.fallbacks,
            "wall_time_s": self.wall_time_s,
            "complete": self.complete,
            "invalid_reason": self.invalid_reason,
        }
        if self.continues or self.interruptions:
            data.update(continues=self.continues, interruptions=self.interruptions)
        if self.collisions:
            data["collisions"] = self.collisions
        if self.cancellations:
            data["cancellations"] = self.cancellations
        return data
