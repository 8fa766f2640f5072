"""One command for the whole ROS 2 graph: ``bringup --env maze --episodes 5 --artefacts results``.

Starts ``sim_node``, ``planner_node``, ``reactive_node`` and ``arbiter_node`` for one env and a
set of trained artefacts, runs the episodes, prints a summary table and exits (also
``python -m wtp_meta.bringup``; ``--help`` lists every option).

* Artefacts: ``--artefacts DIR`` is searched for run manifests (``artefacts.json``, written by
  ``python -m training reproduce``); the run used is the one of ``--artefact-seed`` whose settings
  equal the requested ones (``--alpha``, ``--horizons``, ..., ``--noise``, ``--timesteps``; the
  defaults are the env's default configuration), and bringup says which run it chose and why
  (:func:`wtp_meta.bringup.artefacts.choose_run`). Or give ``--ensemble`` and ``--meta-policy``
  (an ``artefacts.json`` beside the policy supplies the settings if present, else the requested
  ones are used).
* Both model files are loaded and checked before any node starts: a missing or corrupt file, or
  one that does not fit the env, ends with one ``error:`` line and exit status 2.
* ``--mode processes`` (default) runs every node as its own child process, supervised
  (:mod:`wtp_meta.bringup.processes`: respawn, death with the supervisor, one stop per child);
  ``--mode composed`` runs all four in this process on one executor.
* The graph stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) in domain
  ``--domain-id``; the default, ``1 + pid % 100``, keeps concurrent runs apart.
* Every episode-changing message and request is authenticated with a fresh key per run
  (:mod:`wtp_sim.interface.auth`): bringup writes it to a file only this user can read, in a private
  temporary folder removed at the end, and names the file in ``WTP_GRAPH_KEY_FILE`` for the
  nodes (never in a parameter or a command line). The summary counts what the nodes refused.

Exit status: 0 all episodes ran, 1 the graph failed, 2 bad input, 130 interrupted (SIGINT), 143
terminated (SIGTERM; both stop every node cleanly, keep the finished episodes' bags and remove the key).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wtp_meta.arbiter.node_config import ArbiterNodeConfig
from wtp_meta.bringup.artefacts import Artefacts, ArtefactsError, check_models, resolve_artefacts
from wtp_meta.bringup.processes import GraphError, run_processes
from wtp_meta.mdp import MetaConfig, MetaConfigError
from wtp_planner.node_config import PlannerNodeConfig
from wtp_reactive.node_config import ReactiveNodeConfig
from wtp_sim import EnvConfig, check_env_name, env_class, env_names
from wtp_sim.interface import auth, options
from wtp_sim.interface.records import OPTIONS
from wtp_sim.node_config import SimNodeConfig

log = logging.getLogger("wtp_meta.bringup")


@dataclass(frozen=True)
class BringupConfig:
    """Options of the bringup command itself (the meta-MDP and node options come from their configs)."""

    env: str = ""
    """Environment name (required)."""
    episodes: int = 5
    """Episodes to run."""
    artefacts: Path = Path("results")
    """Results folder of 'python -m training reproduce' to take the model files from."""
    artefact_seed: int = 0
    """Seed of the trained run to use."""
    ensemble: Path | None = None
    """Reactive ensemble file (with --meta-policy, instead of --artefacts)."""
    meta_policy: Path | None = None
    """Meta-policy file (with --ensemble, instead of --artefacts)."""
    noise: float = EnvConfig.noise
    """Action noise of the run to use (and of the simulator)."""
    id_fraction: float = EnvConfig.id_fraction
    """ID fraction of the run to use (and of the simulator)."""
    dynamics: str = EnvConfig.dynamics
    """static or moving: the world of the run to use (and of the simulator and planner; wtp_sim.moving)."""
    timesteps: int | None = None
    """PPO budget of the run to use; none: the env's default_timesteps."""
    seed: int = 0
    """Run seed: episode i is episode i of the offline evaluation of this seed."""
    task: int | None = None
    """Task of every episode; none: drawn from each episode's seed."""
    mode: str = "processes"
    """processes (one child process per node) or composed (all nodes in this process)."""
    domain_id: int | None = None
    """ROS_DOMAIN_ID of the graph, in [0, 101]; none: 1 + pid % 100."""
    record_dir: Path | None = None
    """Record one MCAP bag per episode in this folder."""
    run_timeout: float | None = None
    """Give up after this many seconds."""
    respawn_burst: int = 3
    """processes mode: respawns of one serving node allowed within --respawn-window (more: a crash loop ends the run)."""
    respawn_window: float = 60.0
    """processes mode: seconds of the respawn budget's sliding window."""
    log_level: str = "info"
    """Node log level in processes mode."""

    def __post_init__(self) -> None:
        check_env_name(self.env)
        if self.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {self.episodes}")
        if self.mode not in ("processes", "composed"):
            raise ValueError(f"--mode must be processes or composed, got {self.mode!r}")
        if self.domain_id is not None and not 0 <= self.domain_id <= 101:
            raise ValueError(f"--domain-id must be in [0, 101], got {self.domain_id}")
        if (self.ensemble is None) != (self.meta_policy is None):
            raise ValueError("give both --ensemble and --meta-policy, or --artefacts")
        EnvConfig(dynamics=self.dynamics)  # names the valid dynamics
        if self.dynamics == "moving" and not env_class(self.env).moving_supported:
            moving = ", ".join(name for name in env_names() if env_class(name).moving_supported)
            raise ValueError(f"--dynamics moving: {self.env} has no moving obstacles (envs with them: {moving})")
        if self.respawn_burst < 0:
            raise ValueError(f"--respawn-burst must be >= 0, got {self.respawn_burst}")
        if not self.respawn_window > 0 or self.respawn_window == float("inf"):
            raise ValueError(f"--respawn-window must be a finite number of seconds > 0, got {self.respawn_window}")


