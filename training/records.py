"""The results of record: checks that the committed records are whole, consistent and quoted truly.

A run's record (``config.json``, ``train.json``, ``eval.json``, ``artefacts.json`` and its
ensemble's ``.json`` report) is committed; everything derived from records (``summary.json``,
``table1.md``/``table2.md``, the experiments' JSON, tables and ``README.md``, the reports of
``training.task_gap --write``) is recomputed here
and compared with what is committed, so a hand edit, a stale table or a record in the wrong
folder is found. ``python -m training records check`` runs it (the test suite does too);
``python -m training tables --check FILE...`` checks the tables that documents quote.

A document quotes a table of ``results/`` by a marker line ``<!-- from results/table1.md -->``
(``#2`` after the name for its second table), alone on its line; the first Markdown table below it must
equal that table line for line. A table with Table 1's header and no marker is refused: every
Table 1 in the docs comes from the records.
"""

from __future__ import annotations

import json
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

from training.artefacts import ArtefactError, ensemble_path, run_dir
from training.config import ExperimentConfig
from training.policy_report import check_reports as check_policy_reports
from training.runner import RECORD_SUFFIXES
from training.task_gap import check_reports as check_task_gaps
from wtp_meta.atomic import dumps

MAX_FILE_BYTES = 1_000_000
"""No committed record may be larger (git keeps every version of it)."""

MAX_TOTAL_BYTES = 40_000_000
"""All records together."""


MARKER = re.compile(r"\s*<!--\s*from\s+results/(?P<file>[\w./-]+?)(?:#(?P<index>\d+))?\s*-->\s*")
TABLE1_HEADER = "| Environment | Meta-policy | Reactive |"


def record_files(out: Path) -> list[Path]:
    """The files of ``out`` that are records (what git holds of it), bulk folders left out."""
    bulk = {"demos", "bags", "demo"}
    files = []
    for path in sorted(out.rglob("*")):
        parts = set(path.relative_to(out).parts)
        if path.is_file() and path.suffix in RECORD_SUFFIXES and not parts & bulk and not path.name.startswith("."):
            files.append(path)
    return files


def check_runs(out: Path) -> list[str]:
    """Each run record lies where its config says, and its files agree with the config."""
    problems = []
    for config_path in sorted(out.glob("*/runs/*/seed_*/config.json")):
        folder = config_path.parent
        try:
            saved = json.loads(config_path.read_text())
            cfg, seed = ExperimentConfig.from_dict(saved["config"]), int(saved["seed"])
        except (ValueError, KeyError, TypeError) as exc:
            problems.append(f"{config_path}: not a readable run config ({exc})")
            continue
        if run_dir(out, cfg, seed) != folder:
            problems.append(f"{config_path}: its config belongs in {run_dir(out, cfg, seed)}")
            continue
        if not ensemble_path(out, cfg, seed).with_suffix(".json").exists():
            problems.append(
                f"{folder}: its ensemble's report {ensemble_path(out, cfg, seed).with_suffix('.json')} is missing"
            )
        train = _read(folder / "train.json", problems)
        if train is not None and (train.get("timesteps") != cfg.timesteps or train.get("seed") != seed):
            problems.append(f"{folder / 'train.json'}: timesteps/seed differ from config.json")
        evaluation = _read(folder / "eval.json", problems, required=False)
        if evaluation is not None:
            if evaluation.get("episodes") != cfg.episodes:
                problems.append(
                    f"{folder / 'eval.json'}: {evaluation.get('episodes')} episodes, config says {cfg.episodes}"
                )
            for method, result in evaluation.get("methods", {}).items():
                if len(result.get("returns", [])) != evaluation.get("episodes"):
                    problems.append(
                        f"{folder / 'eval.json'}: method {method} has {len(result.get('returns', []))} returns"
                    )
    return problems


def _read(path: Path, problems: list[str], required: bool = True) -> dict[str, Any] | None:
    if not path.exists():
        if required:
            problems.append(f"{path} is missing")
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        problems.append(f"{path}: not JSON ({exc})")
        return None


