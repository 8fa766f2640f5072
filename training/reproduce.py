"""Reproduce the paper's Table 1 and Table 2 rows: every (env, seed) through every stage, in parallel.

Work is split into jobs of one (env, seed), run in worker processes (one torch thread each,
``workers`` at a time). Demonstrations, shared by the seeds of an env, are collected first.
Each stage skips work whose output exists, so a rerun (or a run after Ctrl-C) reuses it.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from training.artefacts import ArtefactError, finished_run, machine_description, run_dir, run_reads, seed_record
from training.config import ExperimentConfig
from training.pipeline import ensure_demonstrations, run_seed
from training.ppo import set_single_thread
from training.runner import Job, progress_bar, run_jobs
from training.stats import gain_share, outlier_seeds, summarise_methods, table1, table2
from wtp_meta.atomic import write_json, write_text
from wtp_sim import env_names

log = logging.getLogger(__name__)


__all__ = ["machine_description", "records_machine", "reproduce", "summarise", "tables_text", "write_tables"]


def _demos_job(out: str, cfg: ExperimentConfig) -> str:
    set_single_thread()
    ensure_demonstrations(Path(out), cfg)
    return cfg.demo_tag()


def collect_demonstrations(
    out: Path, configs: list[ExperimentConfig], workers: int, executor: str, address: str | None, bulk: bool
) -> None:
    """The demonstrations of every config, once per (env, demo tag), before the seeds that share them.

    On Ray without ``bulk`` they would stay on the node that collected them, so each seed's task
    collects its own there instead (deterministic: the same set)."""
    if executor == "ray" and not bulk:
        return
    unique = {(cfg.env, cfg.demo_tag()): cfg for cfg in configs}
    demos = [
        Job(f"{env} demonstrations {tag}", _demos_job, (str(out), cfg), results=True)
        for (env, tag), cfg in unique.items()
    ]
    run_jobs(demos, workers, executor, address, progress=False, bulk=bulk)


def seed_job(out: Path, cfg: ExperimentConfig, seed: int, label: str) -> Job:
    """The runner's job for one run (its records come back from a Ray node)."""
    return Job(label, _seed_job, (str(out), cfg, seed), results=True, reads=run_reads(out, cfg, seed))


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
    bulk: bool = False,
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
        bulk: with Ray, also bring the models back from the nodes (else only the records).

    Returns:
        The summaries, in the order of ``configs``.

    Raises:
        training.runner.StoppedError: SIGTERM/SIGINT; finished seeds and stages are kept.
    """
    out.mkdir(parents=True, exist_ok=True)
    workers = max(1, workers or os.cpu_count() or 1)
    # Finished records are read back, never sent to a worker (nor their demonstrations collected).
    jobs = [(cfg, seed) for cfg in configs for seed in seeds if not finished_run(out, cfg, seed)]
    open_configs = list({id(cfg): cfg for cfg, _ in jobs}.values())
    total = sum(cfg.timesteps or 0 for cfg, _ in jobs)
    if jobs and workers == 1 and executor == "local":
        bar = progress_bar(total=total, desc="reproduce", unit="step", disable=not progress)
        for cfg in open_configs:
            bar.set_postfix_str(f"{cfg.env}: demonstrations")
            _demos_job(str(out), cfg)
        for cfg, seed in jobs:
            bar.set_postfix_str(f"{cfg.env} seed {seed}")
            run_seed(out, cfg, seed, bar.update)
        bar.close()
    elif jobs:
        collect_demonstrations(out, open_configs, workers, executor, address, bulk)
        seed_jobs = [seed_job(out, cfg, seed, f"{cfg.env} seed {seed}") for cfg, seed in jobs]
        units = ("step", total) if executor == "local" else None
        run_jobs(seed_jobs, workers, executor, address, progress, "reproduce", units=units, bulk=bulk)
    summaries = [summarise(out, cfg, seeds) for cfg in configs]
    for cfg, summary in zip(configs, summaries, strict=True):
        write_json(run_dir(out, cfg, seeds[0]).parent / "summary.json", summary)
        if cfg.is_default():  # Table 1 and Table 2 report the default configuration only
            write_json(out / cfg.env / "summary.json", summary)
        else:
            _write_tables(run_dir(out, cfg, seeds[0]).parent, [summary])
    if any(cfg.is_default() for cfg in configs):
        write_tables(out)
    return summaries


def _tables_of(summaries: list[dict[str, Any]]) -> tuple[str, str]:
    first = "# Table 1: average episode return\n\n" + table1(summaries)
    second = "# Table 2: meta-action percentages\n\n" + table2(summaries)
    return first, second


def _write_tables(out: Path, summaries: list[dict[str, Any]]) -> str:
    first, second = _tables_of(summaries)
    write_text(out / "table1.md", first)
    write_text(out / "table2.md", second)
    return first + "\n" + second


def tables_text(out: Path, envs: list[str] | None = None) -> tuple[str, str]:
    """``table1.md`` and ``table2.md`` as the ``<env>/summary.json`` files in ``out`` give them (the
    default configuration of every env reproduced there, in registry order)."""
    if out.exists() and not out.is_dir():
        raise ArtefactError(f"--out {out} is a file, not a results folder")
    names = envs or [name for name in env_names() if (out / name / "summary.json").is_file()]
    paths = [out / name / "summary.json" for name in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing or not paths:
        raise ArtefactError(f"no summary.json for {', '.join(missing) or 'any env'} in {out}: run 'reproduce' first")
    return _tables_of([json.loads(p.read_text()) for p in paths])


def write_tables(out: Path, envs: list[str] | None = None) -> str:
    """Rebuild ``table1.md``/``table2.md`` from the ``<env>/summary.json`` files in ``out`` (:func:`tables_text`)."""
    first, second = tables_text(out, envs)
    write_text(out / "table1.md", first)
    write_text(out / "table2.md", second)
    return first + "\n" + second


QUALITY = ("auroc_unseen_id_vs_ood", "auroc_id_vs_ood", "confidently_wrong_ood")
"""The ensemble's uncertainty quality (training.demonstrations.uncertainty_quality), averaged over seeds."""


