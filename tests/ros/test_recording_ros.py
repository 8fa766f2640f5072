"""Recording against real ROS 2: rosbags CDR equals rclpy's, raw rclpy bytes make readable bags, republish.

Needs the colcon-built workspace in the environment (``scripts/ros_env.sh .venv/bin/python -m pytest``);
skipped otherwise.
"""

from __future__ import annotations

import importlib
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from wtp_meta.recording import EpisodeBag, episode_bag_path, typestore
from wtp_sim.interface import topics

TOPIC_TYPES = {t.name: t.msgtype for t in topics.FIXED_TOPICS} | {topics.camera("grid").name: "sensor_msgs/msg/Image"}
"""Every recorded topic: the fixed ones and one camera."""

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures("ros_ready")]

rclpy = pytest.importorskip("rclpy", reason="rclpy is not importable: run via scripts/ros_env.sh")
pytest.importorskip("wtp_msgs.msg", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys.base import Nodetype  # noqa: E402

STORE = typestore()
WTP_TYPES = sorted(t for t in STORE.fielddefs if t.startswith("wtp_msgs/"))
DTYPES = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "float32": np.float32,
    "float64": np.float64,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
}
WAIT_S = 10.0


def rclpy_class(msgtype: str) -> type:
    package, namespace, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.{namespace}"), name)


def sample_value(kind, spec, counter: list[int]):
    """A deterministic non-default value of one field (nested types as ``(msgtype, dict)``)."""
    counter[0] += 1
    k = counter[0]
    if kind == Nodetype.NAME:
        return (spec, sample_fields(spec, counter))
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        (sub_kind, sub_spec), size = spec
        length = size if kind == Nodetype.ARRAY else 3
        return [sample_value(sub_kind, sub_spec, counter) for _ in range(length)]
    base, bound = spec
    if base == "string":
        return f"s{k}"[: bound or None]
    if base == "bool":
        return k % 2 == 1
    if base.startswith("float"):
        return k + 0.25
    return k % 100 + 1


def sample_fields(msgtype: str, counter: list[int] | None = None) -> dict:
    counter = counter if counter is not None else [0]
    return {name: sample_value(kind, spec, counter) for name, (kind, spec) in STORE.fielddefs[msgtype][1]}


def to_rosbags(msgtype: str, values: dict):
    kwargs = {}
    for name, (kind, spec) in STORE.fielddefs[msgtype][1]:
        value = values[name]
        if kind == Nodetype.NAME:
            kwargs[name] = to_rosbags(*value)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            sub_kind, sub_spec = spec[0]
            if sub_kind == Nodetype.NAME:
                kwargs[name] = [to_rosbags(*v) for v in value]
            elif sub_spec[0] == "string":
                kwargs[name] = list(value)
            else:
                kwargs[name] = np.asarray(value, dtype=DTYPES[sub_spec[0]])
        else:
            kwargs[name] = value
    return STORE.types[msgtype](**kwargs)


def to_rclpy(msgtype: str, values: dict):
    message = rclpy_class(msgtype)()
    for name, (kind, spec) in STORE.fielddefs[msgtype][1]:
        value = values[name]
        if kind == Nodetype.NAME:
            value = to_rclpy(*value)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) and spec[0][0] == Nodetype.NAME:
            value = [to_rclpy(*v) for v in value]
        setattr(message, name, value)
    return message


def same(a, b) -> bool:
    if hasattr(a, "__msgtype__"):
        return all(same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__ if f != "__msgtype__")
    if isinstance(a, list) and a and hasattr(a[0], "__msgtype__"):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


@pytest.mark.parametrize("msgtype", [*WTP_TYPES, "sensor_msgs/msg/Image"])
def test_rosbags_cdr_equals_rclpy_serialization(msgtype):
    """Same bytes except alignment padding, which Fast CDR leaves uninitialised and rosbags zeroes.

    Equal lengths plus exact decoding both ways pin every byte either side reads, so a
    difference can only sit in bytes that no reader reads: the padding.
    """
    values = sample_fields(msgtype)
    ours = bytes(STORE.serialize_cdr(to_rosbags(msgtype, values), msgtype))
    theirs = serialize_message(to_rclpy(msgtype, values))
    assert len(ours) == len(theirs)
    assert ours[:4] == theirs[:4]  # encapsulation header: CDR little endian
    assert all(ours[i] == 0 for i in range(len(ours)) if ours[i] != theirs[i])
    assert deserialize_message(ours, rclpy_class(msgtype)) == to_rclpy(msgtype, values)
    assert same(STORE.deserialize_cdr(theirs, msgtype), to_rosbags(msgtype, values))
    assert bytes(STORE.serialize_cdr(STORE.deserialize_cdr(theirs, msgtype), msgtype)) == ours


def test_type_hashes_equal_the_ones_rosidl_generated():
    """The bag's type_description_hash of every recorded type is rosidl's (from its generated .json)."""
    from ament_index_python.packages import get_package_share_directory

    for msgtype in TOPIC_TYPES.values():
        package, namespace, name = msgtype.split("/")
        interface = name.removesuffix("_Request").removesuffix("_Response")
        generated = json.loads(Path(get_package_share_directory(package), namespace, f"{interface}.json").read_text())
        hashes = {h["type_name"]: h["hash_string"] for h in generated["type_hashes"]}
        assert STORE.hash_rihs01(msgtype) == hashes[msgtype], msgtype


