"""The experiment grids: what they share, what they write, joint training and the worsened ensemble."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from training.aggregate import table3
from training.artefacts import ArtefactError, ensemble_path, policy_path, run_dir
from training.config import ConfigError, ExperimentConfig
from training.experiment_report import report
from training.experiment_run import run_experiment
from training.experiments import EXPERIMENTS, Experiment, joint_outputs, sweep_outputs
from training.joint import JointTrainer, degrade
from training.pipeline import make_meta_env, run_seed
from training.recheck import recheck
from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
from wtp_sim import make_env
from wtp_sim.interface.records import OPTIONS


def _only(*names: str):
    """An experiment's env predicate that keeps exactly ``names``."""
    return lambda env: env.name in names


TINY = {"timesteps": 512, "episodes": 3, "demo_steps": 300, "bc_epochs": 1}


def test_every_experiment_of_the_paper_is_declared_and_picks_up_every_registered_env():
    assert set(EXPERIMENTS) >= {"ablations", "id_fraction", "alpha", "noise", "joint_training"}
    assert EXPERIMENTS["id_fraction"].values == (0.25, 0.5, 0.75, 1.0)
    assert EXPERIMENTS["alpha"].values == (0.1, 0.25, 0.5, 1.0)
    assert EXPERIMENTS["noise"].values == (0.0, 0.1, 0.2, 0.3)
    from wtp_sim import env_names

    assert EXPERIMENTS["alpha"].env_list() == env_names()


def test_runs_that_differ_in_meta_settings_share_demonstrations_and_ensembles():
    runs = EXPERIMENTS["alpha"].grid(["maze"], 2, TINY)
    assert len(runs) == 8 and len({cfg.run_tag() for cfg, _ in runs}) == 4
    assert len({cfg.ensemble_tag(seed) for cfg, seed in runs}) == 2  # one per seed, whatever alpha
    noise = EXPERIMENTS["noise"].grid(["maze"], 1, TINY)
    assert len({cfg.demo_tag() for cfg, _ in noise}) == 1
    id_fraction = EXPERIMENTS["id_fraction"].grid(["maze"], 1, TINY)
    assert len({cfg.demo_tag() for cfg, _ in id_fraction}) == 4  # new demonstrations per ID fraction
    default = EXPERIMENTS["alpha"].grid(["maze"], 1, {})
    assert [cfg.is_default() for cfg, _ in default] == [False, False, True, False]  # alpha 0.5 is Table 1's run


def synthetic_eval(seed: int, meta_return: float, reactive: float) -> dict:
    def method(ret: float, pct: dict) -> dict:
        return {"mean_return": ret, "success_rate": 1.0, "mean_steps": 10.0, "option_pct": pct}

    shares = {"reactive": reactive, "short": 0.0, "medium": 0.0, "long": 100.0 - reactive}
    methods = {"meta": method(meta_return, shares)}
    methods.update({o: method(-30.0 - i, {p: 100.0 * (p == o) for p in OPTIONS}) for i, o in enumerate(OPTIONS)})
    return {"seed": seed, "episodes": 3, "methods": methods}


def write_evals(out: Path, experiment: Experiment, env: str, results: dict) -> None:
    for value, per_seed in results.items():
        cfg = experiment.config(env, value, TINY)
        for seed, (ret, reactive) in enumerate(per_seed):
            folder = run_dir(out, cfg, seed)
            folder.mkdir(parents=True)
            (folder / "eval.json").write_text(json.dumps(synthetic_eval(seed, ret, reactive)))


def test_a_sweep_report_has_the_documented_layout_and_counts_the_seeds_it_rests_on(tmp_path):
    experiment = EXPERIMENTS["alpha"]
    write_evals(tmp_path, experiment, "maze", {0.1: [(-20, 10), (-22, 20)], 0.5: [(-15, 50)]})
    line = report(experiment, tmp_path, ["maze"], 2, TINY)
    assert "sweeps/alpha.json" in line and (tmp_path / "figures" / "sweep_alpha.png").stat().st_size > 0
    data = json.loads((tmp_path / "sweeps" / "alpha.json").read_text())
    assert data["parameter"] == "alpha" and data["values"] == [0.1, 0.25, 0.5, 1.0]
    point = data["envs"]["maze"]["0.1"]
    assert set(point) >= {"option_pct", "option_pct_ci95", "mean_return", "ci95", "seeds"}
    assert point["seeds"] == [0, 1] and point["mean_return"] == pytest.approx(-21.0)
    assert point["option_pct"]["reactive"] == pytest.approx(15.0)
    assert data["envs"]["maze"]["0.5"]["seeds"] == [0] and "0.25" not in data["envs"]["maze"]
    assert data["average"]["0.1"]["envs"] == ["maze"]
    index = (tmp_path / "README.md").read_text()
    assert "experiment run alpha --seeds 2" in index and "sweeps/alpha.json" in index


