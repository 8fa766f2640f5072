"""The graph's trust boundary: authenticated messages and requests with a per-run key (no ROS import).

DDS Security (SROS2) does not work with the installed wheels (docs/ros.md), so the graph protects
itself at the application layer. Every message and request that can change an episode (reset,
step, observation and its camera images, reactive action, plan request and response) carries

- ``sequence``: the sender's sequence number, strictly increasing and close to the sender's clock
  in nanoseconds (``max(last + 1, time_ns())``), so a respawned sender goes on above its old
  numbers; a response carries the sequence of the request it answers;
- ``mac``: HMAC-SHA256, with the run's key, of the message type's name and the message's
  canonical encoding without ``mac`` (:func:`canonical`: every other field, ``sequence``
  included). Not its CDR bytes: rclpy's serializer leaves alignment padding uninitialised, so the
  same message serialises to different bytes (measured: 12 of 164 bytes of a ResetSim answer).

A receiver (:meth:`Authenticator.check`) refuses a message whose MAC is wrong (``forged``), whose
sequence is not above the last one it accepted on that stream (``replayed``), or whose sequence
is further than :data:`FRESHNESS_NS` from its own clock (``stale``: a capture replayed to a
receiver that restarted and forgot its last sequence). Refusals are counted per reason and the
message is ignored; the counts travel to the arbiter in authenticated answers and end in the
run's summary.

The key is 32 random bytes that bringup writes, as 64 hex digits, to a file only its user can
read (mode 0600, in a private temporary folder) and names in the environment variable
:data:`KEY_FILE_ENV`, which its children inherit. It never appears in a parameter, a command
line, a topic or a log. A node started by hand reads the file named by that variable; without
the variable the node runs unauthenticated (it says so once at start-up) and accepts anything.
"""

from __future__ import annotations

import array
import hashlib
import hmac
import os
import secrets
import stat
import struct
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

KEY_FILE_ENV = "WTP_GRAPH_KEY_FILE"
"""Environment variable naming the file that holds the run's key."""

KEY_BYTES = 32
MAC_BYTES = 32

FRESHNESS_NS = 60 * 1_000_000_000
"""How far a message's sequence may be from the receiver's clock (senders and receivers share a
machine, or NTP-synchronised clocks)."""

REASONS = ("forged", "replayed", "stale")
"""Why a message is refused: a wrong MAC; a sequence not above the stream's last; a sequence far from now."""

_DOMAIN = b"wtp-graph-mac-v1\0"


class KeyFileError(ValueError):
    """The key file is missing, readable by others, or does not hold a key."""


def create_key_file(folder: str | os.PathLike) -> Path:
    """Write a fresh random key to ``folder/graph.key`` (mode 0600, never overwriting); its path."""
    path = Path(folder) / "graph.key"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as handle:
        handle.write(secrets.token_hex(KEY_BYTES) + "\n")
    return path


def read_key_file(path: str | os.PathLike) -> bytes:
    """The key in ``path``: 64 hex digits, in a regular file of this user that no one else may read.

    Raises:
        KeyFileError: naming what is wrong and how to make a valid file.
    """
    path = Path(path)
    make = (
        f"make one with: python -c 'import secrets; print(secrets.token_hex({KEY_BYTES}))' > {path}; chmod 600 {path}"
    )
    try:
        info = path.stat()
    except OSError as exc:
        raise KeyFileError(f"graph key file {path} ({KEY_FILE_ENV}) cannot be read: {exc.strerror}; {make}") from None
    if not stat.S_ISREG(info.st_mode):
        raise KeyFileError(f"graph key file {path} ({KEY_FILE_ENV}) is not a regular file")
    if info.st_mode & 0o077 or info.st_uid != os.geteuid():
        raise KeyFileError(
            f"graph key file {path} ({KEY_FILE_ENV}) must belong to this user and be readable by no one else "
            f"(mode {stat.S_IMODE(info.st_mode):04o}, want 0600): chmod 600 {path}"
        )
    text = path.read_text(errors="replace").strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"graph key file {path} ({KEY_FILE_ENV}) must hold {2 * KEY_BYTES} hex digits; {make}")
    return key


def key_from_environment(environ: Any = None) -> bytes | None:
    """The key of the file named by :data:`KEY_FILE_ENV`, or None when the variable is unset or empty."""
    name = (os.environ if environ is None else environ).get(KEY_FILE_ENV, "")
    return read_key_file(name) if name else None


def canonical(msg: Any, skip: str = "") -> bytes:
    """A message's fields (but ``skip``) as bytes that only their values decide.

    A message is anything with ``get_fields_and_field_types()`` (rclpy's generated classes);
    fields go in declaration order, each value tagged with its kind and length, so no two messages
    of a type share an encoding.
    """
    parts: list[bytes] = []
    _encode_fields(msg, skip, parts)
    return b"".join(parts)


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}
_DOUBLE = struct.Struct("<d").pack
_LENGTH = struct.Struct("<Q").pack


def _field_names(kind: type) -> tuple[str, ...]:
    names = _FIELD_NAMES.get(kind)
    if names is None:
        names = _FIELD_NAMES[kind] = tuple(kind.get_fields_and_field_types())  # type: ignore[attr-defined]
    return names


