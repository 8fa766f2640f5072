"""Run many (config, seed) jobs: a local process pool or a Ray cluster, resumable, stoppable.

One job is :func:`training.pipeline.run_seed` (or another picklable function of the same shape)
for one ``(ExperimentConfig, seed)``. Its stages skip work whose output exists and write every
output atomically, so a job that was interrupted leaves its finished stages and nothing
half-written, and running the same jobs again continues where they stopped.

Executors:

* ``local`` (default): ``workers`` processes (spawned, one torch thread each). A worker dies with
  its parent (``prctl(PR_SET_PDEATHSIG)``), so even a SIGKILLed runner leaves no worker computing;
  workers ignore SIGINT, so Ctrl-C reaches only the runner, which then stops them itself.
* ``ray``: the same jobs as Ray tasks (``ray`` is an optional extra: ``requirements-ray.txt``);
  ``address`` is a cluster's address or ``"local"`` for a Ray instance on this machine. No file
  system is shared: the code (``training/`` and the ``wtp_*`` packages) travels in Ray's
  ``runtime_env`` (every node needs only the pinned requirements installed), and a job whose
  first argument is the results folder (``Job.results``) runs in a node-local copy that holds
  the files it reads (``Job.reads``, sent by the driver); the records it writes come back with
  its result and the driver writes them into the real folder, atomically. Bulk (models,
  demonstrations) stays on the node unless ``bulk=True``, and is re-derived where needed.

Stopping: SIGTERM or SIGINT to the runner cancels the jobs not started, stops the running ones
(their finished stages are kept, the stage in progress is discarded), prints one line saying so
and raises :class:`StoppedError`.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing.managers import SyncManager
from pathlib import Path
from typing import Any

from tqdm import tqdm

log = logging.getLogger(__name__)

_PR_SET_PDEATHSIG = 1
EXECUTORS = ("local", "ray")


class StoppedError(RuntimeError):
    """The runner was stopped by a signal; finished jobs are kept. ``exit_status`` is the shell's
    for that signal (128 + its number: 130 for SIGINT, 143 for SIGTERM, as batch schedulers expect)."""

    def __init__(self, message: str, signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.exit_status = 128 + int(signum)


@dataclass(frozen=True)
class Job:
    """One unit of work: ``function(*args)`` in a worker, known by ``label`` in progress and errors."""

    label: str
    function: Callable[..., Any]
    args: tuple[Any, ...]
    results: bool = False
    """``args[0]`` is the results folder the job reads and writes (on Ray: a node-local copy)."""
    reads: tuple[str, ...] = ()
    """Files and folders below the results folder the job may read (sent to a Ray node if they exist)."""


RECORD_SUFFIXES = (".json", ".md", ".tex", ".png")
"""What a Ray node sends back of the files a job wrote: its records (docs/records.md); the rest is bulk."""


def progress_bar(**kwargs: Any) -> tqdm:
    """A tqdm bar on stderr; when stderr is not a terminal (a log file, a batch job) it writes a line
    every 10 s instead of redrawing many times a second."""
    interactive = sys.stderr.isatty()
    return tqdm(
        dynamic_ncols=True, unit_scale=True, mininterval=0.1 if interactive else 10.0, **kwargs, file=sys.stderr
    )


def _die_with_parent() -> None:
    """Leave Ctrl-C to the parent and end when it ends, however it ends (``prctl(PR_SET_PDEATHSIG)``)."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _worker_init() -> None:
    """In each local worker: die with the parent, one torch thread."""
    _die_with_parent()
    import torch

    torch.set_num_threads(1)


