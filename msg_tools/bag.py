"""Read and write rosbag2 bags stored as MCAP (``ros2 bag record -s mcap``), robustly.

A *bag* is a directory with ``metadata.yaml`` and one or more ``.mcap`` files, or a bare ``.mcap``
file. Schemas are ``ros2msg`` text, messages ``cdr`` bytes, (de)serialised with
:mod:`rclpy.serialization`. All times are integer nanoseconds.

Reading (:class:`BagReader`):

* ``metadata.yaml`` is read with :func:`yaml.safe_load` only. Without it (a directory holding
  only ``.mcap`` files, or a bare ``.mcap`` path) the information comes from the MCAP summary, or,
  when the summary is missing or damaged (a truncated file), from a scan of the file.
* Messages stream in log-time order. An MCAP file with a valid summary (its CRC is checked) is read
  chunk by chunk through the chunk index; one without is scanned record by record, and then the
  messages come in file order, sorted within each chunk. Chunk CRCs are checked when present.
* Damage in the data section of a file (truncation, corrupt chunk, garbage record): every intact
  message before it is yielded, then :class:`BagCorruptError` is raised, naming the file and the
  number of intact messages read from it. Of a truncated final chunk, the complete message
  records present are recovered. With several files, the intact messages of the other files are
  still yielded and the first error is raised at the end. Damage confined to the summary section
  loses nothing: the index is rebuilt by scanning, with a :class:`BagWarning`.
* ``metadata.yaml`` against the data files: a listed file that is missing, or a topic whose type
  differs from the type of its MCAP schema, raises :class:`BagMetadataError` at open. Message
  counts, start time or duration that differ only give a :class:`BagWarning`; ``info`` then reports
  what the data files actually hold (the data is authoritative, the metadata is a cache), and
  ``info.problems`` lists the disagreement.
* Old-style type names (``pkg/Type``) are normalised to ``pkg/msg/Type``.

Writing (:class:`BagWriter`): one ``<name>_0.mcap`` per bag, chunked, zstd-compressed when the
``zstandard`` module that :mod:`mcap` uses is importable (else lz4, else uncompressed), with
message indexes, statistics and a summary, plus ``metadata.yaml`` version 9 (Jazzy). Every
finished chunk is flushed to the operating system at once, so a process that dies mid-write loses
at most the chunk in progress, and the reader's scan recovers the rest. ``metadata.yaml`` is also
written when the ``with`` body raises.
"""

from __future__ import annotations

import heapq
import io
import os
import re
import shutil
import struct
import time
import warnings
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple, Self

import yaml

from msg_tools.errors import (
    BagCorruptError,
    BagError,
    BagExistsError,
    BagMetadataError,
    BagNotFoundError,
    BagWarning,
    MessageDecodeError,
    UnknownMessageTypeError,
)
from msg_tools.typesupport import (
    get_message_class,
    message_definition,
    normalize_type_name,
    serialize,
    type_name_of,
)

__all__ = [
    "METADATA_VERSION",
    "BagInfo",
    "BagReader",
    "BagWriter",
    "RawMessage",
    "TopicInfo",
    "bag_info",
    "decode_message",
    "format_info",
]

METADATA_VERSION = 9
"""The ``metadata.yaml`` version :class:`BagWriter` writes (rosbag2 in ROS 2 Jazzy)."""

MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_FOOTER = struct.Struct("<BQQQI")
_FOOTER_SIZE = _FOOTER.size  # opcode + length + summary_start + summary_offset_start + crc
_U64_MAX = 2**64 - 1
_MAX_RECORD = 1 << 30  # a record the scan would read whole; longer ones are taken as damage

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_DATA_END = 0x0F
_OP_NAMES = {
    1: "Header",
    2: "Footer",
    3: "Schema",
    4: "Channel",
    5: "Message",
    6: "Chunk",
    7: "MessageIndex",
    8: "ChunkIndex",
    9: "Attachment",
    10: "AttachmentIndex",
    11: "Statistics",
    12: "Metadata",
    13: "MetadataIndex",
    14: "SummaryOffset",
    15: "DataEnd",
}


