"""The Fetch arm, driven kinematically: forward and inverse kinematics, the step rule, collision checks, images.

The model and its constants are :mod:`wtp_sim.arm_model`'s (FetchReach's, edited in code). The arm
is driven *kinematically*: ``qpos`` written, ``mj_kinematics`` run, ``mj_step`` never called.

Pitfalls
--------
* ``mj_kinematics`` does not place cameras and lights: :meth:`FetchArm.render` calls
  ``mj_comPos`` and ``mj_camlight`` first.
* EGL teardown in ``Renderer.__del__`` at interpreter exit raises; :meth:`FetchArm.close` frees it.
"""

from __future__ import annotations

import atexit
import math
import weakref
from collections.abc import Callable, Hashable, Sequence
from typing import TypeVar

from wtp_sim import arm_model  # noqa: F401  (first: it sets MUJOCO_GL before mujoco loads)

# isort: split
import mujoco
import numpy as np

from wtp_sim.arm_model import (
    ARM_JOINTS,
    CAMERAS,
    FIXED_QPOS,
    PARKED,
    ROLL_RANGE,
    START_Q,
    SWEEP_MARGIN,
    TABLE_TOP_Z,
    Box,
    Vector,
    build_spec,
    reach_bounds,
)

__all__ = ["START_Q", "TABLE_TOP_Z", "Box", "FetchArm", "Vector"]

IK_DAMPING = 0.02
"""Damped least squares damping (m)."""
IK_ITERATIONS = 40
IK_TOLERANCE = 1e-3
"""An IK solve is ``ok`` when the final position error is at most this (m)."""
IK_MAX_JOINT_STEP = 0.2
"""Largest joint change of one IK iteration (rad)."""
IK_AVOID_STEP = 1.0
"""Largest joint change per IK iteration of :meth:`FetchArm.avoidance`'s push away from obstacles (rad)."""
SWEEP_FLOOR = 0.001
"""Smallest advance of the swept check (m of motion of any arm point), where the clearance is below it."""
ANSWERS_KEPT = 100_000
"""Answers :meth:`FetchArm.remembered` keeps per arm (all dropped when full: a bound on memory, not an LRU)."""

T = TypeVar("T")


_OPEN_ARMS: weakref.WeakSet[FetchArm] = weakref.WeakSet()
_EXIT_HOOK = False


def _close_renderers() -> None:
    """Free every renderer before the interpreter tears EGL down (its ``__del__`` would raise)."""
    for arm in list(_OPEN_ARMS):
        arm.close()


def _track(arm: FetchArm) -> None:
    """Remember an arm with a renderer; the exit hook is registered after MuJoCo's EGL module (so it runs first)."""
    global _EXIT_HOOK
    _OPEN_ARMS.add(arm)
    if not _EXIT_HOOK:
        atexit.register(_close_renderers)
        _EXIT_HOOK = True


