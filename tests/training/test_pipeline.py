"""The training pipeline end to end on a tiny budget: stages, resumability, summary schema, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from training.__main__ import main
from training.artefacts import run_dir
from training.config import ConfigError, ExperimentConfig
from training.experiment_run import reproduce
from training.stats import bold_set, bootstrap_ci, table1, table2
from wtp_sim import env_names

ROOT = Path(__file__).resolve().parents[2]
TINY = {"timesteps": 300, "episodes": 4, "demo_steps": 300, "bc_epochs": 2}


@pytest.fixture(scope="module")
def tiny_results(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    cfg = ExperimentConfig(env="maze", **TINY)
    temp = tmp_path_factory.mktemp("tempdir")  # the spawned workers' temporary directory
    before = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(temp)
    try:
        summaries = reproduce(["maze"], 2, out, TINY, workers=1, progress=False)
    finally:
        if before is None:
            del os.environ["TMPDIR"]
        else:
            os.environ["TMPDIR"] = before
    left = sorted(p.name for p in temp.glob("SB3-*"))  # SB3's default logger made one per run
    assert left == [], f"training left {left} in the temporary directory"
    return out, cfg, summaries[0]


def test_summary_has_the_documented_schema(tiny_results):
    out, cfg, summary = tiny_results
    assert not (out / "maze" / "summary.json").exists() and not (out / "table1.md").exists()  # not the default config
    run = out / "maze" / "runs" / cfg.run_tag()
    saved = json.loads((run / "summary.json").read_text())
    assert saved["env"] == "maze" and saved["seeds"] == [0, 1] and saved["episodes_per_seed"] == 4
    assert set(saved["config"]) >= {"alpha", "noise", "id_fraction", "history", "timesteps", "ablation"}
    assert set(saved["methods"]) == {"meta", "reactive", "short", "medium", "long", "oracle"}
    for method in saved["methods"].values():
        assert len(method["per_seed_mean"]) == 2
        lo, hi = method["ci95"]
        assert lo <= method["mean"] <= hi
        assert 0.0 <= method["success_rate"] <= 1.0
        assert sum(method["option_pct"].values()) == pytest.approx(100.0)
    assert saved["methods"]["long"]["option_pct"]["long"] == 100.0
    for split in ("in_distribution", "in_distribution_seen", "in_distribution_unseen", "out_of_distribution"):
        assert split in saved["uncertainty"]
    assert all(t > 0 for stage in saved["stage_time_s"].values() for t in stage)  # from the records
    share = saved["gain_share"]
    assert set(share) == {"share", "best_fixed", "room", "per_seed"} and len(share["per_seed"]) == 2
    oracle = saved["methods"]["oracle"]
    assert all(
        oracle["mean"] >= saved["methods"][m]["mean"] - 1e-9 for m in ("meta", "reactive", "short", "medium", "long")
    )
    assert (run / "table1.md").read_text().count("| Maze |") == 1
    assert (run / "table2.md").exists()


def test_every_model_has_its_config_and_seed_beside_it(tiny_results):
    out, cfg, _ = tiny_results
    for seed in (0, 1):
        folder = out / "maze" / "runs" / cfg.run_tag() / f"seed_{seed}"
        saved = json.loads((folder / "config.json").read_text())
        assert saved["seed"] == seed and saved["config"] == cfg.to_dict()
        assert (folder / "meta_policy.pt").exists() and (folder / "eval.json").exists()
        manifest = json.loads((folder / "artefacts.json").read_text())
        assert manifest["seed"] == seed and manifest["default"] is False  # a tiny budget is not the default run
        assert (folder / manifest["meta_policy"]).resolve() == (folder / "meta_policy.pt").resolve()
        assert (folder / manifest["ensemble"]).is_file()
    assert not list(out.rglob(".*.tmp")) and not [p for p in out.rglob(".*") if p.is_file()]


def test_rerun_reuses_finished_work(tiny_results):
    out, cfg, summary = tiny_results
    files = [p for p in out.rglob("*") if p.suffix in {".pt", ".npz"} or p.name in ("eval.json", "artefacts.json")]
    before = {p: p.stat().st_mtime_ns for p in files}
    again = reproduce(["maze"], 2, out, TINY, workers=1, progress=False)[0]
    assert {p: p.stat().st_mtime_ns for p in files} == before
    assert again["methods"]["meta"]["per_seed_mean"] == summary["methods"]["meta"]["per_seed_mean"]


def test_experiment_run_table1_is_reproduce_on_the_same_runner(tiny_results, tmp_path):
    """``reproduce`` is the registry's ``table1`` entry: run through ``experiment run`` on finished
    runs it reads them back and writes the same summaries and tables byte for byte, and, like
    ``reproduce``, enters nothing in the results index."""
    import shutil

    from training.experiment_run import run_experiment
    from training.experiments import EXPERIMENTS

    out, cfg, _ = tiny_results
    results = tmp_path / "results"
    shutil.copytree(out, results)
    before = {p: p.read_bytes() for p in results.rglob("*") if p.is_file()}
    line = run_experiment(EXPERIMENTS["table1"], results, ["maze"], 2, TINY, workers=1, progress=False)
    assert {p: p.read_bytes() for p in results.rglob("*") if p.is_file()} == before
    assert str(results / "maze" / "runs" / cfg.run_tag() / "summary.json") in line
    assert EXPERIMENTS["table1"].grid(["maze"], 2, TINY) == [(cfg, 0), (cfg, 1)]


def test_fixed_baselines_are_paired_across_methods(tiny_results):
    out, cfg, _ = tiny_results
    ev = json.loads((out / "maze" / "runs" / cfg.run_tag() / "seed_0" / "eval.json").read_text())
    tasks = {method: result["tasks"] for method, result in ev["methods"].items()}
    assert len(tasks["meta"]) == 4 and len({str(t) for t in tasks.values()}) == 1  # same episodes for every method
    other = json.loads((out / "maze" / "runs" / cfg.run_tag() / "seed_1" / "eval.json").read_text())
    assert other["methods"]["meta"]["tasks"] != tasks["meta"]  # another seed, other episodes


def test_bootstrap_ci_and_bold_rule():
    lo, hi = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0])
    assert lo < 3.0 < hi and lo >= 1.0 and hi <= 5.0
    assert bootstrap_ci([2.0]) == (2.0, 2.0)
    methods = {
        "a": {"mean": -10.0, "ci95": [-11.0, -9.0]},
        "b": {"mean": -10.5, "ci95": [-12.0, -10.8]},
        "c": {"mean": -20.0, "ci95": [-21.0, -19.0]},
    }
    assert bold_set(methods, ["a", "b", "c"]) == {"a", "b"}


def test_tables_mark_the_best_and_overlapping_entries(tiny_results):
    _, _, summary = tiny_results
    text = table1([summary])
    assert "**" in text and "seeds [0, 1]" in text
    assert "| Maze |" in table2([summary])


@pytest.mark.parametrize(
    "args, message",
    [
        (["reproduce", "--envs", "mars"], "unknown env 'mars'; valid envs: " + ", ".join(env_names())),
        (["reproduce", "--alpha", "-1"], "alpha must be a finite number >= 0"),
        (["reproduce", "--horizons", "0,4,6"], "horizons must be three positive integers"),
        (["reproduce", "--id-fraction", "1.5"], "id_fraction must be in [0, 1]"),
        (["reproduce", "--ablation", "colour"], "ablation must be one of none, distance, history"),
        (["reproduce", "--seeds", "0"], "--seeds must be at least 1"),
    ],
)
def test_bad_input_gives_one_line_error_and_nonzero_exit(args, message, tmp_path, capsys):
    try:
        code = main([*args, "--out", str(tmp_path / "r")])
    except SystemExit as exit_:  # argparse's own errors (an unknown env) exit from parse_args
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").rglob("*.json"))


@pytest.mark.parametrize(
    "command",
    [
        ["reproduce", "--envs", "maze", "--seeds", "1"],
        ["experiment", "run", "alpha", "--envs", "maze", "--seeds", "1"],
        ["experiment", "report", "alpha"],
        ["train", "--env", "maze"],
        ["tables"],
        ["records", "check"],
        ["records", "refresh"],
    ],
)
def test_an_out_that_is_a_file_is_refused_in_one_line_before_any_work(command, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    for out in (afile, afile / "below"):
        assert main([*command, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err == f"error: --out {out}: {afile} is a file, not a folder; give a results folder", err
    assert afile.read_text() == "not a folder" and list(tmp_path.iterdir()) == [afile]


def test_missing_and_corrupt_model_files_fail_cleanly(tiny_results, tmp_path, capsys):
    out, cfg, _ = tiny_results
    ensemble = next((out / "maze" / "ensembles").glob("*.pt"))
    policy = out / "maze" / "runs" / cfg.run_tag() / "seed_0" / "meta_policy.pt"
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(b"not a zip")
    cases = [
        (["--ensemble", str(tmp_path / "none.pt"), "--meta-policy", str(policy)], "reactive ensemble file not found"),
        (["--ensemble", str(ensemble), "--meta-policy", str(tmp_path / "none.pt")], "meta-policy file not found"),
        (["--ensemble", str(ensemble), "--meta-policy", str(corrupt)], "is corrupt or unreadable"),
        (["--ensemble", str(corrupt), "--meta-policy", str(policy)], "is corrupt or unreadable"),
    ]
    for extra, message in cases:
        assert main(["evaluate", "--env", "maze", "--episodes", "2", *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err, err
    # The real command line too: exit status and a single line on stderr.
    proc = subprocess.run(
        [sys.executable, "-m", "training", "evaluate", "--env", "maze", *cases[0][0]],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 2 and cases[0][1] in proc.stderr and proc.stderr.strip().count("\n") == 0, proc.stderr


def test_evaluate_command_prints_all_methods(tiny_results, capsys):
    out, cfg, _ = tiny_results
    ensemble = next((out / "maze" / "ensembles").glob("*seed0.pt"))
    policy = out / "maze" / "runs" / cfg.run_tag() / "seed_0" / "meta_policy.pt"
    args = ["evaluate", "--env", "maze", "--episodes", "2", "--ensemble", str(ensemble), "--meta-policy", str(policy)]
    assert main(args) == 0
    assert set(json.loads(capsys.readouterr().out)) == {"meta", "reactive", "short", "medium", "long"}


def test_a_default_config_reproduce_writes_the_env_summary_and_rebuilds_the_tables(tiny_results, tmp_path):
    import shutil

    from training.reproduce import write_tables

    out, cfg, _ = tiny_results
    results = tmp_path / "results"
    shutil.copytree(out, results)
    run = results / "maze" / "runs" / cfg.run_tag()
    shutil.copy(run / "summary.json", results / "maze" / "summary.json")  # as a default-config run would
    text = write_tables(results)
    assert "| Maze |" in text and (results / "table1.md").exists() and "Oracle" in (results / "table1.md").read_text()


def test_config_round_trip_and_unknown_keys():
    cfg = ExperimentConfig(env="doorkey", alpha=0.1, ablation="history")
    assert ExperimentConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.horizons == (4, 8, 12) and "alpha0.1" in cfg.run_tag() and "history" in cfg.run_tag()
    with pytest.raises(ConfigError, match="unknown config keys"):
        ExperimentConfig.from_dict({**cfg.to_dict(), "lr": 1})
    assert np.isfinite(cfg.alpha)


def test_recheck_replays_the_saved_evaluations_exactly(tiny_results):
    from training.recheck import recheck

    out, _, _ = tiny_results
    rows = recheck(out)
    assert len(rows) == 2 * 5 and all(same for *_, same in rows)
    assert {seed for _, _, seed, _, _ in recheck(out, seeds=[1], runs=["alpha0.5_"])} == {1}
    assert recheck(out, runs=["no such run"]) == [] and recheck(out, default_only=True) == []  # TINY is not default


@pytest.mark.parametrize("env_name", ["navigation", "fetch"])
def test_a_continuous_env_is_trained_and_evaluated_with_memos_that_change_no_reward(env_name):
    import torch

    from training.evaluation import evaluate, fixed_option, memo_caches
    from training.pipeline import make_meta_env
    from wtp_meta.mdp import NoPlanCache
    from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
    from wtp_sim import make_env

    world = make_env(env_name)
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    cfg = ExperimentConfig(env=env_name)
    memo = make_meta_env(cfg, ensemble, **memo_caches(cfg))
    cold = make_meta_env(cfg, ensemble, plan_cache=NoPlanCache(), cache_reactive=False)
    for option in (0, 1):  # reactive episodes hit the time limit often; short plans
        memoised = evaluate(memo, fixed_option(option), 6, seed=0)
        computed = evaluate(cold, fixed_option(option), 6, seed=0)
        assert memoised["returns"] == computed["returns"] and memoised["tasks"] == computed["tasks"]
    rng = np.random.default_rng(0)
    options = [int(o) for o in rng.integers(0, 4, size=60)]  # as PPO would sample them
    for env in (memo, cold):
        env.reset(seed=5)
    for option in options * 2:  # a second pass repeats the first episode's states: memo hits
        a, b = memo.step(option), cold.step(option)
        assert a[1] == b[1] and a[2:4] == b[2:4] and np.array_equal(a[0], b[0])
        if a[2] or a[3]:
            for env in (memo, cold):
                env.reset(seed=5)
    again = evaluate(memo, fixed_option(1), 6, seed=0)  # the same episodes again: every plan memoised
    assert again["returns"] == computed["returns"] and memo.plans.hits > 0
    assert memo_caches(ExperimentConfig(env=env_name, noise=0.1)) == {}  # noisy states never repeat
    assert memo_caches(ExperimentConfig(env="maze")) == {}  # grid envs memoise by default


def test_policy_report_compares_greedy_and_sampled_choices_and_lists_timeouts(tiny_results, tmp_path, capsys):
    from training.policy_report import main as report_main

    out, cfg, _ = tiny_results
    run = out / "maze" / "runs" / cfg.run_tag() / "seed_0"
    assert report_main(["--run", str(run), "--episodes", "4"]) == 0
    text = capsys.readouterr().out
    rows = [line for line in text.splitlines() if line.startswith("| greedy") or line.startswith("| sampled")]
    assert len(rows) == 2 and all(len(r.split("|")) == 9 for r in rows)
    saved = json.loads((run / "eval.json").read_text())["methods"]["meta"]["mean_return"]
    assert float(rows[0].split("|")[2]) == pytest.approx(saved, abs=0.005)  # greedy = the saved evaluation
    assert "reaches the goal in every episode" in text or "hit the" in text
    assert report_main(["--run", str(tmp_path)]) == 2 and "config.json not found" in capsys.readouterr().err


def test_a_kept_policy_report_is_held_against_its_runs_evaluation(tiny_results, tmp_path, capsys):
    import shutil

    from training.policy_report import check_reports
    from training.policy_report import main as report_main

    source, cfg, _ = tiny_results
    out = tmp_path / "results"
    shutil.copytree(source, out)  # the fixture's records stay as they are
    run = out / "maze" / "runs" / cfg.run_tag() / "seed_0"
    episodes = json.loads((run / "eval.json").read_text())["episodes"]
    assert report_main(["--run", str(run), "--episodes", str(episodes), "--write"]) == 0
    printed = capsys.readouterr().out
    (kept,) = (out / "policy_reports").glob("*.md")
    assert kept.name == f"maze__{cfg.run_tag()}__seed0.md"
    first, _, body = kept.read_text().partition("\n\n")
    assert first.startswith(f"maze, {cfg.run_tag()}, seed 0, {episodes} episodes, ") and body in printed
    assert check_reports(out) == []
    # the run evaluated again (here: its saved return edited) makes the kept report stale
    evaluation = json.loads((run / "eval.json").read_text())
    evaluation["methods"]["meta"]["mean_return"] -= 1.0
    (run / "eval.json").write_text(json.dumps(evaluation))
    (problem,) = check_reports(out)
    assert "its greedy row is not" in problem and "rerun policy_report --write" in problem
    # a report that could not be held against the evaluation is refused before any work
    assert report_main(["--run", str(run), "--episodes", str(episodes + 1), "--write"]) == 2
    assert f"has {episodes}" in capsys.readouterr().err
    assert report_main(["--run", str(run), "--episodes", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err
    shutil.rmtree(run)
    assert "is not in the records" in check_reports(out)[0]
    kept.write_text("an edited note\n")
    assert "not a training.policy_report report" in check_reports(out)[0]


def test_policy_report_samples_every_meta_action_of_an_interrupting_policy(monkeypatch):
    """An interrupting meta-policy has a fifth action, CONTINUE: sampling draws over all five."""
    from training import policy_report
    from wtp_meta.mdp import CONTINUE

    distribution = np.array([0.1, 0.1, 0.1, 0.1, 0.6])
    monkeypatch.setattr(policy_report, "option_probabilities", lambda model, observation: distribution)
    choose = policy_report.sampled(None, seed=0)
    draws = Counter(choose(np.zeros(3)) for _ in range(500))
    assert set(draws) == set(range(5)) and draws[CONTINUE] > 250
    assert policy_report.META_ACTIONS[CONTINUE] == "continue"


def test_training_speed_ups_leave_the_trained_weights_and_the_infos_unchanged(tmp_path, monkeypatch):
    """Unchecked torch distributions, the lean gradient clip, foreach Adam, the direct rollout and update
    steps, the update's written-out gradients and records that copy as themselves train the same policy as SB3's own, bit for bit."""
    import contextlib
    import copy

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    from training import pipeline, ppo_update, rollout_policy
    from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
    from wtp_sim import make_env

    world = make_env("maze")
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    cfg = ExperimentConfig(env="maze", timesteps=2048)
    fast = pipeline.ensure_meta_policy(tmp_path / "fast", cfg, 0, ensemble).policy.state_dict()
    clip = torch.nn.utils.clip_grad_norm_
    monkeypatch.setattr(pipeline, "training_env", lambda envs, cfg: envs[0])  # SB3's Monitor and DummyVecEnv
    monkeypatch.setattr(pipeline, "fast_ppo_update", contextlib.nullcontext)
    monkeypatch.setattr(pipeline, "ppo_policy_kwargs", lambda cfg: None)  # SB3's default MLP and Adam
    monkeypatch.setattr(rollout_policy, "RolloutPolicy", ActorCriticPolicy)  # SB3's "MlpPolicy"
    monkeypatch.setattr(ppo_update, "MetaPPO", PPO)  # SB3's update
    checked = pipeline.ensure_meta_policy(tmp_path / "checked", cfg, 0, ensemble).policy.state_dict()
    assert fast.keys() == checked.keys() and all(torch.equal(fast[k], checked[k]) for k in fast)
    fast_curve, checked_curve = (
        json.loads((run_dir(tmp_path / name, cfg, 0) / "train.json").read_text())["curve"]
        for name in ("fast", "checked")
    )
    assert fast_curve == checked_curve and len(fast_curve["rows"]) == 2  # the same episodes, binned per 1,024 steps
    assert torch.distributions.Distribution._validate_args  # restored after training
    assert torch.nn.utils.clip_grad_norm_ is clip

    meta = pipeline.make_meta_env(cfg, ensemble)
    meta.reset(seed=0)
    _, _, _, _, info = meta.step(1)
    copied = copy.deepcopy(info)
    assert copied == info and copied["decision"] is info["decision"]  # immutable: the copy is the record
    info["terminal_observation"] = obs = np.zeros(3)  # what DummyVecEnv adds is still copied
    copied = copy.deepcopy(info)
    assert copied["terminal_observation"] is not obs and np.array_equal(copied["terminal_observation"], obs)
    assert copied["decision"] is info["decision"] and copied.keys() == info.keys()
    with pytest.raises(AttributeError):
        info["decision"].option = 0  # frozen, so sharing it is safe
