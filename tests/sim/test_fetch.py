"""Fetch: inverse kinematics against an independent solver, the step rule, the lattice and every executed plan.

The generic env checks (gym API, determinism, the planning model against the env's own step,
the wire format) run for Fetch through ``tests/sim/test_registry.py``.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from mujoco import minimize

from wtp_planner import PlanStatus, plan, plan_from
from wtp_sim import make_env
from wtp_sim.arm_model import ARM_BODIES, START_Q, Box
from wtp_sim.fetch import GOAL_RADIUS, GRIPPER_MARGIN_XY, GRIPPER_MARGIN_Z, STEP, WORKSPACE, FetchEnv, lattice_world
from wtp_sim.lattice import BoxWorld, LatticeProblem

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import fetch_rescue  # noqa: E402  (the independent contact check)

PATH_TOLERANCE = 1e-5
"""Stated tolerance (rad) for "same target, same joint solution, whatever the path"."""


@pytest.fixture(scope="module")
def env() -> FetchEnv:
    fetch = make_env("fetch")
    assert isinstance(fetch, FetchEnv)
    yield fetch
    fetch.close()


def oracle_reaches(env: FetchEnv, target: np.ndarray) -> bool:
    """``mujoco.minimize.least_squares`` (no posture term, joint limits as bounds) reaches ``target`` within 1e-6 m."""
    arm = env.arm
    data = mujoco.MjData(arm.model)
    data.qpos[:] = arm.data.qpos

    def residual(x: np.ndarray) -> np.ndarray:
        columns = np.atleast_2d(x.T).T
        out = np.empty((3, columns.shape[1]))
        for i in range(columns.shape[1]):
            data.qpos[arm.qadr] = columns[:, i]
            mujoco.mj_kinematics(arm.model, data)
            out[:, i] = data.site_xpos[arm.grip_id] - target
        return out

    x, _ = minimize.least_squares(
        np.asarray(START_Q), residual, bounds=(arm.q_low, arm.q_high), verbose=minimize.Verbosity.SILENT
    )
    return float(np.linalg.norm(residual(x)[:, 0])) < 1e-6


def workspace_targets(rng: np.random.Generator, count: int) -> list[np.ndarray]:
    (x0, y0, z0), (x1, y1, z1) = WORKSPACE
    return [np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(z0 + 0.01, 0.75)]) for _ in range(count)]


def test_ik_reaches_every_pose_the_independent_solver_reaches_within_1mm(env):
    arm = env.arm
    targets = workspace_targets(np.random.default_rng(0), 40)
    for target in targets:
        assert oracle_reaches(env, target), target
        q, error, ok = arm.ik(START_Q, target, bounded=False)
        assert ok and error <= 1e-3, (target, error)
        assert float(np.linalg.norm(arm.grip(q) - target)) <= 1e-3
        assert arm.within_limits(q)


def test_ik_reports_an_unreachable_target_instead_of_crashing(env):
    q, error, ok = env.arm.ik(START_Q, (3.0, 0.75, 0.5), bounded=False)
    assert not ok and error > 1.0 and env.arm.within_limits(q)


def test_same_target_same_joints_whatever_the_path(env):
    """Chained 5 cm steps along different routes end in the configuration of a direct solve."""
    arm = env.arm
    start = arm.grip(START_Q)
    rng = np.random.default_rng(1)
    for _ in range(6):
        goal = start + rng.uniform(-0.15, 0.15, 3) * np.array([1, 1, 0.6])
        direct, _, ok = arm.ik(START_Q, goal, bounded=False)
        assert ok
        for _ in range(3):  # a random lattice walk that ends at the goal
            q, position = np.asarray(START_Q), start.copy()
            waypoints = [start + rng.uniform(-0.1, 0.1, 3) * np.array([1, 1, 0.5]) for _ in range(2)] + [goal]
            for waypoint in waypoints:
                while np.max(np.abs(waypoint - position)) > 1e-12:
                    position = position + np.clip(waypoint - position, -STEP, STEP)
                    q, _, ok = arm.ik(q, position)
                    assert ok
            assert np.max(np.abs(q - direct)) <= PATH_TOLERANCE


def test_a_loop_of_chained_steps_returns_to_the_start_configuration(env):
    arm = env.arm
    start = arm.grip(START_Q)
    q = np.asarray(START_Q)
    for i in range(1, 201):
        angle = 2 * math.pi * i / 200
        q, _, ok = arm.ik(q, start + 0.05 * np.array([math.cos(angle) - 1, math.sin(angle), 0.0]))
        assert ok
    assert np.max(np.abs(q - np.asarray(START_Q))) <= PATH_TOLERANCE


def test_a_step_into_an_obstacle_is_rejected_and_costs_time(env):
    """Driving the gripper down into the first box: the step that would enter it leaves the arm where it was."""
    arm = env.arm
    for task in range(len(env.tasks)):
        env.reset(seed=0, options={"task": task})
        box = env.tasks[task].boxes[0]
        q = np.asarray(env.state)
        above = np.array([box.x, box.y, box.top + 0.10])
        path_ok = True
        for _ in range(20):  # approach a point above the box through the lattice planner's own IK
            target = arm.grip(q) + np.clip(above - arm.grip(q), -STEP, STEP)
            q_next, _, ok = arm.ik(q, target)
            if not ok or arm.sweep_collides(q, q_next):
                path_ok = False
                break
            q = q_next
        if not path_ok:
            continue
        env._q = tuple(float(v) for v in q)
        for _ in range(6):  # straight down into the box
            before = env.state
            target = arm.grip(before) - np.array([0.0, 0.0, STEP])
            q_down, _, ok = arm.ik(before, target)
            assert ok
            _, reward, _, _, _ = env.step(
                tuple(np.clip(q_down - np.asarray(before), env.action_space.low, env.action_space.high))
            )
            assert reward == -1.0
            if env.state == before:
                assert env.rejected_steps >= 1 and arm.contacts(before) == []
                return
        pytest.fail(f"task {task}: the gripper went down through its box without a rejected step")
    pytest.fail("no task let the gripper reach a point above its first box")


def test_corner_actions_move_the_grip_at_most_the_cap_per_axis(env):
    env.reset(seed=0, options={"task": 0})
    rng = np.random.default_rng(3)
    arm = env.arm
    for _ in range(60):
        before = arm.grip(env.state)
        corner = np.where(rng.random(7) < 0.5, env.action_space.low, env.action_space.high)
        env.step(corner)
        moved = np.abs(arm.grip(env.state) - before)
        assert np.max(moved) <= STEP + 2e-3, moved


def test_no_lattice_move_passes_through_an_inflated_box(env):
    """Dense sampling along every move of plans from many states, independent of the slab test."""
    rng = np.random.default_rng(4)
    for task in range(len(env.tasks)):
        env.reset(seed=task, options={"task": task})
        boxes = [
            (
                np.array([b.x - b.half[0] - GRIPPER_MARGIN_XY, b.y - b.half[1] - GRIPPER_MARGIN_XY, -1.0]),
                np.array(
                    [b.x + b.half[0] + GRIPPER_MARGIN_XY, b.y + b.half[1] + GRIPPER_MARGIN_XY, b.top + GRIPPER_MARGIN_Z]
                ),
            )
            for b in env.tasks[task].boxes
        ]
        for _ in range(3):
            problem = env.planning_problem(task, 0, env.state)
            lattice = problem.problem
            result = plan(lattice, problem.start, 15)
            node = np.zeros(3)
            for move in result.actions:
                start = np.asarray(lattice.position(tuple(int(v) for v in node)))
                for t in np.linspace(0.0, 1.0, 101):
                    point = start + t * np.asarray(move)
                    for lo, hi in boxes:
                        inside = np.all(point > lo + 1e-9) and np.all(point < hi - 1e-9)
                        starts_inside = np.all(start > lo) and np.all(start < hi)
                        assert not inside or starts_inside, (task, point)
                node = node + np.rint(np.asarray(move) / STEP)
            env.step(env.random_action() if rng.random() < 0.5 else (0.0,) * 7)


def test_in_free_space_the_planner_returns_the_straight_line_lattice_optimum():
    world = BoxWorld(WORKSPACE[0], WORKSPACE[1], np.zeros((0, 3)), np.zeros((0, 3)))
    rng = np.random.default_rng(5)
    for _ in range(20):
        start, goal = (
            np.array([rng.uniform(1.15, 1.45), rng.uniform(0.5, 1.0), rng.uniform(0.45, 0.75)]) for _ in range(2)
        )
        lattice = LatticeProblem(world, start, STEP, goal, GOAL_RADIUS, euclidean_goal=True)
        result = plan(lattice, (0, 0, 0), 1000)
        assert result.status is PlanStatus.GOAL
        # independent optimum: breadth-first over the free lattice
        frontier, seen, depth = [(0, 0, 0)], {(0, 0, 0)}, 0
        while not any(lattice.is_goal(n) for n in frontier):
            frontier = [c for n in frontier for _, c in lattice.successors(n) if c not in seen and not seen.add(c)]
            depth += 1
        assert len(result.actions) == depth
        chebyshev_steps = math.ceil((np.max(np.abs(goal - start)) - GOAL_RADIUS) / STEP - 1e-9)
        assert depth <= max(chebyshev_steps, 0) + 1  # the Euclidean ball is entered within one step of the cube


def test_every_executed_plan_keeps_every_arm_link_out_of_everything(env):
    """All 20 tasks, always-short/medium/long from the start: MuJoCo's full pipeline (mj_forward) finds no contact."""
    arm = env.arm
    data = mujoco.MjData(arm.model)
    data.qpos[:] = arm.data.qpos
    for task in range(len(env.tasks)):
        full = plan_from(env, task, 0, tuple(START_Q), 10_000)
        assert full.status is PlanStatus.GOAL, (task, full.status)
        for horizon in env.plan_horizons:
            env.reset(seed=0, options={"task": task})
            done, plans = False, 0
            while not done and plans < 20:
                result = plan_from(env, task, 0, env.state, horizon)
                plans += 1
                assert result.actions, (task, horizon, result.status)
                for action in result.actions:
                    before = env.state
                    _, _, terminated, truncated, _ = env.step(action)
                    assert env.state != before, "a planned step was rejected"
                    data.qpos[arm.qadr] = env.state
                    mujoco.mj_forward(arm.model, data)
                    penetrating = [c for c in data.contact[: data.ncon] if c.dist < 0.0]
                    assert not penetrating, (task, horizon, [(c.geom1, c.geom2, c.dist) for c in penetrating])
                    done = terminated or truncated
                    if done:
                        break
            assert env.is_success(), (task, horizon)


