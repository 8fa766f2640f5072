"""What every node process shares (ROS): one ``main`` (rclpy without its signal handlers, the node, a spin, a clean stop) and the executor.

Each node module's ``main`` is ``run_node(<logger name>, <node class>, <errors>)``; the arbiter
adds the future that completes when its episodes are done. Signals are handled as
:mod:`wtp_sim.interface.shutdown` explains; the executor is the one :func:`wtp_sim.interface.shutdown.executor_kind`
names.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.service import Service
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription

from wtp_sim.interface import options
from wtp_sim.interface.shutdown import executor_kind, spin_until_stopped, stop_on_signals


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
            else:  # an action server
                entity.destroy()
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


def parameters_from(values: dict[str, Any]) -> list[Parameter]:
    """``parameter_overrides`` for a node from plain values (ints, floats, strings, bools, lists)."""
    return [Parameter(name, value=options.parameter_value(value)) for name, value in values.items()]
