"""What every node process shares (ROS): one ``main`` (rclpy without its signal handlers, the node, a spin, a clean stop) and the executor.

Each node module's ``main`` is ``run_node(<logger name>, <node class>, <errors>)``; the arbiter
adds the future that completes when its episodes are done. Signals are handled as
:mod:`wtp_sim.shutdown` explains; the executor is the one :func:`wtp_sim.shutdown.executor_kind`
names.
"""

from __future__ import annotations

import functools
import inspect
import time
import weakref
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.service import Service
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future

from wtp_sim import options
from wtp_sim.shutdown import executor_kind, spin_until_stopped, stop_on_signals


def make_executor(context: Any = None) -> Any:
    """The executor every node and the composed graph spin (``WTP_EXECUTOR``: events or single)."""
    kind = EventsExecutor if executor_kind() == "events" else SingleThreadedExecutor
    return kind(context=context)


class ManagedNode(LifecycleNode):
    """A managed (lifecycle) node whose ROS interface exists only while it is active.

    ``configure`` loads what the node serves with (the env, a model, the key) and raises
    ``ValueError`` naming what is wrong (the transition then fails and the reason is logged and
    kept in ``failure``); ``activate`` creates the services, publishers and subscriptions
    (:meth:`open_interface`), so an inactive node answers nothing and publishes nothing: to a
    client it is a node that is not there; ``deactivate`` destroys them, ``cleanup`` also drops what
    configure loaded. The read-only parameter ``autostart`` (default true) has the node configure
    and activate itself as soon as it is made (:func:`start`, run after the subclass's
    ``__init__``), as a node started by ``ros2 run`` must, and a failed configure then raises
    from the constructor what configure raised; bringup starts the nodes with
    ``autostart:=false`` and drives the transitions through the lifecycle services
    (``wtp_meta.bringup.lifecycle``).
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        init = cls.__init__

        @functools.wraps(init)
        def init_then_start(self: Any, *args: Any, **kw: Any) -> None:
            init(self, *args, **kw)
            if type(self) is cls:  # the most derived class: the node is complete
                start(self)

        cls.__init__ = init_then_start  # type: ignore[method-assign]

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        described = ParameterDescriptor(
            description="Configure and activate at start-up (false: wait for a lifecycle manager).", read_only=True
        )
        self.autostart = bool(self.declare_parameter("autostart", True, described).value)
        self.failure: BaseException | None = None
        """What the last configure raised (None after a successful one)."""
        self._interface: list[Any] = []
        self._guard_change_state()

    def _guard_change_state(self) -> None:
        """Refuse, instead of dying on, a transition that is not valid in the current state.

        rclpy 7.1.6's ``change_state`` service raises from the executor for such a request (for
        example a second ``configure``), which ends the node process: any client could stop it.
        """
        for service in self.services:
            if service.srv_name.endswith("/change_state"):
                service.callback = self._guarded(service.callback)

    def _guarded(self, callback: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
        def change_state(request: Any, response: Any) -> Any:
            try:
                return callback(request, response)
            except Exception as exc:  # rclpy's RCLError: "Transition is not registered"
                self.get_logger().warning(f"refused lifecycle transition {request.transition.id}: {exc}")
                response.success = False
                return response

        return change_state

    # -- what a managed node implements ------------------------------------------------------

    def configure(self) -> None:
        """Load what the node serves with; raise ValueError naming what is wrong."""

    def release(self) -> None:
        """Drop what :meth:`configure` loaded."""

    def open_interface(self) -> list[Any]:
        """Create the node's services, publishers and subscriptions; return them."""
        return []

    # -- the transitions ---------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure()
        except (ValueError, RuntimeError) as exc:  # a bad key or model file, parameters that do not fit
            self.failure = exc
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.failure = None
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._interface = self.open_interface()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        self.release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    @property
    def active(self) -> bool:
        return bool(self._interface)

    def _close(self) -> None:
        for entity in self._interface:
            if isinstance(entity, Service):
                self.destroy_service(entity)
            elif isinstance(entity, Subscription):
                self.destroy_subscription(entity)
            elif isinstance(entity, Publisher):
                self.destroy_publisher(entity)
        self._interface = []


def start(node: ManagedNode) -> None:
    """Configure and activate ``node`` if its ``autostart`` is set.

    Raises:
        What configure raised (a ValueError or RuntimeError naming the problem).
    """
    if node.autostart:
        if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise node.failure or ValueError(f"{node.get_name()}: configure failed")
        node.trigger_activate()


