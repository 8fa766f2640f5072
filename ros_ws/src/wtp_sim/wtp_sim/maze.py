"""Maze: reach a goal cell in a random-obstacle gridworld.

Spec
----
* Grid: 11 x 11 cells, the border is wall; interior cells are wall with probability 0.3, and
  only the largest 4-connected open region is kept open.
* Task: one layout with 5 start/goal variants; start and goal are open cells whose shortest
  path length is between 6 and 16 steps. 20 layouts by default.
* Action space: ``Discrete(4)``: 0 up, 1 right, 2 down, 3 left. Moving into a wall does nothing.
* Observation (reactive policy): an image of the whole maze, ``float32`` array of shape
  ``(3, 11, 11)`` with channels (wall, agent, goal), values in {0, 1}.
* Reward: -1 per step. Termination: the agent is on the goal. Truncation: 100 steps.
* Distance feature: Manhattan distance from the agent to the goal (no search).
* World model: state ``(row, col)``; heuristic = Manhattan distance (consistent).
* Valid states: the agent on an open cell of the task's layout.
* Moving world (``EnvConfig(dynamics="moving")``, :mod:`wtp_sim.moving`): ``NUM_MOVERS`` = 2
  obstacles per variant, each patrolling a straight run of 3-5 open cells, first runs that cross
  a shortest start-goal path, then others (runs disjoint, without the start and the goal). A
  move into a mover is blocked like a move into a wall. The observation keeps its shape: the
  movers are drawn in the wall channel. State ``((row, col), movers)``.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import gymnasium as gym
import numpy as np

from wtp_sim.base import TaskEnv
from wtp_sim.moving import choose_routes
from wtp_sim.planning_problem import PlanningProblem
from wtp_sim.render import cell_centres, grid_image

SIZE = 11
WALL_PROBABILITY = 0.3
NUM_VARIANTS = 5
MIN_PATH, MAX_PATH = 6, 16
MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))  # up, right, down, left
NUM_MOVERS = 2
"""Moving obstacles per variant in a moving world."""
ROUTE_CELLS = (3, 5)
"""Shortest and longest patrol route of a mover (cells)."""

Cell = tuple[int, int]


@dataclass(frozen=True)
class MazeTask:
    """One maze layout and its start/goal variants."""

    walls: tuple[tuple[bool, ...], ...]
    variants: tuple[tuple[Cell, Cell], ...]  # (start, goal) pairs


class MazeModel:
    """Exact world model of one maze variant. State: the agent's ``(row, col)``."""

    def __init__(self, walls: tuple[tuple[bool, ...], ...], goal: Cell) -> None:
        self.walls = walls
        self.goal = goal

    def transition(self, state: Cell, action: int) -> Cell:
        """The cell after ``action`` (the same cell when a wall is in the way)."""
        dr, dc = MOVES[action]
        target = (state[0] + dr, state[1] + dc)
        return state if self.walls[target[0]][target[1]] else target

    def successors(self, state: Cell) -> list[tuple[int, Cell]]:
        r, c = state
        out = []
        for action, (dr, dc) in enumerate(MOVES):
            if not self.walls[r + dr][c + dc]:
                out.append((action, (r + dr, c + dc)))
        return out

    def is_goal(self, state: Cell) -> bool:
        return state == self.goal

    def heuristic(self, state: Cell) -> float:
        return float(abs(state[0] - self.goal[0]) + abs(state[1] - self.goal[1]))


class BlockedMazeModel(MazeModel):
    """A maze variant with extra blocked cells (movers frozen where they are: the snapshot model)."""

    def __init__(self, walls: tuple[tuple[bool, ...], ...], goal: Cell, blocked: frozenset[Cell]) -> None:
        super().__init__(walls, goal)
        self.blocked = blocked

    def transition(self, state: Cell, action: int) -> Cell:
        target = super().transition(state, action)
        return state if target in self.blocked else target

    def successors(self, state: Cell) -> list[tuple[int, Cell]]:
        return [(a, c) for a, c in super().successors(state) if c not in self.blocked]


