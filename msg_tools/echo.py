"""``msg_tools echo BAG``: print a bag's messages the way ``ros2 topic echo`` prints live ones.

Each message is decoded and printed as YAML followed by a ``---`` line, or with ``csv`` as one
comma-separated line, in ``ros2 topic echo``'s style options (:class:`~msg_tools.yaml_echo.EchoStyle`:
``--field``, ``--truncate-length`` / ``--full-length``, ``--no-arr``, ``--no-str``,
``--flow-style``), only the messages a ``--filter`` expression accepts
(:class:`~msg_tools.message_filter.MessageFilter`). When more than one topic is printed, each YAML
message is preceded by a comment line ``# <topic>`` and each CSV line starts with the topic, so the
output says which message came from where; with one topic the output is exactly what ``ros2 topic
echo`` would print.

A topic whose type is not installed here is skipped with a warning, as the replay node skips it,
unless it is the one topic asked for. Everything that can be checked before the first line is
printed -- the topic exists, some type is installed, the field path and the filter's fields exist
-- is checked first, and fails with a one-line :class:`~msg_tools.errors.BagError` (the CLI prints
it and exits 1), never a traceback.
"""

from __future__ import annotations

import os
import warnings
from typing import Any

from msg_tools.bag import BagInfo, BagReader, decode_message
from msg_tools.errors import BagError, BagWarning, FieldPathError, UnknownMessageTypeError
from msg_tools.message_filter import MessageFilter
from msg_tools.typesupport import get_message_class
from msg_tools.yaml_echo import DEFAULT_STYLE, EchoStyle, format_message, get_field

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


def _classes(info: BagInfo, topic: str | None) -> dict[str, type]:
    """The message class of every printed topic (those with messages); unknown types are skipped
    with a warning, or fail when nothing is left or the one chosen topic is of an unknown type."""
    selected = [t for t in info.topics if (topic is None or t.name == topic) and t.message_count]
    classes, skipped = {}, []
    for entry in selected:
        try:
            classes[entry.name] = get_message_class(entry.type)
        except UnknownMessageTypeError as exc:
            skipped.append(f"{info.path}: cannot decode topic {entry.name!r}: {exc}")
    if skipped and (topic is not None or not classes):
        raise UnknownMessageTypeError("; ".join(skipped))
    for text in skipped:
        warnings.warn(f"{text}: skipping it", BagWarning, stacklevel=3)
    return classes


def _check(classes: dict[str, type], topic: str | None, style: EchoStyle, flt: MessageFilter | None) -> None:
    """Fail now if the field path or a field of the filter does not exist in a printed type."""
    for name, cls in classes.items():
        if style.field is not None:
            try:
                get_field(cls(), style.field)
            except FieldPathError as exc:
                hint = " (choose one topic with --topic)" if topic is None and len(classes) > 1 else ""
                raise FieldPathError(f"topic {name!r}: {exc}{hint}") from None
        if flt is not None:
            try:
                flt.check(cls())
            except BagError as exc:
                hint = " (choose one topic with --topic)" if topic is None and len(classes) > 1 else ""
                raise type(exc)(f"topic {name!r}: {exc}{hint}") from None


def _line(raw_topic: str, msg: Any, style: EchoStyle, label: bool) -> str:
    text = format_message(msg, style)
    if not label:
        return text
    return f"{raw_topic},{text}" if style.csv else f"# {raw_topic}\n{text}"


def echo_bag(
    bag: str | os.PathLike[str],
    topic: str | None = None,
    style: EchoStyle = DEFAULT_STYLE,
    once: bool = False,
    message_filter: MessageFilter | None = None,
) -> int:
    """Print the messages of ``bag`` (of ``topic`` only, when given) in log-time order; returns 0.

    Raises:
        BagError: the bag cannot be read, lacks ``topic``, or is damaged (after the intact
            messages have been printed).
        UnknownMessageTypeError: ``topic``'s type, or every printed topic's, is not installed.
        FieldPathError: ``style.field`` does not name a field of a printed topic's type.
        FilterError: the filter names a field a printed topic's type lacks.
    """
    with _open(bag, topic) as reader:
        classes = _classes(reader.info, topic)
        _check(classes, topic, style, message_filter)
        label = len(classes) > 1
        formats = {t.name: t.serialization_format for t in reader.info.topics}
        for raw in reader.messages():
            cls = classes.get(raw.topic)
            if cls is None:
                continue
            if formats.get(raw.topic, "cdr") != "cdr":
                raise BagError(f"{bag}: topic {raw.topic!r} is serialised as {formats[raw.topic]!r}, not cdr")
            msg = decode_message(raw, cls, reader.info.path)
            if message_filter is not None and not message_filter(msg):
                continue
            print(_line(raw.topic, msg, style, label), flush=True)
            if once:
                break
    if message_filter is not None and message_filter.failures:
        warnings.warn(
            f"--filter could not be evaluated on {message_filter.failures} message(s), which were not printed "
            f"(first: {message_filter.first_failure})",
            BagWarning,
            stacklevel=2,
        )
    return 0
