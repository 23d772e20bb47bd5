"""Many serialised messages of one shape at once: their values as numpy columns, and back.

A message's *shape* is everything in its XCDR1 bytes that is not a value: the encapsulation header,
the lengths and contents of its strings, the lengths of its sequences. Messages of one shape (a
sensor's JointStates: one frame, one name, one position) have every value at the same offset, so a
chunk of them can be read, or written, with numpy instead of one (de)serialisation per message.
:class:`FixedLayout` learns a shape from one message -- its bytes and its rclpy object -- and
proves what it learnt: the value it reads at each offset of those bytes must be the object's own.

* Reading (:meth:`FixedLayout.matching`, :meth:`FixedLayout.columns`): a message of the template's
  byte length whose structure bytes all equal the template's has the template's shape. CDR
  decoding walks a message by its structure bytes alone, so rclpy would find its values exactly
  where the template's are; padding and bytes after the last field are ignored by every CDR
  reader, so they may differ. Messages that do not match are the caller's to decode exactly.
* Writing (:meth:`FixedLayout.pack`): the template (from :func:`~msg_tools.typesupport.serialize`:
  exact length, zero padding) with the values put in is what ``serialize`` gives for a message of
  that shape with those values.

Plain CDR only (encapsulation 0x0000 big endian, 0x0001 little endian; XCDR2 aligns differently):
another encapsulation is refused with ValueError, and the caller takes the exact path.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_tools.typesupport import ValueField, field_layout

__all__ = ["FixedLayout", "gather_rows"]

_FORMATS = {
    "boolean": "u1",
    "octet": "u1",
    "char": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "i2",
    "uint16": "u2",
    "wchar": "u2",
    "int32": "i4",
    "uint32": "u4",
    "float": "f4",
    "int64": "i8",
    "uint64": "u8",
    "double": "f8",
}
_PLAIN_CDR = (b"\x00\x00", b"\x00\x01")  # encapsulation ids: CDR big endian, CDR little endian
_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def gather_rows(buffer: bytes | bytearray | memoryview, offsets: ArrayLike, length: int) -> NDArray[np.uint8]:
    """The ``length`` bytes at each of ``offsets`` in ``buffer``, as rows of an (M, length) array.

    Consecutive messages at a constant stride (one topic's records in a chunk) are sliced without an
    index array; others are gathered.
    """
    data = np.frombuffer(buffer, dtype=np.uint8)
    starts = np.asarray(offsets, dtype=np.int64)
    if starts.size == 0:
        return np.empty((0, length), dtype=np.uint8)
    if starts.min() < 0 or starts.max() + length > data.size:
        raise ValueError("a message runs past the end of its buffer")
    steps = np.diff(starts)
    if starts.size > 1 and steps[0] >= length and np.all(steps == steps[0]):
        view = np.lib.stride_tricks.as_strided(
            data[starts[0] :], shape=(starts.size, length), strides=(int(steps[0]), 1), writeable=False
        )
        return np.array(view)
    return data[starts[:, None] + np.arange(length)]


def _value_at(msg: object, path: str) -> object:
    """The value at ``path`` (``a.b[2].c``) of an rclpy message."""
    value = msg
    for name, index in _STEP.findall(path):
        value = getattr(value, name) if name else value[int(index)]  # type: ignore[index]
    return value


class FixedLayout:
    """The shape of one message: its bytes as a template, where each value is, which bytes are structure.

    Args:
        msg: the rclpy message.
        data: its serialised bytes (from a bag: possibly with padding garbage and trailing slack).

    Raises:
        ValueError: not plain CDR, or ``data`` is not ``msg`` (a value read at its offset differs).
        TypeError: the message has a field whose layout is not computed here (``wstring``).
    """

    def __init__(self, msg: object, data: bytes) -> None:
        layout = field_layout(msg)
        if data[:2] not in _PLAIN_CDR:
            raise ValueError(f"encapsulation {data[:4].hex()} is not plain CDR")
        if len(data) < layout.size:
            raise ValueError(f"{len(data)} bytes, but the message's layout needs {layout.size}")
        self.length = len(data)
        self.size = layout.size
        order = ">" if data[1] == 0 else "<"
        self.fields: dict[str, ValueField] = {field.path: field for field in layout.values}
        self.dtype = np.dtype(
            {
                "names": list(self.fields),
                "formats": [_format(order, f) for f in layout.values],
                "offsets": [f.offset for f in layout.values],
                "itemsize": self.length,
            }
        )
        self.template = np.frombuffer(data, dtype=np.uint8).copy()
        structure = np.ones(self.length, dtype=bool)
        structure[self.size :] = False
        for begin, end in layout.gaps:
            structure[4 + begin : 4 + end] = False
        for field in layout.values:
            structure[field.offset : field.offset + field.count * self.dtype.fields[field.path][0].itemsize] = False
        self._structure = np.flatnonzero(structure)
        self._expected = self.template[self._structure]
        self._check(msg)

    def _check(self, msg: object) -> None:
        """Every value read from the template bytes is the message object's (bit for bit)."""
        row = self.template.view(self.dtype)[0]
        for path in self.fields:
            expected = np.asarray(_value_at(msg, path), dtype=self.dtype.fields[path][0].base)
            if np.asarray(row[path]).tobytes() != expected.reshape(np.shape(row[path])).tobytes():
                raise ValueError(f"{path}: the bytes hold {row[path]!r}, the message {expected!r}")

    def matching(self, rows: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """Which rows (messages of this byte length, shape (M, length)) have exactly this shape."""
        if rows.shape[1:] != (self.length,):
            raise ValueError(f"rows of {rows.shape[1:]} bytes, this layout has {self.length}")
        return np.all(rows[:, self._structure] == self._expected, axis=1)

    def columns(self, rows: NDArray[np.uint8], paths: Iterable[str]) -> dict[str, NDArray]:
        """The values at ``paths`` of messages of this shape: (M,) per single value, (M, count) per run."""
        records = np.ascontiguousarray(rows).view(self.dtype)[:, 0]
        return {path: np.array(records[path]) for path in paths}

    def pack(self, count: int, values: Mapping[str, ArrayLike]) -> NDArray[np.uint8]:
        """``count`` messages of this shape, shape (count, length): the template with ``values`` put in.

        Each value broadcasts against (count,) (or (count, n) for a run of n); paths not given keep
        the template's value.
        """
        out = np.empty((count, self.length), dtype=np.uint8)
        out[:] = self.template
        records = out.view(self.dtype)[:, 0]
        for path, column in values.items():
            records[path] = column
        return out


def _format(order: str, field: ValueField) -> str:
    code = _FORMATS[field.typename]
    scalar = code if code[1] == "1" else order + code
    return scalar if field.count == 1 else f"({field.count},){scalar}"
