"""The oracle interval's records: eval.json gains it (resumably), summary.json the interval and the
gain share's range, Table 1 the cells; the discrete envs' records are unchanged by it."""

from __future__ import annotations

import json

import pytest

import training.oracle_bound as oracle_bound
from training.artefacts import run_dir
from training.config import ExperimentConfig
from training.stats import gain_share, share_interval, summarise_methods, table1
from wtp_meta.atomic import write_json
from wtp_sim.interface.records import OPTIONS


def bound(lower, upper, steps=30):
    return {
        "lower": lower,
        "upper": upper,
        "exact": lower == upper,
        "steps": steps,
        "option_counts": [steps, 0, 0, 0],
        "expanded": 7,
        "wall_time_s": 0.5,
    }


def method(returns, tasks):
    return {
        "mean_return": sum(returns) / len(returns),
        "success_rate": 1.0,
        "mean_steps": 30.0,
        "option_pct": {o: 25.0 for o in OPTIONS},
        "returns": returns,
        "tasks": tasks,
    }


@pytest.fixture
def run(tmp_path):
    """A Navigation run record with two episodes of task start (3, 0) and one of (5, 0)."""
    cfg = ExperimentConfig(env="navigation", episodes=3)
    folder = run_dir(tmp_path, cfg, 0)
    folder.mkdir(parents=True)
    tasks = [[3, 0], [5, 0], [3, 0]]
    methods = {name: method([-50.0, -40.0, -50.0], tasks) for name in ("meta", *OPTIONS)}
    write_json(folder / "eval.json", {"seed": 0, "episodes": 3, "methods": methods})
    return tmp_path, cfg, folder


def test_a_run_resumes_from_its_progress_file_and_gains_the_oracle(run, monkeypatch):
    out, cfg, folder = run
    write_json(folder / oracle_bound.PROGRESS, {"budget": 9, "starts": {"3,0": bound(-45.0, -41.0)}})
    searched = []

    class Search:  # the start not in the progress file is searched, the other is not
        def __init__(self, env, ensemble, config, task, variant, plans):
            searched.append((task, variant))

        def bounded(self, budget):
            assert budget == 9
            from training.oracle import OracleBound

            return OracleBound(-36.0, -36.0, True, 26, (26, 0, 0, 0), 100)

    monkeypatch.setattr(oracle_bound, "OracleSearch", Search)
    monkeypatch.setattr(oracle_bound, "ensure_ensemble", lambda out, cfg, seed: (None, {}))
    record = oracle_bound.bound_run(folder, out, cfg, 0, 9)
    assert searched == [(5, 0)]
    assert not (folder / oracle_bound.PROGRESS).exists()
    saved = json.loads((folder / "eval.json").read_text())["methods"]["oracle"]
    assert saved == record
    assert record["returns"] == [-43.0, -36.0, -43.0]  # each episode: its start's midpoint
    assert record["lower_returns"] == [-45.0, -36.0, -45.0] and record["upper_returns"] == [-41.0, -36.0, -41.0]
    assert record["exact"] == [False, True, False] and record["exact_share"] == pytest.approx(1 / 3)
    assert record["mean_lower"] == pytest.approx(-42.0) and record["budget"] == 9
    assert record["above_upper"] == 0  # no evaluated episode beats its start's upper bound
    assert oracle_bound.above_upper({"meta": {"returns": [-50.0, -35.0, -50.0]}}, record) == 1
    # a second call finds the record of this budget and searches nothing
    searched.clear()
    assert oracle_bound.bound_run(folder, out, cfg, 0, 9) == record and searched == []


