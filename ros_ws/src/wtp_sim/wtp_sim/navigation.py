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
  channels (obstacles, agent, goal) drawn at true scale: each pixel holds the fraction of its
  area that the object covers (the boxes, not inflated; the agent's disc of radius
  ``AGENT_RADIUS``; the goal square), computed exactly and rounded to a multiple of 1/255 so that
  the 8-bit image messages carry it unchanged. Row = y, column = x. The agent's disc is 0.96 px
  across: it shows as partial intensity on at most 2 x 2 pixels, summing to its area, and where
  it lies within a pixel shows in how that intensity splits between them. Why coverage: a disc
  drawn larger (1.5 px radius) overlaps a wall's pixels while it merely touches the wall, and
  sampling pixel centres at true size would drop the agent from the image wherever no pixel
  centre lies within its radius and misplace faces by up to half a pixel. Objects sharing a pixel
  cover at most all of it together (the agent and the boxes are disjoint; the goal square may
  overlap a box). :meth:`render` draws the same coverages at 4 x the resolution.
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
* Moving world (``EnvConfig(dynamics="moving")``, :mod:`wtp_sim.moving`): ``NUM_MOVERS`` = 2
  square obstacles of side ``2 * MOVER_HALF`` = 0.06 per task, each patrolling ``ROUTE_POINTS``
  = 8 positions one lattice spacing apart, across the straight start-goal line (routes clear of
  the boxes, the start, the goal and each other). The agent's move stops at a mover's face as at
  a box's; the movers are drawn in the obstacle channel (same image shape). State
  ``((x, y), movers)``.