def summarise(out: Path, cfg: ExperimentConfig, seeds: list[int]) -> dict[str, Any]:
    """``summary.json`` of ``cfg`` over ``seeds``, from their records alone (the same on any machine)."""
    runs = [seed_record(out, cfg, seed) for seed in seeds]
    splits = ("in_distribution", "in_distribution_seen", "in_distribution_unseen", "out_of_distribution")

    def per_split(key: str) -> dict[str, float | None]:
        return {split: _mean_or_none([r["ensemble"].get(split, {}).get(key) for r in runs]) for split in splits}

    stages = {
        "behaviour_cloning": [r["ensemble"].get("bc_wall_time_s") for r in runs],
        "ppo": [r["train"].get("wall_time_s") for r in runs],
        "evaluation": [r["evaluation"].get("wall_time_s") for r in runs],
    }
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
            "quality": {
                key: _mean_or_none([r["ensemble"].get("quality", {}).get(key) for r in runs]) for key in QUALITY
            },
            "per_seed": [
                {"seed": r["seed"], **{split: r["ensemble"].get(split, {}).get("mean_uncertainty") for split in splits}}
                for r in runs
            ],
        },
        "outlier_seeds": [],
        "seed_wall_time_s": {str(r["seed"]): sum(t[i] or 0.0 for t in stages.values()) for i, r in enumerate(runs)},
        "stage_time_s": stages,
        "machine": records_machine([r["evaluation"] for r in runs] + [r["train"] for r in runs]),
        "run_dir": str(run_dir(Path("."), cfg, seeds[0]).parent),
    }
    summary["gain_share"] = gain_share(summary["methods"])
    summary["outlier_seeds"] = outlier_seeds(seeds, summary["methods"]["meta"]["per_seed_mean"])
    return summary


def records_machine(records: list[dict[str, Any]]) -> str:
    """The machines named by ``records`` (``"; "``-joined; 'not recorded' for records older than the field)."""
    names = sorted({str(r["machine"]) for r in records if r.get("machine")})
    return "; ".join(names) or "not recorded"


def _mean_or_none(values: list[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return sum(present) / len(present) if present else None
