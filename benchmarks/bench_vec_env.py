"""What SB3's wrapping of the one meta-env costs per PPO step: Monitor + DummyVecEnv against MetaVecEnv.

The env is a stand-in that answers every step at once with a real meta-observation and a real step
info of the env (decision record included), so the figures are the wrappers' own: microseconds per
step, CPU time, the minimum of ``--rounds`` rounds of ``--steps`` steps each, episodes of 50 steps
(so resets and ``terminal_observation`` are in). Compare them with a PPO step's whole time
(``bench_training.py``: about 2-3 ms on this machine).

    .venv/bin/python benchmarks/bench_vec_env.py [--env maze] [--steps 20000] [--rounds 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

from training.config import ExperimentConfig  # noqa: E402
from training.pipeline import make_meta_env  # noqa: E402
from training.vec_env import MetaVecEnv  # noqa: E402
from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for  # noqa: E402
from wtp_sim import make_env  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="maze")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    import torch

    world = make_env(args.env)
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    meta = make_meta_env(ExperimentConfig(env=args.env), ensemble)
    meta.reset(seed=0)
    obs, _, _, _, info = meta.step(0)

    class Answering(gym.Env):
        observation_space, action_space = meta.observation_space, meta.action_space

        def __init__(self) -> None:
            self.t = 0

        def reset(self, seed=None, options=None):
            self.t = 0
            return obs.copy(), {}

        def step(self, action):
            self.t += 1
            return obs.copy(), -1.0, self.t % 50 == 0, False, type(info)(info)

    makers = {
        "env alone": None,
        "Monitor + DummyVecEnv (SB3's default)": lambda env: DummyVecEnv([lambda: Monitor(env)]),
        "MetaVecEnv": lambda env: MetaVecEnv([env]),
    }
    best = dict.fromkeys(makers, float("inf"))
    action = np.array([1])
    for _ in range(args.rounds):
        for name, wrap in makers.items():
            env = Answering()
            step = env.step if wrap is None else wrap(env).step
            if wrap is not None:
                step.__self__.reset()
            t0 = time.process_time()
            for _ in range(args.steps):
                step(action if wrap is not None else 1)
            best[name] = min(best[name], (time.process_time() - t0) / args.steps * 1e6)
    print(f"# per-step cost of the env wrapping, {args.env}, min of {args.rounds} x {args.steps} steps")
    print()
    print("| wrapping | microseconds per step |")
    print("|---|---|")
    for name, value in best.items():
        print(f"| {name} | {value:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
