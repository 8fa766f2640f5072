"""The ``experiment`` subcommand of ``python -m training``.

``python -m training experiment run NAME [--envs ...] [--seeds N] [--workers N] [--executor ray --address A]``
runs one experiment's grid; ``python -m training experiment report NAME`` (also run at the end of
``run``) aggregates whatever has finished so far; ``python -m training experiment estimate NAME
--seeds 30 --cores 64`` projects its compute from the default runs' stage times;
``python -m training experiment list`` names them all. ``NAME`` is one of
:data:`training.experiments.EXPERIMENTS`.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
from typing import Any

from training.artefacts import machine_description
from training.config import ConfigError, ExperimentConfig
from training.cost import estimate, spent
from training.experiment_report import plain_report, report, update_index
from training.experiment_run import run_experiment
from training.experiments import EXPERIMENTS, Experiment
from training.figures import environments_figure
from training.runner import EXECUTORS
from wtp_sim.interface import options


def add_parser(sub: Any) -> None:
    """The ``experiment`` subcommand of ``python -m training``."""
    parser = sub.add_parser("experiment", help="the paper's experiments: run a grid, report it, or list them")
    parser.add_argument("action", choices=("run", "report", "estimate", "spent", "list", "environments"))
    parser.add_argument("name", nargs="?", default=None, help=f"one of {', '.join(EXPERIMENTS)}")
    parser.add_argument("--out", type=Path, default=Path("results"), help="results folder")
    parser.add_argument("--envs", default=None, help="comma-separated env names (default: the experiment's)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default: the experiment's, 5)")
    options.add_arguments(parser, ExperimentConfig, exclude=("env", "extra"))
    parser.add_argument("--workers", type=int, default=None, help="parallel processes (default: all cores)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    parser.add_argument("--executor", choices=EXECUTORS, default="local", help="local process pool or a Ray cluster")
    parser.add_argument("--address", default=None, help="with --executor ray: the cluster address (default: local)")
    parser.add_argument(
        "--bulk", action="store_true", help="with --executor ray: also bring the models back from the nodes"
    )
    parser.add_argument(
        "--cores", type=int, default=None, help="estimate: cores to project for (default: this machine's)"
    )


def command_line_overrides(args: argparse.Namespace, experiment: Experiment) -> dict[str, Any]:
    """The config options given on the command line that change the experiment's runs, minus the swept one.

    An option changes them when it differs from the config's default or, for a setting the
    experiment fixes (``moving`` fixes ``dynamics moving``), when it is given and differs from
    the fixed value: ``experiment report moving --dynamics static`` asks for the static world.
    """
    defaults = {f.name: f.default for f in dataclasses.fields(ExperimentConfig) if f.name not in ("env", "extra")}
    given = options.given(args)
    overrides = {}
    for name, default in defaults.items():
        value = getattr(args, name)
        if name in experiment.fixed:
            if name in given and value != experiment.fixed[name]:
                overrides[name] = value
        elif value != default:
            overrides[name] = value
    if experiment.parameter is not None:
        overrides.pop(experiment.parameter, None)
    return overrides


def main(args: argparse.Namespace, env_list: Any) -> str:
    """Carry out ``python -m training experiment ...``; returns what to print."""
    if args.action == "list":
        return "\n".join(f"{e.name}: {e.description} ({e.grid_text()})" for e in EXPERIMENTS.values())
    envs = env_list(args.envs) if args.envs else None
    if args.action == "environments":
        path = environments_figure(args.out, envs)
        command = "python -m training experiment environments"
        update_index(args.out, "environments", [path], 0, 0, command, machine_description())
        return f"wrote {path}"
    if args.name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {args.name!r}; valid experiments: {', '.join(EXPERIMENTS)}")
    if args.seeds is not None and args.seeds < 1:
        raise ConfigError(f"--seeds must be at least 1, got {args.seeds}")
    experiment = EXPERIMENTS[args.name]
    overrides = command_line_overrides(args, experiment)
    if args.action == "report":
        if envs is None:
            return plain_report(experiment, args.out, args.seeds, overrides)
        return report(experiment, args.out, envs, args.seeds, overrides)
    if args.action == "spent":
        return spent(experiment, args.out, envs, args.seeds or experiment.seeds, overrides)
    if args.action == "estimate":
        cores = args.cores or os.cpu_count() or 1
        return estimate(experiment, args.out, envs, args.seeds or experiment.seeds, cores, overrides)
    os.environ.setdefault("MUJOCO_GL", "egl")
    return run_experiment(
        experiment,
        args.out,
        envs,
        args.seeds,
        overrides,
        args.workers,
        args.executor,
        args.address,
        not args.no_progress,
        args.bulk,
    )
