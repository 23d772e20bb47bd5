"""A few fields of a serialised message read straight from its CDR bytes, proven against rclpy.

A node that takes its inputs raw (``take_message(msg_type, raw=True)``, or a ``raw=True``
subscription) and uses only a few fields need not build a message object per message: reading
``header.stamp`` and ``position[0]`` / ``velocity[0]`` of a sensor_msgs/JointState, or
``header.stamp`` and ``point.x`` / ``point.y`` of a geometry_msgs/PointStamped, costs about a tenth
of ``rclpy.serialization.deserialize_message``. :class:`CdrFields` reads them by walking the
message's XCDR1 layout (plain CDR, little endian, as rmw_fastrtps sends it; alignment relative to
the end of the 4-byte encapsulation header): the header's frame_id and JointState's names are
skipped by their lengths, so any frame, any names and extra elements are read in place. Anything
else -- another encapsulation (big endian, XCDR2), lengths that run past the end, more bytes left
over than padding -- goes to the exact path: ``deserialize_message`` and the same fields from the
message object; bytes rclpy cannot deserialise either raise :class:`~msg_tools.errors.MessageDecodeError`.

The layout walk is proven, not trusted: the first message of every byte length (up to 64 lengths)
and every ``verify_every``-th message are read both ways; on a difference a warning says so and the
exact path serves every message from then on. (The walk checks lengths, not string contents: a
frame_id that is not UTF-8, which rclpy refuses, is skipped like any other.)
"""

from __future__ import annotations

import math
import struct
import warnings
from collections.abc import Callable

from geometry_msgs.msg import PointStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from msg_tools.errors import MessageDecodeError

__all__ = [
    "CdrFields",
    "joint_state_exact",
    "joint_state_fast",
    "joint_state_fields",
    "point_stamped_exact",
    "point_stamped_fast",
    "point_stamped_fields",
]

Values = tuple[int, float | None, float | None]
"""(stamp ns, first value or None, second value or None) -- see each reader."""

_HEAD = struct.Struct("<iII")  # header.stamp.sec, header.stamp.nanosec, frame_id length (with its NUL)
_U32 = struct.Struct("<I")
_F64 = struct.Struct("<d")
_XY = struct.Struct("<dd")
_MAX_SLACK = 16  # bytes after the last field: alignment (rclpy's serialize_message leaves up to 8), wire padding (to 4)
_PLAIN_CDR_LE = b"\x00\x01"


def _frame_end(data: bytes, size: int) -> tuple[int, int] | None:
    """(stamp ns, offset after header.frame_id) of a std_msgs/Header at the start, or None."""
    if size < 16 or data[:2] != _PLAIN_CDR_LE:
        return None
    sec, nanosec, length = _HEAD.unpack_from(data, 4)
    end = 16 + length
    if length == 0 or end > size or sec < 0:
        return None
    return sec * 1_000_000_000 + nanosec, end


def joint_state_fast(data: bytes) -> Values | None:
    """(stamp ns, position[0] or None, velocity[0] or None) from JointState CDR; None: use the exact path."""
    size = len(data)
    head = _frame_end(data, size)
    if head is None:
        return None
    stamp_ns, pos = head
    pos += -pos & 3
    if pos + 4 > size:
        return None
    (names,) = _U32.unpack_from(data, pos)
    pos += 4
    if names > size:
        return None
    for _ in range(names):
        if pos + 4 > size:
            return None
        (length,) = _U32.unpack_from(data, pos)
        pos += 4 + length
        if length == 0 or pos > size:
            return None
        pos += -pos & 3
    firsts: list[float | None] = []
    for _sequence in range(3):  # position, velocity, effort
        if pos + 4 > size:
            return None
        (count,) = _U32.unpack_from(data, pos)
        pos += 4
        if count:
            pos += -(pos - 4) & 7
            end = pos + 8 * count
            if end > size:
                return None
            firsts.append(_F64.unpack_from(data, pos)[0])
            pos = end + (-end & 3)
        else:
            firsts.append(None)
    if size - pos >= _MAX_SLACK:
        return None
    return stamp_ns, firsts[0], firsts[1]


def joint_state_exact(data: bytes) -> Values:
    msg = _deserialize(data, JointState)
    stamp = msg.header.stamp
    position = float(msg.position[0]) if len(msg.position) else None
    velocity = float(msg.velocity[0]) if len(msg.velocity) else None
    return stamp.sec * 1_000_000_000 + stamp.nanosec, position, velocity


def point_stamped_fast(data: bytes) -> Values | None:
    """(stamp ns, point.x, point.y) from PointStamped CDR; None: use the exact path."""
    size = len(data)
    head = _frame_end(data, size)
    if head is None:
        return None
    stamp_ns, pos = head
    pos += -(pos - 4) & 7
    end = pos + 24
    if end > size or size - end >= _MAX_SLACK:
        return None
    x, y = _XY.unpack_from(data, pos)
    return stamp_ns, x, y


def point_stamped_exact(data: bytes) -> Values:
    msg = _deserialize(data, PointStamped)
    stamp = msg.header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec, float(msg.point.x), float(msg.point.y)


def _deserialize(data: bytes, msg_type: type) -> object:
    try:
        return deserialize_message(data, msg_type)
    except Exception as exc:  # rclpy raises a bare RuntimeError (or worse) on bytes it cannot read
        name = f"{msg_type.__module__.split('.')[0]}/{msg_type.__name__}"
        raise MessageDecodeError(f"{len(data)} bytes that are no {name}: {exc}") from None


def _same(a: Values, b: Values) -> bool:
    return all(
        x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(a, b, strict=True)
    )


class CdrFields:
    """The fields one message type's readers give, fast when proven so, exact otherwise."""

    def __init__(
        self,
        name: str,
        fast: Callable[[bytes], Values | None],
        exact: Callable[[bytes], Values],
        verify_every: int = 4096,
    ) -> None:
        self.name = name
        self._fast, self._exact = fast, exact
        self._verify_every = verify_every
        self._lengths_seen: set[int] = set()
        self._count = 0
        self.exact_only = False
        self.exact_reads = 0  # messages the fast path could not read (counted; served exactly)

    def read(self, data: bytes) -> Values:
        """The fields of one message's CDR bytes.

        Raises:
            MessageDecodeError: the bytes are no message of this type.
        """
        if self.exact_only:
            return self._exact(data)
        values = self._fast(data)
        if values is None:
            self.exact_reads += 1
            return self._exact(data)
        self._count += 1
        size = len(data)
        if size in self._lengths_seen and self._count % self._verify_every:
            return values
        exact = self._exact(data)
        if not _same(values, exact):
            self.exact_only = True
            warnings.warn(
                f"{self.name}: the CDR layout walk read {values}, rclpy {exact}; using rclpy from here on",
                RuntimeWarning,
                stacklevel=2,
            )
            return exact
        if len(self._lengths_seen) < 64:
            self._lengths_seen.add(size)
        return values


def joint_state_fields(verify_every: int = 4096) -> CdrFields:
    """A reader of (stamp ns, position[0] or None, velocity[0] or None) from sensor_msgs/JointState bytes."""
    return CdrFields("sensor_msgs/msg/JointState", joint_state_fast, joint_state_exact, verify_every)


def point_stamped_fields(verify_every: int = 4096) -> CdrFields:
    """A reader of (stamp ns, point.x, point.y) from geometry_msgs/PointStamped bytes."""
    return CdrFields("geometry_msgs/msg/PointStamped", point_stamped_fast, point_stamped_exact, verify_every)
