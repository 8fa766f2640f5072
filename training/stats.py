"""Aggregation across seeds: per-seed means, 95% percentile-bootstrap CIs, paper-style tables."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats as sps

from wtp_sim import env_class
from wtp_sim.interface.records import OPTIONS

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
        if not all(method in e["methods"] for e in evaluations):
            continue  # a continuous env's oracle interval, computed for some seeds only so far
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
        for key in ("mean_interruptions", "mean_collisions"):  # interruptible plans, moving worlds
            if any(key in m for m in per_seed):
                methods[method][key] = float(np.mean([m.get(key, 0.0) for m in per_seed]))
        if "mean_lower" in per_seed[0]:  # a certified interval (training.oracle_bound), not an exact value
            methods[method]["interval"] = [
                float(np.mean([m["mean_lower"] for m in per_seed])),
                float(np.mean([m["mean_upper"] for m in per_seed])),
            ]
            methods[method]["exact_share"] = float(np.mean([m["exact_share"] for m in per_seed]))
            methods[method]["budget"] = per_seed[0]["budget"]
    return methods


FIXED = OPTIONS
"""The fixed-option baselines (always reactive / short / medium / long)."""


def gain_share(methods: dict[str, Any]) -> dict[str, Any] | None:
    """The share of the achievable gain the meta-policy gets: ``(meta - best fixed) / (oracle - best fixed)``.

    From the means over seeds, with the best fixed baseline by mean; also per seed (each seed's
    own best fixed baseline). None without an oracle; the share itself is None when the oracle
    is no better than the best fixed baseline (nothing to gain).
    """
    if "oracle" not in methods:
        return None
    best = max(FIXED, key=lambda n: methods[n]["mean"])
    room = methods["oracle"]["mean"] - methods[best]["mean"]
    per_seed = []
    for i, meta in enumerate(methods["meta"]["per_seed_mean"]):
        best_i = max(methods[n]["per_seed_mean"][i] for n in FIXED)
        room_i = methods["oracle"]["per_seed_mean"][i] - best_i
        per_seed.append((meta - best_i) / room_i if room_i > 1e-9 else None)
    result = {
        "share": (methods["meta"]["mean"] - methods[best]["mean"]) / room if room > 1e-9 else None,
        "best_fixed": best,
        "room": room,
        "per_seed": per_seed,
    }
    if "interval" in methods["oracle"]:
        result["interval"] = share_interval(
            methods["meta"]["mean"], methods[best]["mean"], methods["oracle"]["interval"]
        )
    return result


def share_interval(meta: float, best: float, oracle: Sequence[float]) -> list[float | None]:
    """The gain share's range when the oracle's return is only known to lie in ``oracle`` = [lower,
    upper]: the share falls as the oracle rises, so its least value is at the upper end and its
    greatest at the lower end (None: unbounded, the lower end no better than the best fixed baseline)."""
    lower, upper = oracle
    least = (meta - best) / (upper - best) if upper - best > 1e-9 else None
    most = (meta - best) / (lower - best) if lower - best > 1e-9 else None
    return [least, most]


def outlier_seeds(seeds: Sequence[int], means: Sequence[float]) -> list[int]:
    """Seeds whose mean lies far from the other seeds': more than ``max(3 x 1.4826 MAD, 10% of |median|)``
    from the median of the others (the MAD of the others; at least 4 seeds)."""
    if len(means) < 4:
        return []
    out = []
    for i, value in enumerate(means):
        others = np.delete(np.asarray(means, dtype=np.float64), i)
        median = float(np.median(others))
        spread = 1.4826 * float(np.median(np.abs(others - median)))
        if abs(value - median) > max(3.0 * spread, 0.1 * abs(median)):
            out.append(int(seeds[i]))
    return out


def bold_set(methods: dict[str, Any], names: Sequence[str]) -> set[str]:
    """The best method by mean return plus every method whose CI overlaps the best one's."""
    best = max(names, key=lambda n: methods[n]["mean"])
    lo, hi = methods[best]["ci95"]
    return {n for n in names if methods[n]["ci95"][1] >= lo and methods[n]["ci95"][0] <= hi}


def _cell(mean: float, ci: Sequence[float], bold: bool) -> str:
    text = f"{mean:.1f}"
    text = f"**{text}**" if bold else text
    return f"{text} [{mean - ci[0]:.1f}, {ci[1] - mean:.1f}]"


def _oracle_cell(oracle: dict[str, Any]) -> str:
    """The Oracle's Table 1 cell: mean and CI margins, then a certified interval's ends when it is one."""
    cell = _cell(oracle["mean"], oracle["ci95"], False)
    if "interval" in oracle:
        cell += f" ({oracle['interval'][0]:.1f} to {oracle['interval'][1]:.1f})"
    return cell