def test_an_env_run_in_part_stays_out_of_the_sweeps_average_until_its_sweep_is_whole(tmp_path):
    experiment = EXPERIMENTS["alpha"]
    whole = {a: [(-20, 10 + 20 * i), (-22, 20 + 20 * i)] for i, a in enumerate(experiment.values)}
    write_evals(tmp_path, experiment, "maze", whole)
    write_evals(tmp_path, experiment, "doorkey", whole)
    write_evals(tmp_path, experiment, "boxpush", {1.0: [(-10, 100), (-10, 100)]})  # one value so far
    report(experiment, tmp_path, ["boxpush", "doorkey", "maze"], 2, TINY)
    data = json.loads((tmp_path / "sweeps" / "alpha.json").read_text())
    assert data["partial_envs"] == ["boxpush"] and set(data["envs"]["boxpush"]) == {"1.0"}
    assert sorted(data["average"]) == ["0.1", "0.25", "0.5", "1.0"]  # every value keeps its average
    assert all(point["envs"] == ["doorkey", "maze"] for point in data["average"].values())
    assert data["average"]["1.0"]["option_pct"]["reactive"] == pytest.approx(75.0)  # boxpush's 100% left out
    assert "too few finished points" not in (tmp_path / "README.md").read_text()


def test_the_plain_report_covers_the_envs_the_sweep_ran_on_and_the_records_check_holds_the_index_to_it(tmp_path):
    """A fresh clone's ``experiment report alpha`` (no ``--envs``) must rebuild the committed sweep. An env
    with only Table 1's default point has no sweep and stays out: it was let in (Fetch and Navigation,
    one point each), so every sweep file and figure a reader rebuilt differed from the committed one."""
    from training.records import _check_reports, refresh

    experiment = EXPERIMENTS["alpha"]
    write_evals(tmp_path, experiment, "maze", {0.1: [(-20, 10)], 0.5: [(-15, 50)]})
    write_evals(tmp_path, experiment, "navigation", {0.5: [(-40, 80)]})  # Table 1's default run only
    assert experiment.report_scope(tmp_path, None, None, TINY) == (["maze"], 5)
    assert experiment.report_scope(tmp_path, ["navigation"], 2, TINY) == (["maze"], 5)  # asked for, not run yet
    report(experiment, tmp_path, ["maze"], 5, TINY)
    assert _check_reports(tmp_path) == []
    report(experiment, tmp_path, ["maze", "navigation"], 5, TINY)  # wider than the plain command's report
    assert any(
        "covers envs ['maze', 'navigation'] at 5 seeds, but 'experiment report alpha" in p
        for p in _check_reports(tmp_path)
    )
    write_evals(tmp_path, experiment, "navigation", {0.1: [(-38, 70)]})
    assert experiment.report_scope(tmp_path, None, None, TINY) == (["maze", "navigation"], 5)
    assert _check_reports(tmp_path)  # a finished seed the report does not hold yet
    (line,) = refresh(tmp_path)
    assert line.startswith("alpha (bc_epochs 1") and line.endswith(
        f"wrote {tmp_path}/sweeps/alpha.json, {tmp_path}/figures/sweep_alpha.png"
    )
    assert _check_reports(tmp_path) == []
    assert report(experiment, tmp_path, [], 5, TINY) == "alpha: wrote nothing (no env has a finished run of it yet)"
    (tmp_path / "index.json").write_text("{not json")
    with pytest.raises(ArtefactError, match="index.json is not JSON"):
        refresh(tmp_path)


