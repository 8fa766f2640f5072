"""Cartesian lattice plans as joint actions of the Fetch arm: chained bounded IK through the arm's own step rule.

What :mod:`wtp_sim.fetch`'s planning problem converts a found plan with, and its task generator
checks a path with (the spec's "Planning").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from wtp_sim.arm import FetchArm, Vector
from wtp_sim.lattice import LatticeProblem

IK_MODES = ((True, False), (False, False), (True, True))
"""``(pull, avoid)`` of the inverse kinematics a planned step tries, in order (:meth:`FetchArm.ik`): pulled
towards the rest posture, smallest motion, and pushed away from nearby obstacles (for postures the
reactive policy leaves next to a box). The task generator checks its paths with the first two only
(:data:`GENERATOR_IK_MODES`), so the task set stayed what it was."""
GENERATOR_IK_MODES = IK_MODES[:2]


def joint_actions(
    arm: FetchArm,
    lattice: LatticeProblem,
    state: Vector,
    moves: tuple[Any, ...],
    modes: Sequence[tuple[bool, bool]] = IK_MODES,
) -> tuple[tuple[float, ...], ...]:
    """Cartesian lattice moves as joint actions: chained bounded IK through the env's step rule (:mod:`wtp_sim.fetch`).

    Each point is tried with the IK solutions of ``modes`` in order (:data:`IK_MODES`: pulled,
    smallest motion, pushed away from obstacles; off the rest manifold the pulled one may not fit
    in one action, or may swing a link into something). Stops before the first lattice point none
    reaches within one action without an arm link hitting something (the planner then forbids that move and searches again).
    Each step's conversion is remembered by the arm (:func:`_joint_step`), so the searches of one
    repaired plan, and the plans of every horizon from one state, convert a shared prefix once.
    """
    q = np.asarray(state, dtype=np.float64)
    node = np.zeros(3, dtype=np.int64)
    actions: list[tuple[float, ...]] = []
    for move in moves:
        node = node + np.rint(np.asarray(move) / lattice.spacing).astype(np.int64)
        step = _joint_step(arm, q, lattice.position(tuple(int(v) for v in node)), modes)
        if step is None:
            break
        actions.append(tuple(float(v) for v in step[0]))
        q = step[1]
    return tuple(actions)


def _joint_step(
    arm: FetchArm, q: np.ndarray, target: Vector, modes: Sequence[tuple[bool, bool]] = IK_MODES
) -> tuple[np.ndarray, np.ndarray] | None:
    """The action and configuration of one step that puts the grip site at ``target``, or None (:func:`joint_actions`).

    Remembered by the arm (:meth:`FetchArm.remembered`): the plans of every horizon from one state,
    and every later plan through the same configuration, convert a shared step once.
    """
    start = np.asarray(q, dtype=np.float64)
    point = np.asarray(target, dtype=np.float64)
    key = ("joint step", start.tobytes(), point.tobytes(), tuple(modes))
    return arm.remembered(key, lambda: _solve_joint_step(arm, start, point, modes))


def _solve_joint_step(
    arm: FetchArm, q: np.ndarray, target: np.ndarray, modes: Sequence[tuple[bool, bool]]
) -> tuple[np.ndarray, np.ndarray] | None:
    for pull, avoid in modes:
        q_target, _, ok = arm.ik(q, target, pull=pull, avoid=avoid)
        if not ok:
            continue
        delta = np.clip(q_target - q, -arm.action_bound, arm.action_bound)
        q_next, rejected = arm.step(q, delta)
        if not rejected:
            q_after = np.asarray(q_next)
            delta.setflags(write=False)
            q_after.setflags(write=False)
            return delta, q_after
    return None