def test_a_run_that_differs_only_in_its_training_takes_the_interval_another_run_found(run, monkeypatch):
    """The interval depends on world, ensemble, meta-MDP and task starts, not on the trained policy."""
    out, cfg, folder = run
    searched = []

    class Search:
        def __init__(self, env, ensemble, config, task, variant, plans):
            searched.append((config.alpha, task))

        def bounded(self, budget):
            from training.oracle import OracleBound

            return OracleBound(-36.0, -34.0, False, 26, (26, 0, 0, 0), 100)

    monkeypatch.setattr(oracle_bound, "OracleSearch", Search)
    monkeypatch.setattr(oracle_bound, "ensure_ensemble", lambda out, cfg, seed: (None, {}))
    first = oracle_bound.bound_run(folder, out, cfg, 0, 9)
    assert len(searched) == 2

    def twin(changed: ExperimentConfig, returns: list[float], tasks=([3, 0], [5, 0], [3, 0])):
        other = run_dir(out, changed, 0)
        other.mkdir(parents=True)
        write_json(other / "config.json", {"config": changed.to_dict(), "seed": 0})
        methods = {name: method(returns, [list(t) for t in tasks]) for name in ("meta", *OPTIONS)}
        write_json(other / "eval.json", {"seed": 0, "episodes": 3, "methods": methods})
        return other

    write_json(folder / "config.json", {"config": cfg.to_dict(), "seed": 0})
    searched.clear()
    longer = ExperimentConfig(env="navigation", episodes=3, timesteps=480_000)
    reused = oracle_bound.bound_run(twin(longer, [-50.0, -33.0, -50.0]), out, longer, 0, 9)
    assert searched == [] and reused["reused_from"] == str(folder.relative_to(out))
    assert reused["returns"] == first["returns"] and reused["upper_returns"] == first["upper_returns"]
    # counted against this run's own methods: each of the five has one episode (-33) above -34
    assert reused["above_upper"] == 1 + len(OPTIONS) and first["above_upper"] == 0
    # what only the meta-observation holds (the stall feature, the history, an ablation) leaves the
    # option tree and so the optimum as it is: taken too
    for changed in (
        ExperimentConfig(env="navigation", episodes=3, stall=True),
        ExperimentConfig(env="navigation", episodes=3, history=2, ablation="uncertainty"),
    ):
        searched.clear()
        record = oracle_bound.bound_run(twin(changed, [-50.0, -40.0, -50.0]), out, changed, 0, 9)
        assert searched == [] and record["reused_from"] and record["upper_returns"] == first["upper_returns"]
    # another alpha is another meta-MDP, other task starts other episodes, another budget another
    # search: each is searched
    for changed, tasks, budget in (
        (ExperimentConfig(env="navigation", episodes=3, alpha=0.25), ([3, 0], [5, 0], [3, 0]), 9),
        (ExperimentConfig(env="navigation", episodes=3, timesteps=120_000), ([3, 0], [6, 0], [3, 0]), 9),
    ):
        searched.clear()
        record = oracle_bound.bound_run(twin(changed, [-50.0, -40.0, -50.0], tasks), out, changed, 0, budget)
        assert searched and "reused_from" not in record
    searched.clear()
    assert "reused_from" not in oracle_bound.bound_run(folder, out, cfg, 0, 8) and searched


def test_the_interval_reaches_summary_gain_share_and_table1():
    def evaluation(meta, lower, upper):
        methods = {name: {**method([-44.0], [[0, 0]]), "mean_return": -44.0} for name in OPTIONS}
        methods["meta"] = {**method([meta], [[0, 0]]), "mean_return": meta}
        oracle = {**method([(lower + upper) / 2], [[0, 0]]), "mean_return": (lower + upper) / 2}
        methods["oracle"] = {**oracle, "mean_lower": lower, "mean_upper": upper, "exact_share": 0.5, "budget": 9}
        return {"methods": methods}

    methods = summarise_methods([evaluation(-38.0, -36.0, -32.0), evaluation(-40.0, -38.0, -34.0)])
    assert methods["oracle"]["interval"] == [-37.0, -33.0] and methods["oracle"]["budget"] == 9
    share = gain_share(methods)
    assert share is not None
    assert share["share"] == pytest.approx(5.0 / 9.0)  # (-39 + 44) / (-35 + 44)
    assert share["interval"] == pytest.approx([5.0 / 11.0, 5.0 / 7.0])
    summary = {
        "env": "navigation",
        "methods": methods,
        "gain_share": share,
        "uncertainty": {"out_of_distribution": 1e-3},
        "seeds": [0, 1],
        "episodes_per_seed": 1,
        "config": {"alpha": 0.5, "noise": 0.0, "id_fraction": 0.5, "timesteps": 1, "ablation": "none"},
        "machine": "test",
    }
    text = table1([summary])
    assert "(-37.0 to -33.0)" in text and "56% (45% to 71%)" in text and "stopped after 9 expansions" in text


