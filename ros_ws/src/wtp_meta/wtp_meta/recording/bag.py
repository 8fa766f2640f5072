"""Episode recording: one rosbag2 MCAP bag per episode, written with ``rosbags`` (no ROS needed).

A bag is a rosbag2 bag directory (format version 9, storage ``mcap``)::

    <folder>/<env>_episode_<NNNNN>/
        metadata.yaml                       rosbag2 metadata (topics, counts, QoS, type hashes)
        <env>_episode_<NNNNN>.mcap          profile ``ros2``, ``cdr`` messages, zstd chunks

Every topic of the graph's table (:mod:`wtp_sim.interface.topics`) that received at least one message has a
channel, its ``offered_qos_profiles`` (the QoS its publisher offers, from the same table) and a
schema that carries its dependencies (:mod:`wtp_meta.recording.interfaces`), so
``rosbags.highlevel.AnyReader`` decodes the bag without any type registered by hand and without a
ROS installation.

Crash behaviour: a bag is written into ``<folder>/.partial/<name>/`` and renamed to
``<folder>/<name>/`` only when :meth:`EpisodeBag.close` has finished it. A process killed mid-episode
(SIGKILL, power loss aside) leaves at most one unfinished directory under the hidden ``.partial``
folder, which readers (:func:`find_bags`, the replay command) ignore and the next
:class:`EpisodeBag` of the same name removes; every bag already closed stays readable. Leaving
an ``EpisodeBag``'s ``with`` block by an exception (Ctrl-C included) discards the episode in
progress the same way.
"""

from __future__ import annotations

import os
import shutil
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

from wtp_meta.recording.interfaces import RecordingError, message_definition, rosbags_message, typestore
from wtp_sim.interface import topics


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


# -- writing ------------------------------------------------------------------------------------


class EpisodeBag:
    """A context manager writing one episode into one rosbag2 MCAP bag (see the module docstring).

    Args:
        path: the final bag directory (e.g. from :func:`episode_bag_path`); it must not exist.
        custom_data: string pairs stored in ``metadata.yaml``'s ``custom_data`` (e.g. the clock used).

    Topics must be topics of the graph (:func:`wtp_sim.interface.topics.topic`); a topic's channel is created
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
        """Write a message given as the complete field dict of :mod:`wtp_sim.interface.messages`."""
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
