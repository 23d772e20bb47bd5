"""What a bag holds (:class:`BagInfo`, :class:`TopicInfo`) and rosbag2's ``metadata.yaml``, both ways.

Reading (:func:`read_metadata`) uses :func:`yaml.safe_load` only; any version rosbag2 wrote is
accepted (``offered_qos_profiles`` is a YAML string before version 9, a list from 9 on), with
storage ``mcap`` and no bag-level compression. Writing (:func:`metadata_document`) gives version 9,
as rosbag2 in ROS 2 Jazzy writes it, with QoS enums by name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from msg_tools.bag.records import lenient_type
from msg_tools.errors import BagError, BagMetadataError, yaml_error_text

__all__ = [
    "METADATA_VERSION",
    "BagInfo",
    "Metadata",
    "MetadataTopic",
    "TopicInfo",
    "metadata_document",
    "qos_list",
    "read_metadata",
]

METADATA_VERSION = 9
"""The ``metadata.yaml`` version :class:`~msg_tools.bag.BagWriter` writes (rosbag2 in ROS 2 Jazzy)."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag, as ``ros2 bag info`` lists it."""

    name: str
    type: str
    serialization_format: str
    message_count: int
    offered_qos_profiles: str


@dataclass(frozen=True)
class BagInfo:
    """What a bag holds.

    ``start_ns``/``end_ns`` are the log times of the first and last message (both 0 for a bag
    without messages), ``duration_ns`` is their difference, as rosbag2 records it. ``files`` are
    relative to ``path`` (for a bare ``.mcap``: its file name). ``problems`` lists what was found
    wrong while opening (also issued as :class:`~msg_tools.errors.BagWarning`); ``damage`` those of
    them that lose data: a data section found truncated or corrupt by the scan that stood in for a
    missing index (with an intact index, damage shows only when the messages are read).
    """

    path: Path
    storage_identifier: str
    files: tuple[str, ...]
    topics: tuple[TopicInfo, ...]
    message_count: int
    start_ns: int
    end_ns: int
    duration_ns: int
    bag_size: int = 0
    ros_distro: str = ""
    problems: tuple[str, ...] = ()
    damage: tuple[str, ...] = ()

    def topic(self, name: str) -> TopicInfo:
        """Return the topic called ``name``; raises :class:`KeyError` if there is none."""
        for topic in self.topics:
            if topic.name == name:
                return topic
        raise KeyError(name)


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


@dataclass
class MetadataTopic:
    """One entry of ``topics_with_message_count``."""

    name: str
    type: str
    serialization_format: str
    qos: str
    count: int


@dataclass
class Metadata:
    """The fields of ``metadata.yaml`` the reader checks the data files against."""

    version: int
    files: list[str]
    topics: list[MetadataTopic]
    message_count: int
    start: int
    duration: int
    ros_distro: str


def _qos_text(value: Any) -> str:
    """offered_qos_profiles as a YAML string (v9 stores a list, earlier versions a string)."""
    if value is None or value == []:
        return ""
    if isinstance(value, str):
        return value
    return yaml.safe_dump(value, sort_keys=False, default_flow_style=False).rstrip("\n")


def read_metadata(path: Path) -> Metadata:
    """Parse ``metadata.yaml`` (safe_load only).

    Raises:
        BagMetadataError: unreadable, not YAML, not rosbag2 metadata, or unsupported.
    """
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise BagMetadataError(f"{path}: cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        raise BagMetadataError(f"{path}: invalid YAML: {yaml_error_text(exc)}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"), dict):
        raise BagMetadataError(f"{path}: not rosbag2 metadata (no 'rosbag2_bagfile_information' mapping)")
    info = doc["rosbag2_bagfile_information"]
    try:
        return _metadata_from(info, path)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise BagMetadataError(f"{path}: invalid or missing field: {exc!r}") from None


def _metadata_from(info: dict[str, Any], path: Path) -> Metadata:
    storage = info["storage_identifier"]
    if storage != "mcap":
        raise BagMetadataError(f"{path}: storage {storage!r} is not supported (only 'mcap')")
    mode = str(info.get("compression_mode") or "").lower()
    if mode not in ("", "none"):
        raise BagMetadataError(f"{path}: compression_mode {mode!r} is not supported")
    files = [str(f) for f in info["relative_file_paths"]]
    topics = []
    for entry in info.get("topics_with_message_count") or []:
        meta = entry["topic_metadata"]
        topics.append(
            MetadataTopic(
                name=str(meta["name"]),
                type=lenient_type(str(meta["type"])),
                serialization_format=str(meta.get("serialization_format", "cdr")),
                qos=_qos_text(meta.get("offered_qos_profiles")),
                count=int(entry["message_count"]),
            )
        )
    return Metadata(
        version=int(info["version"]),
        files=files,
        topics=topics,
        message_count=int(info["message_count"]),
        start=int(info["starting_time"]["nanoseconds_since_epoch"]),
        duration=int(info["duration"]["nanoseconds"]),
        ros_distro=str(info.get("ros_distro") or ""),
    )


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------

_QOS_ENUMS = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": (
        "system_default",
        "automatic",
        "manual_by_node",
        "manual_by_topic",
        "unknown",
        "best_available",
    ),
}


_QOS_KEYS = (
    "history",
    "depth",
    "reliability",
    "durability",
    "deadline",
    "lifespan",
    "liveliness",
    "liveliness_lease_duration",
    "avoid_ros_namespace_conventions",
)


def qos_list(text: str, topic: str) -> list[Any]:
    """offered_qos_profiles YAML text as the list metadata.yaml v9 stores (enums as names).

    Raises:
        BagError: the text is not a YAML list of complete QoS mappings.
    """
    try:
        profiles = yaml.safe_load(text) if text.strip() else []
    except yaml.YAMLError as exc:
        raise BagError(f"offered_qos_profiles of {topic!r} is not valid YAML: {yaml_error_text(exc)}") from None
    if profiles is None:
        return []
    if not isinstance(profiles, list) or not all(isinstance(p, dict) for p in profiles):
        raise BagError(f"offered_qos_profiles of {topic!r} must be a YAML list of QoS mappings")
    out = []
    for profile in profiles:
        if missing := [key for key in _QOS_KEYS if key not in profile]:
            raise BagError(f"offered_qos_profiles of {topic!r} lacks {missing} (rosbag2 needs them)")
        converted = dict(profile)
        for key, names in _QOS_ENUMS.items():
            value = converted.get(key)
            if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(names):
                converted[key] = names[value]
        out.append(converted)
    return out


def metadata_document(
    file_name: str, topics: list[TopicInfo], start_ns: int, end_ns: int, ros_distro: str
) -> dict[str, Any]:
    """The ``metadata.yaml`` content (version 9) of a one-file bag holding ``topics``."""
    duration = end_ns - start_ns
    total = sum(t.message_count for t in topics)
    entries = [
        {
            "topic_metadata": {
                "name": t.name,
                "type": t.type,
                "serialization_format": t.serialization_format,
                "offered_qos_profiles": qos_list(t.offered_qos_profiles, t.name),
                "type_description_hash": "",
            },
            "message_count": t.message_count,
        }
        for t in topics
    ]
    return {
        "rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start_ns},
            "message_count": total,
            "topics_with_message_count": entries,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [file_name],
            "files": [
                {
                    "path": file_name,
                    "starting_time": {"nanoseconds_since_epoch": start_ns},
                    "duration": {"nanoseconds": duration},
                    "message_count": total,
                }
            ],
            "custom_data": None,
            "ros_distro": ros_distro,
        }
    }