def run_node(
    name: str,
    make_node: Callable[[], Any],
    errors: tuple[type[BaseException], ...] = (ValueError,),
    args: list[str] | None = None,
    finished: Callable[[Any], Any] | None = None,
) -> int:
    """Spin ``make_node()`` until SIGINT, SIGTERM, an external shutdown or ``finished(node)`` completes.

    Exit status: 0; 2 when ``make_node`` raises one of ``errors`` (a bad parameter, key or model
    file: logged as one ``[FATAL]`` line); 1 when the ``finished`` future holds an exception;
    128 + n on signal n (130 for Ctrl-C, 143 for SIGTERM).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    logger = rclpy.logging.get_logger(name)
    node = None
    status = 0
    try:
        try:
            node = make_node()  # a managed node with autostart is configured and active once made
        except errors as exc:
            logger.fatal(str(exc))
            return 2
        executor = make_executor()
        executor.add_node(node)
        done = finished(node) if finished is not None else None
        spin_until_stopped(executor, stop, lambda: rclpy.ok() and not (done is not None and done.done()))
        if done is not None and done.done() and done.exception() is not None:
            status = 1
    except ExternalShutdownException:
        pass
    except Exception:
        if not stop.requested:
            raise  # a failure while stopping (a callback publishing into the closed context) is no error
    finally:
        if stop.requested:
            logger.info(f"signal {stop.signal}: shut down")
            status = stop.exit_status
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


DIAGNOSTICS_TOPIC = "/diagnostics"
DIAGNOSTICS_PERIOD_S = 1.0
"""How often every node publishes its status on ``/diagnostics`` (the ROS convention: 1 Hz)."""


def publish_diagnostics(node: Any, status: Callable[[], tuple[int, str, dict[str, Any]]]) -> Any:
    """Publish ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` every :data:`DIAGNOSTICS_PERIOD_S`.

    ``status()`` gives ``(level, message, values)``: a ``DiagnosticStatus`` level (0 OK, 1 WARN,
    2 ERROR), a one-line summary and the numbers an operator watches (shown as text). The status
    is named ``wtp/<node name>``; its hardware id is the node's fully qualified name. Returns the timer.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
    name, hardware = f"wtp/{node.get_name()}", node.get_fully_qualified_name()

    def publish() -> None:
        level, message, values = status()
        array = DiagnosticArray()
        array.header.stamp = node.get_clock().now().to_msg()
        array.status = [
            DiagnosticStatus(
                level=bytes([level]),
                name=name,
                message=message,
                hardware_id=hardware,
                values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()],
            )
        ]
        publisher.publish(array)

    return node.create_timer(DIAGNOSTICS_PERIOD_S, publish)


def percentiles(values: Any, *qs: float) -> list[float]:
    """The ``qs`` percentiles (0-100) of ``values`` by nearest rank; NaN for no values."""
    ordered = sorted(values)
    if not ordered:
        return [float("nan")] * len(qs)
    return [ordered[min(len(ordered) - 1, max(0, round(q / 100 * (len(ordered) - 1))))] for q in qs]


# -- rclpy 7.1.6 workarounds the arbiter (and the benchmarks) use --------------------------------


class Suspend:
    """``await Suspend(future)``: suspend the arbiter's coroutine until ``future`` is finished or cancelled.

    It yields the future itself to :meth:`ArbiterNode._resume`, which continues the coroutine from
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
    once (the gain is measured in docs/ros.md, "Third pass"). Should a later rclpy stop calling it, or slot the
    attribute away, the callbacks are scheduled again as before: slower, not wrong.
    """
    try:
        future._set_executor = _no_executor  # type: ignore[method-assign]
    except AttributeError:
        pass


def destroy_timer(node: Node, timer: Any) -> None:
    """``node.destroy_timer(timer)``, and forget it in its callback group too.

    rclpy 7.1.6's ``destroy_timer`` leaves the timer's weakref in its callback group's entity set,
    which then grows by one entry per timer ever made: with a timer per call, about 4 KB per maze
    episode (a soak of 1,000 episodes grew the arbiter by 5.4 MB). The entry is removed while the
    timer is still alive (a weakref compares equal to another of the same live object).
    """
    node.destroy_timer(timer)
    timer.callback_group.entities.discard(weakref.ref(timer))


def parameters_from(values: dict[str, Any]) -> list[Parameter]:
    """``parameter_overrides`` for a node from plain values (ints, floats, strings, bools, lists)."""
    return [Parameter(name, value=options.parameter_value(value)) for name, value in values.items()]


WATCHDOG_PERIOD_S = 0.01
"""Period of the timer that cancels awaited futures past their deadline (the timeouts' resolution)."""


class CoroutineDriver:
    """Runs one coroutine on a node's executor, resumed from the done callbacks of what it awaits.

    The coroutine awaits :meth:`wait`, :meth:`sleep` and :meth:`call`; each has a deadline, and one
    periodic watchdog timer (:data:`WATCHDOG_PERIOD_S`, made once: creating and destroying a timer
    per call cost about 0.1 ms a call, docs/ros.md "Executor") cancels what is past it, so no
    callback ever blocks. The coroutine starts at the executor's first turn.

    It is not an executor task: rclpy 7.1.6's ``Future.__await__`` yields until the future is done
    and its EventsExecutor resumes such a task at once, so a task waiting for an answer kept a core
    busy (100% of a core, measured; in processes mode the other nodes then shared the second core).
    Driven by done callbacks, a waiting coroutine costs no CPU, and no callback runs for the
    length of the run (none holds a callback group).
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
