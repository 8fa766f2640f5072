"""Records to message fields and back: the one place where the graph's messages are built (no ROS).

A message is described here by a plain ``dict`` holding *every* field of the ROS message, with
nested messages as nested dicts (``header``, ``planning_time``) and arrays as lists. The ROS
nodes put such a dict into an rclpy message with :func:`fill`; the recorder builds a ``rosbags``
message from it (``wtp_meta.recording``); both directions read messages back by attribute, so
rclpy and rosbags messages decode the same way.

Conventions: a record field ``x_s`` (seconds) is the message's ``builtin_interfaces/Duration x``;
stamps are integer nanoseconds; actions travel flattened (``float64[]``) with their
``action_dim`` (1 for a discrete action); images are ``sensor_msgs/Image`` with 8 bits per
channel (observation images hold multiples of 1/255, so the round trip is exact). Messages that
can change an episode carry ``sequence`` and ``mac`` (:data:`UNSIGNED`, until
:meth:`wtp_sim.interface.auth.Authenticator.sign` sets them).
"""

from __future__ import annotations

import array
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from wtp_sim.interface.records import Action, DecisionRecord, EpisodeRecord, PlanOutcome, ReactiveOutput, WorldSnapshot

Fields = dict[str, Any]

UNSIGNED: Fields = {"sequence": 0, "mac": bytes(32)}
"""The authentication fields of a message before it is signed (and of one the gym bridge records)."""

# -- building blocks -----------------------------------------------------------------------------


