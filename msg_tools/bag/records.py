"""The MCAP record layer: bytes -> typed records, by hand, bounds-checked.

Why a parser of our own rather than :mod:`mcap`'s readers (``SeekingReader``, ``StreamReader``),
for the summary as for the data:

* **Damage recovery.** A bag recorded by a process that died, or copied off a failing disk, is
  truncated or has a corrupt chunk. mcap's readers raise at the first bad byte and give no way to
  keep what came before; here every record is checked against the bytes actually there, a cut
  final chunk still yields its complete message records, and the caller learns how many intact
  messages came before the damage (:class:`~msg_tools.errors.BagCorruptError`).
* **Bounded decompression.** A chunk header states its uncompressed size; mcap decompresses whole
  (``lz4.frame.decompress`` has no bound at all), so 20 kB of crafted zstd can claim 600 MB. Here
  decompression stops one byte past the stated size, and more is damage (:func:`decompress`).
* **One parser.** The summary (schemas, channels, statistics, chunk indexes) goes through the same
  bounds-checked cursor as the data section, so a damaged summary is recognised as damage (and the
  index rebuilt by scanning) the same way a damaged chunk is.

What is public in mcap is used: the opcodes (:class:`mcap.opcode.Opcode`) and, for writing,
:class:`mcap.writer.Writer`. Decompression calls ``zstandard``/``lz4`` (the modules mcap itself
uses) directly, since mcap has no public bounded decompression. The names here are internal to
:mod:`msg_tools.bag`; its ``__init__`` holds the public API.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from mcap.opcode import Opcode

from msg_tools.errors import BagError, UnknownMessageTypeError
from msg_tools.typesupport import normalize_type_name

__all__ = [
    "FOOTER",
    "MAGIC",
    "MAX_RECORD",
    "RECORD_HEADER",
    "SUMMARY_OPCODES",
    "Channel",
    "ChunkIndex",
    "DamageError",
    "Message",
    "RecordTables",
    "Statistics",
    "chunk_data",
    "decompress",
    "lenient_type",
    "message_positions",
    "opcode_name",
    "parse_channel",
    "parse_chunk_index",
    "parse_schema",
    "parse_statistics",
    "records",
]

MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes an MCAP file starts and ends with (MCAP specification, version 0)."""
RECORD_HEADER = struct.Struct("<BQ")  # opcode, body length
MESSAGE_HEADER = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
FOOTER = struct.Struct("<BQQQI")  # opcode + length + summary_start + summary_offset_start + crc
MAX_RECORD = 1 << 30
"""The longest record (bytes) read whole; a longer one is taken as damage."""
LAST_SPEC_OPCODE = max(Opcode)
"""Opcodes above this and below 0x80 are invalid; 0x80 and above are user records (skipped)."""
SUMMARY_OPCODES = frozenset(
    {
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.STATISTICS,
        Opcode.CHUNK_INDEX,
        Opcode.ATTACHMENT_INDEX,
        Opcode.METADATA_INDEX,
        Opcode.SUMMARY_OFFSET,
    }
)
"""The records a summary section may hold (MCAP specification, "Summary Section")."""


class DamageError(Exception):
    """The MCAP bytes are not what they should be (the callers turn it into BagCorruptError)."""


def opcode_name(opcode: int) -> str:
    """The record kind of ``opcode`` as the MCAP specification names it (``ChunkIndex``), or its hex value."""
    try:
        return "".join(part.capitalize() for part in Opcode(opcode).name.split("_"))
    except ValueError:
        return f"0x{opcode:02x}"


class Channel(NamedTuple):
    """A channel as the reader needs it: topic, normalised type name, message encoding, QoS text."""

    topic: str
    type: str
    encoding: str
    qos: str


class Message(NamedTuple):
    """One message record: times (ns), its channel, the serialised payload."""

    log_time: int
    publish_time: int
    channel: Channel
    data: bytes


@dataclass(frozen=True)
class Statistics:
    """The Statistics record: message count and time span, message counts per channel id."""

    message_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: dict[int, int]


