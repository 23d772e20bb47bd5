"""Read a rosbag2 bag (directory or bare ``.mcap``): :class:`BagReader`.

``metadata.yaml`` is read with :func:`yaml.safe_load` only; without it the information comes from
the MCAP summaries, or from a scan of each file when its summary is missing or damaged
(:mod:`msg_tools.bag.mcap_file`). The data files are authoritative, ``metadata.yaml`` is a cache:
what disagrees is reported (:class:`~msg_tools.errors.BagWarning`, ``info.problems``) and
:attr:`BagReader.info` says what the files hold; a listed file that is missing, or a topic type
that contradicts its MCAP schema, is an error. Messages of several files are merged in log-time
order; a damaged file stops, the others go on, and its error comes at the end.
"""

from __future__ import annotations

import contextlib
import heapq
import itertools
import os
import re
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from msg_tools.bag.batch import MessageBatch, RawMessage
from msg_tools.bag.mcap_file import McapFile
from msg_tools.bag.metadata import BagInfo, Metadata, TopicInfo, read_metadata
from msg_tools.bag.records import Channel, Message
from msg_tools.errors import (
    BagCorruptError,
    BagError,
    BagMetadataError,
    BagNotFoundError,
    BagWarning,
    MessageDecodeError,
    UnknownMessageTypeError,
)
from msg_tools.typesupport import get_message_class

__all__ = ["BagReader", "RawMessage", "bag_info", "decode_message"]


def _natural_key(name: str) -> list[Any]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


def decode_message(raw: RawMessage, msg_class: type, where: object = "") -> Any:
    """Deserialise one raw message with rclpy; bytes that are not ``msg_class`` raise MessageDecodeError.

    Args:
        raw: the message as read from a bag.
        msg_class: its rclpy message class.
        where: the bag (or anything naming the source) for the error message.
    """
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(raw.data, msg_class)
    except Exception as exc:  # rclpy raises RMWError (a RuntimeError) with the rmw's reason
        raise MessageDecodeError(
            f"{where}: message on {raw.topic!r} at {raw.log_time_ns} ns does not deserialise as {raw.type}: {exc}"
        ) from None


