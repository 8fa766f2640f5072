"""benchmarks/ab.py: the same script on a git ref's packages and on the working tree's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
AB = ROOT / "benchmarks" / "ab.py"
pytestmark = pytest.mark.skipif(
    subprocess.run(["git", "rev-parse", "--is-inside-work-tree"], cwd=ROOT, capture_output=True).returncode != 0,
    reason="ab.py compares git refs: this copy of the repository is not a git work tree",
)


def test_before_imports_the_refs_packages_and_after_the_working_trees(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        f"import sys\nsys.path.append({str(ROOT)!r})\nimport training.pipeline, wtp_sim.interface.records\n"
        "print('FILES', training.pipeline.__file__, wtp_sim.interface.records.__file__)\n"
    )
    out = subprocess.run(
        [sys.executable, str(AB), "--ref", "HEAD", "--", sys.executable, str(probe)],
        capture_output=True, text=True, check=True, timeout=120,
    ).stdout  # fmt: skip
    before, after = [line.split()[1:] for line in out.splitlines() if line.startswith("FILES")]
    assert all("wtp_ab_" in path and not path.startswith(str(ROOT)) for path in before)  # the worktree of HEAD
    assert all(path.startswith(str(ROOT)) for path in after)
    worktrees = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout
    assert "wtp_ab_" not in worktrees  # removed again


def test_a_bad_ref_or_no_command_is_refused_with_a_message():
    bad = subprocess.run(
        [sys.executable, str(AB), "--ref", "no-such-ref", "--", "true"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "'no-such-ref' is not a commit" in bad.stderr
    empty = subprocess.run([sys.executable, str(AB), "--ref", "HEAD"], capture_output=True, text=True)
    assert empty.returncode == 2 and "give a command after --" in empty.stderr
