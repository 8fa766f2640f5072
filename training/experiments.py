"""The paper's experiments as declarative grids: :data:`EXPERIMENTS`, each with the outputs of its report.

An experiment is envs x seeds x values of one :class:`~training.config.ExperimentConfig` field
(Table 1 and Table 2, the ``table1`` entry that ``reproduce`` runs, sweep none: one config per
env); every run is ``training.pipeline.run_seed`` of one ``(config, seed)``, so all share the
stages: the demonstrations depend only on the ID fraction (they are collected without
noise), an ensemble on its demonstrations and seed, so runs that differ in alpha, noise,
ablation or planning cost share them and only the meta-policy and evaluation are recomputed;
a finished run is read back, not redone. Each run folder is ``<env>/runs/<run_tag>/seed_<s>``
of the same results folder, so the default value of a sweep is the Table 1 run itself.

Outputs (under ``--out``, default ``results``; each says how many seeds every number rests on):

* ``table1``: ``summary.json`` per env (and per run folder), ``table1.md`` and ``table2.md``
  (:func:`table_outputs`, :mod:`training.reproduce`); not entered in the index below, whose page points to them;
* sweeps ``id_fraction``, ``alpha``, ``noise``, ``planning_cost``: ``sweeps/<parameter>.json``
  (layout of issue 10), ``figures/sweep_<parameter>.png`` (option shares with 95% CIs, averaged
  over envs and per env, return and, at noise 0, the optimal meta-policy's return);
* ``ablations``: ``ablations.json`` (``summary.json``'s method layout per env and ablation),
  ``table3.md`` and ``table3.tex``;
* ``joint_training``: ``joint_training/<env>.json`` (binned curves of return, reactive share and
  mean uncertainty against PPO steps, 95% CI bands across seeds), ``figures/joint_training.png``;
* ``worsening``: ``worsening/<env>.json`` and ``figures/worsening.png`` (a converged meta-policy
  meets a degraded ensemble: option shares before and after fine-tuning on it);
* ``improvements``: ``improvements.json`` and ``improvements.md`` (the paper's method against each
  improvement kept apart from it, with gain shares and the ensembles' uncertainty quality;
  :mod:`training.improvements_report`);
* ``moving``: ``moving/<planning>.json``, ``.md`` and ``figures/moving_<planning>.png`` (moving worlds:
  whole plans against interruptible ones, the fixed options with and without replanning;
  :mod:`training.moving_report`; ``--planning async`` for the asynchronous mode);
* ``environments``: ``figures/environments.png`` (one rendered image per env);
* ``README.md``: an index of everything made, with its command, seeds, episodes and machine.

Running a grid is :mod:`training.experiment_run`, writing a report :mod:`training.experiment_report`,
the ``experiment`` command :mod:`training.experiment_cli`.
"""

from __future__ import annotations

import dataclasses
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
from training.artefacts import run_dir
from training.config import ExperimentConfig
from training.figures import joint_figure, sweep_figure, worsening_figure
from training.improvements_report import VARIANTS, improvement_outputs
from training.moving_report import moving_outputs
from training.reproduce import write_summary, write_tables
from wtp_meta.atomic import write_json, write_text
from wtp_sim import TaskEnv, env_class, env_names

Outputs = Callable[[Report], list[Path]]
"""An experiment's report: aggregates its finished runs, writes its JSON, tables and figures, returns their paths."""


