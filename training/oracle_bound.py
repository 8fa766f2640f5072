"""The optimal meta-policy's certified interval for the runs of a continuous env (Navigation, Fetch).

``python -m training.oracle_bound RESULTS --env navigation [--seeds 0,1] [--budget 1000] [--run TAG]``
computes, for every run of the env's default configuration (or of the run folder ``TAG``, an
improvement's run: its ensemble or meta-observation differ, so its optimum is its own) below ``RESULTS`` that has an
``eval.json`` (only the seeds given), the A* interval on the optimal meta-policy's return from
each task start its evaluation episodes use (:meth:`training.oracle.OracleSearch.bounded`: at
noise 0 world, planner and ensemble are deterministic; ``budget`` expansions per task start), and
adds it to the run's ``eval.json`` as the method ``oracle`` (each episode's return is its task
start's interval midpoint; ``lower_returns``, ``upper_returns`` and ``exact`` per episode). Then it
rewrites the configuration's ``summary.json`` (and ``<env>/summary.json`` and the tables for the
default configuration) from the records, as ``reproduce`` would, when every seed of the summary
has its interval: Table 1 then shows the Oracle and the Gain share, with their intervals.

The interval is a function of the world, the ensemble, the meta-MDP settings and the task starts
alone, not of the trained meta-policy: a run whose env settings, ensemble and meta-MDP settings
equal those of another run of the same seed that already holds this budget's interval for the same
episodes' task starts (a longer training budget, say, or a richer meta-observation: the settings of
:data:`OBSERVATION_ONLY` do not count) takes that record (``reused_from`` names it) instead of
searching again.

Resumable: each finished task start is written at once (atomically) to ``.oracle_bound.json`` in
the run folder (not a record: its name starts with a dot), which a new call continues from and
which is removed when the interval is in ``eval.json``; a run whose ``eval.json`` already holds an
interval of the same budget is left as it is. The ensemble is re-derived if its file is absent
(behaviour cloning, bit for bit). Runs with joint training or worsening are refused: their acting
ensemble is not the pretrained one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from training.artefacts import machine_description
from training.config import ExperimentConfig
from training.evaluation import has_oracle_bound, method_statistics
from training.oracle import OracleBound, OracleSearch, PlanMemo
from training.oracle_heuristics import SUPPORTED
from training.pipeline import ensure_ensemble
from training.ppo import set_single_thread
from training.runner import progress_bar
from wtp_meta.atomic import write_json
from wtp_meta.mdp import MetaConfig
from wtp_sim import make_env

DEFAULT_BUDGET = 1000
"""Expansions per task start: Navigation's ID starts finish well within it, about half of its OOD
starts too; the other OOD starts end with intervals a few return units wide (docs/oracle_gap.md)."""

PROGRESS = ".oracle_bound.json"

log = logging.getLogger(__name__)


def bound_run(folder: Path, out: Path, cfg: ExperimentConfig, seed: int, budget: int, bar=None) -> dict[str, Any]:
    """The run's ``oracle`` record (computed, or the one in ``eval.json`` if it has this budget's)."""
    saved = json.loads((folder / "eval.json").read_text())
    tasks = [tuple(t) for t in saved["methods"]["meta"]["tasks"]]
    starts = sorted(set(tasks))
    present = saved["methods"].get("oracle")
    if present is not None and present.get("budget") == budget:
        if bar is not None:
            bar.update(len(starts))
        return present
    twin = identical_oracle(out, folder, cfg, seed, tasks, budget)
    if twin is not None:
        source, found = twin
        if bar is not None:
            bar.update(len(starts))
        return _keep(folder, saved, {**found, "reused_from": str(source.relative_to(out))})
    progress_path = folder / PROGRESS
    done: dict[str, dict[str, Any]] = {}
    if progress_path.exists():
        kept = json.loads(progress_path.read_text())
        if kept.get("budget") == budget:
            done = kept["starts"]
    ensemble, _ = ensure_ensemble(out, cfg, seed)
    env = make_env(cfg.env, cfg.env_config())
    plans, config = PlanMemo(env), cfg.meta_config()
    for task, variant in starts:
        key = f"{task},{variant}"
        if key not in done:
            start = time.perf_counter()
            bound = OracleSearch(env, ensemble, config, task, variant, plans).bounded(budget)
            done[key] = {**dataclasses.asdict(bound), "wall_time_s": time.perf_counter() - start}
            write_json(progress_path, {"budget": budget, "starts": done})
        if bar is not None:
            bar.update(1)
    record = oracle_record([done[f"{t},{v}"] for t, v in tasks], [list(t) for t in tasks], budget)
    wall_time_s = sum(done[f"{t},{v}"]["wall_time_s"] for t, v in starts)
    record = _keep(folder, saved, record, wall_time_s=wall_time_s, machine=machine_description())
    progress_path.unlink(missing_ok=True)
    return record


def _keep(folder: Path, saved: dict[str, Any], record: dict[str, Any], **after: Any) -> dict[str, Any]:
    """``record`` with this run's episodes above its upper bounds counted (a warning if any), then the
    fields ``after``, written into the run's ``eval.json`` (``saved``) as its ``oracle`` method."""
    record = {**record, "above_upper": above_upper(saved["methods"], record), **after}
    if record["above_upper"]:
        log.warning(
            "%s: %d episodes of an evaluated method beat the oracle's upper bound", folder, record["above_upper"]
        )
    saved["methods"]["oracle"] = record
    write_json(folder / "eval.json", saved)
    return record