"""

from __future__ import annotations

import math
from typing import ClassVar

import gymnasium as gym
import numpy as np

from wtp_sim.base import TaskEnv
from wtp_sim.env_config import EnvConfig
from wtp_sim.interface.records import Action
from wtp_sim.lattice import BoxWorld, LatticeProblem, shortest_path, steps_to_goal
from wtp_sim.navigation_arena import (
    AGENT_RADIUS,
    GOAL_RADIUS,
    MAX_DISTANCE,
    STEP,
    NavigationTask,
    Position,
    box_coverage,
    disc_block,
    disc_coverage,
    lattice_world,
    quantised,
    rgb_image,
    static_coverage,
    too_close,
    within_reach,
)
from wtp_sim.planning_problem import PlanningProblem

IMAGE = 32
RENDER_SCALE = 4
"""Pixels per observation pixel of :meth:`NavigationEnv.render` and :meth:`NavigationEnv.draw`."""
MIN_STEPS, MAX_STEPS = 20, 32
MAX_PATH = 60
BOX_CLEARANCE = 2 * AGENT_RADIUS + STEP
"""Free gap kept between any two obstacles, so every obstacle is a convex box the agent can pass around."""

NUM_MOVERS = 2
"""Moving obstacles per task in a moving world."""
MOVER_HALF = 0.03
"""Half the side of a moving square obstacle."""
ROUTE_POINTS = 8
"""Positions of a mover's patrol route, ``STEP`` apart."""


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
    moving_supported: ClassVar[bool] = True
    anchor_tolerance: ClassVar[float] = STEP / 2
    """Anchored asynchronous planning: a plan goes on from its predicted position nearest the agent if that is
    within half a lattice spacing (a plan's actions are displacements, so they still lead where they led)."""

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None) -> None:
        super().__init__(config, render_mode)
        self.action_space = gym.spaces.Box(-MAX_DISTANCE, MAX_DISTANCE, shape=(2,), dtype=np.float64)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(3, IMAGE, IMAGE), dtype=np.float32)
        self._worlds = [lattice_world(task.boxes) for task in self.tasks]
        self._static = [quantised(static_coverage(task, IMAGE)) for task in self.tasks]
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
            if too_close(boxes, BOX_CLEARANCE):
                continue  # boxes touching each other form concave traps
            world = lattice_world(boxes)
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
        return NavigationEnv.is_goal_state(self, self.task_index, self.variant_index, self._position)

    def distance_to_goal(self) -> float:
        return self._steps_left(self.task_index, self._position)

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

    def observation_for(self, task: int, variant: int, state: Position) -> np.ndarray:
        image = self._static[task].copy()
        row, column, block = disc_block(state, AGENT_RADIUS, IMAGE)
        image[1, row : row + block.shape[0], column : column + block.shape[1]] = quantised(block)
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
        """RGB image of the true-scale coverages at ``RENDER_SCALE`` x the observation's resolution.

        Obstacles grey, goal green, agent blue, each laid over the background in proportion to
        its coverage.
        """
        return self._frame(self.task_index, self._position)

    def draw(self, task: int, variant: int, states) -> tuple[np.ndarray, np.ndarray]:
        """The start frame (as :meth:`render`) and the agent's positions in its pixels (x right, y down)."""
        frame = self._frame(task, self.tasks[task].start)
        size = frame.shape[0]
        points = np.array([[s[0] * size, s[1] * size] for s in states], dtype=np.float64).reshape(-1, 2)
        return frame, points

    def _frame(self, task: int, state: Position) -> np.ndarray:
        size = IMAGE * RENDER_SCALE
        channels = static_coverage(self.tasks[task], size)
        channels[1] = disc_coverage(state, AGENT_RADIUS, size)
        return rgb_image(channels)

    # -- moving world hooks (wtp_sim.moving.MovingHooks) -----------------------------------------

    def mover_routes(self, task: int, variant: int, rng: np.random.Generator) -> tuple[tuple[Position, ...], ...]:
        """Routes across the start-goal line, clear of the boxes, start, goal and each other (module docstring)."""
        spec = self.tasks[task]
        start, goal = np.asarray(spec.start), np.asarray(spec.goal)
        dx, dy = goal - start
        along = np.array([1.0, 0.0]) if abs(dy) > abs(dx) else np.array([0.0, 1.0])
        routes: list[tuple[Position, ...]] = []
        spans: list[tuple[float, float, float, float]] = []
        for _ in range(200):
            if len(routes) == NUM_MOVERS:
                break
            crossing = start + float(rng.uniform(0.25, 0.75)) * (goal - start)
            shift = int(rng.integers(ROUTE_POINTS))
            points = [crossing + (i - shift) * STEP * along for i in range(ROUTE_POINTS)]
            route = tuple((float(p[0]), float(p[1])) for p in points)
            lo, hi = np.min(points, axis=0) - MOVER_HALF, np.max(points, axis=0) + MOVER_HALF
            span = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
            if lo.min() < 0.0 or hi.max() > 1.0 or any(too_close([box, span], 0.0) for box in [*spec.boxes, *spans]):
                continue  # outside the arena, or overlapping a box or another route
            if any(
                self.mover_overlaps(end, p, GOAL_RADIUS + AGENT_RADIUS)
                for p in route
                for end in (spec.start, spec.goal)
            ):
                continue
            routes.append(route)
            spans.append(span)
        return tuple(routes)

    def agent_gap(self, a: Position, b: Position) -> float:
        return math.dist(a, b)

    def transition_among(self, task: int, variant: int, agent: Position, action, obstacles) -> Position:
        x, y = self._world_among(task, tuple(obstacles)).move(agent, action)
        return (x, y)

    def mover_overlaps(self, agent: Position, position: Position, margin: float = AGENT_RADIUS) -> bool:
        # The same arithmetic as the inflated box's interior in BoxWorld (lo < v < hi, lo = (p - half) - margin).
        return all(
            (p - MOVER_HALF) - margin < a < (p + MOVER_HALF) + margin for a, p in zip(agent, position, strict=True)
        )

    def observation_among(self, task: int, variant: int, agent: Position, obstacles) -> np.ndarray:
        channels = static_coverage(self.tasks[task], IMAGE)
        for px, py in obstacles:
            channels[0] += box_coverage((px - MOVER_HALF, py - MOVER_HALF), (px + MOVER_HALF, py + MOVER_HALF), IMAGE)
        image = quantised(channels)
        row, column, block = disc_block(agent, AGENT_RADIUS, IMAGE)
        image[1, row : row + block.shape[0], column : column + block.shape[1]] = quantised(block)
        return image

    def problem_among(self, task: int, variant: int, agent: Position, obstacles) -> PlanningProblem:
        lattice = LatticeProblem(
            self._world_among(task, tuple(obstacles)), agent, STEP, self.tasks[task].goal, GOAL_RADIUS
        )

        def state_of(node: tuple[int, ...]) -> Position:
            x, y = lattice.position(node)
            return (x, y)

        return PlanningProblem(lattice, (0, 0), state_of=state_of)

    def put_agent(self, agent: Position) -> None:
        self._position = agent

    def _world_among(self, task: int, obstacles: tuple[Position, ...]) -> BoxWorld:
        """The task's world with square movers at ``obstacles`` (memoised; the static world for none)."""
        if not obstacles:
            return self._worlds[task]
        cache = self.__dict__.setdefault("_mover_worlds", {})
        key = (task, obstacles)
        world = cache.get(key)
        if world is None:
            if len(cache) >= 20_000:
                cache.clear()
            movers = [(px - MOVER_HALF, py - MOVER_HALF, px + MOVER_HALF, py + MOVER_HALF) for px, py in obstacles]
            world = cache[key] = lattice_world([*self.tasks[task].boxes, *movers])
        return world


def _lattice_path_length(lattice: LatticeProblem, limit: int) -> int | None:
    """Breadth-first on the lattice from the anchor: the shortest path to the goal if at most ``limit``."""
    path = shortest_path(lattice, limit)
    return None if path is None else len(path)
