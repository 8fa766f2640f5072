"""Running one experiment's grid on the resumable runner, then writing its report.

Finished runs are read back, never sent to a worker; the wall time of each ``run`` is kept in
``experiments.json`` under ``out``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from training.artefacts import finished_run, run_dir
from training.config import ExperimentConfig
from training.experiment_report import report
from training.experiments import Experiment
from training.reproduce import collect_demonstrations, machine_description, seed_job
from training.runner import run_jobs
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
    """Run the grid (finished runs are read back), then write the report; returns the report's summary line."""
    # Finished records are read back, never sent to a worker (nor their demonstrations collected).
    runs = [
        (c, s) for c, s in experiment.grid(envs, seeds or experiment.seeds, overrides) if not finished_run(out, c, s)
    ]
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    collect_demonstrations(out, [cfg for cfg, _ in runs], workers or os.cpu_count() or 1, executor, address, bulk)
    jobs = [seed_job(out, cfg, seed, f"{cfg.env} {cfg.run_tag()} seed {seed}") for cfg, seed in runs]
    if jobs:
        run_jobs(jobs, workers, executor, address, progress, experiment.name, bulk=bulk)
        _record_wall_time(out, experiment, time.perf_counter() - t0, len(runs))
    # The report covers every env and seed already run, not only this part: a sweep run in parts
    # (``--envs doorkey,maze`` today, ``--envs navigation --seeds 3`` tomorrow) keeps all of it. An
    # env counts as run when a value other than the default finished there (every env has Table 1's
    # default run, which alone is not a sweep).
    seeds = max(seeds or experiment.seeds, experiment.seeds)
    requested = experiment.env_list(envs)
    default = {f.name: f.default for f in dataclasses.fields(ExperimentConfig)}[experiment.parameter]

    def ran(env: str) -> bool:
        return any(
            getattr(cfg, experiment.parameter) != default and (run_dir(out, cfg, seed) / "eval.json").exists()
            for cfg, seed in experiment.grid([env], seeds, overrides)
        )

    names = [env for env in dict.fromkeys([*experiment.env_list(), *requested]) if env in requested or ran(env)]
    return report(experiment, out, names, seeds, overrides)


def _record_wall_time(out: Path, experiment: Experiment, seconds: float, runs: int) -> None:
    path = out / "experiments.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    data[experiment.name] = {"wall_time_s": seconds, "runs": runs, "machine": machine_description()}
    write_json(path, data)
