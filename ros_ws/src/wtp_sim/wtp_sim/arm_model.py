"""The Fetch arm's MuJoCo model: FetchReach's shipped model, edited in code, and its constants.

Gymnasium-Robotics is used only to *locate* its shipped FetchReach model
(``gymnasium_robotics/envs/assets/fetch/reach.xml``; ``importlib.util.find_spec`` finds it without
importing the package, which would register every env and print warnings). The model is edited
in code with ``mujoco.MjSpec``; no XML or mesh is copied into the repository. The kinematics, the
step rule and the images live in :mod:`wtp_sim.arm`.

Units: metres, radians, the world frame of ``reach.xml`` (z up, table top at z = 0.40).
A joint configuration ``q`` is ``(7,)`` float64 in the order of :data:`ARM_JOINTS`.

Model edits (:func:`build_spec`)
--------------------------------
* The mocap weld is deactivated and the mocap body's geoms hidden (group 3); the stock red
  ``target0`` site is removed. No actuator is added: the arm is driven *kinematically* (``qpos``
  written, ``mj_kinematics`` run, ``mj_step`` never called). The planner's world model is then
  exact (no servo tracking error, nothing settling, no dependence on solver warm starts) and a
  step is far cheaper than FetchReach's 20 physics substeps (docs/fetch.md). What this gives up
  is contact dynamics, which the task does not need: obstacles are to be avoided, not pushed, and
  the env rejects any step that would put an arm link into something (:meth:`wtp_sim.arm.FetchArm.step`).
* Collision bitmasks: arm geoms (shoulder_pan ... wrist_roll links, gripper, fingers) have
  ``contype 3, conaffinity 2``; static geoms (obstacles, table, the robot's base/torso/head)
  ``contype 0, conaffinity 1``; the floor neither. MuJoCo then generates arm-vs-static pairs and
  arm-vs-arm pairs (self-collision; bodies joined by a joint are excluded by MuJoCo's parent
  filter, and no two arm links touch in the rest posture), never static-vs-static.
* Arm geoms carry a collision margin of :data:`SWEEP_MARGIN`: ``mj_collision`` then also reports
  pairs closer than that, with their distance, which the swept-step check uses as the clearance
  (:meth:`wtp_sim.arm.FetchArm.sweep_collides`). A contact counts as a collision only at a negative distance.
* ``max_boxes`` obstacle slots, one static body with one box geom each, moved and resized in
  place per task (:meth:`wtp_sim.arm.FetchArm.set_task`): one compiled model and one renderer (0.2 s to
  create) serve every task. Moving a slot also updates ``geom_rbound``, ``geom_aabb`` and the
  body's BVH node, which MuJoCo computes at compile time (without that, contacts are silently
  missed).
* A goal marker (a visual-only magenta sphere site) and two fixed cameras, ``front`` (front-right,
  elevated) and ``side`` (left side, elevated), 125 degrees apart in azimuth so that the arm never
  hides the gripper and the goal in both. Offscreen rendering without multisampling
  (``offsamples = 0``: about half the cost; the images are still good enough for the network,
  docs/fetch.md), buffer size = the image size.

Pitfalls
--------
* ``model.qpos0`` is the kinematic reference of hinge and slide joints: the start posture goes
  into ``data.qpos``, never into ``qpos0``.
* ``MUJOCO_GL`` must be set before ``mujoco`` is imported; this module defaults it to ``egl``
  (headless).
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)  # "no OpenGL_accelerate": not a problem

import mujoco  # noqa: E402  (after MUJOCO_GL)
import numpy as np  # noqa: E402

_ARM_LINKS = (
    "shoulder_pan",
    "shoulder_lift",
    "upperarm_roll",
    "elbow_flex",
    "forearm_roll",
    "wrist_flex",
    "wrist_roll",
)
ARM_JOINTS: tuple[str, ...] = tuple(f"robot0:{link}_joint" for link in _ARM_LINKS)
"""The 7 arm joints, in state order."""

ROLL_RANGE = (-math.pi, math.pi)
"""Valid range of the three unlimited roll joints (rad): covers every posture the IK uses and keeps states bounded."""

START_Q = (0.0100, -0.8256, -0.0036, 1.4439, 0.0031, 0.9532, 0.0055)
"""Start (and IK rest) posture, rad: FetchReach-v4's arm after ``reset()``, rounded to 1e-4.
The grip site is then at about (1.342, 0.749, 0.535) with the gripper pointing down."""

FIXED_QPOS = {
    "robot0:slide0": 0.405,
    "robot0:slide1": 0.48,
    "robot0:slide2": 0.0,
    "robot0:torso_lift_joint": 0.0013,
    "robot0:head_tilt_joint": 0.06,
}
"""Non-arm joints, frozen at FetchReach-v4's values after a reset (every other joint stays 0)."""

TABLE_TOP_Z = 0.40
GOAL_MARKER_RADIUS = 0.035
"""Radius of the drawn goal sphere (visual only): about 20 px per 64x64 view."""
OBSTACLE_RGBA = (0.85, 0.25, 0.10, 1.0)
GOAL_RGBA = (0.90, 0.00, 0.90, 1.0)
ARM_BODIES = frozenset(f"robot0:{b}_link" for b in (*_ARM_LINKS, "gripper", "r_gripper_finger", "l_gripper_finger"))
Vector = Sequence[float] | np.ndarray
"""A joint configuration or a point: a sequence of floats or a numpy array."""
PARKED = (0.0, 0.0, -5.0)
"""Where an unused obstacle slot waits (below the floor, hidden)."""