def _encode_fields(msg: Any, skip: str, parts: list[bytes]) -> None:
    for name in _field_names(type(msg)):
        if name != skip:
            _encode(getattr(msg, name), parts)


def _encode(value: Any, parts: list[bytes]) -> None:
    kind = type(value)
    if kind is float:
        parts.append(b"f" + _DOUBLE(value))
    elif kind is bool:
        parts.append(b"?1" if value else b"?0")
    elif kind is int:
        parts.append(b"i" + value.to_bytes(16, "little", signed=True))
    elif kind is str:
        data = value.encode()
        parts.append(b"s" + _LENGTH(len(data)) + data)
    elif kind is array.array:
        data = value.tobytes()
        parts.append(b"a" + value.typecode.encode() + _LENGTH(len(data)) + data)
    elif kind is np.ndarray:
        data = np.ascontiguousarray(value).tobytes()
        parts.append(b"n" + value.dtype.str.encode() + _LENGTH(len(data)) + data)
    elif kind is bytes or kind is bytearray:
        parts.append(b"b" + _LENGTH(len(value)) + bytes(value))
    elif kind is list or kind is tuple:
        parts.append(b"l" + _LENGTH(len(value)))
        for item in value:
            _encode(item, parts)
    elif hasattr(kind, "get_fields_and_field_types"):
        parts.append(b"m")
        _encode_fields(value, "", parts)
    else:  # rclpy's fields hold exactly these types
        raise TypeError(f"cannot encode a {kind.__name__} field for authentication")


class Authenticator:
    """Signs what a node sends and checks what it receives (module docstring).

    With ``key=None`` nothing is signed and everything is accepted. ``clock`` gives nanoseconds.
    """

    def __init__(self, key: bytes | None, clock: Callable[[], int] = time.time_ns) -> None:
        self.key = key
        self._clock = clock
        self._sent = 0
        self._accepted: dict[str, int] = {}  # stream -> the last sequence accepted on it
        self.refused: Counter[str] = Counter()
        """Refused messages by reason (:data:`REASONS`)."""

    @property
    def enabled(self) -> bool:
        return self.key is not None

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())

    def next_sequence(self) -> int:
        self._sent = max(self._sent + 1, self._clock())
        return self._sent

    @staticmethod
    def digest(msg: Any) -> bytes:
        """SHA-256 of a message's canonical encoding (how an Observation vouches for its camera images)."""
        return hashlib.sha256(canonical(msg)).digest()

    def _mac(self, msg: Any) -> bytes:
        assert self.key is not None
        name = f"{type(msg).__module__}.{type(msg).__qualname__}".encode()
        return hmac.new(self.key, _DOMAIN + name + b"\0" + canonical(msg, skip="mac"), hashlib.sha256).digest()

    def sign(self, msg: Any, sequence: int | None = None) -> Any:
        """Set ``msg.sequence`` (the next one, or ``sequence`` for a response) and ``msg.mac``; returns ``msg``."""
        if self.key is None:
            return msg
        msg.sequence = self.next_sequence() if sequence is None else int(sequence)
        msg.mac = _as_mac(self._mac(msg))
        return msg

    def check(self, msg: Any, stream: str | None, answers: int | None = None) -> str:
        """``""`` if ``msg`` is authentic and new on ``stream``, else the reason it is refused (counted).

        ``stream`` names what the sequence must increase on (one per topic or service a node
        receives); a response is checked with ``stream=None`` and ``answers``, the sequence of the
        request it must answer.
        """
        if self.key is None:
            return ""
        reason = ""
        if not hmac.compare_digest(bytes(msg.mac), self._mac(msg)):
            reason = "forged"
        elif answers is not None:
            reason = "" if int(msg.sequence) == answers else "replayed"
        else:
            sequence = int(msg.sequence)
            if abs(sequence - self._clock()) > FRESHNESS_NS:
                reason = "stale"
            elif stream is not None and sequence <= self._accepted.get(stream, -1):
                reason = "replayed"
            elif stream is not None:
                self._accepted[stream] = sequence
        if reason:
            self.refused[reason] += 1
        return reason

    def summary(self) -> str:
        """``"none"`` or ``"3 forged, 1 replayed"``."""
        return ", ".join(f"{self.refused[r]} {r}" for r in REASONS if self.refused[r]) or "none"


def _as_mac(raw: bytes) -> np.ndarray:
    return np.frombuffer(raw, dtype=np.uint8).copy()


def node_authenticator(logger: Any) -> Authenticator:
    """A ROS node's :class:`Authenticator`, with the key of the file named by :data:`KEY_FILE_ENV`.

    Without the variable it warns once (through ``logger``) that the node is unauthenticated.

    Raises:
        KeyFileError: the variable names a file that is missing, readable by others or not a key.
    """
    key = key_from_environment()
    if key is None:
        logger.warning(f"{KEY_FILE_ENV} is not set: this node signs nothing and accepts any message (docs/ros.md)")
    return Authenticator(key)