OBSERVATION_ONLY = ("history", "ablation", "stall")
"""Meta-MDP settings that change only what the meta-policy observes (the decisions it remembers, the
features an ablation removes, the stall feature), not the options, their costs or the states they
reach: the optimum over the option tree, and so its interval, is the same (:class:`training.oracle.OracleSearch`
reads only the horizons, alpha and the planning cost). An improvement that adds an observation
feature (``--stall true``) or an ablation therefore takes the interval of the paper's run of its seed."""


def decision_problem(meta: MetaConfig) -> MetaConfig:
    """``meta`` with the settings of :data:`OBSERVATION_ONLY` at their defaults: what the optimum depends on."""
    defaults: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(MetaConfig) if f.name in OBSERVATION_ONLY}
    return dataclasses.replace(meta, **defaults)


def identical_oracle(
    out: Path, folder: Path, cfg: ExperimentConfig, seed: int, tasks: list[tuple[int, ...]], budget: int
) -> tuple[Path, dict[str, Any]] | None:
    """Another run folder's ``oracle`` record that is this run's too, with its folder: the same seed, env
    settings, ensemble and meta-MDP settings (up to what only the meta-observation holds:
    :data:`OBSERVATION_ONLY`), this budget, and the same task start for every episode."""
    for config_path in sorted(out.glob(f"{cfg.env}/runs/*/seed_{seed}/config.json")):
        other = config_path.parent
        if other == folder or not (other / "eval.json").exists():
            continue
        theirs = ExperimentConfig.from_dict(json.loads(config_path.read_text())["config"])
        same = (
            has_oracle_bound(theirs)  # not a run whose acting ensemble was trained on (joint, worsening)
            and theirs.env_config() == cfg.env_config()
            and theirs.ensemble_tag(seed) == cfg.ensemble_tag(seed)
            and decision_problem(theirs.meta_config()) == decision_problem(cfg.meta_config())
        )
        if not same:
            continue
        record = json.loads((other / "eval.json").read_text())["methods"].get("oracle")
        if record is not None and record.get("budget") == budget and [tuple(t) for t in record["tasks"]] == tasks:
            return other, record
    return None


def oracle_record(bounds: list[dict[str, Any]], tasks: list[list[int]], budget: int) -> dict[str, Any]:
    """``eval.json``'s ``oracle`` method from each episode's :class:`OracleBound` (as a dict): the
    midpoints as returns, the incumbents' steps and options, the bounds beside."""
    episodes = [OracleBound(**{f.name: b[f.name] for f in dataclasses.fields(OracleBound)}) for b in bounds]
    counts = np.sum([e.option_counts for e in episodes], axis=0)
    result = method_statistics(
        [e.mean for e in episodes], [True] * len(episodes), [e.steps for e in episodes], counts, tasks
    )
    lower, upper = [e.lower for e in episodes], [e.upper for e in episodes]
    return {
        **result,
        "bound": "A* interval (training.oracle.OracleSearch.bounded)",
        "budget": budget,
        "mean_lower": float(np.mean(lower)),
        "mean_upper": float(np.mean(upper)),
        "exact_share": float(np.mean([e.exact for e in episodes])),
        "lower_returns": [round(v, 4) for v in lower],
        "upper_returns": [round(v, 4) for v in upper],
        "exact": [e.exact for e in episodes],
    }


def above_upper(methods: dict[str, Any], record: dict[str, Any]) -> int:
    """Episodes in which an evaluated method's return exceeds the oracle's upper bound: 0 unless the
    heuristic overestimates or the oracle's model of the options differs from the meta-step."""
    upper = np.asarray(record["upper_returns"]) + 1e-6  # the records round returns to 1e-4
    return int(sum(np.sum(np.asarray(m["returns"]) > upper) for name, m in methods.items() if name != "oracle"))