def check_derived(out: Path) -> list[str]:
    """Every derived file equals what its command recomputes from the records."""
    from training.reproduce import summarise, tables_text

    problems = []
    for path in sorted([*out.glob("*/summary.json"), *out.glob("*/runs/*/summary.json")]):
        saved = json.loads(path.read_text())
        cfg = ExperimentConfig.from_dict(saved["full_config"])
        try:
            again = summarise(out, cfg, saved["seeds"])
        except (OSError, KeyError, ValueError) as exc:
            problems.append(f"{path}: cannot be recomputed from the records ({type(exc).__name__}: {exc})")
            continue
        if dumps(again) != dumps(saved):
            problems.append(f"{path} differs from what the records give (python -m training reproduce rewrites it)")
    if (out / "table1.md").exists() or (out / "table2.md").exists():
        first, second = tables_text(out)
        for name, text in (("table1.md", first), ("table2.md", second)):
            if not (out / name).exists() or (out / name).read_text() != text:
                problems.append(f"{out / name} differs from the summaries (python -m training tables rewrites it)")
    problems += _check_reports(out)
    problems += check_task_gaps(out)
    problems += check_policy_reports(out)
    return problems


def _check_reports(out: Path) -> list[str]:
    """Each experiment report of ``index.json`` is rebuilt in a copy of the records and compared (figures aside).

    An entry must also cover what the plain ``experiment report NAME`` (its flags, no ``--envs``)
    covers on these records, so that the command a reader of a fresh clone types rebuilds the
    committed files and not a report with more or fewer envs.
    """
    from training.experiment_report import report
    from training.experiments import EXPERIMENTS

    index_path = out / "index.json"
    if not index_path.exists():
        return []
    problems = []
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "results"
        for path in record_files(out):
            target = copy / path.relative_to(out)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
        for key, name, entry in _index_entries(out):
            args = entry.get("args")
            if args is None:
                problems.append(f"{index_path}: entry {key} has no report arguments (rerun its report)")
                continue
            experiment = EXPERIMENTS[name]
            scope = experiment.report_scope(out, None, None, args["overrides"])
            if experiment.cumulative and scope != (args["envs"], args["seeds"]):
                flags = "".join(f" --{k.replace('_', '-')} {v}" for k, v in sorted(args["overrides"].items()))
                problems.append(
                    f"{index_path}: entry {key} covers envs {args['envs']} at {args['seeds']} seeds, but "
                    f"'experiment report {name}{flags}' on these records covers {scope[0]} at {scope[1]}: "
                    "rerun that report"
                )
            report(experiment, copy, args["envs"], args["seeds"], args["overrides"])
            for file in entry["files"]:
                if file.endswith(".png"):
                    continue
                mine, theirs = out / file, copy / file
                if not mine.exists() or mine.read_text() != theirs.read_text():
                    problems.append(f"{mine} differs from what 'experiment report {name}' makes from the records")
        readme = out / "README.md"
        if readme.exists() and readme.read_text() != (copy / "README.md").read_text():
            problems.append(f"{readme} differs from what the reports make from the records")
    return problems


def refresh(out: Path) -> list[str]:
    """Rebuild every experiment report of ``index.json`` from the records, each at the scope of its plain
    command (``experiment report NAME`` with the entry's flags); returns a line per report.

    What a long grid needs before its finished records are committed: a new seed changes its
    experiment's JSON, tables and figures, and the records check fails until they are rebuilt.
    """
    from training.experiment_report import plain_report
    from training.experiments import EXPERIMENTS

    lines = []
    for key, name, entry in _index_entries(out):
        if entry.get("args") is not None:
            line = plain_report(EXPERIMENTS[name], out, None, entry["args"]["overrides"])
            lines.append(f"{key}: " + line.split(": ", 1)[1])
    return lines


def _index_entries(out: Path) -> list[tuple[str, str, dict[str, Any]]]:
    """``(key, experiment name, entry)`` of each experiment report in ``index.json``."""
    from training.experiments import EXPERIMENTS

    index_path = out / "index.json"
    try:
        index = json.loads(index_path.read_text()) if index_path.exists() else {}
    except ValueError as exc:
        raise ArtefactError(f"{index_path} is not JSON ({exc}); restore the committed one (git checkout)") from exc
    named = [(key, entry.get("experiment", key), entry) for key, entry in index.items()]
    return [(key, name, entry) for key, name, entry in named if name in EXPERIMENTS]


