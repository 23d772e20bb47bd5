"""``msg_tools echo BAG``: print a bag's messages the way ``ros2 topic echo`` prints live ones.

Each message is decoded and printed as YAML followed by a ``---`` line, or with ``csv`` as one
comma-separated line (:mod:`msg_tools.yaml_echo`). When more than one topic is printed, each
YAML message is preceded by a comment line ``# <topic>`` and each CSV line starts with the topic,
so the output says which message came from where; with one topic the output is exactly what
``ros2 topic echo`` would print.

Everything that can be checked before the first line is printed -- the topic exists, its type is
installed, the field path names a field -- is checked first, and fails with a one-line
:class:`~msg_tools.errors.BagError` (the CLI prints it and exits 1), never a traceback.
"""

from __future__ import annotations

import os
import warnings
from typing import Any

from msg_tools.bag import BagInfo, BagReader
from msg_tools.errors import BagError, BagWarning, FieldPathError, UnknownMessageTypeError
from msg_tools.live import format_message
from msg_tools.typesupport import get_message_class
from msg_tools.yaml_echo import get_field

__all__ = ["echo_bag"]


def _open(bag: str | os.PathLike[str], topic: str | None) -> BagReader:
    """Open ``bag`` (only ``topic`` when given); a topic the bag lacks is an error, not a warning."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*no such topics in the bag", category=BagWarning)
        reader = BagReader(bag, topics=None if topic is None else [topic])
    if topic is not None and topic not in {t.name for t in reader.info.topics}:
        reader.close()
        names = ", ".join(t.name for t in reader.info.topics) or "none"
        raise BagError(f"{bag}: no topic {topic!r} in the bag (its topics: {names})")
    return reader


def _check_topics(info: BagInfo, topic: str | None, field: str | None) -> list[str]:
    """The printed topics (those with messages); raises if a type or the field path is unusable."""
    selected = [t for t in info.topics if (topic is None or t.name == topic) and t.message_count]
    for entry in selected:
        try:
            cls = get_message_class(entry.type)
        except UnknownMessageTypeError as exc:
            raise UnknownMessageTypeError(f"{info.path}: cannot decode topic {entry.name!r}: {exc}") from None
        if field is not None:
            try:
                get_field(cls(), field)
            except FieldPathError as exc:
                hint = " (choose one topic with --topic)" if topic is None and len(selected) > 1 else ""
                raise FieldPathError(f"topic {entry.name!r}: {exc}{hint}") from None
    return [t.name for t in selected]


def _line(raw_topic: str, msg: Any, field: str | None, csv: bool, label: bool) -> str:
    text = format_message(msg, field, csv)
    if not label:
        return text
    return f"{raw_topic},{text}" if csv else f"# {raw_topic}\n{text}"


def echo_bag(
    bag: str | os.PathLike[str],
    topic: str | None = None,
    field: str | None = None,
    csv: bool = False,
    once: bool = False,
) -> int:
    """Print the messages of ``bag`` (of ``topic`` only, when given) in log-time order; returns 0.

    Raises:
        BagError: the bag cannot be read, lacks ``topic``, or is damaged (after the intact
            messages have been printed).
        UnknownMessageTypeError: a printed topic's type is not installed.
        FieldPathError: ``field`` does not name a field of a printed topic's type.
    """
    with _open(bag, topic) as reader:
        topics = _check_topics(reader.info, topic, field)
        label = len(topics) > 1
        for raw, msg in reader.decoded():
            print(_line(raw.topic, msg, field, csv, label), flush=True)
            if once:
                break
    return 0
