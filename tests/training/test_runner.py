"""The job runner: results, a failing job, and stopping as a batch scheduler would (SIGTERM, SIGKILL)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from training.runner import Job, run_jobs

ROOT = Path(__file__).resolve().parents[2]


def square(x: int) -> int:
    return x * x


def fail(x: int) -> int:
    raise ValueError(f"bad value {x}")


def test_jobs_run_in_workers_and_return_by_label():
    jobs = [Job(f"square {i}", square, (i,)) for i in range(5)]
    assert run_jobs(jobs, workers=2, progress=False) == {f"square {i}": i * i for i in range(5)}


def test_a_failing_job_names_itself():
    with pytest.raises(RuntimeError, match="fail 3 failed: ValueError: bad value 3"):
        run_jobs([Job("fail 3", fail, (3,))], workers=1, progress=False)


def test_labels_must_be_unique_and_the_executor_known():
    with pytest.raises(ValueError, match="unique"):
        run_jobs([Job("a", square, (1,)), Job("a", square, (2,))], progress=False)
    with pytest.raises(ValueError, match="local, ray"):
        run_jobs([], executor="slurm", progress=False)


RUNNER_SCRIPT = textwrap.dedent(
    """
    import os, sys, time
    from pathlib import Path
    sys.path.insert(0, {root!r})
    from training.runner import Job, run_jobs, StoppedError

    def work(folder, i, seconds, ticks=None):
        Path(folder, f"started_{{i}}_{{os.getpid()}}").write_text("")
        time.sleep(seconds)
        Path(folder, f"finished_{{i}}").write_text("")
        return i

    if __name__ == "__main__":
        folder = sys.argv[1]
        jobs = [Job("quick", work, (folder, 0, 0.0))] + [Job(f"slow {{i}}", work, (folder, i, 120.0)) for i in (1, 2, 3)]
        try:
            run_jobs(jobs, workers=2, progress=False, units=("step", 4))  # with the progress queue's server
        except StoppedError:
            sys.exit(130)
    """
)


def start_runner(tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    script = tmp_path / "runner_script.py"
    script.write_text(RUNNER_SCRIPT.format(root=str(ROOT)))
    folder = tmp_path / "marks"
    folder.mkdir()
    process = subprocess.Popen(
        [sys.executable, str(script), str(folder)], stderr=subprocess.PIPE, text=True, cwd=str(ROOT)
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # the quick job has finished and two slow ones are running
        started = [p for p in folder.iterdir() if p.name.startswith("started_")]
        if (folder / "finished_0").exists() and len(started) >= 3:
            return process, folder
        time.sleep(0.1)
    process.kill()
    pytest.fail("the runner did not start its jobs")


def worker_pids(folder: Path) -> list[int]:
    return [int(p.name.rsplit("_", 1)[1]) for p in folder.iterdir() if p.name.startswith("started_")]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by its parent) is not computing
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def wait_until_gone(pids: list[int], seconds: float = 10.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_the_runner_stops_its_workers_and_says_what_it_kept(tmp_path, signum):
    process, folder = start_runner(tmp_path)
    pids = [p for p in worker_pids(folder) if p != process.pid]
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=30)
    assert process.returncode == 130, stderr
    name = signal.Signals(signum).name
    assert f"stopped by {name}: 1 run(s) finished and kept, 2 running run(s) discarded" in stderr, stderr
    assert wait_until_gone(pids) == []
    assert not any((folder / f"finished_{i}").exists() for i in (1, 2, 3))


def children_of(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_workers_die_with_a_sigkilled_runner(tmp_path):
    process, folder = start_runner(tmp_path)
    children = children_of(process.pid)  # workers, the resource tracker and any queue server
    assert set(worker_pids(folder)) <= set(children)
    process.kill()
    process.wait(timeout=10)
    assert wait_until_gone(children) == []


def test_the_ray_executor_runs_the_same_jobs_on_a_local_ray_instance():
    pytest.importorskip("ray", reason="the Ray extra is not installed (make setup-ray)")
    jobs = [Job(f"factorial {i}", math.factorial, (i,)) for i in range(4)]  # importable in every Ray worker
    assert run_jobs(jobs, executor="ray", address="local", progress=False) == {
        f"factorial {i}": math.factorial(i) for i in range(4)
    }
