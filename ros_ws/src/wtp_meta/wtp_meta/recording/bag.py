"""Episode recording: one rosbag2 MCAP bag per episode, written with ``rosbags`` (no ROS needed).

A bag is a rosbag2 bag directory (format version 9, storage ``mcap``)::

    <folder>/<env>_episode_<NNNNN>/
        metadata.yaml                       rosbag2 metadata (topics, counts, QoS, type hashes)
        <env>_episode_<NNNNN>.mcap          profile ``ros2``, ``cdr`` messages, zstd chunks

Every topic of the graph's table (:mod:`wtp_sim.topics`) that received at least one message has a
channel, its ``offered_qos_profiles`` (the QoS its publisher offers, from the same table) and a
schema that carries its dependencies, so
``rosbags.highlevel.AnyReader`` decodes the bag without any type registered by hand and without a
ROS installation. Message schemas are ``ros2msg``. The two service parts
(``wtp_msgs/srv/Plan_Request`` and ``Plan_Response``) use ``ros2idl`` schemas in rosbag2's
multi-section format: rosbags' ``.msg`` parser files every ``ros2msg`` type under ``<pkg>/msg/``,
so a ``ros2msg`` schema named ``wtp_msgs/srv/...`` would make ``AnyReader`` fail to open the bag,
while its IDL parser keeps the ``srv`` namespace. Their type names stay the real ROS ones, so
rosbag2 finds their typesupport on playback.

Crash behaviour: a bag is written into ``<folder>/.partial/<name>/`` and renamed to
``<folder>/<name>/`` only when :meth:`EpisodeBag.close` has finished it. A process killed mid-episode
(SIGKILL, power loss aside) leaves at most one unfinished directory under the hidden ``.partial``
folder, which readers (:func:`find_bags`, the replay command) ignore and the next
:class:`EpisodeBag` of the same name removes; every bag already closed stays readable. Leaving
an ``EpisodeBag``'s ``with`` block by an exception (Ctrl-C included) discards the episode in
progress the same way.

The interface definitions are read at run time, never duplicated: from the ament index of an
installed workspace (``AMENT_PREFIX_PATH``: ``share/ament_index/resource_index/rosidl_interfaces/
wtp_msgs``) when one is present, else from the source tree ``ros_ws/src/wtp_msgs``.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.store import Typestore

from wtp_sim import topics

INTERFACE_PACKAGE = "wtp_msgs"


def recorded_qos(qos: topics.Qos) -> Qos:
    """A topic's QoS (from the table) as the rosbags ``Qos`` of ``offered_qos_profiles``."""
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=qos.depth,
        reliability=QosReliability.RELIABLE if qos.reliable else QosReliability.BEST_EFFORT,
        durability=QosDurability.TRANSIENT_LOCAL if qos.transient_local else QosDurability.VOLATILE,
        deadline=QosTime(0, 0),
        lifespan=QosTime(0, 0),
        liveliness=QosLiveliness.SYSTEM_DEFAULT,
        liveliness_lease_duration=QosTime(0, 0),
        avoid_ros_namespace_conventions=False,
    )


STAGING_DIR = ".partial"
"""Hidden sub-folder of a bag folder holding the bags still being written."""

_SEPARATOR = "=" * 80 + "\n"
_IDL_BASE_TYPES = {
    "bool": "boolean",
    "byte": "octet",
    "char": "uint8",
    "float32": "float",
    "float64": "double",
    "int8": "int8",
    "uint8": "uint8",
    "int16": "int16",
    "uint16": "uint16",
    "int32": "int32",
    "uint32": "uint32",
    "int64": "int64",
    "uint64": "uint64",
}


class RecordingError(RuntimeError):
    """A bag that cannot be written (target exists, writer closed, unknown topic, no interfaces)."""


def episode_bag_path(folder: Path, env: str, episode: int) -> Path:
    """The bag directory of one episode: ``<folder>/<env>_episode_<NNNNN>``."""
    if not (isinstance(episode, int) and episode >= 0):
        raise ValueError(f"episode must be a non-negative integer, got {episode!r}")
    return Path(folder) / f"{env}_episode_{episode:05d}"


def is_partial(path: Path) -> bool:
    """Whether ``path`` lies inside a staging folder, i.e. is a bag some writer never finished."""
    return STAGING_DIR in Path(path).parts


