"""One command for the whole ROS 2 graph: ``bringup --env maze --episodes 5 --artefacts results``.

Starts ``sim_node``, ``planner_node``, ``reactive_node`` and ``arbiter_node`` for one env and a
set of trained artefacts, runs the episodes, prints a summary table and exits (also
``python -m wtp_meta.bringup``; ``--help`` lists every option).

* Artefacts: ``--artefacts DIR`` is a results folder of ``python -m training reproduce``; the
  run used is the env's default-config run (alpha 0.5, no noise, ID fraction 0.5, history 4,
  no ablation, the env's horizons, the requested planning-cost mode), seed 0, with the most
  PPO timesteps. Its ``config.json`` supplies the meta-MDP settings and the ensemble. Or give
  ``--ensemble`` and ``--meta-policy`` (a ``config.json`` beside the policy is used if present).
  ``--train-missing`` runs ``python -m training reproduce --envs ENV --seeds 1`` first when the
  artefacts are missing (with its progress bar).
* Both model files are loaded and checked before any node starts: a missing or corrupt file,
  or one that does not fit the env, ends with one ``error:`` line and exit status 2.
* ``--mode processes`` (default) runs every node as its own child process (the venv's Python
  on the node module, the way a launch file would); ``--mode composed`` runs all four in this
  process on one executor. Children inherit this environment (run under ``scripts/ros_env.sh``)
  and are always stopped on exit, Ctrl-C included.
* The graph stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in domain
  ``--domain-id``; the default, ``1 + pid % 100``, keeps concurrent runs apart.

Exit status: 0 all episodes ran, 1 the graph failed, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wtp_meta.arbiter import MetaPolicyFileError, load_meta_policy
from wtp_meta.meta_env import ABLATIONS, DEFAULT_HORIZONS, OPTIONS, PLANNING_COST_MODES, MetaConfig, MetaConfigError

log = logging.getLogger("wtp_meta.bringup")

NODE_MODULES: dict[str, str] = {
    "sim": "wtp_sim.sim_node",
    "planner": "wtp_planner.planner_node",
    "reactive": "wtp_reactive.reactive_node",
    "arbiter": "wtp_meta.arbiter_node",
}
"""Role -> module run as ``python -m MODULE --ros-args ...`` in processes mode."""
DEFAULT_RUN = {"alpha": 0.5, "noise": 0.0, "id_fraction": 0.5, "history": 4, "ablation": "none"}
"""The config fields that define the default-config run (besides horizons and planning cost)."""
STOP_GRACE_S = 5.0
"""How long a child gets to exit after SIGINT before it is terminated, then killed."""


class BringupError(ValueError):
    """Bad input for bringup: missing or unusable artefacts, an invalid option (exit status 2)."""


@dataclass(frozen=True)
class Artefacts:
    """The model files of one run and the settings they were trained with."""

    ensemble: Path
    meta_policy: Path
    settings: dict[str, Any]
    """Fields of the run's ``config.json`` (empty when there is none)."""


# -- artefacts --------------------------------------------------------------------------------


