"""Print rclpy messages the way ``ros2 topic echo`` does, without ``rosidl_runtime_py``.

:func:`message_to_yaml` and :func:`message_to_csv_row` follow ``rosidl_runtime_py.convert``
(``message_to_yaml``/``message_to_csv``) as ``ros2 topic echo`` calls them, including its default
``--truncate-length`` of 128. ``ros2 topic echo`` prints ``---`` after each YAML message; that line
is left to the caller. Like ``ros2 topic echo --field``, a selected field that is not a message is
printed as ``str(value)``.
"""

from __future__ import annotations

import array
import sys
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import yaml

from msg_tools.errors import FieldPathError
from msg_tools.typesupport import type_name_of

__all__ = [
    "DEFAULT_STYLE",
    "DEFAULT_TRUNCATE_LENGTH",
    "EchoStyle",
    "format_message",
    "get_field",
    "is_message",
    "message_to_csv_row",
    "message_to_ordereddict",
    "message_to_yaml",
]

DEFAULT_TRUNCATE_LENGTH = 128
"""``ros2 topic echo``'s default ``--truncate-length``; pass ``None`` for ``--full-length``."""


class _EchoDumper(yaml.Dumper):
    """yaml.Dumper that keeps OrderedDict field order (ros2cli's representer, not global here)."""


def _represent_ordereddict(dumper: yaml.Dumper, data: OrderedDict[str, Any]) -> yaml.Node:
    items = [(dumper.represent_data(k), dumper.represent_data(v)) for k, v in data.items()]
    return yaml.nodes.MappingNode("tag:yaml.org,2002:map", items)


_EchoDumper.add_representer(OrderedDict, _represent_ordereddict)


def is_message(value: object) -> bool:
    """True for an rclpy message instance."""
    return not isinstance(value, type) and hasattr(value, "get_fields_and_field_types")


def _describe(value: object) -> str:
    return type_name_of(value) if is_message(value) else f"a {type(value).__name__}, not a message"


def get_field(msg: Any, path: str) -> Any:
    """Return the field of ``msg`` at the dotted ``path`` (``'header.stamp.sec'``).

    Raises:
        FieldPathError: the path is empty or a component is not a field.
    """
    parts = [part for part in str(path).split(".") if part]
    if not parts:
        raise FieldPathError(f"invalid field path {path!r}")
    value = msg
    for depth, name in enumerate(parts):
        fields = value.get_fields_and_field_types() if is_message(value) else {}
        if name not in fields:
            where = ".".join(parts[:depth]) or "the message"
            known = f"; its fields: {', '.join(fields)}" if fields else ""
            raise FieldPathError(
                f"invalid field {'.'.join(parts)!r}: {where} ({_describe(value)}) has no field {name!r}{known}"
            )
        value = getattr(value, name)
    return value


def _abbreviate(value: Any, field_type: Any) -> str:
    """``<sequence type: double, length: 3>`` and friends, as ``--no-arr`` prints them."""
    from rosidl_parser import definition as d

    inner = field_type.value_type
    if isinstance(inner, d.BasicType):
        name = inner.typename
    elif isinstance(inner, d.AbstractString):
        name = "string"
    elif isinstance(inner, d.AbstractWString):
        name = "wstring"
    elif isinstance(inner, d.NamespacedType):
        name = "/".join(inner.namespaced_name())
    else:
        name = "unknown"
    if isinstance(field_type, d.Array):
        return f"<array type: {name}[{field_type.size}]>"
    if isinstance(field_type, d.BoundedSequence):
        return f"<sequence type: {name}[{field_type.maximum_size}], length: {len(value)}>"
    if isinstance(field_type, d.UnboundedSequence):
        return f"<sequence type: {name}, length: {len(value)}>"
    return "unknown"


def _is_sequence(value: Any) -> bool:
    import numpy

    return isinstance(value, (list, tuple, array.array, numpy.ndarray))


def _convert(value: Any, field_type: Any, truncate: int | None, no_arr: bool, no_str: bool) -> Any:
    """One field value as plain Python data (rosidl_runtime_py ``_convert_value``)."""
    import numpy

    if isinstance(value, bytes):
        text = "".join(chr(c) for c in value[:truncate])
        return text + "..." if truncate is not None and len(value) > truncate else text
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        return value[:truncate] + "..." if truncate is not None and len(value) > truncate else value
    if _is_sequence(value):
        if no_arr and field_type is not None:
            return _abbreviate(value, field_type)
        kind = tuple if isinstance(value, tuple) else list
        items = [_convert(v, None, truncate, no_arr, no_str) for v in value[:truncate]]
        if truncate is not None and len(value) > truncate:
            items.append("...")
        return kind(items)
    if isinstance(value, numpy.number):
        return value.item()
    if isinstance(value, (bool, float, int)):
        return value
    return message_to_ordereddict(value, truncate_length=truncate, no_arr=no_arr, no_str=no_str)


