"""The paper's claims about its experiments, checked against what the experiment reports wrote.

Each check reads only the JSON files the reports make (``sweeps/<parameter>.json``,
``ablations.json``, ``joint_training/<env>.json``) and says, with the numbers and the seeds they
rest on, whether the claim holds on this machine's runs. A claim whose experiment has not run yet
says so; nothing is forced to agree. ``results/README.md`` lists the verdicts under the index
(:func:`training.experiment_report.update_index`), so they follow every ``experiment report``.

The claims (paper, section 5.4-5.6):

* ID fraction: the reactive share rises with the ID fraction and reaches at least 90% when every
  task is in distribution;
* ID tracking: the reactive share "roughly tracks" the ID fraction; checked as: within
  ``ROUGHLY_POINTS`` points of 100 x the fraction at every value (the same reading of "roughly");
* alpha: the reactive share rises with the planning cost;
* plan mix: as alpha rises, the mix of plan lengths stays roughly constant, so the meta-policy
  plans less often rather than shorter; checked as: each horizon's share *of the plans*
  (env-averaged option shares) moves by at most ``ROUGHLY_POINTS`` points across the alphas
  (the paper gives no number; 15 points is this repository's reading of "roughly");
* noise and reacting: action noise pushes the meta-policy toward reacting (the reactive share
  rises with the noise);
* noise: action noise cuts long plans first (the long share falls from the lowest to the highest
  noise, and by more than the short and the medium share do);
* ablations: removing the history or the uncertainty costs more return than removing the
  distance or the previous action (the cost of an ablation is the full method's mean return
  minus the ablated one's, averaged over the envs that have both);
* joint training: while the ensemble keeps learning, the reactive share rises and the mean
  uncertainty falls (first against last bin of the training curves, averaged over envs).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


def _verdict(holds: bool) -> str:
    return "**holds**" if holds else "**does not hold**"


def _rising(values: Sequence[float]) -> bool:
    return all(b >= a for a, b in zip(values, values[1:], strict=False)) and values[-1] > values[0]


def _trend(values: Sequence[float]) -> str:
    """The verdict on "rises": at every step, only from the first to the last value, or not."""
    if _rising(values):
        return _verdict(True)
    if values[-1] > values[0]:
        return "**holds from the lowest to the highest value, not at every step**"
    return _verdict(False)


def _average_share(sweep: dict[str, Any], option: str) -> tuple[list[str], list[float], str]:
    """Values with an env-average, the average share of ``option`` at each, and what it rests on."""
    present = [str(v) for v in sweep["values"] if str(v) in sweep.get("average", {})]
    shares = [float(sweep["average"][v]["option_pct"][option]) for v in present]
    basis = ""
    if present:
        first = sweep["average"][present[0]]
        basis = f"{', '.join(first['envs'])}; {min(len(sweep['average'][v]['seeds']) for v in present)} seeds"
    return present, shares, basis


def _series(values: Sequence[str], shares: Sequence[float]) -> str:
    return ", ".join(f"{v}: {s:.1f}%" for v, s in zip(values, shares, strict=True))


def _sweep_shares(
    out: Path, parameter: str, name: str, option: str
) -> str | tuple[dict[str, Any], list[str], list[float], str]:
    """The sweep's env-averaged share of ``option`` per value, or the claim's line if it cannot be checked."""
    sweep = _load(out / "sweeps" / f"{parameter}.json")
    if sweep is None:
        return f"- {name}: not run yet (`experiment run {parameter}`)."
    values, shares, basis = _average_share(sweep, option)
    if len(values) < 2:
        return f"- {name}: too few finished points ({len(values)})."
    return sweep, values, shares, basis


def id_fraction_claim(out: Path) -> str:
    name = "Reactive share rises with the ID fraction and reaches >= 90% at ID fraction 1.0"
    found = _sweep_shares(out, "id_fraction", name, "reactive")
    if isinstance(found, str):
        return found
    _, values, shares, basis = found
    at_one = dict(zip(values, shares, strict=True)).get("1.0")
    holds = _rising(shares) and at_one is not None and at_one >= 90.0
    return f"- {name}: {_verdict(holds)}. Reactive share by ID fraction ({basis}): {_series(values, shares)}."


def _reactive_trend(out: Path, parameter: str, name: str) -> str:
    """The claim that the reactive share rises with the sweep's ``parameter``."""
    found = _sweep_shares(out, parameter, name, "reactive")
    if isinstance(found, str):
        return found
    _, values, shares, basis = found
    return f"- {name}: {_trend(shares)}. Reactive share by {parameter} ({basis}): {_series(values, shares)}."


def alpha_claim(out: Path) -> str:
    return _reactive_trend(out, "alpha", "Reactive share rises with the planning cost alpha")


ROUGHLY_POINTS = 15.0
"""Percentage points that count as "roughly": a horizon's share of the plans across alphas, the reactive
share against the ID fraction."""


def id_tracking_claim(out: Path) -> str:
    name = "The reactive share roughly tracks the ID fraction"
    found = _sweep_shares(out, "id_fraction", name, "reactive")
    if isinstance(found, str):
        return found
    _, values, shares, basis = found
    gaps = [share - 100.0 * float(v) for v, share in zip(values, shares, strict=True)]
    holds = max(abs(g) for g in gaps) <= ROUGHLY_POINTS
    text = ", ".join(f"{v}: {s:.1f}% ({g:+.1f})" for v, s, g in zip(values, shares, gaps, strict=True))
    return (
        f"- {name}: {_verdict(holds)} (within {ROUGHLY_POINTS:g} points of 100 x the fraction). "
        f"Reactive share by ID fraction, and its distance from the fraction ({basis}): {text}."
    )


