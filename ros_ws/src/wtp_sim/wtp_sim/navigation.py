"""Navigation: move a point agent through a 2-D arena of box obstacles to a goal.

Why not a packaged env: gymnasium-robotics' PointMaze takes forces (the agent has momentum, so a
lattice plan would not match its dynamics), observes a 4-vector and has cell walls;
safety-gymnasium pins an old MuJoCo and Gymnasium. The paper's Navigation needs displacement
actions and an image of the whole arena, which a numpy arena gives exactly and cheaply (an
observation costs tens of microseconds; a MuJoCo render would cost milliseconds).

Spec
----
* Arena: the unit square. The agent is a disc of radius ``AGENT_RADIUS`` = 0.015; 2-4
  axis-aligned box obstacles per task. Collision uses the obstacles inflated by the agent's
  radius and the square shrunk by it (:class:`wtp_sim.lattice.BoxWorld`).
* Action space: a displacement ``(dx, dy)`` of length at most ``MAX_DISTANCE`` = ``sqrt(2) * STEP``
  (``STEP`` = 0.025 is the planner's lattice spacing): the paper's agent moves "up to a small
  maximum distance in all directions". A longer displacement is shortened along its direction
  (clipping each axis instead would let diagonal moves go sqrt(2) further than axis-aligned ones,
  and would turn a long move's direction). The gymnasium space is the disc's bounding box
  ``Box(-MAX_DISTANCE, MAX_DISTANCE, (2,))``. Why this length: it is the lattice's diagonal move,
  so each of the planner's 8 moves (of 1 and sqrt(2) spacings) is one action on the lattice of
  spacing ``STEP``. A disc of radius ``STEP`` would need a lattice of spacing ``STEP / sqrt(2)``
  (every task sqrt(2) times as many steps, against the appendix's task horizon of 30) or one
  without diagonals (diagonal paths sqrt(2) longer), and the lattice's axis or diagonal moves
  would still be shorter than the longest action. A move that would enter an obstacle or leave
  the arena stops at the first contact along its segment (the slab test of
  :meth:`BoxWorld.move`; obstacles are open sets, so the agent may slide along a face).
* Action noise ``epsilon``: Gaussian noise of variance ``epsilon`` on the action normalised by
  ``MAX_DISTANCE`` (standard deviation ``sqrt(epsilon) * MAX_DISTANCE``) added to each component,
  then the result shortened to ``MAX_DISTANCE`` as above (the base class's rule for ``Box``
  actions, with the disc in place of the box). In raw units, epsilon = 0.1 (standard deviation
  0.32) was far larger than a step, and every method failed nearly every episode. A random
  action (:meth:`random_action`, the demonstrations' deviations) is uniform over the disc.
* Observation (reactive policy): one camera ``arena``, a ``float32`` image ``(3, 32, 32)`` with
  channels (obstacles, agent, goal) in {0, 1}: a pixel is an obstacle if its centre lies in a
  (not inflated) box, agent if its centre is within ``max(AGENT_RADIUS, 1.5 px)`` of the agent,
  goal if it lies in the goal square. Row = y, column = x.
* Reward: -1 per step. Termination: the agent is in the goal square, Chebyshev distance at most
  ``GOAL_RADIUS`` = 0.03 from the goal point. Truncation: 250 steps (the appendix's task horizon
  is 30 as for Box Push, whose limit is 250: the same rule).
* Distance feature: ``ceil((Chebyshev distance - GOAL_RADIUS) / STEP)``, the number of lattice
  moves to the goal in free space (no search); the planner's heuristic. (An action along an axis
  may go up to sqrt(2) lattice spacings, so the env's own free-space minimum can be lower; the
  planner and the demonstrations move on the lattice.)
* Planning: :class:`wtp_sim.lattice.LatticeProblem` anchored at the current position (spacing
  ``STEP``, 8 moves of length ``STEP`` or ``MAX_DISTANCE``, each collision-free as a swept
  segment); its actions are env actions, executed unchanged.
* Tasks: 2-4 boxes with sides in [0.08, 0.3] (centres uniform in [0.15, 0.85]), no two closer
  than ``BOX_CLEARANCE`` (so obstacles stay convex: touching boxes formed U-shaped traps in which
  depth-limited plans of every horizon oscillated until the time limit); start and goal
  uniform in the free space, 20 to 32 lattice steps apart in Chebyshev distance, with the
  straight line between them blocked by an obstacle (so the reactive policy must steer around
  it), and a lattice path from start to goal of at most 60 steps (breadth-first on the lattice).
* State: the agent's position ``(x, y)`` (floats); valid when inside the shrunk square and in no
  inflated obstacle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import gymnasium as gym
import numpy as np

from wtp_sim.base import EnvConfig, PlanningProblem, TaskEnv
from wtp_sim.lattice import BoxWorld, LatticeProblem, shortest_path, steps_to_goal
from wtp_sim.records import Action

STEP = 0.025
"""Lattice spacing of the planner."""
MAX_DISTANCE = math.hypot(STEP, STEP)
"""Longest displacement of one action: the lattice's diagonal move (the lattice's moves are one action each)."""
AGENT_RADIUS = 0.015
GOAL_RADIUS = 0.03
IMAGE = 32
MIN_STEPS, MAX_STEPS = 20, 32
MAX_PATH = 60
BOX_CLEARANCE = 2 * AGENT_RADIUS + STEP
"""Free gap kept between any two obstacles, so every obstacle is a convex box the agent can pass around."""

Position = tuple[float, float]


@dataclass(frozen=True)
class NavigationTask:
    """One arena: obstacles as (x0, y0, x1, y1) boxes, the start and the goal point."""

    boxes: tuple[tuple[float, float, float, float], ...]
    start: Position
    goal: Position
    path_length: int
    """Shortest lattice path from the start to the goal (steps)."""


def _world(boxes: Sequence[tuple[float, float, float, float]]) -> BoxWorld:
    lower = np.array([[b[0], b[1]] for b in boxes]) - AGENT_RADIUS
    upper = np.array([[b[2], b[3]] for b in boxes]) + AGENT_RADIUS
    return BoxWorld((AGENT_RADIUS, AGENT_RADIUS), (1 - AGENT_RADIUS, 1 - AGENT_RADIUS), lower, upper)


def _pixel_centres() -> tuple[np.ndarray, np.ndarray]:
    centres = (np.arange(IMAGE) + 0.5) / IMAGE
    return np.meshgrid(centres, centres, indexing="xy")  # xs[row, col] = x of column, ys = y of row


_XS, _YS = _pixel_centres()


class NavigationEnv(TaskEnv[Position]):
    __doc__ = __doc__

    name: ClassVar[str] = "navigation"
    title: ClassVar[str] = "Navigation"
    plan_horizons: ClassVar[tuple[int, int, int]] = (5, 10, 15)
    task_horizon: ClassVar[int] = 30
    default_max_steps: ClassVar[int] = 250
    default_timesteps: ClassVar[int] = 240_000  # docs/timesteps.md: the greedy policy needs it
    distance_scale: ClassVar[float] = 26.0
    task_fingerprint: ClassVar[str] = "94292ea8c4b95a94"
    camera_names: ClassVar[tuple[str, ...]] = ("arena",)
    integer_state: ClassVar[bool] = False
    state_size: ClassVar[int] = 2

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None) -> None:
        super().__init__(config, render_mode)
        self.action_space = gym.spaces.Box(-MAX_DISTANCE, MAX_DISTANCE, shape=(2,), dtype=np.float64)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(3, IMAGE, IMAGE), dtype=np.float32)
        self._worlds = [_world(task.boxes) for task in self.tasks]
        self._static = [self._static_channels(task) for task in self.tasks]
        self._position: Position = (0.0, 0.0)

    # -- tasks -----------------------------------------------------------------------------

    @classmethod
    def generate_tasks(cls, rng: np.random.Generator, count: int) -> list[NavigationTask]:
        tasks: list[NavigationTask] = []
        while len(tasks) < count:
            boxes: list[tuple[float, float, float, float]] = []
            for _ in range(int(rng.integers(2, 5))):
                w, h = rng.uniform(0.08, 0.3, size=2)
                cx, cy = rng.uniform(0.15, 0.85, size=2)
                boxes.append((float(cx - w / 2), float(cy - h / 2), float(cx + w / 2), float(cy + h / 2)))
            if _too_close(boxes, BOX_CLEARANCE):
                continue  # boxes touching each other form concave traps
            world = _world(boxes)
            sx, sy, gx, gy = (float(v) for v in rng.uniform(0.05, 0.95, size=4))
            start, goal = (sx, sy), (gx, gy)
            if not (world.is_free(start) and world.is_free(goal)):
                continue
            steps = steps_to_goal(float(np.max(np.abs(np.subtract(start, goal)))) - GOAL_RADIUS, STEP)
            if not MIN_STEPS <= steps <= MAX_STEPS:
                continue
            if world.fraction(start, (goal[0] - start[0], goal[1] - start[1])) >= 1.0:
                continue  # nothing in the way: not a navigation task
            length = _lattice_path_length(LatticeProblem(world, start, STEP, goal, GOAL_RADIUS), MAX_PATH)
            if length is not None:
                tasks.append(NavigationTask(tuple(boxes), start, goal, length))
        return tasks

    # -- actions: a disc, not the box --------------------------------------------------------

    def validate_action(self, action) -> Action:
        """The base class's checks (2 finite numbers, else ValueError), then the displacement within reach.

        The base class clips a valid action to the box per axis; here the raw displacement is
        shortened along its direction instead (:func:`within_reach`), so the direction is kept.
        """
        super().validate_action(action)
        return within_reach(np.asarray(action, dtype=np.float64).reshape(-1))

    def _perturb(self, action: Action) -> Action:
        # The base class's rule (module docstring) with the disc in place of the box.
        noise = self.np_random.normal(0.0, math.sqrt(self.config.noise), size=2) * MAX_DISTANCE
        return within_reach(np.asarray(action, dtype=np.float64) + noise)

    def random_action(self) -> Action:
        """A displacement uniform over the disc of radius ``MAX_DISTANCE``, from the env's generator."""
        radius, turn = self.np_random.random(2)
        angle = 2.0 * math.pi * float(turn)
        length = MAX_DISTANCE * math.sqrt(float(radius))
        return within_reach(np.array([length * math.cos(angle), length * math.sin(angle)]))

    # -- the real environment ------------------------------------------------------------------

    def _load(self, task: int, variant: int) -> None:
        self._position = self.tasks[task].start

    def _apply(self, action) -> None:
        x, y = self._worlds[self.task_index].move(self._position, action)
        self._position = (x, y)

    @property
    def state(self) -> Position:
        return self._position

    def is_success(self) -> bool:
        return self.is_goal_state(self.task_index, self.variant_index, self.state)

    def distance_to_goal(self) -> float:
        return self._steps_left(self.task_index, self.state)

    def _steps_left(self, task: int, state: Position) -> float:
        goal = self.tasks[task].goal
        return steps_to_goal(max(abs(state[0] - goal[0]), abs(state[1] - goal[1])) - GOAL_RADIUS, STEP)

    # -- models --------------------------------------------------------------------------------

    def transition(self, task: int, variant: int, state: Position, action) -> Position:
        x, y = self._worlds[task].move(state, action)
        return (x, y)

    def is_goal_state(self, task: int, variant: int, state: Position) -> bool:
        goal = self.tasks[task].goal
        return max(abs(state[0] - goal[0]), abs(state[1] - goal[1])) <= GOAL_RADIUS

    def planning_problem(self, task: int, variant: int, state: Position) -> PlanningProblem:
        lattice = LatticeProblem(self._worlds[task], state, STEP, self.tasks[task].goal, GOAL_RADIUS)

        def state_of(node: tuple[int, ...]) -> Position:
            x, y = lattice.position(node)
            return (x, y)

        return PlanningProblem(lattice, (0, 0), state_of=state_of)

    # -- observations ----------------------------------------------------------------------

    def _static_channels(self, task: NavigationTask) -> np.ndarray:
        image = np.zeros((3, IMAGE, IMAGE), dtype=np.float32)
        for x0, y0, x1, y1 in task.boxes:
            image[0][(_XS > x0) & (_XS < x1) & (_YS > y0) & (_YS < y1)] = 1.0
        gx, gy = task.goal
        image[2][(np.abs(_XS - gx) <= GOAL_RADIUS) & (np.abs(_YS - gy) <= GOAL_RADIUS)] = 1.0
        return image

    def observation_for(self, task: int, variant: int, state: Position) -> np.ndarray:
        image = self._static[task].copy()
        radius = max(AGENT_RADIUS, 1.5 / IMAGE)
        image[1][(_XS - state[0]) ** 2 + (_YS - state[1]) ** 2 <= radius**2] = 1.0
        return image

    # -- state vectors ---------------------------------------------------------------------------

    def encode_state(self, state: Position) -> list[float]:
        return [float(state[0]), float(state[1])]

    def decode_state(self, values: list) -> Position:
        return (float(values[0]), float(values[1]))

    def check_state(self, task: int, variant: int, state: Position) -> None:
        world = self._worlds[task]
        if not world.is_free(state):
            raise ValueError(
                f"navigation: position {state} is outside the arena [{AGENT_RADIUS}, {1 - AGENT_RADIUS}]^2 or inside "
                f"an obstacle of task {task}"
            )

    # -- drawing -----------------------------------------------------------------------------

    def render(self) -> np.ndarray:
        """RGB image, 4 pixels per observation pixel: obstacles grey, goal green, agent blue."""
        return _rgb(self.observation())

    def draw(self, task: int, variant: int, states) -> tuple[np.ndarray, np.ndarray]:
        """The start frame and the agent's positions in its pixels (x right, y down)."""
        frame = _rgb(self.observation_for(task, variant, self.tasks[task].start))
        size = frame.shape[0]
        points = np.array([[s[0] * size, s[1] * size] for s in states], dtype=np.float64).reshape(-1, 2)
        return frame, points


