"""PPO training throughput: meta-steps per second of the real training stage, per env.

Usage::

    python benchmarks/bench_training.py [--envs boxpush,doorkey,...] [--timesteps 20480] [--repeats 3] [--joint-training]
        [--modes exact/1,flat/8]

Each repeat trains a meta-policy from scratch with ``training.pipeline.ensure_meta_policy`` (the
stage ``reproduce`` and ``experiment run`` use: PPO on the meta-env with the plan and reactive
memo caches, the learning-curve callback) for ``--timesteps`` steps, seed 0, one torch thread,
in a temporary folder, and reads the steps per second it records in ``train.json``. The reactive
ensemble is untrained (seeded): the cost of its forward pass does not depend on its weights, but
its uncertainty does steer which options an early policy tries, so the figures are those of the
first part of a training run (the caches fill as training goes on and later steps get cheaper).
The task set is generated before the timing. Prints a Markdown table (median and min-max).
``--joint-training`` times joint runs instead (the ensemble behaviour-cloned on the planner's
pairs after every rollout, ``training.joint``). ``--profile N`` then trains once more per env under
cProfile and prints its N functions of largest cumulative time (the shares docs/benchmarks.md
quotes; the profiler slows Python code more than torch's kernels). ``--breakdown`` adds, per env,
where the wall time of the repeats went, without a profiler: the meta-envs' step (``MetaVecEnv.step_wait``: options,
world, memos, reactive ensemble), the policy's sampling step (``RolloutPolicy.forward``), PPO's
update (``train``), and the rest (SB3's per-step bookkeeping: its vectorised-env wrapper and
monitor, the buffer, the callbacks). The meta-env's share bounds what any change to PPO's side
alone can gain: at most 1 / share. ``--modes UPDATE/N,...`` times each of these training modes
(``ExperimentConfig.update`` and ``n_envs``; default ``exact/1``, the committed records' mode),
alternating them repeat by repeat so that a drift of the machine's speed falls on all alike, and
prints each mode's ratio to the first.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import torch

sys.path.append(
    str(Path(__file__).resolve().parents[1])
)  # the repository root, for `training` (last: an A/B puts another first)
from training.config import ExperimentConfig, parse_training_mode
from training.pipeline import ensure_meta_policy, make_meta_env
from training.ppo import set_single_thread
from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
from wtp_sim import env_names, make_env


def steps_per_second(
    env_name: str, timesteps: int, joint_training: bool = False, update: str = "exact", n_envs: int = 1
) -> float:
    cfg = ExperimentConfig(
        env=env_name, timesteps=timesteps, joint_training=joint_training, update=update, n_envs=n_envs
    )
    world = make_env(env_name)
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    make_meta_env(cfg, ensemble)  # the task set, made once per process, stays out of the timing
    with tempfile.TemporaryDirectory(prefix="wtp_bench_training_") as out:
        ensure_meta_policy(Path(out), cfg, 0, ensemble)
        (train,) = Path(out).glob(f"{env_name}/runs/*/seed_0/train.json")
        return float(json.loads(train.read_text())["steps_per_s"])


@contextlib.contextmanager
def timed_parts(totals: dict[str, float]) -> Iterator[None]:
    """Within the block, add the wall seconds spent in the meta-envs' step (``MetaVecEnv.step_wait``), the policy's sampling step and
    ``MetaPPO.train`` to ``totals``."""
    from training.ppo_update import MetaPPO
    from training.rollout_policy import RolloutPolicy
    from training.vec_env import MetaVecEnv

    originals = {
        "meta-env step": (MetaVecEnv, MetaVecEnv.step_wait),
        "policy sampling": (RolloutPolicy, RolloutPolicy.forward),
        "PPO update": (MetaPPO, MetaPPO.train),
    }

    def timing(name: str, function):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                totals[name] = totals.get(name, 0.0) + time.perf_counter() - t0

        return timed

    for name, (owner, function) in originals.items():
        setattr(owner, function.__name__, timing(name, function))
    try:
        yield
    finally:
        for owner, function in originals.values():
            setattr(owner, function.__name__, function)


def originals_names() -> tuple[str, str, str]:
    """The parts :func:`timed_parts` times, in the breakdown table's order."""
    return ("meta-env step", "policy sampling", "PPO update")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--envs", default=",".join(env_names()), help=f"comma-separated, of {', '.join(env_names())} (default: all)"
    )
    parser.add_argument("--timesteps", type=int, default=20_480, help="PPO steps per repeat (2,048 per rollout)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--joint-training", action="store_true", help="time joint-training runs")
    parser.add_argument("--profile", type=int, default=0, metavar="N", help="also print a cProfile top N per env")
    parser.add_argument("--breakdown", action="store_true", help="also print where each env's wall time went")
    parser.add_argument(
        "--modes",
        default="exact/1",
        help="comma-separated training modes UPDATE/N_ENVS to time, alternating (default: exact/1; e.g. exact/1,flat/8)",
    )
    args = parser.parse_args(argv)
    try:
        modes = [parse_training_mode(text) for text in args.modes.split(",") if text.strip()]
        for update, n_envs in modes:
            ExperimentConfig(env="maze", update=update, n_envs=n_envs, joint_training=args.joint_training)
    except ValueError as exc:
        parser.error(f"--modes: {exc}")
    if args.breakdown and len(modes) > 1:
        parser.error("--breakdown splits one mode's time: give one --modes entry with it")
    envs = [e for e in args.envs.split(",") if e]
    unknown = [e for e in envs if e not in env_names()]
    if unknown or args.timesteps < 2048 or args.repeats < 1:
        parser.error(
            f"unknown env(s) {unknown} (valid: {', '.join(env_names())})"
            if unknown
            else "--timesteps must be >= 2048 (one rollout) and --repeats >= 1"
        )
    set_single_thread()
    kind = "joint training" if args.joint_training else "PPO training"
    print(f"# {kind}, {args.timesteps} steps x {args.repeats} repeats, seed 0, {platform.machine()}\n")
    print("| env | mode | steps/s, median | min-max | median against the first mode |\n|---|---|---|---|---|")
    parts: dict[str, dict[str, float]] = {}
    for env_name in envs:
        totals = parts.setdefault(env_name, {})
        rates: dict[tuple[str, int], list[float]] = {mode: [] for mode in modes}
        with timed_parts(totals) if args.breakdown else contextlib.nullcontext():
            for _ in range(args.repeats):
                for mode in modes:
                    rates[mode].append(steps_per_second(env_name, args.timesteps, args.joint_training, *mode))
        totals["all"] = sum(args.timesteps / rate for mode_rates in rates.values() for rate in mode_rates)
        first = statistics.median(rates[modes[0]])
        for (update, n_envs), mode_rates in rates.items():
            median = statistics.median(mode_rates)
            print(
                f"| {env_name} | {update}/{n_envs} | {median:.0f} | {min(mode_rates):.0f}-{max(mode_rates):.0f} "
                f"| {median / first:.2f}x |",
                flush=True,
            )
    if args.breakdown:
        print(
            "\n| env | meta-env step % | policy sampling % | PPO update % | SB3's per-step work % "
            "| bound on a PPO-side gain |"
        )
        print("|---|---|---|---|---|---|")
        for env_name, totals in parts.items():
            env, sampling, update = (totals.get(k, 0.0) / totals["all"] for k in originals_names())
            rest = 1.0 - env - sampling - update
            bound = f"{1 / env:.1f}x" if env > 0 else "n/a"
            shares = " | ".join(f"{100 * v:.0f}" for v in (env, sampling, update, rest))
            print(f"| {env_name} | {shares} | {bound} |")
    for env_name in envs if args.profile > 0 else []:
        import cProfile
        import pstats

        print(
            f"\n## cProfile of one {kind} run, {env_name}, {args.timesteps} steps, mode {args.modes.split(',')[-1]}\n"
        )
        profile = cProfile.Profile()
        profile.runcall(steps_per_second, env_name, args.timesteps, args.joint_training, *modes[-1])
        pstats.Stats(profile, stream=sys.stdout).sort_stats("cumulative").print_stats(args.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
