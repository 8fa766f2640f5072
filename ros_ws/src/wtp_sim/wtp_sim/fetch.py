"""Fetch: a 7-DOF arm reaches a goal over a table with box obstacles, seen by two cameras.

The model is Gymnasium-Robotics' FetchReach, edited with ``mujoco.MjSpec`` and driven
kinematically (:mod:`wtp_sim.arm`). The env wraps the compiled model directly instead of
subclassing gymnasium-robotics' ``MujocoRobotEnv``: that class steps physics through the mocap
weld (20 substeps per step), observes a goal-dict vector, owns reset and the goal sampling, and
has one model per env; here the actions are joint displacements, the world model of the planner
must be the env's step exactly, one model serves 20 tasks and an image is rendered only when one
is consumed, so nearly everything would have been overridden.

Spec
----
* State: the 7 arm joint angles ``q`` (rad, order :data:`wtp_sim.arm.ARM_JOINTS`), floats; every
  task starts at :data:`wtp_sim.arm.START_Q` (the grip site near (1.342, 0.749, 0.535)). Valid:
  within the joint limits (the roll joints within [-pi, pi]) and with no arm link in anything.
* Action space: a joint displacement in ``Box(-b, b, (7,))`` with ``b`` = :data:`ACTION_BOUND`
  (shoulder_pan 0.15, shoulder_lift 0.25, upperarm_roll 0.15, elbow_flex 0.25, forearm_roll 0.15,
  wrist_flex 0.40, wrist_roll 0.10 rad): the inverse kinematics of every lattice move of the
  planner (up to 5 cm per Cartesian axis, diagonals included) fits in one action (docs/fetch.md,
  "Actions, the grip cap and the noise", has the largest joint changes over the workspace). The step rule
  (:meth:`wtp_sim.arm.FetchArm.step`): clip to the box and to the joint limits; if the grip site
  would move more than ``STEP`` = 5 cm along any Cartesian axis (FetchReach's own per-step
  limit), scale the displacement down along its direction; if an arm link (gripper and fingers
  included) would enter an obstacle, the table, the robot's body or another arm link anywhere
  on the joint-space segment (checked by conservative advancement,
  :meth:`wtp_sim.arm.FetchArm.sweep_collides`), the step is rejected and the arm stays put (the
  step still costs its time). Deterministic; the planner uses the same rule.
* Action noise ``epsilon``: Gaussian noise of variance ``epsilon`` on each joint's displacement
  normalised by its bound (0.1-0.4 rad), i.e. standard deviation ``sqrt(epsilon)`` times the bound,
  then clipped again (the base class's rule for ``Box`` actions).
* Observation (reactive policy): two camera images, ``front`` and ``side``, each ``(3, 64, 64)``
  float32 RGB in [0, 1] (multiples of 1/255), rendered with MuJoCo offscreen without
  multisampling, only when an observation is asked for (:meth:`TaskEnv.advance` steps without one).
* Reward: -1 per step. Termination: the grip site within ``GOAL_RADIUS`` = 5 cm of the goal
  (Euclidean; FetchReach's ``distance_threshold``). Truncation: 250 steps (the appendix's task
  horizon is 30, as for Box Push and Navigation, whose limit is 250: the same rule).
* Distance feature: ``ceil((Chebyshev distance of the grip site to the goal - GOAL_RADIUS) / STEP)``,
  the planner's heuristic (no search).
* Planning: the lattice A* of Navigation in 3-D (:class:`wtp_sim.lattice.LatticeProblem`, 26
  moves of ``STEP`` per axis, goal = the Euclidean goal ball) over the grip site's position,
  anchored at it; each move is collision-checked as a swept segment against the boxes inflated
  by the gripper's size (:data:`GRIPPER_MARGIN_XY` sideways, :data:`GRIPPER_MARGIN_Z` above) inside
  the workspace :data:`WORKSPACE` (widened to an anchor outside it; a box whose margin holds the
  anchor keeps the share of its margin that leaves the anchor outside). The found Cartesian
  moves become joint actions by chaining the inverse kinematics (:meth:`wtp_sim.arm.FetchArm.ik`,
  bounded to one action; the smallest-motion solution when the pulled one does not fit or
  collides, then one that pushes the links away from nearby obstacles: :data:`wtp_sim.arm_plans.IK_MODES`) through
  the env's own step rule, so every move is checked against the whole arm. Next to an obstacle
  the 26 first moves are checked before the search.
  A move the arm cannot make (out of one action's reach, or a link would hit something) is
  forbidden and the search runs again (:func:`wtp_planner.plan_from`'s repair: the move, and
  after a second failed way in, its node); only a plan whose every move executes is returned
  whole, else the best executable prefix (status ``blocked``).
* Tasks: 1-3 boxes; the first is a wall across the segment from the start to the goal
  (:func:`_sample_boxes`), the others near the segment; goals 5-10 cm inside the table, z
  0.45-0.65, 22-45 cm from the start (at least 20 cm horizontally); a task is kept
  when its start is free and a shortest lattice path (breadth-first, independent of the
  planner) reaches the goal in 8-24 steps with every step executable.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from wtp_sim.arm import START_Q, TABLE_TOP_Z, Box, FetchArm, Vector
from wtp_sim.arm_model import SWEEP_MARGIN
from wtp_sim.arm_plans import GENERATOR_IK_MODES, joint_actions
from wtp_sim.base import TaskEnv
from wtp_sim.env_config import EnvConfig
from wtp_sim.lattice import BoxWorld, LatticeProblem, shortest_path, steps_to_goal
from wtp_sim.planning_problem import PlanningProblem

STEP = 0.05
"""Lattice spacing and the grip site's largest move per Cartesian axis and step (m)."""
GOAL_RADIUS = 0.05
"""Success radius around the goal (m, Euclidean)."""
IMAGE = 64
ACTION_BOUND = (0.15, 0.25, 0.15, 0.25, 0.15, 0.40, 0.10)
MAX_BOXES = 3
WORKSPACE = ((1.10, 0.45, 0.43), (1.50, 1.05, 0.80))
"""Region of the grip site the planner searches (lower, upper corners)."""
GRIPPER_MARGIN_XY = 0.07
"""Boxes are inflated sideways by this for the grip site (gripper housing +-4 x +-6.3 cm, tilting)."""
GRIPPER_MARGIN_Z = 0.03
"""Boxes are inflated upward by this for the grip site (the fingers reach 1.85 cm below it)."""
MIN_PATH, MAX_PATH = 8, 24