# --------------------------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------------------------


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
    wrong while opening (also issued as :class:`BagWarning`); ``damage`` those of them that lose
    data: a data section found truncated or corrupt by the scan that stood in for a missing index
    (with an intact index, damage shows only when the messages are read).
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


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One serialised message as stored in the bag."""

    topic: str
    type: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


class _DamageError(Exception):
    """Internal: the MCAP bytes are not what they should be (converted to BagCorruptError)."""


class _Channel(NamedTuple):
    topic: str
    type: str
    encoding: str
    qos: str


class _Msg(NamedTuple):
    log_time: int
    publish_time: int
    channel: _Channel
    data: bytes


class _ChunkRef(NamedTuple):
    start: int
    end: int
    offset: int
    length: int
    channel_ids: frozenset[int]


@dataclass
class _Index:
    schemas: dict[int, str]
    channels: dict[int, _Channel]
    chunks: list[_ChunkRef]
    counts: dict[int, int]
    start: int
    end: int
    message_count: int


@dataclass
class _FileStats:
    channels: dict[str, _Channel] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    start: int | None = None
    end: int | None = None

    def add_channel(self, channel: _Channel) -> None:
        self.channels.setdefault(channel.topic, channel)
        self.counts.setdefault(channel.topic, 0)

    def add(self, channel: _Channel, count: int, start: int, end: int) -> None:
        self.add_channel(channel)
        self.counts[channel.topic] += count
        if count:
            self.start = start if self.start is None else min(self.start, start)
            self.end = end if self.end is None else max(self.end, end)


# --------------------------------------------------------------------------------------------
# MCAP parsing
# --------------------------------------------------------------------------------------------


class _Cursor:
    """Bounds-checked little-endian reader over a bytes buffer."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: bytes, pos: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def take(self, size: int) -> bytes:
        if size < 0 or self.pos + size > self.end:
            raise _DamageError(f"field of {size} bytes overruns its record")
        out = self.buf[self.pos : self.pos + size]
        self.pos += size
        return out

    def unpack(self, fmt: struct.Struct) -> tuple[Any, ...]:
        return fmt.unpack(self.take(fmt.size))

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise _DamageError(f"invalid UTF-8 in a string field: {exc}") from None

    def string_map(self) -> dict[str, str]:
        size = self.u32()
        sub = _Cursor(self.buf, self.pos, self.pos + size)
        if sub.end > self.end:
            raise _DamageError("map field overruns its record")
        out: dict[str, str] = {}
        while sub.pos < sub.end:
            key = sub.string()
            out[key] = sub.string()
        self.pos = sub.end
        return out


def _lenient_type(name: str) -> str:
    """``pkg/msg/Type`` if ``name`` is a valid type name, else ``name`` unchanged."""
    try:
        return normalize_type_name(name)
    except UnknownMessageTypeError:
        return name


def _parse_schema(body: bytes) -> tuple[int, str]:
    cur = _Cursor(body)
    schema_id = cur.u16()
    name = cur.string()
    cur.string()  # encoding
    return schema_id, name


def _parse_channel(body: bytes, schemas: Mapping[int, str]) -> tuple[int, _Channel]:
    cur = _Cursor(body)
    channel_id, schema_id = cur.u16(), cur.u16()
    topic, encoding = cur.string(), cur.string()
    metadata = cur.string_map()
    if schema_id and schema_id not in schemas:
        raise _DamageError(f"channel {topic!r} refers to unknown schema id {schema_id}")
    type_ = _lenient_type(schemas[schema_id]) if schema_id else ""
    return channel_id, _Channel(topic, type_, encoding, metadata.get("offered_qos_profiles", ""))


def _decompress(compression: str, data: bytes, whole: bool, size: int) -> bytes:
    """Decompress chunk data; for a truncated chunk (``whole`` false) return the decodable prefix.

    The output is bounded by the chunk header's uncompressed ``size`` (at most :data:`_MAX_RECORD`):
    a damaged or crafted chunk that would inflate beyond it (a "zip bomb": 20 kB of zstd can claim
    600 MB) is damage, found after decompressing one byte more than it may hold, never by
    inflating all of it.
    """
    if compression == "":
        return data
    limit = min(size, _MAX_RECORD)
    try:
        if compression == "zstd":
            import zstandard

            out = _read_at_most(zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)).read, limit + 1)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=limit + 1)
        else:
            raise _DamageError(f"unknown chunk compression {compression!r}")
    except ImportError as exc:
        raise BagError(f"cannot read {compression} chunks: {exc}") from None
    except _DamageError:
        raise
    except Exception as exc:
        if whole:
            raise _DamageError(f"chunk does not decompress ({compression}): {exc}") from None
        return b""
    if len(out) > limit:
        if whole:
            raise _DamageError(f"chunk decompresses to more than the {size} bytes its header says")
        return out[:limit]
    return out