ARBITER_OPTIONS = (
    "plan_timeout",
    "lost_planner_timeout",
    "lost_planner_probe",
    "timeout",
    "startup_timeout",
    "planner_wait",
)
"""Arbiter node parameters that bringup passes through from its command line."""


def node_parameters(
    bring: BringupConfig, artefacts: Artefacts, meta: MetaConfig, arbiter: dict[str, Any]
) -> dict[str, dict[str, Any]]:
    """Role -> parameters of every node of the graph (from the node config dataclasses; no key material)."""
    world = artefacts.env_config
    sim = SimNodeConfig(
        env=bring.env, noise=world.noise, id_fraction=world.id_fraction, dynamics=world.dynamics, seed=bring.seed
    )
    planner = PlannerNodeConfig(env=bring.env, dynamics=world.dynamics)
    reactive = ReactiveNodeConfig(env=bring.env, ensemble=str(artefacts.ensemble))
    arbiter_cfg = ArbiterNodeConfig(
        env=bring.env,
        meta_policy=str(artefacts.meta_policy),
        ensemble=str(artefacts.ensemble),
        dynamics=world.dynamics,
        **ArbiterNodeConfig.meta_parameters(meta),
        episodes=bring.episodes,
        task=-1 if bring.task is None else bring.task,
        seed=bring.seed,
        record_dir=str(bring.record_dir or ""),
        **arbiter,
    )

    def values(config: Any) -> dict[str, Any]:
        return {k: options.parameter_value(v) for k, v in dataclasses.asdict(config).items()}

    return {
        "sim": values(sim),
        "planner": values(planner),
        "reactive": values(reactive),
        "arbiter": values(arbiter_cfg),
    }