def test_table3_has_an_average_row_and_bolds_the_overlapping_best(tmp_path):
    experiment = EXPERIMENTS["ablations"]
    rows = {"none": [(-20, 50), (-21, 50)], "history": [(-40, 50), (-42, 50)], "distance": [(-20.5, 50), (-21, 50)]}
    write_evals(tmp_path, experiment, "maze", rows)
    write_evals(tmp_path, experiment, "boxpush", rows)
    report(experiment, tmp_path, ["maze", "boxpush"], 2, TINY)
    data = json.loads((tmp_path / "ablations.json").read_text())
    assert set(data["envs"]["maze"]) == {"none", "history", "distance"}
    assert set(data["envs"]["maze"]["none"]) >= {"mean", "ci95", "per_seed_mean", "option_pct"}
    text = table3(data)
    average = [line for line in text.splitlines() if line.startswith("| Average")]
    assert average and "**-20.5**" in average[0] and "-41.0" in average[0] and "**-41.0**" not in average[0]
    latex = (tmp_path / "table3.tex").read_text()
    assert "\\toprule" in latex and "\\textbf{-20.5}" in latex


def test_the_papers_claims_are_checked_either_way_with_their_numbers(tmp_path):
    from training.claims import alpha_claim, claims, id_tracking_claim, noise_reactive_claim, plan_mix_claim

    rising = {0.1: [(-20, 10)], 0.25: [(-20, 30)], 0.5: [(-20, 50)], 1.0: [(-20, 70)]}
    write_evals(tmp_path / "up", EXPERIMENTS["alpha"], "maze", rising)
    report(EXPERIMENTS["alpha"], tmp_path / "up", ["maze"], 1, TINY)
    line = alpha_claim(tmp_path / "up")
    assert "**holds**" in line and "0.1: 10.0%" in line and "1.0: 70.0%" in line and "1 seeds" in line
    falling = {0.1: [(-20, 70)], 0.25: [(-20, 30)], 0.5: [(-20, 50)], 1.0: [(-20, 10)]}
    write_evals(tmp_path / "down", EXPERIMENTS["alpha"], "maze", falling)
    report(EXPERIMENTS["alpha"], tmp_path / "down", ["maze"], 1, TINY)
    assert "**does not hold**" in alpha_claim(tmp_path / "down")
    assert "**holds**" in plan_mix_claim(tmp_path / "up") and "long 0.1: 100.0%" in plan_mix_claim(tmp_path / "up")
    (tmp_path / "mix" / "sweeps").mkdir(parents=True)

    def point(reactive: float, short: float, medium: float, long: float) -> dict:
        shares = {"reactive": reactive, "short": short, "medium": medium, "long": long}
        return {"option_pct": shares, "seeds": [0], "envs": ["maze"]}

    sweep = {"values": [0.1, 1.0], "average": {"0.1": point(40, 10, 10, 40), "1.0": point(80, 15, 5, 0)}}
    (tmp_path / "mix" / "sweeps" / "alpha.json").write_text(json.dumps(sweep))
    shifted = plan_mix_claim(tmp_path / "mix")  # plans got shorter, not only fewer
    assert "**does not hold**" in shifted and "long 0.1: 66.7%, 1.0: 0.0% (range 66.7 points)" in shifted
    for name, shares, verdict in (
        ("track", (30, 45, 80, 100), "**holds**"),
        ("above", (74, 90, 96, 100), "**does not"),
    ):
        (tmp_path / name / "sweeps").mkdir(parents=True)
        points = {str(f): point(r, 0, 0, 100 - r) for f, r in zip((0.25, 0.5, 0.75, 1.0), shares, strict=True)}
        (tmp_path / name / "sweeps" / "id_fraction.json").write_text(
            json.dumps({"values": [0.25, 0.5, 0.75, 1.0], "average": points})
        )
        assert verdict in id_tracking_claim(tmp_path / name)
    assert "0.25: 74.0% (+49.0)" in id_tracking_claim(tmp_path / "above")
    noisy = {"values": [0.0, 0.3], "average": {"0.0": point(50, 10, 10, 30), "0.3": point(70, 20, 10, 0)}}
    (tmp_path / "mix" / "sweeps" / "noise.json").write_text(json.dumps(noisy))
    assert "**holds**" in noise_reactive_claim(tmp_path / "mix") and "0.3: 70.0%" in noise_reactive_claim(
        tmp_path / "mix"
    )
    ablations = {"none": [(-20, 50)], "history": [(-30, 50)], "uncertainty": [(-25, 50)]}
    ablations.update({"distance": [(-21, 50)], "previous_action": [(-20, 50)]})
    write_evals(tmp_path / "abl", EXPERIMENTS["ablations"], "maze", ablations)
    report(EXPERIMENTS["ablations"], tmp_path / "abl", ["maze"], 1, TINY)
    lines = claims(tmp_path / "abl")
    assert any("history or uncertainty" in x and "**holds**" in x and "w/o history +10.00" in x for x in lines)
    assert any("ID fraction" in x and "not run yet" in x for x in lines)
    assert "w/o history +10.00" in (tmp_path / "abl" / "README.md").read_text()