def test_a_bag_of_raw_rclpy_bytes_reads_back_with_anyreader(tmp_path):
    path = episode_bag_path(tmp_path, "maze", 0)
    expected = {}
    with EpisodeBag(path) as bag:
        for i, (topic, msgtype) in enumerate(TOPIC_TYPES.items()):
            values = sample_fields(msgtype)
            bag.write_raw(topic, serialize_message(to_rclpy(msgtype, values)), 1_000 * i)
            expected[topic] = (1_000 * i, to_rosbags(msgtype, values))
    with AnyReader([path]) as reader:
        read = {c.topic: (t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()}
    assert set(read) == set(expected)
    for topic, (stamp, message) in expected.items():
        assert read[topic][0] == stamp and same(read[topic][1], message), topic


def test_republish_sends_the_recorded_bytes_with_their_timing(tmp_path, monkeypatch, ros_context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    from wtp_meta.replay import check as replay

    # Four world states 100 ms apart, plus a plan request and response: 0.3 s of bag time.
    path = episode_bag_path(tmp_path, "maze", 0)
    sent = []
    with EpisodeBag(path) as bag:
        for step, topic in enumerate(["/wtp/sim/state", "/wtp/plan/request", "/wtp/sim/state", "/wtp/plan/response"]):
            raw = serialize_message(to_rclpy(TOPIC_TYPES[topic], sample_fields(TOPIC_TYPES[topic], [step])))
            bag.write_raw(topic, raw, step * 100_000_000)
            sent.append((topic, raw))

    context = ros_context
    monkeypatch.setenv("ROS_DOMAIN_ID", str(context.get_domain_id()))  # for the command's own context
    received: list[tuple[str, bytes, float]] = []
    node = Node("replay_test_listener", context=context)
    for topic in {t for t, _ in sent}:
        node.create_subscription(
            rclpy_class(TOPIC_TYPES[topic]),
            topic,
            lambda raw, t=topic: received.append((t, bytes(raw), time.monotonic())),
            QoSProfile(depth=10),
            raw=True,
        )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        # The command-line path: its own context in this process, same domain.
        status = replay.main([str(path), "--republish", "--rate", "2", "--wait-subscribers", str(WAIT_S)])
        assert status == 1  # the sample bag has no EpisodeSummary; republishing happens regardless
        deadline = time.monotonic() + WAIT_S
        while len(received) < len(sent) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        stop.set()
        spinner.join(timeout=WAIT_S)
        executor.shutdown(timeout_sec=WAIT_S)
        node.destroy_node()
    assert not spinner.is_alive()
    assert [(t, raw) for t, raw, _ in received] == sent
    elapsed = received[-1][2] - received[0][2]
    assert 0.1 < elapsed < 2.0  # 0.3 s of bag time at rate 2 is 0.15 s


def test_the_field_dicts_fill_rclpy_messages_and_serialize_like_rosbags():
    """wtp_sim.interface.messages builds one dict per message; rclpy and rosbags messages built from it agree."""
    from wtp_meta.recording import rosbags_message
    from wtp_sim.interface import messages
    from wtp_sim.interface.records import DecisionRecord, EpisodeRecord, PlanOutcome, ReactiveOutput, WorldSnapshot

    snapshot = WorldSnapshot("maze", 3, 7, 2, (7.0, 0.0, 3.0, 4.0), 5.5, -1.0, False, True, True)
    plan = PlanOutcome((1, 2), 0.0015, nodes_expanded=17, status="horizon")
    decision = DecisionRecord(3, 1, 2, 4, 0.25, 5.5, -4.0, 0.0015, 2, 17, False, "", (1, 2), "horizon", plan=plan)
    image = np.zeros((3, 4, 5), np.float32)
    image[2, 1, 1] = 1.0
    cases = {
        "wtp_msgs/msg/WorldState": messages.world_state(snapshot, 10),
        "wtp_msgs/msg/Observation": messages.observation(
            3,
            2,
            ["grid"],
            np.linspace(-1.0, 1.0, 453, dtype=np.float32),
            10,  # filled from its bytes
        ),
        "sensor_msgs/msg/Image": messages.image(image, 10, "grid"),
        "wtp_msgs/msg/ReactiveAction": messages.reactive_action(ReactiveOutput((0.5, -0.5), 0.1), 3, 2, 10),
        "wtp_msgs/msg/MetaDecision": messages.meta_decision(decision, 10, 1),
        "wtp_msgs/msg/EpisodeSummary": messages.episode_summary(
            EpisodeRecord("maze", 3, 7, 1, -4.0, 2, 1, True, (0, 0, 1, 0), 0), 10
        ),
        "wtp_msgs/srv/Plan_Request": messages.plan_request("maze", snapshot.state, 4),
        "wtp_msgs/srv/Plan_Response": messages.plan_response(plan, 1),
    }
    for msgtype, fields in cases.items():
        ours = rosbags_message(msgtype, fields)
        theirs = messages.fill(rclpy_class(msgtype)(), fields)
        assert same(STORE.deserialize_cdr(serialize_message(theirs), msgtype), ours), msgtype