def _read_at_most(read: Any, limit: int) -> bytes:
    """Call ``read(n)`` until it returns nothing or ``limit`` bytes have come."""
    parts, total = [], 0
    while total < limit:
        part = read(min(1 << 20, limit - total))
        if not part:
            break
        parts.append(part)
        total += len(part)
    return b"".join(parts)


def _chunk_data(content: bytes, whole: bool) -> bytes:
    """The uncompressed records of a Chunk record body (a prefix of it when not ``whole``)."""
    cur = _Cursor(content)
    try:
        cur.take(16)  # message start and end time
        size, crc = cur.u64(), cur.u32()
        compression = cur.string()
        length = cur.u64()
    except _DamageError:
        if whole:
            raise
        return b""
    if not whole:
        return _decompress(compression, content[cur.pos : cur.pos + length], whole=False, size=size)
    if length != cur.end - cur.pos:
        raise _DamageError("chunk data length disagrees with the chunk record length")
    data = _decompress(compression, content[cur.pos :], whole=True, size=size)
    if len(data) != size:
        raise _DamageError(f"chunk decompresses to {len(data)} bytes, its header says {size}")
    if crc and zlib.crc32(data) != crc:
        raise _DamageError("chunk CRC mismatch: chunk data is corrupt")
    return data


def _records(data: bytes, whole: bool) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the records in uncompressed chunk data; stops at a cut if not ``whole``."""
    pos, size = 0, len(data)
    while pos < size:
        if size - pos < _REC.size:
            if whole:
                raise _DamageError("chunk ends inside a record header")
            return
        opcode, length = _REC.unpack_from(data, pos)
        if length > size - pos - _REC.size:
            if whole:
                raise _DamageError(f"{_OP_NAMES.get(opcode, 'unknown')} record overruns its chunk")
            return
        pos += _REC.size
        yield opcode, data[pos : pos + length]
        pos += length


class _Tables:
    """Schema and channel tables being built while reading records."""

    def __init__(self, index: _Index | None = None) -> None:
        self.schemas: dict[int, str] = dict(index.schemas) if index else {}
        self.channels: dict[int, _Channel] = dict(index.channels) if index else {}

    def message(self, body: bytes) -> _Msg:
        if len(body) < _MSG.size:
            raise _DamageError("message record is too short")
        channel_id, _seq, log_time, publish_time = _MSG.unpack_from(body)
        channel = self.channels.get(channel_id)
        if channel is None:
            raise _DamageError(f"message refers to unknown channel id {channel_id}")
        return _Msg(log_time, publish_time, channel, body[_MSG.size :])

    def record(self, opcode: int, body: bytes) -> _Msg | None:
        """Take in a Schema/Channel record, or return the message of a Message record."""
        if opcode == _OP_MESSAGE:
            return self.message(body)
        if opcode == _OP_SCHEMA:
            schema_id, name = _parse_schema(body)
            self.schemas[schema_id] = name
        elif opcode == _OP_CHANNEL:
            channel_id, channel = _parse_channel(body, self.schemas)
            self.channels[channel_id] = channel
        elif opcode < 0x80:
            raise _DamageError(f"unexpected {_OP_NAMES.get(opcode, hex(opcode))} record inside a chunk")
        return None

    def chunk(self, content: bytes, whole: bool) -> list[_Msg]:
        """The messages of a chunk, sorted by log time (stable)."""
        out = []
        for opcode, body in _records(_chunk_data(content, whole), whole):
            msg = self.record(opcode, body)
            if msg is not None:
                out.append(msg)
        out.sort(key=lambda m: m.log_time)
        return out


class _McapFile:
    """One ``.mcap`` file: header check, summary/index or scan, message iteration."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._fh: BinaryIO = open(path, "rb")  # noqa: SIM115 - closed by close()
        except OSError as exc:
            raise BagNotFoundError(f"{path}: cannot open: {exc.strerror or exc}") from None
        try:
            self.size = os.fstat(self._fh.fileno()).st_size
            self._check_header()
            self.problems: list[str] = []
            self.damage: list[str] = []  # data lost: a truncated or corrupt data section, found by the scan
            self.index = self._load_index()
            self.stats = self._stats()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        self._fh.close()

    def _read(self, offset: int, size: int) -> bytes:
        if hasattr(os, "pread"):
            return os.pread(self._fh.fileno(), size, offset)
        self._fh.seek(offset)
        return self._fh.read(size)

    def _check_header(self) -> None:
        if self.size == 0:
            raise BagCorruptError(self.path, "file is empty (0 bytes)")
        head = self._read(0, len(MAGIC) + _REC.size)
        if not MAGIC.startswith(head[: len(MAGIC)]):
            raise BagCorruptError(self.path, "not an MCAP file (bad magic bytes)")
        if len(head) < len(MAGIC) + _REC.size:
            raise BagCorruptError(self.path, f"truncated to {self.size} bytes, inside the MCAP header", 0)
        opcode, length = _REC.unpack_from(head, len(MAGIC))
        if opcode != _OP_HEADER:
            raise BagCorruptError(self.path, "no MCAP Header record after the magic bytes", 0)
        if length > self.size - len(head):
            raise BagCorruptError(self.path, f"truncated to {self.size} bytes, inside the MCAP header", 0)

    # -- summary ---------------------------------------------------------------------------

    def _load_index(self) -> _Index | None:
        """The validated summary, or None (scan instead); damage is noted in ``problems``."""
        try:
            return self._read_index()
        except _DamageError as exc:
            self.problems.append(f"{self.path.name}: {exc}; index rebuilt by scanning the file")
            return None

    def _footer(self) -> tuple[int, int] | None:
        """(summary_start, summary_crc) from the footer, or None when the file has no summary."""
        tail_at = self.size - len(MAGIC) - _FOOTER_SIZE
        tail = self._read(tail_at, _FOOTER_SIZE + len(MAGIC)) if tail_at > len(MAGIC) else b""
        if len(tail) != _FOOTER_SIZE + len(MAGIC) or tail[_FOOTER_SIZE:] != MAGIC:
            raise _DamageError("no footer at the end of the file (truncated or unfinished)")
        opcode, length, summary_start, _offsets, crc = _FOOTER.unpack_from(tail)
        if opcode != _OP_FOOTER or length != _FOOTER_SIZE - _REC.size:
            raise _DamageError("footer record is damaged")
        if summary_start == 0:
            return None
        if not len(MAGIC) < summary_start <= tail_at:
            raise _DamageError("footer points outside the file")
        return summary_start, crc

    def _read_index(self) -> _Index | None:
        footer = self._footer()
        if footer is None:
            return None
        summary_start, crc = footer
        if crc:
            region = self._read(summary_start, self.size - len(MAGIC) - 4 - summary_start)
            if zlib.crc32(region) != crc:
                raise _DamageError("summary CRC mismatch")
        from mcap.reader import SeekingReader

        self._fh.seek(0)
        try:
            summary = SeekingReader(self._fh, record_size_limit=self.size).get_summary()
        except Exception as exc:
            raise _DamageError(f"summary does not parse: {exc}") from None
        if summary is None or summary.statistics is None:
            return None
        if not summary.chunk_indexes and summary.statistics.message_count:
            return None  # unchunked file: messages can only be found by scanning
        return self._index_from(summary, summary_start)

    def _index_from(self, summary: Any, summary_start: int) -> _Index:
        schemas = {sid: s.name for sid, s in summary.schemas.items()}
        channels = {}
        for cid, ch in summary.channels.items():
            if ch.schema_id and ch.schema_id not in schemas:
                raise _DamageError(f"channel {ch.topic!r} refers to unknown schema id {ch.schema_id}")
            type_ = _lenient_type(schemas[ch.schema_id]) if ch.schema_id else ""
            channels[cid] = _Channel(ch.topic, type_, ch.message_encoding, ch.metadata.get("offered_qos_profiles", ""))
        stats = summary.statistics
        if set(stats.channel_message_counts) - set(channels):
            raise _DamageError("statistics count messages of unknown channels")
        chunks = [self._chunk_ref(ci, summary_start) for ci in summary.chunk_indexes]
        return _Index(
            schemas=schemas,
            channels=channels,
            chunks=sorted(chunks),
            counts=dict(stats.channel_message_counts),
            start=stats.message_start_time,
            end=stats.message_end_time,
            message_count=stats.message_count,
        )

    def _chunk_ref(self, ci: Any, summary_start: int) -> _ChunkRef:
        offset, length = ci.chunk_start_offset, ci.chunk_length
        if offset < len(MAGIC) or length < _REC.size or offset + length > summary_start:
            raise _DamageError("chunk index points outside the data section")
        opcode, body_length = _REC.unpack(self._read(offset, _REC.size).ljust(_REC.size, b"\0"))
        if opcode != _OP_CHUNK or body_length != length - _REC.size:
            raise _DamageError(f"chunk index points at byte {offset}, where there is no such chunk")
        ids = frozenset(ci.message_index_offsets)
        return _ChunkRef(ci.message_start_time, ci.message_end_time, offset, length, ids)

    # -- statistics ----------------------------------------------------------------------------

    def _stats(self) -> _FileStats:
        stats = _FileStats()
        if self.index is not None:
            for cid, channel in self.index.channels.items():
                stats.add(channel, self.index.counts.get(cid, 0), self.index.start, self.index.end)
            return stats
        count = 0
        try:
            for msg in self._scan(stats.add_channel):
                stats.add(msg.channel, 1, msg.log_time, msg.log_time)
                count += 1
        except _DamageError as exc:
            self.damage.append(f"{self.path}: {exc} (after {count} intact messages)")
            self.problems.append(f"{self.path.name}: {exc} (after {count} intact messages)")
        return stats

    # -- message iteration -----------------------------------------------------------------

    def messages(self, topics: frozenset[str] | None, start: int | None, end: int | None) -> Iterator[_Msg]:
        """Messages with ``start <= log_time <= end`` on ``topics``; BagCorruptError at damage."""
        count = 0
        source = self._indexed(topics, start, end) if self.index is not None else self._scan()
        try:
            for msg in source:
                if topics is not None and msg.channel.topic not in topics:
                    continue
                if (start is not None and msg.log_time < start) or (end is not None and msg.log_time > end):
                    continue
                yield msg
                count += 1
        except _DamageError as exc:
            raise BagCorruptError(self.path, str(exc), count) from None
        except OSError as exc:
            raise BagCorruptError(self.path, f"read failed: {exc}", count) from None

    def _indexed(self, topics: frozenset[str] | None, start: int | None, end: int | None) -> Iterator[_Msg]:
        """Messages in log-time order through the chunk index (chunks may overlap in time)."""
        assert self.index is not None
        wanted = None
        if topics is not None:
            wanted = {cid for cid, ch in self.index.channels.items() if ch.topic in topics}
        heap: list[tuple[int, int, Any, Any]] = []
        for number, ref in enumerate(self.index.chunks):
            if (start is not None and ref.end < start) or (end is not None and ref.start > end):
                continue
            if wanted is not None and ref.channel_ids and not (ref.channel_ids & wanted):
                continue
            heap.append((ref.start, 0, number, ref))
        heapq.heapify(heap)
        tables = _Tables(self.index)
        while heap:
            _time, kind, key, item = heapq.heappop(heap)
            if kind == 1:
                yield item
                continue
            body = self._read(item.offset + _REC.size, item.length - _REC.size)
            if len(body) != item.length - _REC.size:
                raise _DamageError(f"file is shorter than its chunk index says ({self.size} bytes)")
            for j, msg in enumerate(tables.chunk(body, whole=True)):
                heapq.heappush(heap, (msg.log_time, 1, (key, j), msg))

    def _scan(self, on_channel: Any = None) -> Iterator[_Msg]:
        """Messages in file order (sorted within chunks), reading records from the start.

        Raises _DamageError when the data section is cut short or damaged; returns at DataEnd.
        """
        tables = _Tables()
        pos = len(MAGIC)
        while True:
            head = self._read(pos, _REC.size)
            if len(head) < _REC.size:
                where = "between records" if not head else "inside a record header"
                raise _DamageError(f"file ends at byte {self.size} {where}, without a DataEnd record (truncated)")
            opcode, length = _REC.unpack(head)
            if opcode == 0 or 0x0F < opcode < 0x80:
                raise _DamageError(f"invalid record opcode 0x{opcode:02x} at byte {pos}")
            body_at = pos + _REC.size
            if length > self.size - body_at:
                yield from self._cut_chunk(tables, opcode, body_at)
                name = _OP_NAMES.get(opcode, "unknown")
                raise _DamageError(f"file ends at byte {self.size}, inside the {name} record at byte {pos}")
            if opcode in (_OP_DATA_END, _OP_FOOTER):
                return
            if opcode in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK):
                if length > _MAX_RECORD:
                    raise _DamageError(f"implausible record length {length} at byte {pos}")
                yield from self._top_record(tables, opcode, self._read(body_at, length), on_channel)
            pos = body_at + length

    def _top_record(self, tables: _Tables, opcode: int, body: bytes, on_channel: Any) -> Iterator[_Msg]:
        known = set(tables.channels)
        if opcode == _OP_CHUNK:
            msgs = tables.chunk(body, whole=True)
        else:
            msg = tables.record(opcode, body)
            msgs = [msg] if msg is not None else []
        if on_channel is not None:
            for cid in set(tables.channels) - known:
                on_channel(tables.channels[cid])
        yield from msgs

    def _cut_chunk(self, tables: _Tables, opcode: int, body_at: int) -> Iterator[_Msg]:
        """The complete messages in a chunk that the end of the file cuts short."""
        if opcode != _OP_CHUNK:
            return
        try:
            msgs = tables.chunk(self._read(body_at, self.size - body_at), whole=False)
        except _DamageError:
            return
        yield from msgs


