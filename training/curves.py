"""Learning curves from the ``train.json`` files of finished runs (how the PPO budgets were chosen).

``python -m training.curves RESULTS [--envs maze,...] [--bins 10]`` prints, per env and run tag,
the mean training-episode return (stochastic policy, all seeds pooled) in equal bins of PPO
timesteps. A budget has plateaued when the last bins stop improving beyond their noise.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def binned_curve(records: list[list[float]], total: int, bins: int) -> list[tuple[int, float, float, int]]:
    """``(bin end, mean return, success rate, episodes)`` per bin of ``total / bins`` timesteps."""
    edges = np.linspace(0, total, bins + 1)
    steps = np.array([r[0] for r in records], dtype=float)
    returns = np.array([r[1] for r in records], dtype=float)
    success = np.array([r[2] for r in records], dtype=float)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        mask = (steps > lo) & (steps <= hi)
        if mask.any():
            out.append((int(hi), float(returns[mask].mean()), float(success[mask].mean()), int(mask.sum())))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--envs", default=None, help="comma-separated env names (default: all found)")
    parser.add_argument("--bins", type=int, default=10)
    args = parser.parse_args(argv)
    envs = (
        args.envs.split(",") if args.envs else sorted(p.name for p in args.results.iterdir() if (p / "runs").is_dir())
    )
    for env in envs:
        for run in sorted((args.results / env / "runs").iterdir()):
            files = sorted(run.glob("seed_*/train.json"))
            if not files:
                continue
            trains = [json.loads(f.read_text()) for f in files]
            records = [r for t in trains for r in t["episodes"]]
            total = max(t["timesteps"] for t in trains)
            print(f"\n{env} / {run.name} ({len(files)} seeds)")
            print("| timesteps up to | mean training return | success | episodes |")
            print("|---|---|---|---|")
            for end, ret, succ, n in binned_curve(records, total, args.bins):
                print(f"| {end} | {ret:.1f} | {succ:.2f} | {n} |")


if __name__ == "__main__":
    main()
