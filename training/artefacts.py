"""Where a run's artefacts live under ``out``, and whether a run's record is complete.

Folder layout under ``out`` (every file written atomically, with its config beside it)::

    <env>/demos/<demo_tag>.npz                  planner demonstrations (shared by seeds)
    <env>/ensembles/<ensemble_tag>.pt           pretrained reactive ensemble of one seed
    <env>/ensembles/<ensemble_tag>.json         its uncertainty report and BC losses
    <env>/runs/<run_tag>/seed_<s>/meta_policy.pt    PPO meta-policy (wtp_meta.arbiter.policy_file)
    <env>/runs/<run_tag>/seed_<s>/config.json       config and seed of the run
    <env>/runs/<run_tag>/seed_<s>/artefacts.json    manifest for bringup: model files and settings
    <env>/runs/<run_tag>/seed_<s>/train.json        learning curve (episode returns)
    <env>/runs/<run_tag>/seed_<s>/eval.json         evaluation of the meta-policy and the baselines
    <env>/bags/<run_tag>/seed_<s>/<env>_episode_<NNNNN>/  recorded evaluation episodes (rosbag2 MCAP)

Each run has a **record** and **bulk**. The record is small and committed to git: the run's
``config.json``, ``train.json`` (learning curve, binned), ``eval.json`` and ``artefacts.json``, and
the ensemble's ``.json`` report. The bulk (demonstrations, ``.pt`` models, bags) is git-ignored
(``results/.gitignore``) and re-derived bit for bit by the same stages when something needs it.
The stages that write them are :mod:`training.pipeline`.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

from training.config import ExperimentConfig
from training.evaluation import has_oracle


class ArtefactError(RuntimeError):
    """A saved artefact that is unreadable or belongs to a different config."""


def machine_description() -> str:
    """One line naming the machine results were produced on (kept in every record)."""
    return (
        f"{platform.node() or 'host'}: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )


CODE_VERSION_VARIABLE = "WTP_CODE_VERSION"
"""Set by the driver for Ray workers, whose uploaded copy of the code has no git history."""
CODE_PATHS = ("training", "ros_ws/src", "requirements.txt", "requirements-ros.txt")
"""What decides a record's numbers; a change elsewhere (docs, results, benchmarks) does not."""