class FetchArm:
    """Kinematic access to the edited model: forward and inverse kinematics, the step rule, collisions, images.

    Args:
        max_boxes: obstacle slots (the most boxes a task has).
        image_size: side of the square camera images (px).
        action_bound: ``(7,)`` largest joint change of one step (rad); it also bounds each IK step.
        grip_step: largest grip-site displacement of one step per Cartesian axis (m).

    Every method that takes ``q`` leaves the shared ``MjData`` at that configuration.
    """

    def __init__(self, max_boxes: int, image_size: int, action_bound: Sequence[float], grip_step: float) -> None:
        self.model = build_spec(max_boxes, image_size).compile()
        self.data = mujoco.MjData(self.model)
        model = self.model
        joints = [model.joint(name).id for name in ARM_JOINTS]
        self.qadr = model.jnt_qposadr[joints].copy()
        self.dadr = model.jnt_dofadr[joints].copy()
        low, high = model.jnt_range[joints, 0].copy(), model.jnt_range[joints, 1].copy()
        unlimited = model.jnt_limited[joints] == 0
        low[unlimited], high[unlimited] = ROLL_RANGE
        self.q_low, self.q_high = low, high
        self.action_bound = np.asarray(action_bound, dtype=np.float64)
        self.grip_step = float(grip_step)
        self.rest_q = np.asarray(START_Q, dtype=np.float64)
        self.grip_id = model.site("robot0:grip").id
        self.goal_id = model.site("goal").id
        self.slots = [model.body(f"obstacle{i}").id for i in range(max_boxes)]
        self._box_geoms = np.asarray([model.body_geomadr[body] for body in self.slots])
        self.camera_ids = {c.name: model.camera(f"wtp_{c.name}").id for c in CAMERAS}
        self.image_size = int(image_size)
        for name, value in FIXED_QPOS.items():
            self.data.qpos[model.joint(name).qposadr[0]] = value
        self.reach = reach_bounds(model, joints)
        self._jacobian = np.zeros((3, model.nv))
        self._point_jacobian = np.zeros((3, model.nv))
        self._renderer: mujoco.Renderer | None = None
        self._boxes: tuple[Box, ...] = ()
        self._answers: dict[Hashable, object] = {}
        self.set_q(self.rest_q)

    # -- task -----------------------------------------------------------------------------

    def set_task(self, boxes: Sequence[Box], goal: Vector) -> None:
        """Put the task's boxes into the slots (unused slots parked and hidden) and the goal marker."""
        model = self.model
        if len(boxes) > len(self.slots):
            raise ValueError(f"{len(boxes)} boxes but the arm model has {len(self.slots)} slots")
        for k, body in enumerate(self.slots):
            active = k < len(boxes)
            half = np.asarray(boxes[k].half if active else (0.01, 0.01, 0.01), dtype=np.float64)
            geom = model.body_geomadr[body]
            model.body_pos[body] = boxes[k].centre if active else PARKED
            model.geom_size[geom] = half
            model.geom_rbound[geom] = float(np.linalg.norm(half))
            model.geom_aabb[geom] = model.bvh_aabb[model.body_bvhadr[body]] = np.concatenate([np.zeros(3), half])
            model.geom_group[geom] = 0 if active else 3
        model.site_pos[self.goal_id] = goal
        self._boxes = tuple(boxes)

    def remembered(self, key: Hashable, compute: Callable[[], T]) -> T:
        """``compute()``, memoised on ``key`` and the loaded boxes: for pure functions of the arm's configuration.

        A Fetch meta-step repeats the same arm computations many times: a memoised plan is
        executed again through the step rule each time the option is chosen from its state, a
        reactive action from a state the memo knows is the same action, and the plans of the three
        horizons from one state convert the same first moves. Each is a pure function of the
        boxes, the configuration and its arguments, so an answer given once is the answer
        (``tests/sim/test_fetch.py`` holds a remembered step to a fresh one, and to the boxes it was
        found with). The answer must be immutable (tuples, read-only arrays): it is shared by every
        later caller.
        """
        full_key = (self._boxes, key)
        if full_key in self._answers:
            return self._answers[full_key]  # type: ignore[return-value]
        answer = compute()
        if len(self._answers) >= ANSWERS_KEPT:
            self._answers.clear()
        self._answers[full_key] = answer
        return answer

    # -- kinematics -----------------------------------------------------------------------

    def set_q(self, q: Vector) -> None:
        """Write the arm configuration and run forward kinematics."""
        self.data.qpos[self.qadr] = q
        mujoco.mj_kinematics(self.model, self.data)

    def grip(self, q: Vector) -> np.ndarray:
        """Grip-site position ``(3,)`` at ``q``."""
        self.set_q(q)
        return self.data.site_xpos[self.grip_id].copy()

    def within_limits(self, q: Vector) -> bool:
        values = np.asarray(q, dtype=np.float64)
        return bool(np.all(values >= self.q_low - 1e-12) and np.all(values <= self.q_high + 1e-12))

    def ik(
        self, q: Vector, target: Vector, bounded: bool = True, pull: bool = True, avoid: bool = False
    ) -> tuple[np.ndarray, float, bool]:
        """A configuration that puts the grip site at ``target``, starting from ``q``.

        Damped least squares on ``mj_jacSite`` (the 7 arm columns, damping :data:`IK_DAMPING`)
        plus a pull toward :attr:`rest_q` through the exact null-space projector, iterated until
        the error is below 1e-5 m and the null-space motion below 1e-6 rad: the answer then
        depends on the target, not on ``q`` (path independence; the tests hold it to 1e-5 rad).
        Joint limits by an active set: a joint whose step would cross a limit is put on it and
        frozen for the iteration while the others are re-solved. With ``bounded`` the limits
        also include ``q +- action_bound``, so that the answer is one env step away: from a
        posture off the rest manifold (after reactive steps) the pull then brings the arm back
        over several steps instead of in one jump; on the manifold it changes nothing. Without
        ``pull`` the null-space term is off (the smallest-motion solution; for a step whose pulled
        solution does not fit in the bound). With ``avoid`` the null-space term is instead
        :meth:`avoidance` (links pushed away from what is near them) plus the pull, run for all
        :data:`IK_ITERATIONS`: a posture that reaches the target with its links further from
        obstacles, for a step that neither other solution makes without a link hitting something
        (next to a box, after reactive steps left the elbow or wrist leaning towards it).

        Returns:
            ``(q_new, error_m, ok)``; ``ok`` when the error is at most :data:`IK_TOLERANCE`
            (otherwise the target is out of reach: ``q_new`` is the closest configuration found).
        """
        model, data = self.model, self.data
        q0 = np.clip(np.asarray(q, dtype=np.float64), self.q_low, self.q_high)
        low, high = self.q_low, self.q_high
        if bounded:
            low, high = np.maximum(low, q0 - self.action_bound), np.minimum(high, q0 + self.action_bound)
        goal = np.asarray(target, dtype=np.float64)
        eye7, eye3, lam2 = np.eye(7), np.eye(3), IK_DAMPING**2
        current = q0.copy()
        error = math.inf
        for iteration in range(IK_ITERATIONS + 1):
            data.qpos[self.qadr] = current
            mujoco.mj_kinematics(model, data)
            e = goal - data.site_xpos[self.grip_id]
            error = float(np.linalg.norm(e))
            if iteration == IK_ITERATIONS:
                break
            mujoco.mj_comPos(model, data)
            away = self.avoidance() if avoid else 0.0
            mujoco.mj_jacSite(model, data, self._jacobian, None, self.grip_id)
            jac0 = self._jacobian[:, self.dadr]
            free, fixed = np.ones(7, dtype=bool), np.zeros(7)
            null = np.zeros(7)
            step = np.zeros(7)
            for _ in range(4):
                jac = jac0 * free
                jjt = jac @ jac.T
                dq = jac.T @ np.linalg.solve(jjt + lam2 * eye3, e - jac0 @ fixed)
                pinv = jac.T @ np.linalg.inv(jjt + 1e-12 * eye3)
                wanted = (self.rest_q - current) + away
                null = (eye7 - pinv @ jac) @ (free * wanted) if pull or avoid else np.zeros(7)
                step = dq + null + fixed
                scale = float(np.max(np.abs(step))) / IK_MAX_JOINT_STEP
                if scale > 1.0:
                    step = step / scale
                below, above = current + step < low, current + step > high
                if not (below | above).any():
                    break
                fixed[below], fixed[above] = (low - current)[below], (high - current)[above]
                free &= ~(below | above)
            if not avoid and error < 1e-5 and float(np.max(np.abs(null))) < 1e-6:
                break
            current = np.clip(current + step, low, high)
        return current, error, error <= IK_TOLERANCE

    def avoidance(self) -> np.ndarray:
        """A joint direction ``(7,)`` that moves the arm's links away from what is within :data:`SWEEP_MARGIN` of them.

        At the configuration of the last forward kinematics (``mj_comPos`` done): for each
        contact MuJoCo reports within the arm geoms' margin, the transposed point Jacobian of each
        moving geom's body at the contact point times the unit normal pointing away from the other
        geom, weighted by how deep into the margin the pair is (1 at touching, 0 at the margin),
        scaled to at most :data:`IK_AVOID_STEP` rad per joint. Zero where nothing is near.
        """
        model, data = self.model, self.data
        mujoco.mj_collision(model, data)
        direction = np.zeros(7)
        for contact in data.contact[: data.ncon]:
            depth = (SWEEP_MARGIN - float(contact.dist)) / SWEEP_MARGIN
            if depth <= 0.0:
                continue
            normal = np.asarray(contact.frame[:3])  # from geom1 towards geom2
            for geom, sign in ((contact.geom1, -1.0), (contact.geom2, 1.0)):
                if not self.reach[geom].any():  # a static geom (box, table, robot body)
                    continue
                mujoco.mj_jac(model, data, self._point_jacobian, None, contact.pos, model.geom_bodyid[geom])
                direction += depth * sign * (self._point_jacobian[:, self.dadr].T @ normal)
        largest = float(np.max(np.abs(direction)))
        return direction * (IK_AVOID_STEP / largest) if largest > IK_AVOID_STEP else direction

    # -- the step rule ----------------------------------------------------------------------

    def capped(self, q: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """``q + delta`` within the joint limits, scaled down so that the grip moves at most ``grip_step`` per axis.

        A step whose grip displacement exceeds the cap (plus 0.1 mm, so that exact lattice steps
        with their IK error pass unchanged) is scaled along its own direction by secant steps
        (at most 4 forward-kinematics calls); it then moves the grip at most about ``grip_step``.
        """
        q_new = np.clip(q + delta, self.q_low, self.q_high)
        start = self.grip(q)
        scale = 1.0
        for _ in range(4):
            moved = float(np.max(np.abs(self.grip(q_new) - start)))
            if moved <= self.grip_step + 1e-4:
                break
            scale *= self.grip_step / moved
            q_new = np.clip(q + scale * delta, self.q_low, self.q_high)
        return q_new

    def collides(self, q: Vector) -> bool:
        """Whether an arm link (gripper and fingers included) penetrates an obstacle, the table, the robot body or another link."""
        return self.clearance(q) < 0.0

    def clearance(self, q: Vector, boxes_only: bool = False) -> float:
        """The smallest distance between an arm link and anything it may hit (``boxes_only``: a box), capped at :data:`SWEEP_MARGIN` (m; < 0: penetration)."""
        self.set_q(q)
        mujoco.mj_collision(self.model, self.data)
        count = self.data.ncon
        distances = self.data.contact.dist[:count]
        if boxes_only:
            distances = distances[np.isin(self.data.contact.geom[:count], self._box_geoms).any(axis=1)]
        return min(SWEEP_MARGIN, float(np.min(distances, initial=SWEEP_MARGIN)))

    def sweep_collides(self, q: np.ndarray, q_new: np.ndarray) -> bool:
        """Whether an arm link hits anything on the joint-space segment from ``q`` to ``q_new`` (end included).

        Conservative advancement: :attr:`reach` bounds, per geom and joint, how far a point of the
        geom moves per radian of the joint, so over the whole segment geom ``g`` moves at most
        ``m_g = reach[g] . |q_new - q|``. From a checked configuration, a pair at distance ``c``
        (or any pair, at least :data:`SWEEP_MARGIN` apart) cannot touch before the segment has
        advanced ``c / (m_a + m_b)`` of its length; the check advances by the smallest such step
        over all pairs (a pair closer than :data:`SWEEP_FLOOR` counts as that far: between two
        checks it may then come closer by the floor at most) and checks again. A negative
        distance rejects the step. In free space a step takes a few checks; next to an obstacle,
        about one per millimetre of the nearest link's motion.
        """
        start = np.asarray(q, dtype=np.float64)
        delta = np.asarray(q_new, dtype=np.float64) - start
        motion = self.reach @ np.abs(delta)  # (ngeom,): 0 for static geoms
        fastest = float(motion.max())
        if fastest <= 0.0:
            return self.collides(start)
        data = self.data
        t = 0.0
        while True:
            self.set_q(start + t * delta)
            mujoco.mj_collision(self.model, data)
            advance = SWEEP_MARGIN / fastest
            count = data.ncon
            if count:
                distance = data.contact.dist[:count]
                if float(distance.min()) < 0.0:
                    return True
                pairs = data.contact.geom[:count]
                speed = motion[pairs[:, 0]] + motion[pairs[:, 1]]
                moving = speed > 0.0
                if moving.any():
                    advance = min(advance, float(np.min(np.maximum(distance[moving], SWEEP_FLOOR) / speed[moving])))
            if t >= 1.0:
                return False
            t = min(1.0, t + advance)

    def step(self, q: Vector, delta: Vector) -> tuple[tuple[float, ...], bool]:
        """The env's step rule: the configuration after the joint change ``delta`` (already within the bound).

        ``capped`` first; a step that would put an arm link into anything along the way is
        rejected and the arm stays where it is (the step still costs its time). Returns the new
        configuration and whether the step was rejected. An answer given before is given again
        (:meth:`remembered`) without touching ``MjData``.
        """
        start = np.asarray(q, dtype=np.float64)
        change = np.asarray(delta, dtype=np.float64)

        def rule() -> tuple[tuple[float, ...], bool]:
            q_new = self.capped(start, change)
            if self.sweep_collides(start, q_new):
                return tuple(float(v) for v in start), True
            return tuple(float(v) for v in q_new), False

        return self.remembered(("step", start.tobytes(), change.tobytes()), rule)

    def contacts(self, q: Vector) -> list[tuple[str, str, float]]:
        """Penetrating contacts at ``q`` as ``(geom, geom, distance)``: an arm geom and what it hits (diagnostics, tests)."""
        self.set_q(q)
        mujoco.mj_collision(self.model, self.data)
        out = []
        for contact in self.data.contact[: self.data.ncon]:
            if contact.dist < 0.0:
                out.append(
                    (self.model.geom(contact.geom1).name, self.model.geom(contact.geom2).name, float(contact.dist))
                )
        return out

    # -- images -------------------------------------------------------------------------------

    def render(self, q: Vector) -> dict[str, np.ndarray]:
        """One ``(3, H, W)`` uint8 image per camera at ``q`` (the renderer is created on first use)."""
        self.set_q(q)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
            _track(self)
        images = {}
        for name, camera in self.camera_ids.items():
            self._renderer.update_scene(self.data, camera=camera)
            images[name] = np.ascontiguousarray(self._renderer.render().transpose(2, 0, 1))
        return images

    def project(self, camera: str, point: Vector) -> tuple[float, float]:
        """Pixel coordinates ``(x right, y down)`` of a world point in ``camera``'s image (pinhole model)."""
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        cid = self.camera_ids[camera]
        position = self.data.cam_xpos[cid]
        rotation = self.data.cam_xmat[cid].reshape(3, 3)  # columns: camera x (right), y (up), z (backward)
        local = rotation.T @ (np.asarray(point, dtype=np.float64) - position)
        focal = (self.image_size / 2) / math.tan(math.radians(float(self.model.cam_fovy[cid])) / 2)
        depth = max(-float(local[2]), 1e-9)
        return (
            self.image_size / 2 + focal * float(local[0]) / depth,
            self.image_size / 2 - focal * float(local[1]) / depth,
        )

    def close(self) -> None:
        """Free the GL context (before interpreter exit: EGL teardown in ``__del__`` raises)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
