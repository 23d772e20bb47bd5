"""The estimator's inputs of a bag, decoded a chunk at a time: :class:`InputDecoder`.

``msg_tools estimate`` reads the tactile messages (and ``arms/left_offset``) of a
:class:`~msg_tools.bag.MessageBatch` at once: messages of one topic and byte length are matched
against the :class:`~msg_tools.cdr_columns.FixedLayout` of the first such message (decoded by rclpy,
which proves the layout), and the stamps, angles and rates of those that match are read with
numpy. Every other message -- another shape, undecodable bytes -- goes through rclpy
(:func:`~msg_tools.bag.decode_message`) and :func:`~kinematic_estimator.conversions.tactile_to_angle`,
as before. Either way the result is what ``tactile_to_angle`` gives for each message: the same
values, and the same rejections by reason (``zero_stamp``, ``empty_position``,
``angle_out_of_range``, ``point_at_centre``), checked in the same order.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematic_estimator import conversions
from kinematic_estimator.interface import (
    CONTACT_RADIUS_FRACTION,
    LEFT_OFFSET_TOPIC,
    LEFT_OFFSET_TYPE,
    MAX_ABS_ANGLE_RAD,
    TACTILE_TOPICS,
    TACTILE_TYPES,
    absolute,
)
from msg_tools.bag import MessageBatch, decode_message
from msg_tools.cdr_columns import FixedLayout, gather_rows
from msg_tools.typesupport import get_message_class

__all__ = ["OFFSET", "DecodedInputs", "InputDecoder"]

#: The kind of an arm-offset input (tactile inputs have their :class:`Side`, 0 and 1).
OFFSET = 2
_LAYOUTS_PER_LENGTH = 4  # shapes learnt per (topic, byte length)
_STAMP = ("header.stamp.sec", "header.stamp.nanosec")


@dataclass(frozen=True)
class DecodedInputs:
    """A batch's inputs in bag order: ``kind`` (0 right, 1 left, :data:`OFFSET`), ``stamp_ns``,
    ``value`` (angle rad, or offset x m), ``second`` (measured rate rad/s, or offset y m) and
    ``has_second`` (a tactile message with a rate; always true for an offset), all (M,);
    ``rejected``: counts of tactile messages refused, by reason; ``tactile``: tactile messages read."""

    kind: NDArray[np.int8]
    stamp_ns: NDArray[np.int64]
    value: NDArray[np.float64]
    second: NDArray[np.float64]
    has_second: NDArray[np.bool_]
    rejected: dict[str, int]
    tactile: int


class InputDecoder:
    """Reads the tactile and offset inputs of batches of one bag (``input_mode``: angle or point)."""

    def __init__(
        self, input_mode: str, arm_radius_m: float, where: object = "", topic: Callable[[str], str] = absolute
    ) -> None:
        """``topic`` gives the bag topic of each of the node's input names (its remapping)."""
        right, left = (topic(t) for t in TACTILE_TOPICS[input_mode])
        self.point_mode = input_mode == "point"
        self._kinds = {right: 0, left: 1, topic(LEFT_OFFSET_TOPIC): OFFSET}
        self._classes = {
            0: get_message_class(TACTILE_TYPES[input_mode]),
            1: get_message_class(TACTILE_TYPES[input_mode]),
            OFFSET: get_message_class(LEFT_OFFSET_TYPE),
        }
        self._arm_radius_m = arm_radius_m
        self._min_radius_m = CONTACT_RADIUS_FRACTION * arm_radius_m
        self._where = where
        self._layouts: dict[tuple[str, int], list[FixedLayout]] = {}
        self.exact_reads = 0  # messages read through rclpy (no matching layout)

    def inputs(self, batch: MessageBatch) -> NDArray[np.bool_]:
        """Which messages of ``batch`` are inputs (tactile or offset)."""
        wanted = [batch.topic_index(name) for name in self._kinds]
        return np.isin(batch.topic, [w for w in wanted if w >= 0])

    def decode(self, batch: MessageBatch) -> DecodedInputs:
        """The inputs of ``batch`` (all its messages must be inputs: see :meth:`inputs`), in order.

        Raises:
            MessageDecodeError: bytes that rclpy cannot deserialise as the topic's type.
        """
        count = len(batch)
        kind = np.empty(count, dtype=np.int8)
        stamp = np.zeros(count, dtype=np.int64)
        value, second = np.full(count, np.nan), np.full(count, np.nan)
        has_second = np.zeros(count, dtype=bool)
        reason = np.full(count, "", dtype=object)
        for topic_index in np.flatnonzero(np.bincount(batch.topic)).tolist():  # (np.unique imports numpy.ma)
            name = batch.topics[topic_index]
            this_kind = self._kinds[name]
            of_topic = np.flatnonzero(batch.topic == topic_index)
            kind[of_topic] = this_kind
            for size in sorted(set(batch.size[of_topic].tolist())):
                at = of_topic[batch.size[of_topic] == size]
                self._decode_group(batch, name, this_kind, at, int(size), (stamp, value, second, has_second, reason))
        keep = reason == ""
        tactile = kind != OFFSET
        rejected = collections.Counter(reason[~keep].tolist())
        return DecodedInputs(
            kind[keep],
            stamp[keep],
            value[keep],
            second[keep],
            has_second[keep],
            dict(rejected),
            int(np.count_nonzero(tactile)),
        )

    def _decode_group(self, batch: MessageBatch, topic: str, kind: int, at: NDArray[np.int64], size: int, out) -> None:
        """Messages ``at`` (one topic, one byte length): by layout where they match, else exactly."""
        rows = gather_rows(batch.buffer, batch.offset[at], size)
        pending = np.ones(at.size, dtype=bool)
        layouts = self._layouts.setdefault((topic, size), [])
        while pending.any():
            for layout in layouts:
                match = pending & layout.matching(rows)
                if match.any():
                    self._read(layout, kind, rows[match], at[match], out)
                    pending &= ~match
            if not pending.any():
                break
            first = int(np.argmax(pending))  # the first message no known shape fits: exactly
            self._exact(batch, kind, int(at[first]), out)
            self.exact_reads += 1
            pending[first] = False
            if len(layouts) < _LAYOUTS_PER_LENGTH:
                learnt = self._learn(batch, kind, int(at[first]))
                if learnt is not None:
                    layouts.append(learnt)

    def _learn(self, batch: MessageBatch, kind: int, index: int) -> FixedLayout | None:
        """The layout of message ``index``, if it is one whose fields this decoder reads."""
        data = batch.data(index)
        msg = decode_message(batch.raw(index), self._classes[kind], self._where)
        try:
            return FixedLayout(msg, data)
        except (ValueError, TypeError):  # not plain CDR, or a field the layout walk does not size
            return None

    def _read(self, layout: FixedLayout, kind: int, rows: NDArray[np.uint8], at: NDArray[np.int64], out) -> None:
        """Values of messages that have ``layout``'s shape, with tactile_to_angle's checks."""
        stamp, value, second, has_second, reason = out
        fields = layout.fields
        columns = layout.columns(
            rows, [p for p in (*_STAMP, "position", "velocity", "point.x", "point.y") if p in fields]
        )
        stamp_ns = columns[_STAMP[0]].astype(np.int64) * 1_000_000_000 + columns[_STAMP[1]].astype(np.int64)
        stamp[at] = stamp_ns
        if kind == OFFSET:
            value[at], second[at], has_second[at] = columns["point.x"], columns["point.y"], True
            return
        zero = stamp_ns == 0
        if self.point_mode:
            x, y = columns["point.x"].tolist(), columns["point.y"].tolist()
            finite = np.isfinite(columns["point.x"]) & np.isfinite(columns["point.y"])
            near = np.array([math.hypot(a, b) < self._min_radius_m for a, b in zip(x, y, strict=True)], dtype=bool)
            value[at] = [math.atan2(b, a) for a, b in zip(x, y, strict=True)]
            value[at[~finite]] = math.nan
            reason[at[finite & near]] = "point_at_centre"
        elif "position" not in fields:
            reason[at] = "empty_position"
        else:
            angle = columns["position"]
            angle = angle[:, 0] if angle.ndim == 2 else angle
            value[at] = angle
            reason[at[np.isfinite(angle) & (np.abs(angle) > MAX_ABS_ANGLE_RAD)]] = "angle_out_of_range"
            if "velocity" in fields:
                rate = columns["velocity"]
                second[at] = rate[:, 0] if rate.ndim == 2 else rate
                has_second[at] = True
        reason[at[zero]] = "zero_stamp"

    def _exact(self, batch: MessageBatch, kind: int, index: int, out) -> None:
        """One message through rclpy and tactile_to_angle (the reference path)."""
        stamp, value, second, has_second, reason = out
        msg = decode_message(batch.raw(index), self._classes[kind], self._where)
        if kind == OFFSET:
            stamp[index] = conversions.stamp_to_ns(msg.header.stamp)
            value[index], second[index], has_second[index] = msg.point.x, msg.point.y, True
            return
        try:
            stamp[index], value[index], rate = conversions.tactile_to_angle(msg, self._arm_radius_m)
        except conversions.InvalidMessageError as exc:
            reason[index] = exc.reason
            return
        if rate is not None:
            second[index], has_second[index] = rate, True