def check_sizes(out: Path) -> list[str]:
    """No record over :data:`MAX_FILE_BYTES`, all of them within :data:`MAX_TOTAL_BYTES`."""
    files = record_files(out)
    problems = [
        f"{p} is {p.stat().st_size:,} bytes (limit {MAX_FILE_BYTES:,})"
        for p in files
        if p.stat().st_size > MAX_FILE_BYTES
    ]
    total = sum(p.stat().st_size for p in files)
    if total > MAX_TOTAL_BYTES:
        problems.append(f"the records of {out} take {total:,} bytes (budget {MAX_TOTAL_BYTES:,})")
    return problems


def check(out: Path) -> list[str]:
    """Every problem with the records in ``out`` (empty: they are whole and consistent)."""
    return check_runs(out) + check_sizes(out) + check_derived(out)


def markdown_tables(text: str) -> list[tuple[int, list[str]]]:
    """``(line number, lines)`` of each Markdown table in ``text``."""
    tables: list[tuple[int, list[str]]] = []
    current: list[str] = []
    start = 0
    for number, line in enumerate(text.splitlines() + [""], start=1):
        if line.lstrip().startswith("|"):
            if not current:
                start = number
            current.append(line.strip())
        elif current:
            tables.append((start, current))
            current = []
    return tables


def check_quoted_tables(out: Path, documents: list[Path]) -> list[str]:
    """Each table quoted with a marker equals the table of ``out`` it names; no unmarked Table 1."""
    problems = []
    for document in documents:
        text = document.read_text()
        lines = text.splitlines()
        tables = markdown_tables(text)
        quoted = set()
        for number, line in enumerate(lines, start=1):
            match = MARKER.fullmatch(line)
            if match is None:
                continue
            source = out / match["file"]
            following = [t for t in tables if t[0] > number]
            if not source.exists():
                problems.append(f"{document}:{number}: quotes {source}, which does not exist")
                continue
            index = int(match["index"] or 1)
            theirs = markdown_tables(source.read_text())
            if len(theirs) < index or not following:
                problems.append(f"{document}:{number}: no table {index} in {source} or none below the marker")
                continue
            quoted.add(following[0][0])
            if following[0][1] != theirs[index - 1][1]:
                problems.append(
                    f"{document}:{following[0][0]}: the table differs from {source} table {index} "
                    "(python -m training tables --check --write rewrites it)"
                )
        for start, table in tables:
            if start not in quoted and table[0].startswith(TABLE1_HEADER):
                problems.append(f"{document}:{start}: a Table 1 without a '<!-- from results/... -->' marker")
    return problems


def write_quoted_tables(out: Path, documents: list[Path]) -> list[Path]:
    """Replace every marked table in ``documents`` with the table it quotes; returns the documents changed."""
    from wtp_meta.atomic import write_text

    changed = []
    for document in documents:
        lines = document.read_text().splitlines()
        result: list[str] = []
        i = 0
        while i < len(lines):
            result.append(lines[i])
            match = MARKER.fullmatch(lines[i])
            i += 1
            source = out / match["file"] if match else None
            if match is None or source is None or not source.exists():
                continue
            theirs = markdown_tables(source.read_text())
            index = int(match["index"] or 1)
            if len(theirs) < index:
                continue
            blank = i
            while blank < len(lines) and not lines[blank].strip():
                blank += 1
            if blank < len(lines) and lines[blank].lstrip().startswith("|"):  # the quoted table: replaced
                result.extend(lines[i:blank])
                i = blank
                while i < len(lines) and lines[i].lstrip().startswith("|"):
                    i += 1
            else:  # none yet: inserted below the marker
                result.append("")
            result.extend(theirs[index - 1][1])
        text = "\n".join(result) + "\n"
        if text != document.read_text():
            write_text(document, text)
            changed.append(document)
    return changed
