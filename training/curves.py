"""Learning curves from the ``train.json`` files of finished runs (how the PPO budgets were chosen).

``python -m training.curves RESULTS [--envs maze,...] [--bins 10]`` prints, per env and run tag,
the mean training-episode return (stochastic policy, all seeds pooled) in equal bins of PPO
timesteps. A budget has plateaued when the last bins stop improving beyond their noise.

``--per-seed`` prints one row per seed instead of the pooled curve, of the ``--column`` chosen
(``reactive_pct`` shows which seeds left the always-plan plateau and when), and ``--runs TEXT``
keeps the run folders whose name contains ``TEXT``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

CURVE_COLUMNS = ("timesteps", "episodes", "mean_return", "success_rate", "reactive_pct", "mean_uncertainty")
"""Columns of a learning-curve row: bin end (PPO steps), training episodes that ended in the bin, and
their mean return, success rate, reactive share of decisions (%) and mean reactive uncertainty."""

BIN_STEPS = 1024
"""PPO steps per row of a recorded learning curve (a record stays small: 391 rows for 400k steps)."""


def learning_curve(episodes: Sequence[Sequence[float]], total: int, bin_steps: int = BIN_STEPS) -> dict[str, Any]:
    """The recorded curve of ``episodes`` (``[timestep, return, success, reactive %, mean uncertainty]`` each).

    Row ``k`` pools the episodes that ended in PPO steps ``((k - 1) * bin_steps, k * bin_steps]``;
    bins without an ending episode are left out.
    """
    records = np.asarray(episodes, dtype=float).reshape(-1, 5)
    index = np.ceil(records[:, 0] / bin_steps).astype(int)
    rows = []
    for k in np.unique(index):
        chosen = records[index == k]
        rows.append(
            [
                int(min(k * bin_steps, total)),
                len(chosen),
                round(float(chosen[:, 1].mean()), 3),
                round(float(chosen[:, 2].mean()), 4),
                round(float(chosen[:, 3].mean()), 2),
                float(f"{chosen[:, 4].mean():.6g}"),
            ]
        )
    return {"bin_steps": bin_steps, "columns": list(CURVE_COLUMNS), "rows": rows}


def curve_of(train: dict[str, Any]) -> dict[str, Any]:
    """The learning curve of a ``train.json`` record (one written before curves were binned is binned here)."""
    if "curve" in train:
        return train["curve"]
    return learning_curve(train.get("episodes", []), int(train["timesteps"]))


def rebin(curves: Sequence[dict[str, Any]], total: int, bins: int) -> tuple[list[int], dict[str, np.ndarray]]:
    """Curves pooled into ``bins`` equal bins of ``total`` steps: bin ends, and per column a
    ``(len(curves), bins)`` array of episode-weighted means (NaN where a bin has no episode);
    ``episodes`` counts them."""
    edges = np.linspace(0, total, bins + 1)
    columns = {name: np.full((len(curves), bins), np.nan) for name in CURVE_COLUMNS[2:]}
    counts = np.zeros((len(curves), bins), dtype=int)
    for i, curve in enumerate(curves):
        rows = np.asarray(curve["rows"], dtype=float).reshape(-1, len(CURVE_COLUMNS))
        where = np.searchsorted(edges, rows[:, 0], side="left") - 1  # bin b holds ends in (edges[b], edges[b+1]]
        for b in range(bins):
            chosen = rows[where == b]
            weights = chosen[:, 1]
            if weights.sum() > 0:
                counts[i, b] = int(weights.sum())
                for c, name in enumerate(CURVE_COLUMNS[2:], start=2):
                    columns[name][i, b] = float(np.average(chosen[:, c], weights=weights))
    return [int(e) for e in edges[1:]], {**columns, "episodes": counts}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--envs", default=None, help="comma-separated env names (default: all found)")
    parser.add_argument("--bins", type=int, default=10)
    parser.add_argument("--per-seed", action="store_true", help="one row per seed of --column, not the pooled curve")
    parser.add_argument(
        "--column", default="mean_return", choices=CURVE_COLUMNS[2:], help="the column --per-seed prints"
    )
    parser.add_argument("--runs", default="", help="only run folders whose name contains this text")
    args = parser.parse_args(argv)
    if args.bins < 1:
        parser.error(f"--bins must be a positive number of bins, got {args.bins}")
    if not args.results.is_dir():
        parser.error(f"results folder {args.results} does not exist")
    envs = (
        args.envs.split(",") if args.envs else sorted(p.name for p in args.results.iterdir() if (p / "runs").is_dir())
    )
    for env in envs:
        runs = args.results / env / "runs"
        if not runs.is_dir():
            parser.error(f"no runs of env {env!r} in {args.results}")
        for run in sorted(runs.iterdir()):
            files = sorted(run.glob("seed_*/train.json"), key=lambda f: int(f.parent.name.split("_")[1]))
            if not files or args.runs not in run.name:
                continue
            trains = [json.loads(f.read_text()) for f in files]
            total = max(t["timesteps"] for t in trains)
            if args.per_seed:
                _print_per_seed(f"{env} / {run.name}", files, trains, total, args.bins, args.column)
                continue
            ends, pooled = rebin([{"rows": _pooled_rows(trains)}], total, args.bins)
            print(f"\n{env} / {run.name} ({len(files)} seeds)")
            print("| timesteps up to | mean training return | success | episodes |")
            print("|---|---|---|---|")
            for b, end in enumerate(ends):
                if pooled["episodes"][0, b]:
                    ret, succ = pooled["mean_return"][0, b], pooled["success_rate"][0, b]
                    print(f"| {end} | {ret:.1f} | {succ:.2f} | {pooled['episodes'][0, b]} |")


def _print_per_seed(
    title: str, files: Sequence[Path], trains: Sequence[dict[str, Any]], total: int, bins: int, column: str
) -> None:
    """One row per seed: ``column`` in each of ``bins`` equal bins of ``total`` steps ("-" where a bin is empty)."""
    ends, columns = rebin([curve_of(t) for t in trains], total, bins)
    print(f"\n{title}: {column} per seed")
    print("| seed | " + " | ".join(f"up to {end}" for end in ends) + " |")
    print("|---|" + "---|" * len(ends))
    for i, f in enumerate(files):
        cells = (
            "-" if np.isnan(v) else f"{v:.{1 if column in ('mean_return', 'reactive_pct') else 3}f}"
            for v in columns[column][i]
        )
        print(f"| {f.parent.name.split('_')[1]} | " + " | ".join(cells) + " |")


def _pooled_rows(trains: Sequence[dict[str, Any]]) -> list[list[float]]:
    """Every seed's curve rows together (all seeds pooled, weighted by their episodes)."""
    return [row for train in trains for row in curve_of(train)["rows"]]


if __name__ == "__main__":
    main()