class _StopSignal:
    """Turns SIGTERM/SIGINT into a flag while installed (main thread only)."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _StopSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, _frame: Any) -> None:
        self.signal = signum

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def run_jobs(
    jobs: Sequence[Job],
    workers: int | None = None,
    executor: str = "local",
    address: str | None = None,
    progress: bool = True,
    description: str = "runs",
    on_result: Callable[[Job, Any], None] | None = None,
    units: tuple[str, int] | None = None,
    bulk: bool = False,
) -> dict[str, Any]:
    """Run every job; returns ``label -> result``. A failed job raises after the others are stopped.

    ``bulk`` (Ray): also bring back the bulk files a job wrote, not only its records.

    The progress bar counts jobs (done / running / left, with tqdm's estimate of the time left).
    With ``units = (name, total)`` (local executor) it counts those instead: each job gets a
    queue as its last argument and puts ``(label, amount)`` on it as it advances (PPO timesteps).
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    labels = [job.label for job in jobs]
    if len(set(labels)) != len(labels):
        raise ValueError("job labels must be unique")
    workers = max(1, workers or os.cpu_count() or 1)
    unit, total = units if units is not None and executor == "local" else ("run", len(jobs))
    bar = progress_bar(total=total, desc=description, unit=unit, disable=not progress)
    results: dict[str, Any] = {}
    try:
        if executor == "ray":
            _run_ray(jobs, address, bar, results, on_result, bulk)
        else:
            _run_local(jobs, workers, bar, results, on_result, units is not None)
    finally:
        bar.close()
    return results


def _run_local(
    jobs: Sequence[Job],
    workers: int,
    bar: tqdm,
    results: dict[str, Any],
    on_result: Callable | None,
    ticks: bool,
) -> None:
    context = multiprocessing.get_context("spawn")  # no torch/OpenMP state inherited through fork
    with _StopSignal() as stop, contextlib.ExitStack() as stack:
        ticks_queue = None
        if ticks:  # the queue's server process must die with this one too
            manager = SyncManager(ctx=context)
            manager.start(initializer=_die_with_parent)
            stack.callback(manager.shutdown)
            ticks_queue = manager.Queue()
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init)
        pending: dict[Future, Job] = {}
        queue = list(jobs)
        try:
            while queue or pending:
                while queue and len(pending) < workers and stop.signal is None:
                    job = queue.pop(0)
                    args = (*job.args, ticks_queue) if ticks_queue is not None else job.args
                    pending[pool.submit(job.function, *args)] = job
                if stop.signal is not None:
                    _stop_local(pool, stop.signal, len(results), len(pending), len(queue))
                if not pending:
                    break
                done, _ = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                while ticks_queue is not None and not ticks_queue.empty():
                    bar.update(ticks_queue.get()[1])
                for future in done:
                    job = pending.pop(future)
                    try:
                        results[job.label] = future.result()
                    except Exception as exc:
                        _terminate(pool)
                        raise RuntimeError(f"{job.label} failed: {type(exc).__name__}: {exc}") from exc
                    if on_result is not None:
                        on_result(job, results[job.label])
                    if ticks_queue is None:
                        bar.update(1)
                running = ", ".join(j.label for j in list(pending.values())[:2])
                finished = len(results)
                bar.set_postfix_str(
                    f"{finished} done, {len(pending)} running{' (' + running + ')' if running else ''}, {len(queue)} left"
                )
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _stop_local(pool: ProcessPoolExecutor, signum: int, finished: int, running: int, left: int) -> None:
    _terminate(pool)
    name = signal.Signals(signum).name
    message = (
        f"stopped by {name}: {finished} run(s) finished and kept, {running} running run(s) discarded "
        f"(their finished stages are kept), {left} not started; run the same command again to continue"
    )
    print("\n" + message, file=sys.stderr, flush=True)  # on its own line, after the progress bar's
    raise StoppedError(message, signum)


def _terminate(pool: ProcessPoolExecutor) -> None:
    """Stop every worker process now (a running PPO cannot be paused; its stage is redone next time)."""
    processes = list(getattr(pool, "_processes", {}).values())
    for process in processes:
        if process.is_alive():
            process.terminate()
    deadline = time.monotonic() + 5.0
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
    pool.shutdown(wait=False, cancel_futures=True)


ROOT = Path(__file__).resolve().parents[1]
SHIPPED_EXCLUDES = [".git", ".venv", "results", "ros_ws", "**/__pycache__", "*.pyc", ".*_cache", "docs"]


def ray_runtime_env() -> dict[str, Any]:
    """What every Ray worker imports: the repository's ``training/`` (``working_dir``) and the
    ``wtp_*`` Python packages (``py_modules``), uploaded by the driver; nothing read from a shared path."""
    from training.artefacts import CODE_VERSION_VARIABLE, code_version

    packages = sorted(p for p in (ROOT / "ros_ws" / "src").glob("wtp_*/wtp_*") if (p / "__init__.py").is_file())
    return {
        "working_dir": str(ROOT),
        "excludes": SHIPPED_EXCLUDES,
        "py_modules": [str(p) for p in packages],
        "env_vars": {CODE_VERSION_VARIABLE: code_version()},  # the upload has no git history to ask
    }