def test_bad_joint_actions_and_states_are_refused_with_the_reason(env):
    env.reset(seed=0, options={"task": 0})
    before = env.state
    for bad in ([math.nan] * 7, [0.0] * 6, [math.inf] + [0.0] * 6):
        with pytest.raises(ValueError, match="7 finite numbers"):
            env.step(bad)
        assert env.state == before
    beyond = list(START_Q)
    beyond[1] = 2.5  # shoulder_lift's range is [-1.221, 1.518]
    with pytest.raises(ValueError, match="outside the joint limits"):
        env.decode_state_vector([0.0, 0.0, *beyond])


def test_an_unreachable_lattice_target_blocks_the_plan_instead_of_crashing(env):
    """A lattice that leads far beyond the arm's reach: the mapping stops and the plan says blocked."""
    task = 0
    env.reset(seed=0, options={"task": task})
    arm = env.arm
    anchor = arm.grip(env.state)
    far = BoxWorld((0.0, -1.0, 0.43), (3.0, 2.5, 0.8), np.zeros((0, 3)), np.zeros((0, 3)))
    lattice = LatticeProblem(far, anchor, STEP, (2.8, 0.75, 0.5), GOAL_RADIUS, True)
    result = plan(lattice, (0, 0, 0), 40)
    problem = env.planning_problem(task, 0, env.state)
    mapped = problem.to_env_actions
    assert mapped is not None
    from wtp_sim.arm_plans import joint_actions

    actions = joint_actions(arm, lattice, env.state, result.actions)
    assert 0 < len(actions) < len(result.actions)