Joints = tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True)
class FetchTask:
    """One layout: the boxes, the goal point and the full planner's path length from the start (steps)."""

    boxes: tuple[Box, ...]
    goal: tuple[float, float, float]
    path_length: int


def lattice_world(boxes: Sequence[Box], anchor: Vector | None = None) -> BoxWorld:
    """The lattice's world: inflated boxes in the workspace; an anchor outside it widens it, inside a margin shrinks it.

    An arm moved by the reactive policy can end beyond the workspace or within a box's margin
    (only the arm-collision check limits it); the planner must still be able to plan from there.
    A box whose inflated region holds the anchor keeps the largest share of its margins that
    leaves the anchor outside (the box itself always stays: the arm check then decides which
    moves next to it execute, and the search repairs around those it rejects).
    """
    lower, upper = (list(corner) for corner in WORKSPACE)
    kept = []
    for box in boxes:
        raw_lo = np.array([box.x - box.half[0], box.y - box.half[1], TABLE_TOP_Z - 1.0])
        raw_hi = np.array([box.x + box.half[0], box.y + box.half[1], box.top])
        margin = np.array([GRIPPER_MARGIN_XY, GRIPPER_MARGIN_XY, GRIPPER_MARGIN_Z])
        below = np.array([1.0, 1.0, 0.0])  # sides and top are inflated; the bottom lies below the table
        if anchor is not None:
            point = np.asarray(anchor, dtype=np.float64)
            outside = np.maximum(raw_lo - point, point - raw_hi)  # per axis, > 0 outside the raw slab
            if np.all(outside < margin):  # the anchor lies in the inflated box
                share = float(np.max(outside / margin))  # the margin share at which it reaches the surface
                if share <= 0.0:  # the grip site inside the box itself: only the arm check can tell
                    continue
                margin = margin * (share - 1e-6)
        lo, hi = raw_lo - margin * below, raw_hi + margin
        kept.append((tuple(float(v) for v in lo), tuple(float(v) for v in hi)))
    if anchor is not None:
        lower = [min(v, float(p)) for v, p in zip(lower, anchor, strict=True)]
        upper = [max(v, float(p)) for v, p in zip(upper, anchor, strict=True)]
    boxes_lower = np.array([lo for lo, _ in kept], dtype=np.float64).reshape(-1, 3)
    boxes_upper = np.array([hi for _, hi in kept], dtype=np.float64).reshape(-1, 3)
    return BoxWorld(lower, upper, boxes_lower, boxes_upper)