def graph_environment(domain_id: int) -> dict[str, str]:
    """The variables that keep the graph local and private (set in this process, so children inherit)."""
    values = {"ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    if not os.environ.get("HOME") and not os.environ.get("ROS_LOG_DIR"):
        values["ROS_LOG_DIR"] = os.path.join(tempfile.gettempdir(), "wtp_ros_log")
    return values


def run_composed_here(parameters: dict[str, dict], timeout_s: float | None = None) -> dict[str, Any]:
    """All nodes in this process on one executor; returns the arbiter's run (``ArbiterRun.to_dict()``)."""
    from wtp_meta.bringup.composed_node import run_composed

    return run_composed(parameters, timeout_s=timeout_s).to_dict()


def refused_line(run: dict[str, Any]) -> str:
    """One line: what the nodes refused as forged or replayed, and what the arbiter ignored as invalid."""
    refused = run.get("refused", {})
    counts = ", ".join(f"{node} {refused.get(node, 0)}" for node in ("sim", "planner", "reactive", "arbiter"))
    return f"refused as forged or replayed: {counts}; ignored as invalid or foreign: {run.get('ignored_messages', 0)}"


def episode_status(episode: dict[str, Any]) -> str:
    """``complete``, ``incomplete: <reason>`` (cut short by a lost node) or ``invalid: <reason>``
    (not an episode of this run: the simulator answered for another episode, ...)."""
    reason = str(episode.get("invalid_reason", "")).replace("|", "/")
    if not episode.get("complete", True):
        return f"incomplete: {reason}" if reason else "incomplete"
    return f"invalid: {reason}" if reason else "complete"


def summary_table(episodes: list[dict[str, Any]]) -> str:
    """A Markdown table: one row per episode with its status, and the mean over the complete, valid
    episodes (the others are counted beside it, never averaged in)."""
    # a column only where a moving obstacle blocked a step, the arbiter cancelled a search, or a plan
    # was continued or interrupted (interruptible plans)
    optional = ("collisions", "cancellations", "continues", "interruptions")
    extra = [key for key in optional if any(e.get(key, 0) for e in episodes)]
    header = ["episode", "task", "return", "steps", "success", *OPTIONS, "fallbacks", *extra, "status"]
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
                *(str(e.get(key, 0)) for key in extra),
                episode_status(e),
            ]
        )
    valid = [e for e in episodes if episode_status(e) == "complete"]
    if valid:
        n = len(valid)

        def mean(key):
            return sum(e[key] for e in valid) / n

        rows.append(
            [
                f"mean of {n} complete",
                "",
                f"{mean('episode_return'):.2f}",
                f"{mean('steps'):.1f}",
                f"{100 * mean('success'):.0f}%",
                *(f"{sum(e['option_counts'][o] for e in valid) / n:.1f}" for o in OPTIONS),
                f"{mean('fallbacks'):.1f}",
                *(f"{sum(e.get(key, 0) for e in valid) / n:.1f}" for key in extra),
                _status_counts(episodes),
            ]
        )
    elif episodes:
        rows.append(
            ["mean", "", "n/a", "", "", *("" for _ in OPTIONS), "", *("" for _ in extra), _status_counts(episodes)]
        )
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _status_counts(episodes: list[dict[str, Any]]) -> str:
    kinds = [episode_status(e).split(":")[0] for e in episodes]
    return ", ".join(f"{kinds.count(k)} {k}" for k in ("complete", "incomplete", "invalid") if kinds.count(k))


def build_parser() -> argparse.ArgumentParser:
    parser = options.Parser(prog="bringup", description=__doc__.splitlines()[0])
    options.add_arguments(parser, BringupConfig, help_overrides={"env": f"environment name ({', '.join(env_names())})"})
    options.add_arguments(
        parser, MetaConfig, help_overrides={"alpha": "planning cost per unit of horizon of the run to use"}
    )
    options.add_arguments(
        parser,
        ArbiterNodeConfig,
        exclude=[f.name for f in dataclasses.fields(ArbiterNodeConfig) if f.name not in ARBITER_OPTIONS],
    )
    return parser


class _Terminated(KeyboardInterrupt):
    """SIGTERM, stopped like Ctrl-C (Python's default for SIGTERM would end bringup without cleanup)."""