# --------------------------------------------------------------------------------------------
# metadata.yaml
# --------------------------------------------------------------------------------------------


@dataclass
class _MetaTopic:
    name: str
    type: str
    serialization_format: str
    qos: str
    count: int


@dataclass
class _Metadata:
    version: int
    files: list[str]
    topics: list[_MetaTopic]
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


def yaml_error_text(exc: yaml.YAMLError) -> str:
    """A PyYAML error on one line: what is wrong and where (PyYAML's own text spans several lines,
    quoting the document; errors must print as one line)."""
    if not isinstance(exc, yaml.MarkedYAMLError):
        return " ".join(str(exc).split())
    parts = []
    for text, mark in ((exc.context, exc.context_mark), (exc.problem, exc.problem_mark)):
        if text:
            where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
            parts.append(f"{text}{where}")
    return "; ".join(parts) or type(exc).__name__


def _read_metadata(path: Path) -> _Metadata:
    """Parse ``metadata.yaml`` (safe_load only)."""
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


def _metadata_from(info: dict[str, Any], path: Path) -> _Metadata:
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
            _MetaTopic(
                name=str(meta["name"]),
                type=_lenient_type(str(meta["type"])),
                serialization_format=str(meta.get("serialization_format", "cdr")),
                qos=_qos_text(meta.get("offered_qos_profiles")),
                count=int(entry["message_count"]),
            )
        )
    return _Metadata(
        version=int(info["version"]),
        files=files,
        topics=topics,
        message_count=int(info["message_count"]),
        start=int(info["starting_time"]["nanoseconds_since_epoch"]),
        duration=int(info["duration"]["nanoseconds"]),
        ros_distro=str(info.get("ros_distro") or ""),
    )