def _share_cell(share: dict[str, Any]) -> str:
    """The Gain share's Table 1 cell: the share, then its range when the oracle is an interval."""
    value = share.get("share")
    cell = "n/a" if value is None else f"{100 * value:.0f}%"
    if "interval" in share:
        least, most = share["interval"]
        low = "n/a" if least is None else f"{100 * least:.0f}%"
        high = "unbounded" if most is None else f"{100 * most:.0f}%"
        cell += f" ({low} to {high})"
    return cell


def title(env: str) -> str:
    """The env's name in tables and figures (``TaskEnv.title``)."""
    return env_class(env).title


def table1(summaries: Sequence[dict[str, Any]]) -> str:
    """Paper Table 1: mean episode return per method, CI margins in brackets, bold = overlaps best.

    Two columns beyond the paper: the optimal meta-policy (Oracle, a bound, not a competitor, so
    never bold) and the share of the achievable gain the meta-policy gets.
    """
    names = ("meta", *OPTIONS)
    header = "| Environment | Meta-policy | Reactive | Short | Medium | Long | Oracle | Gain share |"
    lines = [header, "|" + "---|" * 8]
    for s in summaries:
        methods = s["methods"]
        bold = bold_set(methods, names)
        cells = [_cell(methods[n]["mean"], methods[n]["ci95"], n in bold) for n in names]
        cells.append(_oracle_cell(methods["oracle"]) if "oracle" in methods else "n/a")
        cells.append(_share_cell(s.get("gain_share") or {}))
        lines.append(f"| {title(s['env'])} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        _footer(
            summaries,
            "Average episode return (time to plan and act). [lower, upper] are the 95% bootstrap CI margins. Oracle: "
            "the optimal meta-policy given the trained ensemble and the planner, computed exactly per task start "
            "(training/oracle.py; noise 0 only). Gain share: (meta - best fixed) / (oracle - best fixed).",
        )
    )
    budgets = sorted(
        {str(s["methods"]["oracle"]["budget"]) for s in summaries if "interval" in s["methods"].get("oracle", {})}
    )
    if budgets:
        lines += [
            "",
            "Oracle (a to b): for a continuous env the optimum is known only to lie in a certified interval "
            "(training/oracle_bound.py: A* over the options with an admissible heuristic, stopped after "
            f"{'/'.join(budgets)} expansions per task start); the Oracle is its midpoint, (a to b) the mean over "
            "seeds of its ends, and the Gain share's range in parentheses is the share at either end.",
        ]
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
    return "n/a" if value is None else f"{value:.3g}"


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
        text = (
            f"{s['env']}: seeds {s['seeds']}, {s['episodes_per_seed']} episodes/seed, {c['timesteps']} PPO steps, "
            f"alpha {c['alpha']}, noise {c['noise']}, ID fraction {c['id_fraction']}, ablation {c['ablation']}"
        )
        meta = s["methods"]["meta"]["per_seed_mean"]
        for seed in outlier_seeds(s["seeds"], meta):
            value = meta[list(s["seeds"]).index(seed)]
            others = [m for k, m in zip(s["seeds"], meta, strict=True) if k != seed]
            text += f"; seed {seed}'s meta-policy lies far outside the others ({value:.1f} vs median {float(np.median(others)):.1f})"
        parts.append(text)
    machine = summaries[0].get("machine", "") if summaries else ""
    return f"{what}\n\n" + "\n".join(f"- {p}" for p in parts) + (f"\n- machine: {machine}" if machine else "")


def runs_table(summaries: Sequence[dict[str, Any]]) -> str:
    """One row per run folder of an env: how a setting changed the meta-policy against the best fixed option."""
    lines = [
        "| run | seeds | meta | best fixed | oracle | meta reactive % | meta vs best fixed |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        methods = s["methods"]
        best = max(OPTIONS, key=lambda n: methods[n]["mean"])
        meta, fixed = methods["meta"], methods[best]
        if meta["ci95"][0] > fixed["ci95"][1]:
            verdict = "better, CIs apart"
        elif meta["ci95"][1] < fixed["ci95"][0]:
            verdict = "worse, CIs apart"
        else:
            verdict = "CIs overlap"
        oracle = methods.get("oracle")
        lines.append(
            f"| {Path(s.get('run_dir', '')).name or s['env']} | {len(s['seeds'])} | {_cell(meta['mean'], meta['ci95'], False)} | "
            f"{best} {_cell(fixed['mean'], fixed['ci95'], False)} | "
            f"{_cell(oracle['mean'], oracle['ci95'], False) if oracle else 'n/a'} | "
            f"{meta['option_pct']['reactive']:.1f} | {verdict} |"
        )
    return "\n".join(lines)
