"""Per-task report of a reactive ensemble: does it solve the task alone, and what does its uncertainty say?

``python -m training.reactive_report --env boxpush --ensemble results/boxpush/ensembles/<tag>_seed0.pt``
runs the ensemble alone (always reactive, no noise) from every task's start and prints, per task,
whether it is ID or OOD, success and steps, and the uncertainty at the start state, its maximum
and its mean over the episode (nats). It shows where uncertainty separates competence and where
the ensemble is confidently wrong.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from training.ppo import set_single_thread
from wtp_reactive import ModelFileError, load_ensemble
from wtp_sim import UnknownEnvError, make_env


def report(env_name: str, ensemble_path: Path) -> list[dict]:
    ensemble, _ = load_ensemble(ensemble_path)
    env = make_env(env_name)
    rows = []
    for task in range(len(env.tasks)):
        for variant in range(env.num_variants(task)):
            env.reset(options={"task": task, "variant": variant})
            uncertainties, done, success = [], False, False
            while not done:
                output = ensemble.act(env.observation())
                uncertainties.append(output.uncertainty)
                _, _, success, truncated, _ = env.step(output.action)
                done = success or truncated
            rows.append(
                {
                    "task": task,
                    "variant": variant,
                    "split": "ID" if task in env.in_distribution_tasks else "OOD",
                    "success": bool(success),
                    "steps": env.steps,
                    "u_start": uncertainties[0],
                    "u_max": max(uncertainties),
                    "u_mean": float(np.mean(uncertainties)),
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--ensemble", type=Path, required=True)
    args = parser.parse_args(argv)
    set_single_thread()
    try:
        rows = report(args.env, args.ensemble)
    except (ModelFileError, UnknownEnvError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("| task | variant | split | alone | steps | u at start | u max | u mean |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['task']} | {r['variant']} | {r['split']} | {'success' if r['success'] else 'fail'} | {r['steps']} | "
            f"{r['u_start']:.4f} | {r['u_max']:.3f} | {r['u_mean']:.4f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
