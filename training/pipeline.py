"""The stages of one experiment, each resumable: demonstrations -> ensemble -> meta-policy -> evaluation.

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

A run whose record is complete (:func:`finished_run`) is finished: it is read back, nothing is
trained or evaluated, even when its bulk is absent (a fresh clone). A stage whose output exists
(and, for runs, whose saved config equals the requested one) is skipped, so an interrupted
reproduction continues where it stopped. A stage that re-derives bulk for a record keeps the
record as it is and warns if the new computation disagrees with it (``training.recheck`` checks
a re-derived model's returns episode by episode).
"""

from __future__ import annotations

import json
import logging
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from training.config import ExperimentConfig
from training.curves import learning_curve
from training.demonstrations import (
    Demonstrations,
    Expert,
    collect_demonstrations,
    pretrain_ensemble,
    uncertainty_report,
)
from training.evaluation import (
    evaluate,
    fixed_option,
    greedy,
    has_oracle,
    memo_caches,
    oracle_evaluation,
)
from training.ppo import EpisodeLog, Progress, fast_ppo_update, ppo_policy_kwargs, set_single_thread, training_env
from wtp_meta.arbiter import MetaPolicyModel, episode_seed, load_meta_policy, save_meta_policy
from wtp_meta.atomic import write_json, write_with
from wtp_meta.bringup.artefacts import MANIFEST, Manifest
from wtp_meta.mdp import MetaEnv
from wtp_reactive import BCConfig, EnsembleNet, ReactiveEnsemble, ReactivePolicy, load_ensemble, save_ensemble
from wtp_sim import make_env
from wtp_sim.records import OPTIONS

log = logging.getLogger(__name__)

HELD_OUT_STEPS = 1_000
"""Held-out ID and OOD states used to report the ensemble's uncertainty."""


class ArtefactError(RuntimeError):
    """A saved artefact that is unreadable or belongs to a different config."""


