"""Box Push: a small Sokoban. Push three boxes onto three goal squares.

Spec
----
* Grid: 6 x 6 playable cells inside a wall border (8 x 8 with the border); 3 boxes, 3 goals.
* Action space: ``Discrete(4)``: 0 up, 1 right, 2 down, 3 left. Walking into a box pushes it
  one cell if the cell behind it is free (not a wall, not another box); otherwise nothing moves.
  Boxes cannot be pulled, so a push into a corner (or along a wall with no goal) can make the
  task unsolvable: such episodes run until the time limit.
* Observation (reactive policy): symbolic, ``float32`` vector of length 108 = channels
  (agent, box, goal) x 6 x 6 playable cells, flattened channel-major, values in {0, 1}.
* Reward: -1 per step. Termination: every box stands on a goal. Truncation: 250 steps.
* Distance feature: sum over boxes of the Manhattan distance to the nearest goal, plus the
  agent's Manhattan distance to the nearest misplaced box minus one (0 when all are placed).
* World model: state ``(agent, boxes)`` with ``boxes`` a sorted tuple of cells. The heuristic is
  the distance feature (admissible: each push moves one box one cell, and the agent must walk
  next to a misplaced box before pushing it; consistent: one step changes it by at most one,
  except when a box lands on a goal, where it may rise). Dead states are ``math.inf``: a
  misplaced box in a corner, or on a border line (row or column next to the wall) that holds
  no goal, or *frozen* (it can move along neither axis because of walls, dead cells or other
  frozen boxes, e.g. two boxes side by side against a wall). All truly can never be solved;
  pruning them keeps depth-limited plans from walking into them.
* Tasks: goals, boxes and agent placed uniformly at random on distinct cells (boxes start in
  no dead position); kept only if the optimal solution is between 12 and 40 steps (a
  breadth-first search to depth 40 over the live states decides it: the env does not use the
  planner).
* Valid states: the agent and the three boxes on distinct playable cells.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import gymnasium as gym
import numpy as np

from wtp_sim.base import TaskEnv
from wtp_sim.render import cell_centres, grid_image

PLAYABLE = 6
SIZE = PLAYABLE + 2
NUM_BOXES = 3
MIN_SOLUTION, MAX_SOLUTION = 12, 40
MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))  # up, right, down, left

Cell = tuple[int, int]
BoxState = tuple[Cell, tuple[Cell, ...]]  # (agent, sorted boxes)


@dataclass(frozen=True)
class BoxPushTask:
    """One Box Push layout: goal squares and the start state."""

    goals: tuple[Cell, ...]
    start: BoxState
    solution_length: int


def _is_wall(cell: Cell) -> bool:
    return not (1 <= cell[0] <= PLAYABLE and 1 <= cell[1] <= PLAYABLE)


class BoxPushModel:
    """Exact world model of one Box Push layout (see the module docstring)."""

    def __init__(self, goals: tuple[Cell, ...]) -> None:
        self.goals = goals
        self.goal_set = frozenset(goals)
        cells = [(r, c) for r in range(1, PLAYABLE + 1) for c in range(1, PLAYABLE + 1)]
        self._box_cost = {cell: min(abs(cell[0] - g[0]) + abs(cell[1] - g[1]) for g in goals) for cell in cells}
        self._dead = frozenset(cell for cell in cells if self._is_dead_cell(cell))
        self._box_parts: dict[tuple[Cell, ...], tuple[int, tuple[Cell, ...]] | None] = {}

    def _is_dead_cell(self, cell: Cell) -> bool:
        if cell in self.goal_set:
            return False
        r, c = cell
        vertical = _is_wall((r - 1, c)) or _is_wall((r + 1, c))
        horizontal = _is_wall((r, c - 1)) or _is_wall((r, c + 1))
        if vertical and horizontal:
            return True  # corner
        if r in (1, PLAYABLE) and not any(g[0] == r for g in self.goals):
            return True  # stuck on a border row with no goal on it
        if c in (1, PLAYABLE) and not any(g[1] == c for g in self.goals):
            return True
        return False

    def transition(self, state: BoxState, action: int) -> BoxState:
        """The next state after ``action`` (the same state when nothing can move)."""
        (r, c), boxes = state
        dr, dc = MOVES[action]
        target = (r + dr, c + dc)
        if _is_wall(target):
            return state
        if target in boxes:
            beyond = (target[0] + dr, target[1] + dc)
            if _is_wall(beyond) or beyond in boxes:
                return state
            moved = tuple(sorted(beyond if b == target else b for b in boxes))
            return (target, moved)
        return (target, boxes)

    def successors(self, state: BoxState) -> list[tuple[int, BoxState]]:
        out = []
        for action in range(4):
            nxt = self.transition(state, action)
            if nxt != state:
                out.append((action, nxt))
        return out

    def is_goal(self, state: BoxState) -> bool:
        return all(b in self.goal_set for b in state[1])

    def _blocked(self, box: Cell, axis: Cell, boxes: tuple[Cell, ...], walls_too: frozenset[Cell]) -> bool:
        """Whether ``box`` can never move along ``axis`` (boxes in ``walls_too`` count as walls)."""
        before = (box[0] - axis[0], box[1] - axis[1])
        after = (box[0] + axis[0], box[1] + axis[1])
        if _is_wall(before) or _is_wall(after) or before in walls_too or after in walls_too:
            return True
        if before in self._dead and after in self._dead:
            return True
        frozen_neighbours = walls_too | {box}
        return any(n in boxes and self._frozen(n, boxes, frozen_neighbours) for n in (before, after))

    def _frozen(self, box: Cell, boxes: tuple[Cell, ...], walls_too: frozenset[Cell] = frozenset()) -> bool:
        """Freeze deadlock test: blocked on both axes, possibly by other frozen boxes."""
        return self._blocked(box, (1, 0), boxes, walls_too) and self._blocked(box, (0, 1), boxes, walls_too)

    def _box_part(self, boxes: tuple[Cell, ...]) -> tuple[int, tuple[Cell, ...]] | None:
        """``(sum of box distances, misplaced boxes)`` of a box configuration, or None if it is dead.

        Depends on the boxes only, so it is memoised (at most C(36, 3) = 7140 configurations):
        the deadlock tests dominate the cost of a heuristic call otherwise.
        """
        if boxes in self._box_parts:
            return self._box_parts[boxes]
        misplaced = tuple(box for box in boxes if box not in self.goal_set)
        dead = any(box in self._dead or self._frozen(box, boxes) for box in misplaced)
        part = None if dead else (sum(self._box_cost[box] for box in misplaced), misplaced)
        self._box_parts[boxes] = part
        return part

    def heuristic(self, state: BoxState) -> float:
        agent, boxes = state
        part = self._box_part(boxes)
        if part is None:
            return math.inf
        total, misplaced = part
        if not misplaced:
            return 0.0
        nearest = min(abs(box[0] - agent[0]) + abs(box[1] - agent[1]) for box in misplaced)
        return float(total + nearest - 1)

    def solution_length(self, start: BoxState, limit: int) -> int | None:
        """Optimal number of steps from ``start`` to the goal if at most ``limit``, else None.

        Breadth-first; a state at depth ``g`` with ``g + heuristic > limit`` is not expanded (the
        heuristic is admissible, so no solution within ``limit`` passes through it), nor is a dead
        one (heuristic ``inf``).
        """
        if self.is_goal(start):
            return 0
        seen = {start}
        frontier = deque([start])
        for depth in range(1, limit + 1):
            next_frontier: deque[BoxState] = deque()
            for state in frontier:
                for _, child in self.successors(state):
                    if child in seen:
                        continue
                    seen.add(child)
                    if self.is_goal(child):
                        return depth
                    if depth + self.heuristic(child) <= limit:
                        next_frontier.append(child)
            frontier = next_frontier
        return None


class BoxPushEnv(TaskEnv[BoxState]):
    __doc__ = __doc__

    name: ClassVar[str] = "boxpush"
    title: ClassVar[str] = "Box Push"
    plan_horizons: ClassVar[tuple[int, int, int]] = (5, 10, 15)
    task_horizon: ClassVar[int] = 30
    default_max_steps: ClassVar[int] = 250
    default_timesteps: ClassVar[int] = 400_000
    distance_scale: ClassVar[float] = 20.0
    task_fingerprint: ClassVar[str] = "eac0ba1fc91614d7"

    def __init__(self, config=None, render_mode=None) -> None:
        super().__init__(config, render_mode)
        self.action_space = gym.spaces.Discrete(4)
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(3 * PLAYABLE * PLAYABLE,), dtype=np.float32)
        self._walls = np.ones((SIZE, SIZE), dtype=bool)
        self._walls[1:-1, 1:-1] = False
        self._boxes = np.zeros((SIZE, SIZE), dtype=bool)
        self._goals = np.zeros((SIZE, SIZE), dtype=bool)
        self._agent = np.array([1, 1], dtype=np.int64)
        self._state: BoxState | None = None  # the grids as a state tuple, made when first asked after a change
        self._models: dict[int, BoxPushModel] = {}

    @classmethod
    def generate_tasks(cls, rng: np.random.Generator, count: int) -> list[BoxPushTask]:
        cells = [(r, c) for r in range(1, PLAYABLE + 1) for c in range(1, PLAYABLE + 1)]
        tasks: list[BoxPushTask] = []
        while len(tasks) < count:
            picks = rng.choice(len(cells), size=2 * NUM_BOXES + 1, replace=False)
            chosen = [cells[int(i)] for i in picks]
            goals = tuple(sorted(chosen[:NUM_BOXES]))
            start: BoxState = (chosen[-1], tuple(sorted(chosen[NUM_BOXES : 2 * NUM_BOXES])))
            model = BoxPushModel(goals)
            if math.isinf(model.heuristic(start)) or model.is_goal(start):
                continue
            length = model.solution_length(start, MAX_SOLUTION)
            if length is not None and length >= MIN_SOLUTION:
                tasks.append(BoxPushTask(goals, start, length))
        return tasks

    def model_for(self, task: int, variant: int = 0) -> BoxPushModel:
        if task not in self._models:
            self._models[task] = BoxPushModel(self.tasks[task].goals)
        return self._models[task]

    def _load(self, task: int, variant: int) -> None:
        spec: BoxPushTask = self.tasks[task]
        self._boxes[:] = False
        self._goals[:] = False
        for cell in spec.start[1]:
            self._boxes[cell] = True
        for cell in spec.goals:
            self._goals[cell] = True
        self._agent = np.array(spec.start[0], dtype=np.int64)
        self._state = None

    def _apply(self, action: int) -> None:
        delta = np.array(MOVES[action])
        target = self._agent + delta
        if self._walls[tuple(target)]:
            return
        if self._boxes[tuple(target)]:
            beyond = target + delta
            if self._walls[tuple(beyond)] or self._boxes[tuple(beyond)]:
                return
            self._boxes[tuple(target)] = False
            self._boxes[tuple(beyond)] = True
        self._agent = target
        self._state = None

    @property
    def state(self) -> BoxState:
        # Read several times a step (memo keys, snapshots, the distance): built once per change.
        if self._state is None:
            boxes = tuple(sorted((int(r), int(c)) for r, c in np.argwhere(self._boxes)))
            self._state = ((int(self._agent[0]), int(self._agent[1])), boxes)
        return self._state

    def is_success(self) -> bool:
        return bool(np.all(self._goals[self._boxes]))

    def distance_to_goal(self) -> float:
        """Each misplaced box's distance to its nearest goal, summed, plus the agent's distance to the
        nearest misplaced box, minus 1 (0 when every box is on a goal). Plain integers: a few boxes
        and goals, where numpy's per-call overhead was most of the cost."""
        (ar, ac), boxes = self.state
        goals = self.tasks[self.task_index].goals
        misplaced = [box for box in boxes if box not in goals]
        if not misplaced:
            return 0.0
        to_goal = sum(min(abs(r - gr) + abs(c - gc) for gr, gc in goals) for r, c in misplaced)
        to_agent = min(abs(r - ar) + abs(c - ac) for r, c in misplaced)
        return float(to_goal + to_agent - 1)

    def observation_for(self, task: int, variant: int, state: BoxState) -> np.ndarray:
        planes = np.zeros((3, PLAYABLE, PLAYABLE), dtype=np.float32)
        agent, boxes = state
        planes[0, agent[0] - 1, agent[1] - 1] = 1.0
        for r, c in boxes:
            planes[1, r - 1, c - 1] = 1.0
        for r, c in self.tasks[task].goals:
            planes[2, r - 1, c - 1] = 1.0
        return planes.reshape(-1)

    state_size: ClassVar[int] = 2 + 2 * NUM_BOXES

    def encode_state(self, state: BoxState) -> list[int]:
        agent, boxes = state
        return [agent[0], agent[1], *(v for box in boxes for v in box)]

    def decode_state(self, values: list[int]) -> BoxState:
        cells = [(values[i], values[i + 1]) for i in range(0, len(values), 2)]
        if any(_is_wall(cell) for cell in cells) or len(set(cells)) != len(cells):
            raise ValueError(f"boxpush: agent and boxes must be distinct cells in [1, {PLAYABLE}]^2, got {cells}")
        return (cells[0], tuple(sorted(cells[1:])))

    def render(self) -> np.ndarray:
        """RGB image, 16 pixels per cell: goals green, boxes brown (dark on a goal), agent blue."""
        return self._frame(self.tasks[self.task_index].goals, self.state)

    def _frame(self, goals: tuple[Cell, ...], state: BoxState) -> np.ndarray:
        agent, boxes = state
        marks: list[tuple[Cell, tuple[int, int, int]]] = [(g, (120, 200, 120)) for g in goals]
        marks += [(box, (110, 70, 20) if box in goals else (190, 130, 60)) for box in boxes]
        marks.append((agent, (40, 90, 220)))
        return grid_image(self._walls, marks)

    def draw(self, task: int, variant: int, states) -> tuple[np.ndarray, np.ndarray]:
        """The task's start frame and the agent's cell centres."""
        spec: BoxPushTask = self.tasks[task]
        return self._frame(spec.goals, spec.start), cell_centres([state[0] for state in states])