@dataclass(frozen=True)
class ChunkIndex:
    """A ChunkIndex record: where a chunk is, what times and channels it holds."""

    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int
    channel_ids: frozenset[int]


class Cursor:
    """Bounds-checked little-endian reader over a bytes buffer."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: bytes, pos: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def take(self, size: int) -> bytes:
        if size < 0 or self.pos + size > self.end:
            raise DamageError(f"field of {size} bytes overruns its record")
        out = self.buf[self.pos : self.pos + size]
        self.pos += size
        return out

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
            raise DamageError(f"invalid UTF-8 in a string field: {exc}") from None

    def sub(self) -> Cursor:
        """A cursor over the next length-prefixed (uint32 bytes) field, which this one skips."""
        size = self.u32()
        sub = Cursor(self.buf, self.pos, self.pos + size)
        if sub.end > self.end:
            raise DamageError("map field overruns its record")
        self.pos = sub.end
        return sub

    def string_map(self) -> dict[str, str]:
        """A ``map<string, string>`` (channel metadata)."""
        return self._map(Cursor.string, Cursor.string)

    def id_map(self) -> dict[int, int]:
        """A ``map<uint16, uint64>`` (channel id -> count or offset)."""
        return self._map(Cursor.u16, Cursor.u64)

    def _map(self, key: Callable[[Cursor], Any], value: Callable[[Cursor], Any]) -> dict[Any, Any]:
        sub, out = self.sub(), {}
        while sub.pos < sub.end:
            item = key(sub)
            out[item] = value(sub)
        return out


def lenient_type(name: str) -> str:
    """``pkg/msg/Type`` if ``name`` is a valid type name, else ``name`` unchanged."""
    try:
        return normalize_type_name(name)
    except UnknownMessageTypeError:
        return name


def parse_schema(body: bytes) -> tuple[int, str]:
    """(schema id, type name) of a Schema record body."""
    cur = Cursor(body)
    schema_id = cur.u16()
    name = cur.string()
    cur.string()  # encoding
    return schema_id, name


def parse_channel(body: bytes, schemas: Mapping[int, str]) -> tuple[int, Channel]:
    """(channel id, channel) of a Channel record body; its schema must be in ``schemas``."""
    cur = Cursor(body)
    channel_id, schema_id = cur.u16(), cur.u16()
    topic, encoding = cur.string(), cur.string()
    metadata = cur.string_map()
    if schema_id and schema_id not in schemas:
        raise DamageError(f"channel {topic!r} refers to unknown schema id {schema_id}")
    type_ = lenient_type(schemas[schema_id]) if schema_id else ""
    return channel_id, Channel(topic, type_, encoding, metadata.get("offered_qos_profiles", ""))


def parse_statistics(body: bytes) -> Statistics:
    """A Statistics record body."""
    cur = Cursor(body)
    message_count = cur.u64()
    cur.take(2 + 4 * 4)  # schema, channel, attachment, metadata and chunk counts
    start, end = cur.u64(), cur.u64()
    return Statistics(message_count, start, end, cur.id_map())


def parse_chunk_index(body: bytes) -> ChunkIndex:
    """A ChunkIndex record body (the fields the reader uses)."""
    cur = Cursor(body)
    start, end, offset, length = cur.u64(), cur.u64(), cur.u64(), cur.u64()
    channel_ids = frozenset(cur.id_map())
    cur.u64()  # message index length
    cur.string()  # compression
    cur.take(16)  # compressed and uncompressed size
    return ChunkIndex(start, end, offset, length, channel_ids)


def decompress(compression: str, data: bytes, whole: bool, size: int) -> bytes:
    """Decompress chunk data; for a truncated chunk (``whole`` false) return the decodable prefix.

    The output is bounded by the chunk header's uncompressed ``size`` (at most :data:`MAX_RECORD`):
    a damaged or crafted chunk that would inflate beyond it (a "zip bomb": 20 kB of zstd can claim
    600 MB) is damage, found after decompressing one byte more than it may hold, never by
    inflating all of it.
    """
    if compression == "":
        return data
    limit = min(size, MAX_RECORD)
    try:
        if compression == "zstd":
            import zstandard

            out = _read_at_most(zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)).read, limit + 1)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=limit + 1)
        else:
            raise DamageError(f"unknown chunk compression {compression!r}")
    except ImportError as exc:
        raise BagError(f"cannot read {compression} chunks: {exc}") from None
    except DamageError:
        raise
    except Exception as exc:
        if whole:
            raise DamageError(f"chunk does not decompress ({compression}): {exc}") from None
        return b""
    if len(out) > limit:
        if whole:
            raise DamageError(f"chunk decompresses to more than the {size} bytes its header says")
        return out[:limit]
    return out


def _read_at_most(read: Callable[[int], bytes], limit: int) -> bytes:
    """Call ``read(n)`` until it returns nothing or ``limit`` bytes have come."""
    parts, total = [], 0
    while total < limit:
        part = read(min(1 << 20, limit - total))
        if not part:
            break
        parts.append(part)
        total += len(part)
    return b"".join(parts)


def chunk_data(content: bytes, whole: bool) -> bytes:
    """The uncompressed records of a Chunk record body (a prefix of it when not ``whole``)."""
    cur = Cursor(content)
    try:
        cur.take(16)  # message start and end time
        size, crc = cur.u64(), cur.u32()
        compression = cur.string()
        length = cur.u64()
    except DamageError:
        if whole:
            raise
        return b""
    if not whole:
        return decompress(compression, content[cur.pos : cur.pos + length], whole=False, size=size)
    if length != cur.end - cur.pos:
        raise DamageError("chunk data length disagrees with the chunk record length")
    data = decompress(compression, content[cur.pos :], whole=True, size=size)
    if len(data) != size:
        raise DamageError(f"chunk decompresses to {len(data)} bytes, its header says {size}")
    if crc and zlib.crc32(data) != crc:
        raise DamageError("chunk CRC mismatch: chunk data is corrupt")
    return data


def records(data: bytes, whole: bool) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the records in uncompressed chunk data; stops at a cut if not ``whole``."""
    pos, size = 0, len(data)
    while pos < size:
        if size - pos < RECORD_HEADER.size:
            if whole:
                raise DamageError("chunk ends inside a record header")
            return
        opcode, length = RECORD_HEADER.unpack_from(data, pos)
        if length > size - pos - RECORD_HEADER.size:
            if whole:
                raise DamageError(f"{opcode_name(opcode)} record overruns its chunk")
            return
        pos += RECORD_HEADER.size
        yield opcode, data[pos : pos + length]
        pos += length