def test_images_are_rendered_only_when_an_observation_is_asked_for(env, monkeypatch):
    env.reset(seed=0, options={"task": 1})
    calls = []
    render = env.arm.render
    monkeypatch.setattr(env.arm, "render", lambda q: calls.append(q) or render(q))
    for _ in range(5):
        env.advance(env.random_action())
    assert calls == []
    observation = env.observation()
    again = env.observation()
    assert len(calls) == 1
    assert set(observation) == {"front", "side"}
    for name in ("front", "side"):
        image = observation[name]
        assert image.shape == (3, 64, 64) and image.dtype == np.float32
        assert np.array_equal(image, again[name])
        assert np.all(np.rint(image * 255) / 255 == image)  # multiples of 1/255: exact on the wire
    assert not np.array_equal(observation["front"], observation["side"])


def test_the_gym_bridge_renders_a_start_state_only_when_its_reactive_memo_misses(env, monkeypatch):
    """Episodes of a task start alike: the second start of task 1 is a memo hit and renders nothing
    (resetting with ``reset`` rendered it again, the env's one-image cache holding task 2's by then)."""
    import torch

    from wtp_meta.mdp import MetaEnv
    from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for

    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(env.observation_shapes(), env.action_space)))
    meta = MetaEnv(env, ensemble, cache_reactive=True)
    calls = []
    render = type(env.arm).render
    monkeypatch.setattr(type(env.arm), "render", lambda arm, q: calls.append(q) or render(arm, q))
    for task in (1, 2):
        meta.reset(seed=0, options={"task": task})
    assert len(calls) == 2
    meta.reset(seed=0, options={"task": 1})
    assert len(calls) == 2


