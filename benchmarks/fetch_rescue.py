"""Can Fetch's planner take over from wherever the reactive policy or a random walk left the arm?

Three measurements, printed as tables (docs/fetch.md quotes them):

1. **Plans from visited states.** States visited by the reactive ensemble (from every task
   start) and by random walks (uniform random actions in the action box): the share of them from
   which a medium plan is non-empty and, executed in the env, ends closer to the goal (Euclidean
   distance of the grip site) or in it. Every visited state is collision-free by the step rule.
2. **Rescue.** Per task and per prefix length (10, 30, 100 steps of the ensemble, or of a random
   walk), always-medium from there until the goal or the 250-step limit: the share of episodes
   that reach the goal.
3. **Contacts.** Every executed step of (2) checked again with MuJoCo's full pipeline on a model of
   its own (``mj_forward`` on a fresh ``MjData`` of a model compiled from the same spec with every
   collision margin 0, arm-arm pairs included): at both ends of the step and at ``--checks``
   joint-space points between. Counts of penetrating contacts, by kind.

Usage::

    python benchmarks/fetch_rescue.py                        # random walks only
    python benchmarks/fetch_rescue.py --ensemble PATH.pt     # and a trained ensemble
    python benchmarks/fetch_rescue.py --train-ensemble /tmp/wtp_fetch   # behaviour-clone one first (seed 0)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wtp_planner import plan_from  # noqa: E402
from wtp_sim.arm_model import ARM_BODIES, FIXED_QPOS, START_Q, build_spec  # noqa: E402
from wtp_sim.fetch import ACTION_BOUND, GOAL_RADIUS, IMAGE, MAX_BOXES, STEP, FetchEnv, lattice_world  # noqa: E402
from wtp_sim.lattice import LatticeProblem, shortest_path  # noqa: E402

PREFIXES = (10, 30, 100)


class Independent:
    """A second model of the same spec for checking contacts: no margins, ``mj_forward``."""

    def __init__(self, env: FetchEnv) -> None:
        spec = build_spec(MAX_BOXES, IMAGE)
        for geom in spec.geoms:
            geom.margin = 0.0
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.arm = set(
            g for g in range(self.model.ngeom) if self.model.body(int(self.model.geom_bodyid[g])).name in ARM_BODIES
        )
        for name, value in FIXED_QPOS.items():
            self.data.qpos[self.model.joint(name).qposadr[0]] = value
        self.qadr = env.arm.qadr
        self.env = env

    def load(self, task: int) -> None:
        """Take the obstacles of ``task`` (as the env's own model has them)."""
        self.copy_obstacles(self.env._use(task).model)

    def copy_obstacles(self, source: mujoco.MjModel) -> None:
        for name in ("body_pos", "geom_size", "geom_rbound", "geom_aabb", "bvh_aabb", "geom_group"):
            getattr(self.model, name)[:] = getattr(source, name)

    def contacts(self, q: np.ndarray) -> list[str]:
        self.data.qpos[self.qadr] = q
        mujoco.mj_forward(self.model, self.data)
        kinds = []
        for contact in self.data.contact[: self.data.ncon]:
            if contact.dist < 0.0:
                both = contact.geom1 in self.arm and contact.geom2 in self.arm
                kinds.append("arm-arm" if both else "arm-obstacle")
        return kinds

    def step_contacts(self, q0, q1, checks: int) -> list[str]:
        """Penetrating contacts at both ends of the joint-space segment ``q0 -> q1`` and ``checks`` points between."""
        a, b = np.asarray(q0, dtype=np.float64), np.asarray(q1, dtype=np.float64)
        found: list[str] = []
        for t in np.linspace(0.0, 1.0, checks + 2):
            found += self.contacts(a + t * (b - a))
        return found


def distance(env: FetchEnv, task: int, state: tuple[float, ...]) -> float:
    return float(np.linalg.norm(env._use(task).grip(state) - np.asarray(env.tasks[task].goal)))


def lattice_steps(env: FetchEnv, task: int, state: tuple[float, ...]) -> int | None:
    """The grip site's shortest lattice path to the goal from ``state`` (breadth-first, the planner's own world)."""
    anchor = env._use(task).grip(state)
    world = lattice_world(env.tasks[task].boxes, anchor)
    moves = shortest_path(LatticeProblem(world, anchor, STEP, env.tasks[task].goal, GOAL_RADIUS, True), 60)
    return None if moves is None else len(moves)


def reactive_step(env: FetchEnv, task: int, state, ensemble, rng: np.random.Generator):
    if ensemble is None:
        bound = np.asarray(ACTION_BOUND)
        return env.transition(task, 0, state, rng.uniform(-bound, bound))
    return env.transition(task, 0, state, ensemble.act(env.observation_for(task, 0, state)).action)


def visited_states(env: FetchEnv, ensemble, walks: int, length: int, rng: np.random.Generator, every: int = 1) -> list:
    """``(task, state)`` every ``every`` steps of ``walks`` walks of ``length`` steps from each task start.

    A walk ends where it reaches the goal (nothing is left to plan there).
    """
    states = []
    for task in range(len(env.tasks)):
        for _ in range(walks):
            state = tuple(START_Q)
            for t in range(length):
                state = reactive_step(env, task, state, ensemble, rng)
                if env.is_goal_state(task, 0, state):
                    break
                if t % every == every - 1:
                    states.append((task, state))
    return states


def plans_improve(env: FetchEnv, checker: Independent, states: list, horizon: int, checks: int) -> dict[str, float]:
    """Plan from each state, execute the plan in the env, check its steps' contacts (measurement 1)."""
    improved = shorter = empty = rejected = 0
    kinds: Counter = Counter()
    times = []
    for task, state in states:
        checker.load(task)
        result = plan_from(env, task, 0, state, horizon)
        times.append(result.planning_time_s)
        if not result.actions:
            empty += 1
            continue
        end = state
        for action in result.actions:
            nxt = env.transition(task, 0, end, action)
            rejected += nxt == end
            kinds.update(checker.step_contacts(end, nxt, checks))
            end = nxt
        if env.is_goal_state(task, 0, end) or distance(env, task, end) < distance(env, task, state) - 1e-9:
            improved += 1
            shorter += 1
        else:
            before, after = lattice_steps(env, task, state), lattice_steps(env, task, end)
            shorter += before is not None and after is not None and after < before
    return {
        "states": len(states),
        "improving plan": improved / len(states),
        "closer or shorter path": shorter / len(states),
        "empty plans": empty,
        "rejected planned steps": rejected,
        "arm-obstacle contacts": kinds["arm-obstacle"],
        "arm-arm contacts": kinds["arm-arm"],
        "plan ms p50": 1e3 * float(np.median(times)),
        "plan ms p95": 1e3 * float(np.percentile(times, 95)),
    }


def rescue(
    env: FetchEnv, checker: Independent, ensemble, horizon: int, checks: int, rng, prefixes=PREFIXES
) -> tuple[dict, Counter]:
    """Per prefix length, the share of tasks always-medium completes after that many reactive steps (measurement 2)."""
    rows: dict[int, float] = {}
    kinds: Counter = Counter()
    steps = 0
    for prefix in prefixes:
        rescued = 0
        for task in range(len(env.tasks)):
            checker.load(task)
            state, t = tuple(START_Q), 0
            while t < prefix and not env.is_goal_state(task, 0, state):
                nxt = reactive_step(env, task, state, ensemble, rng)
                kinds.update(checker.step_contacts(state, nxt, checks))
                state, t, steps = nxt, t + 1, steps + 1
            while t < env.default_max_steps and not env.is_goal_state(task, 0, state):
                result = plan_from(env, task, 0, state, horizon)
                if not result.actions:
                    t += 1  # an empty plan: the arm waits one step (the meta-env charges it too)
                    continue
                for action in result.actions:
                    nxt = env.transition(task, 0, state, action)
                    kinds.update(checker.step_contacts(state, nxt, checks))
                    state, t, steps = nxt, t + 1, steps + 1
                    if env.is_goal_state(task, 0, state) or t >= env.default_max_steps:
                        break
            rescued += env.is_goal_state(task, 0, state)
        rows[prefix] = rescued / len(env.tasks)
    kinds["executed steps"] = steps
    return rows, kinds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ensemble", type=Path, help="a trained Fetch ensemble (.pt) to visit states with")
    parser.add_argument("--train-ensemble", type=Path, metavar="OUT", help="behaviour-clone seed 0's ensemble in OUT")
    parser.add_argument("--walks", type=int, default=3, help="walks per task and policy (default 3)")
    parser.add_argument("--length", type=int, default=40, help="steps per walk (default 40)")
    parser.add_argument("--checks", type=int, default=20, help="contact checks between the ends of a step")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-random-walks", action="store_true", help="measure the ensemble's states only")
    parser.add_argument("--no-rescue", action="store_true", help="skip measurements 2 and 3's rescue episodes")
    parser.add_argument("--no-plans", action="store_true", help="skip measurement 1 (plans from visited states)")
    args = parser.parse_args()
    env = FetchEnv()
    horizon = env.plan_horizons[1]
    ensembles: dict[str, object] = {} if args.no_random_walks else {"random walk": None}
    if args.train_ensemble is not None:
        from training.config import ExperimentConfig
        from training.pipeline import ensure_ensemble

        ensembles["ensemble"] = ensure_ensemble(args.train_ensemble, ExperimentConfig(env="fetch"), 0)[0]
    elif args.ensemble is not None:
        from wtp_reactive import load_ensemble

        ensembles["ensemble"] = load_ensemble(args.ensemble)[0]
    checker = Independent(env)
    print(f"Fetch, {len(env.tasks)} tasks, medium horizon {horizon}; {args.walks} walks x {args.length} steps per task")
    for name, ensemble in ensembles.items():
        rng = np.random.default_rng(args.seed)
        t0 = time.perf_counter()
        states = visited_states(env, ensemble, args.walks, args.length, rng)
        if not args.no_plans:
            figures = plans_improve(env, checker, states, horizon, args.checks)
            print(f"\n[{name}] plans from visited states ({time.perf_counter() - t0:.0f} s)")
            for key, value in figures.items():
                print(f"  {key:22s} {value:.6g}")
        if args.no_rescue:
            continue
        t0 = time.perf_counter()
        rows, kinds = rescue(env, checker, ensemble, horizon, args.checks, rng)
        print(f"[{name}] always-medium after a prefix ({time.perf_counter() - t0:.0f} s)")
        for prefix, share in rows.items():
            print(f"  after {prefix:3d} steps: rescued {share:.0%}")
        print(
            f"  contacts in {kinds['executed steps']} executed steps ({args.checks + 2} checks each): "
            f"arm-obstacle {kinds['arm-obstacle']}, arm-arm {kinds['arm-arm']}"
        )


if __name__ == "__main__":
    main()
