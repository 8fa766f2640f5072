"""The paper's experiments as declarative grids on the resumable runner, and their tables and figures.

``python -m training experiment run NAME [--envs ...] [--seeds N] [--workers N] [--executor ray --address A]``
runs one experiment's grid; ``python -m training experiment report NAME`` (also run at the end of
``run``) aggregates whatever has finished so far; ``python -m training experiment estimate NAME
--seeds 30 --cores 64`` projects its compute from the default runs' stage times;
``python -m training experiment list`` names them all. ``NAME`` is one of :data:`EXPERIMENTS`.

An experiment is envs x seeds x values of one :class:`~training.config.ExperimentConfig` field;
every run is ``training.pipeline.run_seed`` of one ``(config, seed)``, so it reuses the stages of
``reproduce``: the demonstrations depend only on the ID fraction (they are collected without
noise), an ensemble on its demonstrations and seed, so runs that differ in alpha, noise,
ablation or planning cost share them and only the meta-policy and evaluation are recomputed;
a finished run is read back, not redone. Each run folder is ``<env>/runs/<run_tag>/seed_<s>``
of the same results folder, so the default value of a sweep is the Table 1 run itself.

Outputs (under ``--out``, default ``results``; each says how many seeds every number rests on):

* sweeps ``id_fraction``, ``alpha``, ``noise``, ``planning_cost``: ``sweeps/<parameter>.json``
  (layout of issue 10), ``figures/sweep_<parameter>.png`` (option shares with 95% CIs, averaged
  over envs and per env, return and, at noise 0, the optimal meta-policy's return);
* ``ablations``: ``ablations.json`` (``summary.json``'s method layout per env and ablation),
  ``table3.md`` and ``table3.tex``;
* ``joint_training``: ``joint_training/<env>.json`` (binned curves of return, reactive share and
  mean uncertainty against PPO steps, 95% CI bands across seeds), ``figures/joint_training.png``;
* ``worsening``: ``worsening/<env>.json`` and ``figures/worsening.png`` (a converged meta-policy
  meets a degraded ensemble: option shares before and after fine-tuning on it);
* ``environments``: ``figures/environments.png`` (one rendered image per env);
* ``README.md``: an index of everything made, with its command, seeds, episodes and machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from training.aggregate import (
    Report,
    ablation_results,
    joint_results,
    sweep_results,
    table3,
    worsening_results,
)
from training.artefacts import finished_run, run_dir
from training.claims import claims
from training.config import ConfigError, ExperimentConfig
from training.cost import estimate, spent
from training.figures import environments_figure, joint_figure, sweep_figure, worsening_figure
from training.reproduce import collect_demonstrations, machine_description, seed_job
from training.runner import EXECUTORS, run_jobs
from wtp_meta.atomic import write_json, write_text
from wtp_sim import TaskEnv, env_class, env_names, options

Outputs = Callable[[Report], list[Path]]
"""An experiment's report: aggregates its finished runs, writes its JSON, tables and figures, returns their paths."""


@dataclass(frozen=True)
class Experiment:
    """A grid: ``parameter`` takes each of ``values`` for every env and seed; ``fixed`` holds the other changes.

    ``outputs`` makes the report from the finished runs, so ``report`` knows no experiment by name;
    ``envs`` chooses the envs by a property of their class (None: every registered env).
    """

    name: str
    description: str
    parameter: str
    values: tuple[Any, ...]
    outputs: Outputs
    envs: Callable[[type[TaskEnv]], bool] | None = None
    fixed: dict[str, Any] = field(default_factory=dict)
    seeds: int = 5

    def env_list(self, requested: Sequence[str] | None = None) -> list[str]:
        """The requested envs, or every registered env the experiment applies to, in registry order."""
        if requested:
            return list(requested)
        return [name for name in env_names() if self.envs is None or self.envs(env_class(name))]

    def config(self, env: str, value: Any, overrides: dict[str, Any] | None = None) -> ExperimentConfig:
        """The run config of ``value`` in ``env``: the experiment's fixed settings, then ``overrides`` (the command line)."""
        settings = {**self.fixed, **(overrides or {}), self.parameter: value}
        return ExperimentConfig(env=env, **settings)

    def grid(
        self, envs: Sequence[str] | None, seeds: int, overrides: dict[str, Any] | None = None
    ) -> list[tuple[ExperimentConfig, int]]:
        """Every ``(config, seed)`` of the experiment, env-major."""
        return [
            (self.config(env, value, overrides), seed)
            for env in self.env_list(envs)
            for value in self.values
            for seed in range(seeds)
        ]