@functools.lru_cache(maxsize=1)
def code_version() -> str:
    """The code a record was made by (kept in every record beside the machine): the repository's commit,
    with ``+changes`` when the code differed from it (:data:`CODE_PATHS`), or ``not recorded`` without
    git. Taken once per process, when it imports this module (with the code it runs)."""
    if os.environ.get(CODE_VERSION_VARIABLE):
        return os.environ[CODE_VERSION_VARIABLE]
    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30, check=True)
        return done.stdout.strip()

    try:
        commit = git("rev-parse", "--short=12", "HEAD")
        changed = git("status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS)
    except (OSError, subprocess.SubprocessError):
        return "not recorded"
    return commit + ("+changes" if changed else "")


code_version()  # taken at import, so a commit made while this process runs does not relabel its code


# -- paths ------------------------------------------------------------------------------------


def demos_path(out: Path, cfg: ExperimentConfig) -> Path:
    return out / cfg.env / "demos" / f"{cfg.demo_tag()}.npz"


def ensemble_path(out: Path, cfg: ExperimentConfig, seed: int) -> Path:
    return out / cfg.env / "ensembles" / f"{cfg.ensemble_tag(seed)}.pt"


def run_dir(out: Path, cfg: ExperimentConfig, seed: int) -> Path:
    return out / cfg.env / "runs" / cfg.run_tag() / f"seed_{seed}"


RUN_ENSEMBLE = "ensemble.pt"
"""A run's own ensemble, when the meta-policy acts with one other than the pretrained (joint training, worsening)."""


def run_ensemble_path(out: Path, cfg: ExperimentConfig, seed: int) -> Path:
    """The ensemble the run's meta-policy acts with."""
    if cfg.joint_training or cfg.worsen > 0.0:
        return run_dir(out, cfg, seed) / RUN_ENSEMBLE
    return ensemble_path(out, cfg, seed)


def base_config(cfg: ExperimentConfig) -> ExperimentConfig:
    """A worsening run's converged starting point: the same settings without worsening, at the env's budget
    (or at ``extra["base_timesteps"]``, for tests)."""
    extra = {k: v for k, v in cfg.extra.items() if k != "base_timesteps"}
    return cfg.replace(worsen=0.0, timesteps=cfg.extra.get("base_timesteps"), extra=extra)


POLICY_FILE = "meta_policy.pt"
LEGACY_POLICY_FILE = "meta_policy.zip"
"""What runs trained before the safe policy format saved (``PPO.save``); read weights-only."""


def policy_path(out: Path, cfg: ExperimentConfig, seed: int) -> Path:
    """The seed's meta-policy file (a legacy zip if that is what the run holds)."""
    folder = run_dir(out, cfg, seed)
    legacy = folder / LEGACY_POLICY_FILE
    return legacy if legacy.exists() and not (folder / POLICY_FILE).exists() else folder / POLICY_FILE


def bags_dir(out: Path, cfg: ExperimentConfig, seed: int) -> Path:
    return out / cfg.env / "bags" / cfg.run_tag() / f"seed_{seed}"


# -- the record -------------------------------------------------------------------------------


def check_saved_config(folder: Path, cfg: ExperimentConfig, seed: int) -> bool:
    """Whether ``folder`` holds a ``config.json``; :class:`ArtefactError` if it is not that of ``cfg`` and ``seed``."""
    config_path = folder / "config.json"
    if not config_path.exists():
        return False
    saved = json.loads(config_path.read_text())
    try:  # fields added after a run was saved take their defaults, so older runs stay reusable
        same = ExperimentConfig.from_dict(saved["config"]) == cfg
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtefactError(f"{config_path} is not a readable run config ({exc}); remove {folder}") from exc
    if not same or saved.get("seed") != seed:
        raise ArtefactError(f"{config_path} belongs to a different config; remove {folder} or choose another --out")
    return True


def finished_run(out: Path, cfg: ExperimentConfig, seed: int) -> bool:
    """Whether the run's record is complete (its bulk may be absent): config, learning curve, the
    ensemble's report and an evaluation of ``cfg.episodes`` episodes with every method it owes."""
    folder = run_dir(out, cfg, seed)
    if not check_saved_config(folder, cfg, seed) or not (folder / "train.json").exists():
        return False
    if not ensemble_path(out, cfg, seed).with_suffix(".json").exists() or not (folder / "eval.json").exists():
        return False
    return evaluation_complete(json.loads((folder / "eval.json").read_text()), cfg)


def evaluation_complete(saved: dict[str, Any], cfg: ExperimentConfig) -> bool:
    """Whether an ``eval.json`` holds everything ``cfg`` evaluates (the oracle at noise 0, worsening's baselines)."""
    methods = saved.get("methods", {})
    return (
        saved.get("episodes") == cfg.episodes
        and (not has_oracle(cfg) or "oracle" in methods)
        and (cfg.worsen == 0.0 or "meta_before" in methods)
    )


def seed_record(out: Path, cfg: ExperimentConfig, seed: int) -> dict[str, Any]:
    """A finished run's record: its evaluation, the ensemble's report and its training record."""
    folder = run_dir(out, cfg, seed)
    return {
        "env": cfg.env,
        "seed": seed,
        "evaluation": json.loads((folder / "eval.json").read_text()),
        "ensemble": json.loads(ensemble_path(out, cfg, seed).with_suffix(".json").read_text()),
        "train": json.loads((folder / "train.json").read_text()),
    }


def run_reads(out: Path, cfg: ExperimentConfig, seed: int) -> tuple[str, ...]:
    """What :func:`training.pipeline.run_seed` may read below ``out``, relative to it (what a Ray node is sent)."""
    paths = [demos_path(out, cfg), ensemble_path(out, cfg, seed), ensemble_path(out, cfg, seed).with_suffix(".json")]
    paths.append(run_dir(out, cfg, seed))
    if cfg.worsen > 0.0:
        base = base_config(cfg)
        paths += [
            run_dir(out, base, seed),
            ensemble_path(out, base, seed),
            ensemble_path(out, base, seed).with_suffix(".json"),
        ]
    return tuple(str(p.relative_to(out)) for p in paths)