def selected_seeds(text: str | None) -> list[int] | None:
    """The seeds of a ``--seeds`` argument (``"0,1"``; None: every seed); ValueError naming a bad one."""
    try:
        return None if text is None else [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--seeds {text!r}: comma-separated integers, e.g. 0,1") from None


def check_run_folder(results: Path, env: str, run: str | None) -> None:
    """ValueError, listing the run folders there are, unless ``run`` is None or a run folder of ``env``."""
    runs = results / env / "runs"
    if run is not None and ("/" in run or not (runs / run).is_dir()):
        found = sorted(p.name for p in runs.glob("*") if p.is_dir())
        raise ValueError(f"--run {run!r}: no such run folder of {env}; found: {', '.join(found) or 'none'}")


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``--seeds`` and ``--run`` arguments that :func:`selected_runs` reads."""
    parser.add_argument("--seeds", default=None, help="comma-separated seeds (default: every evaluated seed)")
    parser.add_argument(
        "--run",
        default=None,
        help="a run folder's name under <env>/runs/ (an improvement's run, e.g. ..._boot); default: the env's "
        "default configuration",
    )


def selected_runs(
    results: Path, env: str, seeds_text: str | None, run: str | None
) -> list[tuple[Path, ExperimentConfig, int]]:
    """:func:`runs_of` for the ``--seeds`` and ``--run`` arguments of a command; ValueError naming what is
    wrong (a bad seed, an unknown run folder, no evaluated run)."""
    seeds = selected_seeds(seeds_text)
    check_run_folder(results, env, run)
    found = runs_of(results, env, seeds, run)
    if not found:
        what = f"run {run}" if run else "default configuration"
        raise ValueError(
            f"no evaluated run of {env}'s {what} in {results / env / 'runs'}"
            f"{'' if seeds is None else f' for seeds {seeds}'}"
        )
    return found


def runs_of(
    results: Path, env: str, seeds: list[int] | None, run: str | None = None
) -> list[tuple[Path, ExperimentConfig, int]]:
    """``(folder, config, seed)`` of the evaluated runs of ``env`` below ``results``: of the run folder
    named ``run`` (``<env>/runs/<run>``), or of the env's default configuration."""
    found = []
    for config_path in sorted(results.glob(f"{env}/runs/{run or '*'}/seed_*/config.json")):
        saved = json.loads(config_path.read_text())
        cfg, seed = ExperimentConfig.from_dict(saved["config"]), int(saved["seed"])
        if (run is None and not cfg.is_default()) or (seeds is not None and seed not in seeds):
            continue
        if (config_path.parent / "eval.json").exists():
            found.append((config_path.parent, cfg, seed))
    return found


def resummarise(results: Path, cfg: ExperimentConfig, folder: Path) -> bool:
    """Rewrite the config's ``summary.json`` and tables (and, for the env's default configuration, the env's
    ``summary.json`` and Table 1/2) if every seed of it has its interval; whether it did."""
    from training.reproduce import write_summary, write_tables

    path = folder.parent / "summary.json"
    if not path.exists():
        return False
    seeds = json.loads(path.read_text())["seeds"]
    evaluations = [json.loads((folder.parent / f"seed_{s}" / "eval.json").read_text()) for s in seeds]
    if not all("oracle" in e["methods"] for e in evaluations):
        return False
    write_summary(results, cfg, seeds)
    if cfg.is_default():
        write_tables(results)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.oracle_bound", description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a results folder (holds <env>/runs/<tag>/seed_<n>/)")
    parser.add_argument("--env", required=True, help=f"one of {', '.join(SUPPORTED)}")
    parser.add_argument("--budget", type=int, default=DEFAULT_BUDGET, help="A* expansions per task start")
    add_run_arguments(parser)
    args = parser.parse_args(argv)
    if args.env not in SUPPORTED:
        print(
            f"error: --env {args.env!r}: the interval is for {', '.join(SUPPORTED)} (the discrete envs' oracle "
            "is exact and part of every evaluation)",
            file=sys.stderr,
        )
        return 2
    if args.budget < 1:
        print(f"error: --budget {args.budget}: a number of expansions, at least 1", file=sys.stderr)
        return 2
    try:
        runs = selected_runs(args.results, args.env, args.seeds, args.run)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    refused = [f"{folder}" for folder, cfg, _ in runs if not has_oracle_bound(cfg)]
    if refused:
        print(
            f"error: no oracle interval for {', '.join(refused)}: it needs noise 0, planning cost alpha, a static "
            "world, no joint training and no worsening",
            file=sys.stderr,
        )
        return 2
    set_single_thread()
    total = sum(
        len({tuple(t) for t in json.loads((f / "eval.json").read_text())["methods"]["meta"]["tasks"]})
        for f, _, _ in runs
    )
    bar = progress_bar(total=total, desc=f"oracle bound {args.env}", unit="start")
    for folder, cfg, seed in runs:
        bar.set_postfix_str(f"seed {seed}")
        record = bound_run(folder, args.results, cfg, seed, args.budget, bar)
        print(
            f"{folder}: oracle {record['mean_return']:.2f} in [{record['mean_lower']:.2f}, {record['mean_upper']:.2f}], "
            f"exact on {100 * record['exact_share']:.0f}% of episodes (budget {args.budget})",
            file=sys.stderr,
        )
    bar.close()
    for folder in {f.parent: f for f, _, _ in runs}.values():
        cfg = next(c for f, c, _ in runs if f.parent == folder.parent)
        if resummarise(args.results, cfg, folder):
            print(f"rewrote {folder.parent / 'summary.json'} from the records", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
