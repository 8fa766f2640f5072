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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from training.claims import claims
from training.config import ConfigError, ExperimentConfig
from training.curves import curve_of, rebin
from training.pipeline import finished_run, memoises, run_dir
from training.reproduce import collect_demonstrations, machine_description, records_machine, seed_job
from training.runner import EXECUTORS, run_jobs
from training.stats import OPTIONS, bold_set, bootstrap_ci, summarise_methods, title
from wtp_meta.atomic import write_json, write_text, write_with
from wtp_sim import env_names, options


@dataclass(frozen=True)
class Experiment:
    """A grid: ``parameter`` takes each of ``values`` for every env and seed; ``fixed`` holds the other changes."""

    name: str
    description: str
    parameter: str
    values: tuple[Any, ...]
    envs: tuple[str, ...] | None = None
    """None: every registered env."""
    fixed: dict[str, Any] = field(default_factory=dict)
    seeds: int = 5

    def env_list(self, requested: Sequence[str] | None = None) -> list[str]:
        envs = list(requested) if requested else list(self.envs or env_names())
        return envs

    def config(self, env: str, value: Any, overrides: dict[str, Any] | None = None) -> ExperimentConfig:
        """The run config of ``value`` in ``env``: the experiment's fixed settings, then ``overrides`` (the command line)."""
        settings = {**self.fixed, **(overrides or {}), self.parameter: value}
        return ExperimentConfig(env=env, **settings)


EXPERIMENTS: dict[str, Experiment] = {
    "ablations": Experiment(
        "ablations",
        "Table 3: the meta-observation without distance, history, previous action or uncertainty",
        "ablation",
        ("none", "distance", "history", "previous_action", "uncertainty"),
    ),
    "id_fraction": Experiment(
        "id_fraction", "Share of tasks in distribution for the reactive policy", "id_fraction", (0.25, 0.5, 0.75, 1.0)
    ),
    "alpha": Experiment("alpha", "Planning cost per unit of plan horizon", "alpha", (0.1, 0.25, 0.5, 1.0)),
    "noise": Experiment("noise", "Action noise epsilon", "noise", (0.0, 0.1, 0.2, 0.3)),
    "planning_cost": Experiment(
        "planning_cost",
        "Beyond the paper: planning charged by the measured planning time (latency) instead of alpha * k",
        "planning_cost",
        ("alpha", "latency"),
    ),
    "joint_training": Experiment(
        "joint_training",
        "The reactive ensemble keeps learning from the planner's state-action pairs during PPO",
        "joint_training",
        (True,),
        envs=("boxpush", "doorkey", "maze"),
    ),
    "worsening": Experiment(
        "worsening",
        "Beyond the paper: a converged meta-policy meets an ensemble degraded by weight noise, then fine-tunes",
        "worsen",
        (0.5, 1.0, 2.0),
        envs=("boxpush", "doorkey", "maze"),
        fixed={"timesteps": 20_000},
    ),
}

SWEEPS = ("id_fraction", "alpha", "noise", "planning_cost")


def grid(
    experiment: Experiment,
    envs: Sequence[str] | None,
    seeds: int,
    overrides: dict[str, Any] | None = None,
) -> list[tuple[ExperimentConfig, int]]:
    """Every ``(config, seed)`` of the experiment, env-major."""
    return [
        (experiment.config(env, value, overrides), seed)
        for env in experiment.env_list(envs)
        for value in experiment.values
        for seed in range(seeds)
    ]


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
    runs = [(cfg, seed) for cfg, seed in grid(experiment, envs, seeds or experiment.seeds, overrides)]
    runs = [(cfg, seed) for cfg, seed in runs if not finished_run(out, cfg, seed)]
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
            for cfg, seed in grid(experiment, [env], seeds, overrides)
        )

    names = [env for env in dict.fromkeys([*experiment.env_list(), *requested]) if env in requested or ran(env)]
    return report(experiment, out, names, seeds, overrides)


def _record_wall_time(out: Path, experiment: Experiment, seconds: float, runs: int) -> None:
    path = out / "experiments.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    data[experiment.name] = {"wall_time_s": seconds, "runs": runs, "machine": machine_description()}
    write_json(path, data)


