"""Message type names, classes and ``ros2msg`` definitions without ``rosidl_runtime_py``.

* :func:`normalize_type_name` turns ``pkg/Type`` into ``pkg/msg/Type``.
* :func:`get_message_class` imports the rclpy message class of a type name.
* :func:`message_definition` builds the complete ``ros2msg`` text that rosbag2 embeds in MCAP
  schemas (``rosbag2_cpp::LocalMessageDefinitionSource::get_full_text``): the type's own ``.msg``
  file verbatim, then for every dependency not yet written -- depth-first, the dependencies of one
  type in sorted order, each type once -- ``"\\n"``, a line of 80 ``=``, ``MSG: pkg/Type`` and that
  type's ``.msg`` file verbatim.
* :func:`type_name_of` gives ``pkg/msg/Type`` for a message object or class.
* :func:`serialize` is :func:`rclpy.serialization.serialize_message` cut to the exact CDR length
  (:func:`cdr_layout` walks the message for that length and the padding, :func:`apply_layout`
  cuts and zeroes; a caller that serialises many messages of one layout can walk once).
  rmw_fastrtps (Jazzy) sizes its buffer with Fast CDR's size calculator, which reserves alignment
  padding for empty sequences of 8-byte elements that the serializer never writes; the surplus
  bytes are uninitialised memory and make strict readers (rosbags: "CDR message size mismatch")
  reject the message. :func:`cdr_size` computes the true XCDR1 size from the message's values;
  alignment padding, also uninitialised, is zeroed so that equal messages serialise equally.

Deviation from rosbag2: ``wstring`` counts as a primitive here, where rosbag2 would look for a
``.msg`` called ``wstring`` and fall back to an IDL definition.
"""

from __future__ import annotations

import functools
import importlib
import re
from pathlib import Path
from typing import Any, NamedTuple

from msg_tools.ament import share_directories
from msg_tools.errors import UnknownMessageTypeError

__all__ = [
    "CdrLayout",
    "FieldLayout",
    "ValueField",
    "apply_layout",
    "cdr_layout",
    "cdr_size",
    "field_layout",
    "find_definition_file",
    "get_message_class",
    "message_definition",
    "normalize_type_name",
    "serialize",
    "type_name_of",
]

DELIMITER = "=" * 80 + "\n"
"""The line rosbag2 writes between the definitions of a complete ``ros2msg`` text."""

_NAME = r"[A-Za-z][A-Za-z0-9_]*"
_TYPE_RE = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")
# rosbag2's MSG_FIELD_TYPE_REGEX; std::regex's ``^`` only matches at the start of the text.
_FIELD_TYPE_RE = re.compile(r"(?:\A|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    {"bool", "byte", "char", "float32", "float64", "string", "wstring"}
    | {f"{sign}int{bits}" for sign in ("", "u") for bits in (8, 16, 32, 64)}
)
_MAX_DEPTH = 50


def _split(type_name: str) -> tuple[str, str, str]:
    """Split ``pkg/Type`` or ``pkg/ns/Type`` into (package, namespace, name)."""
    match = _TYPE_RE.match(type_name.strip()) if isinstance(type_name, str) else None
    if match is None:
        raise UnknownMessageTypeError(
            f"invalid message type name {type_name!r}: expected 'package/msg/Type' or 'package/Type'"
        )
    package, namespace, name = match.groups()
    return package, namespace or "msg", name


def normalize_type_name(name: str) -> str:
    """Return the full ``pkg/msg/Type`` form of ``name`` (``pkg/Type`` gains ``/msg/``).

    Raises:
        UnknownMessageTypeError: ``name`` is not of the form ``pkg/Type`` or ``pkg/ns/Type``.
    """
    package, namespace, type_ = _split(name)
    return f"{package}/{namespace}/{type_}"


@functools.lru_cache(maxsize=512)
def get_message_class(type_name: str) -> type:
    """Import and return the rclpy message class for ``type_name`` (``pkg/msg/Type`` or ``pkg/Type``).

    Raises:
        UnknownMessageTypeError: the name is malformed, the Python package is not installed, or it
            has no such message.
    """
    package, namespace, name = _split(type_name)
    full = f"{package}/{namespace}/{name}"
    module_name = f"{package}.{namespace}"
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise UnknownMessageTypeError(
            f"cannot import message type {full!r}: Python module {module_name!r} is not available "
            f"({exc}); is the interface package installed and the ROS environment sourced?"
        ) from None
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(cls, "get_fields_and_field_types"):
        raise UnknownMessageTypeError(f"module {module_name!r} has no message type {name!r} ({full!r})")
    return cls