def find_bags(folder: Path) -> list[Path]:
    """Finished bag directories at or below ``folder`` (those with ``metadata.yaml``), sorted.

    Hidden directories, the staging folders of unfinished bags among them, are skipped.
    """
    folder = Path(folder)
    if (folder / "metadata.yaml").is_file():
        return [folder]
    found = []
    for root, dirs, files in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        if "metadata.yaml" in files:
            found.append(Path(root))
            dirs[:] = []
    return sorted(found)


def find_partial_bags(folder: Path) -> list[Path]:
    """Unfinished bags (left by a killed writer) in the staging folders at or below ``folder``."""
    return sorted(p for staging in Path(folder).rglob(STAGING_DIR) if staging.is_dir() for p in staging.iterdir())


# -- types --------------------------------------------------------------------------------------


def interface_files() -> dict[str, Path]:
    """``{"wtp_msgs/msg/WorldState": path, "wtp_msgs/srv/Plan": path, ...}`` of the .msg/.srv files.

    Looks in the ament index of ``AMENT_PREFIX_PATH`` first (an installed workspace), then in
    the source tree beside this package.
    """
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if not prefix:
            continue
        marker = Path(prefix, "share", "ament_index", "resource_index", "rosidl_interfaces", INTERFACE_PACKAGE)
        if marker.is_file():
            share = Path(prefix, "share", INTERFACE_PACKAGE)
            entries = [line.strip() for line in marker.read_text().splitlines()]
            files = {
                f"{INTERFACE_PACKAGE}/{Path(e).parent}/{Path(e).stem}": share / e
                for e in entries
                if e.endswith((".msg", ".srv"))
            }
            if files:
                return files
    source = Path(__file__).resolve().parents[3] / INTERFACE_PACKAGE
    files = {
        f"{INTERFACE_PACKAGE}/{p.parent.name}/{p.stem}": p
        for kind in ("msg", "srv")
        for p in sorted((source / kind).glob(f"*.{kind}"))
    }
    if not files:
        raise RecordingError(
            f"cannot find the {INTERFACE_PACKAGE} interface files: neither an ament index entry in "
            f"AMENT_PREFIX_PATH nor {source}/msg exists"
        )
    return files