# -- aggregation --------------------------------------------------------------------------------


def finished_evaluations(out: Path, cfg: ExperimentConfig, seeds: int) -> list[tuple[int, dict[str, Any]]]:
    """``(seed, eval.json)`` of the seeds of ``cfg`` that have finished (any number, while a sweep runs)."""
    found = []
    for seed in range(seeds):
        path = run_dir(out, cfg, seed) / "eval.json"
        if path.exists():
            saved = json.loads(path.read_text())
            if saved.get("episodes") == cfg.episodes:
                found.append((seed, saved))
    return found


def grid_machine(
    experiment: Experiment, out: Path, envs: Sequence[str], seeds: int, overrides: dict[str, Any] | None
) -> str:
    """The machines that made the grid's finished evaluations, as their records name them."""
    evaluations = [
        e for cfg, seed in grid(experiment, envs, 1, overrides) for _, e in finished_evaluations(out, cfg, seeds)
    ]
    return records_machine(evaluations)


def _cell(value: float, ci: Sequence[float]) -> dict[str, Any]:
    return {"mean": value, "ci95": list(ci)}


def sweep_results(
    experiment: Experiment, out: Path, envs: Sequence[str], seeds: int, overrides: dict[str, Any]
) -> dict[str, Any]:
    """The ``sweeps/<parameter>.json`` content: per env and value, the meta-policy's option shares and return."""
    data: dict[str, Any] = {
        "parameter": experiment.parameter,
        "values": list(experiment.values),
        "envs": {},
        "average": {},
        "episodes_per_seed": _episodes(overrides),
        "machine": grid_machine(experiment, out, envs, seeds, overrides),
    }
    per_seed: dict[str, dict[str, dict[int, dict[str, Any]]]] = {}
    for env in envs:
        data["envs"][env] = {}
        for value in experiment.values:
            cfg = experiment.config(env, value, overrides)
            evaluations = finished_evaluations(out, cfg, seeds)
            if not evaluations:
                continue
            methods = summarise_methods([e for _, e in evaluations])
            meta = methods["meta"]
            entry = {
                "option_pct": meta["option_pct"],
                "option_pct_ci95": meta["option_pct_ci95"],
                "mean_return": meta["mean"],
                "ci95": meta["ci95"],
                "seeds": [s for s, _ in evaluations],
                "best_fixed": max(OPTIONS, key=lambda o: methods[o]["mean"]),
            }
            entry["best_fixed_return"] = methods[entry["best_fixed"]]["mean"]
            if "oracle" in methods:
                entry["oracle_return"] = methods["oracle"]["mean"]
                entry["oracle_ci95"] = methods["oracle"]["ci95"]
            data["envs"][env][str(value)] = entry
            per_seed.setdefault(str(value), {})[env] = {s: e["methods"]["meta"] for s, e in evaluations}
    for value, by_env in per_seed.items():  # average over envs, per seed present in every env
        if len(by_env) < len(envs):
            continue
        common = sorted(set.intersection(*(set(v) for v in by_env.values())))
        if not common:
            continue
        shares = {o: [float(np.mean([by_env[e][s]["option_pct"][o] for e in by_env])) for s in common] for o in OPTIONS}
        data["average"][value] = {
            "option_pct": {o: float(np.mean(v)) for o, v in shares.items()},
            "option_pct_ci95": {o: list(bootstrap_ci(v)) for o, v in shares.items()},
            "seeds": common,
            "envs": sorted(by_env),
        }
    return data


def ablation_results(
    experiment: Experiment, out: Path, envs: Sequence[str], seeds: int, overrides: dict[str, Any]
) -> dict[str, Any]:
    """``ablations.json``: per env, per ablation, the meta-policy in summary.json's method layout."""
    data: dict[str, Any] = {
        "envs": {},
        "episodes_per_seed": _episodes(overrides),
        "machine": grid_machine(experiment, out, envs, seeds, overrides),
    }
    for env in envs:
        data["envs"][env] = {}
        for value in experiment.values:
            evaluations = finished_evaluations(out, experiment.config(env, value, overrides), seeds)
            if evaluations:
                meta = summarise_methods([e for _, e in evaluations])["meta"]
                data["envs"][env][value] = {**meta, "seeds": [s for s, _ in evaluations]}
    return data


