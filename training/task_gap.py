"""Where a run's meta-policy falls short of the optimal meta-policy, per task start, from the records alone.

``python -m training.task_gap RESULTS --env fetch [--run TAG] [--seeds 0,1]`` reads the evaluated runs of
the env's default configuration (or of the run folder ``TAG``) whose ``eval.json`` holds the method
``oracle`` (the discrete envs' exact oracle, or the continuous envs' interval midpoint from
``training.oracle_bound``) and prints two Markdown tables, without loading a model:

* per seed, the shortfall ``oracle - meta`` in mean return split exactly into its two parts: the
  extra world steps the meta-policy's episodes take, and the extra planning cost it pays. Every
  option costs 1 per executed world step and a plan ``alpha * k`` more, and nothing else enters a
  return, so ``-return = steps + planning cost`` in every episode and the two parts add up to the
  shortfall;
* per task start (pooled over the seeds' episodes), in-distribution or not, the mean return of the
  meta-policy, the oracle, the best fixed option and the reactive option alone, the shortfall, and its share of the whole
  shortfall. A task whose shortfall is a large share is where the learned choices are worse.

``--write`` also writes the output to ``RESULTS/task_gap/<env>__<run folder>.md``, a derived record that
``python -m training records check`` recomputes (a stale or edited one fails it) and that docs quote
under a ``<!-- from results/task_gap/... -->`` marker. The episodes of ``meta`` and ``oracle`` are the
same task starts in the same order (the evaluation's
episode seeds); a record where they differ is refused. Commands that reproduce what docs/oracle_gap.md
quotes are written beside the tables there.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from training.oracle_bound import add_run_arguments, selected_runs
from wtp_meta.atomic import write_text
from wtp_sim import EnvConfig, UnknownEnvError, env_class
from wtp_sim.interface.records import OPTIONS


class TaskGapError(ValueError):
    """A run's records cannot be compared against the oracle (no oracle, or mismatched episodes)."""


@dataclass(frozen=True)
class SeedSplit:
    """One seed's shortfall against the oracle, split into extra steps and extra planning cost."""

    seed: int
    meta: float
    oracle: float
    best_fixed: str
    best_fixed_return: float
    extra_steps: float
    extra_planning: float

    @property
    def shortfall(self) -> float:
        return self.oracle - self.meta

    @property
    def gain_share(self) -> float | None:
        room = self.oracle - self.best_fixed_return
        return None if room <= 0 else (self.meta - self.best_fixed_return) / room


def planning_cost(method: dict[str, Any]) -> float:
    """Mean planning cost per episode of an evaluated method: ``-return - steps`` (see the module's doc)."""
    return -float(method["mean_return"]) - float(method["mean_steps"])


def seed_split(seed: int, evaluation: dict[str, Any]) -> SeedSplit:
    methods = evaluation["methods"]
    if "oracle" not in methods:
        raise TaskGapError(f"seed {seed}: eval.json has no method 'oracle' (python -m training.oracle_bound adds it)")
    meta, oracle = methods["meta"], methods["oracle"]
    if [list(t) for t in meta["tasks"]] != [list(t) for t in oracle["tasks"]]:
        raise TaskGapError(f"seed {seed}: the meta-policy's and the oracle's episodes are not the same task starts")
    best = max(OPTIONS, key=lambda o: methods[o]["mean_return"])
    return SeedSplit(
        seed=seed,
        meta=float(meta["mean_return"]),
        oracle=float(oracle["mean_return"]),
        best_fixed=best,
        best_fixed_return=float(methods[best]["mean_return"]),
        extra_steps=float(meta["mean_steps"]) - float(oracle["mean_steps"]),
        extra_planning=planning_cost(meta) - planning_cost(oracle),
    )


@dataclass(frozen=True)
class TaskRow:
    """One task start's episodes, pooled over the seeds."""

    task: int
    in_distribution: bool
    episodes: int
    meta: float
    oracle: float
    best_fixed: float
    reactive: float
    shortfall_total: float
    """Sum over the task's episodes of ``oracle - meta``."""
    seeds_short: int
    """Seeds whose episodes of this task fall short of the oracle (by more than 0.01 on average)."""


def task_rows(evaluations: list[dict[str, Any]], best_fixed: str, num_in_distribution: int) -> list[TaskRow]:
    """Per task (variants pooled), the pooled means of ``meta``, ``oracle`` and the option ``best_fixed``."""
    pooled: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    short: dict[int, int] = defaultdict(int)
    for evaluation in evaluations:
        methods = evaluation["methods"]
        for name in ("meta", "oracle", best_fixed, "reactive"):
            for (task, _variant), ret in zip(methods[name]["tasks"], methods[name]["returns"], strict=True):
                pooled[int(task)][name].append(float(ret))
        gaps: dict[int, list[float]] = defaultdict(list)
        for (task, _variant), m, o in zip(
            methods["meta"]["tasks"], methods["meta"]["returns"], methods["oracle"]["returns"], strict=True
        ):
            gaps[int(task)].append(o - m)
        for task, g in gaps.items():
            short[task] += sum(g) / len(g) > 0.01
    rows = []
    for task in sorted(pooled):
        by = pooled[task]
        rows.append(
            TaskRow(
                task=task,
                in_distribution=task < num_in_distribution,
                episodes=len(by["meta"]),
                meta=sum(by["meta"]) / len(by["meta"]),
                oracle=sum(by["oracle"]) / len(by["oracle"]),
                best_fixed=sum(by[best_fixed]) / len(by[best_fixed]),
                reactive=sum(by["reactive"]) / len(by["reactive"]),
                shortfall_total=sum(o - m for o, m in zip(by["oracle"], by["meta"], strict=True)),
                seeds_short=short[task],
            )
        )
    return rows


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.0f}%"