def test_unknown_experiment_and_bad_seeds_are_refused():
    from training.__main__ import main

    assert main(["experiment", "run", "alphaa", "--out", "/nonexistent"]) == 2
    assert main(["experiment", "run", "alpha", "--seeds", "0"]) == 2
    with pytest.raises(ConfigError, match="worsen must be"):
        ExperimentConfig(env="maze", worsen=-1.0)


def test_the_estimate_uses_measured_seeds_of_a_config_before_the_default_runs(tmp_path):
    from training.cost import estimate

    def write(path: Path, data: dict) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data))

    stages = {"behaviour_cloning": [50.0, 70.0], "ppo": [100.0, 5000.0, 100.0], "evaluation": [10.0]}
    for env in ("maze", "doorkey"):
        write(tmp_path / env / "summary.json", {"stage_time_s": stages, "config": {"timesteps": 60_000}})
    experiment = Experiment("alpha", "two values", "alpha", (0.25, 1.0), sweep_outputs, envs=_only("maze"), seeds=2)
    (slow, _), (fast, _) = experiment.grid(None, 1)
    for seed in (0, 1):  # alpha 0.25 fully measured: 1000 s + 20 s a run
        write(run_dir(tmp_path, slow, seed) / "train.json", {"wall_time_s": 1000.0})
        write(run_dir(tmp_path, slow, seed) / "eval.json", {"wall_time_s": 20.0})
    write(run_dir(tmp_path, fast, 0) / "train.json", {"wall_time_s": 1000.0})  # no eval.json: not finished
    text = estimate(experiment, tmp_path, None, 3, cores=1)
    # left: seed 2 of alpha 0.25 (measured: 1020 s) and seeds 0-2 of alpha 1.0 (median default PPO
    # 100 s + evaluation 10 s; the 5000 s outlier is ignored), plus behaviour cloning (median 60 s)
    # for the three seeds, whose ensembles do not exist
    assert "| maze | 6 | 4 | 1 from finished seeds of its config, 3 from the default runs |" in text
    # at the fastest measured speed: the measured seed's 1020 s, the fastest default seed's PPO (100 s)
    # and evaluation (10 s), and the fastest behaviour cloning (50 s)
    total, fastest = (1020 + 3 * 110 + 3 * 60) / 3600, (1020 + 3 * 110 + 3 * 50) / 3600
    assert f"| all | | | | {total:.1f} | {total:.1f} | {fastest:.1f} |" in text

    joint = Experiment("joint_training", "joint", "joint_training", (True,), joint_outputs, envs=_only("maze"), seeds=1)
    (doorkey_joint, _), (maze_joint, _) = joint.grid(["doorkey", "maze"], 1)
    write(run_dir(tmp_path, doorkey_joint, 0) / "train.json", {"wall_time_s": 400.0})  # 4x the default PPO
    text = estimate(joint, tmp_path, ["maze"], 1, cores=1)
    assert "joint/default PPO ratio 4.0 measured on doorkey" in text
    assert f"| all | | | | {(4 * 100 + 10 + 60) / 3600:.1f} |" in text

    # a continuous env's noisy runs memoise nothing: an unmeasured noise value costs what the
    # finished noisy runs of the env took (here 900 + 100 s), not its cheap default run
    write(tmp_path / "navigation" / "summary.json", {"stage_time_s": stages, "config": {"timesteps": 60_000}})
    noise = Experiment("noise", "two values", "noise", (0.1, 0.3), sweep_outputs, envs=_only("navigation"), seeds=1)
    (low, _), (high, _) = noise.grid(None, 1)
    write(run_dir(tmp_path, low, 0) / "config.json", {"config": low.to_dict(), "seed": 0})
    write(run_dir(tmp_path, low, 0) / "train.json", {"wall_time_s": 900.0})
    write(run_dir(tmp_path, low, 0) / "eval.json", {"wall_time_s": 100.0})
    text = estimate(noise, tmp_path, None, 2, cores=1)
    assert (
        "| navigation | 4 | 3 | 1 from finished seeds of its config, 2 from finished noisy runs of other noise values |"
        in text
    )
    assert f"| all | | | | {(3 * 1000 + 2 * 60) / 3600:.1f} |" in text


