"""Running a coroutine on a node's executor (the arbiter's episodes), and the rclpy workarounds it needs (ROS).

:class:`CoroutineDriver` resumes the coroutine from the done callbacks of what it awaits; the rest
works around rclpy 7.1.6 (each docstring says what and why).
"""

from __future__ import annotations

import inspect
import time
import weakref
from typing import Any

from rclpy.node import Node
from rclpy.task import Future

# -- rclpy 7.1.6 workarounds the arbiter (and the benchmarks) use --------------------------------


class Suspend:
    """``await Suspend(future)``: suspend the arbiter's coroutine until ``future`` is finished or cancelled.

    It yields the future itself to :meth:`CoroutineDriver._resume`, which continues the coroutine from
    the future's done callback (rclpy's own ``await future`` would poll instead).
    """

    __slots__ = ("future",)

    def __init__(self, future: Future) -> None:
        self.future = future

    def __await__(self):
        if not (self.future.done() or self.future.cancelled()):
            yield self.future


def _no_executor(_executor: Any) -> None:
    """Stands in for ``Future._set_executor`` on a response future (see :func:`_run_done_callbacks_inline`)."""


def run_done_callbacks_inline(future: Future) -> None:
    """Have a service call's done callbacks run as the response arrives, not one executor turn later.

    rclpy 7.1.6's EventsExecutor hands a client's response future to itself (``_set_executor``)
    before completing it, and a future with an executor schedules each done callback as a new
    task: two more executor turns per call (rclpy's ``remove_pending_request`` and the arbiter's
    ``_resume``). Shadowing the method on this one future keeps it executor-less, so both run at
    once (docs/ros.md, "Third pass", has what it saves). Should a later rclpy stop calling it, or
    slot the attribute away, the callbacks are scheduled again as before: slower, not wrong.
    """
    try:
        future._set_executor = _no_executor  # type: ignore[method-assign]
    except AttributeError:
        pass


def destroy_timer(node: Node, timer: Any) -> None:
    """``node.destroy_timer(timer)``, and forget it in its callback group too.

    rclpy 7.1.6's ``destroy_timer`` leaves the timer's weakref in its callback group's entity set,
    which then grows by one entry per timer ever made, for the life of the node (docs/ros.md,
    "Faults and hostile input", has the soak that found it). The entry is removed while the timer
    is still alive (a weakref compares equal to another of the same live object).
    """
    node.destroy_timer(timer)
    timer.callback_group.entities.discard(weakref.ref(timer))


WATCHDOG_PERIOD_S = 0.01
"""Period of the timer that cancels awaited futures past their deadline (the timeouts' resolution)."""


class CoroutineDriver:
    """Runs one coroutine on a node's executor, resumed from the done callbacks of what it awaits.

    The coroutine awaits :meth:`wait`, :meth:`sleep` and :meth:`call`; each has a deadline, and one
    periodic watchdog timer (:data:`WATCHDOG_PERIOD_S`, made once, because a timer created and
    destroyed per call adds its cost to every call) cancels what is past it, so no callback ever
    blocks. The coroutine starts at the executor's first turn.

    It is not an executor task: rclpy 7.1.6's ``Future.__await__`` yields until the future is done
    and its EventsExecutor resumes such a task at once, so a task waiting for an answer keeps a core
    busy. Driven by done callbacks, a waiting coroutine costs no CPU, and no callback runs for the
    length of the run (none holds a callback group). docs/ros.md, "Executor", has the figures of both.
    """

    def __init__(self, node: Node, coroutine: Any) -> None:
        self.node = node
        self._coroutine = coroutine
        self._deadlines: dict[int, tuple[Future, float]] = {}  # id(future) -> (future, monotonic deadline)
        self._watchdog = node.create_timer(WATCHDOG_PERIOD_S, self._expire)
        self._started = False
        self._awaiting: Future | None = None  # what the coroutine is suspended on (None: not started, or running)
        self._start_timer = node.create_timer(0.0, self._start)

    def _start(self) -> None:
        destroy_timer(self.node, self._start_timer)
        if self._started:  # a zero-period timer can fire again before its destruction takes effect
            return
        self._started = True
        assert self.node.executor is not None, "the node must be added to an executor"
        self._resume()

    def _resume(self, _future: Future | None = None) -> None:
        """Run the coroutine up to its next wait; called again when the awaited future is done."""
        # A late or repeated callback is not for what the coroutine waits on; while it runs it waits
        # on nothing (None), so a callback fired from inside it cannot re-enter it either.
        if _future is not self._awaiting:
            return
        if inspect.getcoroutinestate(self._coroutine) == inspect.CORO_CLOSED:  # finished: nothing to continue
            return
        self._awaiting = None
        try:
            awaited = self._coroutine.send(None)
        except StopIteration:
            return
        self._awaiting = awaited
        awaited.add_done_callback(self._resume)

    async def wait(self, future: Future, timeout_s: float) -> bool:
        """Whether ``future`` completed within ``timeout_s`` (the watchdog cancels it otherwise)."""
        if future.done():
            return True
        key = id(future)
        self._deadlines[key] = (future, time.monotonic() + timeout_s)
        try:
            await Suspend(future)
        finally:
            self._deadlines.pop(key, None)
        return future.done()

    def _expire(self) -> None:
        """The watchdog: cancel every awaited future whose deadline has passed."""
        if not self._deadlines:
            return
        now = time.monotonic()
        for key, (future, deadline) in list(self._deadlines.items()):
            if now >= deadline:
                del self._deadlines[key]
                future.cancel()

    async def sleep(self, seconds: float) -> None:
        await self.wait(Future(), seconds)

    async def call(self, client: Any, request: Any, timeout_s: float) -> Any:
        """The answer to ``request``, or None when none came within ``timeout_s``."""
        future = client.call_async(request)
        run_done_callbacks_inline(future)
        if await self.wait(future, timeout_s):
            return future.result()
        client.remove_pending_request(future)
        return None

    def close(self) -> None:
        """Unwind the coroutine (its ``finally`` blocks run), e.g. on Ctrl-C mid-episode."""
        self._coroutine.close()


class YieldToExecutor:
    """``await YieldToExecutor(executor)``: give the executor one turn from a coroutine callback.

    rclpy 7.1.6 resumes a coroutine that only yields when something else wakes the executor, so a
    long async callback that yields in slices (the planner's action goals) would wait for outside
    events between them; waking the executor first makes the next turn come at once
    (docs/ros_action.md, trap 3).
    """

    def __init__(self, executor: Any) -> None:
        self.executor = executor

    def __await__(self) -> Any:
        if self.executor is not None:
            self.executor.wake()
        yield
