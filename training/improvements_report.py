"""The ``improvements`` experiment's report (issue 22): per env, the paper's method against each
improvement kept apart from it, on the same seeds' tasks and episodes.

The rows are the experiment's variants (:data:`VARIANTS`): the paper's configuration (Table 1's
runs themselves), the bootstrapped ensemble (``--bootstrap true``), the stall feature
(``--stall true``), randomized prior functions (``--prior 3``: beta = 3, chosen once before any
run, in the range Osband et al. 2018 use; not tuned) and the same with each member's prior first
scaled to unit spread over the training states (``--prior 3 --prior-unit true``: beta = 3 in those
units, chosen with the raw prior's measurement (docs/oracle_gap.md), not tuned on any run). Each row: the meta-policy's mean return with its 95% CI over seeds, the best
fixed option and the oracle of the same runs, the gain share ``(meta - best fixed) / (oracle - best
fixed)`` (with its range where the oracle is a certified interval) and per seed, the reactive share,
and the ensemble's uncertainty quality (AUROC of unseen in-distribution against out-of-distribution
states; the share of OOD states where the ensemble is wrong yet less uncertain than the median ID
state). A row rests on the seeds finished so far; the table names them.

Outputs under ``--out``: ``improvements.json`` and ``improvements.md``. Pure functions of the records.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from training.aggregate import Report, finished_evaluations
from training.reproduce import summarise
from training.stats import FIXED, title
from wtp_meta.atomic import write_json, write_text

VARIANTS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("the paper's method", {}),
    ("bootstrapped ensemble", {"bootstrap": True}),
    ("stall feature", {"stall": True}),
    ("randomized prior functions", {"prior": 3.0}),
    ("randomized prior functions, unit-scaled", {"prior": 3.0, "prior_unit": True}),
)
"""(label, the settings that make the variant); the experiment's values are the settings."""

LABELS = {str(sorted(settings.items())): label for label, settings in VARIANTS}


def label_of(settings: dict[str, Any]) -> str:
    """The row label of a variant's settings."""
    return LABELS.get(str(sorted(settings.items())), ", ".join(f"{k} {v}" for k, v in sorted(settings.items())))


def improvement_results(report: Report) -> dict[str, Any]:
    """The ``improvements.json`` content: per env, per variant, the row's numbers (module docstring)."""
    data: dict[str, Any] = {"episodes_per_seed": report.episodes, "machine": report.machine, "envs": {}}
    for env in report.envs:
        rows = {}
        for settings in report.experiment.values:
            cfg = report.experiment.config(env, settings, report.overrides)
            seeds = [seed for seed, _ in finished_evaluations(report.out, cfg, report.seeds)]
            if not seeds:
                continue
            summary = summarise(report.out, cfg, seeds)
            methods, share = summary["methods"], summary["gain_share"]
            best = max(FIXED, key=lambda n: methods[n]["mean"])
            row: dict[str, Any] = {
                "settings": dict(settings),
                "seeds": seeds,
                "mean": methods["meta"]["mean"],
                "ci95": methods["meta"]["ci95"],
                "per_seed_mean": methods["meta"]["per_seed_mean"],
                "best_fixed": best,
                "best_fixed_return": methods[best]["mean"],
                "oracle_return": methods["oracle"]["mean"] if "oracle" in methods else None,
                "gain_share": share,
                "reactive_pct": methods["meta"]["option_pct"]["reactive"],
                "success_rate": methods["meta"]["success_rate"],
                "uncertainty_quality": summary["uncertainty"]["quality"],
                "run_dir": summary["run_dir"],
            }
            rows[label_of(settings)] = row
        data["envs"][env] = rows
    return data


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.0f}%"


def _share(share: dict[str, Any] | None) -> str:
    if share is None:
        return "n/a (no oracle)"
    cell = _pct(share.get("share"))
    if "interval" in share:
        least, most = share["interval"]
        cell += f" ({_pct(least)} to {'unbounded' if most is None else _pct(most)})"
    return cell


def improvement_table(data: dict[str, Any]) -> str:
    """One Markdown table per env with finished rows."""
    parts = []
    header = (
        "| | seeds | meta return [95% CI] | best fixed | oracle | gain share | per seed | reacting "
        "| AUROC unseen ID vs OOD | confidently wrong OOD |\n|---|---|---|---|---|---|---|---|---|---|"
    )
    for env, rows in data["envs"].items():
        if not rows:
            continue
        lines = [f"## {title(env)}\n", header]
        for label, row in rows.items():
            lo, hi = row["ci95"]
            oracle = "n/a" if row["oracle_return"] is None else f"{row['oracle_return']:.1f}"
            per_seed = ", ".join(_pct(v) for v in (row["gain_share"] or {}).get("per_seed", [])) or "n/a"
            quality = row["uncertainty_quality"]
            auroc = quality.get("auroc_unseen_id_vs_ood")
            wrong = quality.get("confidently_wrong_ood")
            lines.append(
                f"| {label} | {','.join(map(str, row['seeds']))} | {row['mean']:.1f} [{lo:.1f}, {hi:.1f}] "
                f"| {row['best_fixed']} {row['best_fixed_return']:.1f} | {oracle} | {_share(row['gain_share'])} "
                f"| {per_seed} | {row['reactive_pct']:.0f}% | {'n/a' if auroc is None else f'{auroc:.2f}'} "
                f"| {'n/a' if wrong is None else f'{100 * wrong:.1f}%'} |"
            )
        parts.append("\n".join(lines))
    return "\n\n".join(parts) if parts else "No finished run yet."


def improvement_outputs(report: Report) -> list[Path]:
    """``improvements.json`` and ``improvements.md``."""
    data = improvement_results(report)
    counts = "; ".join(
        f"{env}: " + ", ".join(f"{label} {len(row['seeds'])}" for label, row in rows.items())
        for env, rows in data["envs"].items()
        if rows
    )
    out = report.out
    write_json(out / "improvements.json", data)
    heading = "# The paper's method against each improvement (issue 22; not the paper's rows)\n\n"
    footer = report.footer(counts or "no finished run")
    write_text(out / "improvements.md", heading + improvement_table(data) + "\n\n" + footer + "\n")
    return [out / "improvements.json", out / "improvements.md"]
