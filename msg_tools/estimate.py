"""``msg_tools estimate``: the estimator run on a bag, without DDS.

Online mode (the default) feeds :class:`~kinematic_estimator.core.pipeline.EstimatorPipeline`
message by message in log-time order, exactly as ``estimator_node`` does, and writes the messages
the node would publish (:class:`~kinematic_estimator.conversions.EstimateMessages`), stamped and
logged at the input stamps. ``--offline`` replaces the causal filters by the non-causal
Rauch-Tung-Striebel smoother over each contact's whole record. The bag is streamed; the kinematics
are solved in batches of :data:`BATCH` samples.

Ground-truth topics in the input (``/ground_truth/...``, from ``msg_tools synth``) are copied to
the output unchanged, so ``msg_tools evaluate`` can compare both in one bag.

The outputs are the messages :class:`~kinematic_estimator.conversions.EstimateMessages` builds,
serialised by :class:`OutputEncoder` straight from the numbers: building the rclpy messages and
serialising them (:func:`msg_tools.typesupport.serialize`) took about 70 % of the run; the encoder
writes the same bytes in a few microseconds per estimate, and proves it on the first message of
each shape and on every 4096th (on a difference it warns and takes the exact path from then on).
"""

from __future__ import annotations

import math
import struct
import sys
import warnings
from array import array
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from rclpy.serialization import serialize_message

from kinematic_estimator import conversions
from kinematic_estimator.conversions import _MARKER_PERIOD_NS  # the builder's marker throttle
from kinematic_estimator.core.config import EstimatorConfig
from kinematic_estimator.core.differentiation import smooth_rts
from kinematic_estimator.core.kinematics import ArmGeometry
from kinematic_estimator.core.pairing import ApproximateTimePairer
from kinematic_estimator.core.pipeline import EstimatorPipeline, FilteredSample, ObjectEstimate, Side
from msg_tools import typesupport
from msg_tools.bag import BagReader, BagWriter, RawMessage, decode_message
from msg_tools.errors import BagError
from msg_tools.typesupport import get_message_class, serialize

__all__ = ["BATCH", "EstimateSummary", "OutputEncoder", "estimate_bag"]

BATCH = 4096
_TACTILE = {
    "angle": ("contact_angle", "sensor_msgs/msg/JointState"),
    "point": ("contact_point", "geometry_msgs/msg/PointStamped"),
}
_OUTPUT_TYPES = {
    conversions.CONFIGURATION_TOPIC: "trajectory_msgs/msg/JointTrajectory",
    conversions.PASSIVE_JOINT_TOPIC: "trajectory_msgs/msg/MultiDOFJointTrajectory",
    conversions.MARKERS_TOPIC: "visualization_msgs/msg/MarkerArray",
}


@dataclass
class EstimateSummary:
    """What one run did: inputs read, estimates written, and what was rejected and why."""

    inputs: int = 0
    estimates: int = 0
    published: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    pairing: dict[str, int] = field(default_factory=dict)


class _Input(NamedTuple):
    side: Side | None  # None: the arm offset
    stamp_ns: int
    values: tuple[float, float | None]


# -- output encoding ------------------------------------------------------------------------

_ENCAPSULATION = b"\x00\x01\x00\x00"  # plain CDR, little endian (what rclpy writes here)


class _CdrPacker:
    """Packs one message of a fixed shape: constant byte runs and value groups, in one struct call."""

    def __init__(self, fmt: str, items: Sequence[bytes | int]) -> None:
        self._struct = struct.Struct(fmt)
        self._items = tuple(items)

    def pack(self, *groups: Sequence[float | int]) -> bytes:
        """The message's bytes, given each value group in layout order."""
        args: list[object] = []
        values = iter(groups)
        for item in self._items:
            if isinstance(item, bytes):
                args.append(item)
            else:
                args.extend(next(values))
        return self._struct.pack(*args)