def find_default_run(artefacts: Path, env: str, planning_cost: str = "alpha") -> Artefacts | None:
    """The default-config run of ``env``, seed 0, in a reproduce results folder (module docstring)."""
    candidates = []
    for config_path in sorted((artefacts / env / "runs").glob("*/seed_0/config.json")):
        try:
            saved = json.loads(config_path.read_text())
            cfg = saved["config"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if any(cfg.get(k) != v for k, v in DEFAULT_RUN.items()):
            continue
        if list(cfg.get("horizons") or DEFAULT_HORIZONS[env]) != list(DEFAULT_HORIZONS[env]):
            continue
        if cfg.get("planning_cost", "alpha") != planning_cost:
            continue
        ensemble = artefacts / env / "ensembles" / f"{saved.get('ensemble', '')}.pt"
        candidates.append((int(cfg.get("timesteps") or 0), config_path.parent, ensemble, cfg))
    if not candidates:
        return None
    _, folder, ensemble, cfg = max(candidates, key=lambda c: c[0])
    return Artefacts(ensemble, folder / "meta_policy.zip", cfg)


def resolve_artefacts(args: argparse.Namespace) -> Artefacts:
    """The model files bringup uses, training them first if asked (``--train-missing``)."""
    if args.ensemble or args.meta_policy:
        if not (args.ensemble and args.meta_policy):
            raise BringupError("give both --ensemble and --meta-policy, or --artefacts")
        config_path = args.meta_policy.parent / "config.json"
        settings: dict[str, Any] = {}
        if config_path.is_file():
            try:
                settings = dict(json.loads(config_path.read_text()).get("config", {}))
            except (OSError, ValueError, AttributeError) as exc:
                raise BringupError(f"{config_path} is unreadable ({exc})") from exc
        return Artefacts(args.ensemble, args.meta_policy, settings)
    folder: Path = args.artefacts or Path("results")
    wanted = args.planning_cost or "alpha"
    found = find_default_run(folder, args.env, wanted)
    if found is None and args.train_missing:
        train_missing(folder, args)
        found = find_default_run(folder, args.env, wanted)
    if found is None and wanted != "alpha":
        found = find_default_run(folder, args.env, "alpha")
        if found is not None:
            log.warning("no %s-mode run of %s in %s: using the alpha-mode policy", wanted, args.env, folder)
    if found is None:
        raise BringupError(
            f"no default-config run of {args.env} (seed 0) in {folder}/{args.env}/runs: train one with "
            f"'python -m training reproduce --envs {args.env} --seeds 1 --out {folder}' or pass --train-missing"
        )
    return found


def train_missing(folder: Path, args: argparse.Namespace) -> None:
    """Train the env's default-config artefacts with ``python -m training reproduce`` (progress bar shown)."""
    command = [
        sys.executable,
        "-m",
        "training",
        "reproduce",
        "--envs",
        args.env,
        "--seeds",
        "1",
        "--out",
        str(folder),
        "--episodes",
        str(args.train_episodes),
    ]
    if args.train_timesteps:
        command += ["--timesteps", str(args.train_timesteps)]
    if args.planning_cost == "latency":
        command += ["--planning-cost", "latency", "--control-period", str(args.control_period or 0.05)]
    log.info("training missing artefacts: %s", " ".join(command))
    result = subprocess.run(command, check=False)
    if result.returncode != 0:
        raise BringupError(f"training the missing artefacts failed (exit status {result.returncode})")


def meta_config(env: str, artefacts: Artefacts, args: argparse.Namespace) -> MetaConfig:
    """The arbiter's meta-MDP: the run's settings, then the command-line overrides."""
    saved = artefacts.settings
    return MetaConfig.for_env(
        env,
        alpha=args.alpha if args.alpha is not None else float(saved.get("alpha", 0.5)),
        horizons=tuple(saved.get("horizons") or DEFAULT_HORIZONS[env]),
        history=int(saved.get("history", 4)),
        ablation=str(saved.get("ablation", "none")),
        planning_cost=args.planning_cost or str(saved.get("planning_cost", "alpha")),
        control_period=args.control_period or float(saved.get("control_period", 0.05)),
    )


def check_models(env_name: str, artefacts: Artefacts, config: MetaConfig) -> None:
    """Load both model files and check they fit the env and the meta-MDP (BringupError if not)."""
    from wtp_reactive import ModelFileError, load_ensemble
    from wtp_sim import make_env

    env = make_env(env_name)
    try:
        ensemble, _ = load_ensemble(artefacts.ensemble)
    except ModelFileError as exc:
        raise BringupError(str(exc)) from None
    spec = ensemble.spec
    if spec.observation_shape != env.observation_space.shape or spec.num_actions != env.action_space.n:
        raise BringupError(
            f"ensemble {artefacts.ensemble} is for observations {spec.observation_shape} and {spec.num_actions} "
            f"actions, but {env_name} has {env.observation_space.shape} and {env.action_space.n}"
        )
    try:
        policy = load_meta_policy(artefacts.meta_policy)
    except MetaPolicyFileError as exc:
        raise BringupError(str(exc)) from None
    size = (config.effective_history * config.features_per_step,)
    if tuple(policy.observation_space.shape) != size:
        raise BringupError(
            f"meta-policy {artefacts.meta_policy} expects meta-observations of shape "
            f"{tuple(policy.observation_space.shape)}, but history={config.history} ablation={config.ablation} "
            f"gives {size}"
        )


def untrained_artefacts(folder: Path, env_name: str, seed: int = 0) -> Artefacts:
    """Seeded, untrained model files for ``env_name`` (tests, benchmarks, smoke runs): fast to make.

    The ensemble is a freshly initialised network and the PPO policy is saved without learning;
    both are still fixed deterministic functions, which is all the graph needs.
    """
    import torch
    from stable_baselines3 import PPO

    from wtp_meta.meta_env import MetaEnv
    from wtp_meta.pretrain import ensemble_spec_for
    from wtp_reactive import EnsembleNet, ReactiveEnsemble, save_ensemble
    from wtp_sim import make_env

    folder.mkdir(parents=True, exist_ok=True)
    world = make_env(env_name)
    torch.manual_seed(seed)
    net = EnsembleNet(ensemble_spec_for(world))
    ensemble_path = folder / f"{env_name}_ensemble_seed{seed}.pt"
    save_ensemble(net, ensemble_path, metadata={"env": env_name, "seed": seed, "untrained": True})
    model = PPO(
        "MlpPolicy", MetaEnv(world, ReactiveEnsemble(net), MetaConfig.for_env(env_name)), seed=seed, device="cpu"
    )
    policy_path = folder / f"{env_name}_meta_policy_seed{seed}.zip"
    model.save(policy_path)
    return Artefacts(ensemble_path, policy_path, {})


# -- the graph ---------------------------------------------------------------------------------


def node_parameters(env: str, artefacts: Artefacts, config: MetaConfig, args: argparse.Namespace) -> dict[str, dict]:
    """Role -> parameters of every node of the graph."""
    arbiter: dict[str, Any] = {
        "env": env,
        "meta_policy": str(artefacts.meta_policy),
        "alpha": float(config.alpha),
        "horizons": [int(k) for k in config.horizons],
        "history": int(config.history),
        "ablation": config.ablation,
        "planning_cost": config.planning_cost,
        "control_period": float(config.control_period),
        "episodes": int(args.episodes),
        "task": -1 if args.task is None else int(args.task),
        "seed": int(args.seed),
        "plan_timeout": float(args.plan_timeout),
        "startup_timeout": float(args.startup_timeout),
    }
    if args.record_dir:
        arbiter["record_dir"] = str(args.record_dir)
    noise = args.noise if args.noise is not None else float(artefacts.settings.get("noise", 0.0))
    return {
        "sim": {
            "env": env,
            "noise": float(noise),
            "id_fraction": float(artefacts.settings.get("id_fraction", 0.5)),
            "seed": int(args.seed),
        },
        "planner": {"env": env},
        "reactive": {"env": env, "ensemble": str(artefacts.ensemble)},
        "arbiter": arbiter,
    }


def ros_args(parameters: dict[str, Any]) -> list[str]:
    """``--ros-args -p name:=value ...`` for a child process (empty strings are left out)."""
    out = ["--ros-args"]
    for name, value in parameters.items():
        if value == "":
            continue
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, (list, tuple)):
            text = "[" + ", ".join(map(str, value)) + "]"
        else:
            text = str(value)
        out += ["-p", f"{name}:={text}"]
    return out