def report(splits: list[SeedSplit], rows: list[TaskRow], best_fixed: str, interval: bool) -> str:
    seeds = len(splits)
    lines = [
        "| seed | meta | oracle | best fixed | gain share | shortfall | of it: extra steps | of it: extra planning cost |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for s in splits:
        lines.append(
            f"| {s.seed} | {s.meta:.2f} | {s.oracle:.2f} | {s.best_fixed} {s.best_fixed_return:.2f} | "
            f"{_pct(s.gain_share)} | {s.shortfall:.2f} | {s.extra_steps:.2f} | {s.extra_planning:.2f} |"
        )
    n = len(splits)
    lines.append(
        f"| mean | {sum(s.meta for s in splits) / n:.2f} | {sum(s.oracle for s in splits) / n:.2f} | | | "
        f"{sum(s.shortfall for s in splits) / n:.2f} | {sum(s.extra_steps for s in splits) / n:.2f} | "
        f"{sum(s.extra_planning for s in splits) / n:.2f} |"
    )
    total = sum(r.shortfall_total for r in rows)
    lines += [
        "",
        f"| task | ID | episodes | meta | oracle | always-{best_fixed} | always-reactive | shortfall per episode | "
        "share of the shortfall | seeds short |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        share = None if total == 0 else r.shortfall_total / total
        lines.append(
            f"| {r.task} | {'yes' if r.in_distribution else 'no'} | {r.episodes} | {r.meta:.2f} | {r.oracle:.2f} | "
            f"{r.best_fixed:.2f} | {r.reactive:.1f} | {r.shortfall_total / r.episodes:.2f} | {_pct(share)} | {r.seeds_short} of {seeds} |"
        )
    for label, part in (
        ("ID", [r for r in rows if r.in_distribution]),
        ("OOD", [r for r in rows if not r.in_distribution]),
    ):
        if part:
            episodes = sum(r.episodes for r in part)
            share = None if total == 0 else sum(r.shortfall_total for r in part) / total
            lines.append(
                f"| all {label} | | {episodes} | | | | | {sum(r.shortfall_total for r in part) / episodes:.2f} | "
                f"{_pct(share)} | |"
            )
    if interval:
        lines += ["", "The oracle's returns are its interval's midpoints (training.oracle_bound)."]
    return "\n".join(lines)


REPORTS = "task_gap"
"""``--write`` puts a report in ``<results>/task_gap/<env>__<run folder>.md``; ``records check`` recomputes it."""


def gap_text(results: Path, env: str, seeds: str | None = None, run: str | None = None) -> str:
    """The command's output for these arguments (its first line names env, run folder and seeds read).

    ValueError (TaskGapError among them) naming what is wrong: an unknown env, a bad seed or run
    folder, no evaluated run, several run folders, records without an oracle.
    """
    try:
        env_class(env)
    except UnknownEnvError as err:
        raise ValueError(f"--env: {err}") from None
    runs = selected_runs(results, env, seeds, run)
    folders = sorted({folder.parent.name for folder, _, _ in runs})
    if len(folders) > 1:
        raise ValueError(f"runs of {len(folders)} run folders found ({', '.join(folders)}); name one with --run")
    cfg = runs[0][1]
    evaluations = [json.loads((folder / "eval.json").read_text()) for folder, _, _ in runs]
    splits = [seed_split(seed, e) for (_, _, seed), e in zip(runs, evaluations, strict=True)]
    # The best fixed option over the seeds, as the summary's gain share takes it.
    best = max(OPTIONS, key=lambda o: sum(e["methods"][o]["mean_return"] for e in evaluations))
    num_id = EnvConfig(id_fraction=cfg.id_fraction).num_in_distribution
    interval = any("bound" in e["methods"]["oracle"] for e in evaluations)
    seeds_read = ",".join(str(s.seed) for s in splits)
    header = f"{env}, {folders[0]}, seeds {seeds_read}, {evaluations[0]['episodes']} episodes per seed"
    return f"{header}\n\n{report(splits, task_rows(evaluations, best, num_id), best, interval)}\n"


def report_path(results: Path, text: str) -> Path:
    """Where ``--write`` puts the report ``text`` (named by its first line's env and run folder)."""
    env, folder = text.split(",", 2)[:2]
    return results / REPORTS / f"{env}__{folder.strip()}.md"


def check_reports(results: Path) -> list[str]:
    """Each written report equals what its first line's env, run folder and seeds give from the records now."""
    problems = []
    for path in sorted((results / REPORTS).glob("*.md")):
        text = path.read_text()
        match = re.match(r"(\w+), (\S+), seeds ([\d,]+), ", text)
        if match is None:
            problems.append(f"{path}: not a training.task_gap report (its first line names env, run and seeds)")
            continue
        env, folder, seeds = match.groups()
        try:
            again = gap_text(results, env, seeds, folder)
        except ValueError as err:
            problems.append(f"{path}: cannot be recomputed from the records ({err})")
            continue
        if again != text:
            problems.append(
                f"{path} differs from what the records give (python -m training.task_gap {results} --env {env} "
                f"--run {folder} --write rewrites it)"
            )
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.task_gap", description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a results folder (holds <env>/runs/<tag>/seed_<n>/)")
    parser.add_argument("--env", required=True, help="the env whose runs to read")
    add_run_arguments(parser)
    parser.add_argument(
        "--write",
        action="store_true",
        help=f"also write the report to RESULTS/{REPORTS}/ (a record that docs can quote)",
    )
    args = parser.parse_args(argv)
    try:
        text = gap_text(args.results, args.env, args.seeds, args.run)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(text, end="")
    if args.write:
        path = report_path(args.results, text)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, text)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