def test_an_oracle_some_seeds_lack_is_left_out_and_an_unbounded_share_says_so():
    with_oracle = {"methods": {"meta": method([-1.0], [[0, 0]]), "oracle": method([-1.0], [[0, 0]])}}
    without = {"methods": {"meta": method([-1.0], [[0, 0]])}}
    assert set(summarise_methods([with_oracle, without])) == {"meta"}
    assert share_interval(-40.0, -44.0, [-44.0, -30.0]) == [pytest.approx(4.0 / 14.0), None]


def test_bad_arguments_are_refused_with_what_is_valid(tmp_path, capsys):
    assert oracle_bound.main([str(tmp_path), "--env", "maze"]) == 2
    assert "navigation, fetch" in capsys.readouterr().err
    assert oracle_bound.main([str(tmp_path), "--env", "navigation", "--budget", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err
    assert oracle_bound.main([str(tmp_path), "--env", "navigation", "--seeds", "a"]) == 2
    assert "comma-separated integers" in capsys.readouterr().err
    assert oracle_bound.main([str(tmp_path), "--env", "navigation"]) == 2
    assert "no evaluated run" in capsys.readouterr().err


def test_only_deterministic_continuous_runs_with_the_pretrained_ensemble_get_an_interval():
    from training.evaluation import has_oracle_bound

    assert has_oracle_bound(ExperimentConfig(env="navigation")) and has_oracle_bound(ExperimentConfig(env="fetch"))
    assert not has_oracle_bound(ExperimentConfig(env="maze"))  # exact, in every evaluation
    assert not has_oracle_bound(ExperimentConfig(env="navigation", noise=0.1))
    assert not has_oracle_bound(ExperimentConfig(env="navigation", joint_training=True))
    assert not has_oracle_bound(ExperimentConfig(env="navigation", dynamics="moving"))


def test_an_improvement_s_run_gets_its_own_interval_and_leaves_table_1_alone(tmp_path, monkeypatch, capsys):
    """``--run TAG`` bounds that run folder (here a bootstrapped ensemble's) and rewrites its own summary; the
    env's ``summary.json`` (Table 1's row) is the default configuration's and stays as it is."""
    from training.artefacts import ensemble_path
    from training.oracle import OracleBound

    cfg = ExperimentConfig(env="navigation", episodes=3, bootstrap=True)
    folder = run_dir(tmp_path, cfg, 0)
    folder.mkdir(parents=True)
    methods = {name: method([-50.0, -40.0, -50.0], [[3, 0], [5, 0], [3, 0]]) for name in ("meta", *OPTIONS)}
    write_json(folder / "eval.json", {"seed": 0, "episodes": 3, "methods": methods})
    write_json(folder / "config.json", {"seed": 0, "config": cfg.to_dict()})
    write_json(folder / "train.json", {"seed": 0, "wall_time_s": 1.0})
    ensemble_path(tmp_path, cfg, 0).parent.mkdir(parents=True)
    write_json(ensemble_path(tmp_path, cfg, 0).with_suffix(".json"), {})
    write_json(folder.parent / "summary.json", {"seeds": [0]})
    write_json(tmp_path / "navigation" / "summary.json", {"table 1": "untouched"})

    class Search:
        def __init__(self, *args):
            pass

        def bounded(self, budget):
            return OracleBound(-36.0, -36.0, True, 26, (26, 0, 0, 0), 100)

    monkeypatch.setattr(oracle_bound, "OracleSearch", Search)
    monkeypatch.setattr(oracle_bound, "ensure_ensemble", lambda out, cfg, seed: (None, {}))
    assert oracle_bound.main([str(tmp_path), "--env", "navigation"]) == 2  # the default configuration has no run
    assert "default configuration" in capsys.readouterr().err
    assert oracle_bound.main([str(tmp_path), "--env", "navigation", "--run", "nope"]) == 2
    assert folder.parent.name in capsys.readouterr().err  # names the run folders there are
    assert oracle_bound.main([str(tmp_path), "--env", "navigation", "--run", folder.parent.name]) == 0
    summary = json.loads((folder.parent / "summary.json").read_text())
    assert summary["methods"]["oracle"]["mean"] == -36.0 and summary["gain_share"]["share"] is not None
    assert (folder.parent / "table1.md").exists()
    assert json.loads((tmp_path / "navigation" / "summary.json").read_text()) == {"table 1": "untouched"}
