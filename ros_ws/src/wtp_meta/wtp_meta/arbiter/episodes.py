"""The meta-arbiter's logic without ROS: episodes of meta-steps against requests a driver performs.

:meth:`Arbiter.run_episode` is a sans-IO generator. Around each meta-step of
:mod:`wtp_meta.mdp.option` (the same code the gym bridge runs) it yields what it needs done:

* :class:`ResetWorld` -> the :class:`~wtp_sim.interface.records.WorldSnapshot` of the new episode;
* :class:`AwaitReactive` -> the :class:`~wtp_sim.interface.records.ReactiveOutput` of a state;
* the meta-step's :class:`~wtp_meta.mdp.RequestPlan` and :class:`~wtp_meta.mdp.ExecuteActions`;
* :class:`Publish` of each finished :class:`~wtp_sim.interface.records.DecisionRecord` and of the episode's
  :class:`~wtp_sim.interface.records.EpisodeRecord` -> None.

The ROS node (``wtp_meta.arbiter_node``) performs them with services and topics; tests perform
them with a plain function (:func:`wtp_meta.mdp.drive`), so both run the exact same logic. An
episode with the same policy, ensemble, task and seed (no noise) matches the gym bridge exactly:
same options, same actions, same return to the last bit.

The arbiter checks that every world state it receives continues its own episode: the reset
answers with step 0 of the requested episode number, and each executed action advances the step
by one. A state that does not (another client reset or stepped the simulator) ends the episode
at once, marked invalid (``EpisodeRecord.invalid_reason``). A driver that loses the simulator or
the reactive policy mid-episode throws :class:`NodeLostError` into the episode: it ends at once,
marked incomplete (``EpisodeRecord.complete``), and its summary is still published.
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from wtp_meta.arbiter.policy_file import MetaPolicyFileError
from wtp_meta.mdp import EpisodeAccount, MetaConfig, MetaObservationBuilder, OptionError, check_option
from wtp_meta.mdp.interrupt import PlanRunner
from wtp_meta.mdp.option import OptionAnswer, OptionRequest
from wtp_sim.interface.records import DecisionRecord, EpisodeRecord, ReactiveOutput, WorldSnapshot


class ArbiterError(RuntimeError):
    """The arbiter cannot continue (a world step refused, an answer that breaks the protocol)."""


class NodeLostError(Exception):
    """Thrown into an episode by its driver when the world or the reactive policy stopped answering.

    The episode then ends at once, its record marked incomplete (``EpisodeRecord.complete``).
    """


class MetaPolicy(Protocol):
    """What the arbiter needs of a trained meta-policy (SB3's ``predict``)."""

    def predict(self, observation: np.ndarray, deterministic: bool = False) -> tuple[Any, Any]:
        """The option for one meta-observation, and the policy's recurrent state (unused)."""
        ...


@dataclass(frozen=True)
class ResetWorld:
    """Reset the world to a new episode; answered with a :class:`~wtp_sim.interface.records.WorldSnapshot`."""

    episode: int
    task: int | None
    """Task index, or None to let the simulator draw it from ``seed``."""
    seed: int
    """Episode seed (variant, noise; and the task when ``task`` is None)."""


@dataclass(frozen=True)
class AwaitReactive:
    """Wait for the reactive output of the state ``(episode, step)``; answered with a ReactiveOutput."""

    episode: int
    step: int


@dataclass(frozen=True)
class Publish:
    """Publish a finished record (DecisionRecord or EpisodeRecord); answered with None."""

    record: DecisionRecord | EpisodeRecord


Request = ResetWorld | AwaitReactive | Publish | OptionRequest
Answer = WorldSnapshot | ReactiveOutput | OptionAnswer | None


def episode_seed(base_seed: int, episode: int) -> int:
    """The env seed of episode ``episode`` of a run with seed ``base_seed``.

    The offline evaluation (``training.evaluation.evaluate``) uses the same seeds, so episode ``i``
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
        config: the meta-MDP settings the policy was trained with (resolved horizons).
        uncertainty_scale: the reactive policy's largest uncertainty (from its model file).
        distance_scale: the env's typical start distance (``TaskEnv.distance_scale``).
        keep_decisions: keep every decision in :attr:`decisions` (off for long runs: memory).
    """

    env: str
    policy: MetaPolicy
    config: MetaConfig
    uncertainty_scale: float
    distance_scale: float
    keep_decisions: bool = True
    decisions: list[DecisionRecord] = field(default_factory=list)
    """Every decision of every episode run so far, in order (when ``keep_decisions``)."""

    def __post_init__(self) -> None:
        self.config = self.config.resolved(self.env)
        self.runner = PlanRunner(self.config)
        """Runs the meta-steps; with interruptible plans it holds the running plan (the gym bridge's rule)."""
        self.builder = MetaObservationBuilder(self.config, self.uncertainty_scale, self.distance_scale)
        shape = getattr(getattr(self.policy, "observation_space", None), "shape", None)
        if shape is not None and tuple(shape) != (self.builder.size,):
            raise MetaPolicyFileError(
                f"the meta-policy expects meta-observations of shape {tuple(shape)}, but history="
                f"{self.config.history} ablation={self.config.ablation} interrupt={self.config.interrupt} gives "
                f"({self.builder.size},); "
                "use the settings the policy was trained with"
            )

    def choose(self, observation: np.ndarray) -> int:
        """The meta-policy's deterministic option for one meta-observation (or CONTINUE, interruptible plans)."""
        option = np.asarray(self.policy.predict(observation, deterministic=True)[0]).reshape(())
        try:
            return check_option(option.item(), self.config.interrupt)
        except OptionError as exc:
            raise ArbiterError(f"the meta-policy returned an invalid option: {exc}") from None

    def run_episode(self, episode: int, task: int | None, seed: int) -> Generator[Request, Answer, EpisodeRecord]:
        """One episode; yields requests, receives their answers, returns the :class:`EpisodeRecord`."""
        started = time.perf_counter()
        self.builder.reset()
        self.runner.reset()
        account = EpisodeAccount()
        previous: int | None = None
        invalid = lost = ""
        collisions = 0
        world: WorldSnapshot | None = None
        try:
            answer = yield ResetWorld(episode, task, seed)
            assert isinstance(answer, WorldSnapshot), (
                f"ResetWorld must be answered with a WorldSnapshot, got {answer!r}"
            )
            world = answer
            invalid = _foreign(world, episode, 0)
            while not world.done and not invalid:
                reactive = yield AwaitReactive(world.episode, world.step)
                assert isinstance(reactive, ReactiveOutput), f"AwaitReactive needs a ReactiveOutput, got {reactive!r}"
                observation = self.builder.push(
                    reactive.uncertainty, world.distance_to_goal, previous, self.runner.monitor(), world.step
                )
                option = self.choose(observation)
                step_before = world.step
                record, execution = yield from self.runner.step(
                    option, reactive, world.distance_to_goal, episode, account.meta_steps
                )
                if len(execution.snapshots) != len(execution.rewards) or not execution.snapshots:
                    raise ArbiterError(
                        "ExecuteActions must be answered with the world snapshot of every executed action"
                    )
                for offset, snapshot in enumerate(execution.snapshots, start=1):
                    invalid = invalid or _foreign(snapshot, episode, step_before + offset)
                world = execution.snapshots[-1]
                collisions += sum(snapshot.collision for snapshot in execution.snapshots)
                account.add(record)
                if self.keep_decisions:
                    self.decisions.append(record)
                yield Publish(record)
                previous = record.option  # as the gym bridge: a continued plan's step counts as its option
        except NodeLostError as exc:
            lost = str(exc) or "a node of the graph was lost"
        summary = account.record(
            self.env,
            episode,
            world.task if world is not None else (-1 if task is None else task),
            seed,
            world is not None and world.terminated and not invalid and not lost,
            time.perf_counter() - started,
            complete=not lost,
            invalid_reason=invalid or lost,
            collisions=collisions,
        )
        yield Publish(summary)
        return summary


@dataclass(frozen=True)
class ArbiterRun:
    """Everything one run of the arbiter produced, in order."""

    episodes: list[EpisodeRecord]
    decisions: list[DecisionRecord]
    ignored_messages: int = 0
    """Incoming messages the arbiter refused as invalid or foreign (the ROS arbiter counts them)."""
    refused: dict[str, int] = field(default_factory=dict)
    """Messages refused as forged or replayed, per node (``sim``, ``planner``, ``reactive``, ``arbiter``),
    as each last reported it (:mod:`wtp_sim.interface.auth`)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the episode records and, per decision, what the benchmark and replay need."""
        return {
            "ignored_messages": self.ignored_messages,
            "refused": dict(self.refused),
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
                    "actions": [a if isinstance(a, int) else list(a) for a in d.actions],
                }
                for d in self.decisions
            ],
        }


def _foreign(snapshot: WorldSnapshot, episode: int, step: int) -> str:
    """Why ``snapshot`` is not step ``step`` of episode ``episode`` (empty when it is)."""
    if snapshot.episode != episode or snapshot.step != step:
        return (
            f"the simulator answered with episode {snapshot.episode} step {snapshot.step} where episode {episode} "
            f"step {step} was due: another client reset or stepped it"
        )
    return ""