class _CdrPlan:
    """The XCDR1 layout of a message whose shape (strings, sequence lengths) is fixed.

    Constants (strings, sequence lengths) are laid out once; values are groups of struct codes
    filled per message. Alignment is relative to the end of the encapsulation header and padding
    is zero, as :func:`msg_tools.typesupport.serialize` writes it.
    """

    def __init__(self) -> None:
        self._format = ["<"]
        self._items: list[bytes | int] = []
        self._run = bytearray(_ENCAPSULATION)
        self._offset = 0

    def _align(self, size: int) -> None:
        pad = -self._offset % size
        self._run += bytes(pad)
        self._offset += pad

    def u32(self, value: int) -> None:
        """A constant uint32 (a sequence length, a zero Duration field)."""
        self._align(4)
        self._run += struct.pack("<I", value)
        self._offset += 4

    def strings(self, texts: Sequence[str]) -> None:
        """A constant sequence of strings."""
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def string(self, text: str) -> None:
        """A constant string (length with the terminating NUL, bytes, NUL)."""
        data = text.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self._run += data
        self._offset += len(data)

    def group(self, codes: str) -> None:
        """A group of values per message, struct ``codes`` of one alignment (e.g. ``iI``, ``7d``)."""
        layout = struct.Struct("<" + codes)
        self._align(struct.calcsize(codes.lstrip("0123456789")[0]))
        self._close_run()
        self._format.append(codes)
        self._items.append(len(layout.unpack(bytes(layout.size))))
        self._offset += layout.size

    def _close_run(self) -> None:
        if self._run:
            self._format.append(f"{len(self._run)}s")
            self._items.append(bytes(self._run))
            self._run = bytearray()

    def compile(self) -> _CdrPacker:
        """The packer of this layout."""
        self._close_run()
        return _CdrPacker("".join(self._format), self._items)


def _configuration_plan(frame_id: str, with_rates: bool) -> _CdrPacker:
    """trajectory_msgs/JointTrajectory as :func:`conversions.configuration_message` fills it."""
    joints = len(conversions.JOINT_NAMES)
    plan = _CdrPlan()
    plan.group("iI")  # header.stamp
    plan.string(frame_id)
    plan.strings(conversions.JOINT_NAMES)
    plan.u32(1)  # one point
    filled = 3 if with_rates else 1  # positions (velocities, accelerations)
    for _ in range(filled):
        plan.u32(joints)
        plan.group(f"{joints}d")
    for _ in range(4 - filled):  # the empty arrays: velocities and accelerations without rates, effort
        plan.u32(0)
    plan.u32(0)  # time_from_start: 0 s
    plan.u32(0)  # 0 ns
    return plan.compile()


def _passive_joint_plan(frame_id: str, with_rates: bool) -> _CdrPacker:
    """trajectory_msgs/MultiDOFJointTrajectory as :func:`conversions.passive_joint_message` fills it."""
    plan = _CdrPlan()
    plan.group("iI")  # header.stamp
    plan.string(frame_id)
    plan.strings([conversions.PASSIVE_JOINT_NAME])
    plan.u32(1)  # one point
    plan.u32(1)  # one transform: translation, rotation
    plan.group("7d")
    for _ in range(2):  # velocities, accelerations: one twist each, or none
        plan.u32(1 if with_rates else 0)
        if with_rates:
            plan.group("6d")
    plan.u32(0)  # time_from_start: 0 s
    plan.u32(0)  # 0 ns
    return plan.compile()


class _RepeatedLayoutSerializer:
    """:func:`~msg_tools.typesupport.serialize` for messages whose layout repeats (the markers).

    ``serialize`` is rclpy's serialisation cut to the exact CDR size with the alignment padding
    zeroed; finding size and padding walks the message in Python, which costs 8x the serialisation
    itself for a MarkerArray. Here the walk runs once per rclpy output length (which the layout
    determines) and its result is reused; the first message of each length and every
    ``verify_every``-th one are compared with ``serialize``, and on a difference (or without the
    layout helper) ``serialize`` serves the rest.
    """

    def __init__(self, verify_every: int = 64) -> None:
        self._layouts: dict[int, typesupport.CdrLayout] = {}
        self._walk: Callable[[object], typesupport.CdrLayout] | None = typesupport.cdr_layout
        self._verify_every = verify_every
        self._count = 0

    def __call__(self, msg: object) -> bytes:
        """The bytes ``serialize(msg)`` gives."""
        if self._walk is None:
            return serialize(msg)
        data = serialize_message(msg)
        layout = self._layouts.get(len(data))
        self._count += 1
        if layout is not None and self._count % self._verify_every:
            return typesupport.apply_layout(data, layout)
        exact = serialize(msg)
        try:
            walked = self._walk(msg)
        except TypeError:
            walked = None
        layout = walked
        if layout is None or typesupport.apply_layout(data, layout) != exact:
            self._walk = None
            warnings.warn("estimate: marker serialisation shortcut disagrees; using serialize()", RuntimeWarning, 2)
        else:
            self._layouts[len(data)] = layout
        return exact