def test_the_workspace_world_widens_for_an_anchor_outside_and_drops_a_box_only_when_on_or_in_it():
    env_tasks = FetchEnv.generate_tasks(np.random.default_rng(9), 1)
    box = env_tasks[0].boxes[0]
    inside = (box.x, box.y, box.top)
    world = lattice_world(env_tasks[0].boxes, inside)
    assert world.is_free(inside)
    outside = (1.6, 0.75, 0.5)
    assert lattice_world(env_tasks[0].boxes, outside).is_free(outside)


def test_an_anchor_in_a_margin_shrinks_that_margin_and_keeps_the_box():
    box = Box(1.30, 0.75, (0.05, 0.02, 0.08))
    anchor = (1.30, 0.75 + 0.02 + 0.03, 0.50)  # 3 cm beside the box's face, inside the 7 cm margin
    world = lattice_world([box], anchor)
    assert world.is_free(anchor)
    assert not world.is_free((1.30, 0.75, 0.50))  # the box itself still blocks
    assert world.fraction(anchor, (0.0, -0.05, 0.0)) < 1.0  # a move into it stops at its (shrunk) surface
    far = lattice_world([box], (1.30, 0.95, 0.50))
    assert not far.is_free((1.30, 0.75 + 0.02 + 0.06, 0.50))  # the full margin where the anchor is outside it


