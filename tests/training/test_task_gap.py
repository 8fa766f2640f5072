"""training.task_gap: the shortfall against the oracle, split and per task, from records alone."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest

from training.config import ExperimentConfig
from training.task_gap import TaskGapError, check_reports, main, seed_split, task_rows
from wtp_sim.interface.records import OPTIONS

ALPHA = 0.5


def _method(tasks: list[list[int]], episodes: list[tuple[int, float]]) -> dict:
    """An evaluated method from per-episode (steps, planning cost); return = -(steps + planning)."""
    returns = [-(steps + cost) for steps, cost in episodes]
    return {
        "mean_return": sum(returns) / len(returns),
        "mean_steps": sum(s for s, _ in episodes) / len(episodes),
        "returns": returns,
        "tasks": tasks,
        "option_pct": {},
        "success_rate": 1.0,
    }


def _short(task: int) -> bool:
    """The tasks where the made-up meta-policy below falls short of the made-up oracle."""
    return task % 3 == 1 or task % 4 == 1


def _evaluation(seed: int, n: int = 40) -> dict:
    rng = random.Random(seed)
    tasks = [[rng.randrange(20), 0] for _ in range(n)]
    methods = {}
    for name in ("meta", "oracle", *OPTIONS):
        episodes = []
        for task, _ in tasks:
            base = 10 + task % 7
            if name == "oracle":
                episodes.append((base, ALPHA * 5 * (task % 2)))
            elif name == "meta":  # falls short on the tasks _short() names, by steps or by planning
                episodes.append((base + (task % 3 == 1) * 2, ALPHA * 5 * (task % 2) + ALPHA * 10 * (task % 4 == 1)))
            else:
                episodes.append((base + 1, ALPHA * {"reactive": 0, "short": 5, "medium": 10, "long": 15}[name] * 2))
        methods[name] = _method(tasks, episodes)
    return {"seed": seed, "episodes": n, "methods": methods}


def test_the_split_adds_up_to_the_shortfall_and_the_task_shares_to_the_whole() -> None:
    evaluations = [_evaluation(s) for s in range(3)]
    for s, e in enumerate(evaluations):
        split = seed_split(s, e)
        assert split.extra_steps + split.extra_planning == pytest.approx(split.shortfall)
        assert split.extra_steps > 0 and split.extra_planning > 0
    rows = task_rows(evaluations, "reactive", num_in_distribution=10)
    total = sum(r.shortfall_total for r in rows)
    meta = [r for e in evaluations for r in e["methods"]["meta"]["returns"]]
    oracle = [r for e in evaluations for r in e["methods"]["oracle"]["returns"]]
    assert total == pytest.approx(sum(oracle) - sum(meta))
    assert sum(r.episodes for r in rows) == len(meta)
    for r in rows:
        assert r.in_distribution == (r.task < 10)
        if _short(r.task):
            assert r.shortfall_total > 0 and r.seeds_short == sum(
                any(t == r.task for t, _ in e["methods"]["meta"]["tasks"]) for e in evaluations
            )
        else:
            assert r.shortfall_total == pytest.approx(0.0) and r.seeds_short == 0


def test_records_without_an_oracle_or_with_other_episodes_are_refused() -> None:
    e = _evaluation(0)
    del e["methods"]["oracle"]
    with pytest.raises(TaskGapError, match="no method 'oracle'"):
        seed_split(0, e)
    e = _evaluation(0)
    e["methods"]["oracle"]["tasks"] = list(reversed(e["methods"]["oracle"]["tasks"]))
    with pytest.raises(TaskGapError, match="not the same task starts"):
        seed_split(0, e)


def _write_run(results: Path, seeds: int) -> None:
    cfg = ExperimentConfig(env="maze")
    for s in range(seeds):
        folder = results / "maze" / "runs" / cfg.run_tag() / f"seed_{s}"
        folder.mkdir(parents=True)
        (folder / "config.json").write_text(json.dumps({"config": cfg.to_dict(), "seed": s}))
        (folder / "eval.json").write_text(json.dumps(_evaluation(s)))


def test_the_command_prints_both_tables_from_records(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _write_run(tmp_path, 2)
    assert main([str(tmp_path), "--env", "maze"]) == 0
    out = capsys.readouterr().out
    assert "seeds 0,1, 40 episodes per seed" in out
    assert "| all ID |" in out and "| all OOD |" in out and "extra planning cost" in out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--env", "chess"], "chess"),
        (["--env", "maze", "--seeds", "a,b"], "comma-separated integers"),
        (["--env", "maze", "--run", "nope"], "no such run folder"),
        (["--env", "fetch"], "no evaluated run of fetch"),
    ],
)
def test_bad_arguments_name_what_is_wrong(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    _write_run(tmp_path, 1)
    assert main([str(tmp_path), *argv]) == 2
    assert message in capsys.readouterr().err


def test_a_written_report_is_a_checked_derived_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _write_run(tmp_path, 2)
    assert main([str(tmp_path), "--env", "maze", "--write"]) == 0
    (written,) = (tmp_path / "task_gap").glob("*.md")
    assert written.name == f"maze__{ExperimentConfig(env='maze').run_tag()}.md"
    assert written.read_text() in capsys.readouterr().out
    assert check_reports(tmp_path) == []
    written.write_text(written.read_text().replace("| 0 |", "| 0 | 1 |", 1))  # a hand edit
    assert "differs from what the records give" in check_reports(tmp_path)[0]
    assert main([str(tmp_path), "--env", "maze", "--write"]) == 0
    assert check_reports(tmp_path) == []
    # A new evaluation makes the report stale.
    folder = next((tmp_path / "maze" / "runs").glob("*/seed_1"))
    evaluation = json.loads((folder / "eval.json").read_text())
    evaluation["methods"]["meta"]["returns"][0] -= 5.0
    (folder / "eval.json").write_text(json.dumps(evaluation))
    assert "differs from what the records give" in check_reports(tmp_path)[0]
    (tmp_path / "task_gap" / "junk.md").write_text("not a report\n")
    assert any("not a training.task_gap report" in p for p in check_reports(tmp_path))
