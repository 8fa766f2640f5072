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
  same message can serialise to different bytes (docs/ros.md, "Trust boundary").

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
import operator
import os
import secrets
import stat
import struct
import sys
import time
import types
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

_DOMAIN = b"wtp-graph-mac-v2\0"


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

    A message is anything with ``get_fields_and_field_types()``: rclpy's generated classes (the
    basic types may also be spelled as in a ``.msg`` file: ``float64``, ``string[]``). The layout
    is the message type's, compiled on its first message: first one little-endian ``struct`` of
    the fixed-size fields of the whole tree of nested messages in declaration order, followed by
    the byte length of every variable-size field; then those fields' bytes in order (strings as
    UTF-8, numeric arrays as their little-endian values, sequences of strings or messages item by
    item, each item with its length). So no two messages of one type share an encoding; the
    type's name is not in it (the MAC adds it).

    Raises:
        TypeError: a field whose declared type or value cannot be encoded.
    """
    return _encoder(type(msg), skip, msg).encode(msg)


def _encoder(kind: type, skip: str, msg: Any) -> _Encoder:
    """The compiled encoder of ``kind`` less the field ``skip`` (``msg``, one of its messages, shows
    the classes of its nested messages)."""
    encoder = _ENCODERS.get((kind, skip))
    if encoder is None:
        encoder = _ENCODERS[kind, skip] = _Encoder(kind, skip, msg)
    return encoder


_NUMBERS = {
    "boolean": "?",
    "bool": "?",
    "float": "f",
    "float32": "f",
    "double": "d",
    "float64": "d",
    "int8": "b",
    "uint8": "B",
    "int16": "h",
    "uint16": "H",
    "int32": "i",
    "uint32": "I",
    "int64": "q",
    "uint64": "Q",
}
"""Fixed-size field types (rclpy's spelling and the ``.msg`` one) and their ``struct`` codes."""

_LENGTH = struct.Struct("<Q").pack
_LITTLE_ENDIAN = sys.byteorder == "little"

_Encode = Callable[[Any], bytes]


def _cannot(value: Any, kind: str) -> TypeError:
    return TypeError(f"cannot encode a {type(value).__name__} field ({kind}) for authentication")


def _element_type(field_type: str) -> str | None:
    """``T`` of a sequence or array type (``sequence<T>``, ``sequence<T, N>``, ``T[N]``, ``T[]``, ``T[<=N]``)."""
    if field_type.startswith("sequence<") and field_type.endswith(">"):
        return field_type[len("sequence<") : -1].split(",")[0].strip()
    if field_type.endswith("]") and "[" in field_type:
        return field_type[: field_type.index("[")]
    return None


def _is_text(field_type: str) -> bool:
    return field_type.split("<=")[0] in ("string", "wstring")


def _numbers(code: str) -> _Encode:
    """Encodes a numeric array (rclpy holds a sequence in an ``array.array``, a fixed array in numpy)."""
    dtype = np.dtype("<" + code)

    def encode(value: Any) -> bytes:
        kind = type(value)
        if kind is array.array and value.typecode == code and _LITTLE_ENDIAN:
            return value.tobytes()
        if kind is array.array or kind is np.ndarray or kind is list or kind is tuple:
            return np.asarray(value).astype(dtype, copy=False).tobytes()
        raise _cannot(value, f"{code} array")

    return encode


def _listed(value: Any, element_type: str) -> Any:
    if type(value) is not list and type(value) is not tuple:
        raise _cannot(value, f"{element_type} sequence")
    return value


def _items(element_type: str) -> _Encode:
    """Encodes a sequence or array of booleans, strings or messages (a list in rclpy), item by item."""
    if _NUMBERS.get(element_type) == "?":
        return lambda value: struct.pack(f"<{len(_listed(value, element_type))}?", *value)
    if _is_text(element_type):
        return lambda value: b"".join(
            _LENGTH(len(data)) + data for data in map(str.encode, _listed(value, element_type))
        )
    if "/" not in element_type:
        raise TypeError(f"cannot encode a field of type sequence<{element_type}> for authentication")
    name = element_type.rsplit("/", 1)[1]

    def encode(value: Any) -> bytes:
        parts: list[bytes] = []
        for item in _listed(value, element_type):
            if type(item).__name__ != name:
                raise _cannot(item, element_type)
            data = _encoder(type(item), "", item).encode(item)
            parts += (_LENGTH(len(data)), data)
        return b"".join(parts)

    return encode


def _getter(get: Callable[..., Any], keys: list[Any]) -> Callable[[Any], tuple]:
    """``operator.attrgetter``/``itemgetter`` of ``keys`` that always gives a tuple."""
    if len(keys) == 1:
        one = get(keys[0])
        return lambda source: (one(source),)
    return get(*keys) if keys else lambda source: ()


class _Encoder:
    """The canonical encoding of one message type (:func:`canonical`), compiled from its field types.

    One ``attrgetter`` of dotted paths reads every leaf of the tree of nested messages (through
    rclpy's slots where the class has them, not its property getters); one ``struct`` packs the
    fixed-size leaves and the lengths of the variable-size ones.
    """

    def __init__(self, kind: type, skip: str, msg: Any) -> None:
        self.name = kind.__name__
        self.label = _DOMAIN + f"{kind.__module__}.{kind.__qualname__}".encode() + b"\0"
        """What a MAC covers before the encoding: the domain and the type's full name."""
        paths: list[str] = []
        fixed: list[tuple[int, str]] = []  # (leaf, struct code)
        variable: list[tuple[int, _Encode]] = []  # (leaf, its encoder)
        self._leaves(kind, skip, msg, "", paths, fixed, variable)
        if not paths:
            raise TypeError(f"cannot encode {self.name}: it has no fields")
        self._get = _getter(operator.attrgetter, paths)
        self._fixed = _getter(operator.itemgetter, [leaf for leaf, _ in fixed])
        self._variable = _getter(operator.itemgetter, [leaf for leaf, _ in variable])
        self._encoders = [encode for _, encode in variable]
        self._head = struct.Struct("<" + "".join(code for _, code in fixed) + "Q" * len(variable))

    def _leaves(
        self,
        kind: type,
        skip: str,
        msg: Any,
        prefix: str,
        paths: list[str],
        fixed: list[tuple[int, str]],
        variable: list[tuple[int, _Encode]],
    ) -> None:
        for name, field_type in kind.get_fields_and_field_types().items():  # type: ignore[attr-defined]
            if name == skip:
                continue
            slot = isinstance(getattr(kind, f"_{name}", None), types.MemberDescriptorType)
            path = prefix + (f"_{name}" if slot else name)
            element = _element_type(field_type)
            if element is None and "/" in field_type:  # a nested message: its leaves in its place
                nested = getattr(msg, name)
                self._leaves(type(nested), "", nested, path + ".", paths, fixed, variable)
                continue
            if element is None and field_type in _NUMBERS:
                fixed.append((len(paths), _NUMBERS[field_type]))
            elif element is None and (_is_text(field_type) or field_type == "char"):
                variable.append((len(paths), str.encode))
            elif element is not None and _NUMBERS.get(element, "?") != "?":
                variable.append((len(paths), _numbers(_NUMBERS[element])))
            elif element is not None:
                variable.append((len(paths), _items(element)))
            else:
                raise TypeError(f"cannot encode a field of type {field_type} for authentication")
            paths.append(path)

    def encode(self, msg: Any) -> bytes:
        values = self._get(msg)
        try:
            data = list(map(operator.call, self._encoders, self._variable(values)))
            head = self._head.pack(*self._fixed(values), *map(len, data))
        except (TypeError, struct.error) as exc:  # a value of the wrong kind or out of range for its field
            raise TypeError(f"cannot encode a {self.name} for authentication: {exc}") from None
        return head + b"".join(data)


_ENCODERS: dict[tuple[type, str], _Encoder] = {}


class Authenticator:
    """Signs what a node sends and checks what it receives (module docstring).

    With ``key=None`` nothing is signed and everything is accepted. ``clock`` gives nanoseconds.
    """

    def __init__(self, key: bytes | None, clock: Callable[[], int] = time.time_ns) -> None:
        self.key = key
        self._keyed = None if key is None else hmac.new(key, digestmod=hashlib.sha256)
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
        assert self._keyed is not None
        encoder = _encoder(type(msg), "mac", msg)
        mac = self._keyed.copy()  # the keyed HMAC state, not set up again from the key per message
        mac.update(encoder.label + encoder.encode(msg))
        return mac.digest()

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
