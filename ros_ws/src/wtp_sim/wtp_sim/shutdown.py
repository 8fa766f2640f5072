"""From SIGINT / SIGTERM to a clean stop of a node process (ROS-free; every node's ``main`` uses it).

rclpy's own handlers raise ``KeyboardInterrupt`` wherever the interpreter happens to be, inside
rclpy's C calls too, where it surfaces as a ``SystemError`` traceback. The nodes instead start
rclpy with ``signal_handler_options=NO`` and install :func:`stop_on_signals`: the first signal
calls ``stop`` (``rclpy.try_shutdown``), the executor returns, the node logs one line and exits;
a repeated signal changes nothing.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from dataclasses import dataclass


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


def stop_on_signals(stop: Callable[[], object]) -> StopRequest:
    """Call ``stop()`` once on the first SIGINT or SIGTERM; returns what was received."""
    request = StopRequest()

    def handler(signum: int, _frame: object) -> None:
        if request.signal is None:
            request.signal = signum
            stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return request