def message_positions(data: bytes, whole: bool, on_record: Callable[[int, bytes], object]) -> list[int]:
    """Offsets of the Message records in uncompressed chunk data, in file order; the other records
    go to ``on_record(opcode, body)``. Stops at a cut if not ``whole`` (as :func:`records`).

    Records are walked one by one, except where message records repeat a short pattern of lengths
    (a recorder's few channels, each of fixed size): there the pattern is extended to the end of the
    chunk and every predicted record header is checked with numpy; the walk goes on from the first
    one that does not hold.
    """
    positions: list[int] = []
    unpack, head = RECORD_HEADER.unpack_from, RECORD_HEADER.size
    pos, size = 0, len(data)
    message = Opcode.MESSAGE
    lengths: list[int] = []  # of the message records since the last other record
    while pos < size:
        if len(lengths) >= _PATTERN_AFTER:
            pos = _extend_pattern(data, pos, lengths, positions)
            lengths = []
            if pos >= size:
                break
        if size - pos < head:
            if whole:
                raise DamageError("chunk ends inside a record header")
            break
        opcode, length = unpack(data, pos)
        end = pos + head + length
        if end > size:
            if whole:
                raise DamageError(f"{opcode_name(opcode)} record overruns its chunk")
            break
        if opcode == message:
            positions.append(pos)
            lengths.append(length)
        else:
            on_record(opcode, data[pos + head : end])
            lengths = []
        pos = end
    return positions