ABLATION_COLUMNS = (
    ("none", "Full method"),
    ("distance", "w/o distance"),
    ("history", "w/o history"),
    ("previous_action", "w/o previous action"),
    ("uncertainty", "w/o uncertainty"),
)


def table3(data: dict[str, Any], latex: bool = False) -> str:
    """Table 3 (ablations) with an Average row; bold where the CI overlaps the best of the row."""
    rows = []
    for env, by_value in data["envs"].items():
        if by_value:
            rows.append((title(env), by_value))
    names = [v for v, _ in ABLATION_COLUMNS]
    average: dict[str, Any] = {}
    for value in names:
        per_seed: dict[int, list[float]] = {}
        for _, by_value in rows:
            if value in by_value:
                for seed, mean in zip(by_value[value]["seeds"], by_value[value]["per_seed_mean"], strict=True):
                    per_seed.setdefault(seed, []).append(mean)
        complete = [float(np.mean(v)) for v in per_seed.values() if len(v) == len(rows)]
        if complete and rows:
            average[value] = {
                "mean": float(np.mean(complete)),
                "ci95": list(bootstrap_ci(complete)),
                "seeds": len(complete),
            }
    if average:
        rows.append(("Average", average))
    header = ["Environment", *[label for _, label in ABLATION_COLUMNS]]
    out_rows = []
    for name, by_value in rows:
        present = [v for v in names if v in by_value]
        bold = bold_set(by_value, present) if present else set()
        cells = []
        for value in names:
            if value not in by_value:
                cells.append("n/a")
                continue
            mean, (lo, hi) = by_value[value]["mean"], by_value[value]["ci95"]
            text = f"{mean:.1f}"
            if latex:
                text = f"\\textbf{{{text}}}" if value in bold else text
                cells.append(f"{text} [{mean - lo:.1f}, {hi - mean:.1f}]")
            else:
                text = f"**{text}**" if value in bold else text
                cells.append(f"{text} [{mean - lo:.1f}, {hi - mean:.1f}]")
        out_rows.append([name, *cells])
    if latex:
        return latex_table(header, out_rows, "Average episode return without each meta-observation component.")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in out_rows]
    return "\n".join(lines) + "\n"


def latex_table(header: Sequence[str], rows: Sequence[Sequence[str]], caption: str) -> str:
    """A booktabs table (``\\usepackage{booktabs}``)."""

    def escape(text: str) -> str:
        return text.replace("_", "\\_").replace("%", "\\%")

    lines = [
        "\\begin{table}[h]",
        "\\centering",
        "\\small",
        "\\begin{tabular}{l" + "c" * (len(header) - 1) + "}",
        "\\toprule",
        " & ".join(f"\\textbf{{{escape(h)}}}" for h in header) + " \\\\",
        "\\midrule",
    ]
    lines += [" & ".join(escape(c) if "\\textbf" not in c else c for c in row) + " \\\\" for row in rows]
    lines += ["\\bottomrule", "\\end{tabular}", f"\\caption{{{escape(caption)}}}", "\\end{table}"]
    return "\n".join(lines) + "\n"


