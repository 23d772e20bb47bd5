"""``ros2 bag info`` for our bags: :func:`format_info` prints a :class:`~msg_tools.bag.BagInfo` as
Jazzy's rosbag2 (``rosbag2_py`` ``format_bag_meta_data``, 0.26) does: nanosecond times, topics
without the service-event topics, and the ``Service:`` lines of the services whose events the bag
recorded (``<service>/_service_event`` topics of type ``<pkg>/srv/<Name>_Event``)."""

from __future__ import annotations

import time

from msg_tools.bag.metadata import BagInfo, TopicInfo

__all__ = ["SERVICE_EVENT_SUFFIX", "format_info", "is_service_event_topic"]

_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")
_INDENT = " " * 19
#: What rcl's service introspection appends to a service's name for its event topic.
SERVICE_EVENT_SUFFIX = "/_service_event"
_EVENT_TYPE_SUFFIX = "_Event"


def is_service_event_topic(name: str, type_name: str) -> bool:
    """Whether a topic holds a service's introspection events (rosbag2_cpp's rule)."""
    return (
        len(name) > len(SERVICE_EVENT_SUFFIX)
        and name.endswith(SERVICE_EVENT_SUFFIX)
        and len(type_name) > len(_EVENT_TYPE_SUFFIX)
        and "/srv/" in type_name
        and type_name.endswith(_EVENT_TYPE_SUFFIX)
    )


def _seconds(ns: int) -> tuple[int, str]:
    """(whole seconds, nine-digit nanoseconds) of ``ns``, as rosbag2 prints them."""
    sec = int(ns / 1_000_000_000)  # std::chrono duration_cast truncates towards zero
    return sec, f"{ns - sec * 1_000_000_000:09d}"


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


def _topic_line(topic: TopicInfo) -> str:
    return (
        f"Topic: {topic.name} | Type: {topic.type} | Count: {topic.message_count} | "
        f"Serialization Format: {topic.serialization_format}"
    )


def _service_line(topic: TopicInfo) -> str:
    name = topic.name[: -len(SERVICE_EVENT_SUFFIX)]
    type_name = topic.type[: -len(_EVENT_TYPE_SUFFIX)]
    return (
        f"Service: {name} | Type: {type_name} | Event Count: {topic.message_count} | "
        f"Serialization Format: {topic.serialization_format}"
    )


def format_info(info: BagInfo) -> str:
    """Format ``info`` as ``ros2 bag info`` (Jazzy) prints it, without the final newline ``print``
    adds. Times are local."""
    services = [t for t in info.topics if is_service_event_topic(t.name, t.type)]
    topics = [t for t in info.topics if not is_service_event_topic(t.name, t.type)]
    duration_s, duration_frac = _seconds(info.duration_ns)
    lines = ["", "Files:             " + (("\n" + _INDENT).join(info.files))]
    lines += [
        f"Bag size:          {_format_size(info.bag_size)}",
        f"Storage id:        {info.storage_identifier}",
        f"ROS Distro:        {info.ros_distro or 'unknown'}",
        f"Duration:          {duration_s}.{duration_frac}s",
        f"Start:             {_format_time(info.start_ns)}",
        f"End:               {_format_time(info.start_ns + info.duration_ns)}",
        f"Messages:          {info.message_count - sum(s.message_count for s in services)}",
        "Topic information: " + ("\n" + _INDENT).join(_topic_line(t) for t in topics),
        f"Service:           {len(services)}",
    ]
    service_lines = ("\n" + _INDENT + "  ").join(_service_line(s) for s in services)
    return "\n".join(lines) + "\nService information: " + (service_lines + "\n" if services else "")
