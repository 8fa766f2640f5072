"""Aggregation across seeds: per-seed means, 95% percentile-bootstrap CIs, paper-style tables."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats as sps

from wtp_sim import env_class
from wtp_sim.records import OPTIONS

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0


def bootstrap_ci(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    """Percentile-bootstrap CI of the mean across seeds (fixed rng, 10,000 resamples).

    With a single value, or identical values, the interval collapses to that value.
    """
    data = np.asarray(values, dtype=np.float64)
    if len(data) == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    if len(data) == 1 or np.all(data == data[0]):
        return float(data.mean()), float(data.mean())
    result = sps.bootstrap(
        (data,),
        np.mean,
        n_resamples=BOOTSTRAP_RESAMPLES,
        confidence_level=confidence,
        method="percentile",
        rng=np.random.default_rng(BOOTSTRAP_SEED),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def summarise_methods(evaluations: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Combine per-seed ``eval.json`` contents into the ``methods`` block of summary.json."""
    methods: dict[str, Any] = {}
    for method in evaluations[0]["methods"]:
        per_seed = [e["methods"][method] for e in evaluations]
        means = [m["mean_return"] for m in per_seed]
        pct = {o: [m["option_pct"][o] for m in per_seed] for o in OPTIONS}
        methods[method] = {
            "per_seed_mean": means,
            "mean": float(np.mean(means)),
            "ci95": list(bootstrap_ci(means)),
            "success_rate": float(np.mean([m["success_rate"] for m in per_seed])),
            "mean_steps": float(np.mean([m["mean_steps"] for m in per_seed])),
            "option_pct": {o: float(np.mean(v)) for o, v in pct.items()},
            "option_pct_ci95": {o: list(bootstrap_ci(v)) for o, v in pct.items()},
        }
    return methods


def bold_set(methods: dict[str, Any], names: Sequence[str]) -> set[str]:
    """The best method by mean return plus every method whose CI overlaps the best one's."""
    best = max(names, key=lambda n: methods[n]["mean"])
    lo, hi = methods[best]["ci95"]
    return {n for n in names if methods[n]["ci95"][1] >= lo and methods[n]["ci95"][0] <= hi}


def _cell(mean: float, ci: Sequence[float], bold: bool) -> str:
    text = f"{mean:.1f}"
    text = f"**{text}**" if bold else text
    return f"{text} [{mean - ci[0]:.1f}, {ci[1] - mean:.1f}]"


def title(env: str) -> str:
    """The env's name in tables and figures (``TaskEnv.title``)."""
    return env_class(env).title


def table1(summaries: Sequence[dict[str, Any]]) -> str:
    """Paper Table 1: mean episode return per method, CI margins in brackets, bold = overlaps best."""
    names = ("meta", *OPTIONS)
    header = "| Environment | Meta-policy | Reactive | Short | Medium | Long |"
    lines = [header, "|" + "---|" * 6]
    for s in summaries:
        bold = bold_set(s["methods"], names)
        cells = [_cell(s["methods"][n]["mean"], s["methods"][n]["ci95"], n in bold) for n in names]
        lines.append(f"| {title(s['env'])} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        _footer(
            summaries, "Average episode return (time to plan and act). [lower, upper] are the 95% bootstrap CI margins."
        )
    )
    lines += [
        "",
        "Reactive ensemble uncertainty on held-out states, mean over seeds (ID seen = also in the training set;"
        " ID unseen = never trained on; the ID/OOD claim rests on ID unseen vs OOD):",
    ]
    for s in summaries:
        u = s["uncertainty"]
        lines.append(
            f"- {s['env']}: ID seen {_fmt(u.get('in_distribution_seen'))}, ID unseen "
            f"{_fmt(u.get('in_distribution_unseen'))}, OOD {_fmt(u['out_of_distribution'])}"
        )
    return "\n".join(lines) + "\n"


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4f}"


def table2(summaries: Sequence[dict[str, Any]]) -> str:
    """Paper Table 2: the meta-policy's option percentages, CI margins in brackets."""
    lines = ["| Environment | Reactive | Short | Medium | Long |", "|" + "---|" * 5]
    for s in summaries:
        meta = s["methods"]["meta"]
        cells = [_cell(meta["option_pct"][o], meta["option_pct_ci95"][o], False) for o in OPTIONS]
        lines.append(f"| {title(s['env'])} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(_footer(summaries, "Meta-action percentages of the trained meta-policy (share of meta-decisions)."))
    return "\n".join(lines) + "\n"


def _footer(summaries: Sequence[dict[str, Any]], what: str) -> str:
    parts = []
    for s in summaries:
        c = s["config"]
        parts.append(
            f"{s['env']}: seeds {s['seeds']}, {s['episodes_per_seed']} episodes/seed, {c['timesteps']} PPO steps, "
            f"alpha {c['alpha']}, noise {c['noise']}, ID fraction {c['id_fraction']}, ablation {c['ablation']}"
        )
    machine = summaries[0].get("machine", "") if summaries else ""
    return f"{what}\n\n" + "\n".join(f"- {p}" for p in parts) + (f"\n- machine: {machine}" if machine else "")
