"""What every node process shares (ROS): one ``main`` (rclpy without its signal handlers, the node, a spin, a clean stop) and the executor.

Each node module's ``main`` is ``run_node(<logger name>, <node class>, <errors>)``; the arbiter
adds the future that completes when its episodes are done. Signals are handled as
:mod:`wtp_sim.shutdown` explains; the executor is the one :func:`wtp_sim.shutdown.executor_kind`
names.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions

from wtp_sim.shutdown import executor_kind, spin_until_stopped, stop_on_signals


def make_executor(context: Any = None) -> Any:
    """The executor every node and the composed graph spin (``WTP_EXECUTOR``: events or single)."""
    kind = EventsExecutor if executor_kind() == "events" else SingleThreadedExecutor
    return kind(context=context)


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
            node = make_node()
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
