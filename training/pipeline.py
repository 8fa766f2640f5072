"""The stages of one experiment, each resumable: demonstrations -> ensemble -> meta-policy -> evaluation.

Where each stage writes, and what of it is the committed record and what the bulk:
:mod:`training.artefacts`. A run whose record is complete (:func:`~training.artefacts.finished_run`)
is finished: it is read back, nothing is trained or evaluated, even when its bulk is absent (a
fresh clone). A stage whose output exists (and, for runs, whose saved config equals the requested
one) is skipped, so an interrupted reproduction continues where it stopped. A stage that
re-derives bulk for a record keeps the record as it is and warns if the new computation disagrees
with it (``training.recheck`` checks a re-derived model's returns episode by episode).
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path
from typing import Any

from training.artefacts import (
    POLICY_FILE,
    RUN_ENSEMBLE,
    ArtefactError,
    bags_dir,
    base_config,
    check_saved_config,
    code_version,
    demos_path,
    ensemble_path,
    finished_run,
    machine_description,
    policy_path,
    run_dir,
    run_ensemble_path,
    seed_record,
)
from training.config import ExperimentConfig
from training.curves import learning_curve
from training.demo_file import read_demonstrations, write_demonstrations
from training.demonstrations import (
    Demonstrations,
    Expert,
    collect_demonstrations,
    pretrain_ensemble,
    uncertainty_report,
)
from training.evaluation import (
    baselines,
    evaluate,
    greedy,
    has_oracle,
    memo_caches,
    oracle_evaluation,
)
from training.ppo import EpisodeLog, Progress, fast_ppo_update, ppo_policy_kwargs, set_single_thread, training_env
from wtp_meta.arbiter import MetaPolicyModel, episode_seed, load_meta_policy, save_meta_policy
from wtp_meta.atomic import write_json
from wtp_meta.bringup.artefacts import MANIFEST, Manifest
from wtp_meta.mdp import MetaEnv
from wtp_reactive import BCConfig, EnsembleNet, ReactiveEnsemble, ReactivePolicy, load_ensemble, save_ensemble
from wtp_sim import EnvConfig, make_env

log = logging.getLogger(__name__)

HELD_OUT_STEPS = 1_000
"""Held-out ID and OOD states used to report the ensemble's uncertainty."""


# -- demonstrations ---------------------------------------------------------------------------


def ensure_demonstrations(out: Path, cfg: ExperimentConfig) -> dict[str, Demonstrations]:
    """Training (ID), held-out ID and held-out OOD demonstrations; collected once per demo tag."""
    path = demos_path(out, cfg)
    env = make_env(cfg.env, cfg.env_config(noise=0.0))
    if path.exists():
        try:
            return read_demonstrations(path, env)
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
    write_demonstrations(path, splits)
    return splits


# -- reactive ensemble ------------------------------------------------------------------------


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
    net, losses = pretrain_ensemble(
        env, demos["train"], seed=seed, bc=bc, members=cfg.members, prior_scale=cfg.prior, prior_unit=cfg.prior_unit
    )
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
        code=code_version(),
    )
    save_ensemble(net, path, metadata={"env": cfg.env, "seed": seed, "tag": cfg.ensemble_tag(seed)})
    if record is not None:  # re-derived bulk: the committed report stays the record
        if json.loads(json.dumps(losses)) != record.get("bc_losses"):
            log.warning("re-derived ensemble %s differs from its record (BC losses); see training.recheck", path)
        return ensemble, record
    write_json(report_path, report)
    return ensemble, report


# -- meta-policy ------------------------------------------------------------------------------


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


def training_meta_envs(cfg: ExperimentConfig, ensemble: ReactivePolicy) -> list[MetaEnv]:
    """The ``cfg.n_envs`` meta-envs PPO trains on (:func:`memo_caches`), sharing the first one's memos:
    the planner and the ensemble are the same functions in every env, so a state memoised by one is
    exact for all."""
    first = make_meta_env(cfg, ensemble, **memo_caches(cfg))
    shared = {"plan_cache": first.plans, "reactive_cache": first.reactive}
    return [first] + [make_meta_env(cfg, ensemble, **shared) for _ in range(cfg.n_envs - 1)]


