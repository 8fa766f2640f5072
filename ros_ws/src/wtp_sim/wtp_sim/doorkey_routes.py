"""DoorKey's mover routes in a moving world (the rules are in :mod:`wtp_sim.doorkey`'s docstring).

Straight runs of 3-4 free cells, first those crossing one shortest start -> key -> door -> goal path
(:func:`waypoint_path`), each kept only if the task stays solvable with the run walled up
(:func:`solvable`), chosen by :func:`wtp_sim.moving.choose_routes` so that the chosen runs together
still leave it solvable. Kept apart from the env because it is plain grid search over a task's cells.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from wtp_sim.doorkey_model import Cell, DoorKeyTask
from wtp_sim.moving import choose_routes

NUM_MOVERS = 2
"""Moving blocks per task in a moving world."""
ROUTE_CELLS = (3, 4)
"""Shortest and longest patrol route of a mover (cells)."""
STEPS = ((1, 0), (0, 1), (-1, 0), (0, -1))


def mover_routes(task: DoorKeyTask, free: set[Cell], rng: np.random.Generator) -> tuple[tuple[Cell, ...], ...]:
    """The movers' routes of ``task`` over its ``free`` interior cells (module docstring)."""
    reserved = {task.agent_start, task.key, task.door, task.goal}
    path = waypoint_path(free, task)
    runs = []
    for x, y in sorted(free - reserved):
        for dx, dy in ((1, 0), (0, 1)):
            for length in range(ROUTE_CELLS[0], ROUTE_CELLS[1] + 1):
                run = tuple((x + i * dx, y + i * dy) for i in range(length))
                if all(cell in free and cell not in reserved for cell in run) and solvable(free - set(run), task):
                    runs.append(run)
    return choose_routes(runs, path, rng, NUM_MOVERS, lambda used, run: solvable(free - used - set(run), task))


def _search(cells: set[Cell], source: Cell) -> dict[Cell, Cell | None]:
    """Breadth-first search over the 4-connected ``cells`` from ``source``: each reached cell's parent,
    in the order reached (so the first of a set of targets in it is a nearest one)."""
    parents: dict[Cell, Cell | None] = {source: None}
    queue = deque([source])
    while queue:
        x, y = queue.popleft()
        for dx, dy in STEPS:
            nxt = (x + dx, y + dy)
            if nxt in cells and nxt not in parents:
                parents[nxt] = (x, y)
                queue.append(nxt)
    return parents


def solvable(free: set[Cell], task: DoorKeyTask) -> bool:
    """Whether the agent can still reach a cell next to the key, the door and the goal over ``free``
    (the door passable), ignoring directions: the task stays solvable."""
    seen = _search(free | {task.door}, task.agent_start)
    kx, ky = task.key
    return task.door in seen and task.goal in seen and any((kx + dx, ky + dy) in seen for dx, dy in STEPS)


def waypoint_path(free: set[Cell], task: DoorKeyTask) -> set[Cell]:
    """Cells of one shortest path start -> (a cell next to) the key -> the door -> the goal, over ``free``."""
    cells = free | {task.door}
    kx, ky = task.key
    beside_key = {(kx + dx, ky + dy) for dx, dy in STEPS} & cells
    path: set[Cell] = set()
    at = task.agent_start
    for targets in (beside_key, {task.door}, {task.goal}):
        parents = _search(cells, at)
        end = next((cell for cell in parents if cell in targets), None)
        assert end is not None, f"doorkey: layout {task.layout_seed} has no path to {sorted(targets)}"
        node: Cell | None = end
        while node is not None:
            path.add(node)
            node = parents[node]
        at = end
    return path