def joint_results(
    experiment: Experiment, out: Path, env: str, seeds: int, overrides: dict[str, Any], bins: int = 20
) -> dict[str, Any] | None:
    """``joint_training/<env>.json``: training curves binned by PPO steps, mean and 95% CI across seeds."""
    cfg = experiment.config(env, True, overrides)
    curves = []
    for seed in range(seeds):
        path = run_dir(out, cfg, seed) / "train.json"
        if path.exists():
            curves.append(json.loads(path.read_text()))
    if not curves:
        return None
    total = max(c["timesteps"] for c in curves)
    ends, pooled = rebin([curve_of(c) for c in curves], total, bins)
    data: dict[str, Any] = {"env": env, "steps": ends, "seeds": len(curves)}
    for key in ("mean_return", "reactive_pct", "mean_uncertainty"):
        matrix = pooled[key]
        means: list[float | None] = []
        lower: list[float | None] = []
        upper: list[float | None] = []
        for b in range(bins):
            values = [v for v in matrix[:, b] if not np.isnan(v)]
            if values:
                lo, hi = bootstrap_ci(values)
                means.append(float(np.mean(values)))
                lower.append(lo)
                upper.append(hi)
            else:
                means.append(None)
                lower.append(None)
                upper.append(None)
        data[key] = {"mean": means, "ci95_low": lower, "ci95_high": upper}
    evaluations = finished_evaluations(out, cfg, seeds)
    if evaluations:
        meta = summarise_methods([e for _, e in evaluations])["meta"]
        data["evaluation"] = {"mean_return": meta["mean"], "ci95": meta["ci95"], "option_pct": meta["option_pct"]}
    return data


def worsening_results(
    experiment: Experiment, out: Path, env: str, seeds: int, overrides: dict[str, Any]
) -> dict[str, Any]:
    """``worsening/<env>.json``: per degradation level, option shares before (converged policy) and after fine-tuning."""
    data: dict[str, Any] = {"env": env, "levels": {}}
    for value in experiment.values:
        cfg = experiment.config(env, value, overrides)
        evaluations = finished_evaluations(out, cfg, seeds)
        if not evaluations:
            continue
        methods = summarise_methods([e for _, e in evaluations])
        entry: dict[str, Any] = {"seeds": [s for s, _ in evaluations]}
        for key in ("meta_before", "meta_undegraded", "meta"):
            if key in methods:
                entry[key] = {
                    "mean_return": methods[key]["mean"],
                    "ci95": methods[key]["ci95"],
                    "option_pct": methods[key]["option_pct"],
                    "option_pct_ci95": methods[key]["option_pct_ci95"],
                }
        data["levels"][str(value)] = entry
    return data


# -- figures --------------------------------------------------------------------------------------


COLOURS = {"reactive": "#1b9e77", "short": "#d95f02", "medium": "#7570b3", "long": "#e7298a"}


def _figure_path(out: Path, name: str) -> Path:
    return out / "figures" / f"{name}.png"


def _caption(fig: Any, text: str) -> None:
    """The figure's provenance (seeds, episodes, machine, command) under the panels."""
    import textwrap

    width = max(60, int(fig.get_figwidth() * 16))
    fig.text(0.01, 0.0, textwrap.fill(text, width), fontsize=7, va="top", ha="left")


def _save(fig: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))


