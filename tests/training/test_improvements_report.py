"""The improvements experiment's report, from hand-made records: one row per variant, gain shares per
seed against each run's own fixed options and oracle, the ensembles' uncertainty quality, the index."""

from __future__ import annotations

import json

from training.aggregate import Report
from training.artefacts import ensemble_path, run_dir
from training.experiments import EXPERIMENTS
from training.improvements_report import improvement_outputs, improvement_table

FIXED = ("reactive", "short", "medium", "long")


def method(mean: float, reactive: float = 50.0) -> dict:
    share = {"reactive": reactive, "short": 100.0 - reactive, "medium": 0.0, "long": 0.0}
    return {"mean_return": mean, "success_rate": 1.0, "mean_steps": 10.0, "option_pct": share}


def write_run(out, cfg, seed, meta: float, auroc: float) -> None:
    methods = {"meta": method(meta, reactive=80.0), **{o: method(-30.0) for o in FIXED}, "oracle": method(-20.0)}
    folder = run_dir(out, cfg, seed)
    folder.mkdir(parents=True)
    (folder / "eval.json").write_text(json.dumps({"seed": seed, "episodes": cfg.episodes, "methods": methods}))
    (folder / "train.json").write_text(json.dumps({"seed": seed, "wall_time_s": 1.0}))
    ensemble = ensemble_path(out, cfg, seed).with_suffix(".json")
    ensemble.parent.mkdir(parents=True, exist_ok=True)
    quality = {"auroc_unseen_id_vs_ood": auroc, "auroc_id_vs_ood": auroc, "confidently_wrong_ood": 0.01}
    ensemble.write_text(json.dumps({"quality": quality}))


def test_each_variant_is_a_row_with_its_gain_share_and_ensemble_quality(tmp_path):
    experiment = EXPERIMENTS["improvements"]
    assert experiment.config("maze", {}).is_default()  # the paper's row is Table 1's run itself
    assert experiment.config("maze", {"stall": True}).stall and experiment.config("maze", {"bootstrap": True}).bootstrap
    for seed in range(3):
        write_run(tmp_path, experiment.config("maze", {}), seed, -25.0, 0.6)
    for seed in range(2):
        write_run(tmp_path, experiment.config("maze", {"stall": True}), seed, -22.0 - seed, 0.6)
    report = Report(experiment, tmp_path, ["maze", "doorkey"], 5, {}, lambda counts: f"footer: {counts}")
    made = improvement_outputs(report)
    assert [p.name for p in made] == ["improvements.json", "improvements.md"]
    data = json.loads((tmp_path / "improvements.json").read_text())
    rows = data["envs"]["maze"]
    assert list(rows) == ["the paper's method", "stall feature"] and data["envs"]["doorkey"] == {}
    paper, stall = rows["the paper's method"], rows["stall feature"]
    assert paper["seeds"] == [0, 1, 2] and stall["seeds"] == [0, 1]
    assert paper["gain_share"]["share"] == 0.5  # (-25 - -30) / (-20 - -30)
    assert stall["gain_share"]["per_seed"] == [0.8, 0.7] and stall["mean"] == -22.5
    assert stall["reactive_pct"] == 80.0 and stall["uncertainty_quality"]["auroc_unseen_id_vs_ood"] == 0.6
    text = (tmp_path / "improvements.md").read_text()
    assert "| stall feature | 0,1 | -22.5 [" in text and "| 75% | 80%, 70% | 80% | 0.60 | 1.0% |" in text
    assert "footer: maze: the paper's method 3, stall feature 2" in text
    assert improvement_table({"envs": {"maze": {}}}) == "No finished run yet."


def test_the_report_is_an_index_entry_the_records_check_rebuilds(tmp_path):
    from training.experiment_report import report
    from training.records import check_derived

    experiment = EXPERIMENTS["improvements"]
    for settings in experiment.values:
        write_run(tmp_path, experiment.config("doorkey", settings), 0, -24.0, 0.5)
    report(experiment, tmp_path, ["doorkey"], 5, {})
    index = json.loads((tmp_path / "index.json").read_text())
    assert index["improvements"]["files"] == ["improvements.json", "improvements.md"]
    assert not [p for p in check_derived(tmp_path) if "improvements" in p]
    (tmp_path / "improvements.md").write_text("edited by hand\n")
    assert any("improvements.md differs" in p for p in check_derived(tmp_path))