def _natural_key(name: str) -> list[Any]:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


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


class BagReader:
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
        self._files: list[_McapFile] = []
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

    # -- context manager -------------------------------------------------------------------

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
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
            self._files = [_McapFile(path)]
            return self._merge(path, [path.name], None, [])
        meta_path = path / "metadata.yaml"
        if meta_path.exists():
            meta = _read_metadata(meta_path)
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
            self._files.append(_McapFile(path / name))
        return self._merge(path, names, meta, problems)

    def _merge(self, path: Path, names: list[str], meta: _Metadata | None, problems: list[str]) -> BagInfo:
        """Combine per-file statistics (authoritative) with metadata.yaml (names, QoS, order)."""
        channels: dict[str, _Channel] = {}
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
        channels: dict[str, _Channel],
        counts: dict[str, int],
        meta: _Metadata | None,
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

    def _compare(self, meta: _Metadata, total: int, start: int, duration: int, problems: list[str]) -> None:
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


def _merge_sources(sources: list[Iterator[_Msg]]) -> Iterator[_Msg]:
    """k-way merge by log time; a failing source stops, the others go on, its error comes last."""
    if len(sources) == 1:
        yield from sources[0]
        return
    heap: list[tuple[int, int, int, _Msg]] = []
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


# --------------------------------------------------------------------------------------------
# ros2 bag info
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# Writer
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


