"""What the transport lost on the way: gaps in a publisher's sequence numbers.

DDS numbers every sample a writer publishes (``publication_sequence_number`` in the message info
rclpy passes to a subscription callback, or with ``raw=True``). A best-effort subscriber that
overflows its queue, or a transport that drops samples, loses them silently; the numbers show the
gap. Meaningful with one publisher per topic: a number that does not increase is another (or a
restarted) publisher, and counting restarts from it.
"""

from __future__ import annotations

from typing import Any

__all__ = ["SequenceGaps"]


class SequenceGaps:
    """Counts the samples missing between the sequence numbers seen (``lost``)."""

    __slots__ = ("_last", "lost")

    def __init__(self) -> None:
        self.lost = 0
        self._last: int | None = None

    def see(self, info: dict[str, Any]) -> None:
        """Take the message info of one received sample (an rmw without sequence numbers: no-op)."""
        sequence = info.get("publication_sequence_number") if isinstance(info, dict) else None
        if not sequence:
            return
        last, self._last = self._last, sequence
        if last is not None and sequence > last + 1:
            self.lost += sequence - last - 1
