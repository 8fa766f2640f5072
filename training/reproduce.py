"""What ``reproduce`` writes: ``summary.json`` of a configuration over its seeds, and Table 1 and Table 2.

``reproduce`` is the registry's ``table1`` entry (:data:`training.experiments.EXPERIMENTS`) on the
one runner (:func:`training.experiment_run.reproduce`); its report writes with these functions,
from the records alone (the same on any machine). The ``tables`` command, ``records check`` and
the oracle-bound rewrite use them too.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from training.artefacts import ArtefactError, machine_description, run_dir, seed_record
from training.config import ExperimentConfig
from training.figures import table1_figure
from training.stats import gain_share, outlier_seeds, summarise_methods, table1, table2
from wtp_meta.atomic import write_json, write_text
from wtp_sim import env_names

__all__ = [
    "machine_description",
    "records_machine",
    "summarise",
    "summary_of",
    "tables_text",
    "write_summary",
    "write_tables",
]


def write_summary(out: Path, cfg: ExperimentConfig, seeds: list[int]) -> list[Path]:
    """``summary.json`` of ``cfg`` over ``seeds`` in its run folder (``<env>/runs/<tag>/``); returns what it wrote.

    Only the env's default configuration (``ExperimentConfig.is_default``: a sweep value or an
    ablation is not) also becomes ``<env>/summary.json``, which ``table1.md`` / ``table2.md`` are
    rebuilt from (:func:`write_tables`); another config gets its two tables in its run folder.
    """
    folder = run_dir(out, cfg, seeds[0]).parent
    summary = summarise(out, cfg, seeds)
    write_json(folder / "summary.json", summary)
    if cfg.is_default():  # Table 1 and Table 2 report the default configuration only
        write_json(out / cfg.env / "summary.json", summary)
        return [folder / "summary.json", out / cfg.env / "summary.json"]
    _write_tables(folder, [summary])
    return [folder / "summary.json", folder / "table1.md", folder / "table2.md"]


def summary_of(out: Path, cfg: ExperimentConfig) -> dict[str, Any]:
    """The ``summary.json`` that :func:`write_summary` wrote for ``cfg`` (in its run folder)."""
    return json.loads((run_dir(out, cfg, 0).parent / "summary.json").read_text())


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
    """Rebuild ``table1.md``/``table2.md`` from the ``<env>/summary.json`` files in ``out`` (:func:`tables_text`),
    and Table 1's figure, ``figures/table1.png``."""
    first, second = tables_text(out, envs)
    write_text(out / "table1.md", first)
    write_text(out / "table2.md", second)
    names = envs or [name for name in env_names() if (out / name / "summary.json").is_file()]
    table1_figure([json.loads((out / name / "summary.json").read_text()) for name in names], out)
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