def sweep_figure(data: dict[str, Any], out: Path, footer: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = [e for e, v in data["envs"].items() if v]
    panels = [("average", "Average over envs", data["average"])] + [(e, title(e), data["envs"][e]) for e in envs]
    fig, axes = plt.subplots(2, len(panels), figsize=(3.2 * len(panels), 6.0), squeeze=False)
    values = [str(v) for v in data["values"]]
    for column, (_, name, by_value) in enumerate(panels):
        ax = axes[0][column]
        xs = [i for i, v in enumerate(values) if v in by_value]
        for option in OPTIONS:
            ys = [by_value[values[i]]["option_pct"][option] for i in xs]
            lo = [by_value[values[i]]["option_pct_ci95"][option][0] for i in xs]
            hi = [by_value[values[i]]["option_pct_ci95"][option][1] for i in xs]
            ax.plot(xs, ys, "o-", color=COLOURS[option], label=option)
            ax.fill_between(xs, lo, hi, color=COLOURS[option], alpha=0.2)
        ax.set_xticks(range(len(values)), values)
        ax.set_ylim(-2, 102)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel(data["parameter"])
        if column == 0:
            ax.set_ylabel("meta-actions (%)")
            ax.legend(fontsize=7)
        ax = axes[1][column]
        if column == 0:
            ax.axis("off")  # a return averaged over envs would mix scales
            continue
        ys = [by_value[values[i]]["mean_return"] for i in xs]
        lo = [by_value[values[i]]["ci95"][0] for i in xs]
        hi = [by_value[values[i]]["ci95"][1] for i in xs]
        ax.plot(xs, ys, "o-", color="black", label="meta-policy")
        ax.fill_between(xs, lo, hi, color="black", alpha=0.15)
        oracle = [i for i in xs if "oracle_return" in by_value[values[i]]]
        if oracle:
            ax.plot(oracle, [by_value[values[i]]["oracle_return"] for i in oracle], "s--", color="grey", label="oracle")
        ax.plot(xs, [by_value[values[i]]["best_fixed_return"] for i in xs], "x:", color="tab:blue", label="best fixed")
        ax.set_xticks(range(len(values)), values)
        ax.set_xlabel(data["parameter"])
        if column == 1:
            ax.set_ylabel("episode return")
            ax.legend(fontsize=7)
    fig.tight_layout()
    _caption(fig, footer)
    path = _figure_path(out, f"sweep_{data['parameter']}")
    _save(fig, path)
    plt.close(fig)
    return path


def joint_figure(curves: list[dict[str, Any]], out: Path, footer: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = (("mean_return", "return"), ("reactive_pct", "reactive (%)"), ("mean_uncertainty", "mean uncertainty"))
    fig, axes = plt.subplots(len(keys), len(curves), figsize=(3.6 * len(curves), 7.5), squeeze=False)
    for column, data in enumerate(curves):
        for row, (key, label) in enumerate(keys):
            ax = axes[row][column]
            points = [
                (s, m, lo, hi)
                for s, m, lo, hi in zip(
                    data["steps"], data[key]["mean"], data[key]["ci95_low"], data[key]["ci95_high"], strict=True
                )
                if m is not None
            ]
            if points:
                steps, means, lows, highs = (list(v) for v in zip(*points, strict=True))
                ax.plot(steps, means, color="black")
                ax.fill_between(steps, lows, highs, color="black", alpha=0.15)
            if row == 0:
                ax.set_title(f"{title(data['env'])} ({data['seeds']} seeds)", fontsize=10)
            if column == 0:
                ax.set_ylabel(label)
            if row == len(keys) - 1:
                ax.set_xlabel("PPO meta-steps")
    fig.tight_layout()
    _caption(fig, footer)
    path = _figure_path(out, "joint_training")
    _save(fig, path)
    plt.close(fig)
    return path


def worsening_figure(results: list[dict[str, Any]], out: Path, footer: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(3.8 * len(results), 3.4), squeeze=False)
    for column, data in enumerate(results):
        ax = axes[0][column]
        levels = list(data["levels"])
        for offset, (key, style) in enumerate((("meta_before", "o--"), ("meta", "s-"))):
            xs = [i for i, v in enumerate(levels) if key in data["levels"][v]]
            ys = [data["levels"][levels[i]][key]["option_pct"]["reactive"] for i in xs]
            label = "converged policy, degraded ensemble" if key == "meta_before" else "after fine-tuning"
            ax.plot([x + 0.05 * offset for x in xs], ys, style, label=label)
        ax.set_xticks(range(len(levels)), levels)
        ax.set_xlabel("weight-noise level (x weight std)")
        ax.set_ylabel("reactive meta-actions (%)")
        ax.set_ylim(-2, 102)
        ax.set_title(title(data["env"]), fontsize=10)
        if column == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    _caption(fig, footer)
    path = _figure_path(out, "worsening")
    _save(fig, path)
    plt.close(fig)
    return path


def environments_figure(out: Path, envs: Sequence[str] | None = None) -> Path:
    """One rendered image per env (its first task's start), side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wtp_sim import make_env

    names = list(envs or env_names())
    fig, axes = plt.subplots(1, len(names), figsize=(3.0 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        env = make_env(name, render_mode="rgb_array")
        env.reset(seed=0, options={"task": 0})
        ax.imshow(env.render())
        ax.set_title(title(name), fontsize=11)
        ax.axis("off")
        env.close()
    fig.tight_layout()
    path = _figure_path(out, "environments")
    _save(fig, path)
    plt.close(fig)
    return path


# -- report ------------------------------------------------------------------------------------------


def command_of(experiment: Experiment, seeds: int, overrides: dict[str, Any]) -> str:
    """The command that makes (and resumes) the experiment with these settings."""
    flags = [f"--seeds {seeds}"] + [
        f"--{k.replace('_', '-')} {','.join(map(str, v)) if isinstance(v, (tuple, list)) else v}"
        for k, v in sorted(overrides.items())
    ]
    return f"python -m training experiment run {experiment.name} " + " ".join(flags)


def _footer(experiment: Experiment, seeds: int, overrides: dict[str, Any], counts: str, machine: str) -> str:
    return (
        f"{experiment.description}. Up to {seeds} seeds per point ({counts}), {_episodes(overrides)} evaluation "
        f"episodes per seed; machine: {machine}. Command: {command_of(experiment, seeds, overrides)}"
    )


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
    episodes = _episodes(overrides)
    shown = overrides if names == experiment.env_list() else {**overrides, "envs": names}  # for the command line
    made: list[Path] = []
    machine = grid_machine(experiment, out, names, seeds, overrides)
    if experiment.name == "ablations":
        data = ablation_results(experiment, out, names, seeds, overrides)
        write_json(out / "ablations.json", data)
        footer = _footer(experiment, seeds, shown, _count(data["envs"]), machine)
        write_text(
            out / "table3.md", "# Table 3: ablations (average episode return)\n\n" + table3(data) + "\n" + footer + "\n"
        )
        write_text(out / "table3.tex", table3(data, latex=True))
        made += [out / "ablations.json", out / "table3.md", out / "table3.tex"]
    elif experiment.name in SWEEPS:
        data = sweep_results(experiment, out, names, seeds, overrides)
        path = out / "sweeps" / f"{experiment.parameter}.json"
        write_json(path, data)
        made += [path, sweep_figure(data, out, _footer(experiment, seeds, shown, _count(data["envs"]), machine))]
    elif experiment.name == "joint_training":
        curves = [c for env in names if (c := joint_results(experiment, out, env, seeds, overrides))]
        for data in curves:
            path = out / "joint_training" / f"{data['env']}.json"
            write_json(path, data)
            made.append(path)
        if curves:
            counts = ", ".join(f"{c['env']} {c['seeds']}" for c in curves)
            made.append(joint_figure(curves, out, _footer(experiment, seeds, shown, counts, machine)))
    elif experiment.name == "worsening":
        results = [worsening_results(experiment, out, env, seeds, overrides) for env in names]
        for data in results:
            path = out / "worsening" / f"{data['env']}.json"
            write_json(path, data)
            made.append(path)
        counts = ", ".join(
            f"{d['env']} {min((len(v['seeds']) for v in d['levels'].values()), default=0)}" for d in results
        )
        if any(d["levels"] for d in results):
            made.append(
                worsening_figure(
                    [d for d in results if d["levels"]], out, _footer(experiment, seeds, shown, counts, machine)
                )
            )
    arguments = {"envs": names, "seeds": seeds, "overrides": overrides}
    update_index(out, experiment.name, made, seeds, episodes, command_of(experiment, seeds, shown), machine, arguments)
    return f"{experiment.name}: wrote {', '.join(str(p) for p in made) or 'nothing (no finished run yet)'}"


def _episodes(overrides: dict[str, Any] | None) -> int:
    return int((overrides or {}).get("episodes", ExperimentConfig.episodes))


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


def run_seconds(seed_dir: Path) -> float | None:
    """PPO + evaluation seconds of one finished run (``train.json``, ``eval.json``); None if not finished."""
    try:
        train = json.loads((seed_dir / "train.json").read_text())
        evaluation = json.loads((seed_dir / "eval.json").read_text())
        return float(train["wall_time_s"]) + float(evaluation["wall_time_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return None  # not finished (or written by an older version): not a measurement


def measured_run_s(out: Path, cfg: ExperimentConfig) -> list[float]:
    """PPO + evaluation seconds of every finished seed of ``cfg``'s run folder."""
    folder = run_dir(out, cfg, 0).parent
    times = [run_seconds(d) for d in sorted(folder.glob("seed_*"))] if folder.is_dir() else []
    return [t for t in times if t is not None]


def joint_cost_ratio(out: Path, envs: Sequence[str]) -> tuple[float, list[str]]:
    """Mean of (joint-training PPO time / median default PPO time) over the envs where both were measured, and those."""
    ratios, used = [], []
    for env in envs:
        path = out / env / "summary.json"
        if not path.exists():
            continue
        summary = json.loads(path.read_text())
        default_ppo = [v for v in summary["stage_time_s"].get("ppo", []) if v]
        joint = [
            json.loads(p.read_text())["wall_time_s"]
            for p in sorted((out / env / "runs").glob("*_joint/seed_*/train.json"))
        ]
        if default_ppo and joint:
            ratios.append(float(np.mean(joint)) / float(np.median(default_ppo)))
            used.append(env)
    return (float(np.mean(ratios)) if ratios else 1.0), used


def measured_unmemoised_s(out: Path, env: str) -> list[float]:
    """PPO + evaluation seconds of every finished noisy run of a continuous env (any noise value)."""
    times = []
    for config_path in sorted((out / env / "runs").glob("*/seed_*/config.json")):
        try:
            cfg = ExperimentConfig.from_dict(json.loads(config_path.read_text())["config"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if not memoises(cfg) and not cfg.joint_training and cfg.worsen == 0.0:
            measured = run_seconds(config_path.parent)
            if measured is not None:
                times.append(measured)
    return times


def estimate(
    experiment: Experiment,
    out: Path,
    envs: Sequence[str] | None,
    seeds: int,
    cores: int,
    overrides: dict[str, Any] | None = None,
) -> str:
    """The experiment's compute, projected from runs already measured in ``out``.

    A run left costs the mean measured PPO + evaluation time of the finished seeds of the same
    config when there are any; otherwise it is projected from the default runs' stage times in
    ``out/<env>/summary.json`` (their median; PPO scaled by its budget, plus an evaluation), and a joint-training
    run's PPO also by the joint/default ratio measured on other envs (the ensemble is cloned after
    every rollout). A noisy run of a continuous env memoises nothing while
    its default run memoises (``memo_caches``), so with no finished seed of its own it costs the
    mean of the env's finished noisy runs of any noise value, if there are any (Navigation's: about
    3x its default run). A run whose ensemble is new (a new ID fraction, or a new seed) also costs a
    behaviour cloning. Finished runs count as free. Wall time assumes ``cores`` busy workers.
    """
    lines = [
        f"{experiment.name}: {seeds} seeds on {cores} cores, projected from the runs measured in {out}",
        "",
        "| env | runs | left | projected from | core-hours left | wall hours left |",
        "|---|---|---|---|---|---|",
    ]
    total = 0.0
    notes: list[str] = []
    for env in experiment.env_list(envs):
        path = out / env / "summary.json"
        if not path.exists():
            lines.append(f"| {env} | | | no default run in {out} to project from | | |")
            continue
        summary = json.loads(path.read_text())
        stages = summary["stage_time_s"]
        # the median: one seed trained on a busy machine or by older code (Fetch's first two seeds,
        # before the exact memos, took 5x the PPO time of the others) does not set the projection
        median = {name: float(np.median([v for v in stages.get(name, []) if v] or [0.0])) for name in STAGES}
        default_steps = summary["config"]["timesteps"]
        runs = grid(experiment, [env], seeds, overrides)
        joint_ratio: tuple[float, list[str]] | None = None  # measured on the other envs, once per env
        seen_ensembles = set()
        left = 0
        seconds = 0.0
        from_measured = from_default = from_noisy = 0
        measured_by_config: dict[str, list[float]] = {}
        noisy: list[float] | None = None  # the env's finished noisy runs, read once
        for cfg, seed in runs:
            if (run_dir(out, cfg, seed) / "eval.json").exists():
                continue
            left += 1
            tag = cfg.run_tag()
            if tag not in measured_by_config:
                measured_by_config[tag] = measured_run_s(out, cfg)
            measured = measured_by_config[tag]
            if not measured and not memoises(cfg):
                if noisy is None:
                    noisy = measured_unmemoised_s(out, env)
                measured = noisy
                from_noisy += bool(measured)
            if measured:
                seconds += float(np.mean(measured))
                from_measured += 1
            else:
                ppo = median["ppo"] * (cfg.timesteps or default_steps) / default_steps
                if cfg.joint_training:
                    ratio, used = joint_ratio or joint_cost_ratio(out, [e for e in env_names() if e != env])
                    joint_ratio = ratio, used
                    ppo *= ratio
                    note = f"joint/default PPO ratio {ratio:.1f} measured on {', '.join(used) or 'no env (1.0)'}"
                    if note not in notes:
                        notes.append(note)
                seconds += ppo + median["evaluation"]
                if cfg.worsen > 0.0:
                    seconds += median["evaluation"] * 2 / 5  # the two extra evaluations of the meta-policy
                from_default += 1
            key = cfg.ensemble_tag(seed)
            if key not in seen_ensembles and not ensemble_exists(out, cfg, seed):
                seconds += median["behaviour_cloning"]
            seen_ensembles.add(key)
        total += seconds
        parts = [
            (from_measured - from_noisy, "finished seeds of its config"),
            (from_noisy, "finished noisy runs of other noise values"),
            (from_default, "the default runs"),
        ]
        source = ", ".join(f"{n} from {what}" for n, what in parts if n) or "-"
        lines.append(
            f"| {env} | {len(runs)} | {left} | {source} | {seconds / 3600:.1f} | {seconds / 3600 / cores:.1f} |"
        )
    lines.append(f"| all | | | | {total / 3600:.1f} | {total / 3600 / cores:.1f} |")
    lines += [f"\nJoint-training runs with no finished seed: {note}." for note in notes]
    return "\n".join(lines)


def spent(
    experiment: Experiment,
    out: Path,
    envs: Sequence[str] | None,
    seeds: int,
    overrides: dict[str, Any] | None = None,
) -> str:
    """The compute the experiment's finished runs in ``out`` took, per env (the ``experiment spent`` table).

    A run counts its PPO and evaluation time (``train.json``, ``eval.json``; Table 1's default runs,
    shared by every experiment, are counted too), and an ensemble the grid needed beyond the
    default one (a new ID fraction) its behaviour cloning (``bc_wall_time_s`` of its report).
    """
    from training.pipeline import ensemble_path

    lines = [
        f"{experiment.name}: compute of the finished runs in {out} (up to {seeds} seeds)",
        "",
        "| env | runs finished | PPO + evaluation core-hours | behaviour cloning core-hours |",
        "|---|---|---|---|",
    ]
    totals = [0, 0.0, 0.0]
    for env in experiment.env_list(envs):
        finished, run_s, bc_s = 0, 0.0, 0.0
        default_tags = {ExperimentConfig(env=env, **(overrides or {})).ensemble_tag(seed) for seed in range(seeds)}
        cloned: set[str] = set()
        for cfg, seed in grid(experiment, [env], seeds, overrides):
            seconds = run_seconds(run_dir(out, cfg, seed))
            if seconds is not None:
                finished, run_s = finished + 1, run_s + seconds
            tag = cfg.ensemble_tag(seed)
            report_path = ensemble_path(out, cfg, seed).with_suffix(".json")
            if tag not in default_tags and tag not in cloned and report_path.exists():
                cloned.add(tag)
                bc_s += float(json.loads(report_path.read_text()).get("bc_wall_time_s", 0.0))
        lines.append(f"| {env} | {finished} | {run_s / 3600:.2f} | {bc_s / 3600:.2f} |")
        totals = [totals[0] + finished, totals[1] + run_s, totals[2] + bc_s]
    lines.append(f"| all | {totals[0]} | {totals[1] / 3600:.2f} | {totals[2] / 3600:.2f} |")
    return "\n".join(lines)


STAGES = ("behaviour_cloning", "ppo", "evaluation")


def ensemble_exists(out: Path, cfg: ExperimentConfig, seed: int) -> bool:
    from training.pipeline import ensemble_path

    return ensemble_path(out, cfg, seed).exists()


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