def _terminate(_signum: int, _frame: Any) -> None:
    raise _Terminated


def main(argv: list[str] | None = None) -> int:
    # Ctrl-C must reach bringup whatever it inherited: a parent that ignores SIGINT (a background
    # job of a script, or a process whose rclpy left SIGINT ignored) would otherwise pass SIG_IGN
    # on through exec, and Python then installs no KeyboardInterrupt handler.
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _terminate)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        bring = options.from_arguments(BringupConfig, args)
        meta = options.from_arguments(MetaConfig, args).resolved(bring.env)
        arbiter = {name: getattr(args, name) for name in ARBITER_OPTIONS}
        ArbiterNodeConfig(env=bring.env, **arbiter)  # validates the timeouts
        if bring.record_dir is not None:
            _check_record_dir(bring.record_dir, bring.env, bring.episodes)
        artefacts = resolve_artefacts(bring, meta)
        log.info("artefacts: %s", artefacts.source)
        meta = _graph_meta_config(artefacts, meta)
        check_models(bring.env, artefacts, meta)
        parameters = node_parameters(bring, artefacts, meta, arbiter)
    except (ArtefactsError, MetaConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    domain_id = bring.domain_id if bring.domain_id is not None else 1 + os.getpid() % 100
    os.environ.update(graph_environment(domain_id))
    log.info("%s: %d episode(s), %s mode, ROS_DOMAIN_ID=%d", bring.env, bring.episodes, bring.mode, domain_id)
    key_folder = tempfile.mkdtemp(prefix="wtp_graph_key_")  # mode 0700: this user's only
    os.environ[auth.KEY_FILE_ENV] = str(auth.create_key_file(key_folder))
    t0 = time.perf_counter()
    try:
        if bring.mode == "processes":
            run = run_processes(
                parameters, bring.run_timeout, bring.log_level, bring.respawn_burst, bring.respawn_window
            )
        else:
            run = run_composed_here(parameters, bring.run_timeout)
    except KeyboardInterrupt as stop:
        how, status = ("terminated", 143) if isinstance(stop, _Terminated) else ("interrupted", 130)
        print(f"{how}: the graph is stopped; the bags of finished episodes are kept", file=sys.stderr)
        return status
    except (GraphError, Exception) as exc:  # the graph failed: say why in one line (details are in the node logs)
        print(f"error: the graph failed: {exc}", file=sys.stderr)
        return 1
    finally:
        os.environ.pop(auth.KEY_FILE_ENV, None)
        shutil.rmtree(key_folder, ignore_errors=True)
    wall = time.perf_counter() - t0
    episodes = run["episodes"]
    print(summary_table(episodes))
    print(refused_line(run))
    per_minute = 60.0 * len(episodes) / wall if wall > 0 else math.inf
    print(f"{len(episodes)} episode(s) in {wall:.1f} s ({per_minute:.1f} per minute), {bring.mode} mode")
    return 0


def _graph_meta_config(artefacts: Artefacts, requested: MetaConfig) -> MetaConfig:
    """The trained settings, with the requested planning-cost mode (the one thing a run may differ in)."""
    return dataclasses.replace(
        artefacts.meta_config, planning_cost=requested.planning_cost, control_period=requested.control_period
    )


def _check_record_dir(folder: Path, env: str, episodes: int) -> None:
    from wtp_meta.recording import episode_bag_path

    for path in (folder, *folder.parents):  # before any node starts: the arbiter would fail on it
        if path.exists():
            if not path.is_dir():
                raise ValueError(f"--record-dir {folder}: {path} is a file, not a folder; give a folder for the bags")
            if not os.access(path, os.W_OK):
                raise ValueError(f"--record-dir {folder}: {path} is not writable")
            break
    taken = [p for p in (episode_bag_path(folder, env, e) for e in range(episodes)) if p.exists()]
    if taken:
        raise ValueError(f"{taken[0]} exists already (bags are never overwritten): choose another --record-dir")


if __name__ == "__main__":
    sys.exit(main())
