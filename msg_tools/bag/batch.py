"""Messages a chunk at a time, as arrays: :class:`MessageBatch` (what :meth:`BagReader.batches` yields).

A tool that processes every message of a bag (``msg_tools estimate``) spends more time making one
:class:`RawMessage` per message than reading the bag. A batch is one decompressed chunk (or a group
of chunks that overlap in time) with its messages' topics, times and payload positions as numpy
arrays, in the order :meth:`BagReader.messages` gives them; payloads stay where they are in the
chunk's bytes until asked for.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from msg_tools.bag.records import DamageError

__all__ = ["MessageBatch", "RawMessage", "read_u64"]

_MESSAGE_HEAD = 9 + 22  # record header (opcode, length) + channel id, sequence, log and publish times


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One serialised message as stored in the bag."""

    topic: str
    type: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


def read_u64(data: NDArray[np.uint8], offsets: NDArray[np.int64]) -> NDArray[np.int64]:
    """Little-endian uint64 at each byte offset of ``data`` (values below 2**63), as int64."""
    return data[offsets[:, None] + np.arange(8)].view("<u8")[:, 0].astype(np.int64)


@dataclass(frozen=True)
class MessageBatch:
    """Messages in log-time order, sharing one bytes buffer.

    Attributes:
        buffer: the bytes the payloads are in.
        topics, types: the reader's topic names and their types; ``topic`` indexes them.
        topic: per message, its topic's index in ``topics`` (M,).
        log_time_ns, publish_time_ns: per message (M,).
        offset, size: per message, where its payload is in ``buffer`` (M,).
    """

    buffer: bytes
    topics: tuple[str, ...]
    types: tuple[str, ...]
    topic: NDArray[np.int32]
    log_time_ns: NDArray[np.int64]
    publish_time_ns: NDArray[np.int64]
    offset: NDArray[np.int64]
    size: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.topic.size)

    def data(self, index: int) -> bytes:
        """The payload of message ``index``."""
        start = int(self.offset[index])
        return bytes(self.buffer[start : start + int(self.size[index])])

    def raw(self, index: int) -> RawMessage:
        """Message ``index`` as :meth:`BagReader.messages` gives it."""
        topic = int(self.topic[index])
        return RawMessage(
            self.topics[topic],
            self.types[topic],
            self.data(index),
            int(self.log_time_ns[index]),
            int(self.publish_time_ns[index]),
        )

    def __iter__(self) -> Iterator[RawMessage]:
        for index in range(len(self)):
            yield self.raw(index)

    def topic_index(self, name: str) -> int:
        """The index of topic ``name`` in ``topics``, or -1 if the reader has no such topic."""
        try:
            return self.topics.index(name)
        except ValueError:
            return -1

    def take(self, index: ArrayLike) -> MessageBatch:
        """The messages at ``index`` (indices or a boolean mask), on the same buffer."""
        pick = np.asarray(index)
        return MessageBatch(
            self.buffer,
            self.topics,
            self.types,
            self.topic[pick],
            self.log_time_ns[pick],
            self.publish_time_ns[pick],
            self.offset[pick],
            self.size[pick],
        )

    @classmethod
    def from_messages(cls, messages: Iterable[RawMessage], topics: Sequence[str], types: Sequence[str]) -> MessageBatch:
        """A batch of ``messages`` (copied into one buffer), for sources that are not read chunk-wise."""
        items = list(messages)
        index = {name: i for i, name in enumerate(topics)}
        sizes = np.fromiter((len(m.data) for m in items), np.int64, len(items))
        offsets = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64) if items else sizes
        return cls(
            b"".join(m.data for m in items),
            tuple(topics),
            tuple(types),
            np.fromiter((index[m.topic] for m in items), np.int32, len(items)),
            np.fromiter((m.log_time_ns for m in items), np.int64, len(items)),
            np.fromiter((m.publish_time_ns for m in items), np.int64, len(items)),
            offsets,
            sizes,
        )


def chunk_table(
    data: bytes, positions: list[int]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """(channel id, log time, publish time, payload offset, payload size) of the Message records at
    ``positions`` in uncompressed chunk data (the record layer checked that each fits)."""
    pos = np.asarray(positions, dtype=np.int64)
    buf = np.frombuffer(data, dtype=np.uint8)
    lengths = read_u64(buf, pos + 1)
    if pos.size and lengths.min() < _MESSAGE_HEAD - 9:
        raise DamageError("message record is too short")
    channel = buf[pos[:, None] + np.array([9, 10])].view("<u2")[:, 0].astype(np.int64)
    log_time, publish_time = read_u64(buf, pos + 15), read_u64(buf, pos + 23)
    if pos.size and min(log_time.min(), publish_time.min()) < 0:
        raise OverflowError("message times at or beyond 2**63 ns cannot be batched")
    return channel, log_time, publish_time, pos + _MESSAGE_HEAD, lengths - 22