def within_reach(displacement: np.ndarray) -> Action:
    """``displacement`` shortened along its direction to length at most ``MAX_DISTANCE`` (unchanged if within).

    The scaled vector's length is checked in floats too, so that the result is a fixed point:
    validating it again returns it unchanged (the arbiter and the sim both validate an action).
    """
    dx, dy = float(displacement[0]), float(displacement[1])
    length = math.hypot(dx, dy)
    if length <= MAX_DISTANCE:
        return (dx, dy)
    factor = MAX_DISTANCE / length
    while math.hypot(dx * factor, dy * factor) > MAX_DISTANCE:  # at most a few ulps too long
        factor = math.nextafter(factor, 0.0)
    return (dx * factor, dy * factor)


def _rgb(observation: np.ndarray, scale: int = 4) -> np.ndarray:
    obstacles, agent, goal = (observation[i] > 0.5 for i in range(3))
    rgb = np.full((*obstacles.shape, 3), 245, dtype=np.uint8)
    rgb[goal] = (40, 170, 60)
    rgb[obstacles] = (90, 90, 90)
    rgb[agent] = (40, 90, 220)
    return np.repeat(np.repeat(rgb, scale, axis=0), scale, axis=1)


def _too_close(boxes: Sequence[tuple[float, float, float, float]], gap: float) -> bool:
    """Whether any two boxes are closer than ``gap`` (or overlap)."""
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            dx = max(b[0] - a[2], a[0] - b[2], 0.0)
            dy = max(b[1] - a[3], a[1] - b[3], 0.0)
            if max(dx, dy) < gap:
                return True
    return False


def _lattice_path_length(lattice: LatticeProblem, limit: int) -> int | None:
    """Breadth-first on the lattice from the anchor: the shortest path to the goal if at most ``limit``."""
    path = shortest_path(lattice, limit)
    return None if path is None else len(path)
