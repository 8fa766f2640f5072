"""The task-environment base class: one mechanism, small hooks per environment.

Every environment of the suite is a goal-reaching gymnasium env over a fixed, seeded *task
set*. A task is one layout (object configuration, start, goal); Maze tasks carry several
start/goal *variants*. The first ``round(id_fraction * num_tasks)`` tasks are in-distribution
(ID) for the reactive policy, the rest out-of-distribution (OOD). The task set depends only
on ``(env, num_tasks, task_seed)``, never on the episode seed, so it is the same on every
machine.

Shared semantics (subclasses only supply the facts and hooks listed below):

* Reward: -1 per world step (one unit of time); the meta level adds planning costs.
* Termination: the goal is reached (``is_success``). Truncation: ``max_steps`` world steps.
* Actions and action noise: :mod:`wtp_sim.actions` (:class:`~wtp_sim.actions.ActionRules`).
* All randomness comes from ``self.np_random`` (seeded by ``reset(seed=...)``).
* The planner plans on ``planning_problem(task, variant, state)``: an exact model of the task's
  dynamics as a search problem (grid envs: their world model; continuous envs: a lattice anchored
  at the state). ``state`` is the current state in the env's compact hashable form.
* ``distance_to_goal()`` is the meta-observation's distance feature: computable without search.

Facts every env class declares (class attributes, found through the registry; nothing about an
env is stored anywhere else): ``name``, ``title``, ``plan_horizons`` (short, medium, long),
``task_horizon`` (the appendix's row), ``default_max_steps``, ``default_timesteps`` (PPO
budget), ``distance_scale``, ``demo_steps`` (behaviour-cloning states), ``camera_names`` (the
image parts of the observation), ``integer_state``, ``task_fingerprint``; and how to draw states
for replay (:meth:`TaskEnv.draw`).
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from typing import Any, ClassVar, Generic, TypeVar

import gymnasium as gym
import numpy as np

from wtp_sim.actions import ActionRules
from wtp_sim.env_config import EnvConfig, EnvConfigError
from wtp_sim.interface.records import Action, WorldSnapshot
from wtp_sim.planning_problem import PlanningProblem
from wtp_sim.task_sets import task_set

S = TypeVar("S", bound=Hashable)


class TaskEnv(ActionRules, Generic[S]):
    """Base class of the suite; see the module docstring for the shared semantics.

    Subclasses set the class attributes and implement the hooks. ``reset`` accepts
    ``options={"task": i, "variant": j}`` to choose the task (default: uniform over the whole
    task set) and the start/goal variant (default: uniform over the task's variants).
    """

    # -- facts -----------------------------------------------------------------------------
    name: ClassVar[str]
    """Short name used everywhere (CLI, results, ROS parameter)."""
    title: ClassVar[str]
    """Name in tables and figures (e.g. ``Box Push``)."""
    plan_horizons: ClassVar[tuple[int, int, int]]
    """Short / medium / long plan horizons k (the paper's appendix table)."""
    task_horizon: ClassVar[int]
    """The appendix's "task horizon": the plan horizons are about 15%/30%/50% of it."""
    default_max_steps: ClassVar[int]
    """Default episode time limit in world steps."""
    default_timesteps: ClassVar[int]
    """Default PPO budget in meta-steps (where the learning curves flatten, docs/timesteps.md)."""
    distance_scale: ClassVar[float]
    """Typical magnitude of ``distance_to_goal`` at a start state, for normalisation."""
    demo_steps: ClassVar[int] = 10_000
    """Planner-labelled states for behaviour cloning (the appendix's "steps collected")."""
    camera_names: ClassVar[tuple[str, ...]] = ()
    """Names of the image parts of the reactive observation (one ``sensor_msgs/Image`` topic each)."""
    integer_state: ClassVar[bool] = True
    """Whether :meth:`encode_state` yields integers (grid envs) rather than floats."""
    task_fingerprint: ClassVar[str] = ""
    """First 16 hex digits of the SHA-256 of ``repr(tasks)`` for the default task set: if a dependency
    (numpy's generator, MiniGrid's layouts) changes the tasks, every stored result is about other
    tasks, and the registry test says so."""
    state_size: ClassVar[int]
    """Length of :meth:`encode_state`."""
    moving_supported: ClassVar[bool] = False
    """Whether the env implements ``wtp_sim.moving.MovingHooks`` (``EnvConfig.dynamics="moving"``)."""
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __new__(cls, config: EnvConfig | None = None, render_mode: str | None = None) -> TaskEnv:
        # A moving world is the env class with wtp_sim.moving.MovingWorld before it, however it is built.
        if config is not None and config.dynamics == "moving":
            from wtp_sim.moving import MovingWorld, moving_class

            if not issubclass(cls, MovingWorld):
                cls = moving_class(cls)
        return super().__new__(cls)

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None) -> None:
        self.config = config if config is not None else EnvConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise EnvConfigError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.tasks: tuple[Any, ...] = task_set(type(self), self.config.num_tasks, self.config.task_seed)
        self.in_distribution_tasks: tuple[int, ...] = tuple(range(self.config.num_in_distribution))
        self.max_steps = self.config.max_steps or self.default_max_steps
        self.task_index = 0
        self.variant_index = 0
        self.steps = 0

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        info = self.begin(seed=seed, options=options)
        return self.observation(), info

    def begin(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> dict[str, Any]:
        """:meth:`reset` without building the observation: the info only.

        For callers that read the state, or build the observation later only if they need it (the
        gym bridge's reactive memo, the sim node): a Fetch observation is two rendered camera
        images (docs/fetch.md has their cost), and most Fetch episodes are one or two meta-steps long.
        """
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
        return self._info(None, self.is_success())

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        reward, terminated, truncated, info = self.advance(action)
        return self.observation(), reward, terminated, truncated, info

    def advance(self, action: Any) -> tuple[float, bool, bool, dict[str, Any]]:
        """:meth:`step` without building the observation: ``(reward, terminated, truncated, info)``.

        What the meta level uses while it executes actions: an observation is needed only at a
        decision state, and for a camera env (Fetch) building one means rendering.
        """
        action = self.validate_action(action)
        executed = self._perturb(action) if self.config.noise > 0.0 else action
        self._apply(executed)
        self.steps += 1
        terminated = self.is_success()
        truncated = (not terminated) and self.steps >= self.max_steps
        return -1.0, terminated, truncated, self._info(executed, terminated)

    def _info(self, executed: Action | None, success: bool) -> dict[str, Any]:
        # Kept cheap: it is built on every world step. The distance feature is not in here
        # (nothing per step needs it); call distance_to_goal() where it is wanted.
        return {
            "task": self.task_index,
            "variant": self.variant_index,
            "in_distribution": self.task_index in self.in_distribution_tasks,
            "executed_action": executed,
            "success": success,
        }

    @property
    def in_distribution(self) -> bool:
        """Whether the current task is in-distribution for the reactive policy."""
        return self.task_index in self.in_distribution_tasks

    # -- planning --------------------------------------------------------------------------

    def world_model(self) -> Any:
        """The exact world model (a ``SearchProblem``) of the current task (grid envs)."""
        return self.model_for(self.task_index, self.variant_index)

    def transition(self, task: int, variant: int, state: S, action: Action) -> S:
        """The exact successor of ``state`` under ``action`` without noise (no stepping of the env).

        Default: the grid world model's ``transition``. The oracle and the tests use it; it must
        equal what :meth:`step` does (a registry test holds it to that).
        """
        return self.model_for(task, variant).transition(state, action)

    def is_goal_state(self, task: int, variant: int, state: S) -> bool:
        """Whether ``state`` completes the task (default: the grid world model's ``is_goal``)."""
        return bool(self.model_for(task, variant).is_goal(state))

    def planning_problem(self, task: int, variant: int, state: S) -> PlanningProblem:
        """What the planner searches from ``state`` (default: the task's world model, actions as they are).

        In a moving world (:mod:`wtp_sim.moving`) this is the snapshot model: the movers frozen.
        """
        return PlanningProblem(self.model_for(task, variant), state)

    def predictive_problem(self, task: int, variant: int, state: S) -> PlanningProblem:
        """The planning problem with the moving obstacles' schedule known (a static world: :meth:`planning_problem`)."""
        return self.planning_problem(task, variant, state)

    # -- time passing without the agent (planning time) ------------------------------------------

    def pass_time(self, ticks: int) -> None:
        """``ticks`` world ticks in which the agent stands still: nothing happens in a static world."""

    def idle_state(self, task: int, variant: int, state: S, ticks: int) -> S:
        """``state`` after ``ticks`` ticks in which the agent stands still (a static world: ``state``)."""
        return state

    # -- flat state vectors (ROS messages, recordings) ---------------------------------------

    def state_vector(self) -> list[float]:
        """``[task, variant, *encode_state(state)]``: everything a planner needs, as floats."""
        return [float(self.task_index), float(self.variant_index), *map(float, self.encode_state(self.state))]

    def decode_state_vector(self, vector: Any) -> tuple[int, int, S]:
        """Inverse of :meth:`state_vector`: ``(task, variant, state)`` of a *valid* state of this env.

        Raises:
            ValueError: wrong length, a non-finite entry, a non-integer task or variant (or state
                entry of a grid env), a task or variant outside this env, or a state that cannot
                occur in it (:meth:`check_state`); the message names what was wrong.
        """
        try:
            values = [float(v) for v in vector]
        except (TypeError, ValueError):
            raise ValueError(f"{self.name}: state vector must be a list of numbers, got {vector!r}") from None
        expected = 2 + self.state_size
        if len(values) != expected:
            raise ValueError(
                f"{self.name}: state vector must have {expected} entries [task, variant, ...], got {len(values)}"
            )
        for i, v in enumerate(values):
            integer = i < 2 or self.integer_state
            if not math.isfinite(v) or (integer and not float(v).is_integer()):
                kind = "a finite integer" if integer else "a finite"
                raise ValueError(f"{self.name}: state vector entry {i} must be {kind} value, got {v}")
        task, variant = int(values[0]), int(values[1])
        if not 0 <= task < len(self.tasks):
            raise ValueError(f"{self.name}: task must be in [0, {len(self.tasks) - 1}], got {task}")
        if not 0 <= variant < self.num_variants(task):
            raise ValueError(f"{self.name}: variant must be in [0, {self.num_variants(task) - 1}], got {variant}")
        raw = [int(v) for v in values[2:]] if self.integer_state else values[2:]
        state = self.decode_state(raw)
        self.check_state(task, variant, state)
        return task, variant, state

    def snapshot(
        self,
        episode: int,
        reward: float,
        terminated: bool,
        truncated: bool,
        collision: bool = False,
        deviated: bool = False,
    ) -> WorldSnapshot:
        """The current world as a :class:`~wtp_sim.interface.records.WorldSnapshot` (a ``WorldState`` message);
        ``collision``: the step that led here was blocked by a moving obstacle (its ``info``);
        ``deviated``: that step did other than its action asked (:meth:`deviated`)."""
        return WorldSnapshot(
            env=self.name,
            episode=episode,
            task=self.task_index,
            step=self.steps,
            state=tuple(self.state_vector()),
            distance_to_goal=float(self.distance_to_goal()),
            reward=float(reward),
            terminated=bool(terminated),
            truncated=bool(truncated),
            in_distribution=self.in_distribution,
            collision=bool(collision),
            deviated=bool(deviated),
        )

    # -- where the agent is on a plan (anchored asynchronous planning, wtp_meta.mdp) -----------------

    anchor_tolerance: ClassVar[float] = 0.0
    """How far (:meth:`agent_gap`) the agent may be from a plan's predicted state and still go on with the plan
    from there (grid envs: 0, the very state)."""

    def predicted_states(
        self, task: int, variant: int, state: S, actions: Sequence[Action], model: str = "snapshot"
    ) -> list[S]:
        """``state``, then the state the planner's ``model`` predicts after each of ``actions`` (a static world:
        the exact model, :meth:`transition`; in a moving world the movers stay put in the snapshot model)."""
        states = [state]
        for action in actions:
            states.append(self.transition(task, variant, states[-1], action))
        return states

    def agent_part(self, state: S) -> Any:
        """The agent's own part of a state (a static world: the whole state)."""
        return state

    def agent_gap(self, a: Any, b: Any) -> float:
        """How far apart two agent states are (grid envs: 0 if they are the same, else infinite)."""
        return 0.0 if a == b else math.inf

    def anchor_index(
        self, task: int, variant: int, start: S, actions: Sequence[Action], now: S, model: str = "snapshot"
    ) -> int:
        """Where an agent now in state ``now`` is on the plan ``actions`` made from ``start``: the index of the
        action to go on with, that of the predicted state nearest the agent (the later one on a tie), or
        ``len(actions)`` (nothing to run) if none is within :attr:`anchor_tolerance` or the nearest is the end."""
        predicted = self.predicted_states(task, variant, start, actions, model)
        agent = self.agent_part(now)
        gaps = [self.agent_gap(self.agent_part(p), agent) for p in predicted]
        best = min(range(len(gaps)), key=lambda j: (gaps[j], -j))
        return best if gaps[best] <= self.anchor_tolerance else len(actions)

    def off_plan(
        self, task: int, variant: int, start: S, actions: Sequence[Action], index: int, now: S, model: str = "snapshot"
    ) -> bool:
        """Whether an agent in state ``now`` is away (beyond :attr:`anchor_tolerance`) from the state the plan
        ``actions`` made from ``start`` predicted after its first ``index`` actions (interruptible plans' monitor
        with ``deviation="plan"``, wtp_meta.mdp)."""
        predicted = self._plan_prediction(task, variant, start, actions, model)[index]
        return self.agent_gap(self.agent_part(predicted), self.agent_part(now)) > self.anchor_tolerance

    def _plan_prediction(self, task: int, variant: int, start: S, actions: Sequence[Action], model: str) -> list[S]:
        """:meth:`predicted_states` of a whole plan, kept while the monitor asks about the same plan.

        The monitor asks after every executed step, so predicting the prefix anew each time cost
        O(k^2) transitions per plan. A prediction is causal (the state after ``i`` actions does not
        depend on later ones), so the whole plan's ``[index]`` is the prefix's last state. Kept only
        for the very same ``start`` and ``actions`` objects (both immutable), so it cannot go stale.
        """
        memo = self.__dict__.get("_prediction_memo")
        if memo is not None and memo[0] is start and memo[1] is actions and memo[2] == (task, variant, model):
            return memo[3]
        states = self.predicted_states(task, variant, start, actions, model)
        self._prediction_memo = (start, actions, (task, variant, model), states)
        return states

    def deviated(self, action: Any, info: dict[str, Any]) -> bool:
        """Whether the step that gave ``info`` did other than ``action`` asked: action noise changed the
        action, or a moving obstacle blocked it (what an interruptible plan's monitor sees)."""
        return bool(info.get("collision")) or info["executed_action"] != self.validate_action(action)

    # -- observations ----------------------------------------------------------------------

    def observation(self) -> Any:
        """The reactive policy's observation of the current state."""
        return self.observation_for(self.task_index, self.variant_index, self.state)

    def observation_parts(self, observation: Any) -> dict[str, np.ndarray]:
        """An observation as named parts: the cameras (``camera_names``) and ``vector``.

        A ``Box`` observation of rank 3 is the single camera; of rank 1 the vector; a ``Dict``
        observation is already split.
        """
        if isinstance(observation, dict):
            return dict(observation)
        array = np.asarray(observation)
        if array.ndim == 3:
            assert len(self.camera_names) == 1, f"{self.name}: an image observation needs one camera name"
            return {self.camera_names[0]: array}
        return {"vector": array}

    def observation_shapes(self) -> dict[str, tuple[int, ...]]:
        """Shapes of the observation's named parts (:meth:`observation_parts`), from the observation space."""
        space = self.observation_space
        if isinstance(space, gym.spaces.Dict):
            return {name: tuple(sub.shape or ()) for name, sub in space.spaces.items()}
        shape = tuple(space.shape or ())
        if len(shape) == 3:
            assert len(self.camera_names) == 1, f"{self.name}: an image observation needs one camera name"
            return {self.camera_names[0]: shape}
        return {"vector": shape}

    # -- drawing (replay) ------------------------------------------------------------------

    def draw(self, task: int, variant: int, states: Sequence[S]) -> tuple[np.ndarray, np.ndarray]:
        """The start frame of a task variant and the agent's position in it for each state.

        Returns:
            ``(image, points)``: an ``(H, W, 3)`` uint8 frame and an ``(N, 2)`` float array of
            ``(x, y)`` pixel coordinates (x to the right, y down), one per state.
        """
        raise NotImplementedError

    # -- hooks -----------------------------------------------------------------------------

    @classmethod
    def generate_tasks(cls, rng: np.random.Generator, count: int) -> list[Any]:
        """``count`` solvable tasks drawn from ``rng`` (the only randomness allowed)."""
        raise NotImplementedError

    def num_variants(self, task: int) -> int:
        """Start/goal variants of a task (Maze: 5; others: 1)."""
        return 1

    def model_for(self, task: int, variant: int) -> Any:
        """The world model of one task variant (grid envs; cached by subclasses where useful)."""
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

    def observation_for(self, task: int, variant: int, state: S) -> Any:
        """The reactive policy's observation of any model state of any task (no stepping)."""
        raise NotImplementedError

    def encode_state(self, state: S) -> list[int] | list[float]:
        """The model state as ``state_size`` numbers."""
        raise NotImplementedError

    def decode_state(self, values: list[Any]) -> S:
        """Inverse of :meth:`encode_state`; raises ValueError for a value outside the env."""
        raise NotImplementedError

    def check_state(self, task: int, variant: int, state: S) -> None:
        """Raise ValueError (naming why) if ``state`` cannot occur in this task variant."""