_GENERATOR_ARM: FetchArm | None = None


def _generator_arm() -> FetchArm:
    """One arm model (no renderer) for task generation, shared by every env class use in a process."""
    global _GENERATOR_ARM
    if _GENERATOR_ARM is None:
        _GENERATOR_ARM = FetchArm(MAX_BOXES, IMAGE, ACTION_BOUND, STEP)
    return _GENERATOR_ARM


class FetchEnv(TaskEnv[Joints]):
    __doc__ = __doc__

    name: ClassVar[str] = "fetch"
    title: ClassVar[str] = "Fetch"
    plan_horizons: ClassVar[tuple[int, int, int]] = (5, 10, 15)
    task_horizon: ClassVar[int] = 30
    default_max_steps: ClassVar[int] = 250
    default_timesteps: ClassVar[int] = 60_000
    distance_scale: ClassVar[float] = 6.0
    demo_steps: ClassVar[int] = 2_000
    task_fingerprint: ClassVar[str] = "accc33fa5b0d630d"
    camera_names: ClassVar[tuple[str, ...]] = ("front", "side")
    integer_state: ClassVar[bool] = False
    state_size: ClassVar[int] = 7

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None) -> None:
        super().__init__(config, render_mode)
        self.arm = FetchArm(MAX_BOXES, IMAGE, ACTION_BOUND, STEP)
        bound = np.asarray(ACTION_BOUND, dtype=np.float64)
        self.action_space = gym.spaces.Box(-bound, bound, dtype=np.float64)
        image = gym.spaces.Box(0.0, 1.0, shape=(3, IMAGE, IMAGE), dtype=np.float32)
        self.observation_space = gym.spaces.Dict({name: image for name in self.camera_names})
        self._worlds = [lattice_world(task.boxes) for task in self.tasks]
        self._q: Joints = _joints(START_Q)
        self._loaded_task = -1
        self._last_observation: tuple[tuple[int, Joints], dict[str, np.ndarray]] | None = None
        self.rejected_steps = 0
        """Steps of the current episode that the arm-collision check rejected."""

    def close(self) -> None:
        self.arm.close()
        super().close()

    def _use(self, task: int) -> FetchArm:
        """The arm model with ``task``'s boxes and goal loaded."""
        if task != self._loaded_task:
            spec = self.tasks[task]
            self.arm.set_task(spec.boxes, spec.goal)
            self._loaded_task = task
        return self.arm

    # -- tasks -----------------------------------------------------------------------------

    @classmethod
    def generate_tasks(cls, rng: np.random.Generator, count: int) -> list[FetchTask]:
        arm = _generator_arm()
        start_q = np.asarray(START_Q)
        start = arm.grip(start_q)
        tasks: list[FetchTask] = []
        while len(tasks) < count:
            goal = _sample_goal(rng, start)
            boxes = _sample_boxes(rng, start, goal, int(rng.integers(1, MAX_BOXES + 1)))
            if not boxes:
                continue
            arm.set_task(boxes, tuple(goal))
            world = lattice_world(boxes)
            if not (world.is_free(start) and world.is_free(goal)) or arm.collides(start_q):
                continue
            lattice = LatticeProblem(world, start, STEP, goal, GOAL_RADIUS, euclidean_goal=True)
            length = _executable_path_length(arm, lattice, start_q)
            if length is not None and MIN_PATH <= length <= MAX_PATH:
                tasks.append(FetchTask(tuple(boxes), (float(goal[0]), float(goal[1]), float(goal[2])), length))
        return tasks

    # -- the real environment ------------------------------------------------------------------

    def _load(self, task: int, variant: int) -> None:
        self._use(task)
        self._q = _joints(START_Q)
        self.rejected_steps = 0

    def _apply(self, action) -> None:
        q, rejected = self._use(self.task_index).step(self._q, action)
        self._q = _joints(q)
        self.rejected_steps += int(rejected)

    @property
    def state(self) -> Joints:
        return self._q

    def is_success(self) -> bool:
        return self.is_goal_state(self.task_index, self.variant_index, self._q)

    def distance_to_goal(self) -> float:
        grip = self._use(self.task_index).grip(self._q)
        return steps_to_goal(_chebyshev(grip, self.tasks[self.task_index].goal) - GOAL_RADIUS, STEP)

    # -- models --------------------------------------------------------------------------------

    def transition(self, task: int, variant: int, state: Joints, action) -> Joints:
        bound = np.asarray(ACTION_BOUND)
        delta = np.clip(np.asarray(action, dtype=np.float64), -bound, bound)
        q, _ = self._use(task).step(state, delta)
        return _joints(q)

    def is_goal_state(self, task: int, variant: int, state: Joints) -> bool:
        grip = self._use(task).grip(state)
        return float(np.linalg.norm(grip - np.asarray(self.tasks[task].goal))) <= GOAL_RADIUS

    def planning_problem(self, task: int, variant: int, state: Joints) -> PlanningProblem:
        arm = self._use(task)
        anchor = arm.grip(state)
        goal = self.tasks[task].goal
        lattice = LatticeProblem(lattice_world(self.tasks[task].boxes, anchor), anchor, STEP, goal, GOAL_RADIUS, True)

        def to_env_actions(moves: tuple[Any, ...]) -> tuple[tuple[float, ...], ...]:
            return joint_actions(self._use(task), lattice, state, moves)

        # Next to a box, many first moves fail their conversion (a link would hit the box), and
        # each failure found by the search costs one of its repairs: check the 26 first moves here
        # (exactly what the repairs would find, at the cost of their conversions) and remove those
        # that fail before the first search. Further than the margin from every box nothing is checked.
        if arm.clearance(state, boxes_only=True) < SWEEP_MARGIN:
            for move, _ in lattice.successors((0, 0, 0)):
                if not to_env_actions((move,)):
                    lattice.block((move,), 0)
        return PlanningProblem(lattice, (0, 0, 0), to_env_actions=to_env_actions, forbid=lattice.block)

    # -- observations ----------------------------------------------------------------------

    def observation_for(self, task: int, variant: int, state: Joints) -> dict[str, np.ndarray]:
        key = (task, state)
        if self._last_observation is not None and self._last_observation[0] == key:
            return {name: image.copy() for name, image in self._last_observation[1].items()}
        images = self._use(task).render(state)
        observation = {name: images[name].astype(np.float32) / np.float32(255.0) for name in self.camera_names}
        self._last_observation = (key, observation)
        return {name: image.copy() for name, image in observation.items()}

    # -- state vectors ---------------------------------------------------------------------------

    def encode_state(self, state: Joints) -> list[float]:
        return [float(v) for v in state]

    def decode_state(self, values: list) -> Joints:
        return _joints(values)

    def check_state(self, task: int, variant: int, state: Joints) -> None:
        arm = self._use(task)
        if not arm.within_limits(state):
            ranges = ", ".join(f"[{lo:.3f}, {hi:.3f}]" for lo, hi in zip(arm.q_low, arm.q_high, strict=True))
            raise ValueError(f"fetch: joint angles {list(state)} outside the joint limits {ranges} rad")
        if arm.collides(state):
            raise ValueError(f"fetch: joint angles {list(state)} put an arm link into an obstacle of task {task}")

    # -- drawing -----------------------------------------------------------------------------

    def render(self) -> np.ndarray:
        """The front camera's image (H, W, 3) uint8."""
        return self._use(self.task_index).render(self._q)["front"].transpose(1, 2, 0)

    def draw(self, task: int, variant: int, states) -> tuple[np.ndarray, np.ndarray]:
        """The front camera's start frame (scaled 4x) and the grip site's path projected into it."""
        arm = self._use(task)
        frame = arm.render(START_Q)["front"].transpose(1, 2, 0)
        scale = 4
        frame = np.repeat(np.repeat(frame, scale, axis=0), scale, axis=1)
        points = np.array([arm.project("front", arm.grip(s)) for s in states], dtype=np.float64).reshape(-1, 2)
        return np.ascontiguousarray(frame), points * scale


