"""Configuration dataclasses as the one source of defaults and help texts.

Every setting of the project is a field of a frozen dataclass with a default and a docstring
right below it (the attribute-docstring convention). This module derives the two other faces
of such a dataclass from it, so that no default or help text is written twice:

* command-line options (:func:`add_arguments` / :func:`from_arguments`): ``--field-name``
  with the field's type, default and docstring as help;
* ROS 2 node parameters (:func:`declare_parameters`): one parameter per field, declared on
  the node with the field's default (duck-typed: no ROS import here).

Supported field types: ``bool``, ``int``, ``float``, ``str``, ``Path``, ``tuple[int, ...]``,
``tuple[float, ...]``, and ``X | None`` of those (on the command line only: ROS parameters
have no None, so node configs avoid optional fields).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import textwrap
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NoReturn


class Parser(argparse.ArgumentParser):
    """argparse with the project's one-line errors: ``error: ...`` on stderr, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


@functools.cache
def field_docs(cls: Any) -> dict[str, str]:
    """``{field: docstring}`` of a dataclass, read from the attribute docstrings in its source."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not (isinstance(klass, type) and dataclasses.is_dataclass(klass)):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0]
        assert isinstance(body, ast.ClassDef)
        statements = body.body
        for current, following in zip(statements, statements[1:], strict=False):
            if (
                isinstance(current, ast.AnnAssign)
                and isinstance(current.target, ast.Name)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)
            ):
                docs[current.target.id] = " ".join(following.value.value.split())
    return docs


def _field_type(cls: type, field: dataclasses.Field) -> tuple[type, bool, type | None]:
    """``(base type, optional, tuple element type)`` of a field's annotation."""
    hint = typing.get_type_hints(cls)[field.name]
    optional = False
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        assert len(rest) == 1, f"{cls.__name__}.{field.name}: only 'X | None' unions are supported"
        hint, optional = rest[0], True
    if typing.get_origin(hint) is tuple:
        element = typing.get_args(hint)[0]
        return tuple, optional, element
    assert hint in (bool, int, float, str, Path), f"{cls.__name__}.{field.name}: unsupported type {hint!r}"
    return hint, optional, None


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return dataclasses.MISSING


def _parse_tuple(element: type, name: str):
    def parse(text: str) -> tuple:
        try:
            return tuple(element(v) for v in text.split(",") if v.strip())
        except ValueError:
            kind = "integers" if element is int else "numbers"
            raise argparse.ArgumentTypeError(f"{name} must be comma-separated {kind}, got {text!r}") from None

    return parse


def _parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def add_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    *,
    exclude: Iterable[str] = (),
    defaults: Mapping[str, Any] | None = None,
    help_overrides: Mapping[str, str] | None = None,
) -> None:
    """Add ``--field-name`` for every field of dataclass ``cls`` (help = the field's docstring).

    Args:
        exclude: fields that get no option (set by the caller).
        defaults: replacement defaults for some fields (e.g. a command's own choice).
        help_overrides: replacement help texts.
    """
    docs = field_docs(cls)
    skip = set(exclude)
    for field in dataclasses.fields(cls):
        if field.name in skip or not field.init:
            continue
        kind, optional, element = _field_type(cls, field)
        default = (defaults or {}).get(field.name, _default(field))
        flag = "--" + field.name.replace("_", "-")
        text = (help_overrides or {}).get(field.name, docs.get(field.name, ""))
        shown = "" if default is dataclasses.MISSING else f" (default: {_show(default)})"
        help_text = (text + shown).replace("%", "%%")
        if kind is tuple:
            assert element is not None
            parser.add_argument(flag, type=_parse_tuple(element, flag), default=default, help=help_text, action=_Given)
        elif kind is bool:
            parser.add_argument(
                flag, type=_parse_bool, default=default, metavar="{true,false}", help=help_text, action=_Given
            )
        else:
            parser.add_argument(flag, type=kind, default=default, help=help_text, action=_Given)
        del optional  # None defaults pass through argparse unchanged


_GIVEN = "_options_given"
"""The namespace attribute holding the options of :func:`add_arguments` given on the command line."""


class _Given(argparse.Action):
    """Stores the option's value, as argparse's ``store``, and notes that it was given."""

    def __call__(self, parser: Any, namespace: argparse.Namespace, values: Any, option_string: Any = None) -> None:
        setattr(namespace, self.dest, values)
        setattr(namespace, _GIVEN, getattr(namespace, _GIVEN, frozenset()) | {self.dest})


def given(namespace: argparse.Namespace) -> frozenset[str]:
    """The fields whose options of :func:`add_arguments` were on the command line (even at their default)."""
    return frozenset(getattr(namespace, _GIVEN, frozenset()))


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return "none" if value is None else str(value)


def from_arguments(cls: Any, namespace: argparse.Namespace, **fixed: Any) -> Any:
    """Build ``cls`` from the parsed options of :func:`add_arguments` (``fixed`` wins)."""
    values = {
        f.name: getattr(namespace, f.name) for f in dataclasses.fields(cls) if f.init and hasattr(namespace, f.name)
    }
    values.update(fixed)
    return cls(**values)


def parameter_value(value: Any) -> Any:
    """A field value as a ROS parameter value (tuples become lists, Paths strings)."""
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, Path):
        return str(value)
    return value


def declare_parameters(node: Any, cls: Any, descriptor: type, *, defaults: Mapping[str, Any] | None = None) -> Any:
    """Declare one parameter per field of ``cls`` on an rclpy ``node`` and build ``cls`` from their values.

    Args:
        node: the rclpy node.
        cls: the node's config dataclass.
        descriptor: ``rcl_interfaces.msg.ParameterDescriptor`` (passed in: this module imports no ROS).
        defaults: replacement defaults for some fields.

    The parameter's default is the field's (or ``defaults``); its description is the field's
    docstring; typing is dynamic, so integers are accepted where a float is declared
    (``-p alpha:=1``). Every parameter is read-only: a node reads its parameters once, when it is
    made, so a later ``set_parameters`` (``ros2 param set``) is refused with rclpy's reason
    instead of being accepted and ignored. Raises ``ValueError`` naming the parameter for a value of the wrong type,
    and the dataclass's own ``ValueError`` for a value out of range.
    """
    docs = field_docs(cls)
    values: dict[str, Any] = {}
    for field in dataclasses.fields(cls):
        if not field.init:
            continue
        kind, optional, element = _field_type(cls, field)
        assert not optional, f"{cls.__name__}.{field.name}: node parameters cannot be None"
        default = (defaults or {}).get(field.name, _default(field))
        assert default is not dataclasses.MISSING, f"{cls.__name__}.{field.name} needs a default"
        described = descriptor(description=docs.get(field.name, ""), dynamic_typing=True, read_only=True)
        value = node.declare_parameter(field.name, parameter_value(default), described).value
        values[field.name] = _coerce(kind, element, value, field.name)
    return cls(**values)


def _coerce(kind: type, element: type | None, value: Any, name: str) -> Any:
    try:
        if kind is tuple:
            assert element is not None
            return tuple(element(v) for v in value)
        if kind is bool:
            if not isinstance(value, bool):
                raise TypeError
            return value
        if kind is Path:
            return Path(value)
        if kind is int and isinstance(value, float) and not value.is_integer():
            raise TypeError
        return kind(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name} must be {kind.__name__}, got {value!r}") from None