@functools.cache
def typestore() -> Typestore:
    """The ROS 2 Jazzy typestore with every ``wtp_msgs`` message and service part registered.

    Service ``X`` registers ``wtp_msgs/srv/X_Request`` and ``wtp_msgs/srv/X_Response``. The
    result is cached; treat it as read-only.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name, path in sorted(interface_files().items()):
        text = path.read_text()
        if "/msg/" in name:
            types.update(get_types_from_msg(text, name))
            continue
        parts = re.split(r"^---[ \t]*$", text, maxsplit=1, flags=re.MULTILINE)
        if len(parts) != 2:
            raise RecordingError(f"{path}: a service definition needs one '---' line between request and response")
        for suffix, part in zip(("_Request", "_Response"), parts, strict=True):
            # Parsed under msg/ so relative field types resolve to wtp_msgs/msg/...; then filed under srv/.
            parsed = get_types_from_msg(part, name.replace("/srv/", "/msg/") + suffix)
            types.update(
                {
                    key.replace("/msg/", "/srv/", 1) if key.endswith(suffix) else key: value
                    for key, value in parsed.items()
                }
            )
    store.register(types)
    return store


@functools.cache
def message_definition(msgtype: str) -> tuple[str, str]:
    """``(schema text, RIHS01 hash)`` of ``msgtype`` as written into a bag (module docstring)."""
    store = typestore()
    if "/srv/" not in msgtype:
        return store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype)
    sections, pending, seen = [], [msgtype], set()
    while pending:
        name = pending.pop(0)
        if name in seen:
            continue
        seen.add(name)
        text, dependencies = _idl_struct(store, name)
        sections.append(f"{_SEPARATOR}IDL: {name}\n{text}")
        pending.extend(dependencies)
    return "".join(sections), store.hash_rihs01(msgtype)


def _idl_struct(store: Typestore, msgtype: str) -> tuple[str, list[str]]:
    constants, fields = store.fielddefs[msgtype]
    if constants:
        raise RecordingError(f"IDL schemas with constants are not supported ({msgtype})")
    package, namespace, name = msgtype.split("/")
    dependencies: list[str] = []

    def idl_type(node: Any) -> str:
        kind, spec = node
        if kind == Nodetype.BASE:
            base, bound = spec
            if base == "string":
                return f"string<{bound}>" if bound else "string"
            return _IDL_BASE_TYPES[base]
        if kind == Nodetype.NAME:
            dependencies.append(spec)
            return spec.replace("/", "::")
        raise RecordingError(f"nested arrays are not supported in IDL schemas ({msgtype})")

    lines = []
    for field_name, (kind, spec) in fields:
        if kind == Nodetype.ARRAY:
            lines.append(f"      {idl_type(spec[0])} {field_name}[{spec[1]}];")
        elif kind == Nodetype.SEQUENCE:
            bound = f", {spec[1]}" if spec[1] else ""
            lines.append(f"      sequence<{idl_type(spec[0])}{bound}> {field_name};")
        else:
            lines.append(f"      {idl_type((kind, spec))} {field_name};")
    body = "\n".join(lines)
    text = f"module {package} {{\n  module {namespace} {{\n    struct {name} {{\n{body}\n    }};\n  }};\n}};\n"
    return text, dependencies


# -- writing ------------------------------------------------------------------------------------


class EpisodeBag:
    """A context manager writing one episode into one rosbag2 MCAP bag (see the module docstring).

    Args:
        path: the final bag directory (e.g. from :func:`episode_bag_path`); it must not exist.
        custom_data: string pairs stored in ``metadata.yaml``'s ``custom_data`` (e.g. the clock used).

    Topics must be topics of the graph (:func:`wtp_sim.topics.topic`); a topic's channel is created
    on its first message.
    Timestamps are nanoseconds (the MCAP log and publish time; the recorder decides the clock).
    ``close()`` finishes the bag and moves it to ``path``; it is idempotent. ``discard()`` drops
    the episode. Leaving the ``with`` block normally closes, by an exception discards.
    """

    def __init__(self, path: Path, *, custom_data: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise RecordingError(f"{self.path} exists already; bags are never overwritten")
        self._staging = self.path.parent / STAGING_DIR / self.path.name
        if self._staging.exists():  # left by a writer that was killed
            shutil.rmtree(self._staging)
        self._staging.parent.mkdir(parents=True, exist_ok=True)
        self._writer: Writer | None = Writer(self._staging, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(str(key), str(value))
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.message_counts: Counter[str] = Counter()
        """Messages written so far, per topic."""
        self.closed = False
        """True once the bag is closed or discarded."""

    def write_raw(self, topic: str, cdr: bytes | memoryview, stamp_ns: int) -> None:
        """Write already serialized CDR bytes (e.g. from an rclpy ``raw=True`` subscription)."""
        writer = self._open_writer()
        entry = _entry(topic)
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int) or not 0 <= stamp_ns < 2**63:
            raise ValueError(f"stamp_ns must be a non-negative integer number of nanoseconds, got {stamp_ns!r}")
        connection = self._connections.get(topic)
        if connection is None:
            msgdef, rihs01 = message_definition(entry.msgtype)
            connection = writer.add_connection(
                topic,
                entry.msgtype,
                msgdef=msgdef,
                rihs01=rihs01,
                serialization_format="cdr",
                offered_qos_profiles=[recorded_qos(entry.qos)],
            )
            self._connections[topic] = connection
        writer.write(connection, stamp_ns, bytes(cdr))
        self.message_counts[topic] += 1

    def write_message(self, topic: str, message: Any, stamp_ns: int) -> None:
        """Serialize a rosbags message of the topic's type (from :func:`typestore`) and write it."""
        expected = _entry(topic).msgtype
        actual = getattr(message, "__msgtype__", type(message).__name__)
        if actual != expected:
            raise TypeError(f"{topic} records {expected} messages, got {actual}")
        self.write_raw(topic, typestore().serialize_cdr(message, expected), stamp_ns)

    def write_fields(self, topic: str, fields: dict[str, Any], stamp_ns: int) -> None:
        """Write a message given as the complete field dict of :mod:`wtp_sim.messages`."""
        msgtype = _entry(topic).msgtype
        self.write_raw(topic, typestore().serialize_cdr(rosbags_message(msgtype, fields), msgtype), stamp_ns)

    def close(self) -> None:
        """Finish the bag and move it to its final path (idempotent)."""
        if self.closed:
            return
        self.closed = True
        writer, self._writer = self._writer, None
        assert writer is not None
        try:
            writer.close()
            for mcap_file in self._staging.glob("*.mcap"):
                add_crcs(mcap_file)
            os.rename(self._staging, self.path)
        except BaseException:
            self._remove_staging()
            raise
        self._remove_staging()

    def discard(self) -> None:
        """Drop the episode: nothing appears at the final path (idempotent)."""
        if self.closed:
            return
        self.closed = True
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abort()
        self._remove_staging()

    def _open_writer(self) -> Writer:
        if self._writer is None:
            raise RecordingError(f"bag {self.path} is already closed")
        return self._writer

    def _remove_staging(self) -> None:
        shutil.rmtree(self._staging, ignore_errors=True)
        try:
            self._staging.parent.rmdir()  # only when no other bag is being written beside it
        except OSError:
            pass

    def __enter__(self) -> EpisodeBag:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()