def _run_ray(
    jobs: Sequence[Job],
    address: str | None,
    bar: tqdm,
    results: dict[str, Any],
    on_result: Callable | None,
    bulk: bool,
) -> None:
    try:
        import ray
    except ImportError:
        raise RuntimeError("the ray executor needs the optional extra: pip install -r requirements-ray.txt") from None
    started_here = not ray.is_initialized()
    if started_here:
        if address in (None, "", "local"):
            ray.init(include_dashboard=False, log_to_driver=False, runtime_env=ray_runtime_env())
        else:
            ray.init(address=address, log_to_driver=False, runtime_env=ray_runtime_env())
    remote = ray.remote(num_cpus=1)(_ray_call)
    refs = {remote.remote(job.function, job.args, _inputs(job), bulk): job for job in jobs}
    with _StopSignal() as stop:
        try:
            while refs:
                if stop.signal is not None:
                    for ref in refs:
                        ray.cancel(ref, force=True)
                    name = signal.Signals(stop.signal).name
                    message = (
                        f"stopped by {name}: {len(results)} run(s) finished and kept, {len(refs)} open run(s) "
                        "discarded (their finished stages are kept); run the same command again to continue"
                    )
                    print("\n" + message, file=sys.stderr, flush=True)
                    raise StoppedError(message, stop.signal)
                done, _ = ray.wait(list(refs), num_returns=1, timeout=0.25)
                for ref in done:
                    job = refs.pop(ref)
                    try:
                        result, files = ray.get(ref)
                    except Exception as exc:
                        for other in refs:
                            ray.cancel(other, force=True)
                        raise RuntimeError(f"{job.label} failed: {exc}") from exc
                    _write_back(job, files)
                    results[job.label] = result
                    if on_result is not None:
                        on_result(job, results[job.label])
                    bar.update(1)
                bar.set_postfix_str(f"{len(refs)} open")
        finally:
            if started_here:
                ray.shutdown()


def _inputs(job: Job) -> dict[str, bytes] | None:
    """The files below the job's results folder that it reads, as ``relative path -> content``."""
    if not job.results:
        return None
    root = Path(job.args[0])
    files: dict[str, bytes] = {}
    for relative in job.reads:
        path = root / relative
        found = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else []
        for file in found:
            if not file.name.startswith("."):
                files[str(file.relative_to(root))] = file.read_bytes()
    return files


def _write_back(job: Job, files: dict[str, bytes]) -> None:
    """Write what a node sent back into the job's results folder (each file atomically)."""
    from wtp_meta.atomic import write_with

    if not files:
        return
    root = Path(job.args[0])
    for relative, data in files.items():
        target = (root / relative).resolve()
        if root.resolve() not in target.parents:
            raise RuntimeError(f"{job.label}: a node sent back {relative!r}, which lies outside {root}")
        write_with(target, functools.partial(_write_bytes, data=data))


def _write_bytes(path: Path, data: bytes) -> None:
    path.write_bytes(data)


def _ray_call(
    function: Callable[..., Any], args: tuple[Any, ...], inputs: dict[str, bytes] | None, bulk: bool
) -> tuple[Any, dict[str, bytes]]:
    """On a Ray node: run the job (in a node-local results folder holding ``inputs``, if it has one)
    and return its result with the files it wrote (records; with ``bulk``, everything)."""
    import tempfile

    import torch

    torch.set_num_threads(1)
    if inputs is None:
        return function(*args), {}
    with tempfile.TemporaryDirectory(prefix="wtp-ray-") as tmp:
        root = Path(tmp)
        for relative, data in inputs.items():
            (root / relative).parent.mkdir(parents=True, exist_ok=True)
            (root / relative).write_bytes(data)
        result = function(str(root), *args[1:])
        written = {}
        for path in sorted(p for p in root.rglob("*") if p.is_file() and not p.name.startswith(".")):
            relative = str(path.relative_to(root))
            data = path.read_bytes()
            if inputs.get(relative) != data and (bulk or path.suffix in RECORD_SUFFIXES):
                written[relative] = data
        return result, written