def shortest_distances(walls: np.ndarray, source: Cell) -> dict[Cell, int]:
    """Breadth-first distances from ``source`` over open cells."""
    dist = {source: 0}
    queue = deque([source])
    while queue:
        r, c = queue.popleft()
        for dr, dc in MOVES:
            nxt = (r + dr, c + dc)
            if not walls[nxt] and nxt not in dist:
                dist[nxt] = dist[(r, c)] + 1
                queue.append(nxt)
    return dist


class MazeEnv(TaskEnv[Cell]):
    __doc__ = __doc__

    name: ClassVar[str] = "maze"
    title: ClassVar[str] = "Maze"
    plan_horizons: ClassVar[tuple[int, int, int]] = (2, 4, 6)
    task_horizon: ClassVar[int] = 12
    default_max_steps: ClassVar[int] = 100
    default_timesteps: ClassVar[int] = 60_000
    distance_scale: ClassVar[float] = 2.0 * (SIZE - 2)
    task_fingerprint: ClassVar[str] = "fe7cd2cbec51e371"
    camera_names: ClassVar[tuple[str, ...]] = ("grid",)
    moving_supported: ClassVar[bool] = True

    def __init__(self, config=None, render_mode=None) -> None:
        super().__init__(config, render_mode)
        self.action_space = gym.spaces.Discrete(4)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(3, SIZE, SIZE), dtype=np.float32)
        self._walls = np.ones((SIZE, SIZE), dtype=bool)
        self._agent = np.zeros(2, dtype=np.int64)
        self._goal = np.zeros(2, dtype=np.int64)
        self._models: dict[tuple[int, int], MazeModel] = {}

    @classmethod
    def generate_tasks(cls, rng: np.random.Generator, count: int) -> list[MazeTask]:
        tasks: list[MazeTask] = []
        while len(tasks) < count:
            task = _random_layout(rng)
            if task is not None:
                tasks.append(task)
        return tasks

    def num_variants(self, task: int) -> int:
        return len(self.tasks[task].variants)

    def model_for(self, task: int, variant: int) -> MazeModel:
        key = (task, variant)
        if key not in self._models:
            self._models[key] = MazeModel(self.tasks[task].walls, self.tasks[task].variants[variant][1])
        return self._models[key]

    def _load(self, task: int, variant: int) -> None:
        spec = self.tasks[task]
        self._walls = np.array(spec.walls, dtype=bool)
        start, goal = spec.variants[variant]
        self._agent = np.array(start, dtype=np.int64)
        self._goal = np.array(goal, dtype=np.int64)

    def _apply(self, action: int) -> None:
        target = self._agent + np.array(MOVES[action])
        if not self._walls[target[0], target[1]]:
            self._agent = target

    @property
    def state(self) -> Cell:
        return (int(self._agent[0]), int(self._agent[1]))

    def is_success(self) -> bool:
        return bool(np.array_equal(self._agent, self._goal))

    def distance_to_goal(self) -> float:
        return float(np.abs(self._agent - self._goal).sum())

    def observation_for(self, task: int, variant: int, state: Cell) -> np.ndarray:
        spec = self.tasks[task]
        image = np.zeros((3, SIZE, SIZE), dtype=np.float32)
        image[0] = spec.walls
        image[1, state[0], state[1]] = 1.0
        goal = spec.variants[variant][1]
        image[2, goal[0], goal[1]] = 1.0
        return image

    state_size: ClassVar[int] = 2

    def encode_state(self, state: Cell) -> list[int]:
        return [state[0], state[1]]

    def decode_state(self, values: list[int]) -> Cell:
        r, c = values
        if not (0 < r < SIZE - 1 and 0 < c < SIZE - 1):
            raise ValueError(f"maze: agent cell must lie in [1, {SIZE - 2}] x [1, {SIZE - 2}], got {(r, c)}")
        return (r, c)

    def check_state(self, task: int, variant: int, state: Cell) -> None:
        if self.tasks[task].walls[state[0]][state[1]]:
            raise ValueError(f"maze: cell {state} is a wall of task {task}: the agent cannot stand there")

    def render(self) -> np.ndarray:
        """RGB image, 16 pixels per cell: walls grey, agent blue, goal green."""
        goal, agent = (int(self._goal[0]), int(self._goal[1])), (int(self._agent[0]), int(self._agent[1]))
        return grid_image(self._walls, [(goal, (40, 170, 60)), (agent, (40, 90, 220))])

    def draw(self, task: int, variant: int, states) -> tuple[np.ndarray, np.ndarray]:
        """The variant's start frame and the agent's cell centres."""
        spec = self.tasks[task]
        start, goal = spec.variants[variant]
        frame = grid_image(np.array(spec.walls, dtype=bool), [(goal, (40, 170, 60)), (start, (40, 90, 220))])
        return frame, cell_centres(list(states))

    # -- moving world hooks (wtp_sim.moving.MovingHooks) -----------------------------------------

    def mover_routes(self, task: int, variant: int, rng: np.random.Generator) -> tuple[tuple[Cell, ...], ...]:
        """Straight runs of open cells, preferably crossing a shortest start-goal path (module docstring)."""
        spec = self.tasks[task]
        walls = np.array(spec.walls, dtype=bool)
        start, goal = spec.variants[variant]
        to_goal = shortest_distances(walls, goal)
        path, cell = {start}, start
        while cell != goal:
            cell = next(
                n for n in ((cell[0] + dr, cell[1] + dc) for dr, dc in MOVES) if to_goal.get(n) == to_goal[cell] - 1
            )
            path.add(cell)
        runs = []
        for r, c in sorted(to_goal):
            for dr, dc in ((0, 1), (1, 0)):
                for length in range(ROUTE_CELLS[0], ROUTE_CELLS[1] + 1):
                    run = tuple((r + i * dr, c + i * dc) for i in range(length))
                    if all(cell in to_goal for cell in run) and start not in run and goal not in run:
                        runs.append(run)
        return choose_routes(runs, path, rng, NUM_MOVERS)

    def transition_among(self, task: int, variant: int, agent: Cell, action: int, obstacles) -> Cell:
        target = self.model_for(task, variant).transition(agent, action)
        return agent if target in obstacles else target

    def mover_overlaps(self, agent: Cell, position: Cell) -> bool:
        return agent == position

    def observation_among(self, task: int, variant: int, agent: Cell, obstacles) -> np.ndarray:
        image = MazeEnv.observation_for(self, task, variant, agent)
        for r, c in obstacles:
            image[0, r, c] = 1.0
        return image

    def problem_among(self, task: int, variant: int, agent: Cell, obstacles) -> PlanningProblem:
        if not obstacles:
            return PlanningProblem(self.model_for(task, variant), agent)
        spec = self.tasks[task]
        return PlanningProblem(BlockedMazeModel(spec.walls, spec.variants[variant][1], frozenset(obstacles)), agent)

    def put_agent(self, agent: Cell) -> None:
        self._agent = np.array(agent, dtype=np.int64)


