"""DoorKey's exact world model: MiniGrid 3.2.0's rules over a small state tuple (the spec and the
heuristic's derivation are in :mod:`wtp_sim.doorkey`'s docstring), and the layout it is built from."""

from __future__ import annotations

from dataclasses import dataclass

LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE = range(6)
NUM_ACTIONS = 6
DOOR_OPEN, DOOR_CLOSED, DOOR_LOCKED = 0, 1, 2  # MiniGrid's door-state encoding
DIR_DX = (1, 0, -1, 0)  # MiniGrid's DIR_TO_VEC: right, down, left, up
DIR_DY = (0, 1, 0, -1)

Cell = tuple[int, int]
DoorKeyState = tuple[int, int, int, bool, Cell | None, int]
"""``(agent_x, agent_y, agent_dir, carrying_key, key_pos or None, door_state)``."""


@dataclass(frozen=True)
class DoorKeyTask:
    """One DoorKey layout: the MiniGrid seed and the static layout it generates."""

    layout_seed: int
    walls: tuple[tuple[bool, ...], ...]  # walls[y][x]; the door cell is not a wall
    door: Cell
    door_color: str
    key: Cell  # where the key starts
    goal: Cell
    agent_start: Cell
    agent_start_dir: int

    @property
    def start_state(self) -> DoorKeyState:
        """The world-model state right after ``reset(seed=layout_seed)``."""
        return (*self.agent_start, self.agent_start_dir, False, self.key, DOOR_LOCKED)


class DoorKeyModel:
    """Exact world model of one DoorKey layout over :data:`DoorKeyState` (unit step costs)."""

    def __init__(self, task: DoorKeyTask) -> None:
        self.task = task
        self.walls = frozenset((x, y) for y, row in enumerate(task.walls) for x, wall in enumerate(row) if wall)
        self.door = task.door
        self.goal = task.goal
        # Cells the key cannot be dropped on: MiniGrid drops only onto an empty cell.
        self.no_drop = self.walls | {task.door, task.goal}
        self._door_to_goal = abs(task.door[0] - task.goal[0]) + abs(task.door[1] - task.goal[1])
        self._door_left = (task.door[0] - 1, task.door[1])

    def transition(self, state: DoorKeyState, action: int) -> DoorKeyState:
        """The state after ``action`` (any of the 6, no-ops included), as MiniGrid 3.2.0 steps."""
        x, y, d, carrying, key, door = state
        if action == LEFT:
            return (x, y, (d + 3) % 4, carrying, key, door)
        if action == RIGHT:
            return (x, y, (d + 1) % 4, carrying, key, door)
        front = (x + DIR_DX[d], y + DIR_DY[d])
        if action == FORWARD:
            if front in self.walls or front == key or (front == self.door and door != DOOR_OPEN):
                return state
            return (front[0], front[1], d, carrying, key, door)
        if action == PICKUP:
            if front == key:  # key is None while carried
                return (x, y, d, True, None, door)
            return state
        if action == DROP:
            if carrying and front not in self.no_drop:
                return (x, y, d, False, front, door)
            return state
        if action == TOGGLE:
            if front != self.door:
                return state
            if door == DOOR_LOCKED:
                return (x, y, d, carrying, key, DOOR_OPEN) if carrying else state
            return (x, y, d, carrying, key, DOOR_CLOSED if door == DOOR_OPEN else DOOR_OPEN)
        raise ValueError(f"doorkey: action must be an integer in [0, {NUM_ACTIONS - 1}], got {action!r}")

    def successors(self, state: DoorKeyState) -> list[tuple[int, DoorKeyState]]:
        """``(action, next_state)`` for the actions that change the state, in action order."""
        out = []
        for action in range(NUM_ACTIONS):
            child = self.transition(state, action)
            if child != state:
                out.append((action, child))
        return out

    def is_goal(self, state: DoorKeyState) -> bool:
        return (state[0], state[1]) == self.goal

    def heuristic(self, state: DoorKeyState) -> float:
        """Staged lower bound on the steps to the goal, key included (module docstring)."""
        x, y, _, carrying, key, door = state
        gx, gy = self.goal
        if x >= self.door[0]:
            return float(abs(x - gx) + abs(y - gy))
        # Left of the wall every path ends: at the door's left neighbour L, (toggle,) forward into
        # the doorway, then to the goal; a locked door first needs the key, picked up from a cell
        # next to it.
        lx, ly = self._door_left
        to_goal = 1 + self._door_to_goal
        if door == DOOR_LOCKED and not carrying and key is not None:
            to_key = abs(x - key[0]) + abs(y - key[1]) - 1  # to a cell next to the key (never on it)
            key_to_door = max(abs(key[0] - lx) + abs(key[1] - ly) - 1, 0)
            return float(max(to_key, 0) + 1 + key_to_door + 1 + to_goal)
        to_door = abs(x - lx) + abs(y - ly)
        return float(to_door + (0 if door == DOOR_OPEN else 1) + to_goal)


class BlockedDoorKeyModel(DoorKeyModel):
    """A DoorKey layout with extra blocked cells (movers frozen where they are: the snapshot model).

    A blocked cell is a wall to forward and to drop; the heuristic ignores it (it only blocks), so
    it stays admissible and consistent.
    """

    def __init__(self, task: DoorKeyTask, blocked: frozenset[Cell]) -> None:
        super().__init__(task)
        self.walls = self.walls | blocked
        self.no_drop = self.no_drop | blocked
