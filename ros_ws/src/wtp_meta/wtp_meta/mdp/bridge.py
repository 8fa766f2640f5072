"""The meta-MDP as a gymnasium env: the gym bridge PPO trains on.

Observation: the meta-observation (:mod:`wtp_meta.mdp.observation`). Action: the option index
(``Discrete(4)``: reactive, short, medium, long; with interruptible plans ``Discrete(5)``, the
fifth :data:`~wtp_meta.mdp.option.CONTINUE`, and one meta-step per world step of a plan:
:class:`~wtp_meta.mdp.interrupt.PlanRunner`). One ``step`` is one meta-step with the option
semantics of :mod:`wtp_meta.mdp.option` (the same code the ROS arbiter runs), answered locally: the
planner through a :class:`~wtp_meta.mdp.caches.PlanCache`, the world by stepping the wrapped
:class:`~wtp_sim.TaskEnv`. ``info["decision"]`` is the step's
:class:`~wtp_sim.interface.records.DecisionRecord` (what the arbiter publishes as ``MetaDecision``) and the
last step of an episode carries ``info["episode_summary"]``, its
:class:`~wtp_sim.interface.records.EpisodeRecord`.

Time while planning (``MetaConfig.planning``): an :class:`ExecuteActions` first lets its
``idle_ticks`` pass in the world, the agent standing still (blocking planning's ``ceil(planning
cost)`` ticks; ``TaskEnv.pass_time``: nothing happens in a static world); a :class:`PassTime` (async mode) is
answered with one reactive step per tick. Plans use the config's ``planner_model``; with the
predictive model and blocking planning they are made for the state after those ticks
(:meth:`MetaConfig.planning_delay`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from wtp_meta.mdp.caches import NoPlanCache, PlanCache, ReactiveCache
from wtp_meta.mdp.config import MetaConfig
from wtp_meta.mdp.interrupt import PlanRunner
from wtp_meta.mdp.observation import DISTANCE_CLIP, MetaObservationBuilder
from wtp_meta.mdp.option import (
    ActUntilPlanned,
    AnchorPlan,
    AwaitPlan,
    EpisodeAccount,
    Execution,
    OnPlan,
    OptionAnswer,
    OptionRequest,
    PassTime,
    RequestPlan,
    StartPlan,
    check_option,
    drive,
)
from wtp_reactive import ReactivePolicy
from wtp_sim import TaskEnv
from wtp_sim.interface.records import Action, DecisionRecord, Immutable, PlanOutcome, ReactiveOutput

WorldStepHook = Callable[[TaskEnv, Action, Action, dict[str, Any]], None]
"""``hook(world, action, executed_action, world_info)`` after every world step."""
PlannedStepHook = Callable[[TaskEnv, Action], None]
"""``hook(world, action)`` before each world step of a plan (the state the planner chose ``action`` for)."""


_SHARED_ON_COPY = (int, float, bool, str, type(None), Immutable)


class StepInfo(dict):
    """A step's ``info``: a dict whose deep copy shares its immutable values instead of copying them.

    SB3's ``DummyVecEnv`` deep-copies every step's ``info``; through ``copy.deepcopy``'s general
    machinery its numbers and records were a notable share of a training step (docs/benchmarks.md,
    "Figures behind the code's choices").
    A value SB3 or a wrapper adds (``terminal_observation``, Monitor's ``episode``) is still deep-copied.
    """

    def __deepcopy__(self, memo: dict[int, Any]) -> StepInfo:
        return StepInfo(
            (key, value if isinstance(value, _SHARED_ON_COPY) else copy.deepcopy(value, memo))
            for key, value in self.items()
        )


class MetaEnv(gym.Env):
    """The meta-MDP over a world env, the planner and a reactive policy (module docstring).

    Args:
        world: the world environment.
        reactive: the reactive option (anything with ``act`` and ``uncertainty_scale``).
        config: the meta-MDP settings (None: the env's defaults).
        plan_cache: the planner memo (pass one to share it between envs; None: a PlanCache for an env
            with integer states, no cache for a continuous env).
        cache_reactive: memoise the reactive policy per state (a learning policy's owner empties it
            with ``reactive.clear()`` whenever the policy changes, as joint training does; None:
            on for an env with integer states, off for a continuous one). A continuous env without
            noise repeats states whenever the same options are taken, so training and evaluation
            turn both memos on there (``training.evaluation.memo_caches``).
        reactive_cache: the reactive memo to use (pass one to share it between envs of the same policy;
            None: a ReactiveCache as ``cache_reactive`` says).

    ``on_world_step``, if set, is called after every world step (recording, visualisation);
    ``before_planned_step`` before each step of a plan (joint training collects the planner's
    state-action pairs with it). Neither may change the world.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        world: TaskEnv,
        reactive: ReactivePolicy,
        config: MetaConfig | None = None,
        plan_cache: PlanCache | None = None,
        cache_reactive: bool | None = None,
        reactive_cache: ReactiveCache | None = None,
    ) -> None:
        self.world = world
        self.config = (config or MetaConfig()).resolved(world.name)
        exact = world.integer_state  # in training, continuous states repeat only at task starts
        if reactive_cache is not None and reactive_cache.policy is not reactive:
            raise ValueError("reactive_cache memoises another reactive policy than the one given")
        if reactive_cache is None:
            reactive_cache = ReactiveCache(reactive, enabled=exact if cache_reactive is None else cache_reactive)
        self.reactive = reactive_cache
        self.plans = plan_cache if plan_cache is not None else (PlanCache() if exact else NoPlanCache())
        self.builder = MetaObservationBuilder(self.config, self.reactive.uncertainty_scale, world.distance_scale)
        self.observation_space = gym.spaces.Box(0.0, DISTANCE_CLIP, shape=(self.builder.size,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(self.config.num_actions)
        self.runner = PlanRunner(self.config)
        self.on_world_step: WorldStepHook | None = None
        self.before_planned_step: PlannedStepHook | None = None
        self.episode = 0
        """Number of the current episode: ``reset(options={"episode": n})`` sets it (default 0)."""
        self.reactive_output = ReactiveOutput(0, 0.0)
        """The reactive output at the current (decision) state."""
        self.distance = 0.0
        """The distance feature at the current state, computed once per meta-step."""
        self._previous_option: int | None = None
        self._account = EpisodeAccount()
        self._collisions = 0
        """World steps of this episode that a moving obstacle blocked."""
        self._seed = -1
        self._started: PlanOutcome | None = None
        """The outcome of the search a StartPlan started (asynchronous planning), until AwaitPlan takes it."""
        self._planned_from: Any = None
        """The world state the last plan was made from (``MetaConfig.places_agent_on_plan`` only)."""
        self._stepped: tuple[DecisionRecord, Execution] | None = None
        """The record and execution of a :meth:`begin_step` whose :meth:`end_step` is due."""

    # -- meta-observation ------------------------------------------------------------------

    def _observation(self, reactive_output: ReactiveOutput | None = None) -> np.ndarray:
        self.reactive_output = self.reactive.act_in(self.world) if reactive_output is None else reactive_output
        self.distance = self.world.distance_to_goal()
        return self.builder.push(
            self.reactive_output.uncertainty,
            self.distance,
            self._previous_option,
            self.runner.monitor(),
            self.world.steps,
        )

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options`` go to the world env, except ``episode`` (the number in the records)."""
        self.begin_reset(seed=seed, options=options)
        return self.end_reset()

    def begin_reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        """:meth:`reset` up to its observation, which :meth:`end_reset` makes (a vectorised caller computes the
        reactive outputs of several envs' new states in one batch between the two: ``training.vec_env``)."""
        super().reset(seed=seed)
        world_options = dict(options or {})
        self.episode = int(world_options.pop("episode", 0))
        self.world.begin(seed=seed, options=world_options or None)  # the observation only if the memo misses
        self.builder.reset()
        self.runner.reset()
        self._seed = -1 if seed is None else int(seed)
        self._previous_option = None
        self._account = EpisodeAccount()
        self._collisions = 0

    def end_reset(self, reactive_output: ReactiveOutput | None = None):
        """:meth:`reset`'s ``(observation, info)``; ``reactive_output``: the reactive output at the start state,
        if the caller computed it (None: computed here)."""
        obs = self._observation(reactive_output)
        return obs, self._info()

    def step(self, option: Any):
        self.begin_step(option)
        return self.end_step()

    def begin_step(self, option: Any) -> None:
        """:meth:`step` up to its observation, which :meth:`end_step` makes (as :meth:`begin_reset`)."""
        option = check_option(option, self.config.interrupt)
        episode = self.runner.step(option, self.reactive_output, self.distance, self.episode, self._account.meta_steps)
        record, execution = drive(episode, self._perform)
        self._account.add(record)
        self._previous_option = record.option
        self._stepped = record, execution

    def end_step(self, reactive_output: ReactiveOutput | None = None):
        """:meth:`step`'s ``(observation, cost, terminated, truncated, info)``; ``reactive_output``: the reactive
        output at the state the option left, if the caller computed it (None: computed here)."""
        assert self._stepped is not None, "end_step() without begin_step()"
        (record, execution), self._stepped = self._stepped, None
        obs = self._observation(reactive_output)
        info = self._info()
        info["decision"] = record
        if execution.done:
            info["episode_summary"] = self._account.record(
                self.world.name,
                self.episode,
                self.world.task_index,
                self._seed,
                execution.terminated,
                collisions=self._collisions,
            )
        return obs, float(record.cost), execution.terminated, execution.truncated, info

    def _perform(self, request: OptionRequest) -> OptionAnswer:
        if isinstance(request, RequestPlan):
            return self._plan(request.horizon)
        if isinstance(request, StartPlan):  # the search runs at once: simulated time, nothing to overlap
            self._started = self._plan(request.horizon)
            return None
        if isinstance(request, (AnchorPlan, OnPlan)):  # where the agent now is on the last plan (its start state)
            world, model = self.world, self.config.planner_model
            task, variant, start = world.task_index, world.variant_index, self._planned_from
            if isinstance(request, AnchorPlan):
                return world.anchor_index(task, variant, start, request.actions, world.state, model)
            return world.off_plan(task, variant, start, request.actions, request.index, world.state, model)
        if isinstance(request, AwaitPlan):  # never cancelled: the search has already finished
            assert self._started is not None, "AwaitPlan without a StartPlan"
            outcome, self._started = self._started, None
            return outcome
        if isinstance(request, PassTime):
            return self._act_reactively(request.ticks)
        if isinstance(request, ActUntilPlanned):  # simulated time: the search's measured time in ticks
            assert self._started is not None, "ActUntilPlanned without a StartPlan"
            return self._act_reactively(self.config.planning_ticks(request.horizon, self._started.planning_time_s))
        if request.idle_ticks:  # blocking planning's ticks (none for the reactive option: the common step)
            self.world.pass_time(request.idle_ticks)
        rewards: list[float] = []
        deviations: list[bool] = []
        terminated = truncated = False
        for action in request.actions:
            if request.planned and self.before_planned_step is not None:
                self.before_planned_step(self.world, action)
            reward, terminated, truncated, world_info = self.world.advance(action)
            if self.on_world_step is not None:
                self.on_world_step(self.world, action, world_info["executed_action"], world_info)
            rewards.append(reward)
            self._collisions += world_info.get("collision", False)
            if self.config.interrupt:  # the plan monitor's deviation: noise changed the action, or a mover blocked it
                deviations.append(self.world.deviated(action, world_info))
            if terminated or truncated:
                break
        return Execution(tuple(rewards), terminated, truncated, deviations=tuple(deviations))

    def _plan(self, horizon: int) -> PlanOutcome:
        config, world = self.config, self.world
        delay = config.planning_delay(horizon)
        if config.places_agent_on_plan:  # what the plan starts from (PlanCache.plan's state): not on the hot path else
            self._planned_from = (
                world.idle_state(world.task_index, world.variant_index, world.state, delay) if delay else world.state
            )
        return self.plans.plan(world, horizon, config.planner_model, delay)

    def _act_reactively(self, ticks: int) -> Execution:
        """Asynchronous planning: one reactive step per tick while the plan is made."""
        actions: list[Action] = []
        rewards: list[float] = []
        terminated = truncated = False
        for _ in range(ticks):
            action = self.reactive.act_in(self.world).action
            reward, terminated, truncated, world_info = self.world.advance(action)
            if self.on_world_step is not None:
                self.on_world_step(self.world, action, world_info["executed_action"], world_info)
            actions.append(action)
            rewards.append(reward)
            self._collisions += world_info.get("collision", False)
            if terminated or truncated:
                break
        return Execution(tuple(rewards), terminated, truncated, actions=tuple(actions))

    def _info(self) -> StepInfo:
        return StepInfo(
            {
                "task": self.world.task_index,
                "variant": self.world.variant_index,
                "in_distribution": self.world.in_distribution,
                "uncertainty": self.reactive_output.uncertainty,
                "distance": self.distance,
            }
        )
