"""Command line: ``python -m training {reproduce,train,evaluate,tables,runs,experiment} ...`` (``--help`` on each).

Every bad input (unknown env, out-of-range setting, missing or corrupt file) ends with a
one-line ``error: ...`` naming what was wrong and what is valid, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from training import experiment_cli, records
from training.artefacts import ArtefactError, run_dir
from training.config import ConfigError, ExperimentConfig
from training.evaluation import baselines, evaluate, greedy
from training.experiment_run import reproduce
from training.experiments import EXPERIMENTS
from training.pipeline import ensure_bulk, ensure_recordings, make_meta_env
from training.ppo import set_single_thread
from training.reproduce import write_tables
from training.runner import EXECUTORS, StoppedError
from training.stats import runs_table, table1, table2
from wtp_meta.arbiter import MetaPolicyFileError, load_meta_policy
from wtp_meta.mdp import MetaConfigError
from wtp_meta.recording import EpisodeRecorder, RecordingError
from wtp_planner import PlannerInputError
from wtp_reactive import ModelFileError, load_ensemble
from wtp_sim import EnvConfigError, UnknownEnvError, check_env_name, env_names
from wtp_sim.interface import options

USER_ERRORS = (
    MetaPolicyFileError,
    ConfigError,
    ArtefactError,
    ModelFileError,
    MetaConfigError,
    EnvConfigError,
    UnknownEnvError,
    PlannerInputError,
    RecordingError,
)


def _env_list(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError("give at least one env name")
    for name in names:
        try:
            check_env_name(name)
        except UnknownEnvError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return names


def _add_config_args(parser: argparse.ArgumentParser) -> None:
    """Every field of ExperimentConfig as an option (defaults and help from the dataclass)."""
    options.add_arguments(parser, ExperimentConfig, exclude=("env", "extra"))


def _config(args: argparse.Namespace, env: str) -> ExperimentConfig:
    return options.from_arguments(ExperimentConfig, args, env=env)


def _add_executor_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--executor", choices=EXECUTORS, default="local", help="local process pool, or a Ray cluster (optional extra)"
    )
    parser.add_argument("--address", default=None, help="with --executor ray: the cluster address (default: local)")
    parser.add_argument(
        "--bulk", action="store_true", help="with --executor ray: also bring the models back from the nodes"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = options.Parser(prog="python -m training", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=options.Parser)

    rep = sub.add_parser("reproduce", help="train and evaluate envs x seeds; write summary.json and the tables")
    rep.add_argument("--envs", type=_env_list, default=env_names(), help="comma-separated env names (default: all)")
    rep.add_argument("--seeds", type=int, default=5, help="number of seeds (0 .. N-1)")
    rep.add_argument("--out", type=Path, default=Path("results"), help="results folder")
    rep.add_argument("--workers", type=int, default=None, help="parallel processes (default: all cores)")
    rep.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    _add_executor_args(rep)
    rep.add_argument(
        "--record-episodes",
        type=int,
        default=0,
        metavar="N",
        help="record the meta-policy's first N evaluation episodes per seed as MCAP bags in <out>/<env>/bags/",
    )
    _add_config_args(rep)

    tr = sub.add_parser(
        "train", help="make one seed's artefacts (demonstrations, ensemble, meta-policy; no evaluation)"
    )
    tr.add_argument("--env", required=True, type=lambda t: _env_list(t)[0], help="env name")
    tr.add_argument("--seed", type=int, default=0, help="seed of the run")
    tr.add_argument("--out", type=Path, default=Path("results"), help="results folder")
    _add_config_args(tr)

    tab = sub.add_parser("tables", help="rebuild table1.md and table2.md from the <env>/summary.json files")
    tab.add_argument("--out", type=Path, default=Path("results"), help="results folder")
    tab.add_argument("--envs", type=_env_list, default=None, help="comma-separated env names (default: all found)")
    tab.add_argument(
        "--check",
        nargs="+",
        type=Path,
        metavar="DOC",
        default=None,
        help="instead: check that each table DOC quotes ('<!-- from results/table1.md -->') equals the records' (exit 1 if not)",
    )
    tab.add_argument("--write", action="store_true", help="with --check: rewrite the quoted tables from the records")

    rec = sub.add_parser("records", help="check the committed records: whole, in place, derived files up to date")
    rec.add_argument(
        "action",
        choices=("check", "refresh"),
        help="check: list every problem (exit 1 if any); refresh: rebuild every experiment report from the records",
    )
    rec.add_argument("--out", type=Path, default=Path("results"), help="results folder")

    runs = sub.add_parser("runs", help="one row per run folder of an env (every setting tried): meta vs best fixed")
    runs.add_argument("--out", type=Path, default=Path("results"), help="results folder")
    runs.add_argument("--env", required=True, type=lambda t: _env_list(t)[0], help="env name")

    experiment_cli.add_parser(sub)

    ev = sub.add_parser("evaluate", help="evaluate a saved meta-policy against the fixed baselines")
    ev.add_argument("--env", required=True, type=lambda t: _env_list(t)[0], help="env name")
    ev.add_argument("--meta-policy", type=Path, required=True, help="meta_policy.pt (or a legacy meta_policy.zip)")
    ev.add_argument("--ensemble", type=Path, required=True, help="reactive ensemble .pt")
    ev.add_argument("--seed", type=int, default=0, help="evaluation seed")
    ev.add_argument("--record", type=Path, default=None, metavar="DIR", help="record the meta-policy's episodes in DIR")
    ev.add_argument("--record-episodes", type=int, default=None, metavar="N", help="with --record: only the first N")
    ev.add_argument("--returns", action="store_true", help="also print every episode's return")
    _add_config_args(ev)
    return parser


def _check_results_folder(out: Path | None) -> None:
    """``--out`` must be a folder (or not exist yet), and nothing in its path a file: said before any work starts."""
    if out is None:
        return
    for path in (out, *out.parents):
        if path.exists():
            if not path.is_dir():
                raise ConfigError(f"--out {out}: {path} is a file, not a folder; give a results folder")
            break


def _check_documents(out: Path, documents: list[Path], write: bool) -> int:
    missing = [str(d) for d in documents if not d.is_file()]
    if missing:
        raise ConfigError(f"no such document: {', '.join(missing)}")
    if write:
        for document in records.write_quoted_tables(out, documents):
            print(f"rewrote the quoted tables of {document}")
    problems = records.check_quoted_tables(out, documents)
    print("\n".join(problems) or f"every quoted table in {len(documents)} document(s) equals the records'")
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        _check_results_folder(getattr(args, "out", None))
        if args.command == "reproduce":
            if args.seeds < 1:
                raise ConfigError(f"--seeds must be at least 1, got {args.seeds}")
            if args.record_episodes < 0:
                raise ConfigError(f"--record-episodes must be >= 0, got {args.record_episodes}")
            tables = EXPERIMENTS["table1"]
            overrides = experiment_cli.command_line_overrides(args, tables)
            configs = [cfg for cfg, _ in tables.grid(args.envs, 1, overrides)]
            summaries = reproduce(
                args.envs,
                args.seeds,
                args.out,
                overrides,
                args.workers,
                not args.no_progress,
                args.executor,
                args.address,
                args.bulk,
            )
            print(table1(summaries))
            print(table2(summaries))
            for cfg in configs:
                where = "<env>/summary.json, table1.md, table2.md" if cfg.is_default() else "its run folder only"
                print(f"{cfg.env}: wrote {run_dir(args.out, cfg, 0).parent}/summary.json ({where})")
            if args.record_episodes:
                for cfg in configs:
                    for seed in range(args.seeds):
                        ensure_recordings(args.out, cfg, seed, args.record_episodes)
                print(f"recorded {args.record_episodes} episode(s) per seed under {args.out}/<env>/bags/")
        elif args.command == "train":
            cfg = _config(args, args.env)
            ensure_bulk(args.out, cfg, args.seed)
            print(f"artefacts of {cfg.env} seed {args.seed}: {run_dir(args.out, cfg, args.seed)}")
        elif args.command == "tables" and args.check is not None:
            return _check_documents(args.out, args.check, args.write)
        elif args.command == "tables":
            print(write_tables(args.out, args.envs))
        elif args.command == "records" and args.action == "refresh":
            print("\n".join(records.refresh(args.out)) or f"no experiment report in {args.out / 'index.json'}")
        elif args.command == "records":
            problems = records.check(args.out)
            print("\n".join(problems) or f"the records in {args.out} are whole and consistent")
            return 1 if problems else 0
        elif args.command == "experiment":
            print(experiment_cli.main(args, _env_list))
        elif args.command == "runs":
            paths = sorted((args.out / args.env / "runs").glob("*/summary.json"))
            if not paths:
                raise ConfigError(f"no run folder with a summary.json under {args.out / args.env / 'runs'}")
            print(runs_table([json.loads(p.read_text()) for p in paths]))
        elif args.command == "evaluate":
            set_single_thread()
            cfg = _config(args, args.env)
            if args.record_episodes is not None and args.record_episodes < 0:
                raise ConfigError(f"--record-episodes must be >= 0, got {args.record_episodes}")
            ensemble, _ = load_ensemble(args.ensemble)
            model = load_meta_policy(args.meta_policy)
            env = make_meta_env(cfg, ensemble)
            if tuple(model.observation_space.shape) != env.observation_space.shape:
                raise ArtefactError(
                    f"{args.meta_policy} expects meta-observations of shape {model.observation_space.shape}, "
                    f"but --ablation {cfg.ablation} --history {cfg.history} gives {env.observation_space.shape}"
                )
            meta_env = env if args.record is None else EpisodeRecorder(env, args.record, episodes=args.record_episodes)
            rows = {"meta": evaluate(meta_env, greedy(model), cfg.episodes, args.seed)}
            if isinstance(meta_env, EpisodeRecorder):
                meta_env.close()
                print(f"recorded {len(meta_env.recorded)} episode(s) in {args.record}", file=sys.stderr)
            for name, choose in baselines(cfg).items():
                rows[name] = evaluate(env, choose, cfg.episodes, args.seed)
            keys = ("mean_return", "success_rate", "option_pct", *(("returns",) if args.returns else ()))
            print(json.dumps({k: {m: v[m] for m in keys} for k, v in rows.items()}, indent=2))
    except USER_ERRORS as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except StoppedError as exc:
        return exc.exit_status  # the runner said what it kept and discarded
    except KeyboardInterrupt:
        print("interrupted: finished stages are kept; rerun the same command to continue", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