def test_the_estimate_brackets_a_median_raised_by_slow_old_seeds_with_the_fastest_seed(tmp_path):
    from training.cost import estimate

    # four default seeds trained by slow code, one by today's: the median keeps the slow figure,
    # the last column projects at the fast seed's PPO, evaluation and behaviour cloning
    stages = {
        "behaviour_cloning": [1600.0, 1600.0, 1600.0, 1600.0, 700.0],
        "ppo": [4200.0] * 4 + [420.0],
        "evaluation": [20.0] * 4 + [6.0],
    }
    (tmp_path / "maze").mkdir()
    (tmp_path / "maze" / "summary.json").write_text(
        json.dumps({"stage_time_s": stages, "config": {"timesteps": 60_000}})
    )
    experiment = Experiment("alpha", "one value", "alpha", (1.0,), sweep_outputs, envs=_only("maze"), seeds=2)
    text = estimate(experiment, tmp_path, None, 2, cores=2)
    typical, fastest = 2 * (4200 + 20 + 1600) / 3600, 2 * (420 + 6 + 700) / 3600
    assert f"| maze | 2 | 2 | 2 from the default runs | {typical:.1f} | {typical / 2:.1f} | {fastest:.1f} |" in text


def test_spent_adds_up_finished_runs_and_only_the_ensembles_the_grid_made(tmp_path):
    from training.cost import spent

    def write(path: Path, data: dict) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data))

    experiment = Experiment(
        "id_fraction", "two values", "id_fraction", (0.5, 1.0), sweep_outputs, envs=_only("maze"), seeds=2
    )
    (default, _), (_, _), (full, _), (_, _) = experiment.grid(None, 2)
    for cfg in (default, full):
        write(run_dir(tmp_path, cfg, 0) / "train.json", {"wall_time_s": 3000.0})
        write(run_dir(tmp_path, cfg, 0) / "eval.json", {"wall_time_s": 600.0})
        for seed in (0, 1):
            write(ensemble_path(tmp_path, cfg, seed).with_suffix(".json"), {"bc_wall_time_s": 1800.0})
    write(run_dir(tmp_path, full, 1) / "train.json", {"wall_time_s": 3000.0})  # no eval.json: not finished
    text = spent(experiment, tmp_path, None, 2)
    # two finished runs of 1 h each; the ID-fraction-1.0 ensembles (2 x 0.5 h) but not the default ones
    assert "| maze | 2 | 2.00 | 1.00 |" in text


def test_a_tiny_sweep_runs_end_to_end_and_resumes_without_recomputing(tmp_path):
    experiment = Experiment(
        "alpha", "tiny", "alpha", (0.5, 1.0), sweep_outputs, envs=_only("maze", "doorkey", "boxpush"), seeds=1
    )
    run_experiment(experiment, tmp_path, envs=["maze"], overrides=TINY, workers=2, progress=False)
    data = json.loads((tmp_path / "sweeps" / "alpha.json").read_text())
    assert set(data["envs"]) == {"maze"} and set(data["envs"]["maze"]) == {"0.5", "1.0"}
    ensembles = list((tmp_path / "maze" / "ensembles").glob("*.pt"))
    assert len(ensembles) == 1  # both alpha values used the same ensemble
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("eval.json")}
    run_experiment(experiment, tmp_path, envs=["maze"], overrides=TINY, workers=2, progress=False)
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("eval.json")} == stamps
    # the sweep's second part, another env: its report keeps the first part's, and leaves out an env
    # that has only its default run (Table 1's, alpha 0.5; never read here), which is not a sweep
    default_run = run_dir(tmp_path, experiment.config("boxpush", 0.5, TINY), 0) / "eval.json"
    default_run.parent.mkdir(parents=True)
    default_run.write_text("{}")
    run_experiment(experiment, tmp_path, envs=["doorkey"], overrides=TINY, workers=2, progress=False)
    data = json.loads((tmp_path / "sweeps" / "alpha.json").read_text())
    assert set(data["envs"]) == {"maze", "doorkey"} and set(data["envs"]["maze"]) == {"0.5", "1.0"}


