"""The job runner: results, a failing job, and stopping as a batch scheduler would (SIGTERM, SIGKILL)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from training.runner import Job, progress_bar, ray_runtime_env, run_jobs

ROOT = Path(__file__).resolve().parents[2]


def square(x: int) -> int:
    return x * x


def fail(x: int) -> int:
    raise ValueError(f"bad value {x}")


def test_a_progress_bar_into_a_log_file_writes_a_few_lines_not_one_per_update(monkeypatch):
    """With stderr not a terminal (a batch job's log) the bar redraws at most every 10 s: a second of updates
    gives its first and last state, where a terminal's 0.1 s interval gives about ten."""
    import io

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    def frames(stream: io.StringIO) -> list[str]:
        monkeypatch.setattr(sys, "stderr", stream)
        bar = progress_bar(total=400, desc="jobs", unit="job")
        for _ in range(400):  # about a second
            bar.update(1)
            time.sleep(0.0025)
        bar.close()
        return [frame for frame in stream.getvalue().replace("\r", "\n").split("\n") if frame.strip()]

    logged = frames(io.StringIO())
    assert 1 <= len(logged) <= 3, logged
    assert "jobs" in logged[-1] and "400/400" in logged[-1]
    assert len(frames(Terminal())) >= 5  # the same updates on a terminal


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
    from training.runner import Job, progress_bar, ray_runtime_env, run_jobs, StoppedError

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
        except StoppedError as exc:
            sys.exit(exc.exit_status)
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
    assert process.returncode == 128 + signum, stderr  # 143 for SIGTERM, 130 for SIGINT
    name = signal.Signals(signum).name
    assert f"\nstopped by {name}: 1 run(s) finished and kept, 2 running run(s) discarded" in stderr, stderr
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


def _where_code_comes_from(_i: int) -> tuple[str, str, str]:
    import ray

    import training
    import wtp_sim

    time.sleep(1.0)  # long enough that the two nodes both take a probe
    return ray.get_runtime_context().get_node_id(), training.__file__, wtp_sim.__file__


def _comparable(path: Path) -> object:
    """A record with what differs between two runs of the same computation left out: wall times."""
    if path.suffix != ".json":
        return path.read_bytes()
    timing = {"wall_time_s", "steps_per_s", "bc_wall_time_s", "stage_time_s", "seed_wall_time_s"}

    def drop(value: object) -> object:
        if isinstance(value, dict):
            return {k: drop(v) for k, v in value.items() if k not in timing}
        return [drop(v) for v in value] if isinstance(value, list) else value

    return drop(json.loads(path.read_text()))


def test_the_ray_executor_runs_a_grid_on_two_nodes_without_a_shared_file_system(tmp_path):
    """A simulated two-node cluster: the code travels in the runtime_env, each run works in a node-local
    folder, and the records it sends back equal the local executor's (wall times aside)."""
    pytest.importorskip("ray", reason="the Ray extra is not installed (make setup-ray)")
    import ray
    from ray.cluster_utils import Cluster

    from training.experiment_run import reproduce
    from training.records import record_files

    settings = {"timesteps": 1024, "n_steps": 256, "episodes": 3, "demo_steps": 300, "bc_epochs": 2}
    local = tmp_path / "local"
    reproduce(["maze"], 2, local, settings, workers=2, progress=False)

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    cluster.add_node(num_cpus=1)
    try:
        ray.init(address=cluster.address, runtime_env=ray_runtime_env(), log_to_driver=False)
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the probe travels with its task
        probes = [Job(f"probe {i}", _where_code_comes_from, (i,)) for i in range(4)]
        where = list(run_jobs(probes, executor="ray", progress=False).values())
        assert len({node for node, _, _ in where}) == 2
        for _, training_file, package_file in where:  # imported from the uploaded copy, not the repository
            assert not training_file.startswith(str(ROOT)) and not package_file.startswith(str(ROOT))
        remote = tmp_path / "ray"
        reproduce(["maze"], 2, remote, settings, progress=False, executor="ray")
    finally:
        ray.shutdown()
        cluster.shutdown()
    mine, theirs = record_files(local), record_files(remote)
    assert [p.relative_to(local) for p in mine] == [p.relative_to(remote) for p in theirs]
    assert len(mine) >= 10  # configs, curves, evaluations, ensemble reports, manifests, summary, tables
    for a, b in zip(mine, theirs, strict=True):
        assert _comparable(a) == _comparable(b), a.relative_to(local)
    assert not list(remote.rglob("*.pt")) and not list(remote.rglob("*.npz"))  # bulk stayed on the nodes