_PATTERN_AFTER = 32  # message records walked before a repeating pattern is tried


def _extend_pattern(data: bytes, pos: int, lengths: list[int], positions: list[int]) -> int:
    """If the last records' lengths repeat with a period of 1-4, take the records that continue the
    pattern from ``pos`` (each header checked); returns where the walk goes on."""
    import numpy as np

    for period in (1, 2, 3, 4):
        pattern = lengths[-period:]
        if lengths[-4 * period :] != pattern * 4:
            continue
        sizes = np.array([RECORD_HEADER.size + n for n in pattern], dtype=np.int64)
        span = int(sizes.sum())
        rounds = (len(data) - pos) // span + 1
        starts = pos + np.concatenate(([0], np.cumsum(sizes)[:-1]))
        predicted = (starts[None, :] + span * np.arange(rounds)[:, None]).ravel()
        expected = np.tile(np.array(pattern, dtype=np.int64), rounds)
        fits = predicted + sizes[np.arange(predicted.size) % period] <= len(data)
        predicted, expected = predicted[fits], expected[fits]
        if predicted.size == 0:
            return pos
        buf = np.frombuffer(data, dtype=np.uint8)
        opcodes = buf[predicted]
        found = buf[predicted[:, None] + np.arange(1, 9)].view("<u8")[:, 0]
        good = (opcodes == Opcode.MESSAGE) & (found == expected.astype(np.uint64))
        taken = predicted.size if good.all() else int(np.argmin(good))
        positions.extend(predicted[:taken].tolist())
        if taken == 0:
            return pos
        last = int(predicted[taken - 1])
        return last + RECORD_HEADER.size + int(expected[taken - 1])
    return pos


class RecordTables:
    """Schema and channel tables being built while reading records."""

    def __init__(self, schemas: Mapping[int, str] | None = None, channels: Mapping[int, Channel] | None = None) -> None:
        self.schemas: dict[int, str] = dict(schemas or {})
        self.channels: dict[int, Channel] = dict(channels or {})

    def message(self, body: bytes) -> Message:
        if len(body) < MESSAGE_HEADER.size:
            raise DamageError("message record is too short")
        channel_id, _sequence, log_time, publish_time = MESSAGE_HEADER.unpack_from(body)
        channel = self.channels.get(channel_id)
        if channel is None:
            raise DamageError(f"message refers to unknown channel id {channel_id}")
        return Message(log_time, publish_time, channel, body[MESSAGE_HEADER.size :])

    def record(self, opcode: int, body: bytes) -> Message | None:
        """Take in a Schema/Channel record, or return the message of a Message record."""
        if opcode == Opcode.MESSAGE:
            return self.message(body)
        if opcode == Opcode.SCHEMA:
            schema_id, name = parse_schema(body)
            self.schemas[schema_id] = name
        elif opcode == Opcode.CHANNEL:
            channel_id, channel = parse_channel(body, self.schemas)
            self.channels[channel_id] = channel
        elif opcode < 0x80:
            raise DamageError(f"unexpected {opcode_name(opcode)} record inside a chunk")
        return None

    def chunk_positions(self, content: bytes, whole: bool) -> tuple[bytes, list[int]]:
        """A chunk's uncompressed data and the offsets of its Message records (the other records
        taken in as :meth:`record` does)."""
        data = chunk_data(content, whole)
        return data, message_positions(data, whole, self.record)

    def chunk(self, content: bytes, whole: bool) -> list[Message]:
        """The messages of a chunk, sorted by log time (stable)."""
        out = []
        for opcode, body in records(chunk_data(content, whole), whole):
            msg = self.record(opcode, body)
            if msg is not None:
                out.append(msg)
        out.sort(key=lambda m: m.log_time)
        return out