def _joints(values: Sequence[float]) -> Joints:
    q = [float(v) for v in values]
    if len(q) != 7:
        raise ValueError(f"fetch: a state is 7 joint angles, got {len(q)} values")
    return (q[0], q[1], q[2], q[3], q[4], q[5], q[6])


def _chebyshev(a: Vector, b: Vector) -> float:
    return max(abs(float(x) - float(y)) for x, y in zip(a, b, strict=True))


def _executable_path_length(arm: FetchArm, lattice: LatticeProblem, start_q: np.ndarray) -> int | None:
    """Steps of a shortest lattice path from the start (breadth-first) if it has at most MAX_PATH steps and every step executes."""
    moves = shortest_path(lattice, MAX_PATH)
    if moves is None:
        return None
    actions = joint_actions(arm, lattice, start_q, tuple(moves), modes=GENERATOR_IK_MODES)
    return len(actions) if len(actions) == len(moves) else None


def _sample_goal(rng: np.random.Generator, start: np.ndarray) -> np.ndarray:
    while True:
        goal = np.array([rng.uniform(1.15, 1.45), rng.uniform(0.48, 1.02), rng.uniform(0.45, 0.65)])
        offset = goal - start
        if 0.22 <= np.linalg.norm(offset) <= 0.45 and np.linalg.norm(offset[:2]) >= 0.2:
            return goal


