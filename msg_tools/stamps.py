"""ROS time stamps (``builtin_interfaces/msg/Time``) <-> integer nanoseconds, the unit of every time here."""

from __future__ import annotations

from builtin_interfaces.msg import Time

__all__ = ["ns_to_stamp", "stamp_to_ns"]

_NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return stamp.sec * _NS_PER_S + stamp.nanosec


def ns_to_stamp(stamp_ns: int) -> Time:
    """Integer nanoseconds (>= 0) -> builtin_interfaces/Time."""
    sec, nanosec = divmod(int(stamp_ns), _NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)
