"""The Navigation arena: its geometry (the agent's disc and reach, the obstacles as a box world) and its drawing.

Drawing is at true scale: each pixel holds the fraction of its area an object covers
(:mod:`wtp_sim.navigation`'s spec, "Observation").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wtp_sim.interface.records import Action
from wtp_sim.lattice import BoxWorld

STEP = 0.025
"""Lattice spacing of the planner."""
MAX_DISTANCE = math.hypot(STEP, STEP)
"""Longest displacement of one action: the lattice's diagonal move (the lattice's moves are one action each)."""
AGENT_RADIUS = 0.015
GOAL_RADIUS = 0.03

Position = tuple[float, float]


@dataclass(frozen=True)
class NavigationTask:
    """One arena: obstacles as (x0, y0, x1, y1) boxes, the start and the goal point."""

    boxes: tuple[tuple[float, float, float, float], ...]
    start: Position
    goal: Position
    path_length: int
    """Shortest lattice path from the start to the goal (steps)."""


def lattice_world(boxes: Sequence[tuple[float, float, float, float]]) -> BoxWorld:
    lower = np.array([[b[0], b[1]] for b in boxes]) - AGENT_RADIUS
    upper = np.array([[b[2], b[3]] for b in boxes]) + AGENT_RADIUS
    return BoxWorld((AGENT_RADIUS, AGENT_RADIUS), (1 - AGENT_RADIUS, 1 - AGENT_RADIUS), lower, upper)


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


# -- drawing at true scale: the fraction of each pixel an object covers ----------------------------


def _interval_coverage(lo: float, hi: float, size: int) -> np.ndarray:
    """The fraction of each of ``size`` equal cells of [0, 1] that ``[lo, hi]`` covers."""
    edges = np.arange(size + 1) / size
    return np.clip(np.minimum(hi, edges[1:]) - np.maximum(lo, edges[:-1]), 0.0, None) * size


def box_coverage(lower: Position, upper: Position, size: int) -> np.ndarray:
    """``(size, size)``: the fraction of each pixel (row = y, column = x) inside the box."""
    return np.outer(_interval_coverage(lower[1], upper[1], size), _interval_coverage(lower[0], upper[0], size))


def static_coverage(task: NavigationTask, size: int) -> np.ndarray:
    """``(3, size, size)`` coverages of the obstacles (channel 0) and the goal square (2); channel 1 empty."""
    channels = np.zeros((3, size, size))
    for x0, y0, x1, y1 in task.boxes:
        channels[0] += box_coverage((x0, y0), (x1, y1), size)
    np.minimum(channels[0], 1.0, out=channels[0])  # boxes are BOX_CLEARANCE apart: none share a pixel anyway
    gx, gy = task.goal
    channels[2] = box_coverage((gx - GOAL_RADIUS, gy - GOAL_RADIUS), (gx + GOAL_RADIUS, gy + GOAL_RADIUS), size)
    return channels


def disc_coverage(centre: Position, radius: float, size: int) -> np.ndarray:
    """``(size, size)``: the exact fraction of each pixel (row = y, column = x) inside the disc."""
    coverage = np.zeros((size, size))
    row, column, block = disc_block(centre, radius, size)
    coverage[row : row + block.shape[0], column : column + block.shape[1]] = block
    return coverage


def disc_block(centre: Position, radius: float, size: int) -> tuple[int, int, np.ndarray]:
    """The pixels the disc's bounding square meets: ``(first row, first column, coverages)``.

    In pixel units around the centre, the area of the disc inside a pixel ``[x0, x1] x [y0, y1]`` is
    ``K(y1, x1) - K(y1, x0) - K(y0, x1) + K(y0, x0)``, with ``K(c, x)`` the area left of ``x`` and
    below ``c`` less a term in ``x`` only (which cancels in that sum). That area is the integral
    from ``-r`` to ``x`` of ``clip(c, -h(t), h(t)) + h(t)`` (the part of the chord at abscissa
    ``t`` below ``c``), ``h(t) = sqrt(r^2 - t^2)``; leaving out the ``h(t)`` term, the integrand
    is ``c`` where ``|t| <= w = sqrt(r^2 - c^2)`` and ``sign(c) h(t)`` elsewhere, which
    :func:`_h_integral` integrates. Plain Python with the terms of one row or column edge computed
    once: the agent's block has at most 2 x 2 pixels, too few for numpy to pay off.
    """
    cx, cy, r = centre[0] * size, centre[1] * size, radius * size
    c0, c1 = max(math.floor(cx - r), 0), min(math.floor(cx + r), size - 1)
    r0, r1 = max(math.floor(cy - r), 0), min(math.floor(cy + r), size - 1)
    half = _h_integral(r, r)
    columns = [(x, _h_integral(min(max(x, -r), r), r)) for x in (c - cx for c in range(c0, c1 + 2))]
    corner = []
    for c in (row - cy for row in range(r0, r1 + 2)):
        w = math.sqrt(max(r * r - c * c, 0.0))
        outside = half - _h_integral(w, r)
        edge = []
        for x, h_u in columns:
            v = min(max(x, -w), w)
            edge.append(c * (v + w) + math.copysign(h_u - _h_integral(v, r) + outside, c) if c != 0.0 else 0.0)
        corner.append(edge)
    block = [
        [min(max(a[j + 1] - a[j] - b[j + 1] + b[j], 0.0), 1.0) for j in range(len(columns) - 1)]
        for b, a in zip(corner[:-1], corner[1:], strict=True)
    ]
    return r0, c0, np.array(block, dtype=np.float64).reshape(r1 - r0 + 1, c1 - c0 + 1)


def _h_integral(t: float, r: float) -> float:
    """An antiderivative of ``h(t) = sqrt(r^2 - t^2)`` for ``|t| <= r`` (odd in ``t``)."""
    return 0.5 * (t * math.sqrt(max(r * r - t * t, 0.0)) + r * r * math.asin(min(max(t / r, -1.0), 1.0)))


def quantised(coverage: np.ndarray) -> np.ndarray:
    """Coverages in [0, 1] as ``float32`` multiples of 1/255 (what an 8-bit image message carries exactly)."""
    return _LEVELS[np.rint(np.clip(coverage, 0.0, 1.0) * 255.0).astype(np.intp)]


_LEVELS = np.arange(256, dtype=np.float32) / np.float32(255.0)
"""The 256 values of an 8-bit channel as the image messages decode them."""


def rgb_image(channels: np.ndarray) -> np.ndarray:
    """Colour image of (obstacles, agent, goal) coverages, each colour laid over the background in proportion."""
    rgb = np.full((*channels.shape[1:], 3), 245.0)
    for index, colour in ((2, (40, 170, 60)), (0, (90, 90, 90)), (1, (40, 90, 220))):
        share = np.clip(channels[index], 0.0, 1.0)[..., None]
        rgb = rgb * (1.0 - share) + np.asarray(colour, dtype=np.float64) * share
    return np.rint(rgb).astype(np.uint8)


def too_close(boxes: Sequence[tuple[float, float, float, float]], gap: float) -> bool:
    """Whether any two boxes are closer than ``gap`` (or overlap)."""
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            dx = max(b[0] - a[2], a[0] - b[2], 0.0)
            dy = max(b[1] - a[3], a[1] - b[3], 0.0)
            if max(dx, dy) < gap:
                return True
    return False
