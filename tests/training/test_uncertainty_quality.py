"""The ensembles' uncertainty quality: AUROC against brute force, the confidently-wrong share on a scripted ensemble."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from training.demonstrations import Demonstrations, auroc, uncertainty_quality
from training.uncertainty_quality import main


def test_auroc_equals_the_share_of_ordered_pairs_ties_counting_half():
    rng = np.random.default_rng(0)
    negatives, positives = rng.integers(0, 6, 40).astype(float), rng.integers(2, 9, 30).astype(float)
    pairs = [(1.0 if p > n else 0.5 if p == n else 0.0) for n in negatives for p in positives]
    assert auroc(negatives, positives) == pytest.approx(np.mean(pairs))
    assert auroc(np.array([0.0, 1.0]), np.array([2.0, 3.0])) == 1.0
    assert auroc(np.array([]), np.array([1.0])) is None


class Scripted:
    """An 'ensemble' whose action and uncertainty are the observation's two columns."""

    spec = SimpleNamespace(head="categorical")

    def predict(self, observations):
        values = observations["vector"]
        return values[:, 0].astype(np.int64), values[:, 1].astype(np.float64)


def demos(rows, expert) -> Demonstrations:
    rows = np.asarray(rows, dtype=np.float32)
    return Demonstrations({"vector": rows}, np.asarray(expert, dtype=np.int64), np.zeros(len(rows), dtype=np.int64))


def test_confidently_wrong_counts_wrong_ood_actions_below_the_median_id_uncertainty():
    train = demos([[0, 0.1]], [0])
    held_out_id = demos([[0, 0.1], [1, 0.2], [1, 0.3], [1, 0.4]], [0, 1, 1, 1])  # median uncertainty 0.25
    ood = demos([[2, 0.05], [2, 0.9], [3, 0.1], [3, 0.2]], [2, 0, 0, 3])  # wrong: rows 1 and 2; below 0.25: 0, 2, 3
    quality = uncertainty_quality(Scripted(), train, held_out_id, ood)
    assert quality["confidently_wrong_ood"] == pytest.approx(1 / 4)  # only row 2 is both
    assert quality["auroc_id_vs_ood"] == pytest.approx(
        auroc(np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.05, 0.9, 0.1, 0.2]))
    )
    assert quality["auroc_unseen_id_vs_ood"] == pytest.approx(
        auroc(np.array([0.2, 0.3, 0.4]), np.array([0.05, 0.9, 0.1, 0.2]))
    )


def test_an_unknown_env_is_refused_with_the_valid_names(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--envs", "mars"])
    assert exit_info.value.code == 2
    assert "unknown env mars; valid: " in capsys.readouterr().err