def machine_description() -> str:
    """One line naming the machine results were produced on (kept in every record)."""
    return (
        f"{platform.node() or 'host'}: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )


# -- demonstrations ---------------------------------------------------------------------------


def demos_path(out: Path, cfg: ExperimentConfig) -> Path:
    return out / cfg.env / "demos" / f"{cfg.demo_tag()}.npz"


def ensure_demonstrations(out: Path, cfg: ExperimentConfig) -> dict[str, Demonstrations]:
    """Training (ID), held-out ID and held-out OOD demonstrations; collected once per demo tag."""
    path = demos_path(out, cfg)
    env = make_env(cfg.env, cfg.env_config(noise=0.0))
    if path.exists():
        try:
            return _read_demonstrations(path, env)
        except Exception as exc:
            raise ArtefactError(f"demonstration file {path} is corrupt ({exc}); delete it to re-collect") from exc
    id_tasks = list(env.in_distribution_tasks)
    ood_tasks = [t for t in range(len(env.tasks)) if t not in id_tasks]
    assert cfg.demo_steps is not None  # resolved by ExperimentConfig
    expert = Expert()
    splits = {
        "train": collect_demonstrations(env, id_tasks, cfg.demo_steps, 0, cfg.demo_deviation, expert),
        "held_out_id": collect_demonstrations(env, id_tasks, HELD_OUT_STEPS, 1, cfg.demo_deviation, expert),
        "held_out_ood": collect_demonstrations(env, ood_tasks, HELD_OUT_STEPS, 2, cfg.demo_deviation, expert),
    }
    arrays = {}
    for split, demos in splits.items():
        arrays.update({f"{split}_obs.{part}": values for part, values in demos.observations.items()})
        arrays.update({f"{split}_actions": demos.actions, f"{split}_tasks": demos.tasks})
    write_with(path, lambda tmp: _savez(tmp, arrays))
    return splits


SPLITS = ("train", "held_out_id", "held_out_ood")


def _savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with open(path, "wb") as handle:
        np.savez_compressed(handle, allow_pickle=False, **arrays)


def _read_demonstrations(path: Path, env) -> dict[str, Demonstrations]:
    with np.load(path) as data:
        out = {}
        for split in SPLITS:
            prefix = f"{split}_obs."
            parts = {key[len(prefix) :]: data[key] for key in data.files if key.startswith(prefix)}
            if not parts:  # files written before observations had named parts: one unnamed part
                (name,) = env.observation_shapes()
                parts = {name: data[f"{split}_obs"]}
            out[split] = Demonstrations(parts, data[f"{split}_actions"], data[f"{split}_tasks"])
        return out


# -- reactive ensemble ------------------------------------------------------------------------


def ensemble_path(out: Path, cfg: ExperimentConfig, seed: int) -> Path:
    return out / cfg.env / "ensembles" / f"{cfg.ensemble_tag(seed)}.pt"


def ensure_ensemble(out: Path, cfg: ExperimentConfig, seed: int) -> tuple[ReactiveEnsemble, dict[str, Any]]:
    """The seed's pretrained ensemble and its report, behaviour-cloning it if missing."""
    path = ensemble_path(out, cfg, seed)
    report_path = path.with_suffix(".json")
    if path.exists() and report_path.exists():
        ensemble, _ = load_ensemble(path)
        return ensemble, json.loads(report_path.read_text())
    record = json.loads(report_path.read_text()) if report_path.exists() else None
    demos = ensure_demonstrations(out, cfg)
    env = make_env(cfg.env, cfg.env_config(noise=0.0))
    t0 = time.perf_counter()
    bc = BCConfig(epochs=cfg.bc_epochs, batch_size=cfg.bc_batch_size, bootstrap=cfg.bootstrap)
    net, losses = pretrain_ensemble(env, demos["train"], seed=seed, bc=bc, members=cfg.members)
    ensemble = ReactiveEnsemble(net)
    report = uncertainty_report(ensemble, demos["train"], demos["held_out_id"], demos["held_out_ood"])
    report.update(
        env=cfg.env,
        seed=seed,
        train_states=len(demos["train"]),
        bc_losses=losses,
        bc_wall_time_s=time.perf_counter() - t0,
        ensemble_tag=cfg.ensemble_tag(seed),
        machine=machine_description(),
    )
    save_ensemble(net, path, metadata={"env": cfg.env, "seed": seed, "tag": cfg.ensemble_tag(seed)})
    if record is not None:  # re-derived bulk: the committed report stays the record
        if json.loads(json.dumps(losses)) != record.get("bc_losses"):
            log.warning("re-derived ensemble %s differs from its record (BC losses); see training.recheck", path)
        return ensemble, record
    write_json(report_path, report)
    return ensemble, report


# -- meta-policy ------------------------------------------------------------------------------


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


def run_ensemble(out: Path, cfg: ExperimentConfig, seed: int, pretrained: ReactiveEnsemble) -> ReactiveEnsemble:
    """The ensemble the run acts with: the pretrained one, the joint-trained one once saved, or the degraded one."""
    path = run_ensemble_path(out, cfg, seed)
    if path == ensemble_path(out, cfg, seed):
        return pretrained
    if path.exists():
        return load_ensemble(path)[0]
    if cfg.worsen > 0.0:
        from training.joint import degrade

        net = degrade(pretrained.net, cfg.worsen, seed)
        save_ensemble(net, path, metadata={"env": cfg.env, "seed": seed, "worsen": cfg.worsen})
        return ReactiveEnsemble(net)
    return ReactiveEnsemble(_copy_net(pretrained.net))  # joint training changes its own copy


def _copy_net(net: EnsembleNet) -> EnsembleNet:
    copy = EnsembleNet(net.spec)
    copy.load_state_dict(net.state_dict())
    return copy.eval()


def make_meta_env(cfg: ExperimentConfig, ensemble: ReactivePolicy, **kwargs: Any) -> MetaEnv:
    """The meta-MDP of ``cfg`` around a fresh world env."""
    return MetaEnv(make_env(cfg.env, cfg.env_config()), ensemble, cfg.meta_config(), **kwargs)


def _check_saved_config(folder: Path, cfg: ExperimentConfig, seed: int) -> bool:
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


POLICY_FILE = "meta_policy.pt"
LEGACY_POLICY_FILE = "meta_policy.zip"
"""What runs trained before the safe policy format saved (``PPO.save``); read weights-only."""


def policy_path(out: Path, cfg: ExperimentConfig, seed: int) -> Path:
    """The seed's meta-policy file (a legacy zip if that is what the run holds)."""
    folder = run_dir(out, cfg, seed)
    legacy = folder / LEGACY_POLICY_FILE
    return legacy if legacy.exists() and not (folder / POLICY_FILE).exists() else folder / POLICY_FILE


def ensure_meta_policy(
    out: Path, cfg: ExperimentConfig, seed: int, ensemble: ReactiveEnsemble, progress: Progress | None = None
) -> MetaPolicyModel:
    """The seed's trained PPO meta-policy, training it (and saving it with its config) if missing.

    ``progress(timesteps)`` is called as training advances (all at once for a reused model).
    """
    from stable_baselines3 import PPO

    folder = run_dir(out, cfg, seed)
    model_path = policy_path(out, cfg, seed)
    has_record = _check_saved_config(folder, cfg, seed) and (folder / "train.json").exists()
    if model_path.exists() and has_record:
        if progress is not None:
            progress(cfg.timesteps or 0)
        _write_manifest(out, cfg, seed, model_path)
        return load_meta_policy(model_path)
    if not has_record:
        (folder / "eval.json").unlink(missing_ok=True)  # evaluations of an older model are stale
    assert cfg.timesteps is not None  # resolved by ExperimentConfig
    from stable_baselines3.common.callbacks import CallbackList

    from training.joint import JointTrainer
    from training.rollout_policy import RolloutPolicy  # SB3's MlpPolicy, a cheaper sampling step

    warm_start = None
    if cfg.worsen > 0.0:  # the converged default policy (trained first if missing) meets a degraded ensemble
        base = base_config(cfg)
        warm_start = ensure_meta_policy(out, base, seed, ensemble)
        ensemble = run_ensemble(out, cfg, seed, ensemble)
    env = make_meta_env(cfg, ensemble, **memo_caches(cfg))
    # Joint training: the ensemble changes at every update, and the trainer then empties the reactive memo.
    trainer = JointTrainer(ensemble, env, seed) if cfg.joint_training else None
    env.reset(seed=seed)
    curve = EpisodeLog(progress)
    model = PPO(
        RolloutPolicy,
        training_env(env, cfg),
        seed=seed,
        device="cpu",
        verbose=0,
        ent_coef=cfg.ent_coef,
        gamma=cfg.gamma,
        n_steps=cfg.n_steps,
        policy_kwargs=ppo_policy_kwargs(cfg),
    )
    if warm_start is not None:
        model.policy.load_state_dict(warm_start.policy.state_dict())
    callbacks = [curve.callback()] + ([trainer.callback()] if trainer is not None else [])
    t0 = time.perf_counter()
    with fast_ppo_update():
        model.learn(total_timesteps=cfg.timesteps, callback=CallbackList(callbacks))
    wall = time.perf_counter() - t0
    if trainer is not None:  # the ensemble as joint training left it: what the policy is evaluated with
        save_ensemble(ensemble.net, folder / RUN_ENSEMBLE, metadata={"env": cfg.env, "seed": seed, "joint": True})
    model_path = folder / POLICY_FILE
    save_meta_policy(model.policy, model_path, {"env": cfg.env, "seed": seed, "timesteps": cfg.timesteps})
    learned = learning_curve(curve.records, cfg.timesteps)
    if has_record:  # re-derived bulk: the committed train.json stays the record
        if json.loads((folder / "train.json").read_text()).get("curve") != learned:
            log.warning(
                "re-derived meta-policy %s differs from its record (learning curve); see training.recheck", folder
            )
    else:
        write_json(
            folder / "train.json",
            {
                "seed": seed,
                "timesteps": cfg.timesteps,
                "wall_time_s": wall,
                "steps_per_s": cfg.timesteps / wall,
                "plan_cache": {"hits": env.plans.hits, "misses": env.plans.misses},
                "reactive_cache": {"hits": env.reactive.hits, "misses": env.reactive.misses},
                "joint_updates": trainer.updates if trainer is not None else 0,
                "machine": machine_description(),
                "curve": learned,
            },
        )
        write_json(folder / "config.json", {"config": cfg.to_dict(), "seed": seed, "ensemble": cfg.ensemble_tag(seed)})
    _write_manifest(out, cfg, seed, model_path)
    return load_meta_policy(model_path)


def _write_manifest(out: Path, cfg: ExperimentConfig, seed: int, model_path: Path) -> None:
    """The run's ``artefacts.json``: what bringup needs, with paths relative to the run folder."""
    folder = run_dir(out, cfg, seed)
    manifest = Manifest(
        env=cfg.env,
        seed=seed,
        ensemble=os.path.relpath(run_ensemble_path(out, cfg, seed), folder),
        meta_policy=os.path.relpath(model_path, folder),
        meta_config=cfg.meta_config().to_dict(),
        env_config={"noise": cfg.noise, "id_fraction": cfg.id_fraction},
        training={"timesteps": cfg.timesteps, "ent_coef": cfg.ent_coef, "run_tag": cfg.run_tag()},
        default=cfg.is_default(),
    )
    path = folder / MANIFEST
    wanted = json.loads(json.dumps(manifest.to_dict()))  # as it reads back (tuples become lists)
    if not path.exists() or json.loads(path.read_text()) != wanted:
        write_json(path, wanted)


# -- evaluation -------------------------------------------------------------------------------


def ensure_evaluation(out: Path, cfg: ExperimentConfig, seed: int, ensemble: ReactiveEnsemble, model) -> dict[str, Any]:
    """Deterministic evaluation of the meta-policy, the baselines and (noise 0) the oracle for one seed.

    Cached in ``eval.json``; an evaluation saved before the oracle existed gets it added.
    """
    folder = run_dir(out, cfg, seed)
    path = folder / "eval.json"
    if path.exists():
        saved = json.loads(path.read_text())
        if saved.get("episodes") == cfg.episodes:
            if has_oracle(cfg) and "oracle" not in saved["methods"]:
                world = make_env(cfg.env, cfg.env_config())
                tasks = saved["methods"]["meta"].get("tasks") or _episode_tasks(world, cfg.episodes, seed)
                saved["methods"]["oracle"] = oracle_evaluation(cfg, ensemble, tasks)
                write_json(path, saved)
            return saved
    env = make_meta_env(cfg, ensemble, **memo_caches(cfg))
    t0 = time.perf_counter()
    methods: dict[str, Any] = {}
    methods["meta"] = evaluate(env, greedy(model), cfg.episodes, seed)
    for option, name in enumerate(OPTIONS):
        methods[name] = evaluate(env, fixed_option(option), cfg.episodes, seed)
    if has_oracle(cfg):
        methods["oracle"] = oracle_evaluation(cfg, ensemble, methods["meta"]["tasks"])
    result = {
        "seed": seed,
        "episodes": cfg.episodes,
        "wall_time_s": time.perf_counter() - t0,
        "machine": machine_description(),
        "methods": methods,
    }
    write_json(path, result)
    return result


def _episode_tasks(env, episodes: int, seed: int) -> list[list[int]]:
    """``[task, variant]`` of each evaluation episode (what ``evaluate`` records)."""
    tasks = []
    for episode in range(episodes):
        env.begin(seed=episode_seed(seed, episode))
        tasks.append([env.task_index, env.variant_index])
    return tasks


def finished_run(out: Path, cfg: ExperimentConfig, seed: int) -> bool:
    """Whether the run's record is complete (its bulk may be absent): config, learning curve, the
    ensemble's report and an evaluation of ``cfg.episodes`` episodes with every method it owes."""
    folder = run_dir(out, cfg, seed)
    if not _check_saved_config(folder, cfg, seed) or not (folder / "train.json").exists():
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
    """What :func:`run_seed` may read below ``out``, relative to it (what a Ray node is sent)."""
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


def run_seed(out: Path, cfg: ExperimentConfig, seed: int, progress: Progress | None = None) -> dict[str, Any]:
    """All stages for one seed (none for a finished record); returns the seed's record (:func:`seed_record`)."""
    if finished_run(out, cfg, seed):
        if progress is not None:
            progress(cfg.timesteps or 0)
        return seed_record(out, cfg, seed)
    pretrained, ensemble, model = ensure_bulk(out, cfg, seed, progress)
    evaluation = ensure_evaluation(out, cfg, seed, ensemble, model)
    if cfg.worsen > 0.0:
        _add_worsening_baselines(out, cfg, seed, pretrained, ensemble, evaluation)
    return seed_record(out, cfg, seed)


def ensure_bulk(
    out: Path, cfg: ExperimentConfig, seed: int, progress: Progress | None = None
) -> tuple[ReactiveEnsemble, ReactiveEnsemble, MetaPolicyModel]:
    """The run's pretrained ensemble, the ensemble its meta-policy acts with, and the meta-policy,
    each made (or, for a record without its bulk, re-derived) if missing; records are kept."""
    set_single_thread()
    pretrained, _ = ensure_ensemble(out, cfg, seed)
    acting = run_ensemble(out, cfg, seed, pretrained) if cfg.joint_training else pretrained
    model = ensure_meta_policy(out, cfg, seed, acting, progress)
    return pretrained, run_ensemble(out, cfg, seed, pretrained), model


def _add_worsening_baselines(
    out: Path,
    cfg: ExperimentConfig,
    seed: int,
    pretrained: ReactiveEnsemble,
    degraded: ReactiveEnsemble,
    evaluation: dict[str, Any],
) -> dict[str, Any]:
    """The converged policy before fine-tuning, with the degraded ensemble (``meta_before``) and the pretrained one."""
    if "meta_before" in evaluation["methods"]:
        return evaluation
    base = load_meta_policy(policy_path(out, base_config(cfg), seed))
    evaluation["methods"]["meta_before"] = evaluate(make_meta_env(cfg, degraded), greedy(base), cfg.episodes, seed)
    evaluation["methods"]["meta_undegraded"] = evaluate(
        make_meta_env(cfg, pretrained), greedy(base), cfg.episodes, seed
    )
    write_json(run_dir(out, cfg, seed) / "eval.json", evaluation)
    return evaluation


# -- recordings -------------------------------------------------------------------------------


def bags_dir(out: Path, cfg: ExperimentConfig, seed: int) -> Path:
    return out / cfg.env / "bags" / cfg.run_tag() / f"seed_{seed}"


def ensure_recordings(out: Path, cfg: ExperimentConfig, seed: int, episodes: int) -> list[Path]:
    """Bags of the first ``episodes`` evaluation episodes of the seed's meta-policy (recording the missing ones).

    The episodes are those of :func:`evaluate` (same reset seeds, deterministic policy), one
    bag each (docs/recording.md); existing bags are kept, so an interrupted run resumes.
    """
    from wtp_meta.recording import episode_bag_path, record_episodes

    folder = bags_dir(out, cfg, seed)
    paths = [episode_bag_path(folder, cfg.env, episode) for episode in range(episodes)]
    if all(path.exists() for path in paths):
        return paths
    ensemble, _ = ensure_ensemble(out, cfg, seed)
    model = ensure_meta_policy(out, cfg, seed, ensemble)
    env = make_meta_env(cfg, ensemble)
    seeds = [episode_seed(seed, episode) for episode in range(episodes)]
    record_episodes(env, greedy(model), folder, seeds, skip_existing=True)
    return paths
