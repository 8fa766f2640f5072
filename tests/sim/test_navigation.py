"""Navigation: the arena's geometry, the action disc, the true-scale image, the lattice planner against
dense sampling and free-space optima."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wtp_planner import PlanStatus, plan, plan_from
from wtp_sim import EnvConfig, make_env
from wtp_sim.lattice import BoxWorld, LatticeProblem, steps_to_goal
from wtp_sim.navigation import IMAGE
from wtp_sim.navigation_arena import AGENT_RADIUS, GOAL_RADIUS, MAX_DISTANCE, STEP, within_reach


def inside_anything(world: BoxWorld, point: np.ndarray) -> bool:
    """Independent of the slab test: a point strictly inside an obstacle or outside the free region."""
    if np.any(point < np.asarray(world.lower) - 1e-12) or np.any(point > np.asarray(world.upper) + 1e-12):
        return True
    return any(np.all((np.asarray(lo) + 1e-12 < point) & (point < np.asarray(hi) - 1e-12)) for lo, hi in world.boxes)


def segment_is_clear(world: BoxWorld, start, delta, samples: int = 200) -> bool:
    points = np.asarray(start)[None] + np.linspace(0.0, 1.0, samples)[:, None] * np.asarray(delta)[None]
    return not any(inside_anything(world, p) for p in points)


def test_no_planned_move_passes_through_an_obstacle():
    env = make_env("navigation")
    rng = np.random.default_rng(0)
    checked = 0
    for task in range(len(env.tasks)):
        env.reset(seed=task, options={"task": task})
        world = env._worlds[task]
        for _ in range(3):
            for horizon in (5, 15, 10_000):
                result = plan_from(env, task, 0, env.state, horizon)
                position = np.asarray(env.state)
                for action in result.actions:
                    assert segment_is_clear(world, position, action), (task, position, action)
                    position = position + np.asarray(action)
                    checked += 1
            for _ in range(int(rng.integers(1, 6))):
                env.step(env.random_action())
    assert checked > 500


def test_the_slab_test_agrees_with_dense_sampling():
    env = make_env("navigation")
    world = env._worlds[3]
    rng = np.random.default_rng(1)
    for _ in range(3000):
        start = rng.uniform(0, 1, 2)
        if not world.is_free(start):
            continue
        delta = rng.uniform(-0.2, 0.2, 2)
        t = world.fraction(start, delta)
        assert segment_is_clear(world, start, t * delta, samples=100)
        if t < 1.0:  # just beyond the contact the segment is blocked (or leaves the arena)
            beyond = start + min(1.0, t + 0.02) * delta
            assert inside_anything(world, beyond) or not segment_is_clear(
                world, start, (min(1.0, t + 0.02)) * delta, 400
            )


def test_a_move_into_an_obstacle_stops_on_its_inflated_face_and_may_slide_along_it():
    env = make_env("navigation")
    env.reset(seed=0, options={"task": 0})
    x0, y0, x1, y1 = env.tasks[0].boxes[0]
    face = x0 - AGENT_RADIUS
    world = env._worlds[0]
    y = (y0 + y1) / 2
    start = (face - 0.01, y)
    if not world.is_free(start):
        pytest.skip("another obstacle overlaps this face")
    end = world.move(start, (STEP, 0.0))
    assert end[0] == pytest.approx(face, abs=1e-12) and end[1] == y
    slide = world.move(end, (0.0, STEP / 2))
    assert slide[0] == end[0] and slide[1] == pytest.approx(y + STEP / 2)


def test_in_free_space_the_planner_returns_the_straight_line_lattice_optimum():
    world = BoxWorld((0.0, 0.0), (1.0, 1.0), np.zeros((0, 2)), np.zeros((0, 2)))
    rng = np.random.default_rng(2)
    for _ in range(30):
        start, goal = rng.uniform(0.05, 0.95, 2), rng.uniform(0.05, 0.95, 2)
        lattice = LatticeProblem(world, start, STEP, goal, GOAL_RADIUS)
        optimum = steps_to_goal(float(np.max(np.abs(start - goal))) - GOAL_RADIUS, STEP)
        result = plan(lattice, (0, 0), horizon=200)
        assert result.reaches_goal and len(result.actions) == optimum
        end = start + np.sum(result.actions, axis=0)
        assert np.max(np.abs(end - goal)) <= GOAL_RADIUS


def test_an_unreachable_goal_gives_a_failed_plan_not_a_crash():
    walls = np.array([[0.4, 0.4, 0.45, 0.6], [0.55, 0.4, 0.6, 0.6], [0.4, 0.4, 0.6, 0.45], [0.4, 0.55, 0.6, 0.6]])
    world = BoxWorld((0.0, 0.0), (1.0, 1.0), walls[:, :2], walls[:, 2:])  # a closed box around (0.5, 0.5)
    lattice = LatticeProblem(world, (0.1, 0.1), STEP, (0.5, 0.5), 0.01)
    result = plan(lattice, (0, 0), horizon=10_000, max_expansions=5_000)
    assert not result.reaches_goal and result.status in (PlanStatus.PARTIAL, PlanStatus.BUDGET)


def test_noise_is_gaussian_with_variance_epsilon_on_the_normalised_action():
    env = make_env("navigation", EnvConfig(noise=0.01))  # standard deviation 0.1 x the reach: rarely shortened
    env.reset(seed=4, options={"task": 0})
    deviations = []
    for _ in range(400):
        _, _, terminated, truncated, info = env.step((0.0, 0.0))
        deviations.append(info["executed_action"])
        if terminated or truncated:
            env.reset(options={"task": 0})
    assert np.std(np.asarray(deviations)) == pytest.approx(0.1 * MAX_DISTANCE, rel=0.15)


def free_space_start(env, task: int, margin: float) -> tuple[float, float]:
    """A position of ``task`` from which every move of length ``margin`` is free."""
    world = env._worlds[task]
    rng = np.random.default_rng(task)
    while True:
        point = tuple(float(v) for v in rng.uniform(0.1, 0.9, 2))
        if world.clear_around(point, margin):
            return point


def test_a_diagonal_action_moves_no_further_than_the_maximum_distance():
    env = make_env("navigation")
    env.reset(seed=0, options={"task": 1})
    for action in [(MAX_DISTANCE, MAX_DISTANCE), (-1.0, 1.0), (1.0, 0.5), (0.0, -5.0), (0.02, 0.03)]:
        env._position = free_space_start(env, 1, MAX_DISTANCE)
        before = np.asarray(env.state)
        _, _, _, _, info = env.step(action)
        moved = np.asarray(env.state) - before
        assert np.hypot(*info["executed_action"]) <= MAX_DISTANCE  # exactly, in floats
        assert np.hypot(*moved) <= MAX_DISTANCE + 1e-15
        assert np.hypot(*moved) == pytest.approx(min(MAX_DISTANCE, float(np.hypot(*action))))
        along = np.asarray(action) / np.hypot(*action)  # shortened along its direction, not clipped per axis
        assert moved / np.hypot(*moved) == pytest.approx(along)
    diagonal = np.asarray(env.validate_action((1.0, 1.0)))
    assert diagonal == pytest.approx([MAX_DISTANCE / math.sqrt(2)] * 2)  # the lattice's diagonal: STEP per axis
    assert diagonal == pytest.approx([STEP, STEP])


def test_every_lattice_move_is_one_action_and_shortening_is_a_fixed_point():
    env = make_env("navigation")
    env.reset(seed=0, options={"task": 0})
    lattice = env.planning_problem(0, 0, free_space_start(env, 0, MAX_DISTANCE)).problem
    moves = [action for action, _ in lattice.successors((0, 0))]
    assert len(moves) == 8 and all(env.validate_action(m) == m for m in moves)
    assert max(np.hypot(*m) for m in moves) == MAX_DISTANCE
    rng = np.random.default_rng(3)
    for _ in range(2000):
        shortened = within_reach(rng.normal(size=2) * rng.uniform(0.01, 10.0))
        assert math.hypot(*shortened) <= MAX_DISTANCE and within_reach(np.asarray(shortened)) == shortened
    samples = np.array([env.random_action() for _ in range(4000)])
    radii = np.hypot(samples[:, 0], samples[:, 1])
    assert radii.max() <= MAX_DISTANCE
    assert np.mean(radii**2) == pytest.approx(MAX_DISTANCE**2 / 2, rel=0.05)  # uniform over the disc


def pixel_coverage_by_sampling(inside, size: int = IMAGE, per_pixel: int = 64) -> np.ndarray:
    """Independent of the exact formulas: the share of a per_pixel x per_pixel grid of points in each pixel."""
    offsets = (np.arange(per_pixel) + 0.5) / per_pixel
    fine = (np.arange(size)[:, None] + offsets[None, :]).reshape(-1) / size
    xs, ys = np.meshgrid(fine, fine, indexing="xy")
    return inside(xs, ys).reshape(size, per_pixel, size, per_pixel).mean(axis=(1, 3))


def test_the_drawn_agent_has_its_true_size():
    env = make_env("navigation")
    area = math.pi * (AGENT_RADIUS * IMAGE) ** 2  # 0.72 pixels
    rng = np.random.default_rng(5)
    checked = 0
    while checked < 40:
        task = int(rng.integers(len(env.tasks)))
        state = tuple(float(v) for v in rng.uniform(0.0, 1.0, 2))
        if not env._worlds[task].is_free(state):
            continue
        agent = env.observation_for(task, 0, state)[1]
        lit = agent > 0
        assert agent.sum() == pytest.approx(area, abs=lit.sum() * 0.5 / 255)
        assert lit.sum() <= 4 and agent[int(state[1] * IMAGE), int(state[0] * IMAGE)] == agent.max()
        rows, columns = np.nonzero(lit)
        weights = agent[lit] / agent.sum()
        centroid = (np.sum(weights * (columns + 0.5)), np.sum(weights * (rows + 0.5)))
        assert np.hypot(centroid[0] - state[0] * IMAGE, centroid[1] - state[1] * IMAGE) < 0.5
        sampled = pixel_coverage_by_sampling(lambda x, y, c=state: (x - c[0]) ** 2 + (y - c[1]) ** 2 <= AGENT_RADIUS**2)
        assert np.abs(agent - sampled).max() <= 0.5 / 255 + 0.01
        checked += 1


def test_obstacles_and_goal_are_drawn_at_true_scale_and_an_agent_touching_a_wall_overlaps_nothing():
    env = make_env("navigation")
    task = env.tasks[0]
    obs, _ = env.reset(seed=0, options={"task": 0})
    obstacles, _, goal = obs
    box_area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in task.boxes) * IMAGE**2
    assert obstacles.sum() == pytest.approx(box_area, abs=0.2)
    assert goal.sum() == pytest.approx((2 * GOAL_RADIUS * IMAGE) ** 2, abs=0.05)
    touching = 0
    for x0, y0, x1, y1 in task.boxes:
        sampled = pixel_coverage_by_sampling(
            lambda x, y, b=(x0, y0, x1, y1): (b[0] < x) & (x < b[2]) & (b[1] < y) & (y < b[3])
        )
        touched = sampled > 0
        assert np.abs(obstacles[touched] - sampled[touched]).max() <= 0.5 / 255 + 0.02
        face = (x0 - AGENT_RADIUS, (y0 + y1) / 2)  # the agent touching the box's left face
        if env._worlds[0].is_free(face):
            image = env.observation_for(0, 0, face)
            assert image[1].sum() > 0.7 and (image[0] + image[1] <= 1.0 + 1.0 / 255).all()
            touching += 1
    assert touching > 0


def test_observation_shows_obstacles_agent_and_goal():
    env = make_env("navigation")
    obs, _ = env.reset(seed=0, options={"task": 2})
    obstacles, agent, goal = obs
    assert obstacles.sum() > 10 and 0.7 <= agent.sum() <= 0.75 and goal.sum() >= 1
    x, y = env.state
    assert agent[int(y * 32), int(x * 32)] == agent.max() > 0  # row = y, column = x
    levels = np.rint(obs * 255).astype(np.float32) / np.float32(255)
    assert np.array_equal(levels, obs)  # multiples of 1/255: the 8-bit image messages carry it exactly
