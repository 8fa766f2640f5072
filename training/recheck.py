"""Re-evaluate saved runs and compare every episode's return with their ``eval.json``.

``python -m training.recheck RESULTS [--envs maze,...] [--seeds 0,1] [--default-only | --runs TEXT,...]``
loads, for every run folder below ``RESULTS`` that has an ``eval.json`` (only the envs and seeds
given; only the envs' default configurations, or runs whose tag contains one of the ``--runs``
texts), its ensemble and meta-policy (a legacy ``meta_policy.zip`` included), plays the same
evaluation episodes with the current code, and reports per method whether every episode's return
is identical. Use it after a change that must not change results (exit status 1 on any
difference). A run whose bulk is absent (a fresh clone holds only the records) has its ensemble
and meta-policy re-derived first by the stages that made them, so the check also confirms that
the re-derived models reproduce the committed record.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from training.config import ExperimentConfig
from training.evaluation import evaluate, fixed_option, greedy, memo_caches
from training.pipeline import ensure_bulk, make_meta_env
from training.ppo import set_single_thread
from wtp_sim import env_names
from wtp_sim.interface.records import OPTIONS


def recheck(
    results: Path,
    envs: list[str] | None = None,
    seeds: list[int] | None = None,
    default_only: bool = False,
    runs: list[str] | None = None,
) -> list[tuple[str, str, int, str, bool]]:
    """``(env, run tag, seed, method, identical)`` for every evaluated run below ``results`` that the filters keep."""
    rows = []
    for config_path in sorted(results.glob("*/runs/*/seed_*/config.json")):
        eval_path = config_path.parent / "eval.json"
        if not eval_path.exists():
            continue
        saved = json.loads(config_path.read_text())
        cfg, seed = ExperimentConfig.from_dict(saved["config"]), int(saved["seed"])
        if (envs and cfg.env not in envs) or (seeds is not None and seed not in seeds):
            continue
        if (default_only and not cfg.is_default()) or (runs and not any(text in cfg.run_tag() for text in runs)):
            continue
        reference = json.loads(eval_path.read_text())
        # the ensemble the run was evaluated with: its own after joint training or worsening
        _, ensemble, model = ensure_bulk(results, cfg, seed)
        env = make_meta_env(cfg, ensemble, **memo_caches(cfg))  # as ensure_evaluation runs it
        choices = {"meta": greedy(model), **{name: fixed_option(o) for o, name in enumerate(OPTIONS)}}
        for method, choose in choices.items():
            returns = evaluate(env, choose, int(reference["episodes"]), seed)["returns"]
            rows.append((cfg.env, cfg.run_tag(), seed, method, returns == reference["methods"][method]["returns"]))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--envs", default=None, help="comma-separated env names (default: all found)")
    parser.add_argument("--seeds", default=None, help="comma-separated seeds (default: all found)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--default-only", action="store_true", help="only the envs' default configurations")
    which.add_argument("--runs", default=None, help="only runs whose tag contains one of these comma-separated texts")
    args = parser.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",")] if args.seeds else None
    except ValueError:
        parser.error(f"--seeds must be comma-separated integers, got {args.seeds!r}")
    unknown = [e for e in (args.envs or "").split(",") if e and e not in env_names()]
    if unknown:
        parser.error(f"unknown env(s) {', '.join(unknown)} (valid: {', '.join(env_names())})")
    set_single_thread()
    rows = recheck(
        args.results,
        args.envs.split(",") if args.envs else None,
        seeds,
        args.default_only,
        args.runs.split(",") if args.runs else None,
    )
    print("| env | run | seed | method | every episode's return identical |")
    print("|---|---|---|---|---|")
    for env, tag, seed, method, same in rows:
        print(f"| {env} | {tag} | {seed} | {method} | {'yes' if same else 'NO'} |")
    if not rows:
        print(f"error: no evaluated run below {args.results} matches the filters", file=sys.stderr)
        return 2
    return 0 if all(r[-1] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