def plan_mix_claim(out: Path) -> str:
    name = "The mix of plan lengths stays roughly constant as alpha rises"
    found = _sweep_shares(out, "alpha", name, "reactive")
    if isinstance(found, str):
        return found
    sweep, values, _, basis = found
    plans = {o: _average_share(sweep, o)[1] for o in ("short", "medium", "long")}
    totals = [sum(plans[o][i] for o in plans) for i in range(len(values))]
    if min(totals) <= 0.0:
        return f"- {name}: some alpha has no plans at all, so there is no mix to compare."
    mix = {o: [100.0 * shares[i] / totals[i] for i in range(len(values))] for o, shares in plans.items()}
    spread = {o: max(m) - min(m) for o, m in mix.items()}
    holds = max(spread.values()) <= ROUGHLY_POINTS
    text = "; ".join(f"{o} {_series(values, m)} (range {spread[o]:.1f} points)" for o, m in mix.items())
    return (
        f"- {name}: {_verdict(holds)} (each horizon's share of the plans within {ROUGHLY_POINTS:g} points). "
        f"Share of the plans by alpha ({basis}): {text}."
    )


def noise_reactive_claim(out: Path) -> str:
    return _reactive_trend(out, "noise", "Action noise pushes the meta-policy toward reacting")


def noise_claim(out: Path) -> str:
    name = "Noise cuts long plans first"
    found = _sweep_shares(out, "noise", name, "long")
    if isinstance(found, str):
        return found
    sweep, values, long_shares, basis = found
    series = {o: _average_share(sweep, o)[1] for o in ("short", "medium", "long")}
    drops = {o: shares[0] - shares[-1] for o, shares in series.items()}
    holds = drops["long"] > 0 and drops["long"] > max(drops["short"], drops["medium"])
    change = ", ".join(f"{o} {-d:+.1f} points" for o, d in drops.items())
    return (
        f"- {name}: {_verdict(holds)}. Long share by noise ({basis}): {_series(values, long_shares)}; "
        f"change from noise {values[0]} to {values[-1]}: {change}."
    )


def ablation_claim(out: Path) -> str:
    data = _load(out / "ablations.json")
    name = "Removing history or uncertainty costs more return than removing distance or the previous action"
    if data is None:
        return f"- {name}: not run yet (`experiment run ablations`)."
    costs: dict[str, list[float]] = {}
    envs = []
    for env, by in data["envs"].items():
        if "none" not in by:
            continue
        envs.append(env)
        for ablation in ("distance", "history", "previous_action", "uncertainty"):
            if ablation in by:
                costs.setdefault(ablation, []).append(float(by["none"]["mean"]) - float(by[ablation]["mean"]))
    if len(costs) < 4:
        return f"- {name}: not every ablation has finished runs yet ({', '.join(sorted(costs)) or 'none'})."
    mean = {k: float(np.mean(v)) for k, v in costs.items()}
    holds = min(mean["history"], mean["uncertainty"]) > max(mean["distance"], mean["previous_action"])
    seeds = min(len(by[a]["seeds"]) for by in data["envs"].values() for a in by)
    text = ", ".join(f"w/o {k.replace('_', ' ')} {v:+.2f}" for k, v in mean.items())
    return (
        f"- {name}: {_verdict(holds)}. Return lost against the full method, mean over "
        f"{', '.join(envs)} ({seeds}+ seeds each): {text}."
    )


def _ends(curve: dict[str, Any]) -> tuple[float, float] | None:
    values = [v for v in curve["mean"] if v is not None]
    return (float(values[0]), float(values[-1])) if len(values) >= 2 else None


def joint_claim(out: Path) -> str:
    name = "In joint training the reactive share rises and the uncertainty falls"
    files = sorted((out / "joint_training").glob("*.json")) if (out / "joint_training").is_dir() else []
    if not files:
        return f"- {name}: not run yet (`experiment run joint_training`)."
    parts, shares, uncertainty = [], [], []
    for path in files:
        data = json.loads(path.read_text())
        share, unc = _ends(data["reactive_pct"]), _ends(data["mean_uncertainty"])
        if share is None or unc is None:
            continue
        shares.append(share)
        uncertainty.append(unc)
        parts.append(
            f"{data['env']} ({data['seeds']} seeds): reactive {share[0]:.1f}% -> {share[1]:.1f}%, "
            f"uncertainty {unc[0]:.4f} -> {unc[1]:.4f}"
        )
    if not parts:
        return f"- {name}: the curves have too few points yet."
    rise = float(np.mean([b - a for a, b in shares]))
    fall = float(np.mean([a - b for a, b in uncertainty]))
    return (
        f"- {name}: {_verdict(rise > 0 and fall > 0)}. First against last bin of the training curves, "
        f"mean over envs: reactive {rise:+.1f} points, uncertainty {-fall:+.4f}; " + "; ".join(parts) + "."
    )


CHECKS = (
    id_fraction_claim,
    id_tracking_claim,
    alpha_claim,
    plan_mix_claim,
    noise_reactive_claim,
    noise_claim,
    ablation_claim,
    joint_claim,
)


def claims(out: Path) -> list[str]:
    """One Markdown line per claim: its verdict on the finished experiments under ``out``, with the numbers."""
    return [check(out) for check in CHECKS]
