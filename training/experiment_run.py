"""The one runner of the registry's entries: the grid's open runs through every stage, then the report.

``experiment run NAME`` and ``reproduce`` (:func:`reproduce`: the ``table1`` entry) both come
here. Work is split into jobs of one ``(config, seed)``, run in worker processes (one torch thread
each, ``workers`` at a time, even one: a signal then stops them as it stops many).
Demonstrations, shared by the seeds of a config, are collected first. Finished runs are read back, never sent to a worker
(nor their demonstrations collected); each stage skips work whose output exists, so a rerun (or a
run after Ctrl-C) reuses it. An entry that is ``indexed`` keeps the wall time of each ``run`` in
``experiments.json`` under ``out``.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from training.artefacts import finished_run, machine_description, run_reads
from training.config import ExperimentConfig
from training.experiment_report import index_key, report
from training.experiments import EXPERIMENTS, Experiment
from training.pipeline import ensure_demonstrations, run_seed
from training.ppo import set_single_thread
from training.reproduce import summary_of
from training.runner import Job, run_jobs
from wtp_meta.atomic import write_json


def run_experiment(
    experiment: Experiment,
    out: Path,
    envs: Sequence[str] | None = None,
    seeds: int | None = None,
    overrides: dict[str, Any] | None = None,
    workers: int | None = None,
    executor: str = "local",
    address: str | None = None,
    progress: bool = True,
    bulk: bool = False,
) -> str:
    """Run the grid (finished runs are read back), then write the report; returns the report's summary line.

    Args:
        experiment: the registry's entry.
        out: results folder.
        envs, seeds, overrides: the envs (None: the entry's), seeds 0..N-1 (None: the entry's) and
            the command line's config settings.
        workers: parallel worker processes (default: the machine's cores).
        executor, address: ``local`` process pool or ``ray`` (:mod:`training.runner`).
        progress: show a progress bar (in PPO timesteps on the local executor, else in runs).
        bulk: with Ray, also bring the models back from the nodes (else only the records).

    Raises:
        training.runner.StoppedError: SIGTERM/SIGINT; finished seeds and stages are kept.
    """
    runs = [
        (c, s) for c, s in experiment.grid(envs, seeds or experiment.seeds, overrides) if not finished_run(out, c, s)
    ]
    out.mkdir(parents=True, exist_ok=True)
    workers = max(1, workers or os.cpu_count() or 1)
    t0 = time.perf_counter()
    if runs:
        collect_demonstrations(out, list({id(cfg): cfg for cfg, _ in runs}.values()), workers, executor, address, bulk)
        jobs = [seed_job(out, cfg, seed, _label(cfg, seed)) for cfg, seed in runs]
        units = ("step", sum(cfg.timesteps or 0 for cfg, _ in runs)) if executor == "local" else None
        run_jobs(jobs, workers, executor, address, progress, experiment.name, units=units, bulk=bulk)
    if runs and experiment.indexed:
        _record_wall_time(out, index_key(experiment.name, overrides), time.perf_counter() - t0, len(runs))
    names, report_seeds = experiment.report_scope(out, envs, seeds, overrides)
    return report(experiment, out, names, report_seeds, overrides)


def reproduce(
    envs: Sequence[str] | None,
    seeds: int,
    out: Path,
    overrides: dict[str, Any] | None = None,
    workers: int | None = None,
    progress: bool = True,
    executor: str = "local",
    address: str | None = None,
    bulk: bool = False,
) -> list[dict[str, Any]]:
    """``reproduce``: the registry's ``table1`` entry run (:func:`run_experiment`); returns its summaries.

    Every env's config (the default, or ``overrides``: the command line's settings, the same for
    every env) for seeds ``0 .. seeds-1`` (each pretrains its own ensemble and trains its own
    meta-policy), then ``summary.json`` per config and the two tables. The other arguments are
    :func:`run_experiment`'s.

    Returns:
        The summaries, in the order of ``envs`` (None: every registered env).
    """
    tables = EXPERIMENTS["table1"]
    run_experiment(tables, out, envs, seeds, overrides, workers, executor, address, progress, bulk)
    return [summary_of(out, cfg) for cfg, _ in tables.grid(envs, 1, overrides)]


def _label(cfg: ExperimentConfig, seed: int) -> str:
    """A run's name in the progress bar and in errors: its run tag unless it is the env's default configuration."""
    return f"{cfg.env} seed {seed}" if cfg.is_default() else f"{cfg.env} {cfg.run_tag()} seed {seed}"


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


def _record_wall_time(out: Path, key: str, seconds: float, runs: int) -> None:
    """The wall time of a ``run`` under its report's index entry (``experiment_report.index_key``)."""
    path = out / "experiments.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    data[key] = {"wall_time_s": seconds, "runs": runs, "machine": machine_description()}
    write_json(path, data)
