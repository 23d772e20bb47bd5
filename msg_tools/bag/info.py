"""``ros2 bag info`` for our bags: :func:`format_info` prints a :class:`~msg_tools.bag.BagInfo` as
rosbag2's ``format_bag_meta_data`` does."""

from __future__ import annotations

import time

from msg_tools.bag.metadata import BagInfo

__all__ = ["format_info"]

_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")
_INDENT = " " * 19


def _seconds(ns: int) -> tuple[int, str]:
    """(whole seconds, '.mmm') of ``ns``, truncated to milliseconds as rosbag2 does."""
    ms = ns // 1_000_000
    return ms // 1000, f"{ms % 1000:03d}"


def _format_time(ns: int) -> str:
    sec, frac = _seconds(ns)
    t = time.localtime(sec)
    return (
        f"{_MONTHS[t.tm_mon - 1]} {t.tm_mday:2d} {t.tm_year} "
        f"{t.tm_hour:02d}:{t.tm_min:02d}:{t.tm_sec:02d}.{frac} ({sec}.{frac})"
    )


def _format_size(size: int) -> str:
    value, unit = float(size), 0
    units = ("B", "KiB", "MiB", "GiB", "TiB")
    while value >= 1024 and unit < 4:
        value /= 1024
        unit += 1
    return f"{value:.{0 if unit == 0 else 1}f} {units[unit]}"


def format_info(info: BagInfo) -> str:
    """Format ``info`` as ``ros2 bag info`` (rosbag2 ``format_bag_meta_data``) prints it.

    Times are local, truncated to milliseconds. Deviation: rosbag2 prints the millisecond
    fraction without zero padding (1.051 s as ``1.51``); here it is always three digits.
    """
    duration_s, duration_frac = _seconds(info.duration_ns)
    lines = ["", "Files:             " + (("\n" + _INDENT).join(info.files))]
    lines += [
        f"Bag size:          {_format_size(info.bag_size)}",
        f"Storage id:        {info.storage_identifier}",
        f"ROS Distro:        {info.ros_distro or 'unknown'}",
        f"Duration:          {duration_s}.{duration_frac}s",
        f"Start:             {_format_time(info.start_ns)}",
        f"End:               {_format_time(info.start_ns + info.duration_ns)}",
        f"Messages:          {info.message_count}",
    ]
    topics = [
        f"Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | Serialization Format: {t.serialization_format}"
        for t in info.topics
    ]
    lines.append("Topic information: " + ("\n" + _INDENT).join(topics))
    return "\n".join(lines) + "\n"
