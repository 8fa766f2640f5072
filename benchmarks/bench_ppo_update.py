"""PPO's update alone: SB3's ``PPO.train``, :class:`training.ppo_update.MetaPPO`'s and the flat one, on one real rollout.

Usage::

    python benchmarks/bench_ppo_update.py [--env maze] [--repeats 8]

Collects one 2,048-step rollout of the env's meta-env (seed 0, an untrained seeded ensemble, as
``bench_training.py``), then runs the update on it (10 epochs of 32 minibatches of 64) from the same
weights, alternating SB3's ``train``, the direct one and :class:`training.flat_update.FlatUpdate`'s
(``--update flat``; its Adam moments set to the optimizer's), and prints the CPU seconds of each (min
and median over the repeats). The first two give the same weights bit for bit
(``tests/training/test_ppo_update.py``); the benchmark checks that too, and prints how far the flat
update's weights end from theirs (float32 rounding, followed through 320 Adam steps).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.append(str(Path(__file__).resolve().parents[1]))  # the repository root, for `training`
from stable_baselines3 import PPO

from training.config import ExperimentConfig
from training.flat_update import FlatUpdate
from training.pipeline import make_meta_env
from training.ppo import fast_ppo_update, ppo_policy_kwargs, set_single_thread
from training.ppo_update import MetaPPO
from training.rollout_policy import RolloutPolicy
from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
from wtp_sim import env_names, make_env


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="maze", help=f"one of {', '.join(env_names())}")
    parser.add_argument("--repeats", type=int, default=8)
    args = parser.parse_args(argv)
    if args.env not in env_names() or args.repeats < 1:
        parser.error(
            f"unknown env {args.env!r} (valid: {', '.join(env_names())})" if args.repeats >= 1 else "--repeats >= 1"
        )
    set_single_thread()
    cfg = ExperimentConfig(env=args.env, timesteps=2048)
    world = make_env(args.env)
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    env = make_meta_env(cfg, ensemble)
    env.reset(seed=0)
    model = MetaPPO(RolloutPolicy, env, seed=0, device="cpu", n_steps=2048, policy_kwargs=ppo_policy_kwargs(cfg))
    seconds: dict[str, list[float]] = {"SB3's train": [], "MetaPPO.train": [], "FlatUpdate.train": []}
    weights: dict[str, dict[str, torch.Tensor]] = {}
    with fast_ppo_update():
        model.learn(total_timesteps=2048)  # one rollout and its update; the buffer keeps the rollout
        start = copy.deepcopy(model.policy.state_dict())
        optimizer = copy.deepcopy(model.policy.optimizer.state_dict())
        shuffle = np.random.get_state()
        flat = FlatUpdate(model)  # the policy's parameters become views of its vector (the others train them too)

        moments = [optimizer["state"][i] for i in range(len(flat.params))]  # torch's Adam state, in parameter order

        def flat_update() -> None:  # from the same Adam state as the other two
            flat.m[:] = np.concatenate([m["exp_avg"].numpy().ravel() for m in moments])
            flat.v[:] = np.concatenate([m["exp_avg_sq"].numpy().ravel() for m in moments])
            flat.t = int(moments[0]["step"])
            flat.train(model)

        updates = (("SB3's train", lambda: PPO.train(model)), ("MetaPPO.train", model.train))
        for _ in range(args.repeats):
            for name, update in (*updates, ("FlatUpdate.train", flat_update)):
                model.policy.load_state_dict(start)
                model.policy.optimizer.load_state_dict(copy.deepcopy(optimizer))  # it adopts the tensors
                np.random.set_state(shuffle)  # the buffer's minibatches: the same order for both
                t0 = time.process_time()
                update()
                seconds[name].append(time.process_time() - t0)
                weights[name] = copy.deepcopy(model.policy.state_dict())
    same = all(torch.equal(weights["SB3's train"][k], weights["MetaPPO.train"][k]) for k in start)
    drift = max(float((weights["FlatUpdate.train"][k] - weights["MetaPPO.train"][k]).abs().max()) for k in start)
    moved = max(float((weights["MetaPPO.train"][k] - start[k]).abs().max()) for k in start)
    print(f"# PPO update, {args.env}, one 2,048-step rollout, 10 epochs x 32 minibatches, {args.repeats} repeats\n")
    print("| update | CPU s, min | CPU s, median |\n|---|---|---|")
    for name, values in seconds.items():
        print(f"| {name} | {min(values):.3f} | {statistics.median(values):.3f} |")
    print(f"\nsame weights after the update (SB3's, MetaPPO's): {same}")
    print(f"the flat update's weights from MetaPPO's: at most {drift:.2e} (the update moved them up to {moved:.2e})")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