def ablation_outputs(report: Report) -> list[Path]:
    """``ablations.json``, ``table3.md`` and ``table3.tex``."""
    data = ablation_results(report)
    out = report.out
    write_json(out / "ablations.json", data)
    footer = report.footer(_count(data["envs"]))
    write_text(
        out / "table3.md", "# Table 3: ablations (average episode return)\n\n" + table3(data) + "\n" + footer + "\n"
    )
    write_text(out / "table3.tex", table3(data, latex=True))
    return [out / "ablations.json", out / "table3.md", out / "table3.tex"]


def sweep_outputs(report: Report) -> list[Path]:
    """``sweeps/<parameter>.json`` and its figure."""
    data = sweep_results(report)
    path = report.out / "sweeps" / f"{report.experiment.parameter}.json"
    write_json(path, data)
    return [path, sweep_figure(data, report.out, report.footer(_count(data["envs"])))]


def joint_outputs(report: Report) -> list[Path]:
    """``joint_training/<env>.json`` per env with runs, and the figure of their curves."""
    curves = [c for env in report.envs if (c := joint_results(report, env))]
    made = []
    for data in curves:
        made.append(report.out / "joint_training" / f"{data['env']}.json")
        write_json(made[-1], data)
    if curves:
        counts = ", ".join(f"{c['env']} {c['seeds']}" for c in curves)
        made.append(joint_figure(curves, report.out, report.footer(counts)))
    return made


def worsening_outputs(report: Report) -> list[Path]:
    """``worsening/<env>.json`` per env, and the figure of the shares before and after fine-tuning."""
    results = [worsening_results(report, env) for env in report.envs]
    made = []
    for data in results:
        made.append(report.out / "worsening" / f"{data['env']}.json")
        write_json(made[-1], data)
    counts = ", ".join(f"{d['env']} {min((len(v['seeds']) for v in d['levels'].values()), default=0)}" for d in results)
    if any(d["levels"] for d in results):
        made.append(worsening_figure([d for d in results if d["levels"]], report.out, report.footer(counts)))
    return made


def discrete(env: type[TaskEnv]) -> bool:
    """Envs with integer states (Box Push, DoorKey, Maze): every plan and reactive output is memoised,
    which keeps joint training (a BC pass per rollout) and worsening (a converged base run per
    seed) affordable on a small machine; ``--envs`` runs them anywhere."""
    return env.integer_state


EXPERIMENTS: dict[str, Experiment] = {
    "ablations": Experiment(
        "ablations",
        "Table 3: the meta-observation without distance, history, previous action or uncertainty",
        "ablation",
        ("none", "distance", "history", "previous_action", "uncertainty"),
        ablation_outputs,
    ),
    "id_fraction": Experiment(
        "id_fraction",
        "Share of tasks in distribution for the reactive policy",
        "id_fraction",
        (0.25, 0.5, 0.75, 1.0),
        sweep_outputs,
    ),
    "alpha": Experiment(
        "alpha", "Planning cost per unit of plan horizon", "alpha", (0.1, 0.25, 0.5, 1.0), sweep_outputs
    ),
    "noise": Experiment("noise", "Action noise epsilon", "noise", (0.0, 0.1, 0.2, 0.3), sweep_outputs),
    "planning_cost": Experiment(
        "planning_cost",
        "Beyond the paper: planning charged by the measured planning time (latency) instead of alpha * k",
        "planning_cost",
        ("alpha", "latency"),
        sweep_outputs,
    ),
    "joint_training": Experiment(
        "joint_training",
        "The reactive ensemble keeps learning from the planner's state-action pairs during PPO",
        "joint_training",
        (True,),
        joint_outputs,
        envs=discrete,
    ),
    "worsening": Experiment(
        "worsening",
        "Beyond the paper: a converged meta-policy meets an ensemble degraded by weight noise, then fine-tunes",
        "worsen",
        (0.5, 1.0, 2.0),
        worsening_outputs,
        envs=discrete,
        fixed={"timesteps": 20_000},
    ),
}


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