def _random_layout(rng: np.random.Generator) -> MazeTask | None:
    walls = np.ones((SIZE, SIZE), dtype=bool)
    walls[1:-1, 1:-1] = rng.random((SIZE - 2, SIZE - 2)) < WALL_PROBABILITY
    open_cells: list[Cell] = [(int(r), int(c)) for r, c in np.argwhere(~walls)]
    if not open_cells:
        return None
    # Keep the largest connected region so that every open cell is reachable.
    best: dict[Cell, int] = {}
    seen: set[Cell] = set()
    for cell in open_cells:
        if cell not in seen:
            region = shortest_distances(walls, cell)
            seen.update(region)
            if len(region) > len(best):
                best = region
    walls[:] = True
    for cell in best:
        walls[cell] = False
    cells = sorted(best)
    variants: list[tuple[Cell, Cell]] = []
    for _ in range(50 * NUM_VARIANTS):
        start = cells[int(rng.integers(len(cells)))]
        dist = shortest_distances(walls, start)
        goals = [c for c in cells if MIN_PATH <= dist[c] <= MAX_PATH]
        if goals:
            pair = (start, goals[int(rng.integers(len(goals)))])
            if pair not in variants:
                variants.append(pair)
        if len(variants) == NUM_VARIANTS:
            return MazeTask(tuple(tuple(bool(v) for v in row) for row in walls), tuple(variants))
    return None
