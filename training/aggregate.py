"""What an experiment's finished runs add up to: per env and value, the meta-policy's returns and
option shares with 95% CIs (sweeps), Table 3 (ablations), binned curves (joint training) and
worsening's before/after shares. Pure functions of the records below ``out``."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from training.artefacts import run_dir
from training.config import ExperimentConfig
from training.curves import curve_of, rebin
from training.reproduce import records_machine
from training.stats import OPTIONS, bold_set, bootstrap_ci, summarise_methods, title

if TYPE_CHECKING:
    from training.experiments import Experiment


@dataclass(frozen=True)
class Report:
    """One ``experiment report``: the experiment, the records it reads and what its outputs say of them."""

    experiment: Experiment
    out: Path
    envs: list[str]
    seeds: int
    """Seeds per point looked for (fewer may have finished)."""
    overrides: dict[str, Any]
    footer: Callable[[str], str]
    """Provenance line of a table or figure, given its seed counts (``_count``)."""

    @property
    def episodes(self) -> int:
        return int(self.overrides.get("episodes", ExperimentConfig.episodes))

    @property
    def machine(self) -> str:
        """The machines that made the grid's finished evaluations, as their records name them."""
        grid = self.experiment.grid(self.envs, 1, self.overrides)
        return records_machine([e for cfg, _ in grid for _, e in finished_evaluations(self.out, cfg, self.seeds)])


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


def _cell(value: float, ci: Sequence[float]) -> dict[str, Any]:
    return {"mean": value, "ci95": list(ci)}


def sweep_results(report: Report) -> dict[str, Any]:
    """The ``sweeps/<parameter>.json`` content: per env and value, the meta-policy's option shares and return."""
    experiment, out, envs, seeds, overrides = report.experiment, report.out, report.envs, report.seeds, report.overrides
    data: dict[str, Any] = {
        "parameter": experiment.parameter,
        "values": list(experiment.values),
        "envs": {},
        "average": {},
        "episodes_per_seed": report.episodes,
        "machine": report.machine,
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
    # The average covers the envs whose sweep is whole (every value finished) once there is one: an
    # env run in part (one value so far) shows in its own panel but would otherwise drop every value
    # it lacks from the average, and with it the claims read off the average.
    whole = [env for env in envs if len(data["envs"][env]) == len(experiment.values)] or list(envs)
    if partial := [env for env in envs if data["envs"][env] and env not in whole]:
        data["partial_envs"] = partial
    for value, every_env in per_seed.items():  # average over those envs, per seed present in every one
        by_env = {env: every_env[env] for env in whole if env in every_env}
        if len(by_env) < len(whole):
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


def ablation_results(report: Report) -> dict[str, Any]:
    """``ablations.json``: per env, per ablation, the meta-policy in summary.json's method layout."""
    experiment, out, envs, seeds, overrides = report.experiment, report.out, report.envs, report.seeds, report.overrides
    data: dict[str, Any] = {"envs": {}, "episodes_per_seed": report.episodes, "machine": report.machine}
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


def joint_results(report: Report, env: str, bins: int = 20) -> dict[str, Any] | None:
    """``joint_training/<env>.json``: training curves binned by PPO steps, mean and 95% CI across seeds."""
    out, seeds = report.out, report.seeds
    cfg = report.experiment.config(env, True, report.overrides)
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


def worsening_results(report: Report, env: str) -> dict[str, Any]:
    """``worsening/<env>.json``: per degradation level, option shares before (converged policy) and after fine-tuning."""
    data: dict[str, Any] = {"env": env, "levels": {}}
    for value in report.experiment.values:
        cfg = report.experiment.config(env, value, report.overrides)
        evaluations = finished_evaluations(report.out, cfg, report.seeds)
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