def command_of(experiment: Experiment, seeds: int, overrides: dict[str, Any]) -> str:
    """The command that makes (and resumes) the experiment with these settings."""
    flags = [f"--seeds {seeds}"] + [
        f"--{k.replace('_', '-')} {','.join(map(str, v)) if isinstance(v, (tuple, list)) else v}"
        for k, v in sorted(overrides.items())
    ]
    return f"python -m training experiment run {experiment.name} " + " ".join(flags)


def report(
    experiment: Experiment,
    out: Path,
    envs: Sequence[str] | None = None,
    seeds: int | None = None,
    overrides: dict[str, Any] | None = None,
) -> str:
    """Aggregate the finished runs of ``experiment`` into its JSON, tables and figures; returns a one-line summary."""
    names = experiment.env_list(envs)
    seeds = seeds or experiment.seeds
    overrides = overrides or {}
    shown = overrides if names == experiment.env_list() else {**overrides, "envs": names}  # for the command line
    command = command_of(experiment, seeds, shown)

    def footer(counts: str) -> str:
        return (
            f"{experiment.description}. Up to {seeds} seeds per point ({counts}), {context.episodes} evaluation "
            f"episodes per seed; machine: {context.machine}. Command: {command}"
        )

    context = Report(experiment, out, names, seeds, overrides, footer)
    made = experiment.outputs(context)
    arguments = {"envs": names, "seeds": seeds, "overrides": overrides}
    update_index(out, experiment.name, made, seeds, context.episodes, command, context.machine, arguments)
    return f"{experiment.name}: wrote {', '.join(str(p) for p in made) or 'nothing (no finished run yet)'}"


def _count(by_env: dict[str, dict[str, Any]]) -> str:
    parts = []
    for env, by_value in by_env.items():
        if by_value:
            seeds = sorted({len(v["seeds"]) for v in by_value.values()})
            parts.append(f"{env}: {'-'.join(map(str, seeds))} seeds")
    return "; ".join(parts) or "no finished run"


