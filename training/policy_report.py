"""How a trained meta-policy fails: greedy against sampled choices, and where the greedy one gets stuck.

``python -m training.policy_report --env navigation --run results/navigation/runs/<tag>/seed_0
[--episodes 300]`` plays the run's evaluation episodes (``episode_seed(seed, i)``, as ``reproduce``)
twice with the run's ensemble and meta-policy: choosing the most probable option (the paper's
deterministic evaluation, what Table 1 reports) and sampling the option from the policy's
distribution (seeded; what PPO trained on). For every task on which the greedy policy times out
it prints how many episodes did, whether the meta-observation stopped changing (the same
meta-observation for the last 10 decisions: a loop that a deterministic policy cannot leave) and
the policy's option probabilities there.

This is a diagnostic, not an evaluation: Table 1 stays the greedy one. ``--write`` also keeps the
report as a record, ``<out>/policy_reports/<env>__<run tag>__seed<s>.md`` (its first line names the
run, the episodes, the date and the machine), so that docs can quote its figures; ``python -m
training records check`` then holds its greedy row equal to the run's committed evaluation (a run
evaluated again makes the report stale, and the check says so).
"""

from __future__ import annotations

import argparse
import datetime
import json
import re
import sys
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from training.artefacts import ensemble_path, machine_description
from training.config import ExperimentConfig
from training.evaluation import evaluate, memo_caches
from training.pipeline import make_meta_env
from training.ppo import set_single_thread
from wtp_meta.arbiter import episode_seed, load_meta_policy
from wtp_meta.atomic import write_text
from wtp_reactive import load_ensemble
from wtp_sim.interface.records import OPTIONS

STUCK_WINDOW = 10
REPORTS = "policy_reports"
"""``--write`` puts a report in ``<out>/policy_reports/``; ``records check`` holds it against the run's eval.json."""
FIRST_LINE = re.compile(r"(?P<env>\w+), (?P<tag>\S+), seed (?P<seed>\d+), (?P<episodes>\d+) episodes, ")
META_ACTIONS = (*OPTIONS, "continue")
"""Names of the meta-actions in index order: the options, then CONTINUE (interruptible plans only)."""


def option_probabilities(model: Any, observation: np.ndarray) -> np.ndarray:
    """The meta-policy's distribution over the options at ``observation``."""
    with torch.no_grad():
        tensor, _ = model.policy.obs_to_tensor(observation)
        probabilities = model.policy.get_distribution(tensor).distribution.probs[0].numpy().astype(float)
    return probabilities / probabilities.sum()  # float32 probabilities, renormalised in float64


def sampled(model: Any, seed: int) -> Callable[[np.ndarray], int]:
    """Draw each meta-action from the policy's distribution (the options, and CONTINUE with interruptible plans)."""
    rng = np.random.default_rng(seed)

    def choose(observation: np.ndarray) -> int:
        probabilities = option_probabilities(model, observation)
        return int(rng.choice(len(probabilities), p=probabilities))

    return choose


def greedy_failures(env: Any, model: Any, episodes: int, seed: int, limit: float) -> dict[int, dict[str, Any]]:
    """Per task: greedy episodes that time out, whether they loop, the probabilities at their last decision."""
    found: dict[int, dict[str, Any]] = {}
    for episode in range(episodes):
        observation, info = env.reset(seed=episode_seed(seed, episode), options={"episode": episode})
        task, history = info["task"], []
        while True:
            probabilities = option_probabilities(model, observation)
            history.append(observation.copy())
            observation, _, terminated, truncated, info = env.step(int(np.argmax(probabilities)))
            if terminated or truncated:
                break
        summary = info["episode_summary"]
        if summary.success or summary.steps < limit:
            continue
        tail = history[-STUCK_WINDOW:]
        entry = found.setdefault(task, {"timeouts": 0, "looping": 0, "probabilities": probabilities})
        entry["timeouts"] += 1
        entry["looping"] += int(all(np.array_equal(tail[0], h) for h in tail))
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="a run folder: <out>/<env>/runs/<tag>/seed_<s>")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument(
        "--write", action="store_true", help=f"also keep the report as a record in <out>/{REPORTS}/ (docs may quote it)"
    )
    args = parser.parse_args(argv)
    set_single_thread()
    config_path = args.run / "config.json"
    if not config_path.exists():
        print(
            f"error: {config_path} not found: --run must be a trained run folder (<out>/<env>/runs/<tag>/seed_<s>)",
            file=sys.stderr,
        )
        return 2
    if args.episodes < 1:
        print(f"error: --episodes {args.episodes}: a number of episodes, at least 1", file=sys.stderr)
        return 2
    saved = json.loads(config_path.read_text())
    cfg, seed = ExperimentConfig.from_dict(saved["config"]), int(saved["seed"])
    out = args.run.parents[3]
    if args.write:  # a kept report is held against the run's evaluation, so it must play the same episodes
        eval_path = args.run / "eval.json"
        evaluated = json.loads(eval_path.read_text())["episodes"] if eval_path.exists() else None
        if evaluated != args.episodes:
            print(
                f"error: --write needs the run's evaluation with --episodes {args.episodes}; "
                + (f"{eval_path} has {evaluated}" if evaluated is not None else f"{eval_path} does not exist"),
                file=sys.stderr,
            )
            return 2
    own = args.run / "ensemble.pt"  # joint training leaves the ensemble it trained in the run folder
    ensemble, _ = load_ensemble(own if own.exists() else ensemble_path(out, cfg, seed))
    model = load_meta_policy(args.run / "meta_policy.pt")
    env = make_meta_env(cfg, ensemble, **memo_caches(cfg))
    text = report_text(env, model, cfg.env, seed, args.episodes)
    print(text, end="")
    if args.write:
        tag = args.run.parent.name
        first = (
            f"{cfg.env}, {tag}, seed {seed}, {args.episodes} episodes, {datetime.date.today().isoformat()}, "
            f"{machine_description()}: python -m training.policy_report --run {args.run} --episodes {args.episodes} "
            "--write\n\n"
        )
        path = out / REPORTS / f"{cfg.env}__{tag}__seed{seed}.md"
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, first + text)
        print(f"wrote {path}")
    return 0


