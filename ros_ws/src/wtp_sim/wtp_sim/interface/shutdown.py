"""From SIGINT / SIGTERM to a clean stop of a node process (ROS-free; every node's ``main`` uses it).

rclpy's own handlers raise ``KeyboardInterrupt`` wherever the interpreter happens to be, inside
rclpy's C calls too, where it surfaces as a ``SystemError`` traceback. The nodes instead start
rclpy with ``signal_handler_options=NO`` and install :func:`stop_on_signals`: the first signal
only records itself; the spin loop sees it within one slice, the callback that was running
finishes normally, the node logs one line, destroys itself and then shuts rclpy down; a repeated
signal changes nothing. Shutting the context down from the handler itself would pull it from
under a callback that is still running (a publish into the closed context: a ``[FATAL]``
traceback on every Ctrl-C that lands mid-callback).

A Python signal handler runs only when the main thread is back in Python, and an idle
executor blocks inside ``rcl_wait``: a node whose graph had gone quiet (its supervisor
SIGKILLed, so nobody calls it any more) never saw the SIGTERM its parent-death signal sent, and
lived on. :func:`spin_until_stopped` therefore waits in slices of ``SPIN_SLICE_S``.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

SPIN_SLICE_S = 0.2
"""Longest time an idle node waits inside rcl before its signal handlers get a chance to run."""


@dataclass
class StopRequest:
    """Which signal asked the process to stop (None: none did)."""

    signal: int | None = None

    @property
    def requested(self) -> bool:
        return self.signal is not None

    @property
    def exit_status(self) -> int:
        """The shell's convention: 128 + signal number (130 for Ctrl-C)."""
        return 128 + int(self.signal or 0)


def stop_on_signals(stop: Callable[[], object] = lambda: None) -> StopRequest:
    """Record the first SIGINT or SIGTERM (and call ``stop()`` once then); returns what was received."""
    request = StopRequest()

    def handler(signum: int, _frame: object) -> None:
        if request.signal is None:
            request.signal = signum
            stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return request


def spin_until_stopped(executor: Any, stop: StopRequest, ok: Callable[[], bool]) -> None:
    """``executor.spin()``, but returning to Python every :data:`SPIN_SLICE_S` (module docstring).

    Ends when a signal was received or ``ok()`` is false (the context was shut down).
    """
    while not stop.requested and ok():
        executor.spin_once(timeout_sec=SPIN_SLICE_S)


EXECUTOR_VARIABLE = "WTP_EXECUTOR"
EXECUTOR_KINDS = ("events", "single")


def executor_kind() -> str:
    """Which rclpy executor the nodes spin: ``events`` (default) or ``single``, from ``$WTP_EXECUTOR``.

    ``events`` is rclpy's ``experimental.EventsExecutor``: it does not rebuild a wait set on every
    wake-up, which was most of the graph's overhead (docs/ros.md); ``single`` is the
    ``SingleThreadedExecutor``, kept as the fallback should the experimental one misbehave.
    """
    import os

    kind = os.environ.get(EXECUTOR_VARIABLE, "events") or "events"
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f"{EXECUTOR_VARIABLE} must be one of {', '.join(EXECUTOR_KINDS)}, got {kind!r}")
    return kind
