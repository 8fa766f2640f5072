"""Table 1's meta-policy in two training modes, side by side, from the committed records.

Usage::

    python benchmarks/compare_modes.py [--results results] [--modes exact/1,flat/8] [--envs ...]

Issue 20: a speed-up that changes the trained weights becomes the default only when a 5-seed
Table 1 shows no env worse. For each env, this reads the ``summary.json`` of the default
configuration trained in each mode (``ExperimentConfig.update`` / ``n_envs``; ``exact/1`` is the
committed records' mode, whose summary is ``results/<env>/summary.json``; another mode's is in its
own run folder, made by ``python -m training reproduce --seeds 5 --n-envs N --update U``) and prints
the meta-policy's mean return and 95% CI, the best fixed option, the oracle, whether the second
mode's CI overlaps or lies above the first's (the issue's test), and the PPO steps per second its
seeds recorded over their whole budget (``train.json``; on whatever machine and load they ran).
Nothing is trained or evaluated.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.append(str(Path(__file__).resolve().parents[1]))  # the repository root, for `training`
from training.artefacts import run_dir  # noqa: E402
from training.config import ExperimentConfig, parse_training_mode  # noqa: E402
from wtp_sim import env_names  # noqa: E402

FIXED = ("reactive", "short", "medium", "long")


def summary_of(results: Path, env: str, update: str, n_envs: int) -> tuple[dict[str, Any] | None, Path]:
    cfg = ExperimentConfig(env=env, update=update, n_envs=n_envs)
    path = results / env / "summary.json" if cfg.is_default() else run_dir(results, cfg, 0).parent / "summary.json"
    return (json.loads(path.read_text()) if path.exists() else None), path


def steps_per_second(results: Path, env: str, update: str, n_envs: int) -> float | None:
    folder = run_dir(results, ExperimentConfig(env=env, update=update, n_envs=n_envs), 0).parent
    rates = [json.loads(p.read_text())["steps_per_s"] for p in sorted(folder.glob("seed_*/train.json"))]
    return statistics.median(rates) if rates else None


def verdict(first: list[float], second: list[float]) -> str:
    if second[0] > first[1]:
        return "better (CIs apart)"
    if second[1] < first[0]:
        return "worse (CIs apart)"
    return "CIs overlap"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--modes", default="exact/1,flat/8", help="two training modes UPDATE/N_ENVS")
    parser.add_argument("--envs", default=",".join(env_names()), help="comma-separated env names (default: all)")
    args = parser.parse_args(argv)
    try:
        modes = [parse_training_mode(t) for t in args.modes.split(",") if t.strip()]
        if len(modes) != 2:
            raise ValueError(f"give exactly two modes, got {args.modes!r}")
        envs = [e for e in args.envs.split(",") if e]
        for env in envs:
            for update, n_envs in modes:
                ExperimentConfig(env=env, update=update, n_envs=n_envs)  # names what is wrong and what is valid
    except ValueError as exc:
        parser.error(str(exc))
    (u1, n1), (u2, n2) = modes
    print(
        f"| env | seeds | meta, {u1}/{n1} [95% CI] | meta, {u2}/{n2} [95% CI] | {u2}/{n2} against {u1}/{n1} "
        f"| best fixed | oracle | PPO steps/s, median seed, {u1}/{n1} -> {u2}/{n2} |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for env in envs:
        (first, first_path), (second, second_path) = (summary_of(args.results, env, u, n) for u, n in modes)
        if first is None or second is None:
            missing = first_path if first is None else second_path
            print(f"| {env} | | | | not run: no {missing} | | | |")
            continue
        a, b = first["methods"]["meta"], second["methods"]["meta"]
        best = max(FIXED, key=lambda m: first["methods"][m]["mean"])
        oracle = first["methods"].get("oracle", {}).get("mean")
        rates = [steps_per_second(args.results, env, u, n) for u, n in modes]
        speed = " -> ".join("n/a" if r is None else f"{r:.0f}" for r in rates)
        seeds = ",".join(map(str, second["seeds"]))
        print(
            f"| {env} | {seeds} | {a['mean']:.1f} [{a['ci95'][0]:.1f}, {a['ci95'][1]:.1f}] "
            f"| {b['mean']:.1f} [{b['ci95'][0]:.1f}, {b['ci95'][1]:.1f}] | {verdict(a['ci95'], b['ci95'])} "
            f"| {best} {first['methods'][best]['mean']:.1f} | {'n/a' if oracle is None else f'{oracle:.1f}'} | {speed} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
