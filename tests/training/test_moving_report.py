"""The moving experiment's report, from hand-made records: the rows, their statistics and the files."""

from __future__ import annotations

import json

from training.aggregate import Report
from training.artefacts import run_dir
from training.experiments import EXPERIMENTS
from training.moving_report import moving_outputs, moving_table


def method(mean: float, reactive: float = 50.0, **extra) -> dict:
    share = {"reactive": reactive, "short": 100.0 - reactive, "medium": 0.0, "long": 0.0}
    return {"mean_return": mean, "success_rate": 1.0, "mean_steps": 10.0, "option_pct": share, **extra}


def write_eval(out, cfg, seed, methods):
    folder = run_dir(out, cfg, seed)
    folder.mkdir(parents=True)
    (folder / "eval.json").write_text(json.dumps({"seed": seed, "episodes": cfg.episodes, "methods": methods}))


def test_the_report_puts_whole_and_interruptible_plans_side_by_side(tmp_path):
    experiment = EXPERIMENTS["moving"]
    assert experiment.env_list() == ["doorkey", "maze", "navigation"]  # the envs with moving_supported
    for seed in range(2):
        paper = {"meta": method(-20.0 - seed), **{o: method(-30.0) for o in ("reactive", "short", "medium", "long")}}
        interrupting = {
            "meta": method(-18.0 - seed, mean_interruptions=2.0 + seed, mean_collisions=0.5),
            **{o: method(-30.0) for o in ("reactive", "short", "medium", "long")},
            **{f"{o}_replan": method(-25.0, mean_interruptions=4.0) for o in ("short", "medium", "long")},
        }
        write_eval(tmp_path, experiment.config("maze", False), seed, paper)
        write_eval(tmp_path, experiment.config("maze", True), seed, interrupting)
    report = Report(experiment, tmp_path, ["maze", "navigation"], 5, {}, lambda counts: f"footer: {counts}")
    made = moving_outputs(report)
    assert [p.name for p in made] == ["blocking.json", "blocking.md", "moving_blocking.png"]
    data = json.loads((tmp_path / "moving" / "blocking.json").read_text())
    rows = data["envs"]["maze"]
    assert rows["meta-policy, whole plans (the paper's)"]["mean"] == -20.5
    assert rows["meta-policy, interruptible plans"]["interruptions_per_episode"] == 2.5
    assert rows["meta-policy, interruptible plans"]["collisions_per_episode"] == 0.5
    assert rows["long, replanning on deviation"]["seeds"] == [0, 1] and data["envs"]["navigation"] == {}
    text = (tmp_path / "moving" / "blocking.md").read_text()
    assert "| meta-policy, interruptible plans | -18.5 [" in text and "footer: maze: 2 seeds" in text
    assert "| 50.0 / 50.0 / 0.0 / 0.0 | 2.50 | 0.50 | 2 |" in text  # every option's share, then the monitor's counts
    assert moving_table({"planning": "async", "envs": {"maze": {}}}) == "No finished run yet."


def test_the_two_planning_modes_are_two_index_entries_both_rebuilt_by_the_records_check(tmp_path):
    """``experiment report moving`` and ``... --planning async`` write different files: each keeps its own
    entry in index.json and results/README.md (one did overwrite the other), and the records check
    rebuilds both from the records (a hand edit of either table is caught)."""
    from training.experiment_report import report
    from training.records import check_derived

    experiment = EXPERIMENTS["moving"]
    for planning in ("blocking", "async"):
        overrides = {} if planning == "blocking" else {"planning": "async"}
        for interrupt in (False, True):
            methods = {
                "meta": method(-20.0 - interrupt),
                **{o: method(-30.0) for o in ("reactive", "short", "medium", "long")},
            }
            write_eval(tmp_path, experiment.config("maze", interrupt, overrides), 0, methods)
        report(experiment, tmp_path, ["maze"], 5, overrides)
    index = json.loads((tmp_path / "index.json").read_text())
    assert index["moving"]["files"][0] == "moving/blocking.json"
    assert index["moving (planning async)"]["files"][0] == "moving/async.json"
    assert index["moving (planning async)"]["experiment"] == "moving" and "experiment" not in index["moving"]
    readme = (tmp_path / "README.md").read_text()
    assert "| moving | `python -m training experiment run moving --seeds 5 --envs maze`" in readme
    assert (
        "| moving (planning async) | `python -m training experiment run moving --seeds 5 --envs maze --planning async`"
        in readme
    )
    assert not [p for p in check_derived(tmp_path) if "moving" in p]
    (tmp_path / "moving" / "async.md").write_text("edited by hand\n")
    assert any("async.md differs" in p for p in check_derived(tmp_path))


def test_the_static_world_report_takes_table_1s_run_as_the_papers_row_and_writes_its_own_files(tmp_path):
    """``experiment report moving --dynamics static``: ``dynamics static`` is the config's default but not
    the experiment's fixed value, so the command line's flag must survive as an override (it was dropped,
    and the static report overwrote the moving one); the paper's row is then Table 1's own run."""
    from training.__main__ import build_parser
    from training.experiment_cli import command_line_overrides

    experiment = EXPERIMENTS["moving"]

    def overrides(*flags: str) -> dict:
        return command_line_overrides(build_parser().parse_args(["experiment", "report", "moving", *flags]), experiment)

    assert overrides() == {} and overrides("--dynamics", "moving") == {}
    assert overrides("--dynamics", "static") == {"dynamics": "static"}
    assert overrides("--planning", "async", "--alpha", "0.5") == {"planning": "async"}  # at a default: no change
    worsening = build_parser().parse_args(["experiment", "run", "worsening", "--timesteps", "20000"])
    assert command_line_overrides(worsening, EXPERIMENTS["worsening"]) == {}  # its own fixed value
    static = {"dynamics": "static"}
    assert experiment.config("maze", False, static) == EXPERIMENTS["table1"].config("maze", None)
    for interrupt in (False, True):
        methods = {
            "meta": method(-13.0 - interrupt),
            **{o: method(-20.0) for o in ("reactive", "short", "medium", "long")},
        }
        write_eval(tmp_path, experiment.config("maze", interrupt, static), 0, methods)
    made = moving_outputs(Report(experiment, tmp_path, ["maze"], 5, static, lambda counts: counts))
    assert [p.name for p in made] == ["static_blocking.json", "static_blocking.md", "moving_static_blocking.png"]
    assert not (tmp_path / "moving" / "blocking.json").exists()
    text = (tmp_path / "moving" / "static_blocking.md").read_text()
    assert text.startswith("# The static world, blocking planning: whole plans against interruptible ones")
    assert "## Maze (static world, blocking planning)" in text
    assert "| meta-policy, whole plans (the paper's) | -13.0 [" in text
