"""The ``wtp_msgs`` interfaces as rosbags types: found, registered, written as bag schemas, built from fields.

Message schemas are ``ros2msg``. The two service parts
(``wtp_msgs/srv/Plan_Request`` and ``Plan_Response``) use ``ros2idl`` schemas in rosbag2's
multi-section format: rosbags' ``.msg`` parser files every ``ros2msg`` type under ``<pkg>/msg/``,
so a ``ros2msg`` schema named ``wtp_msgs/srv/...`` would make ``AnyReader`` fail to open the bag,
while its IDL parser keeps the ``srv`` namespace. Their type names stay the real ROS ones, so
rosbag2 finds their typesupport on playback.

The interface definitions are read at run time, never duplicated: from the ament index of an
installed workspace (``AMENT_PREFIX_PATH``: ``share/ament_index/resource_index/rosidl_interfaces/
wtp_msgs``) when one is present, else from the source tree ``ros_ws/src/wtp_msgs``.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.store import Typestore

INTERFACE_PACKAGE = "wtp_msgs"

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
            "wtp_sim.interface.messages and the interface definition disagree"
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