def type_name_of(msg_or_class: object) -> str:
    """Return ``pkg/msg/Type`` for an rclpy message instance or class.

    Raises:
        TypeError: the argument is neither an rclpy message nor a message class.
    """
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split(".")
    if not hasattr(cls, "get_fields_and_field_types") or len(parts) < 2:
        raise TypeError(f"{cls.__module__}.{cls.__qualname__} is not an rclpy message type")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


@functools.lru_cache(maxsize=1024)
def find_definition_file(type_name: str) -> Path:
    """Return the path of the ``.msg`` file that defines ``type_name``.

    Looks in the ament index (when ``AMENT_PREFIX_PATH`` is set), then ``<prefix>/share/<pkg>``
    for ``sys.prefix`` and for the ancestors of the installed Python package.

    Raises:
        UnknownMessageTypeError: no such file was found.
    """
    package, namespace, name = _split(type_name)
    roots = share_directories(package)
    for root in roots:
        candidate = root / namespace / f"{name}.msg"
        if candidate.is_file():
            return candidate
    looked = ", ".join(str(r / namespace) for r in roots[:4])
    raise UnknownMessageTypeError(f"no .msg definition for {package}/{namespace}/{name} (looked in {looked})")


def _read_definition(type_name: str) -> str:
    return find_definition_file(type_name).read_text(encoding="utf-8")