def _entry(topic: str) -> topics.Topic:
    try:
        return topics.topic(topic)
    except (KeyError, ValueError) as exc:
        raise RecordingError(f"topic {topic!r} is not recorded: {exc}") from None


_NUMPY_NAMES = {"byte": "uint8", "char": "uint8"}
"""ROS base types whose numpy dtype has another name (the rest share theirs: float64, uint32, ...)."""


def rosbags_message(msgtype: str, fields: dict[str, Any]) -> Any:
    """A rosbags message of ``msgtype`` from a complete field dict (nested dicts for nested messages).

    Raises:
        RecordingError: a field of the type is missing from ``fields`` or ``fields`` has one too many.
    """
    store = typestore()
    _, definition = store.fielddefs[msgtype]
    names = [name for name, _ in definition]
    if set(fields) != set(names):
        raise RecordingError(
            f"{msgtype} fields {sorted(names)} expected, got {sorted(fields)}: "
            "wtp_sim.messages and the interface definition disagree"
        )
    values = {}
    for name, (kind, spec_value) in definition:
        spec: Any = spec_value  # rosbags' field spec: a union the type checker cannot narrow by `kind`
        value = fields[name]
        if kind == Nodetype.NAME:
            value = rosbags_message(spec, value)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            element_kind, element_spec = spec[0]
            if element_kind == Nodetype.NAME:
                value = [rosbags_message(element_spec, v) for v in value]
            elif element_spec[0] == "string":
                value = [str(v) for v in value]
            elif isinstance(value, (bytes, bytearray)):
                value = np.frombuffer(value, dtype=np.uint8).copy()
            else:
                value = np.asarray(value, dtype=_NUMPY_NAMES.get(element_spec[0], element_spec[0]))
        values[name] = value
    return store.types[msgtype](**values)


def add_crcs(path: Path) -> None:
    """Rewrite the MCAP file at ``path`` with a CRC-32 over every chunk and over the data section.

    rosbags' writer leaves every CRC 0 (no check); the ``mcap`` package's writer computes them.
    The records are copied as they are, in file order, with the same schema and channel ids, the
    profile and library of the header and every metadata record (rosbag2's ``serialized_metadata``),
    so readers see the same bag; replay then verifies the CRCs (:func:`wtp_meta.replay.check.verify_bag`).
    """
    from mcap.reader import make_reader
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    rewritten = path.with_name(f".{path.name}.crc")
    with open(path, "rb") as source, open(rewritten, "wb") as target:
        reader = make_reader(source)
        header, summary = reader.get_header(), reader.get_summary()
        writer = McapWriter(target, compression=CompressionType.ZSTD, enable_crcs=True, enable_data_crcs=True)
        writer.start(profile=header.profile, library=header.library)
        schemas = summary.schemas if summary is not None else {}
        channels = summary.channels if summary is not None else {}
        for schema_id in sorted(schemas):
            schema = schemas[schema_id]
            if writer.register_schema(schema.name, schema.encoding, schema.data) != schema_id:
                raise RecordingError(f"{path}: schema ids are not 1..n; cannot add CRCs")
        for channel_id in sorted(channels):
            channel = channels[channel_id]
            new_id = writer.register_channel(
                channel.topic, channel.message_encoding, channel.schema_id, channel.metadata
            )
            if new_id != channel_id:
                raise RecordingError(f"{path}: channel ids are not 1..n; cannot add CRCs")
        for _, _, message in reader.iter_messages(log_time_order=False):
            writer.add_message(
                message.channel_id, message.log_time, message.data, message.publish_time, message.sequence
            )
        for metadata in reader.iter_metadata():
            writer.add_metadata(metadata.name, dict(metadata.metadata))
        writer.finish()
    os.replace(rewritten, path)