def _sample_boxes(rng: np.random.Generator, start: np.ndarray, goal: np.ndarray, count: int) -> list[Box]:
    """A wall across the start-goal segment, then up to ``count - 1`` boxes near it (none overlapping).

    The wall stands at 35-65 % of the way, its long side across the segment's main horizontal
    direction (half length 8-16 cm, half thickness 1.5-3 cm), its top 5-15 cm above the segment
    there (at most z 0.72): the gripper must go over it or around an end.
    """
    offset = goal - start
    across = 0 if abs(offset[1]) >= abs(offset[0]) else 1  # the axis the wall extends along
    boxes: list[Box] = []
    for i in range(count):
        wall = i == 0
        for _ in range(100):
            t = rng.uniform(0.35, 0.65) if wall else rng.uniform(0.2, 0.8)
            point = start + t * offset
            xy = point[:2] + (rng.normal(0.0, 0.01, 2) if wall else rng.normal(0.0, 0.06, 2))
            if wall:
                half_xy = np.empty(2)
                half_xy[across], half_xy[1 - across] = rng.uniform(0.08, 0.16), rng.uniform(0.015, 0.03)
                top = min(point[2] + rng.uniform(0.05, 0.15), 0.72)
            else:
                half_xy = rng.uniform(0.02, 0.05, 2)
                top = TABLE_TOP_Z + rng.uniform(0.03, 0.15)
            clear_of_ends = all(np.any(np.abs(end[:2] - xy) > half_xy + 0.03) for end in (start, goal))
            apart = all(
                np.any(np.abs(np.array([b.x, b.y]) - xy) > half_xy + np.asarray(b.half[:2]) + 0.01) for b in boxes
            )
            if clear_of_ends and apart:
                half = (float(half_xy[0]), float(half_xy[1]), float((top - TABLE_TOP_Z) / 2))
                boxes.append(Box(float(xy[0]), float(xy[1]), half))
                break
        if wall and not boxes:
            return []
    return boxes