def message_to_ordereddict(
    msg: Any, *, truncate_length: int | None = None, no_arr: bool = False, no_str: bool = False
) -> OrderedDict[str, Any]:
    """The fields of ``msg`` in definition order, converted to plain Python values."""
    out: OrderedDict[str, Any] = OrderedDict()
    for name, field_type in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES, strict=True):
        out[name] = _convert(getattr(msg, name), field_type, truncate_length, no_arr, no_str)
    return out


def message_to_yaml(
    msg: Any,
    field: str | None = None,
    *,
    truncate_length: int | None = DEFAULT_TRUNCATE_LENGTH,
    no_arr: bool = False,
    no_str: bool = False,
    flow_style: bool = False,
) -> str:
    """``ros2 topic echo`` YAML of ``msg`` (or of its ``field``), ending in a newline, no ``---``.

    Raises:
        FieldPathError: ``field`` does not name a field.
    """
    value = msg if field is None else get_field(msg, field)
    if not is_message(value):
        return f"{value}\n"
    data = message_to_ordereddict(value, truncate_length=truncate_length, no_arr=no_arr, no_str=no_str)
    return yaml.dump(data, Dumper=_EchoDumper, allow_unicode=True, width=sys.maxsize, default_flow_style=flow_style)


def _csv_value(value: Any, field_type: Any, truncate: int | None, no_arr: bool, no_str: bool) -> str:
    import numpy

    if _is_sequence(value):
        if no_arr and field_type is not None:
            return _abbreviate(value, field_type)
        parts = []
        for i, item in enumerate(value):
            if truncate is not None and i >= truncate:
                parts.append("...")
                break
            parts.append(_csv_value(item, None, truncate, no_arr, no_str))
        return ",".join(parts)
    if isinstance(value, (bool, bytes, float, int, str, numpy.number)):
        if no_str and isinstance(value, str):
            value = f"<string length: <{len(value)}>>"
        elif isinstance(value, (bytes, str)) and truncate is not None and len(value) > truncate:
            value = value[:truncate] + (b"..." if isinstance(value, bytes) else "...")
        return str(value)
    return _message_csv(value, truncate, no_arr, no_str)


def _message_csv(msg: Any, truncate: int | None, no_arr: bool, no_str: bool) -> str:
    fields = msg.get_fields_and_field_types()
    return ",".join(
        _csv_value(getattr(msg, name), field_type, truncate, no_arr, no_str)
        for name, field_type in zip(fields, msg.SLOT_TYPES, strict=True)
    )


def message_to_csv_row(
    msg: Any,
    field: str | None = None,
    *,
    truncate_length: int | None = DEFAULT_TRUNCATE_LENGTH,
    no_arr: bool = False,
    no_str: bool = False,
) -> str:
    """``ros2 topic echo --csv`` line of ``msg`` (or of its ``field``), without a newline.

    Raises:
        FieldPathError: ``field`` does not name a field.
    """
    value = msg if field is None else get_field(msg, field)
    if not is_message(value):
        return str(value)
    return _message_csv(value, truncate_length, no_arr, no_str)


@dataclass(frozen=True)
class EchoStyle:
    """How ``ros2 topic echo`` prints: its ``--field``, ``--csv``, ``--truncate-length`` (None:
    ``--full-length``), ``--no-arr``, ``--no-str`` and ``--flow-style`` options."""

    field: str | None = None
    csv: bool = False
    truncate_length: int | None = DEFAULT_TRUNCATE_LENGTH
    no_arr: bool = False
    no_str: bool = False
    flow_style: bool = False


DEFAULT_STYLE = EchoStyle()
"""``ros2 topic echo`` with no options."""


def format_message(msg: Any, style: EchoStyle = DEFAULT_STYLE) -> str:
    """What ``ros2 topic echo`` prints for one message: YAML and ``---``, or one CSV line.

    Raises:
        FieldPathError: ``style.field`` does not name a field.
    """
    options = {"truncate_length": style.truncate_length, "no_arr": style.no_arr, "no_str": style.no_str}
    if style.csv:
        return message_to_csv_row(msg, style.field, **options)
    return message_to_yaml(msg, style.field, flow_style=style.flow_style, **options) + "---"
