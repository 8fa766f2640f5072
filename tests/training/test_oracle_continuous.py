"""The oracle's A* on the continuous envs: its optimum equals a brute-force enumeration of option
sequences, a cut budget gives an interval holding the optimum, and the heuristics are admissible
(never more than one step lost per world step, 0 at the goal); on the discrete envs the search is
still Dijkstra's, result for result."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.training.test_oracle import ensemble
from training.oracle import OracleSearch, PlanMemo, execute
from training.oracle_heuristics import largest_grip_move, steps_lower_bound
from wtp_meta.mdp import MetaConfig
from wtp_sim import make_env


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread: a single-state forward pass is slower with more on a loaded machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


TINY = MetaConfig.for_env("navigation", horizons=(1, 2, 3))
"""Navigation with horizons 1/2/3: optima of several options a few steps from the goal."""


def near_goal(env, plans, task, steps_left):
    """The state ``steps_left`` lattice steps before the goal on the full planner's path from the start."""
    env.begin(seed=0, options={"task": task, "variant": 0})
    actions = plans.actions(task, 0, env.state, 200)
    state, _ = execute(env, task, 0, env.state, list(actions[:-steps_left]))
    return state


def brute_force(env, reactive, config, task, state, plans, bound):
    """The cheapest option sequence from ``state`` to the goal costing less than ``bound``, by
    enumerating every sequence (depth-first, cut at ``bound``: every option costs at least 1)."""
    best = [bound]

    def visit(current, cost):
        if env.is_goal_state(task, 0, current):
            best[0] = min(best[0], cost)
            return
        if cost + 1 >= best[0]:
            return
        candidates = [(0.0, [reactive.act(env.observation_for(task, 0, current)).action])]
        for option in (1, 2, 3):
            k = config.horizon(option)
            actions = plans.actions(task, 0, current, k)
            if actions:
                candidates.append((config.alpha * k, list(actions)))
        for planning, actions in candidates:
            nxt, executed = current, 0
            for action in actions:
                nxt = env.transition(task, 0, nxt, env.validate_action(action))
                executed += 1
                if env.is_goal_state(task, 0, nxt):
                    break
            visit(nxt, cost + planning + executed)

    visit(state, 0.0)
    return best[0]


@pytest.mark.parametrize("task, steps_left", [(0, 3), (7, 4)])
def test_astar_finds_the_brute_force_optimum_and_a_cut_budget_brackets_it(task, steps_left):
    env = make_env("navigation")
    reactive = ensemble(env)
    plans = PlanMemo(env)
    state = near_goal(env, plans, task, steps_left)
    acts: dict = {}  # the ensemble's actions by state, shared by the searches
    exact = OracleSearch(env, reactive, TINY, task, 0, plans, state, acts).optimum()
    # cut just above the optimum: a sequence cheaper than A*'s would still be found
    enumerated = brute_force(env, reactive, TINY, task, state, plans, -exact.episode_return + 1.0)
    assert -exact.episode_return == pytest.approx(enumerated, abs=1e-9)
    full = OracleSearch(env, reactive, TINY, task, 0, plans, state, acts).bounded(100_000)
    assert full.exact and full.lower == full.upper == exact.episode_return
    for budget in (1, 2, 3, 5):
        cut = OracleSearch(env, reactive, TINY, task, 0, plans, state, acts).bounded(budget)
        assert cut.lower <= exact.episode_return + 1e-9 <= cut.upper + 2e-9
        assert cut.exact == (cut.lower == cut.upper)
        assert cut.expanded <= budget


def test_the_incumbent_is_at_least_the_best_fixed_option_and_bad_budgets_are_refused():
    env = make_env("navigation")
    reactive = ensemble(env)
    plans = PlanMemo(env)
    bound = OracleSearch(env, reactive, MetaConfig.for_env("navigation"), 3, 0, plans).bounded(1)
    assert bound.expanded == 1 and bound.lower <= bound.upper
    assert bound.steps <= env.max_steps and sum(bound.option_counts) > 0
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="number of expansions, at least 1"):
            OracleSearch(env, reactive, MetaConfig.for_env("navigation"), 3, 0, plans).bounded(bad)