SWEEP_MARGIN = 0.05
"""Distance up to which ``mj_collision`` reports arm pairs (m): the largest clearance a swept check uses."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box obstacle standing on the table: footprint centre ``(x, y)``, half sizes ``(hx, hy, hz)``."""

    x: float
    y: float
    half: tuple[float, float, float]

    @property
    def centre(self) -> tuple[float, float, float]:
        return (self.x, self.y, TABLE_TOP_Z + self.half[2])

    @property
    def top(self) -> float:
        return TABLE_TOP_Z + 2 * self.half[2]


@dataclass(frozen=True)
class Camera:
    """A fixed world camera looking from ``pos`` at ``lookat`` with vertical field of view ``fovy`` (degrees)."""

    name: str
    pos: tuple[float, float, float]
    lookat: tuple[float, float, float]
    fovy: float


CAMERAS = (
    Camera("front", pos=(1.85, 0.20, 1.20), lookat=(1.30, 0.75, 0.50), fovy=46.0),
    Camera("side", pos=(1.45, 1.60, 1.25), lookat=(1.30, 0.75, 0.50), fovy=36.0),
)
"""The two views; each frames the workspace x 1.10-1.50, y 0.45-1.05, z 0.40-0.70."""


def reach_xml_path() -> Path:
    """The shipped ``fetch/reach.xml`` of gymnasium-robotics (found without importing the package)."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("gymnasium-robotics is not installed: the fetch env needs its FetchReach model")
    path = Path(next(iter(spec.submodule_search_locations))) / "envs" / "assets" / "fetch" / "reach.xml"
    if not path.is_file():
        raise FileNotFoundError(f"gymnasium-robotics has no FetchReach model at {path}")
    return path


def _look_at_quat(pos: Sequence[float], lookat: Sequence[float]) -> list[float]:
    """Camera orientation (w, x, y, z): MuJoCo cameras look along their -z axis with +y up."""
    forward = np.asarray(lookat, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, up, -forward]).ravel())
    return [float(v) for v in quat]


def build_spec(max_boxes: int, image_size: int, cameras: Sequence[Camera] = CAMERAS) -> mujoco.MjSpec:
    """The edited FetchReach spec (module docstring), with every obstacle slot parked."""
    spec = mujoco.MjSpec.from_file(str(reach_xml_path()))
    for equality in spec.equalities:
        equality.active = False
    for site in list(spec.sites):
        if site.name == "target0":
            spec.delete(site)
    for geom in spec.geoms:
        body = geom.parent.name
        if body == "robot0:mocap":
            geom.group = 3
            geom.contype = geom.conaffinity = 0
        elif body in ARM_BODIES:
            geom.contype, geom.conaffinity = 3, 2
            geom.margin = SWEEP_MARGIN
        elif body.startswith("robot0:") or body == "table0":
            geom.contype, geom.conaffinity = 0, 1
        else:  # the floor
            geom.contype = geom.conaffinity = 0
    for i in range(max_boxes):
        body = spec.worldbody.add_body(name=f"obstacle{i}", pos=list(PARKED))
        body.add_geom(
            name=f"obstacle{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.01, 0.01, 0.01],
            rgba=list(OBSTACLE_RGBA),
            contype=0,
            conaffinity=1,
            group=3,
        )
    spec.worldbody.add_site(
        name="goal",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[GOAL_MARKER_RADIUS, 0, 0],
        pos=[1.3, 0.75, 0.5],
        rgba=list(GOAL_RGBA),
    )
    for camera in cameras:
        spec.worldbody.add_camera(
            name=f"wtp_{camera.name}",
            pos=list(camera.pos),
            quat=_look_at_quat(camera.pos, camera.lookat),
            fovy=camera.fovy,
        )
    spec.visual.quality.offsamples = 0
    spec.visual.global_.offwidth = spec.visual.global_.offheight = image_size
    return spec


def reach_bounds(model: mujoco.MjModel, joints: Sequence[int]) -> np.ndarray:
    """``(ngeom, 7)``: an upper bound (m per rad) on how far a point of each arm geom moves per radian of each joint.

    Configuration independent (triangle inequality down the kinematic chain): the joint's anchor
    offset, the offsets of the bodies between the joint's body and the geom's body, the geom's
    offset in its body and its bounding radius. 0 for a joint that does not move the geom and for
    every static geom. A joint-space move ``dq`` then moves no point of geom ``g`` more than
    ``bounds[g] . |dq|``.
    """
    bounds = np.zeros((model.ngeom, len(joints)))
    for geom in range(model.ngeom):
        if model.body(int(model.geom_bodyid[geom])).name not in ARM_BODIES:
            continue
        extent = float(np.linalg.norm(model.geom_pos[geom])) + float(model.geom_rbound[geom])
        for k, joint in enumerate(joints):
            anchor = anchor_distance(model, joint, int(model.geom_bodyid[geom]))
            if anchor is not None:
                bounds[geom, k] = anchor + extent
    return bounds


def anchor_distance(model: mujoco.MjModel, joint: int, body: int) -> float | None:
    """An upper bound (m) on the distance from ``joint``'s anchor to ``body``'s origin, or None when the
    joint does not move the body: the anchor's offset plus the offsets of the bodies down the chain
    (triangle inequality; configuration independent)."""
    chain, b, parent = 0.0, body, int(model.jnt_bodyid[joint])
    while b not in (parent, 0):
        chain += float(np.linalg.norm(model.body_pos[b]))
        b = int(model.body_parentid[b])
    return float(np.linalg.norm(model.jnt_pos[joint])) + chain if b == parent else None
