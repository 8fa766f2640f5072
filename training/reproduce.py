"""Reproduce the paper's Table 1 and Table 2 rows: every (env, seed) through every stage, in parallel.

Work is split into jobs of one (env, seed), run in worker processes (one torch thread each,
``workers`` at a time). Demonstrations, shared by the seeds of an env, are collected first.
Each stage skips work whose output exists, so a rerun (or a run after Ctrl-C) reuses it.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from training.config import ExperimentConfig
from training.pipeline import ArtefactError, ensure_demonstrations, run_dir, run_seed, set_single_thread
from training.runner import Job, run_jobs
from training.stats import gain_share, outlier_seeds, summarise_methods, table1, table2
from wtp_meta.atomic import write_json, write_text
from wtp_sim import env_names

log = logging.getLogger(__name__)


def machine_description() -> str:
    """One line naming the machine results were produced on."""
    return (
        f"{platform.node() or 'host'}: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )


def _demos_job(out: str, cfg: ExperimentConfig, ticks=None) -> str:
    set_single_thread()
    ensure_demonstrations(Path(out), cfg)
    return cfg.env


class _QueueProgress:
    """Forwards a worker's PPO progress to the parent's progress bar (picklable)."""

    def __init__(self, queue, label: str) -> None:
        self.queue, self.label = queue, label

    def __call__(self, timesteps: int) -> None:
        self.queue.put((self.label, timesteps))


def _seed_job(out: str, cfg: ExperimentConfig, seed: int, queue=None) -> dict[str, Any]:
    progress = _QueueProgress(queue, f"{cfg.env} seed {seed}") if queue is not None else None
    return run_seed(Path(out), cfg, seed, progress)


def reproduce(
    configs: list[ExperimentConfig],
    seeds: list[int],
    out: Path,
    workers: int | None = None,
    progress: bool = True,
    executor: str = "local",
    address: str | None = None,
) -> list[dict[str, Any]]:
    """Run every config for every seed and write ``summary.json`` per config plus the two tables.

    Every config's summary and tables go into its run folder (``<env>/runs/<tag>/``). Only the
    env's default configuration (``ExperimentConfig.is_default``: a sweep value or an ablation is
    not) also becomes ``<env>/summary.json``, and ``table1.md`` / ``table2.md`` are rebuilt from the
    default summaries of every env in ``out``.

    Args:
        configs: one experiment config per env.
        seeds: the seeds (each seed pretrains its own ensemble and trains its own meta-policy).
        out: results folder.
        workers: parallel processes (default: the machine's cores; 1 runs in this process).
        progress: show a progress bar (in PPO timesteps over all jobs).
        executor, address: ``local`` process pool or ``ray`` (:mod:`training.runner`).

    Returns:
        The summaries, in the order of ``configs``.

    Raises:
        training.runner.StoppedError: SIGTERM/SIGINT; finished seeds and stages are kept.
    """
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    workers = max(1, workers or os.cpu_count() or 1)
    total = sum(cfg.timesteps or 0 for cfg in configs) * len(seeds)
    results: dict[tuple[str, int], dict[str, Any]] = {}
    jobs = [(cfg, seed) for cfg in configs for seed in seeds]
    if workers == 1 and executor == "local":
        bar = tqdm(
            total=total, desc="reproduce", unit="step", unit_scale=True, disable=not progress, dynamic_ncols=True
        )
        for cfg in configs:
            bar.set_postfix_str(f"{cfg.env}: demonstrations")
            _demos_job(str(out), cfg)
        for cfg, seed in jobs:
            bar.set_postfix_str(f"{cfg.env} seed {seed}")
            results[(cfg.env, seed)] = run_seed(out, cfg, seed, bar.update)
        bar.close()
    else:
        demos = [Job(f"{cfg.env} demonstrations", _demos_job, (str(out), cfg)) for cfg in configs]
        run_jobs(demos, workers, executor, address, progress=False)
        seed_jobs = [Job(f"{cfg.env} seed {seed}", _seed_job, (str(out), cfg, seed)) for cfg, seed in jobs]
        units = ("step", total) if executor == "local" else None
        done = run_jobs(seed_jobs, workers, executor, address, progress, "reproduce", units=units)
        for (cfg, seed), job in zip(jobs, seed_jobs, strict=True):
            results[(cfg.env, seed)] = done[job.label]
    wall = time.perf_counter() - t0
    summaries = [_summarise(out, cfg, seeds, [results[(cfg.env, s)] for s in seeds], wall) for cfg in configs]
    for cfg, summary in zip(configs, summaries, strict=True):
        if cfg.is_default():  # Table 1 and Table 2 report the default configuration only
            write_json(out / cfg.env / "summary.json", summary)
        else:
            _write_tables(run_dir(out, cfg, seeds[0]).parent, [summary])
    if any(cfg.is_default() for cfg in configs):
        write_tables(out)
    return summaries


def _write_tables(out: Path, summaries: list[dict[str, Any]]) -> str:
    first = "# Table 1: average episode return\n\n" + table1(summaries)
    second = "# Table 2: meta-action percentages\n\n" + table2(summaries)
    write_text(out / "table1.md", first)
    write_text(out / "table2.md", second)
    return first + "\n" + second


def write_tables(out: Path, envs: list[str] | None = None) -> str:
    """Rebuild ``table1.md``/``table2.md`` from the ``<env>/summary.json`` files in ``out`` (the
    default configuration of every env reproduced there, in registry order)."""
    names = envs or [name for name in env_names() if (out / name / "summary.json").is_file()]
    paths = [out / name / "summary.json" for name in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing or not paths:
        raise ArtefactError(f"no summary.json for {', '.join(missing) or 'any env'} in {out}: run 'reproduce' first")
    return _write_tables(out, [json.loads(p.read_text()) for p in paths])


def _summarise(
    out: Path, cfg: ExperimentConfig, seeds: list[int], runs: list[dict[str, Any]], wall: float
) -> dict[str, Any]:
    splits = ("in_distribution", "in_distribution_seen", "in_distribution_unseen", "out_of_distribution")

    def per_split(key: str) -> dict[str, float | None]:
        return {split: _mean_or_none([r["ensemble"].get(split, {}).get(key) for r in runs]) for split in splits}

    summary: dict[str, Any] = {
        "env": cfg.env,
        "config": {
            "alpha": cfg.alpha,
            "noise": cfg.noise,
            "id_fraction": cfg.id_fraction,
            "history": cfg.history,
            "timesteps": cfg.timesteps,
            "ablation": cfg.ablation,
            "planning_cost": cfg.planning_cost,
            "horizons": list(cfg.horizons or ()),
        },
        "full_config": cfg.to_dict(),
        "seeds": list(seeds),
        "episodes_per_seed": cfg.episodes,
        "methods": summarise_methods([r["evaluation"] for r in runs]),
        "gain_share": None,
        "uncertainty": {
            **per_split("mean_uncertainty"),
            "states": per_split("states"),
            "expert_agreement": per_split("expert_agreement"),
            "per_seed": [
                {"seed": r["seed"], **{split: r["ensemble"].get(split, {}).get("mean_uncertainty") for split in splits}}
                for r in runs
            ],
        },
        "wall_time_s": wall,
        "outlier_seeds": [],
        "seed_wall_time_s": {str(r["seed"]): r["wall_time_s"] for r in runs},
        "stage_time_s": _stage_times(out, cfg, runs),
        "machine": machine_description(),
        "run_dir": str(run_dir(out, cfg, seeds[0]).parent),
    }
    summary["gain_share"] = gain_share(summary["methods"])
    summary["outlier_seeds"] = outlier_seeds(seeds, summary["methods"]["meta"]["per_seed_mean"])
    write_json(run_dir(out, cfg, seeds[0]).parent / "summary.json", summary)
    return summary


def _stage_times(out: Path, cfg: ExperimentConfig, runs: list[dict[str, Any]]) -> dict[str, list[float]]:
    """Compute time of each stage per seed, as recorded when the stage ran (a rerun that reuses
    finished work has a short ``wall_time_s`` but keeps these)."""
    train = []
    for r in runs:
        path = run_dir(out, cfg, r["seed"]) / "train.json"
        train.append(json.loads(path.read_text())["wall_time_s"] if path.exists() else None)
    return {
        "behaviour_cloning": [r["ensemble"].get("bc_wall_time_s") for r in runs],
        "ppo": train,
        "evaluation": [r["evaluation"].get("wall_time_s") for r in runs],
    }


def _mean_or_none(values: list[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return sum(present) / len(present) if present else None