def header(stamp_ns: int, frame_id: str = "") -> Fields:
    """``std_msgs/Header`` fields for a stamp in nanoseconds."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


def duration(seconds: float) -> Fields:
    """``builtin_interfaces/Duration`` fields (rounded to the nanosecond)."""
    sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
    return {"sec": int(sec), "nanosec": int(nanosec)}


def seconds(value: Any) -> float:
    """A ``Duration`` (rclpy or rosbags message) in seconds."""
    return value.sec + value.nanosec * 1e-9


def stamp_ns(header_value: Any) -> int:
    """The stamp of a ``Header`` in nanoseconds."""
    return int(header_value.stamp.sec) * 1_000_000_000 + int(header_value.stamp.nanosec)


def action_dim(action: Action) -> int:
    """Number of floats of one action on the wire (1 for a discrete action)."""
    return 1 if isinstance(action, int) else len(action)


def flatten_actions(actions: Sequence[Action], dim: int) -> list[float]:
    """Actions as one ``float64[]`` list, ``dim`` values each."""
    flat: list[float] = []
    for action in actions:
        if isinstance(action, int):
            flat.append(float(action))
        else:
            flat.extend(float(v) for v in action)
    if len(flat) != dim * len(actions):
        raise ValueError(f"actions of dimension {dim} expected, got {list(actions)!r}")
    return flat


def split_actions(values: Sequence[float], dim: int) -> list[list[float]]:
    """``float64[]`` of a message cut into per-action lists (validation belongs to the env)."""
    values = [float(v) for v in values]
    if dim < 1:
        if values:
            raise ValueError(f"action_dim must be at least 1, got {dim}")
        return []
    if len(values) % dim:
        raise ValueError(f"{len(values)} action values are not a multiple of action_dim {dim}")
    return [values[i : i + dim] for i in range(0, len(values), dim)]


_ARRAY_TYPECODES = {np.dtype(np.float32): "f", np.dtype(np.float64): "d"}


def fill(message: Any, fields: Fields) -> Any:
    """Set ``fields`` on an rclpy message (nested dicts go into nested messages); returns it.

    A float32/float64 numpy vector goes in as the ``array.array`` rclpy stores it in, made from its
    bytes: rclpy's setter would otherwise build that array element by element (the figures:
    docs/benchmarks.md, ``benchmarks/probe_rclpy.py``).
    """
    for name, value in fields.items():
        if isinstance(value, dict):
            fill(getattr(message, name), value)
        elif isinstance(value, np.ndarray) and value.ndim == 1 and value.dtype in _ARRAY_TYPECODES:
            setattr(message, name, array.array(_ARRAY_TYPECODES[value.dtype], np.ascontiguousarray(value).tobytes()))
        elif isinstance(value, (bytes, bytearray)):  # a uint8[N] field is a numpy array, a uint8[] one an array
            current = getattr(message, name)
            if isinstance(current, np.ndarray):
                value = np.frombuffer(value, dtype=current.dtype).copy()
            elif isinstance(current, array.array):
                value = array.array(current.typecode, value)
            setattr(message, name, value)
        else:
            setattr(message, name, value)
    return message


# -- images ---------------------------------------------------------------------------------------

_ENCODINGS = {1: "mono8", 3: "rgb8"}


def image(array: np.ndarray, stamp: int, frame_id: str) -> Fields:
    """``sensor_msgs/Image`` fields of a ``(C, H, W)`` observation image with values in [0, 1].

    Values are stored as ``round(255 * v)``: exact for the envs' images, which hold multiples of
    1/255. Encoding ``mono8`` (C = 1), ``rgb8`` (C = 3), else ``8UC<C>``.
    """
    if array.ndim != 3:
        raise ValueError(f"observation images are (C, H, W), got shape {array.shape}")
    channels, height, width = array.shape
    data = np.rint(np.asarray(array, np.float32) * 255.0).clip(0, 255).astype(np.uint8).transpose(1, 2, 0)
    return {
        "header": header(stamp, frame_id),
        "height": height,
        "width": width,
        "encoding": _ENCODINGS.get(channels, f"8UC{channels}"),
        "is_bigendian": 0,
        "step": width * channels,
        "data": np.ascontiguousarray(data).tobytes(),
    }


def image_array(message: Any) -> np.ndarray:
    """The ``(C, H, W)`` float32 observation image of a ``sensor_msgs/Image`` (inverse of :func:`image`).

    Raises:
        ValueError: an encoding other than 8-bit channels, or data of the wrong size.
    """
    encoding = str(message.encoding)
    if encoding in ("mono8", "rgb8"):
        channels = 1 if encoding == "mono8" else 3
    elif encoding.startswith("8UC") and encoding[3:].isdigit():
        channels = int(encoding[3:])
    else:
        raise ValueError(f"observation images must be mono8, rgb8 or 8UC<n>, got encoding {encoding!r}")
    height, width = int(message.height), int(message.width)
    data = np.frombuffer(bytes(message.data), dtype=np.uint8)
    if data.size != height * width * channels or int(message.step) != width * channels:
        raise ValueError(f"image data of {data.size} bytes does not fit {height}x{width}x{channels} ({encoding})")
    return np.ascontiguousarray(
        data.reshape(height, width, channels).transpose(2, 0, 1), dtype=np.float32
    ) / np.float32(255.0)


# -- records <-> fields ------------------------------------------------------------------------------


def world_state(snapshot: WorldSnapshot, stamp: int) -> Fields:
    """``wtp_msgs/WorldState`` fields."""
    return {
        "header": header(stamp, snapshot.env),
        "env": snapshot.env,
        "episode": snapshot.episode,
        "task": snapshot.task,
        "step": snapshot.step,
        "state": [float(v) for v in snapshot.state],
        "distance_to_goal": float(snapshot.distance_to_goal),
        "reward": float(snapshot.reward),
        "terminated": bool(snapshot.terminated),
        "truncated": bool(snapshot.truncated),
        "in_distribution": bool(snapshot.in_distribution),
        "collision": bool(snapshot.collision),
        "deviated": bool(snapshot.deviated),
    }


def snapshot(message: Any) -> WorldSnapshot:
    """A :class:`WorldSnapshot` from a ``WorldState`` message."""
    return WorldSnapshot(
        env=str(message.env),
        episode=int(message.episode),
        task=int(message.task),
        step=int(message.step),
        state=tuple(float(v) for v in message.state),
        distance_to_goal=float(message.distance_to_goal),
        reward=float(message.reward),
        terminated=bool(message.terminated),
        truncated=bool(message.truncated),
        in_distribution=bool(message.in_distribution),
        collision=bool(message.collision),
        deviated=bool(message.deviated),
    )


def observation(
    episode: int,
    step: int,
    cameras: Sequence[str],
    vector: np.ndarray | None,
    stamp: int,
    image_digests: bytes = b"",
) -> Fields:
    """``wtp_msgs/Observation`` fields (the images go on their camera topics with the same stamp;
    ``image_digests``: their SHA-256, 32 bytes per camera, when the graph is authenticated)."""
    flat = np.zeros(0, np.float32) if vector is None else np.asarray(vector, np.float32).reshape(-1)
    return {
        "header": header(stamp),
        "episode": episode,
        "step": step,
        "cameras": list(cameras),
        "vector": flat,
        "image_digests": bytes(image_digests),
        **UNSIGNED,
    }


def reactive_action(output: ReactiveOutput, episode: int, step: int, stamp: int) -> Fields:
    """``wtp_msgs/ReactiveAction`` fields."""
    return {
        "header": header(stamp),
        "episode": episode,
        "step": step,
        "action": flatten_actions([output.action], action_dim(output.action)),
        "uncertainty": float(output.uncertainty),
        "refused": 0,
        **UNSIGNED,
    }


def reactive_output(message: Any, decode_actions: Callable[[Any, int], Sequence[Action]], dim: int) -> ReactiveOutput:
    """The :class:`ReactiveOutput` of a ``ReactiveAction`` (inverse of :func:`reactive_action`).

    ``decode_actions`` is the env's (``TaskEnv.decode_actions``): it checks the action space.

    Raises:
        ValueError: not one valid action, or an uncertainty that is not finite and >= 0.
    """
    (action,) = decode_actions(message.action, dim)
    uncertainty = float(message.uncertainty)
    if not (math.isfinite(uncertainty) and uncertainty >= 0.0):
        raise ValueError(f"uncertainty must be finite and >= 0, got {uncertainty}")
    return ReactiveOutput(action, uncertainty)


def meta_decision(record: DecisionRecord, stamp: int, dim: int) -> Fields:
    """``wtp_msgs/MetaDecision`` fields (``dim``: the env's action dimension)."""
    return {
        "header": header(stamp),
        "episode": record.episode,
        "meta_step": record.meta_step,
        "option": record.option,
        "horizon": record.horizon,
        "uncertainty": float(record.uncertainty),
        "distance": float(record.distance),
        "cost": float(record.cost),
        "planning_time": duration(record.planning_time_s),
        "steps_executed": record.steps_executed,
        "nodes_expanded": record.nodes_expanded,
        "plan_status": record.plan_status,
        "actions": flatten_actions(record.actions, dim),
        "action_dim": dim,
        "fallback": bool(record.fallback),
        "fallback_reason": record.fallback_reason,
        "continued": bool(record.continued),
        "interrupted": bool(record.interrupted),
    }


UNKNOWN_TASK = 2**32 - 1
"""``EpisodeSummary.task`` (uint32) of an episode lost before the simulator said its task (record task -1)."""


def episode_summary(record: EpisodeRecord, stamp: int) -> Fields:
    """``wtp_msgs/EpisodeSummary`` fields (a task of -1, not known, becomes :data:`UNKNOWN_TASK`)."""
    return {
        "header": header(stamp),
        "env": record.env,
        "episode": record.episode,
        "task": record.task if record.task >= 0 else UNKNOWN_TASK,
        "seed": int(record.seed),
        "episode_return": float(record.episode_return),
        "steps": record.steps,
        "meta_steps": record.meta_steps,
        "success": bool(record.success),
        "option_counts": [int(c) for c in record.option_counts],
        "fallbacks": record.fallbacks,
        "collisions": int(record.collisions),
        "cancellations": int(record.cancellations),
        "continues": int(record.continues),
        "interruptions": int(record.interruptions),
        "complete": bool(record.complete),
        "invalid_reason": record.invalid_reason,
    }


def plan_request(env: str, state: Sequence[float], horizon: int, model: str = "snapshot", delay: int = 0) -> Fields:
    """``wtp_msgs/srv/Plan_Request`` fields (``model`` and ``delay``: the planner's model of moving obstacles and
    the ticks the agent stands still before the plan starts, ``MetaConfig.planning_delay``)."""
    return {
        "env": env,
        "state": [float(v) for v in state],
        "horizon": int(horizon),
        "model": model,
        "delay": int(delay),
        **UNSIGNED,
    }


def plan_outcome(message: Any, decode_actions: Callable[[Any, int], Sequence[Action]], waited_s: float) -> PlanOutcome:
    """The :class:`PlanOutcome` of a ``Plan`` answer received after ``waited_s`` (inverse of :func:`plan_response`).

    A refused request (empty ``status``) took the round trip as its planning time.

    Raises:
        ValueError: actions outside the env's action space (``decode_actions``: the env's).
    """
    searched = bool(message.status)
    actions = tuple(decode_actions(message.actions, int(message.action_dim))) if message.success else ()
    return PlanOutcome(
        actions=actions,
        planning_time_s=seconds(message.planning_time) if searched else waited_s,
        searched=searched,
        nodes_expanded=int(message.nodes_expanded),
        reaches_goal=bool(message.reaches_goal),
        status=str(message.status),
        message=str(message.message),
        round_trip_s=waited_s,
    )


def plan_response(outcome: PlanOutcome, dim: int) -> Fields:
    """``wtp_msgs/srv/Plan_Response`` fields of a planner's answer (``dim``: the env's action dimension).

    ``success`` is true when a search ran and found an executable plan (at least one action, or
    the start is the goal); a refused request has an empty ``status``.
    """
    success = outcome.searched and (bool(outcome.actions) or outcome.reaches_goal)
    return {
        "success": success,
        "message": outcome.message,
        "status": outcome.status if outcome.searched else "",
        "actions": flatten_actions(outcome.actions, dim),
        "action_dim": dim,
        "nodes_expanded": outcome.nodes_expanded,
        "reaches_goal": bool(outcome.reaches_goal),
        "planning_time": duration(outcome.planning_time_s if outcome.searched else 0.0),
        "refused": 0,
        **UNSIGNED,
    }