def _dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text as rosbag2 names them, sorted, unique."""
    found: set[str] = set()
    for match in _FIELD_TYPE_RE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(found)


@functools.lru_cache(maxsize=512)
def message_definition(type_name: str) -> str:
    """Return the complete ``ros2msg`` definition of ``type_name`` exactly as rosbag2 writes it.

    Raises:
        UnknownMessageTypeError: the type or one of its field types has no ``.msg`` file.
    """
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth > _MAX_DEPTH:
            raise UnknownMessageTypeError(f"definition of {type_name!r} nests deeper than {_MAX_DEPTH}")
        text = _read_definition(name)
        result = text
        for dep in _dependencies(text, _split(name)[0]):
            if dep not in seen:
                seen.add(dep)
                result += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth + 1)
        return result

    return append(type_name, 0)


_BASIC_SIZES = {
    "boolean": 1,
    "octet": 1,
    "char": 1,
    "int8": 1,
    "uint8": 1,
    "int16": 2,
    "uint16": 2,
    "wchar": 2,
    "int32": 4,
    "uint32": 4,
    "float": 4,
    "int64": 8,
    "uint64": 8,
    "double": 8,
}


class _UnsupportedTypeError(Exception):
    """Internal: a field type whose CDR size is not computed here (wstring, long double)."""


class ValueField(NamedTuple):
    """One basic value (or fixed run of basic values) of a serialised message.

    ``path``: where it is in the message (``header.stamp.sec``, ``position``, ``markers[2].points[1].x``);
    ``offset``: its first byte in the serialised bytes (the 4-byte encapsulation header included);
    ``typename``: the rosidl basic type (``double``, ``int32``, ...); ``count``: elements (1 for a
    single value; the length of a basic-type sequence or array).
    """

    path: str
    offset: int
    typename: str
    count: int


class _Layout:
    """Walks a message's XCDR1 layout: end offset, the alignment gaps and (if asked) the values on the way."""

    def __init__(self, record_values: bool = False) -> None:
        self.offset = 0
        self.gaps: list[tuple[int, int]] = []
        self.values: list[ValueField] | None = [] if record_values else None

    def align(self, size: int) -> None:
        aligned = -(-self.offset // size) * size
        if aligned != self.offset:
            self.gaps.append((self.offset, aligned))
            self.offset = aligned

    def basic(self, typename: str, count: int = 1, path: str | None = None) -> None:
        """``count`` values of a basic type; recorded as a value under ``path`` (None: structure)."""
        size = _BASIC_SIZES.get(typename)
        if size is None:
            raise _UnsupportedTypeError(typename)
        self.align(size)
        if self.values is not None and path is not None and count:
            self.values.append(ValueField(path, 4 + self.offset, typename, count))
        self.offset += count * size

    def value(self, value: object, slot: object, path: str) -> None:
        from rosidl_parser import definition as d

        if isinstance(slot, d.BasicType):
            self.basic(slot.typename, 1, path)
        elif isinstance(slot, d.AbstractString):
            self.align(4)
            self.offset += 4 + len(str(value).encode("utf-8")) + 1
        elif isinstance(slot, d.NamespacedType):
            self.message(value, path + ".")
        elif isinstance(slot, d.AbstractNestedType):
            self.nested(value, slot, path)
        else:
            raise _UnsupportedTypeError(type(slot).__name__)

    def nested(self, items: Any, slot: Any, path: str) -> None:
        from rosidl_parser import definition as d

        if isinstance(slot, d.AbstractSequence):
            self.basic("uint32")  # the length: structure, not a value
        if not len(items):
            return  # an empty sequence adds no element alignment
        if isinstance(slot.value_type, d.BasicType):
            self.basic(slot.value_type.typename, len(items), path)
            return
        for index, item in enumerate(items):
            self.value(item, slot.value_type, f"{path}[{index}]")

    def message(self, msg: Any, prefix: str = "") -> None:
        fields = msg.get_fields_and_field_types()
        if not fields:
            self.offset += 1  # rosidl gives empty structures one uint8 member
        for name, slot in zip(fields, msg.SLOT_TYPES, strict=True):
            self.value(getattr(msg, name), slot, prefix + name)


class CdrLayout(NamedTuple):
    """Where a message's CDR bytes end and where their alignment padding is.

    ``size``: bytes including the 4-byte encapsulation header; ``gaps``: (begin, end) of each
    padding run, as offsets after that header (CDR aligns relative to it).
    """

    size: int
    gaps: tuple[tuple[int, int], ...]


def cdr_layout(msg: object) -> CdrLayout:
    """The exact XCDR1 layout of ``msg`` from its values (fields walked in Python).

    Raises:
        TypeError: ``msg`` has a field type whose size is not computed here (``wstring``).
    """
    layout = _Layout()
    try:
        layout.message(msg)
    except _UnsupportedTypeError as exc:
        raise TypeError(f"cannot compute the CDR size of a {type_name_of(msg)} field of type {exc}") from None
    return CdrLayout(4 + layout.offset, tuple(layout.gaps))


class FieldLayout(NamedTuple):
    """:class:`CdrLayout` and, in layout order, every basic value of the message (:class:`ValueField`).

    The bytes that are neither padding (``gaps``) nor values are the message's structure: the
    encapsulation header, string lengths and contents, sequence lengths.
    """

    size: int
    gaps: tuple[tuple[int, int], ...]
    values: tuple[ValueField, ...]


def field_layout(msg: object) -> FieldLayout:
    """The exact XCDR1 layout of ``msg`` with the place of each of its basic values.

    Raises:
        TypeError: ``msg`` has a field type whose size is not computed here (``wstring``).
    """
    layout = _Layout(record_values=True)
    try:
        layout.message(msg)
    except _UnsupportedTypeError as exc:
        raise TypeError(f"cannot compute the CDR layout of a {type_name_of(msg)} field of type {exc}") from None
    assert layout.values is not None
    return FieldLayout(4 + layout.offset, tuple(layout.gaps), tuple(layout.values))


def apply_layout(data: bytes, layout: CdrLayout) -> bytes:
    """rclpy's serialised ``data`` cut to ``layout.size``, its padding zeroed (deterministic bytes)."""
    out = bytearray(data[: layout.size])
    for begin, end in layout.gaps:
        out[4 + begin : 4 + end] = bytes(end - begin)
    return bytes(out)


def cdr_size(msg: object) -> int:
    """Exact CDR (XCDR1) size of ``msg`` in bytes, including the 4-byte encapsulation header.

    Raises:
        TypeError: ``msg`` has a field type whose size is not computed here (``wstring``).
    """
    return cdr_layout(msg).size


def serialize(msg: object) -> bytes:
    """Serialise ``msg`` with rclpy, deterministically and at its exact CDR length.

    rclpy's bytes are cut to :func:`cdr_size` and their alignment padding (uninitialised memory)
    is zeroed, so equal messages give equal bytes. They are returned unchanged if the message is
    not little-endian plain CDR, if its layout cannot be computed, or if it exceeds rclpy's bytes.
    """
    from rclpy.serialization import serialize_message

    data = serialize_message(msg)
    if data[:2] != b"\x00\x01":
        return data
    try:
        layout = cdr_layout(msg)
    except TypeError:
        return data
    if layout.size > len(data):
        return data
    return apply_layout(data, layout)