class BagReader(contextlib.AbstractContextManager):
    """Read a rosbag2 MCAP bag (directory or bare ``.mcap``) as a context manager.

    Args:
        path: bag directory, its ``metadata.yaml``, or a ``.mcap`` file.
        topics: only yield messages of these topics (``info`` still describes the whole bag);
            names the bag does not have give a :class:`BagWarning`.

    Raises:
        BagNotFoundError: nothing at ``path``, or a directory with neither metadata nor ``.mcap``.
        BagMetadataError: ``metadata.yaml`` is invalid, unsupported, or contradicts the files.
        BagCorruptError: a data file is empty or not MCAP (damage further in shows when reading).
    """

    def __init__(self, path: str | os.PathLike[str], topics: Sequence[str] | None = None) -> None:
        self._path = Path(path)
        if isinstance(topics, str):
            topics = [topics]
        self._topics = None if topics is None else frozenset(topics)
        self._files: list[McapFile] = []
        self._classes: dict[str, type] = {}
        self._closed = False
        try:
            self._info = self._open()
        except BaseException:
            self.close()
            raise
        for problem in self._info.problems:
            warnings.warn(problem, BagWarning, stacklevel=2)
        if self._topics is not None and (missing := self._topics - {t.name for t in self._info.topics}):
            warnings.warn(f"{self._path}: no such topics in the bag: {sorted(missing)}", BagWarning, stacklevel=2)

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the data files (idempotent)."""
        self._closed = True
        for file in self._files:
            file.close()

    @property
    def info(self) -> BagInfo:
        """What the bag holds (see :class:`BagInfo`)."""
        return self._info

    # -- opening ---------------------------------------------------------------------------

    def _open(self) -> BagInfo:
        path = self._path
        if not path.exists():
            raise BagNotFoundError(f"{path}: no such file or directory")
        if path.is_file() and path.name == "metadata.yaml":
            path = self._path = path.parent
        if path.is_file():
            self._files = [McapFile(path)]
            return self._merge(path, [path.name], None, [])
        meta_path = path / "metadata.yaml"
        if meta_path.exists():
            meta = read_metadata(meta_path)
            names = meta.files
            missing = [n for n in names if not (path / n).is_file()]
            if missing:
                raise BagMetadataError(f"{meta_path}: lists data files that are missing: {missing}")
            problems = []
        else:
            meta = None
            names = sorted((p.name for p in path.glob("*.mcap") if p.is_file()), key=_natural_key)
            if not names:
                raise BagNotFoundError(f"{path}: not a bag: no metadata.yaml and no .mcap files")
            problems = [f"{meta_path}: missing; bag information derived from the .mcap files"]
        for name in names:
            self._files.append(McapFile(path / name))
        return self._merge(path, names, meta, problems)

    def _merge(self, path: Path, names: list[str], meta: Metadata | None, problems: list[str]) -> BagInfo:
        """Combine per-file statistics (authoritative) with metadata.yaml (names, QoS, order)."""
        channels: dict[str, Channel] = {}
        counts: dict[str, int] = {}
        starts, ends = [], []
        for file in self._files:
            problems += file.problems
            for topic, channel in file.stats.channels.items():
                channels.setdefault(topic, channel)
                counts[topic] = counts.get(topic, 0) + file.stats.counts[topic]
            if file.stats.start is not None:
                starts.append(file.stats.start)
                ends.append(file.stats.end)
        start, end = (min(starts), max(ends)) if starts else (0, 0)
        topics = self._topics_info(channels, counts, meta, problems)
        total = sum(counts.values())
        if meta is not None:
            self._compare(meta, total, start, end - start, problems)
        return BagInfo(
            path=path,
            storage_identifier="mcap",
            files=tuple(names),
            topics=tuple(topics),
            message_count=total,
            start_ns=start,
            end_ns=end,
            duration_ns=end - start,
            bag_size=sum(f.size for f in self._files),
            ros_distro=meta.ros_distro if meta else "",
            problems=tuple(problems),
            damage=tuple(d for file in self._files for d in file.damage),
        )

    def _topics_info(
        self,
        channels: dict[str, Channel],
        counts: dict[str, int],
        meta: Metadata | None,
        problems: list[str],
    ) -> list[TopicInfo]:
        out = []
        listed = set()
        for mt in meta.topics if meta else []:
            listed.add(mt.name)
            channel = channels.get(mt.name)
            if channel is not None and channel.type and channel.type != mt.type:
                raise BagMetadataError(
                    f"{self._path / 'metadata.yaml'}: topic {mt.name!r} has type {mt.type!r}, "
                    f"but its MCAP schema says {channel.type!r}"
                )
            count = counts.get(mt.name, 0)
            if count != mt.count:
                problems.append(
                    f"{self._path / 'metadata.yaml'}: topic {mt.name!r} has message_count {mt.count}, "
                    f"the data files hold {count}"
                )
            out.append(TopicInfo(mt.name, mt.type, mt.serialization_format, count, mt.qos))
        for topic, channel in channels.items():
            if topic not in listed:
                if meta is not None:
                    problems.append(f"{self._path / 'metadata.yaml'}: does not list topic {topic!r}")
                out.append(TopicInfo(topic, channel.type, channel.encoding, counts[topic], channel.qos))
        return out

    def _compare(self, meta: Metadata, total: int, start: int, duration: int, problems: list[str]) -> None:
        where = self._path / "metadata.yaml"
        if meta.message_count != total:
            problems.append(f"{where}: message_count is {meta.message_count}, the data files hold {total}")
        if total and (meta.start, meta.duration) != (start, duration):
            problems.append(
                f"{where}: starting_time/duration {meta.start}/{meta.duration} ns, "
                f"the data files span {start}/{duration} ns"
            )

    # -- messages --------------------------------------------------------------------------

    def messages(self, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[RawMessage]:
        """Serialised messages with ``start_ns <= log_time_ns <= end_ns``, in log-time order.

        Raises:
            BagCorruptError: after the intact messages, when a data file is damaged.
        """
        if self._closed:
            raise BagError(f"{self._path}: reader is closed")
        types = {t.name: t.type for t in self._info.topics}
        sources = [f.messages(self._topics, start_ns, end_ns) for f in self._files]
        for msg in _merge_sources(sources):
            yield RawMessage(
                msg.channel.topic,
                types.get(msg.channel.topic) or msg.channel.type,
                msg.data,
                msg.log_time,
                msg.publish_time,
            )

    def batches(
        self, start_ns: int | None = None, end_ns: int | None = None, size: int = 4096
    ) -> Iterator[MessageBatch]:
        """:meth:`messages` as :class:`MessageBatch` es: the same messages, in the same order.

        Files with a valid summary whose time ranges follow one another (a recording split by
        rosbag2) are read a chunk at a time, chunks that overlap in time merged, with no object per
        message. Otherwise (a file without summary, files that overlap in time) the messages of
        :meth:`messages` are grouped ``size`` at a time. Times must be below 2**63 ns.

        Raises:
            BagCorruptError: after the intact messages, when a data file is damaged (the other
                files are read to the end first, as :meth:`messages` does).
        """
        if self._closed:
            raise BagError(f"{self._path}: reader is closed")
        names = tuple(t.name for t in self._info.topics)
        types = tuple(t.type for t in self._info.topics)
        if not self._chunk_wise():
            yield from _grouped(self.messages(start_ns, end_ns), names, types, size)
            return
        topic_of = {name: i for i, name in enumerate(names)}
        errors: list[BagCorruptError] = []
        for file in self._files:
            try:
                for buffer, table in file.batch_tables(topic_of, self._topics, start_ns, end_ns):
                    yield MessageBatch(buffer, names, types, *table)
            except BagCorruptError as exc:
                errors.append(exc)
        if errors:
            for other in errors[1:]:
                errors[0].add_note(f"also: {other}")
            raise errors[0]

    def _chunk_wise(self) -> bool:
        """True when every file is indexed and each file's messages all come after the previous one's."""
        if not all(file.indexed for file in self._files):
            return False
        spans = [(f.stats.start, f.stats.end) for f in self._files if f.stats.start is not None]
        return all(a[1] < b[0] for a, b in itertools.pairwise(spans))

    def decoded(self, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[RawMessage, Any]]:
        """Like :meth:`messages`, each paired with its rclpy message object.

        Raises:
            UnknownMessageTypeError: at the first message whose type cannot be imported.
            MessageDecodeError: bytes that do not deserialise as the topic's type.
        """
        formats = {t.name: t.serialization_format for t in self._info.topics}
        for raw in self.messages(start_ns, end_ns):
            if formats.get(raw.topic, "cdr") != "cdr":
                raise MessageDecodeError(
                    f"{self._path}: topic {raw.topic!r} is serialised as {formats[raw.topic]!r}, not cdr"
                )
            yield raw, decode_message(raw, self._class_for(raw), self._path)

    def _class_for(self, raw: RawMessage) -> type:
        cls = self._classes.get(raw.type)
        if cls is None:
            try:
                cls = get_message_class(raw.type)
            except UnknownMessageTypeError as exc:
                raise UnknownMessageTypeError(
                    f"{self._path}: cannot decode topic {raw.topic!r}: {exc} "
                    "(its raw messages are still readable with BagReader.messages())"
                ) from None
            self._classes[raw.type] = cls
        return cls


def _grouped(
    messages: Iterator[RawMessage], names: tuple[str, ...], types: tuple[str, ...], size: int
) -> Iterator[MessageBatch]:
    """Batches of ``size`` messages; on an error, the messages before it come out first."""
    while True:
        group: list[RawMessage] = []
        try:
            group.extend(itertools.islice(messages, size))
        except BaseException:
            if group:
                yield MessageBatch.from_messages(group, names, types)
            raise
        if not group:
            return
        yield MessageBatch.from_messages(group, names, types)


def _merge_sources(sources: list[Iterator[Message]]) -> Iterator[Message]:
    """k-way merge by log time; a failing source stops, the others go on, its error comes last."""
    if len(sources) == 1:
        yield from sources[0]
        return
    heap: list[tuple[int, int, int, Message]] = []
    errors: list[BagCorruptError] = []
    counters = [0] * len(sources)

    def advance(i: int) -> None:
        try:
            msg = next(sources[i])
        except StopIteration:
            return
        except BagCorruptError as exc:
            errors.append(exc)
            return
        counters[i] += 1
        heapq.heappush(heap, (msg.log_time, i, counters[i], msg))

    for i in range(len(sources)):
        advance(i)
    while heap:
        *_, i, _n, msg = heapq.heappop(heap)
        yield msg
        advance(i)
    if errors:
        for other in errors[1:]:
            errors[0].add_note(f"also: {other}")
        raise errors[0]


def bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Return :class:`BagInfo` of the bag at ``path`` (see :class:`BagReader` for errors)."""
    with BagReader(path) as reader:
        return reader.info