def test_joint_training_collects_only_planned_pairs_and_changes_the_ensemble():
    world = make_env("maze")
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    cfg = ExperimentConfig(env="maze", joint_training=True)
    from wtp_meta.mdp import NoPlanCache

    env = make_meta_env(cfg, ensemble, plan_cache=NoPlanCache(), cache_reactive=False)
    trainer = JointTrainer(ensemble, env, seed=0)
    env.reset(seed=0)
    env.step(0)  # reactive: nothing collected
    assert len(trainer.buffer) == 0
    for _ in range(40):
        _, _, terminated, truncated, info = env.step(3)  # long plans
        if terminated or truncated:
            env.reset(seed=1)
    planned = len(trainer.buffer)
    assert planned >= 64
    before = [p.detach().clone() for p in ensemble.net.parameters()]
    assert trainer.update()
    assert any(not torch.equal(a, b) for a, b in zip(before, ensemble.net.parameters(), strict=True))
    obs, action = trainer.buffer[0]
    assert set(obs) == set(world.observation_shapes()) and isinstance(action, int)


def test_degrade_is_seeded_and_grows_with_the_level():
    world = make_env("maze")
    net = EnsembleNet(spec_for(world.observation_shapes(), world.action_space))
    a, b = degrade(net, 1.0, seed=3), degrade(net, 1.0, seed=3)
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))

    def distance(level: float) -> float:
        other = degrade(net, level, seed=3)
        with torch.no_grad():
            return float(sum((x - y).abs().sum() for x, y in zip(net.parameters(), other.parameters(), strict=True)))

    assert 0 < distance(0.5) < distance(2.0)


def test_a_worsening_run_fine_tunes_the_converged_policy_and_reports_before_and_after(tmp_path):
    cfg = ExperimentConfig(env="maze", worsen=1.0, extra={"base_timesteps": 512}, **TINY)
    result = run_seed(tmp_path, cfg, 0)
    methods = result["evaluation"]["methods"]
    assert {"meta", "meta_before", "meta_undegraded"} <= set(methods)
    assert (run_dir(tmp_path, cfg, 0) / "ensemble.pt").exists()
    base = cfg.replace(worsen=0.0, timesteps=512, extra={})
    assert (run_dir(tmp_path, base, 0) / "meta_policy.pt").exists()  # the converged starting point
    assert np.isfinite(methods["meta"]["mean_return"])
    ensemble_path(tmp_path, cfg, 0).unlink()  # the replay must act with the run's own (degraded) ensemble
    rows = recheck(tmp_path)
    assert [(tag, method) for _, tag, _, method, _ in rows] == [(cfg.run_tag(), m) for m in ("meta", *OPTIONS)]
    assert all(same for *_, same in rows)


def test_joint_training_memoises_between_updates_and_trains_the_same_weights_as_without_memos(tmp_path, monkeypatch):
    """Plans do not depend on the learning ensemble, and its outputs are memoised only until the next update:
    the same policy and ensemble as with no memo at all; a memo kept across updates would differ."""
    from training import pipeline
    from wtp_meta.arbiter import load_meta_policy
    from wtp_meta.mdp import NoPlanCache
    from wtp_meta.mdp.caches import ReactiveCache
    from wtp_reactive import load_ensemble

    cfg = ExperimentConfig(env="maze", joint_training=True, **{**TINY, "timesteps": 2048, "n_steps": 512})

    def train(out: Path) -> tuple[dict, dict, dict]:
        run_seed(out, cfg, 0)
        policy = load_meta_policy(policy_path(out, cfg, 0)).policy.state_dict()
        ensemble = load_ensemble(run_dir(out, cfg, 0) / "ensemble.pt")[0].net.state_dict()
        return policy, ensemble, json.loads((run_dir(out, cfg, 0) / "train.json").read_text())

    def same(a: dict, b: dict) -> bool:
        return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)

    memo_policy, memo_ensemble, memo_train = train(tmp_path / "memo")
    assert memo_train["joint_updates"] >= 3  # the memo is emptied (at least) three times within the run
    assert memo_train["plan_cache"]["hits"] > 0 and memo_train["reactive_cache"]["hits"] > 0
    with monkeypatch.context() as patch:
        patch.setattr(pipeline, "memo_caches", lambda cfg: {"plan_cache": NoPlanCache(), "cache_reactive": False})
        cold_policy, cold_ensemble, cold_train = train(tmp_path / "cold")
    assert cold_train["plan_cache"]["hits"] == 0 and cold_train["reactive_cache"] == {"hits": 0, "misses": 0}
    assert same(memo_policy, cold_policy) and same(memo_ensemble, cold_ensemble)

    monkeypatch.setattr(ReactiveCache, "clear", lambda self: None)  # a memo that outlives the updates
    stale_policy, _, _ = train(tmp_path / "stale")
    assert not same(stale_policy, cold_policy)
