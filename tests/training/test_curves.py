"""The learning-curve printer reads the committed ``train.json`` records, pooled or per seed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from training.curves import learning_curve, main


def _write_run(results: Path, seeds: dict[int, list[list[float]]], total: int = 4096) -> None:
    for seed, episodes in seeds.items():
        folder = results / "maze" / "runs" / "alpha0.5_tag" / f"seed_{seed}"
        folder.mkdir(parents=True)
        (folder / "train.json").write_text(json.dumps({"timesteps": total, "curve": learning_curve(episodes, total)}))


def test_per_seed_rows_show_each_seeds_own_share_in_each_bin(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # seed 0 leaves the always-plan plateau in the second half, seed 10 never does (sorted numerically, not as text)
    _write_run(
        tmp_path,
        {
            0: [[1000, -30, 1, 0.0, 0.1], [3000, -20, 1, 80.0, 0.1], [4000, -20, 1, 90.0, 0.1]],
            10: [[1500, -30, 1, 2.0, 0.1], [3500, -30, 1, 4.0, 0.1]],
        },
    )
    main([str(tmp_path), "--per-seed", "--column", "reactive_pct", "--bins", "2"])
    lines = capsys.readouterr().out.splitlines()
    assert "| 0 | 0.0 | 85.0 |" in lines
    assert "| 10 | 2.0 | 4.0 |" in lines
    assert lines.index("| 0 | 0.0 | 85.0 |") < lines.index("| 10 | 2.0 | 4.0 |")


def test_a_bin_without_an_episode_is_marked_and_runs_can_be_filtered(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _write_run(tmp_path, {0: [[4000, -25, 1, 50.0, 0.1]]})
    main([str(tmp_path), "--per-seed", "--bins", "2"])
    assert "| 0 | - | -25.0 |" in capsys.readouterr().out.splitlines()
    main([str(tmp_path), "--per-seed", "--runs", "no_such_run"])
    assert "seed" not in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--bins", "0"], "--bins must be a positive number"),
        (["--envs", "doorkey"], "no runs of env 'doorkey'"),
        (["--column", "returns"], "invalid choice"),
    ],
)
def test_bad_arguments_are_refused_naming_what_was_wrong(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    _write_run(tmp_path, {0: [[4000, -25, 1, 50.0, 0.1]]})
    with pytest.raises(SystemExit):
        main([str(tmp_path), *argv])
    assert message in capsys.readouterr().err


def test_a_missing_results_folder_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main([str(tmp_path / "nowhere")])
    assert "does not exist" in capsys.readouterr().err
