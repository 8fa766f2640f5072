"""Every topic and service of the graph: name, ROS type and QoS, in one ROS-free table.

The nodes build their publishers, subscriptions, services and clients from this table; the
recorder writes each topic's QoS into the bags' ``offered_qos_profiles`` from it; replay reads
the names from it. QoS is plain data: :meth:`Qos.rclpy_kwargs` gives the keyword arguments of
``rclpy.qos.QoSProfile`` (rclpy accepts the policies' integer values), so this module imports no
ROS.

Topic summary (``docs/ros.md`` explains who publishes what and when):

=============================  ==============================  ====================================
name                           type                            QoS
=============================  ==============================  ====================================
``/wtp/sim/state``             ``wtp_msgs/msg/WorldState``     reliable, transient local, depth 100
``/wtp/sim/observation``       ``wtp_msgs/msg/Observation``    reliable, transient local, depth 100
``/wtp/sim/camera/<name>``     ``sensor_msgs/msg/Image``       reliable, transient local, depth 10
``/wtp/reactive/action``       ``wtp_msgs/msg/ReactiveAction`` reliable, transient local, depth 100
``/wtp/meta/decision``         ``wtp_msgs/msg/MetaDecision``   reliable, volatile, depth 100
``/wtp/episode``               ``wtp_msgs/msg/EpisodeSummary`` reliable, transient local, depth 100
``/wtp/plan/request``          ``wtp_msgs/srv/Plan_Request``   recorded only (the service's request)
``/wtp/plan/response``         ``wtp_msgs/srv/Plan_Response``  recorded only (the service's response)
=============================  ==============================  ====================================
"""

from __future__ import annotations

from dataclasses import dataclass

# rclpy's integer values of the QoS policies (rclpy.qos.*Policy), so no ROS import is needed.
_RELIABLE, _BEST_EFFORT = 1, 2
_TRANSIENT_LOCAL, _VOLATILE = 1, 2
_KEEP_LAST = 1


@dataclass(frozen=True)
class Qos:
    """A QoS profile as data: history keep-last ``depth``, reliability and durability."""

    depth: int
    reliable: bool = True
    transient_local: bool = False

    def rclpy_kwargs(self) -> dict[str, int]:
        """Keyword arguments of ``rclpy.qos.QoSProfile``."""
        return {
            "history": _KEEP_LAST,
            "depth": self.depth,
            "reliability": _RELIABLE if self.reliable else _BEST_EFFORT,
            "durability": _TRANSIENT_LOCAL if self.transient_local else _VOLATILE,
        }


@dataclass(frozen=True)
class Topic:
    """One topic: name, ROS type (``pkg/msg/Name``) and the QoS its publisher offers."""

    name: str
    msgtype: str
    qos: Qos


@dataclass(frozen=True)
class Service:
    """One service: name and ROS type (``pkg/srv/Name``)."""

    name: str
    srvtype: str


LOSSLESS = Qos(depth=100, reliable=True, transient_local=True)
"""Every message must arrive, also at a subscriber that matched late (multi-process start-up)."""

STATE = Topic("/wtp/sim/state", "wtp_msgs/msg/WorldState", LOSSLESS)
"""The world after every reset and every executed action."""
OBSERVATION = Topic("/wtp/sim/observation", "wtp_msgs/msg/Observation", LOSSLESS)
"""The reactive policy's observation (vector part) at each decision state; cameras follow on their topics."""
CAMERA_PREFIX = "/wtp/sim/camera/"
CAMERA_QOS = Qos(depth=10, reliable=True, transient_local=True)
REACTIVE_ACTION = Topic("/wtp/reactive/action", "wtp_msgs/msg/ReactiveAction", LOSSLESS)
"""The ensemble's action and uncertainty for each observation."""
DECISION = Topic("/wtp/meta/decision", "wtp_msgs/msg/MetaDecision", Qos(depth=100))
"""One per meta-step, when the chosen option has finished."""
EPISODE = Topic("/wtp/episode", "wtp_msgs/msg/EpisodeSummary", LOSSLESS)
"""One per episode; transient local, so a monitor that connects late still gets them."""
PLAN_REQUEST = Topic("/wtp/plan/request", "wtp_msgs/srv/Plan_Request", Qos(depth=10))
"""Recorded only: the arbiter's plan requests."""
PLAN_RESPONSE = Topic("/wtp/plan/response", "wtp_msgs/srv/Plan_Response", Qos(depth=10))
"""Recorded only: the planner's answers."""

RESET = Service("/wtp/sim/reset", "wtp_msgs/srv/ResetSim")
STEP = Service("/wtp/sim/step", "wtp_msgs/srv/StepSim")
PLAN = Service("/wtp/plan", "wtp_msgs/srv/Plan")
PLAN_ACTION = Service("/wtp/plan_action", "wtp_msgs/action/Plan")
"""The planner as a preemptible action (docs/ros_action.md), served beside PLAN: the arbiter's asynchronous planning."""


def camera(name: str) -> Topic:
    """The ``sensor_msgs/Image`` topic of one camera of the reactive observation."""
    if not name or not name.replace("_", "").isalnum():
        raise ValueError(f"camera names are non-empty [A-Za-z0-9_] words, got {name!r}")
    return Topic(CAMERA_PREFIX + name, "sensor_msgs/msg/Image", CAMERA_QOS)


FIXED_TOPICS: tuple[Topic, ...] = (STATE, OBSERVATION, REACTIVE_ACTION, DECISION, EPISODE, PLAN_REQUEST, PLAN_RESPONSE)
"""Every topic with a fixed name (camera topics depend on the env: :func:`camera`)."""
SERVICES: tuple[Service, ...] = (RESET, STEP, PLAN)


def topic(name: str) -> Topic:
    """The table entry of a topic name (fixed topics and ``/wtp/sim/camera/<name>``)."""
    for entry in FIXED_TOPICS:
        if entry.name == name:
            return entry
    if name.startswith(CAMERA_PREFIX):
        return camera(name[len(CAMERA_PREFIX) :])
    raise KeyError(
        f"topic {name!r} is not part of the graph; topics: {', '.join(t.name for t in FIXED_TOPICS)}, "
        f"{CAMERA_PREFIX}<name>"
    )
