"""The meta-arbiter's logic without ROS: episodes, options, planning costs and fallbacks.

The arbiter is written *sans-IO*: :meth:`Arbiter.run_episode` is a generator that yields what
it needs done (reset the world, wait for the reactive output of a state, ask for a plan, step
the world, publish a record) and receives each answer through ``send``. The ROS node
(``arbiter_node.py``) performs the requests with services and topics; :func:`drive` performs
them with a plain function, which lets tests run the exact same logic without a graph.

One meta-step, with the accounting of :mod:`wtp_meta.meta_env` (the gym bridge):

1. Wait for the reactive output ``(action, uncertainty)`` of the current state.
2. Build the meta-observation with :class:`~wtp_meta.meta_env.MetaObservationBuilder` from the
   uncertainty, the state's distance to the goal and the previous option; the meta-policy picks
   an option with ``predict(obs, deterministic=True)``.
3. Reactive: one world step, cost -1. Plan of horizon ``k``: cost ``-planning_cost`` (``alpha*k``,
   or the planner's measured time / ``control_period`` in latency mode), then the plan's actions
   open loop, -1 per executed step, stopping only when the world episode terminates or truncates.

Fallback rule (a plan option that yields no action): the arbiter takes the reactive action of
the current state for one step and flags the decision. Whatever the reason, the decision is
charged like the gym bridge charges an empty plan: the planning cost of the chosen option plus
-1 for the step. In latency mode the planning time is the server's measured search time when a
search ran, else the time the arbiter spent waiting for an answer (an unavailable planner costs
almost nothing, a timed-out one the whole timeout). Reasons:

* ``empty plan``: the planner searched and found no action improving on the state (as offline);
* ``planner refused``: the planner rejected the request (its message is kept);
* ``planner unavailable``: no server for ``/wtp/plan``;
* ``planner timed out``: no answer within the arbiter's ``plan_timeout``.

Each decision's ``cost`` is exactly the reward added to the episode return, in the same order
of additions as the gym bridge, so ``sum(cost) == episode_return`` holds bit for bit, and an
episode with the same policy, ensemble, task and seed (no noise) matches the gym bridge exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from wtp_meta.meta_env import OPTIONS, MetaConfig, MetaObservationBuilder, planning_cost

REACTIVE = 0
"""Option index of the reactive option (``MetaDecision.REACTIVE``); 1, 2, 3 are short, medium, long."""


class ArbiterError(RuntimeError):
    """The arbiter cannot continue (a world step refused, an answer that breaks the protocol)."""


class MetaPolicyFileError(RuntimeError):
    """A meta-policy file that is missing, unreadable or does not fit the meta-MDP."""


class MetaPolicy(Protocol):
    """What the arbiter needs of a trained meta-policy (SB3's ``predict``)."""

    def predict(self, observation: np.ndarray, deterministic: bool = False) -> tuple[Any, Any]:
        """The option for one meta-observation, and the policy's recurrent state (unused)."""
        ...


# -- requests (yielded by the arbiter) ---------------------------------------------------------


@dataclass(frozen=True)
class ResetWorld:
    """Reset the world to a new episode; answered with a :class:`WorldSnapshot`."""

    episode: int
    task: int | None
    """Task index, or None to let the simulator draw it from ``seed``."""
    seed: int
    """Episode seed (variant, noise; and the task when ``task`` is None)."""


@dataclass(frozen=True)
class AwaitReactive:
    """Wait for the reactive output of the state ``(episode, step)``; answered with :class:`ReactiveOutput`."""

    episode: int
    step: int


@dataclass(frozen=True)
class RequestPlan:
    """Ask the planner for a plan; answered with a :class:`PlanOutcome` (never an exception)."""

    state: tuple[float, ...]
    """The world's state vector ``[task, variant, *state]`` (``TaskEnv.state_vector``)."""
    horizon: int


@dataclass(frozen=True)
class StepWorld:
    """Apply one action to the world; answered with the new :class:`WorldSnapshot`."""

    action: int


@dataclass(frozen=True)
class Publish:
    """Publish a finished record (:class:`DecisionRecord` or :class:`EpisodeRecord`); answered with None."""

    record: DecisionRecord | EpisodeRecord


Request = ResetWorld | AwaitReactive | RequestPlan | StepWorld | Publish


# -- answers (sent back to the arbiter) --------------------------------------------------------


@dataclass(frozen=True)
class WorldSnapshot:
    """The world after a reset or a step (the content of a ``WorldState`` message)."""

    episode: int
    task: int
    step: int
    state: tuple[float, ...]
    distance_to_goal: float
    reward: float
    terminated: bool
    truncated: bool
    in_distribution: bool = False

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


@dataclass(frozen=True)
class ReactiveOutput:
    """The reactive ensemble's action and uncertainty (nats) for one state."""

    action: int
    uncertainty: float


@dataclass(frozen=True)
class PlanOutcome:
    """What came back for a :class:`RequestPlan`.

    Attributes:
        actions: the plan (empty when the planner found none, refused, or did not answer).
        planning_time_s: the planner's own steady-clock search time when a search ran, else the
            time the arbiter waited for an answer (seconds, > 0).
        answered: False when the planner was unavailable or timed out.
        searched: True when the planner ran a search (its ``planning_time`` is then meaningful).
        message: the planner's message, or why there was no answer.
        round_trip_s: request-to-answer wall time seen by the arbiter (seconds).
    """

    actions: tuple[int, ...]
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


# -- records (published by the arbiter) --------------------------------------------------------


@dataclass(frozen=True)
class DecisionRecord:
    """One meta-step (the content of a ``MetaDecision`` message)."""

    episode: int
    meta_step: int
    option: int
    horizon: int
    uncertainty: float
    distance: float
    cost: float
    """Reward charged for this option (planning cost plus -1 per executed step); negative."""
    planning_time_s: float
    """0 for the reactive option; see :class:`PlanOutcome` for plan options."""
    steps_executed: int
    nodes_expanded: int
    fallback: bool
    fallback_reason: str
    actions: tuple[int, ...]
    """The world actions sent, in order."""
    plan_status: str = ""
    round_trip_s: float = 0.0

    @property
    def option_name(self) -> str:
        return OPTIONS[self.option]


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode (the content of an ``EpisodeSummary`` message)."""

    env: str
    episode: int
    task: int
    seed: int
    episode_return: float
    steps: int
    meta_steps: int
    success: bool
    option_counts: tuple[int, int, int, int]
    fallbacks: int
    wall_time_s: float = 0.0
    """Wall time from the reset request to the last answer, as seen by the arbiter (seconds)."""

    def to_dict(self) -> dict[str, Any]:
        return {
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
        }


@dataclass(frozen=True)
class ArbiterRun:
    """Everything one run of the arbiter produced, in order."""

    episodes: list[EpisodeRecord]
    decisions: list[DecisionRecord]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the episode records and, per decision, what the benchmark and replay need."""
        return {
            "episodes": [e.to_dict() for e in self.episodes],
            "decisions": [
                {
                    "episode": d.episode,
                    "meta_step": d.meta_step,
                    "option": d.option_name,
                    "horizon": d.horizon,
                    "cost": d.cost,
                    "planning_time_s": d.planning_time_s,
                    "round_trip_s": d.round_trip_s,
                    "steps_executed": d.steps_executed,
                    "fallback_reason": d.fallback_reason,
                    "actions": list(d.actions),
                }
                for d in self.decisions
            ],
        }


# -- the arbiter -------------------------------------------------------------------------------


def episode_seed(base_seed: int, episode: int) -> int:
    """The env seed of episode ``episode`` of a run with seed ``base_seed``.

    The offline evaluation (``training.pipeline.evaluate``) uses the same seeds, so episode ``i``
    of a bringup with ``--seed s`` is episode ``i`` of the offline evaluation of seed ``s``, and
    every method of one seed sees the same episodes (a paired comparison).
    """
    return 1_000_003 * (base_seed + 1) + episode


@dataclass
class Arbiter:
    """Runs episodes of the meta-MDP against requests a driver performs (module docstring).

    Args:
        env: environment name (goes into the episode records).
        policy: the trained meta-policy.
        config: the meta-MDP settings the policy was trained with (horizons, history, ablation,
            alpha; ``planning_cost`` and ``control_period`` choose what a plan is charged).
        max_uncertainty: the ensemble's largest uncertainty, ``log d`` for d discrete actions.
        distance_scale: the env's typical start distance (``TaskEnv.distance_scale``).
    """

    env: str
    policy: MetaPolicy
    config: MetaConfig
    max_uncertainty: float
    distance_scale: float
    decisions: list[DecisionRecord] = field(default_factory=list)
    """Every decision of every episode run so far (in order)."""

    def __post_init__(self) -> None:
        self.builder = MetaObservationBuilder(self.config, self.max_uncertainty, self.distance_scale)
        shape = getattr(getattr(self.policy, "observation_space", None), "shape", None)
        if shape is not None and tuple(shape) != (self.builder.size,):
            raise MetaPolicyFileError(
                f"the meta-policy expects meta-observations of shape {tuple(shape)}, but history="
                f"{self.config.history} ablation={self.config.ablation} gives ({self.builder.size},); "
                "use the settings the policy was trained with"
            )

    def choose(self, observation: np.ndarray) -> int:
        """The meta-policy's deterministic option for one meta-observation."""
        option = int(np.asarray(self.policy.predict(observation, deterministic=True)[0]).reshape(()))
        if not 0 <= option < len(OPTIONS):
            raise ArbiterError(f"meta-policy returned option {option}; valid options are 0..{len(OPTIONS) - 1}")
        return option

    def run_episode(
        self, episode: int, task: int | None, seed: int
    ) -> Generator[Request, WorldSnapshot | ReactiveOutput | PlanOutcome | None, EpisodeRecord]:
        """One episode; yields requests, receives their answers, returns the :class:`EpisodeRecord`."""
        started = time.perf_counter()
        world = yield ResetWorld(episode, task, seed)
        assert isinstance(world, WorldSnapshot), f"ResetWorld must be answered with a WorldSnapshot, got {world!r}"
        self.builder.reset()
        previous: int | None = None
        episode_return = 0.0
        counts = [0] * len(OPTIONS)
        fallbacks = meta_step = steps = 0
        while not world.done:
            reactive = yield AwaitReactive(world.episode, world.step)
            assert isinstance(reactive, ReactiveOutput), f"AwaitReactive needs a ReactiveOutput, got {reactive!r}"
            observation = self.builder.push(reactive.uncertainty, world.distance_to_goal, previous)
            option = self.choose(observation)
            decision_world = world
            cost = 0.0
            horizon = nodes = 0
            planning_time_s = round_trip_s = 0.0
            reason = status = ""
            actions: tuple[int, ...] = (reactive.action,)
            if option != REACTIVE:
                horizon = int(self.config.horizons[option - 1])
                outcome = yield RequestPlan(tuple(world.state), horizon)
                assert isinstance(outcome, PlanOutcome), f"RequestPlan needs a PlanOutcome, got {outcome!r}"
                planning_time_s, round_trip_s = outcome.planning_time_s, outcome.round_trip_s
                nodes, status = outcome.nodes_expanded, outcome.status
                cost = -planning_cost(self.config, horizon, planning_time_s)
                if outcome.actions:
                    actions = outcome.actions
                else:
                    reason = fallback_reason(outcome)
            sent: list[int] = []
            for action in actions:
                world = yield StepWorld(action)
                assert isinstance(world, WorldSnapshot), (
                    f"StepWorld must be answered with a WorldSnapshot, got {world!r}"
                )
                sent.append(action)
                cost += world.reward
                if world.done:
                    break
            episode_return += cost
            steps += len(sent)
            counts[option] += 1
            fallbacks += int(bool(reason))
            record = DecisionRecord(
                episode=episode,
                meta_step=meta_step,
                option=option,
                horizon=horizon,
                uncertainty=reactive.uncertainty,
                distance=decision_world.distance_to_goal,
                cost=cost,
                planning_time_s=planning_time_s,
                steps_executed=len(sent),
                nodes_expanded=nodes,
                fallback=bool(reason),
                fallback_reason=reason,
                actions=tuple(sent),
                plan_status=status,
                round_trip_s=round_trip_s,
            )
            self.decisions.append(record)
            yield Publish(record)
            previous = option
            meta_step += 1
        summary = EpisodeRecord(
            env=self.env,
            episode=episode,
            task=world.task,
            seed=seed,
            episode_return=episode_return,
            steps=steps,
            meta_steps=meta_step,
            success=world.terminated,
            option_counts=tuple(counts),  # type: ignore[arg-type]
            fallbacks=fallbacks,
            wall_time_s=time.perf_counter() - started,
        )
        yield Publish(summary)
        return summary


def fallback_reason(outcome: PlanOutcome) -> str:
    """Why a plan option fell back to the reactive action (module docstring lists the cases)."""
    if not outcome.answered:
        return outcome.message
    if not outcome.searched:
        return f"planner refused: {outcome.message}"
    return f"empty plan (status {outcome.status or 'failed'})"


def plan_actions(values: list[float] | tuple[float, ...], action_dim: int) -> tuple[int, ...]:
    """Discrete plan actions from a flat ``Plan`` response (``action_dim`` must be 1).

    Raises:
        ArbiterError: a shape or value that is not a list of integer actions.
    """
    if values and action_dim != 1:
        raise ArbiterError(f"discrete envs need plans with action_dim 1, got {action_dim}")
    out = []
    for v in values:
        if not (math.isfinite(v) and float(v).is_integer()):
            raise ArbiterError(f"plan action {v!r} is not an integer action")
        out.append(int(v))
    return tuple(out)


def drive(episode: Generator[Request, Any, EpisodeRecord], perform: Callable[[Request], Any]) -> EpisodeRecord:
    """Run an episode generator to its end with a synchronous ``perform(request) -> answer``."""
    answer = None
    while True:
        try:
            request = episode.send(answer)
        except StopIteration as stop:
            return stop.value
        answer = perform(request)


def load_meta_policy(path: str | Path):
    """Load a saved SB3 PPO meta-policy on the CPU.

    Raises:
        MetaPolicyFileError: the file is missing, corrupt or not an SB3 model.
    """
    path = Path(path)
    if not path.is_file():
        raise MetaPolicyFileError(f"meta-policy file not found: {path}")
    from stable_baselines3 import PPO

    try:
        return PPO.load(path, device="cpu")
    except Exception as exc:  # SB3 raises many types for a corrupt zip
        raise MetaPolicyFileError(
            f"meta-policy file {path} is corrupt or unreadable ({type(exc).__name__}: {exc})"
        ) from exc
