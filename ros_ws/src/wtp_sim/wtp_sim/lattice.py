"""Continuous motion on a lattice: swept-segment contact with boxes, and the lattice search problem.

Two pieces shared by the continuous environments (Navigation in 2-D, Fetch's gripper in 3-D):

* :class:`BoxWorld`: axis-aligned box obstacles (already inflated by the agent's radius) inside an
  axis-aligned free region. :meth:`BoxWorld.fraction` is the slab test of a straight move:
  the fraction of the move that can be made before the moving point would enter an obstacle's
  (open) interior or leave the free region. Boxes are open sets, so a point on a face is free and
  may slide along it. The environments stop a move at the first contact; the planner only takes
  moves with no contact at all.
* :class:`LatticeProblem`: the planner's exact model of such a world, anchored at the current
  position: nodes are integer offsets ``i`` (position ``anchor + spacing * i``), the moves are the
  ``3^n - 1`` unit offsets (a diagonal move changes every axis by one spacing: one action of
  Navigation's disc of radius sqrt(2) spacings, one IK step of Fetch), each collision-free as a
  swept segment, at unit cost. The goal is a
  ball of radius ``goal_radius`` around the goal point, in the Chebyshev metric (a square / cube:
  Navigation) or the Euclidean one (a sphere: Fetch's success rule). The heuristic
  ``ceil((Chebyshev distance - goal_radius) / spacing)`` is admissible and consistent for both
  (the Chebyshev distance from a node to any point of either ball is at least the node's
  Chebyshev distance to the centre minus the radius, and one move changes that by at most one
  spacing), and exact in free space for the Chebyshev ball. A node counts as a goal only ``1e-9``
  inside the radius, so that a plan the lattice calls a success ends inside the goal in the real
  env too, whatever the float rounding.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Sequence

import numpy as np

EPSILON = 1e-9


class BoxWorld:
    """Box obstacles inside a box-shaped free region, for a point agent (inflate boxes by its radius first).

    Args:
        lower, upper: ``(n,)`` corners of the free region.
        boxes_lower, boxes_upper: ``(B, n)`` corners of the obstacles.

    :meth:`fraction` (one move, the env's step) runs in plain Python: with a handful of boxes it
    is faster than numpy's per-call overhead. :meth:`whole_moves` (a lattice node's neighbours,
    the planner) is the same test vectorised over moves and boxes, faster than one call of
    :meth:`fraction` per move in 3-D (docs/benchmarks.md, "Figures behind the code's choices").
    """

    def __init__(
        self,
        lower: Sequence[float] | np.ndarray,
        upper: Sequence[float] | np.ndarray,
        boxes_lower: np.ndarray,
        boxes_upper: np.ndarray,
    ) -> None:
        self.lower = tuple(float(v) for v in lower)
        self.upper = tuple(float(v) for v in upper)
        dimension = len(self.lower)
        self.boxes = [
            (tuple(float(v) for v in lo), tuple(float(v) for v in hi))
            for lo, hi in zip(
                np.asarray(boxes_lower, dtype=np.float64).reshape(-1, dimension),
                np.asarray(boxes_upper, dtype=np.float64).reshape(-1, dimension),
                strict=True,
            )
        ]
        self._lower, self._upper = np.asarray(self.lower), np.asarray(self.upper)
        self._boxes_lower = np.array([b[0] for b in self.boxes], dtype=np.float64).reshape(-1, 1, dimension)
        self._boxes_upper = np.array([b[1] for b in self.boxes], dtype=np.float64).reshape(-1, 1, dimension)

    def is_free(self, point: Sequence[float] | np.ndarray) -> bool:
        """Whether ``point`` lies in the free region and in no obstacle's interior."""
        p = [float(v) for v in point]
        if any(v < lo - EPSILON or v > hi + EPSILON for v, lo, hi in zip(p, self.lower, self.upper, strict=True)):
            return False
        return not any(all(lo < v < hi for v, lo, hi in zip(p, blo, bhi, strict=True)) for blo, bhi in self.boxes)

    def fraction(self, start: Sequence[float], delta: Sequence[float]) -> float:
        """The fraction in [0, 1] of the move ``delta`` from ``start`` that can be made.

        1 means the whole move is free. The fraction is where the segment first reaches an
        obstacle's interior or the free region's boundary (the point may end on a face).
        """
        t = 1.0
        for sa, da, lo, hi in zip(start, delta, self.lower, self.upper, strict=True):
            if da > 0:
                t = min(t, (hi - sa) / da)
            elif da < 0:
                t = min(t, (lo - sa) / da)
        t = max(t, 0.0)
        for blo, bhi in self.boxes:
            enter, leave = -math.inf, math.inf
            for sa, da, lo, hi in zip(start, delta, blo, bhi, strict=True):
                if da == 0.0:
                    if not lo < sa < hi:  # never inside this slab: no contact with the box
                        break
                    continue
                t0, t1 = (lo - sa) / da, (hi - sa) / da
                if t0 > t1:
                    t0, t1 = t1, t0
                enter, leave = max(enter, t0), min(leave, t1)
            else:
                if enter < leave and leave > 0.0 and enter < 1.0:
                    t = min(t, max(enter, 0.0))
        return t

    def clear_around(self, point: Sequence[float], reach: float) -> bool:
        """Whether the cube of half side ``reach + 1e-9`` around ``point`` lies in the free region and meets no box.

        Then every move of at most ``reach`` per axis from ``point`` is whole, with a margin that
        no float rounding in :meth:`fraction` can cross (the planner's fast path).
        """
        r = reach + EPSILON
        for v, lo, hi in zip(point, self.lower, self.upper, strict=True):
            if v - r < lo or v + r > hi:
                return False
        for blo, bhi in self.boxes:
            if all(v + r > lo and v - r < hi for v, lo, hi in zip(point, blo, bhi, strict=True)):
                return False
        return True

    def whole_moves(self, start: Sequence[float], deltas: np.ndarray) -> np.ndarray:
        """For each row of ``deltas`` (``(K, n)``), whether ``fraction(start, delta) >= 1`` (the whole move is free).

        The same arithmetic as :meth:`fraction`, vectorised over the moves and the boxes (one
        call for a lattice node's neighbours instead of ``K`` slab tests in Python).
        """
        s = np.asarray(start, dtype=np.float64)
        d = np.asarray(deltas, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.where(d > 0, (self._upper - s) / d, np.where(d < 0, (self._lower - s) / d, np.inf))
            free = np.maximum(np.min(limit, axis=1), 0.0) >= 1.0
            if not self.boxes or not free.any():
                return free
            lo, hi = self._boxes_lower, self._boxes_upper  # (B, 1, n)
            moving = d[None, :, :] != 0.0
            t0, t1 = (lo - s) / d[None], (hi - s) / d[None]
            near, far = np.minimum(t0, t1), np.maximum(t0, t1)
            in_slab = (lo < s) & (s < hi)  # axes that do not move must already lie inside the slab
            parallel_ok = np.all(moving | in_slab, axis=2)  # (B, K)
            enter = np.max(np.where(moving, near, -np.inf), axis=2)
            leave = np.min(np.where(moving, far, np.inf), axis=2)
            contact = parallel_ok & (enter < leave) & (leave > 0.0) & (enter < 1.0)
        return free & ~np.any(contact, axis=0)

    def move(self, start: Sequence[float], delta: Sequence[float]) -> tuple[float, ...]:
        """Where a straight move of ``delta`` from ``start`` ends: at the first contact, or at its end."""
        t = self.fraction(start, delta)
        if t >= 1.0:
            return tuple(float(s) + float(d) for s, d in zip(start, delta, strict=True))
        return tuple(float(s) + t * float(d) for s, d in zip(start, delta, strict=True))


def unit_moves(dimension: int) -> np.ndarray:
    """The ``3^n - 1`` offsets of a lattice node's neighbours, ``(3^n - 1, n)`` ints, in a fixed order."""
    return np.array([m for m in itertools.product((-1, 0, 1), repeat=dimension) if any(m)], dtype=np.int64)


class LatticeProblem:
    """The lattice search problem of the module docstring (a ``wtp_planner.SearchProblem``).

    Args:
        world: the obstacles and the free region.
        anchor: ``(n,)`` position of node ``(0, ..., 0)``, the planning start.
        spacing: lattice spacing (the step bound per axis).
        goal: ``(n,)`` goal point; ``goal_radius``: radius of the goal region.
        euclidean_goal: the goal region is a Euclidean ball (default: a Chebyshev ball).

    Actions are the displacements ``spacing * offset`` as tuples of floats.
    """

    def __init__(
        self,
        world: BoxWorld,
        anchor: Sequence[float] | np.ndarray,
        spacing: float,
        goal: Sequence[float] | np.ndarray,
        goal_radius: float,
        euclidean_goal: bool = False,
    ) -> None:
        self.world = world
        self.anchor = np.asarray(anchor, dtype=np.float64)
        self.spacing = float(spacing)
        self.goal = np.asarray(goal, dtype=np.float64)
        self.goal_radius = float(goal_radius)
        self.euclidean_goal = bool(euclidean_goal)
        self.moves = unit_moves(len(self.anchor))
        self._anchor = tuple(float(v) for v in self.anchor)
        self._goal = tuple(float(v) for v in self.goal)
        self._actions = [tuple(float(v) * self.spacing for v in m) for m in self.moves]
        self._deltas = np.array(self._actions, dtype=np.float64)
        self._reach = float(np.max(np.abs(self._deltas))) if len(self._deltas) else 0.0
        self._offsets = [tuple(int(v) for v in m) for m in self.moves]
        self.blocked: set[tuple[tuple[int, ...], tuple[int, ...]]] = set()
        """Moves removed from the search as ``(node, offset)`` (:meth:`block`)."""
        self.blocked_nodes: set[tuple[int, ...]] = set()
        """Nodes removed from the search: two moves into each were blocked (:meth:`block`)."""
        self._failures: dict[tuple[int, ...], int] = {}

    def block(self, moves: Sequence[Sequence[float]], index: int) -> bool:
        """Remove the ``index``-th of ``moves`` (a path from the anchor) from the node it starts at; False if already removed.

        The second blocked move into the same node removes the node itself: what cannot be
        executed is usually the configuration at the node (an arm link in a box), not the way
        in, and blocking the node's 26 ways in one at a time would take as many searches.
        """
        dimension = len(self.anchor)
        offsets = np.rint(np.asarray(moves[: index + 1], dtype=np.float64).reshape(-1, dimension) / self.spacing)
        node = tuple(int(v) for v in offsets[:index].sum(axis=0))
        offset = tuple(int(v) for v in offsets[index])
        target = tuple(n + o for n, o in zip(node, offset, strict=True))
        if (node, offset) in self.blocked or target in self.blocked_nodes:
            return False
        self.blocked.add((node, offset))
        self._failures[target] = self._failures.get(target, 0) + 1
        if self._failures[target] >= 2:
            self.blocked_nodes.add(target)
        return True

    def position(self, node: tuple[int, ...]) -> tuple[float, ...]:
        """The position of a node (computed from the anchor, not by summing moves)."""
        return tuple(a + self.spacing * i for a, i in zip(self._anchor, node, strict=True))

    def successors(self, node: tuple[int, ...]) -> list[tuple[tuple[float, ...], tuple[int, ...]]]:
        here = self.position(node)
        children = [tuple(c) for c in (np.asarray(node) + self.moves).tolist()]
        if self.world.clear_around(here, self._reach):  # far from every face: all moves are whole
            found = list(zip(self._actions, children, strict=True))
        else:
            free = self.world.whole_moves(here, self._deltas).tolist()
            found = [(a, c) for a, c, ok in zip(self._actions, children, free, strict=True) if ok]
        if self.blocked:
            found = [
                (a, c)
                for a, c in found
                if c not in self.blocked_nodes
                and (node, tuple(x - n for x, n in zip(c, node, strict=True))) not in self.blocked
            ]
        return found

    def chebyshev(self, node: tuple[int, ...]) -> float:
        return max(abs(p - g) for p, g in zip(self.position(node), self._goal, strict=True))

    def is_goal(self, node: tuple[int, ...]) -> bool:
        if self.euclidean_goal:
            distance = math.dist(self.position(node), self._goal)
        else:
            distance = self.chebyshev(node)
        return distance <= self.goal_radius - EPSILON

    def heuristic(self, node: tuple[int, ...]) -> float:
        return steps_to_goal(self.chebyshev(node) - self.goal_radius, self.spacing)


def steps_to_goal(excess: float, spacing: float) -> float:
    """``ceil(max(0, Chebyshev distance - goal radius) / spacing)``: the free-space step count."""
    return float(math.ceil(excess / spacing - EPSILON)) if excess > 0 else 0.0


def shortest_path(lattice: LatticeProblem, limit: int) -> list[tuple[float, ...]] | None:
    """Breadth-first from the anchor: the moves of a shortest path to the goal, if it has at most ``limit`` steps.

    Independent of the planner (task generators use it to keep solvable tasks; ties between
    shortest paths go to the first generated move).
    """
    start: tuple[int, ...] = tuple(0 for _ in lattice.anchor)
    if lattice.is_goal(start):
        return []
    parent: dict[tuple[int, ...], tuple[tuple[int, ...], tuple[float, ...]] | None] = {start: None}
    frontier: deque[tuple[int, ...]] = deque([start])
    for _ in range(limit):
        following: deque[tuple[int, ...]] = deque()
        for node in frontier:
            for action, child in lattice.successors(node):
                if child in parent:
                    continue
                parent[child] = (node, action)
                if lattice.is_goal(child):
                    return _moves_to(parent, child)
                following.append(child)
        frontier = following
    return None


def _moves_to(parent: dict, node: tuple[int, ...]) -> list[tuple[float, ...]]:
    moves: list[tuple[float, ...]] = []
    while parent[node] is not None:
        node, action = parent[node]
        moves.append(action)
    return moves[::-1]
