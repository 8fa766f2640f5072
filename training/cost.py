"""What an experiment's runs cost: ``spent`` sums the recorded stage times of its finished runs,
``estimate`` projects what is left from them (``python -m training experiment spent|estimate NAME``)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from training.artefacts import ensemble_path, run_dir
from training.config import ExperimentConfig
from training.evaluation import memoises
from wtp_sim import env_names

if TYPE_CHECKING:
    from training.experiments import Experiment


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

    The last column projects the same runs at the speed of the fastest measurement instead (the
    fastest finished seed of the config, or the fastest default seed's PPO, evaluation and
    behaviour cloning): records made by older, slower code or on a busier machine raise the median
    (Navigation's default seeds 0-3 trained at 57-78 steps/s, seed 4 by later code at 563), so the
    two columns bracket what a run on today's code costs.
    """
    lines = [
        f"{experiment.name}: {seeds} seeds on {cores} cores, projected from the runs measured in {out}",
        "",
        "| env | runs | left | projected from | core-hours left | wall hours left | core-hours at the fastest seed's speed |",
        "|---|---|---|---|---|---|---|",
    ]
    total = total_fast = 0.0
    notes: list[str] = []
    for env in experiment.env_list(envs):
        path = out / env / "summary.json"
        if not path.exists():
            lines.append(f"| {env} | | | no default run in {out} to project from | | | |")
            continue
        summary = json.loads(path.read_text())
        stages = summary["stage_time_s"]
        # the median: one seed trained on a busy machine or by older code (Fetch's first two seeds,
        # before the exact memos, took 5x the PPO time of the others) does not set the projection
        median = {name: float(np.median([v for v in stages.get(name, []) if v] or [0.0])) for name in STAGES}
        fastest = {name: float(min([v for v in stages.get(name, []) if v] or [0.0])) for name in STAGES}
        default_steps = summary["config"]["timesteps"]
        runs = experiment.grid([env], seeds, overrides)
        joint_ratio: tuple[float, list[str]] | None = None  # measured on the other envs, once per env
        seen_ensembles = set()
        left = 0
        seconds = fast = 0.0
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
                fast += min(measured)
                from_measured += 1
            else:
                budget = (cfg.timesteps or default_steps) / default_steps
                ppo, ppo_fast = median["ppo"] * budget, fastest["ppo"] * budget
                if cfg.joint_training:
                    ratio, used = joint_ratio or joint_cost_ratio(out, [e for e in env_names() if e != env])
                    joint_ratio = ratio, used
                    ppo, ppo_fast = ppo * ratio, ppo_fast * ratio
                    note = f"joint/default PPO ratio {ratio:.1f} measured on {', '.join(used) or 'no env (1.0)'}"
                    if note not in notes:
                        notes.append(note)
                seconds += ppo + median["evaluation"]
                fast += ppo_fast + fastest["evaluation"]
                if cfg.worsen > 0.0:  # the two extra evaluations of the meta-policy
                    seconds += median["evaluation"] * 2 / 5
                    fast += fastest["evaluation"] * 2 / 5
                from_default += 1
            key = cfg.ensemble_tag(seed)
            if key not in seen_ensembles and not ensemble_exists(out, cfg, seed):
                seconds += median["behaviour_cloning"]
                fast += fastest["behaviour_cloning"]
            seen_ensembles.add(key)
        total, total_fast = total + seconds, total_fast + fast
        parts = [
            (from_measured - from_noisy, "finished seeds of its config"),
            (from_noisy, "finished noisy runs of other noise values"),
            (from_default, "the default runs"),
        ]
        source = ", ".join(f"{n} from {what}" for n, what in parts if n) or "-"
        lines.append(
            f"| {env} | {len(runs)} | {left} | {source} | {seconds / 3600:.1f} | {seconds / 3600 / cores:.1f} "
            f"| {fast / 3600:.1f} |"
        )
    lines.append(f"| all | | | | {total / 3600:.1f} | {total / 3600 / cores:.1f} | {total_fast / 3600:.1f} |")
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
        for cfg, seed in experiment.grid([env], seeds, overrides):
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

    return ensemble_path(out, cfg, seed).exists()
