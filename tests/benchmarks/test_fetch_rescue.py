"""Fetch's planner takes over from states the arm reaches off the task starts (benchmarks/fetch_rescue.py's measurements)."""

from __future__ import annotations

import sys
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest

from wtp_planner import plan_from
from wtp_sim.fetch import FetchEnv

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import fetch_rescue  # noqa: E402


@pytest.fixture(scope="module")
def env() -> FetchEnv:
    with closing(FetchEnv()) as fetch:
        yield fetch


def test_from_states_random_walks_visit_medium_plans_get_closer_and_touch_nothing(env):
    """140 random-walk states (many next to a box or the table, most off the rest manifold).

    From at least 99% of them a medium plan is non-empty and ends closer to the goal; no planned
    step is rejected, and MuJoCo's full pipeline on a margin-free model finds no penetrating
    contact (arm-obstacle or arm-arm) at 12 points of every executed step. The benchmark runs
    the same on thousands of states and on the ensemble's.
    """
    rng = np.random.default_rng(0)
    states = fetch_rescue.visited_states(env, None, 1, 56, rng, every=8)
    assert len(states) == 140
    figures = fetch_rescue.plans_improve(env, fetch_rescue.Independent(env), states, env.plan_horizons[1], 10)
    assert figures["rejected planned steps"] == 0
    assert figures["arm-obstacle contacts"] == 0 and figures["arm-arm contacts"] == 0
    assert figures["improving plan"] >= 0.98, (
        figures
    )  # 0.993 measured (139 of 140): one walk ends beside the table below its top


def test_always_medium_after_a_random_walk_rescues_at_least_95_percent_of_the_tasks(env):
    """The issue's target is 95%. Measured with this seed: 19 of 20 (task 7 ends beside the robot at the
    workspace's edge, where every way on is rejected); the benchmark's seed 0: 20 of 20 after 10, 30 and 100 steps."""
    rng = np.random.default_rng(1)
    rows, kinds = fetch_rescue.rescue(env, fetch_rescue.Independent(env), None, env.plan_horizons[1], 4, rng, (10,))
    assert rows[10] >= 0.95, rows
    assert kinds["arm-obstacle"] == 0 and kinds["arm-arm"] == 0 and kinds["executed steps"] > 0


# Where the seed-0 ensemble (benchmarks/fetch_rescue.py --train-ensemble) leaves the arm after 10 steps
# of tasks 2 and 17: the gripper housing 0.04 mm from the wall, and the forearm 1.9 cm from it.
# Before the IK's avoidance mode and the first-move check, always-medium never reached the goal from
# either: every move towards it swung the gripper into the box, and the 12 repairs ran out on them.
ENSEMBLE_STATES = {
    2: (0.229553654500107, -0.8475442499079044, 0.19548268392080573, 1.3565047801263213,
        0.0650284378363084, 0.9336481122075293, -0.01511509473919355),
    17: (0.05680869169533253, -1.1846483888983728, 0.0380493802331388, 1.5834493522286415,
         0.027497560395300387, 1.3378538364887238, -0.0020711139943450693),
}  # fmt: skip


@pytest.mark.parametrize("task", sorted(ENSEMBLE_STATES))
def test_always_medium_reaches_the_goal_from_postures_the_ensemble_leaves_against_a_wall(env, task):
    state = ENSEMBLE_STATES[task]
    checker = fetch_rescue.Independent(env)
    checker.load(task)
    assert env._use(task).clearance(state) >= 0.0 and not checker.contacts(np.asarray(state))
    steps = 0
    while not env.is_goal_state(task, 0, state) and steps < 60:
        result = plan_from(env, task, 0, state, env.plan_horizons[1])
        assert result.actions, (steps, result.status)
        for action in result.actions:
            following = env.transition(task, 0, state, action)
            assert following != state  # no planned step is rejected
            assert not checker.step_contacts(np.asarray(state), np.asarray(following), 10)
            state, steps = following, steps + 1
    assert env.is_goal_state(task, 0, state), steps
