"""The per-task reactive report runs the ensemble alone on every task and reports its uncertainty."""

from __future__ import annotations

import torch

from training.reactive_report import main, report
from wtp_reactive import EnsembleNet, save_ensemble, spec_for
from wtp_sim import make_env


def test_report_covers_every_task_and_fails_cleanly_on_a_missing_file(tmp_path, capsys):
    torch.manual_seed(0)
    path = tmp_path / "ens.pt"
    env = make_env("doorkey")
    save_ensemble(EnsembleNet(spec_for(env.observation_shapes(), env.action_space)), path)
    rows = report("doorkey", path)
    assert [r["task"] for r in rows] == list(range(20))
    assert [r["split"] for r in rows] == ["ID"] * 10 + ["OOD"] * 10
    for r in rows:
        assert 0.0 <= r["u_start"] <= r["u_max"] and r["u_mean"] <= r["u_max"]
        assert r["success"] or r["steps"] == 250  # an untrained ensemble mostly runs out of time
    assert main(["--env", "doorkey", "--ensemble", str(tmp_path / "none.pt")]) == 2
    assert "reactive ensemble file not found" in capsys.readouterr().err
