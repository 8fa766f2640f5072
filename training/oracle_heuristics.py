"""Admissible lower bounds on the cost to the goal, for the oracle's A* over the option graph.

The oracle (:mod:`training.oracle`) searches world states; an option from a non-goal state costs
at least the world steps it executes (reactive: 1 step, cost 1; plan of horizon ``k``: cost
``alpha * k`` plus 1 per executed step, at least one step). So any sequence of options from
``s`` to the goal costs at least the number of world steps it runs, which is at least the number
of steps *any* action sequence needs from ``s``: ``h(s)`` = a lower bound on the latter is an
admissible A* heuristic, and ``g + h`` over the open list a certified lower bound on the optimal
cost. Each bound below is ``ceil((distance to the goal region) / (largest move of one step))``,
in the metric in which both are measured; every world step moves the measured point by at most
the stated amount (so ``n`` steps by at most ``n`` times it, triangle inequality), and the goal
region is entered only when the distance is at most the tolerance.

* Discrete envs (integer states): ``h = 0``, so the search is Dijkstra's algorithm, exactly the
  oracle's search before the heuristic existed (the same pops in the same order: the heap keys are
  ``g + 0.0 = g``).
* Navigation: success is Chebyshev distance at most ``GOAL_RADIUS`` from the goal point. An
  executed action is ``within_reach`` (Euclidean length at most ``MAX_DISTANCE``) and
  ``BoxWorld.move`` runs a fraction ``t <= 1`` of it, so a step moves the agent at most
  ``MAX_DISTANCE`` in Euclidean and hence in Chebyshev distance: ``h = ceil((d_inf -
  GOAL_RADIUS) / MAX_DISTANCE)``.
* Fetch: success is the grip site within ``GOAL_RADIUS`` (Euclidean) of the goal. A step changes
  joint ``j`` by at most ``ACTION_BOUND[j]`` (``transition`` clips the action to the box,
  ``FetchArm.capped`` only clips to the joint limits, which the state lies within, and scales
  down; a rejected step does not move). Along the joint-space segment the grip site's velocity is
  the sum of the joints' contributions, joint ``j`` moving it at most ``r_j`` per radian, ``r_j``
  the distance from the joint's anchor to the grip site bounded down the kinematic chain by the
  triangle inequality (:func:`grip_reach`, configuration independent, as
  ``wtp_sim.arm_model.reach_bounds`` is for geoms). So a step moves the grip site at most
  ``D = sum_j r_j * ACTION_BOUND[j]`` (0.91 m here): ``h = ceil((d_2 - GOAL_RADIUS) / D)``, which is
  1 for every non-goal state in the workspace. Weak, but the tighter cap of the step rule
  (``STEP`` per Cartesian axis) is not a guarantee: ``FetchArm.capped`` stops after 4 secant
  steps and does not check the last one, so a bound built on it could not be proven.

A tolerance of ``1e-9`` (in the distance's unit) is taken off each distance, so that float
rounding in ``state + delta`` can never make ``h`` overestimate.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Sequence
from typing import cast

import numpy as np

from wtp_sim import TaskEnv

Heuristic = Callable[[int, int, Hashable], float]
"""``h(task, variant, state)``: a lower bound on the world steps from ``state`` to the goal."""

ROUNDING = 1e-9
"""Taken off every distance before dividing (float rounding of a step's end point; far below a step)."""

SUPPORTED = ("navigation", "fetch")
"""The continuous envs with a heuristic (every env with integer states gets ``h = 0``)."""


def steps_lower_bound(env: TaskEnv) -> Heuristic:
    """The admissible heuristic of ``env`` (module docstring); ValueError for an env without one."""
    if env.integer_state:
        return _zero
    if env.config.dynamics != "static":
        raise ValueError(
            f"no admissible heuristic for {env.name} with dynamics {env.config.dynamics!r}: the oracle's A* "
            "knows the static worlds"
        )
    if env.name == "navigation":
        return _navigation(env)
    if env.name == "fetch":
        return _fetch(env)
    raise ValueError(
        f"no admissible heuristic for env {env.name!r}: the oracle's A* knows the integer-state envs and "
        f"{', '.join(SUPPORTED)}"
    )


def _zero(task: int, variant: int, state: Hashable) -> float:
    return 0.0


def _steps(distance: float, tolerance: float, largest_move: float) -> float:
    """``ceil((distance - tolerance) / largest_move)``, at least 0, never above the true count."""
    return float(max(0, math.ceil((distance - tolerance - ROUNDING) / largest_move)))


def _navigation(env: TaskEnv) -> Heuristic:
    from wtp_sim.navigation_arena import GOAL_RADIUS, MAX_DISTANCE

    goals = [task.goal for task in env.tasks]

    def h(task: int, variant: int, state: Hashable) -> float:
        x, y = cast(tuple[float, float], state)
        gx, gy = goals[task]
        return _steps(max(abs(x - gx), abs(y - gy)), GOAL_RADIUS, MAX_DISTANCE)

    return h


def largest_grip_move(arm) -> float:
    """Fetch: an upper bound (m, Euclidean) on how far one step of ``arm`` (a ``wtp_sim.arm.FetchArm``)
    moves the grip site (module docstring)."""
    from wtp_sim.arm_model import ARM_JOINTS
    from wtp_sim.fetch import ACTION_BOUND

    joints = [arm.model.joint(name).id for name in ARM_JOINTS]
    return float(np.dot(grip_reach(arm.model, joints, arm.grip_id), ACTION_BOUND))


def _fetch(env: TaskEnv) -> Heuristic:
    from wtp_sim.fetch import GOAL_RADIUS

    largest = largest_grip_move(env.arm)  # type: ignore[attr-defined]
    goals = [np.asarray(task.goal, dtype=np.float64) for task in env.tasks]

    def h(task: int, variant: int, state: Hashable) -> float:
        grip = env._use(task).grip(state)  # type: ignore[attr-defined]
        return _steps(float(np.linalg.norm(grip - goals[task])), GOAL_RADIUS, largest)

    return h


def grip_reach(model, joints: Sequence[int], site: int) -> np.ndarray:
    """``(len(joints),)``: an upper bound (m per rad) on how far ``site`` moves per radian of each joint.

    The distance from the joint's anchor to the site, bounded by the triangle inequality
    (``wtp_sim.arm_model.anchor_distance`` to the site's body, plus the site's offset in it; 0 for
    a joint that does not move the site).
    """
    from wtp_sim.arm_model import anchor_distance

    offset = float(np.linalg.norm(model.site_pos[site]))
    reach = np.zeros(len(joints))
    for k, joint in enumerate(joints):
        anchor = anchor_distance(model, joint, int(model.site_bodyid[site]))
        if anchor is not None:
            reach[k] = anchor + offset
    return reach