def report_text(env: Any, model: Any, env_name: str, seed: int, episodes: int) -> str:
    """The report's tables: greedy against sampled, then the greedy policy's timeouts per task."""
    lines = [
        f"| {env_name} seed {seed}, {episodes} episodes | mean return | success | "
        + " | ".join(f"{o} %" for o in OPTIONS)
        + " |",
        "|---|---|---|" + "---|" * len(OPTIONS),
    ]
    ways = {
        "greedy (Table 1)": lambda o: int(np.argmax(option_probabilities(model, o))),
        "sampled": sampled(model, seed),
    }
    tasks: Counter[int] = Counter()
    for name, choose in ways.items():
        result = evaluate(env, choose, episodes, seed)
        tasks = Counter(t for t, _ in result["tasks"])
        shares = " | ".join(f"{result['option_pct'][o]:.1f}" for o in OPTIONS)
        lines.append(f"| {name} | {result['mean_return']:.2f} | {result['success_rate']:.2f} | {shares} |")
    limit = env.world.max_steps
    failures = greedy_failures(env, model, episodes, seed, limit)
    lines.append("")
    if not failures:
        lines.append("The greedy policy reaches the goal in every episode.")
        return "\n".join(lines) + "\n"
    lines += [
        f"Greedy episodes that hit the {limit}-step limit, per task:",
        "",
        "| task | timeouts / episodes | looping (same meta-observation for the last 10 decisions) | "
        "option probabilities at the last decision |",
        "|---|---|---|---|",
    ]
    for task, entry in sorted(failures.items()):
        probabilities = ", ".join(f"{o} {p:.2f}" for o, p in zip(META_ACTIONS, entry["probabilities"], strict=False))
        lines.append(f"| {task} | {entry['timeouts']} / {tasks[task]} | {entry['looping']} | {probabilities} |")
    return "\n".join(lines) + "\n"


def check_reports(out: Path) -> list[str]:
    """Each kept report names a run with its evaluation, and its greedy row is that evaluation's meta-policy."""
    problems = []
    for path in sorted((out / REPORTS).glob("*.md")):
        text = path.read_text()
        match = FIRST_LINE.match(text)
        if match is None:
            problems.append(f"{path}: not a training.policy_report report (its first line names env, run and seed)")
            continue
        eval_path = out / match["env"] / "runs" / match["tag"] / f"seed_{match['seed']}" / "eval.json"
        if not eval_path.exists():
            problems.append(f"{path}: its run's evaluation {eval_path} is not in the records")
            continue
        evaluation = json.loads(eval_path.read_text())
        greedy = re.search(r"^\| greedy \(Table 1\) \| (-?[\d.]+) \|", text, re.MULTILINE)
        saved = evaluation["methods"]["meta"]["mean_return"]
        if int(match["episodes"]) != evaluation["episodes"] or greedy is None or greedy[1] != f"{saved:.2f}":
            problems.append(
                f"{path}: its greedy row is not {eval_path}'s meta-policy ({saved:.2f} over "
                f"{evaluation['episodes']} episodes): the run was evaluated again; rerun policy_report --write"
            )
    return problems


if __name__ == "__main__":
    sys.exit(main())
