"""Which model files the graph runs: run manifests, the choice among them, and the checks before start.

Training writes an ``artefacts.json`` manifest into every run folder (``training.pipeline``): the
ensemble and meta-policy paths (relative to the manifest), the meta-MDP and env settings the
policy was trained with, and its training budget. Bringup never needs to know how a results
folder is laid out: it reads the manifests below ``--artefacts`` and picks the run whose settings
equal the requested ones exactly, saying which run it chose and why (:func:`choose_run`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from wtp_meta.mdp import MetaConfig
from wtp_meta.mdp.option import CONTINUE
from wtp_sim import EnvConfig, env_class

MANIFEST = "artefacts.json"
MANIFEST_FORMAT = "wtp-artefacts/1"


class ArtefactsError(ValueError):
    """Missing, unreadable or unusable artefacts (bringup's exit status 2)."""


@dataclass(frozen=True)
class Manifest:
    """What a run folder holds (the content of its ``artefacts.json``)."""

    env: str
    seed: int
    ensemble: str
    """Path of the ensemble file, relative to the manifest's folder (or absolute)."""
    meta_policy: str
    """Path of the meta-policy file, relative to the manifest's folder (or absolute)."""
    meta_config: dict[str, Any]
    """``MetaConfig`` fields the policy was trained with."""
    env_config: dict[str, Any]
    """``noise``, ``id_fraction`` and ``dynamics`` of the world the policy was trained in (a manifest
    without ``dynamics`` is of a static world)."""
    training: dict[str, Any] = field(default_factory=dict)
    """``timesteps``, ``ent_coef``, ``run_tag``."""
    default: bool = False
    """Whether this is the env's default configuration."""
    format: str = MANIFEST_FORMAT

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Artefacts:
    """The model files of one run and the settings they were trained with."""

    ensemble: Path
    meta_policy: Path
    meta_config: MetaConfig
    env_config: EnvConfig
    source: str = ""
    """Which run was chosen and why (printed by bringup)."""


def read_manifest(path: Path) -> Manifest:
    """Read one ``artefacts.json`` (ArtefactsError if it is not one)."""
    try:
        data = json.loads(Path(path).read_text())
        if data.get("format") != MANIFEST_FORMAT:
            raise ValueError(f"format {data.get('format')!r}, expected {MANIFEST_FORMAT!r}")
        return Manifest(**data)
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        raise ArtefactsError(f"{path} is not a readable run manifest ({exc})") from None


def find_runs(folder: Path, env: str) -> list[tuple[Path, Manifest]]:
    """Every readable manifest of ``env`` at or below ``folder`` (unreadable ones are skipped), sorted."""
    runs = []
    for path in sorted(Path(folder).rglob(MANIFEST)):
        try:
            manifest = read_manifest(path)
        except ArtefactsError:
            continue
        if manifest.env == env:
            runs.append((path, manifest))
    return runs


def _preference(folder: Path, path: Path, manifest: Manifest) -> tuple[bool, bool, int, str]:
    """Sort key among runs that all match the requested settings (smallest first).

    A run of the env's default configuration first (what ``reproduce`` made), then one trained with
    the default PPO settings (no entropy bonus), then the canonical ``<folder>/<env>/runs/`` over a
    copy or an investigation in a folder below it, then by path.
    """
    try:
        depth = len(path.relative_to(folder).parts)
    except ValueError:
        depth = len(path.parts)
    return (not manifest.default, float(manifest.training.get("ent_coef", 0.0)) != 0.0, depth, str(path))


def _settings(meta: MetaConfig, world: EnvConfig) -> dict[str, Any]:
    """Every setting compared, each field present (``to_dict`` leaves out the ones at their defaults)."""
    values = dataclasses.asdict(meta)
    values["horizons"] = list(meta.horizons or ())
    values.update(noise=world.noise, id_fraction=world.id_fraction, dynamics=world.dynamics)
    return values


def _saved_settings(manifest: Manifest) -> dict[str, Any]:
    """A manifest's settings with the defaults of the fields a manifest holds only when set."""
    saved = {**dataclasses.asdict(MetaConfig()), **manifest.meta_config}
    saved["horizons"] = list(saved.get("horizons") or ())
    saved.update({"dynamics": EnvConfig.dynamics, **manifest.env_config})
    return saved


def _artefacts(path: Path, manifest: Manifest, source: str, root: Path | None = None) -> Artefacts:
    """The run of the manifest at ``path``. With ``root`` (the ``--artefacts`` folder), its model paths
    must resolve, symlinks followed, to files inside ``root``: a manifest cannot point bringup elsewhere."""
    folder = path.parent
    meta = MetaConfig(**{**manifest.meta_config, "horizons": tuple(manifest.meta_config.get("horizons") or ())})
    world = EnvConfig(**manifest.env_config)
    models = {"ensemble": folder / manifest.ensemble, "meta_policy": folder / manifest.meta_policy}
    if root is not None:
        inside = Path(root).resolve()
        for field_name, model in models.items():
            target = model.resolve()
            if target != inside and inside not in target.parents:
                raise ArtefactsError(
                    f"{path}: its {field_name} {getattr(manifest, field_name)!r} resolves to {target}, outside "
                    f"the artefacts folder {inside}; refusing to load it"
                )
        missing = [str(m) for m in models.values() if not m.is_file()]
        if missing:
            raise ArtefactsError(
                f"{path.parent}: the run's record is here but not its models ({', '.join(missing)}): "
                f"re-derive them with 'python -m training train --env {manifest.env} --seed {manifest.seed} "
                f"--out {root}' and the run's settings (docs/records.md)"
            )
    return Artefacts(models["ensemble"], models["meta_policy"], meta, world, source)


def choose_run(
    folder: Path, env: str, seed: int, wanted: MetaConfig, world: EnvConfig, timesteps: int | None = None
) -> Artefacts:
    """The run of ``env`` and ``seed`` in ``folder`` whose settings equal the requested ones.

    Settings compared: every ``MetaConfig`` field, the env's noise and ID fraction, and the PPO
    budget (``timesteps``; None: the env's ``default_timesteps``). If no run matches exactly but one
    differs only in the planning-cost mode (e.g. latency requested, only alpha trained), that one is
    used and the reason says so. Anything else is an :class:`ArtefactsError` listing what exists.
    """
    wanted = wanted.resolved(env)
    budget = timesteps or env_class(env).default_timesteps
    requested = _settings(wanted, world)
    runs = [(p, m) for p, m in find_runs(folder, env) if m.seed == seed]
    if not runs:
        raise ArtefactsError(
            f"no run of {env} with seed {seed} in {folder} (no {MANIFEST} found): train one with "
            f"'python -m training reproduce --envs {env} --seeds {seed + 1} --out {folder}'"
        )

    def differences(manifest: Manifest) -> list[str]:
        saved = _saved_settings(manifest)
        diff = [f"{k} {saved.get(k)!r} (requested {v!r})" for k, v in requested.items() if saved.get(k) != v]
        if manifest.training.get("timesteps") != budget:
            diff.append(f"timesteps {manifest.training.get('timesteps')} (requested {budget})")
        return diff

    exact = sorted(((p, m) for p, m in runs if not differences(m)), key=lambda run: _preference(folder, *run))
    if exact:
        path, manifest = exact[0]
        note = ""
        if len(exact) > 1:
            note = (
                f" ({len(exact)} runs match; preferred: the env's default configuration, then default PPO "
                f"settings, then {folder}/{env}/runs over folders below it, then the first by path; "
                f"also matching: {', '.join(str(p.parent) for p, _ in exact[1:4])}{' ...' if len(exact) > 4 else ''})"
            )
        return _artefacts(path, manifest, f"{path.parent}: exact match of the requested settings{note}", folder)
    cost_only = [
        (p, m) for p, m in runs if all(d.startswith(("planning_cost", "control_period")) for d in differences(m))
    ]
    if cost_only:
        path, manifest = cost_only[0]
        return _artefacts(
            path,
            manifest,
            f"{path.parent}: no run trained with planning_cost {wanted.planning_cost!r}; this one differs only in "
            f"{'; '.join(differences(manifest))}",
            folder,
        )
    listing = "; ".join(f"{p.parent} differs in {', '.join(differences(m))}" for p, m in runs[:5])
    raise ArtefactsError(f"no run of {env} seed {seed} in {folder} matches the requested settings: {listing}")


def resolve_artefacts(bring: Any, wanted: MetaConfig) -> Artefacts:
    """The model files of a bringup: ``--ensemble``/``--meta-policy``, or the run chosen in ``--artefacts``.

    ``bring`` is a :class:`wtp_meta.bringup.command.BringupConfig`.
    """
    world = EnvConfig(noise=bring.noise, id_fraction=bring.id_fraction, dynamics=bring.dynamics)
    if bring.ensemble is not None and bring.meta_policy is not None:
        manifest_path = Path(bring.meta_policy).parent / MANIFEST
        if manifest_path.is_file():
            manifest = read_manifest(manifest_path)
            found = _artefacts(manifest_path, manifest, f"{manifest_path}: the settings the policy was trained with")
            return dataclasses.replace(found, ensemble=Path(bring.ensemble), meta_policy=Path(bring.meta_policy))
        return Artefacts(
            Path(bring.ensemble),
            Path(bring.meta_policy),
            wanted.resolved(bring.env),
            world,
            "the given files, the requested settings",
        )
    return choose_run(Path(bring.artefacts), bring.env, bring.artefact_seed, wanted, world, bring.timesteps)


def check_models(env_name: str, artefacts: Artefacts, meta: MetaConfig) -> None:
    """Load both model files and check they fit the env and the meta-MDP (ArtefactsError if not)."""
    from wtp_meta.arbiter import MetaPolicyFileError, load_meta_policy
    from wtp_reactive import ModelFileError, load_ensemble
    from wtp_sim import make_env

    env = make_env(env_name)
    try:
        ensemble, _ = load_ensemble(artefacts.ensemble)
    except ModelFileError as exc:
        raise ArtefactsError(str(exc)) from None
    parts = env.observation_shapes()
    spec = ensemble.spec
    shapes_fit = (
        [shape for _, shape in spec.inputs] == list(parts.values()) if spec.single_input else dict(spec.inputs) == parts
    )
    space = env.action_space
    action_fits = spec.action_dim == (int(space.n) if isinstance(space, gym.spaces.Discrete) else env.action_dim)
    if not (shapes_fit and action_fits and (spec.head == "categorical") == env.discrete):
        raise ArtefactsError(
            f"ensemble {artefacts.ensemble} is for observations {dict(spec.inputs)} and {spec.action_dim} "
            f"{spec.head} actions, but {env_name} has {parts} and {env.action_space}"
        )
    try:
        policy = load_meta_policy(artefacts.meta_policy)
    except MetaPolicyFileError as exc:
        raise ArtefactsError(str(exc)) from None
    size = meta.observation_size
    if tuple(policy.observation_space.shape) != (size,):
        raise ArtefactsError(
            f"meta-policy {artefacts.meta_policy} expects meta-observations of shape "
            f"{tuple(policy.observation_space.shape)}, but history={meta.history} ablation={meta.ablation} "
            f"gives ({size},)"
        )


def untrained_artefacts(folder: Path, env_name: str, seed: int = 0, meta: MetaConfig | None = None) -> Artefacts:
    """Seeded, untrained model files for ``env_name`` (tests, benchmarks, smoke runs): fast to make.

    The ensemble is a freshly initialised network and the meta-policy is SB3's freshly initialised
    PPO policy for the meta-MDP ``meta`` (default: the env's; with ``interrupt`` its five options
    and the plan monitor's features); both are still fixed deterministic functions, which is all
    the graph needs.
    """
    import torch
    from stable_baselines3 import PPO

    from wtp_meta.arbiter import save_meta_policy
    from wtp_meta.mdp import MetaEnv
    from wtp_reactive import EnsembleNet, ReactiveEnsemble, save_ensemble, spec_for
    from wtp_sim import make_env

    folder.mkdir(parents=True, exist_ok=True)
    world = make_env(env_name)
    torch.manual_seed(seed)
    net = EnsembleNet(spec_for(world.observation_shapes(), world.action_space))
    ensemble_path = folder / f"{env_name}_ensemble_seed{seed}.pt"
    save_ensemble(net, ensemble_path, metadata={"env": env_name, "seed": seed, "untrained": True})
    meta = MetaConfig.for_env(env_name) if meta is None else meta.resolved(env_name)
    model = PPO("MlpPolicy", MetaEnv(world, ReactiveEnsemble(net), meta), seed=seed, device="cpu")
    if meta.interrupt:
        _continue_unless_deviated(model.policy)
    policy_path = folder / f"{env_name}_meta_policy_seed{seed}{'_interrupt' if meta.interrupt else ''}.pt"
    save_meta_policy(model.policy, policy_path, {"env": env_name, "seed": seed, "untrained": True})
    return Artefacts(ensemble_path, policy_path, meta, EnvConfig(), "untrained test artefacts")


def _continue_unless_deviated(policy: Any) -> None:
    """Wire an untrained interrupting meta-policy to CONTINUE a running plan unless its last step deviated.

    A freshly initialised policy almost never prefers CONTINUE, so the graph's tests would not see a
    plan run on or be interrupted. Two hidden units of each layer copy the plan monitor's "running"
    and "deviated" features (the meta-observation's last four: running, progress, steps left,
    deviated), and CONTINUE's logit is +20 while a plan runs and -20 after a deviation; the other
    options keep their random weights. Still a fixed deterministic function of the observation.
    """
    import torch

    first, second = policy.mlp_extractor.policy_net[0], policy.mlp_extractor.policy_net[2]
    running, deviated = first.in_features - 4, first.in_features - 1
    with torch.no_grad():
        for unit, feature in ((0, running), (1, deviated)):
            first.weight[unit].zero_()
            first.weight[unit, feature] = 3.0
            first.bias[unit] = 0.0
            second.weight[unit].zero_()
            second.weight[unit, unit] = 3.0
            second.bias[unit] = 0.0
        policy.action_net.weight[CONTINUE].zero_()
        policy.action_net.weight[CONTINUE, 0] = 20.0
        policy.action_net.weight[CONTINUE, 1] = -40.0
        policy.action_net.bias[CONTINUE] = 0.0