@dataclass(frozen=True)
class Experiment:
    """A grid: ``parameter`` takes each of ``values`` for every env and seed; ``fixed`` holds the other changes.

    ``outputs`` makes the report from the finished runs, so ``report`` knows no experiment by name;
    ``envs`` chooses the envs by a property of their class (None: every registered env);
    ``cumulative``, whether the report after a ``run`` also covers what earlier runs made
    (:meth:`report_scope`); ``indexed``, whether the report enters the results index
    (``index.json``, ``README.md``, ``experiments.json``). An entry with no ``parameter`` sweeps
    nothing: one config per env (its ``values`` are ``(None,)``), or one per variant when its ``values``
    are dicts of settings (``improvements``).
    """

    name: str
    description: str
    parameter: str | None
    values: tuple[Any, ...]
    outputs: Outputs
    envs: Callable[[type[TaskEnv]], bool] | None = None
    fixed: dict[str, Any] = field(default_factory=dict)
    seeds: int = 5
    cumulative: bool = True
    indexed: bool = True

    def env_list(self, requested: Sequence[str] | None = None) -> list[str]:
        """The requested envs, or every registered env the experiment applies to, in registry order."""
        if requested:
            return list(requested)
        return [name for name in env_names() if self.envs is None or self.envs(env_class(name))]

    def config(self, env: str, value: Any, overrides: dict[str, Any] | None = None) -> ExperimentConfig:
        """The run config of ``value`` in ``env``: the experiment's fixed settings, then ``overrides`` (the command line)."""
        settings = {**self.fixed, **(overrides or {})}
        if self.parameter is not None:
            settings[self.parameter] = value
        elif isinstance(value, dict):  # a variant: a set of settings
            settings.update(value)
        return ExperimentConfig(env=env, **settings)

    def report_scope(
        self, out: Path, envs: Sequence[str] | None, seeds: int | None, overrides: dict[str, Any] | None
    ) -> tuple[list[str], int]:
        """The envs and seeds the report after a ``run`` covers, and a plain ``experiment report NAME``.

        Not cumulative (Table 1: a summary rests on exactly the seeds run): the requested ones
        (None: every env of the experiment). Cumulative: every env where the experiment has run, at
        the experiment's seeds or more, so that a sweep run in parts (``--envs doorkey,maze`` today,
        ``--envs navigation --seeds 3`` tomorrow) keeps all of it, and ``experiment report NAME`` on
        any clone (``envs`` None) rebuilds the committed report and not one with more columns. An
        env counts as run when a value other than the default finished there (every env has Table
        1's default run, which alone is not a sweep; for an entry of variants, a variant other than
        the default configuration); a requested env that has not run yet is left out.
        """
        if not self.cumulative:
            return self.env_list(envs), seeds or self.seeds
        seeds = max(seeds or self.seeds, self.seeds)
        defaults = {f.name: f.default for f in dataclasses.fields(ExperimentConfig)}

        def varied(cfg: ExperimentConfig) -> bool:
            if self.parameter is None:
                return not cfg.is_default()
            return bool(getattr(cfg, self.parameter) != defaults[self.parameter])

        def ran(env: str) -> bool:
            return any(
                varied(cfg) and (run_dir(out, cfg, seed) / "eval.json").exists()
                for cfg, seed in self.grid([env], seeds, overrides)
            )

        return [env for env in dict.fromkeys([*self.env_list(), *(envs or [])]) if ran(env)], seeds

    def grid_text(self) -> str:
        """What the grid sweeps, in words (``experiment list``)."""
        if self.parameter is not None:
            swept = f"{self.parameter} in {list(self.values)}"
        elif any(isinstance(value, dict) for value in self.values):
            swept = "variants " + "; ".join(
                ", ".join(f"{k} {v}" for k, v in value.items()) or "default" for value in self.values
            )
        else:
            swept = "no swept setting"
        return f"{swept}; envs {', '.join(self.env_list())}"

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


def table_outputs(report: Report) -> list[Path]:
    """Table 1's ``summary.json`` of every config of the grid over the report's seeds, then ``table1.md`` and ``table2.md``
    (:func:`training.reproduce.write_summary`: a config other than the env's default gets its tables in its run folder)."""
    configs = [cfg for cfg, _ in report.experiment.grid(report.envs, 1, report.overrides)]
    made = [path for cfg in configs for path in write_summary(report.out, cfg, list(range(report.seeds)))]
    if any(cfg.is_default() for cfg in configs):
        write_tables(report.out)
        made += [report.out / "table1.md", report.out / "table2.md", report.out / "figures" / "table1.png"]
    return made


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


def _count(by_env: dict[str, dict[str, Any]]) -> str:
    parts = []
    for env, by_value in by_env.items():
        if by_value:
            seeds = sorted({len(v["seeds"]) for v in by_value.values()})
            parts.append(f"{env}: {'-'.join(map(str, seeds))} seeds")
    return "; ".join(parts) or "no finished run"


def moving(env: type[TaskEnv]) -> bool:
    """Envs with moving obstacles (``TaskEnv.moving_supported``)."""
    return env.moving_supported


def discrete(env: type[TaskEnv]) -> bool:
    """Envs with integer states (Box Push, DoorKey, Maze): every plan and reactive output is memoised,
    which keeps joint training (a BC pass per rollout) and worsening (a converged base run per
    seed) affordable on a small machine; ``--envs`` runs them anywhere."""
    return env.integer_state


EXPERIMENTS: dict[str, Experiment] = {
    "table1": Experiment(
        "table1",
        "Table 1 and Table 2: every env's default configuration (or the command line's settings)",
        None,
        (None,),
        table_outputs,
        cumulative=False,
        indexed=False,
    ),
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
    "improvements": Experiment(
        "improvements",
        "Beyond the paper (issue 22): the paper's method against each improvement kept apart from it "
        "(bootstrapped ensembles, the stall feature, randomized prior functions raw and unit-scaled)",
        None,
        tuple(settings for _, settings in VARIANTS),
        improvement_outputs,
    ),
    "moving": Experiment(
        "moving",
        "Beyond the paper: moving obstacles; the meta-policy with whole plans against one that can interrupt them",
        "interrupt",
        (False, True),
        moving_outputs,
        envs=moving,
        fixed={"dynamics": "moving"},
    ),
}
