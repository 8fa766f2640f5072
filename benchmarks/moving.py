"""How often a plan goes stale in a moving world, and what the fixed options return there (docs/moving.md).

Usage::

    .venv/bin/python benchmarks/moving.py [--envs maze,navigation] [--episodes 50] [--alpha 0.5]
        [--ensemble PATH_PATTERN] [--planning blocking,async,anchored]

For each env, ``--episodes`` episodes (the evaluation's seeds of seed 0, ``episode_seed(0, i)``;
noise 0) of every fixed option, in the static world and in the moving world with each planning
setting (blocking/async/anchored x snapshot/predictive). Prints two Markdown tables:

* staleness: of the always-medium episodes, the share of medium plans during whose execution the
  agent collided with a mover (the plan was stale), the share of episodes with at least one stale
  plan, the share whose *first* plan (from the task start) was stale, collisions per episode, and
  with asynchronous planning the share of plans of which no action ran after the planning ticks
  (anchored: the agent was off the plan, or past its end; what a plan repair could at most change);
* returns: mean return (and successes) of always-reactive / short / medium / long (the runs that
  use the ensemble, option reactive and async or anchored planning, over ``--reactive-episodes`` if given).

The reactive option is the ensemble found at ``--ensemble`` (``{env}`` is replaced; default: the
seed-0 Table 1 ensemble under ``results/``, read only); without one, the reactive and async rows
are left out. Nothing is written.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parents[1]))
from training.ppo import set_single_thread  # noqa: E402
from wtp_meta.arbiter.episodes import episode_seed  # noqa: E402
from wtp_meta.mdp import PLANNING_MODES, MetaConfig, MetaEnv  # noqa: E402
from wtp_reactive import ReactivePolicy  # noqa: E402
from wtp_reactive.training import load_ensemble  # noqa: E402
from wtp_sim import EnvConfig, make_env  # noqa: E402
from wtp_sim.interface.records import OPTIONS, ReactiveOutput  # noqa: E402

DEFAULT_ENSEMBLE = "results/{env}/ensembles/id0.50_n10000_dev0.25_e30_b64_m4_seed0.pt"
SETTINGS = (
    ("static", "blocking", "snapshot"),
    ("moving", "blocking", "snapshot"),
    ("moving", "blocking", "predictive"),
    ("moving", "async", "snapshot"),
    ("moving", "async", "predictive"),
    ("moving", "anchored", "snapshot"),
    ("moving", "anchored", "predictive"),
)


class NoReactive:
    """Stands in for the ensemble when there is none: plan options only (its action is never used for them)."""

    uncertainty_scale = 1.0

    def __init__(self, action) -> None:
        self.action = action

    def act(self, observation) -> ReactiveOutput:
        return ReactiveOutput(self.action, 0.0)


@dataclass
class Tally:
    """What one setting's episodes of one option showed."""

    returns: list[float] = field(default_factory=list)
    successes: int = 0
    plans: int = 0
    stale_plans: int = 0
    stale_episodes: int = 0
    stale_first: int = 0
    collisions: int = 0
    unrun: int = 0
    """Asynchronous planning: plans of which no action ran after the ticks (the agent off the plan, or past it)."""


def run(env_name: str, option: int, setting: tuple[str, str, str], episodes: int, alpha: float, reactive) -> Tally:
    dynamics, planning, model = setting
    world = make_env(env_name, EnvConfig(dynamics=dynamics))
    meta = MetaConfig.for_env(env_name, alpha=alpha, planning=planning, planner_model=model)
    env = MetaEnv(world, reactive, meta)
    hits: list[bool] = []
    env.on_world_step = lambda w, a, e, info: hits.append(bool(info.get("collision", False)))
    tally = Tally()
    for i in range(episodes):
        env.reset(seed=episode_seed(0, i))
        done, total, stale_here, first = False, 0.0, 0, True
        while not done:
            hits.clear()
            _, reward, terminated, truncated, info = env.step(option)
            total += reward
            done = terminated or truncated
            tally.collisions += sum(hits)
            decision = info["decision"]
            if option != 0 and decision.plan is not None and decision.plan.actions:
                tally.plans += 1
                ticks = meta.planning_ticks(decision.horizon, 0.0)
                tally.unrun += meta.asynchronous and not done and decision.steps_executed <= ticks
                stale = any(hits)
                tally.stale_plans += stale
                stale_here += stale
                tally.stale_first += stale and first
                first = False
        tally.returns.append(total)
        tally.successes += bool(info["episode_summary"].success)
        tally.stale_episodes += stale_here > 0
    return tally


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default="maze,navigation")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument(
        "--reactive-episodes",
        type=int,
        default=None,
        help="episodes of the runs that use the ensemble (default: --episodes)",
    )
    parser.add_argument(
        "--planning",
        default=",".join(PLANNING_MODES),
        help="comma-separated planning modes of the moving-world settings to run (the static row always runs)",
    )
    parser.add_argument("--alpha", type=float, default=MetaConfig.alpha)
    parser.add_argument("--ensemble", default=DEFAULT_ENSEMBLE, help="path of the reactive ensemble ({env} replaced)")
    args = parser.parse_args(argv)
    modes = [m for m in args.planning.split(",") if m]
    if bad := [m for m in modes if m not in PLANNING_MODES]:
        parser.error(f"--planning: unknown mode(s) {', '.join(bad)}; valid: {', '.join(PLANNING_MODES)}")
    settings = [s for s in SETTINGS if s[0] == "static" or s[1] in modes]
    set_single_thread()  # as training and evaluation run the ensemble (many threads crawl on a loaded machine)
    stale_rows = [
        "| env | setting | medium plans | stale plans | episodes with a stale plan | first plan stale | "
        "collisions / episode | plans with nothing run after the ticks |",
        "|---|---|---|---|---|---|---|---|",
    ]
    return_rows = [
        "| env | setting | " + " | ".join(OPTIONS) + " |",
        "|---|---|" + "---|" * len(OPTIONS),
    ]
    for env_name in args.envs.split(","):
        path = Path(args.ensemble.format(env=env_name))
        ensemble: ReactivePolicy | None = load_ensemble(path)[0] if path.exists() else None
        stand_in = NoReactive(make_env(env_name).random_action())
        for setting in settings:
            cells = []
            for option in range(len(OPTIONS)):
                if ensemble is None and (option == 0 or setting[1] != "blocking"):
                    cells.append("n/a")
                    continue
                uses_ensemble = option == 0 or setting[1] != "blocking"
                count = args.reactive_episodes if uses_ensemble and args.reactive_episodes else args.episodes
                tally = run(env_name, option, setting, count, args.alpha, ensemble or stand_in)
                n = len(tally.returns)
                cells.append(f"{statistics.fmean(tally.returns):.2f} ({tally.successes}/{n})")
                if option == 2 and setting[0] == "moving":
                    stale_rows.append(
                        f"| {env_name} | {'/'.join(setting[1:])} | {tally.plans} | "
                        f"{tally.stale_plans / max(tally.plans, 1):.1%} | {tally.stale_episodes / n:.0%} | "
                        f"{tally.stale_first / n:.0%} | {tally.collisions / n:.2f} | "
                        f"{f'{tally.unrun / max(tally.plans, 1):.1%}' if setting[1] != 'blocking' else 'n/a'} |"
                    )
            return_rows.append(f"| {env_name} | {'/'.join(setting)} | " + " | ".join(cells) + " |")
            print(return_rows[-1], flush=True)
    print("\n".join(["", *stale_rows, "", *return_rows]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
