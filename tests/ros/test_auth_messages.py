"""The graph's MACs (wtp_sim.interface.auth) over the real signed wtp_msgs types, without a graph.

Each signed kind is checked as a receiver sees it (after the CDR round trip, as rclpy delivers it):
the genuine message passes, and the same message with any one field changed, at any depth of
nesting, is refused as forged.
"""

from __future__ import annotations

import array
import os
from collections.abc import Iterator
from typing import Any

import pytest

pytestmark = pytest.mark.ros
pytest.importorskip("wtp_msgs.msg", reason="wtp_msgs is not built/sourced: run via scripts/ros_env.sh")

from builtin_interfaces.msg import Duration, Time  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from wtp_msgs.msg import Observation, ReactiveAction, WorldState  # noqa: E402
from wtp_msgs.srv import Plan, ResetSim, StepSim  # noqa: E402
from wtp_sim.interface import auth  # noqa: E402


def header(step: int) -> Header:
    return Header(stamp=Time(sec=17, nanosec=step), frame_id=f"frame{step}")


def world_state(step: int) -> WorldState:
    return WorldState(
        header=header(step),
        env="maze",
        episode=3,
        task=4,
        step=step,
        state=[1.0, 2.5, -3.0],
        distance_to_goal=0.5,
        reward=-1.0,
        terminated=False,
        truncated=True,
        in_distribution=True,
        collision=True,
    )


SIGNED = {
    "ResetSim request": lambda: ResetSim.Request(episode=2, task=5, random_task=True, seed=-7),
    "ResetSim answer": lambda: ResetSim.Response(success=True, message="ok", state=world_state(0)),
    "StepSim request": lambda: StepSim.Request(actions=[1.0, 0.0, 3.0], action_dim=1, observe=True),
    "StepSim answer": lambda: StepSim.Response(
        success=True, message="", executed=2, states=[world_state(1), world_state(2)], state=world_state(2), refused=1
    ),
    "Observation": lambda: Observation(
        header=header(4), episode=1, step=4, cameras=["front", "side"], vector=[0.25, 1.0], image_digests=bytes(64)
    ),
    "ReactiveAction": lambda: ReactiveAction(header=header(4), episode=1, step=4, action=[2.0], uncertainty=0.3),
    "Plan request": lambda: Plan.Request(env="maze", state=[1.0, 2.0], horizon=4),
    "Plan answer": lambda: Plan.Response(
        success=True,
        message="",
        status="horizon",
        actions=[0.0, 1.0],
        action_dim=1,
        nodes_expanded=9,
        reaches_goal=False,
        planning_time=Duration(sec=0, nanosec=12345),
        refused=0,
    ),
}


def received(msg: Any) -> Any:
    """``msg`` as a subscriber or client gets it: serialised to CDR and back."""
    return deserialize_message(serialize_message(msg), type(msg))


def changes(value: Any) -> list[Any]:
    """Other values of a field's kind (every way one field can differ)."""
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 1]
    if isinstance(value, float):
        return [value + 0.5]
    if isinstance(value, str):
        return [value + "x", value[:-1]] if value else ["x"]
    if isinstance(value, array.array):
        more = array.array(value.typecode, value)
        more.append(more[0] if more else 1)
        other = array.array(value.typecode, value)
        if other:
            other[0] += 1
        return [more, other[:-1], other] if value else [more]
    if isinstance(value, list):
        return [value[:-1], [*value, value[0]]] if value else []
    raise AssertionError(f"no change for a {type(value).__name__}")


def leaves(msg: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            yield from leaves(value, (*path, name))
        elif isinstance(value, list) and value and hasattr(value[0], "get_fields_and_field_types"):
            yield (*path, name)  # the list itself (an item more or less), then a field of its first item
            yield from ((*path, name, "0", *inner) for inner in leaves(value[0]))
        elif name != "mac":
            yield (*path, name)


def changed(msg: Any, path: tuple[str, ...]) -> Iterator[Any]:
    """Fresh copies of ``msg`` as received, each with the field at ``path`` changed one way."""
    copy = received(msg)
    for index in range(len(changes(lookup(copy, path)))):
        copy = received(msg)
        *parents, last = path
        owner = lookup(copy, tuple(parents))
        setattr(owner, last, changes(getattr(owner, last))[index])
        yield copy


def lookup(msg: Any, path: tuple[str, ...]) -> Any:
    for name in path:
        msg = msg[int(name)] if name.isdigit() else getattr(msg, name)
    return msg


@pytest.mark.parametrize("kind", list(SIGNED))
def test_a_signed_message_passes_as_received_and_any_changed_field_is_forged(kind):
    key = os.urandom(auth.KEY_BYTES)
    sender, receiver = auth.Authenticator(key), auth.Authenticator(key)
    msg = sender.sign(SIGNED[kind]())
    genuine = received(msg)
    assert auth.canonical(genuine) == auth.canonical(msg)
    assert receiver.check(genuine, None, answers=msg.sequence) == ""
    paths = list(leaves(msg))
    assert ("sequence",) in paths and len(paths) >= 4
    for path in paths:
        for forged in changed(msg, path):
            assert receiver.check(forged, None, answers=msg.sequence) == "forged", (kind, path)


def test_an_image_digest_survives_serialisation_and_changes_with_any_pixel():
    image = Image(header=header(4), height=2, width=3, encoding="rgb8", is_bigendian=0, step=9, data=bytes(range(18)))
    digest = auth.Authenticator.digest(image)
    assert auth.Authenticator.digest(received(image)) == digest
    for path in leaves(image):
        assert all(auth.Authenticator.digest(other) != digest for other in changed(image, path)), path