class OutputEncoder:
    """The messages :class:`~kinematic_estimator.conversions.EstimateMessages` makes of an estimate,
    serialised: ``[(relative topic, CDR bytes)]``, empty for an unusable estimate.

    Configuration and passive joint are packed straight from the numbers with one precompiled
    struct per shape (with or without rates); the markers (at most every 33 ms of stamp time) are
    built by :func:`~kinematic_estimator.conversions.marker_array` and serialised. The packed bytes
    are compared with :func:`~msg_tools.typesupport.serialize` of the builder's messages for the
    first estimate of each shape and every ``verify_every``-th one; on a difference a warning says
    so and the exact path serves the rest of the run.
    """

    def __init__(self, frame_id: str, geometry: ArmGeometry, publish_markers: bool, verify_every: int = 4096) -> None:
        self.frame_id, self.geometry, self.publish_markers = frame_id, geometry, publish_markers
        self._reference = conversions.EstimateMessages(frame_id, geometry, publish_markers=False)  # stateless
        self._plans = {
            rates: (_configuration_plan(frame_id, rates), _passive_joint_plan(frame_id, rates))
            for rates in (False, True)
        }
        self._verified: set[bool] = set()
        self._verify_every = verify_every
        self._count = 0
        self._exact = False
        self._last_marker_ns: int | None = None
        self._serialize_markers = _RepeatedLayoutSerializer()

    @property
    def exact_fallback(self) -> bool:
        """True once a packed message differed from the exact path (which then serves the rest)."""
        return self._exact

    def encode(self, estimate: ObjectEstimate) -> list[tuple[str, bytes]]:
        """The serialised output messages of one estimate, in the builder's order."""
        if not estimate.usable:
            return []
        with_rates = not estimate.sample.warming_up
        self._count += 1
        if self._exact:
            out = self._exact_messages(estimate)
        else:
            out = self._packed(estimate, with_rates)
            if with_rates not in self._verified or self._count % self._verify_every == 0:
                out = self._verify(estimate, with_rates, out)
        last = self._last_marker_ns
        if self.publish_markers and (last is None or estimate.stamp_ns - last >= _MARKER_PERIOD_NS):
            self._last_marker_ns = estimate.stamp_ns
            sample = estimate.sample
            markers = conversions.marker_array(
                estimate.stamp_ns, self.frame_id, sample.theta, estimate.solution, self.geometry, sample.offset
            )
            out.append((conversions.MARKERS_TOPIC, self._serialize_markers(markers)))
        return out

    def _packed(self, estimate: ObjectEstimate, with_rates: bool) -> list[tuple[str, bytes]]:
        sample, sol = estimate.sample, estimate.solution
        stamp = divmod(int(estimate.stamp_ns), 1_000_000_000)
        configuration, passive_joint = self._plans[with_rates]
        theta = sample.theta.tolist()
        p3 = sol.p3.tolist()
        yaw = theta[0] + math.pi / 2.0
        pose = (p3[0], p3[1], 0.0, 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))
        positions = _joint_values(theta, sol.l.tolist(), sol.d.tolist())
        if not with_rates:
            return [
                (conversions.CONFIGURATION_TOPIC, configuration.pack(stamp, positions)),
                (conversions.PASSIVE_JOINT_TOPIC, passive_joint.pack(stamp, pose)),
            ]
        rate, accel = sample.theta_rate.tolist(), sample.theta_accel.tolist()
        velocities = _joint_values(rate, sol.l_rate.tolist(), sol.d_rate.tolist())
        accelerations = _joint_values(accel, sol.l_accel.tolist(), sol.d_accel.tolist())
        p3_rate, p3_accel = sol.p3_rate.tolist(), sol.p3_accel.tolist()
        twist = (p3_rate[0], p3_rate[1], 0.0, 0.0, 0.0, rate[0])
        twist_rate = (p3_accel[0], p3_accel[1], 0.0, 0.0, 0.0, accel[0])
        return [
            (conversions.CONFIGURATION_TOPIC, configuration.pack(stamp, positions, velocities, accelerations)),
            (conversions.PASSIVE_JOINT_TOPIC, passive_joint.pack(stamp, pose, twist, twist_rate)),
        ]

    def _exact_messages(self, estimate: ObjectEstimate) -> list[tuple[str, bytes]]:
        return [(topic, serialize(msg)) for topic, msg in self._reference.build(estimate)]

    def _verify(
        self, estimate: ObjectEstimate, with_rates: bool, packed: list[tuple[str, bytes]]
    ) -> list[tuple[str, bytes]]:
        exact = self._exact_messages(estimate)
        if packed == exact:
            self._verified.add(with_rates)
            return packed
        self._exact = True
        warnings.warn(
            f"estimate: packed output at {estimate.stamp_ns} ns differs from the exact serialisation; "
            "using the exact (slower) path from here on",
            RuntimeWarning,
            stacklevel=3,
        )
        return exact