def test_a_step_whose_ends_are_free_but_whose_middle_crosses_a_thin_box_is_rejected(env):
    arm = env.arm
    q0 = np.asarray(START_Q)
    grip = arm.grip(q0)
    q1, _, ok = arm.ik(q0, grip + np.array([0.0, 0.05, 0.0]))
    assert ok
    middle = arm.grip(0.5 * (q0 + q1))
    wall = Box(float(middle[0]), float(middle[1]), (0.10, 0.002, 0.5 * (float(grip[2]) + 0.02 - 0.40)))
    arm.set_task([wall], (1.3, 0.75, 0.5))
    try:
        checker = fetch_rescue.Independent(env)
        checker.copy_obstacles(arm.model)
        assert not checker.step_contacts(q0, q1, 0), "both ends must be free"
        assert checker.step_contacts(q0, q1, 200), "the middle of the step must cross the wall"
        assert arm.sweep_collides(q0, q1)
    finally:
        env._loaded_task = -1  # the next use reloads a task's own boxes


def test_remembered_step_answers_are_the_rule_s_and_belong_to_the_boxes_they_were_found_with(env):
    """``FetchArm.step`` memoises its answers (a plan executes the steps its conversion checked): a
    remembered answer equals a fresh one, and a step found free without a box is rejected once the box
    is there (the memo is keyed on the loaded boxes)."""
    arm = env.arm
    q0 = np.asarray(START_Q)
    grip = arm.grip(q0)
    q1, _, ok = arm.ik(q0, grip + np.array([0.0, 0.05, 0.0]))
    assert ok
    delta = q1 - q0
    middle = arm.grip(0.5 * (q0 + q1))
    wall = Box(float(middle[0]), float(middle[1]), (0.10, 0.002, 0.5 * (float(grip[2]) + 0.02 - 0.40)))
    try:
        arm.set_task([], (1.3, 0.75, 0.5))
        free = arm.step(q0, delta)
        assert free == arm.step(q0, delta) and not free[1]
        arm._answers.clear()
        assert arm.step(q0, delta) == free  # computed again: the same answer
        arm.set_task([wall], (1.3, 0.75, 0.5))
        assert arm.step(q0, delta) == (tuple(float(v) for v in q0), True)
        arm.set_task([], (1.3, 0.75, 0.5))
        assert arm.step(q0, delta) == free
    finally:
        env._loaded_task = -1


def test_arm_links_that_touch_each_other_count_as_a_collision(env):
    """Found by MuJoCo's pairwise distance (not the collision bitmasks the env sets)."""
    arm, model = env.arm, env.arm.model
    arm_geoms = [g for g in range(model.ngeom) if model.body(int(model.geom_bodyid[g])).name in ARM_BODIES]
    gripper = [g for g in arm_geoms if "gripper" in model.body(int(model.geom_bodyid[g])).name]
    shoulder = [g for g in arm_geoms if "shoulder" in model.body(int(model.geom_bodyid[g])).name]
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(5_000):
        q = rng.uniform(arm.q_low, arm.q_high)
        arm.set_q(q)
        gap = min(mujoco.mj_geomDistance(model, arm.data, a, b, 0.05, None) for a in gripper for b in shoulder)
        if gap < -1e-3:
            assert arm.collides(q)
            hits += 1
            if hits == 5:
                return
    pytest.fail(f"only {hits} self-touching configurations in 5000 random draws")


def test_fetch_renders_headless_without_mujoco_gl_set():
    """``python -m training reproduce --envs fetch`` in a plain shell: the package picks EGL itself.

    MUJOCO_GL is read when mujoco is first imported; an import order that loads mujoco before
    ``wtp_sim.arm_model`` sets it crashed the first render (``an OpenGL platform library has not
    been loaded``). conftest sets it for this process, so the check runs in a fresh interpreter.
    """
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    code = "from wtp_sim import make_env; o, _ = make_env('fetch').reset(seed=0); print(sorted(o))"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "front" in done.stdout