def _qos_list(text: str, topic: str) -> list[Any]:
    """offered_qos_profiles YAML text as the list metadata.yaml v9 stores (enums as names)."""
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


@dataclass
class _WriterTopic:
    channel_id: int
    type: str
    qos: str
    count: int = 0


def _compression() -> Any:
    """The best chunk compression mcap can write without extra packages."""
    from mcap import writer as mcap_writer

    if getattr(mcap_writer, "zstandard", None) is not None:
        return mcap_writer.CompressionType.ZSTD
    if getattr(mcap_writer, "lz4", None) is not None:
        return mcap_writer.CompressionType.LZ4
    return mcap_writer.CompressionType.NONE


def _check_time(name: str, value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= _U64_MAX:
        raise ValueError(f"{name} must be an integer number of nanoseconds in [0, 2**64), got {value!r}")
    return value


class BagWriter:
    """Write a rosbag2 bag directory ``path/`` holding ``path/<name>_0.mcap`` and ``metadata.yaml``.

    Args:
        path: the bag directory to create.
        storage: only ``"mcap"``.
        overwrite: replace an existing bag directory (one holding only ``.mcap`` files and
            ``metadata.yaml``); anything else at ``path`` is never deleted.
        chunk_size: uncompressed bytes per chunk; at most this much is lost if the process dies.
        compression: ``"zstd"``, ``"lz4"``, ``"none"``, or ``None`` for the best available.
        ros_distro: written to metadata; default ``$ROS_DISTRO`` or ``"jazzy"``.

    Raises:
        BagExistsError: ``path`` exists and may not or cannot be replaced.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        storage: str = "mcap",
        overwrite: bool = False,
        *,
        chunk_size: int = 1024 * 1024,
        compression: str | None = None,
        ros_distro: str | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        if storage != "mcap":
            raise BagError(f"storage {storage!r} is not supported (only 'mcap')")
        self.path = Path(path)
        self._prepare_directory(overwrite)
        self.file_name = f"{self.path.name}_0.mcap"
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression is not None and compression not in kinds:
            raise BagError(f"compression {compression!r} is not one of {sorted(kinds)}")
        self._ros_distro = ros_distro or os.environ.get("ROS_DISTRO") or "jazzy"
        self._topics: dict[str, _WriterTopic] = {}
        self._schemas: dict[str, int] = {}
        self._start: int | None = None
        self._end: int | None = None
        self._closed = False
        self._file = open(self.path / self.file_name, "wb")  # noqa: SIM115 - closed by close()
        self._mcap = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=_compression() if compression is None else kinds[compression],
            enable_crcs=True,
        )
        self._mcap.start(profile="ros2", library="msg_tools (mcap python)")
        self._flushed = self._file.tell()

    def _prepare_directory(self, overwrite: bool) -> None:
        path = self.path
        if path.exists() or path.is_symlink():
            if not overwrite:
                raise BagExistsError(f"{path}: already exists (pass overwrite=True to replace a bag)")
            entries = list(path.iterdir()) if path.is_dir() and not path.is_symlink() else None
            if entries is None or any(
                not e.is_file() or not (e.suffix == ".mcap" or e.name == "metadata.yaml") for e in entries
            ):
                raise BagExistsError(f"{path}: exists and is not a bag directory; refusing to delete it")
            shutil.rmtree(path)
        path.mkdir(parents=True)

    # -- context manager -------------------------------------------------------------------

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- writing ---------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path}: writer is closed")

    def add_topic(
        self, name: str, type_name: str, offered_qos_profiles: str = "", *, definition: str | None = None
    ) -> None:
        """Declare topic ``name`` of ``type_name`` (``pkg/msg/Type`` or ``pkg/Type``).

        The schema is the complete ``ros2msg`` definition (:func:`message_definition`), or
        ``definition`` when given (for types not installed here). Adding a topic again with the
        same type does nothing.

        Raises:
            BagError: the topic exists with another type, or the QoS text is not a YAML list.
            UnknownMessageTypeError: no definition can be found for the type.
        """
        self._check_open()
        type_ = normalize_type_name(type_name)
        if name in self._topics:
            if self._topics[name].type != type_:
                raise BagError(f"topic {name!r} already added with type {self._topics[name].type}")
            return
        _qos_list(offered_qos_profiles, name)
        schema_id = self._schemas.get(type_)
        if schema_id is None:
            text = message_definition(type_) if definition is None else definition
            schema_id = self._mcap.register_schema(name=type_, encoding="ros2msg", data=text.encode())
            self._schemas[type_] = schema_id
        metadata = {"offered_qos_profiles": offered_qos_profiles, "topic_type_hash": ""}
        channel_id = self._mcap.register_channel(
            topic=name, message_encoding="cdr", schema_id=schema_id, metadata=metadata
        )
        self._topics[name] = _WriterTopic(channel_id, type_, offered_qos_profiles)
        self._flush_chunks()

    def write(self, topic: str, data: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write ``data`` (serialised ``bytes`` or an rclpy message) on ``topic``.

        A message is serialised with :func:`msg_tools.typesupport.serialize` (rclpy, cut to its
        exact CDR length). A message object on a topic not yet added adds it with its type.

        Raises:
            BagError: unknown topic for raw bytes, or a message of the wrong type.
            ValueError: a time outside ``[0, 2**64)``.
        """
        if isinstance(data, (bytes, bytearray, memoryview)):
            self.write_raw(topic, bytes(data), log_time_ns, publish_time_ns)
            return
        self._check_open()
        type_ = type_name_of(data)
        if topic not in self._topics:
            self.add_topic(topic, type_)
        elif self._topics[topic].type != type_:
            raise BagError(f"topic {topic!r} has type {self._topics[topic].type}, got a {type_}")
        self.write_raw(topic, serialize(data), log_time_ns, publish_time_ns)

    def write_raw(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write already serialised CDR ``data`` on an added ``topic``."""
        self._check_open()
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f"topic {topic!r} was not added; call add_topic() first")
        log_time = _check_time("log_time_ns", log_time_ns)
        publish_time = log_time if publish_time_ns is None else _check_time("publish_time_ns", publish_time_ns)
        self._mcap.add_message(
            channel_id=entry.channel_id,
            log_time=log_time,
            data=bytes(data),
            publish_time=publish_time,
            sequence=entry.count & 0xFFFFFFFF,
        )
        entry.count += 1
        self._start = log_time if self._start is None else min(self._start, log_time)
        self._end = log_time if self._end is None else max(self._end, log_time)
        self._flush_chunks()

    def _flush_chunks(self) -> None:
        """Hand every finished chunk to the OS at once (crash recovery)."""
        position = self._file.tell()
        if position != self._flushed:
            self._file.flush()
            self._flushed = position

    # -- closing ---------------------------------------------------------------------------

    def metadata(self) -> dict[str, Any]:
        """The ``metadata.yaml`` content for what has been written so far (version 9)."""
        start = self._start or 0
        duration = (self._end or 0) - start
        total = sum(t.count for t in self._topics.values())
        topics = [
            {
                "topic_metadata": {
                    "name": name,
                    "type": t.type,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": _qos_list(t.qos, name),
                    "type_description_hash": "",
                },
                "message_count": t.count,
            }
            for name, t in self._topics.items()
        ]
        return {
            "rosbag2_bagfile_information": {
                "version": METADATA_VERSION,
                "storage_identifier": "mcap",
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": total,
                "topics_with_message_count": topics,
                "compression_format": "",
                "compression_mode": "",
                "relative_file_paths": [self.file_name],
                "files": [
                    {
                        "path": self.file_name,
                        "starting_time": {"nanoseconds_since_epoch": start},
                        "duration": {"nanoseconds": duration},
                        "message_count": total,
                    }
                ],
                "custom_data": None,
                "ros_distro": self._ros_distro,
            }
        }

    def close(self) -> None:
        """Finish the MCAP file (summary, index) and write ``metadata.yaml`` (idempotent)."""
        if self._closed:
            return
        self._closed = True
        metadata = self.metadata()
        try:
            inner = yaml.safe_dump(metadata["rosbag2_bagfile_information"], sort_keys=False)
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": inner})
            self._mcap.finish()
        finally:
            self._file.close()
            _write_text_atomic(self.path / "metadata.yaml", yaml.safe_dump(metadata, sort_keys=False))


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