def _joint_values(theta: list[float], l: list[float], d: list[float]) -> tuple[float, ...]:
    """[theta1, theta2, l1, l2, d1, d2, q3] as conversions lays them out (q3's derivative: theta2 - theta1)."""
    return (theta[0], theta[1], l[0], l[1], d[0], d[1], theta[1] - theta[0])


def tactile_topics(input_mode: str, namespace: str = "") -> tuple[str, str]:
    """The absolute tactile topic names of the estimator's interface, right then left."""
    suffix = _TACTILE[input_mode][0]
    return tuple(f"{namespace}/tactile/{side}/{suffix}" for side in ("right", "left"))  # type: ignore[return-value]


def _inputs(
    reader: BagReader,
    config: EstimatorConfig,
    summary: EstimateSummary,
    passthrough: Callable[[RawMessage], None],
) -> Iterator[_Input]:
    """Decode the tactile and offset messages of the bag into the pipeline's inputs.

    Ground-truth messages go to ``passthrough`` as they come, so the output keeps log-time order.
    """
    mode = config.extra.get("input_mode", "angle")
    right, left = tactile_topics(mode)
    sides = {right: Side.RIGHT, left: Side.LEFT}
    classes = {t: get_message_class(_TACTILE[mode][1]) for t in sides}
    offset_class = get_message_class("geometry_msgs/msg/PointStamped")
    for raw in reader.messages():
        if raw.topic in sides:
            summary.inputs += 1
            msg = decode_message(raw, classes[raw.topic], reader.info.path)
            try:
                if mode == "angle":
                    stamp_ns, angle, rate = conversions.joint_state_to_angle(msg)
                else:
                    stamp_ns, angle = conversions.contact_point_to_angle(msg, 0.05 * config.geometry.arm_radius_m)
                    rate = None
            except conversions.InvalidMessageError as exc:
                summary.rejected[exc.reason] = summary.rejected.get(exc.reason, 0) + 1
                continue
            yield _Input(sides[raw.topic], stamp_ns, (angle, rate))
        elif raw.topic == "/arms/left_offset":
            msg = decode_message(raw, offset_class, reader.info.path)
            yield _Input(None, conversions.stamp_to_ns(msg.header.stamp), (msg.point.x, msg.point.y))
        elif raw.topic.startswith("/ground_truth/"):
            passthrough(raw)


def _online(pipeline: EstimatorPipeline, inputs: Iterable[_Input]) -> Iterator[FilteredSample]:
    for item in inputs:
        if item.side is None:
            yield from pipeline.add_arm_offset(item.stamp_ns, *item.values)[1]
            continue
        _event, samples = pipeline.add_angle(item.side, item.stamp_ns, *item.values)
        yield from samples
    yield from pipeline.flush()


