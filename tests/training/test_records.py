"""The results of record: the committed records are whole and consistent, a fresh clone treats them
as finished, re-derived bulk reproduces them, and the checks catch what they exist to catch."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from training import records
from training.artefacts import CODE_VERSION_VARIABLE, code_version, ensemble_path, run_dir
from training.config import ExperimentConfig
from training.experiment_run import reproduce
from training.recheck import recheck

ROOT = Path(__file__).resolve().parents[2]
TINY = {"timesteps": 300, "episodes": 4, "demo_steps": 300, "bc_epochs": 2}


def test_the_committed_records_are_whole_and_consistent():
    """Each committed record lies where its config says, and every summary, table and report equals what
    its command recomputes from the records (a hand edit or a stale table fails here)."""
    assert records.check(ROOT / "results") == []


def test_the_docs_quote_the_records():
    documents = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    assert records.check_quoted_tables(ROOT / "results", documents) == []


def _bulk(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.is_file() and p.suffix in {".pt", ".npz", ".zip"}]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("results")
    cfg = ExperimentConfig(env="maze", **TINY)
    reproduce(["maze"], 2, out, TINY, workers=1, progress=False)
    return out, cfg


def _clone(tmp_path: Path, out: Path) -> Path:
    """What a fresh clone holds of ``out``: the records only."""
    clone = tmp_path / "clone"
    for path in records.record_files(out):
        target = clone / path.relative_to(out)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, target)
    return clone


def test_a_fresh_clone_reads_records_back_and_rederives_bulk_that_reproduces_them(tiny, tmp_path):
    out, cfg = tiny
    clone = _clone(tmp_path, out)
    assert _bulk(out) and not _bulk(clone)
    before = {p: p.read_bytes() for p in records.record_files(clone)}
    summary = reproduce(["maze"], 2, clone, TINY, workers=1, progress=False)[0]
    assert not _bulk(clone)  # nothing trained, evaluated or collected
    assert {p: p.read_bytes() for p in records.record_files(clone)} == before
    assert summary == json.loads((run_dir(clone, cfg, 0).parent / "summary.json").read_text())
    assert records.check(clone) == []

    rows = recheck(clone)  # re-derives the ensembles and meta-policies, then replays every episode
    assert rows and all(same for *_, same in rows)
    assert (run_dir(clone, cfg, 0) / "meta_policy.pt").exists() and ensemble_path(clone, cfg, 1).exists()
    assert {p: p.read_bytes() for p in records.record_files(clone)} == before  # the records stay as committed


def test_every_record_names_the_code_and_the_machine_that_made_it(tiny, monkeypatch):
    """A record says which commit made it (``+changes``: with uncommitted code), so a reader can tell
    the runs of a grid apart by code; a Ray worker, whose upload has no git history, is told by the driver."""
    out, cfg = tiny
    for path in (
        run_dir(out, cfg, 0) / "train.json",
        run_dir(out, cfg, 1) / "eval.json",
        ensemble_path(out, cfg, 0).with_suffix(".json"),
    ):
        record = json.loads(path.read_text())
        assert record["code"] == code_version() and record["machine"], path
    assert re.fullmatch(r"[0-9a-f]{12}(\+changes)?|not recorded", code_version())
    code_version.cache_clear()
    monkeypatch.setenv(CODE_VERSION_VARIABLE, "0123456789ab")
    try:
        assert code_version() == "0123456789ab"
    finally:
        code_version.cache_clear()


def test_the_check_finds_a_hand_edit_a_misplaced_record_and_an_oversized_file(tiny, tmp_path):
    out, cfg = tiny
    clone = _clone(tmp_path, out)
    assert records.check(clone) == []
    summary_path = run_dir(clone, cfg, 0).parent / "summary.json"
    edited = json.loads(summary_path.read_text())
    edited["methods"]["meta"]["mean"] += 1.0
    summary_path.write_text(json.dumps(edited))
    assert any("summary.json differs" in p for p in records.check(clone))

    clone = _clone(tmp_path / "b", out)
    moved = run_dir(clone, cfg, 1).with_name("seed_7")
    run_dir(clone, cfg, 1).rename(moved)
    assert any("belongs in" in p for p in records.check_runs(clone))

    clone = _clone(tmp_path / "c", out)
    (clone / "maze" / "big.json").write_text("0" * (records.MAX_FILE_BYTES + 1))
    assert any("big.json" in p for p in records.check_sizes(clone))


def test_a_quoted_table_must_equal_the_records(tiny, tmp_path):
    out, cfg = tiny
    folder = run_dir(out, cfg, 0).parent
    doc = tmp_path / "doc.md"
    quoted = records.markdown_tables((folder / "table1.md").read_text())[0][1]
    marker = f"<!-- from results/{folder.relative_to(out)}/table1.md -->"
    doc.write_text("\n".join(["# Results", marker, "", *quoted, "", "text"]) + "\n")
    assert records.check_quoted_tables(out, [doc]) == []

    stale = [quoted[0], quoted[1], quoted[2].replace("|", "| 1.0", 1)]
    doc.write_text("\n".join(["# Results", marker, "", *stale, "", "text"]) + "\n")
    assert any("differs" in p for p in records.check_quoted_tables(out, [doc]))
    assert records.write_quoted_tables(out, [doc]) == [doc]
    assert records.check_quoted_tables(out, [doc]) == []
    assert doc.read_text().endswith("text\n")

    doc.write_text("\n".join(["# Results", "", *quoted]) + "\n")  # a Table 1 without its source
    assert any("without" in p for p in records.check_quoted_tables(out, [doc]))
