"""Pairing of the right and left tactile streams by header stamp (pure Python, no ROS import).

The matching follows ROS 2 message_filters' Python ``ApproximateTimeSynchronizer`` (two inputs):

* each input keeps a queue ``{stamp: message}`` of at most ``queue_size`` entries; the new message
  is stored first and, on overflow, the oldest entry is dropped;
* the new message is matched with the queued message of the other input whose stamp is nearest to
  its own, provided the difference is strictly below the slop (message_filters keeps candidates
  with ``|difference| <= slop`` and then demands ``max - min < slop``, so a difference of exactly
  the slop never pairs, and ``slop_ns = 0`` pairs nothing); on a tie the candidate queued first
  wins (message_filters sorts the candidates stably by distance, in queue order);
* the matched pair is emitted and both messages leave their queues.

Where we deliberately differ, because every output must be monotonic in time and nothing may be
silently merged or lost without a count (message_filters overwrites a queued message with the same
stamp, accepts messages in any order and can emit a pair older than the previous one):

* ``duplicate``: a stamp equal to one queued on that stream, to the newest accepted on it, or to the
  one it gave to the last emitted pair is rejected (message_filters would replace the queued
  message). A repeat of an older emitted stamp is counted ``out_of_order``: telling it apart
  would need the stream's whole history.
* ``out_of_order``: a stamp older than the newest accepted one on the same stream is rejected.
* ``late``: a stamp older than or equal to the last emitted pair's stamp is rejected.
* ``unpaired``: when a pair is emitted, queued messages older than it (on either stream) could only
  give a pair that goes back in time on their stream: they are discarded. These, queue-overflow
  drops and messages cleared by :meth:`ApproximateTimePairer.reset` or by a smaller queue in
  :meth:`ApproximateTimePairer.set_params` are counted ``unpaired``.

So every message is accounted for: received = 2 paired + duplicate + out_of_order + late + unpaired
+ pending. The pair's stamp is the later of its two stamps: estimates at that time need no
extrapolation beyond a measurement.
"""

from __future__ import annotations

import dataclasses
import enum
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ApproximateTimePairer",
    "Pair",
    "PairingCounters",
    "Rejection",
    "Side",
]

T = TypeVar("T")


class Side(enum.IntEnum):
    """Which tactile stream a message belongs to."""

    RIGHT = 0
    LEFT = 1


class Rejection(enum.StrEnum):
    """Why :meth:`ApproximateTimePairer.add` refused a message (the value names its counter)."""

    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    LATE = "late"


@dataclass(frozen=True)
class Pair(Generic[T]):
    """A right and a left message whose stamps differ by less than the slop.

    Attributes:
        stamp_ns: the pair's time, max(right_stamp_ns, left_stamp_ns).
        right_stamp_ns, left_stamp_ns: the members' header stamps (ns).
        right, left: the members themselves.
    """

    stamp_ns: int
    right_stamp_ns: int
    left_stamp_ns: int
    right: T
    left: T