def random_walk(env, task, steps, rng):
    """``(state, next state)`` pairs of a random walk from the task start (actions beyond reach included)."""
    env.begin(seed=0, options={"task": task, "variant": 0})
    state, pairs = env.state, []
    high = np.asarray(env.action_space.high)
    for _ in range(steps):
        action = tuple(float(v) for v in rng.uniform(-1.5 * high, 1.5 * high))
        nxt = env.transition(task, 0, state, env.validate_action(action))
        pairs.append((state, nxt))
        state = nxt
    return pairs


def test_the_navigation_heuristic_loses_at_most_one_per_step_and_is_zero_at_the_goal():
    """Together these make it admissible: along any path h drops by at most its number of steps."""
    env = make_env("navigation")
    h = steps_lower_bound(env)
    rng = np.random.default_rng(0)
    for task in range(0, 20, 4):
        for state, nxt in random_walk(env, task, 300, rng):
            assert h(task, 0, state) - h(task, 0, nxt) <= 1.0
        plans = PlanMemo(env)
        env.begin(seed=0, options={"task": task, "variant": 0})
        path = plans.actions(task, 0, env.state, 200)
        goal, steps = execute(env, task, 0, env.state, list(path))
        assert env.is_goal_state(task, 0, goal) and h(task, 0, goal) == 0.0
        assert 1.0 <= h(task, 0, env.state) <= steps


def test_the_fetch_bound_holds_for_every_grip_move():
    """The Fetch heuristic's step bound against the step rule itself (an arm without a task's boxes:
    building the task set takes far longer than the test)."""
    from wtp_sim.arm import START_Q, FetchArm
    from wtp_sim.fetch import ACTION_BOUND, IMAGE, MAX_BOXES, STEP

    arm = FetchArm(MAX_BOXES, IMAGE, ACTION_BOUND, STEP)
    arm.set_task([], (1.3, 0.75, 0.5))
    largest = largest_grip_move(arm)
    assert 0.3 < largest < 2.0  # the arm is about a metre long
    rng, bound = np.random.default_rng(1), np.asarray(ACTION_BOUND)
    q, largest_seen = np.asarray(START_Q), 0.0
    for _ in range(150):
        delta = np.clip(rng.uniform(-1.5 * bound, 1.5 * bound), -bound, bound)  # what transition clips it to
        q_next = np.asarray(arm.step(q, delta)[0])
        largest_seen = max(largest_seen, float(np.linalg.norm(arm.grip(q_next) - arm.grip(q))))
        q = q_next
    assert 0.0 < largest_seen <= largest


def test_the_discrete_search_is_dijkstra_result_for_result():
    """The same episodes and expansion counts as the Dijkstra oracle gave before the heuristic existed
    (h = 0 on integer states: the same pops in the same order)."""
    env = make_env("maze")
    reactive = ensemble(env)
    config, plans = MetaConfig.for_env("maze"), PlanMemo(env)
    env.begin(seed=0, options={"task": 0, "variant": 0})
    assert steps_lower_bound(env)(0, 0, env.state) == 0.0
    got = [OracleSearch(env, reactive, config, t, v, plans).optimum() for t, v in ((0, 0), (3, 2), (7, 4))]
    assert [(e.episode_return, e.steps, e.option_counts, e.expanded) for e in got] == EXPECTED_MAZE


EXPECTED_MAZE = [(-21.0, 15, (3, 0, 0, 2), 35), (-11.0, 7, (0, 1, 0, 1), 11), (-15.0, 10, (0, 0, 1, 1), 11)]
"""From the Dijkstra oracle of commit 848c05a (maze, ensemble(seed 0), MetaConfig.for_env("maze"))."""


def test_a_continuous_env_without_a_heuristic_is_refused():
    from wtp_sim.env_config import EnvConfig

    class Fake:
        integer_state, name, config = False, "pendulum", EnvConfig()

    with pytest.raises(ValueError, match="integer-state envs and navigation, fetch"):
        steps_lower_bound(Fake())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dynamics 'moving'.*static worlds"):
        steps_lower_bound(make_env("navigation", EnvConfig(dynamics="moving")))