def ensure_meta_policy(
    out: Path, cfg: ExperimentConfig, seed: int, ensemble: ReactiveEnsemble, progress: Progress | None = None
) -> MetaPolicyModel:
    """The seed's trained PPO meta-policy, training it (and saving it with its config) if missing.

    ``progress(timesteps)`` is called as training advances (all at once for a reused model).
    """
    folder = run_dir(out, cfg, seed)
    model_path = policy_path(out, cfg, seed)
    has_record = check_saved_config(folder, cfg, seed) and (folder / "train.json").exists()
    if model_path.exists() and has_record:
        if progress is not None:
            progress(cfg.timesteps or 0)
        _write_manifest(out, cfg, seed, model_path)
        return load_meta_policy(model_path)
    if not has_record:
        (folder / "eval.json").unlink(missing_ok=True)  # evaluations of an older model are stale
    assert cfg.timesteps is not None  # resolved by ExperimentConfig
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.logger import Logger

    from training.flat_update import FlatUpdate
    from training.joint import JointTrainer
    from training.ppo_update import MetaPPO  # SB3's PPO, a cheaper update step
    from training.rollout_policy import RolloutPolicy  # SB3's MlpPolicy, a cheaper sampling step
    from training.vec_env import SEED_STRIDE

    warm_start = None
    if cfg.worsen > 0.0:  # the converged default policy (trained first if missing) meets a degraded ensemble
        base = base_config(cfg)
        warm_start = ensure_meta_policy(out, base, seed, ensemble)
        ensemble = run_ensemble(out, cfg, seed, ensemble)
    envs = training_meta_envs(cfg, ensemble)
    env = envs[0]  # its memos are every env's
    # Joint training: the ensemble changes at every update, and the trainer then empties the reactive memo.
    trainer = JointTrainer(ensemble, env, seed) if cfg.joint_training else None
    for i, each in enumerate(envs):
        each.reset(seed=seed + SEED_STRIDE * i)
    curve = EpisodeLog(progress)
    model = MetaPPO(
        RolloutPolicy,
        training_env(envs, cfg),
        seed=seed,
        device="cpu",
        verbose=0,
        ent_coef=cfg.ent_coef,
        gamma=cfg.gamma,
        n_steps=cfg.n_steps // cfg.n_envs,
        policy_kwargs=ppo_policy_kwargs(cfg),
    )
    if warm_start is not None:
        model.policy.load_state_dict(warm_start.policy.state_dict())
    flat = FlatUpdate(model) if cfg.update == "flat" else None
    if flat is not None:
        model.flat = flat
    # SB3's default logger, at verbose 0, writes nothing but makes an empty tempdir/SB3-<time>
    # folder per run: a grid left hundreds of them. A logger with no outputs makes none.
    model.set_logger(Logger(folder=None, output_formats=[]))
    callbacks = [curve.callback()] + ([trainer.callback()] if trainer is not None else [])
    t0 = time.perf_counter()
    with fast_ppo_update():
        model.learn(total_timesteps=cfg.timesteps, callback=CallbackList(callbacks))
    wall = time.perf_counter() - t0
    if flat is not None:
        flat.detach()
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
                "code": code_version(),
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
        env_config={  # dynamics only when not static, so the manifests of static runs keep their bytes
            "noise": cfg.noise,
            "id_fraction": cfg.id_fraction,
            **({"dynamics": cfg.dynamics} if cfg.dynamics != EnvConfig.dynamics else {}),
        },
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
    for name, choose in baselines(cfg).items():
        methods[name] = evaluate(env, choose, cfg.episodes, seed)
    if has_oracle(cfg):
        methods["oracle"] = oracle_evaluation(cfg, ensemble, methods["meta"]["tasks"])
    result = {
        "seed": seed,
        "episodes": cfg.episodes,
        "wall_time_s": time.perf_counter() - t0,
        "machine": machine_description(),
        "code": code_version(),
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


def run_seed(out: Path, cfg: ExperimentConfig, seed: int, progress: Progress | None = None) -> dict[str, Any]:
    """All stages for one seed (none for a finished record); returns the seed's record (:func:`~training.artefacts.seed_record`)."""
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