def graph_environment(domain_id: int) -> dict[str, str]:
    """The variables that keep the graph local and private (set in this process, so children inherit)."""
    values = {"ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    if not os.environ.get("HOME") and not os.environ.get("ROS_LOG_DIR"):
        values["ROS_LOG_DIR"] = os.path.join(tempfile.gettempdir(), "wtp_ros_log")
    return values


def run_processes(
    parameters: dict[str, dict], timeout_s: float | None = None, log_level: str = "info"
) -> list[dict[str, Any]]:
    """Each node in its own child process; returns the episode records the arbiter wrote."""
    with tempfile.TemporaryDirectory(prefix="wtp_bringup_") as tmp:
        summary_path = Path(tmp) / "summary.json"
        arbiter_params = {**parameters["arbiter"], "summary_path": str(summary_path)}
        children: dict[str, subprocess.Popen] = {}
        try:
            for role in ("sim", "planner", "reactive"):
                if role in parameters:
                    children[role] = _spawn(role, parameters[role], log_level)
            children["arbiter"] = _spawn("arbiter", arbiter_params, log_level)
            deadline = None if timeout_s is None else time.monotonic() + timeout_s
            while children["arbiter"].poll() is None:
                for role, child in children.items():
                    if role != "arbiter" and child.poll() is not None:
                        raise RuntimeError(f"{NODE_MODULES[role]} exited early with status {child.returncode}")
                if deadline is not None and time.monotonic() > deadline:
                    raise TimeoutError(f"the episodes did not finish within {timeout_s:g} s")
                time.sleep(0.05)
            status = children["arbiter"].returncode
            if status != 0 or not summary_path.is_file():
                raise RuntimeError(f"arbiter_node exited with status {status}")
            return json.loads(summary_path.read_text())["episodes"]
        finally:
            stop_children(list(children.values()))


def _spawn(role: str, parameters: dict[str, Any], log_level: str) -> subprocess.Popen:
    command = [sys.executable, "-m", NODE_MODULES[role], *ros_args(parameters), "--log-level", log_level]
    return subprocess.Popen(command, env=dict(os.environ))


def stop_children(children: Sequence[subprocess.Popen]) -> None:
    """SIGINT every child still running, then terminate and finally kill the stragglers."""
    running = [c for c in children if c.poll() is None]
    for child in running:
        child.send_signal(signal.SIGINT)
    for stop in (None, subprocess.Popen.terminate, subprocess.Popen.kill):
        if stop is not None:
            for child in running:
                if child.poll() is None:
                    stop(child)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in running:
            try:
                child.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        running = [c for c in running if c.poll() is None]
        if not running:
            return


def run_composed_here(parameters: dict[str, dict], timeout_s: float | None = None) -> list[dict[str, Any]]:
    """All nodes in this process on one executor; returns the episode records."""
    from wtp_meta.composed_node import run_composed

    run = run_composed(parameters, timeout_s=timeout_s)
    return [e.to_dict() for e in run.episodes]


# -- the command -------------------------------------------------------------------------------


def summary_table(episodes: list[dict[str, Any]]) -> str:
    """A Markdown table: one row per episode and the mean."""
    header = ["episode", "task", "return", "steps", "success", *OPTIONS, "fallbacks"]
    rows = []
    for e in episodes:
        counts = e["option_counts"]
        rows.append(
            [
                str(e["episode"]),
                str(e["task"]),
                f"{e['episode_return']:.2f}",
                str(e["steps"]),
                "yes" if e["success"] else "no",
                *(str(counts[o]) for o in OPTIONS),
                str(e["fallbacks"]),
            ]
        )
    if episodes:
        n = len(episodes)

        def mean(key):
            return sum(e[key] for e in episodes) / n

        rows.append(
            [
                "mean",
                "",
                f"{mean('episode_return'):.2f}",
                f"{mean('steps'):.1f}",
                f"{100 * mean('success'):.0f}%",
                *(f"{sum(e['option_counts'][o] for e in episodes) / n:.1f}" for o in OPTIONS),
                f"{mean('fallbacks'):.1f}",
            ]
        )
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="bringup", description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True, help="environment name (boxpush, doorkey, maze)")
    parser.add_argument("--episodes", type=int, default=5, help="episodes to run (default 5)")
    parser.add_argument("--artefacts", type=Path, default=None, help="results folder of 'training reproduce'")
    parser.add_argument("--ensemble", type=Path, default=None, help="reactive ensemble .pt (with --meta-policy)")
    parser.add_argument("--meta-policy", type=Path, default=None, help="PPO meta_policy.zip (with --ensemble)")
    parser.add_argument("--mode", choices=("processes", "composed"), default="processes", help="how nodes run")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default 1 + pid %% 100)")
    parser.add_argument("--record-dir", type=Path, default=None, help="record one MCAP bag per episode here")
    parser.add_argument("--planning-cost", choices=PLANNING_COST_MODES, default=None, help="alpha or latency")
    parser.add_argument("--control-period", type=float, default=None, help="seconds per world step (latency mode)")
    parser.add_argument("--alpha", type=float, default=None, help="planning cost per horizon step (alpha mode)")
    parser.add_argument("--noise", type=float, default=None, help="action noise (default: the run's)")
    parser.add_argument("--task", type=int, default=None, help="task of every episode (default: drawn per seed)")
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="run seed: episode i is episode i of the offline evaluation of this seed (default 0)",
    )
    parser.add_argument("--plan-timeout", type=float, default=2.0, help="seconds before a plan falls back")
    parser.add_argument("--startup-timeout", type=float, default=60.0, help="seconds to wait for the nodes")
    parser.add_argument("--timeout", type=float, default=None, help="give up after this many seconds")
    parser.add_argument("--train-missing", action="store_true", help="train missing artefacts first")
    parser.add_argument("--train-timesteps", type=int, default=None, help="PPO timesteps when training")
    parser.add_argument("--train-episodes", type=int, default=20, help="evaluation episodes when training")
    parser.add_argument("--log-level", default="info", help="node log level in processes mode")
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        from wtp_sim import check_env_name

        check_env_name(args.env)
        if args.episodes < 1:
            raise BringupError(f"--episodes must be at least 1, got {args.episodes}")
        if args.domain_id is not None and not 0 <= args.domain_id <= 101:
            raise BringupError(f"--domain-id must be in [0, 101], got {args.domain_id}")
        if args.record_dir is not None:
            _check_record_dir(args.record_dir, args.env, args.episodes)
        artefacts = resolve_artefacts(args)
        config = meta_config(args.env, artefacts, args)
        if config.ablation not in ABLATIONS:
            raise BringupError(f"unknown ablation {config.ablation!r} in the run's config")
        check_models(args.env, artefacts, config)
        parameters = node_parameters(args.env, artefacts, config, args)
    except (BringupError, MetaConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    domain_id = args.domain_id if args.domain_id is not None else 1 + os.getpid() % 100
    os.environ.update(graph_environment(domain_id))
    log.info(
        "%s: %d episode(s), %s mode, ROS_DOMAIN_ID=%d, ensemble %s, meta-policy %s",
        args.env,
        args.episodes,
        args.mode,
        domain_id,
        artefacts.ensemble,
        artefacts.meta_policy,
    )
    t0 = time.perf_counter()
    try:
        if args.mode == "processes":
            episodes = run_processes(parameters, args.timeout, args.log_level)
        else:
            episodes = run_composed_here(parameters, args.timeout)
    except KeyboardInterrupt:
        print("interrupted: the graph is stopped; the bags of finished episodes are kept", file=sys.stderr)
        return 130
    except Exception as exc:  # the graph failed: say why in one line (details are in the node logs)
        print(f"error: the graph failed: {exc}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    print(summary_table(episodes))
    per_minute = 60.0 * len(episodes) / wall if wall > 0 else math.inf
    print(f"{len(episodes)} episode(s) in {wall:.1f} s ({per_minute:.1f} per minute), {args.mode} mode")
    return 0


def _check_record_dir(folder: Path, env: str, episodes: int) -> None:
    from wtp_meta.recording import episode_bag_path

    taken = [p for p in (episode_bag_path(folder, env, e) for e in range(episodes)) if p.exists()]
    if taken:
        raise BringupError(f"{taken[0]} exists already (bags are never overwritten): choose another --record-dir")


if __name__ == "__main__":
    sys.exit(main())