def _offline(pipeline: EstimatorPipeline, inputs: Iterable[_Input]) -> Iterator[FilteredSample]:
    """Pair everything, smooth each contact over its whole record (RTS), read at the pair times.

    The pairs are kept as flat arrays (8 bytes a number), not as objects, until the smoother runs.
    """
    config = pipeline.config
    pairer: ApproximateTimePairer[tuple[float, float | None]] = ApproximateTimePairer(
        config.sync_queue_size, config.sync_slop_ns
    )
    pair_stamps, member_stamps, angles = array("q"), (array("q"), array("q")), (array("d"), array("d"))
    for item in inputs:
        if item.side is None:
            raise BagError("--offline does not support a moving arm offset yet: run without --offline")
        if not math.isfinite(item.values[0]):
            continue
        for pair in pairer.add(item.side, item.stamp_ns, item.values)[0]:
            pair_stamps.append(pair.stamp_ns)
            member_stamps[0].append(pair.right_stamp_ns)
            member_stamps[1].append(pair.left_stamp_ns)
            angles[0].append(pair.right[0])
            angles[1].append(pair.left[0])
    pipeline.counters.received = [pairer.counters.received_right, pairer.counters.received_left]
    if not pair_stamps:
        return
    pair_ns = np.frombuffer(pair_stamps, dtype=np.int64)
    blocks = np.empty((len(pair_ns), 3, 2))  # per pair: rows angle, rate, accel; columns right, left
    for side in (0, 1):
        stamps = np.frombuffer(member_stamps[side], dtype=np.int64)
        smoothed = smooth_rts(stamps, np.frombuffer(angles[side], dtype=np.float64), config.filter)
        dt = (pair_ns - stamps) * 1e-9  # this contact's measurement may precede the pair's time
        blocks[:, 0, side] = smoothed[:, 0] + smoothed[:, 1] * dt + 0.5 * smoothed[:, 2] * dt**2
        blocks[:, 1, side] = smoothed[:, 1] + smoothed[:, 2] * dt
        blocks[:, 2, side] = smoothed[:, 2]
    offset = np.asarray(config.geometry.left_arm_offset_m, dtype=float)
    zeros = np.zeros(2)
    for stamp_ns, block in zip(pair_ns.tolist(), blocks, strict=True):
        yield FilteredSample(
            stamp_ns=stamp_ns,
            theta=block[0],
            theta_rate=block[1],
            theta_accel=block[2],
            offset=offset,
            offset_rate=zeros,
            offset_accel=zeros,
            warming_up=False,
        )


def _batches(samples: Iterable[FilteredSample], size: int) -> Iterator[list[FilteredSample]]:
    batch: list[FilteredSample] = []
    for sample in samples:
        batch.append(sample)
        if len(batch) >= size:
            yield batch
            batch = []
    if batch:
        yield batch


def estimate_bag(
    in_bag: str | Path,
    out_bag: str | Path,
    config: EstimatorConfig,
    offline: bool = False,
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> EstimateSummary:
    """Run the estimator over ``in_bag`` and write its outputs (plus any ground truth) to ``out_bag``.

    Raises:
        BagError: the input cannot be read (what was estimated before the damage is kept).
    """
    summary = EstimateSummary()
    pipeline = EstimatorPipeline(config)
    encoder = OutputEncoder(
        config.extra.get("base_frame_id", "base"), config.geometry, config.extra.get("publish_markers", True)
    )
    with BagReader(in_bag) as reader, BagWriter(out_bag, overwrite=overwrite) as writer:
        total = reader.info.message_count
        for topic, type_name in _OUTPUT_TYPES.items():
            writer.add_topic(f"/{topic}", type_name)
        truth_topics = [t for t in reader.info.topics if t.name.startswith("/ground_truth/")]
        for topic in truth_topics:
            writer.add_topic(topic.name, topic.type)

        def copy(raw: RawMessage) -> None:
            writer.write_raw(raw.topic, raw.data, raw.log_time_ns, raw.publish_time_ns)

        inputs = _counted(_inputs(reader, config, summary, copy), progress, total)
        samples = _offline(pipeline, inputs) if offline else _online(pipeline, inputs)
        topics = {topic: f"/{topic}" for topic in _OUTPUT_TYPES}
        for batch in _batches(samples, BATCH):
            for estimate in pipeline.solve(batch):
                summary.estimates += 1
                messages = encoder.encode(estimate)
                summary.published += bool(messages)
                for topic, data in messages:
                    writer.write_raw(topics[topic], data, estimate.stamp_ns)
    summary.rejected.update(pipeline.counters.rejected)
    summary.pairing = pipeline.pairing_counters
    return summary


def _counted(items: Iterable[_Input], progress: Callable[[int, int], None] | None, total: int) -> Iterator[_Input]:
    for count, item in enumerate(items, 1):
        if progress is not None and count % 2000 == 0:
            progress(count, total)
        yield item


def terminal_progress(count: int, total: int) -> None:
    """A one-line progress bar on stderr, only when stderr is a terminal."""
    if sys.stderr.isatty() and total:
        fraction = min(1.0, count / total)
        bar = "#" * int(30 * fraction)
        sys.stderr.write(f"\r[{bar:<30}] {100 * fraction:5.1f}%")
        sys.stderr.flush()