def update_index(
    out: Path,
    name: str,
    files: Sequence[Path],
    seeds: int,
    episodes: int,
    command: str,
    machine: str,
    arguments: dict[str, Any] | None = None,
) -> None:
    """Keep ``results/README.md``'s index of what was made by which command (one entry per experiment)."""
    path = out / "index.json"
    index = json.loads(path.read_text()) if path.exists() else {}
    index[name] = {
        "command": command,
        "files": [str(Path(f).relative_to(out)) for f in files],
        "seeds": seeds,
        "episodes_per_seed": episodes,
        "machine": machine,
        "args": arguments,
    }
    write_json(path, index)
    times = json.loads((out / "experiments.json").read_text()) if (out / "experiments.json").exists() else {}
    lines = [
        "# Results index",
        "",
        "Generated by the commands below (`python -m training experiment report NAME` rebuilds an entry from",
        "whatever runs have finished). Table 1 and Table 2 come from `make reproduce` (`table1.md`, `table2.md`,",
        "`<env>/summary.json`). docs/experiments.md says what each experiment is and what it showed.",
        "",
        "| experiment | command | files | seeds | episodes/seed | wall time of the last `run` (resumed runs: its part) | machine |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, entry in sorted(index.items()):
        wall = times.get(key, {}).get("wall_time_s")
        lines.append(
            f"| {key} | `{entry['command']}` | {', '.join(entry['files'])} | {entry['seeds']} | "
            f"{entry['episodes_per_seed']} | {'n/a' if wall is None else f'{wall / 60:.0f} min'} | "
            f"{entry['machine']} |"
        )
    lines += ["", "## The paper's claims, checked on these runs (training/claims.py)", ""] + claims(out)
    write_text(out / "README.md", "\n".join(lines) + "\n")


# -- projected cost ---------------------------------------------------------------------------------


# -- command line ----------------------------------------------------------------------------------


def add_parser(sub: Any) -> None:
    """The ``experiment`` subcommand of ``python -m training``."""
    parser = sub.add_parser("experiment", help="the paper's experiments: run a grid, report it, or list them")
    parser.add_argument("action", choices=("run", "report", "estimate", "spent", "list", "environments"))
    parser.add_argument("name", nargs="?", default=None, help=f"one of {', '.join(EXPERIMENTS)}")
    parser.add_argument("--out", type=Path, default=Path("results"), help="results folder")
    parser.add_argument("--envs", default=None, help="comma-separated env names (default: the experiment's)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default: the experiment's, 5)")
    options.add_arguments(parser, ExperimentConfig, exclude=("env", "extra"))
    parser.add_argument("--workers", type=int, default=None, help="parallel processes (default: all cores)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--executor", choices=EXECUTORS, default="local", help="local process pool or a Ray cluster")
    parser.add_argument("--address", default=None, help="with --executor ray: the cluster address (default: local)")
    parser.add_argument(
        "--bulk", action="store_true", help="with --executor ray: also bring the models back from the nodes"
    )
    parser.add_argument(
        "--cores", type=int, default=None, help="estimate: cores to project for (default: this machine's)"
    )


def command_line_overrides(args: argparse.Namespace, experiment: Experiment) -> dict[str, Any]:
    """The config options given on the command line (those that differ from the defaults), minus the swept one."""
    defaults = {f.name: f.default for f in dataclasses.fields(ExperimentConfig) if f.name not in ("env", "extra")}
    overrides = {name: getattr(args, name) for name, default in defaults.items() if getattr(args, name) != default}
    overrides.pop(experiment.parameter, None)
    return overrides


def main(args: argparse.Namespace, env_list: Any) -> str:
    """Carry out ``python -m training experiment ...``; returns what to print."""
    if args.action == "list":
        return "\n".join(
            f"{e.name}: {e.description} ({e.parameter} in {list(e.values)}; envs {', '.join(e.env_list())})"
            for e in EXPERIMENTS.values()
        )
    envs = env_list(args.envs) if args.envs else None
    if args.action == "environments":
        path = environments_figure(args.out, envs)
        command = "python -m training experiment environments"
        update_index(args.out, "environments", [path], 0, 0, command, machine_description())
        return f"wrote {path}"
    if args.name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {args.name!r}; valid experiments: {', '.join(EXPERIMENTS)}")
    if args.seeds is not None and args.seeds < 1:
        raise ConfigError(f"--seeds must be at least 1, got {args.seeds}")
    experiment = EXPERIMENTS[args.name]
    overrides = command_line_overrides(args, experiment)
    if args.action == "report":
        return report(experiment, args.out, envs, args.seeds, overrides)
    if args.action == "spent":
        return spent(experiment, args.out, envs, args.seeds or experiment.seeds, overrides)
    if args.action == "estimate":
        cores = args.cores or os.cpu_count() or 1
        return estimate(experiment, args.out, envs, args.seeds or experiment.seeds, cores, overrides)
    os.environ.setdefault("MUJOCO_GL", "egl")
    return run_experiment(
        experiment,
        args.out,
        envs,
        args.seeds,
        overrides,
        args.workers,
        args.executor,
        args.address,
        not args.no_progress,
        args.bulk,
    )