@dataclass
class PairingCounters:
    """Running message counts since construction (kept by :meth:`ApproximateTimePairer.reset`)."""

    received_right: int = 0
    received_left: int = 0
    paired: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    late: int = 0
    unpaired: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name, e.g. for a diagnostics message."""
        return dataclasses.asdict(self)


def _check_params(queue_size: int, slop_ns: int) -> None:
    """Raise ValueError, naming the field, unless queue_size >= 1 and slop_ns >= 0 are ints."""
    if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
        raise ValueError(f"queue_size must be an integer >= 1, got {queue_size!r}")
    if isinstance(slop_ns, bool) or not isinstance(slop_ns, int) or slop_ns < 0:
        raise ValueError(f"slop_ns must be an integer >= 0 ns, got {slop_ns!r}")


class ApproximateTimePairer(Generic[T]):
    """Pairs right and left messages by stamp (see the module docstring). Thread-safe.

    Attributes:
        counters: the running counts; read them, don't write them.
    """

    def __init__(self, queue_size: int, slop_ns: int) -> None:
        """Args: queue_size: messages kept per stream (>= 1); slop_ns: max stamp difference (ns)."""
        _check_params(queue_size, slop_ns)
        self._queue_size = queue_size
        self._slop_ns = slop_ns
        self.counters = PairingCounters()
        self._lock = threading.Lock()
        self._queues: tuple[dict[int, T], dict[int, T]] = ({}, {})
        self._newest: list[int | None] = [None, None]
        self._last_pair: Pair[T] | None = None

    @property
    def queue_size(self) -> int:
        """Messages kept per stream."""
        return self._queue_size

    @property
    def slop_ns(self) -> int:
        """Stamps of a pair differ by strictly less than this (ns)."""
        return self._slop_ns

    def add(self, side: Side, stamp_ns: int, item: T) -> tuple[list[Pair[T]], str | None]:
        """Offer one message; return the pairs it completes (0 or 1) and the rejection reason or None."""
        side = Side(side)
        with self._lock:
            self._count_received(side)
            reason = self._rejection(side, stamp_ns)
            if reason is not None:
                setattr(self.counters, reason, getattr(self.counters, reason) + 1)
                return [], reason
            self._enqueue(side, stamp_ns, item)
            pair = self._match(side, stamp_ns)
            return ([] if pair is None else [pair]), None

    def add_run(self, sides: NDArray[np.integer], stamps_ns: NDArray[np.int64], item: Callable[[int], T]) -> int:
        """Offer messages while they pair two by two; return how many were taken (an even number).

        The fast path of a bag's two streams: with both queues empty, messages ``2k`` and ``2k + 1``
        pair at once when they come from different sides, their stamps differ by less than the slop
        and both are newer than every stamp seen so far (so neither is a duplicate, out of order or
        late). Taking the longest prefix of such couples does exactly what :meth:`add` would do for
        each of its messages: pair ``k`` is (message ``2k``, message ``2k + 1``) at the later stamp,
        and nothing is queued or dropped. The caller offers the rest with :meth:`add`.

        Args:
            sides: :class:`Side` of each message (M,).
            stamps_ns: their stamps (M,).
            item: the item of message ``i`` (asked for the last pair's two only).
        """
        with self._lock:
            if self._queues[0] or self._queues[1] or self._slop_ns <= 0:
                return 0
            couples = len(stamps_ns) // 2
            first, second = stamps_ns[0 : 2 * couples : 2], stamps_ns[1 : 2 * couples : 2]
            pair_ns = np.maximum(first, second)
            seen = [s for s in (*self._newest, self._last_pair and self._last_pair.stamp_ns) if s is not None]
            before = np.concatenate(([max(seen) if seen else np.iinfo(np.int64).min], pair_ns[:-1]))
            ok = (sides[0 : 2 * couples : 2] != sides[1 : 2 * couples : 2]) & (np.abs(first - second) < self._slop_ns)
            ok &= np.minimum(first, second) > before
            taken = couples if ok.all() else int(np.argmin(ok))
            if taken == 0:
                return 0
            right_count = int(np.count_nonzero(sides[: 2 * taken] == Side.RIGHT))
            self.counters.received_right += right_count
            self.counters.received_left += 2 * taken - right_count
            self.counters.paired += taken
            last = 2 * taken - 2
            right_at = last if sides[last] == Side.RIGHT else last + 1
            left_at = 2 * last + 1 - right_at
            right_ns, left_ns = int(stamps_ns[right_at]), int(stamps_ns[left_at])
            self._newest = [right_ns, left_ns]
            self._last_pair = Pair(max(right_ns, left_ns), right_ns, left_ns, item(right_at), item(left_at))
            return 2 * taken

    def reset(self) -> None:
        """Forget queues and stamps (for time jumps); the cleared messages count as unpaired."""
        with self._lock:
            for queue in self._queues:
                self.counters.unpaired += len(queue)
                queue.clear()
            self._newest = [None, None]
            self._last_pair = None

    def pending(self) -> tuple[int, int]:
        """Messages queued (right, left)."""
        with self._lock:
            return len(self._queues[Side.RIGHT]), len(self._queues[Side.LEFT])

    def set_params(self, queue_size: int, slop_ns: int) -> None:
        """Change the parameters at run time (validated first); a smaller queue drops the oldest."""
        _check_params(queue_size, slop_ns)
        with self._lock:
            self._queue_size, self._slop_ns = queue_size, slop_ns
            for queue in self._queues:
                self._trim(queue)

    def _count_received(self, side: Side) -> None:
        """Count one message received on ``side``."""
        if side is Side.RIGHT:
            self.counters.received_right += 1
        else:
            self.counters.received_left += 1

    def _rejection(self, side: Side, stamp_ns: int) -> Rejection | None:
        """Why the message must be refused, or None (checked in this order)."""
        newest = self._newest[side]
        if stamp_ns in self._queues[side] or stamp_ns == newest or stamp_ns == self._last_member(side):
            return Rejection.DUPLICATE
        if newest is not None and stamp_ns < newest:
            return Rejection.OUT_OF_ORDER
        if self._last_pair is not None and stamp_ns <= self._last_pair.stamp_ns:
            return Rejection.LATE
        return None

    def _last_member(self, side: Side) -> int | None:
        """The stamp ``side`` gave to the last emitted pair, if any."""
        if self._last_pair is None:
            return None
        return self._last_pair.right_stamp_ns if side is Side.RIGHT else self._last_pair.left_stamp_ns

    def _enqueue(self, side: Side, stamp_ns: int, item: T) -> None:
        """Store an accepted message, dropping the oldest on overflow (as message_filters)."""
        self._queues[side][stamp_ns] = item
        self._newest[side] = stamp_ns
        self._trim(self._queues[side])

    def _trim(self, queue: dict[int, T]) -> None:
        """Drop the oldest entries beyond queue_size (insertion order is stamp order)."""
        while len(queue) > self._queue_size:
            del queue[next(iter(queue))]
            self.counters.unpaired += 1

    def _match(self, side: Side, stamp_ns: int) -> Pair[T] | None:
        """Pair the new message with the nearest queued one of the other stream, if within slop."""
        other = self._queues[1 - side]
        nearest = min(other, key=lambda s: abs(s - stamp_ns), default=None)
        if nearest is None or abs(nearest - stamp_ns) >= self._slop_ns:
            return None
        items = {side: self._queues[side].pop(stamp_ns), 1 - side: other.pop(nearest)}
        stamps = {side: stamp_ns, 1 - side: nearest}
        pair = Pair(
            stamp_ns=max(stamp_ns, nearest),
            right_stamp_ns=stamps[Side.RIGHT],
            left_stamp_ns=stamps[Side.LEFT],
            right=items[Side.RIGHT],
            left=items[Side.LEFT],
        )
        self._emit(pair)
        return pair

    def _emit(self, pair: Pair[T]) -> None:
        """Record an emitted pair and discard queued messages older than it."""
        self.counters.paired += 1
        self._last_pair = pair
        for queue in self._queues:
            for stamp in [s for s in queue if s < pair.stamp_ns]:
                del queue[stamp]
                self.counters.unpaired += 1
