"""``msg_tools estimate``: the estimator run on a bag, without DDS.

Online mode (the default) feeds :class:`~kinematic_estimator.core.pipeline.EstimatorPipeline`
message by message in log-time order, exactly as ``estimator_node`` does, and writes the messages
the node would publish (:class:`~kinematic_estimator.conversions.EstimateMessages`), stamped and
logged at the input stamps. ``--offline`` replaces the causal filters by the non-causal
Rauch-Tung-Striebel smoother over each contact's whole record. The bag is streamed; the kinematics
are solved in batches of :data:`BATCH` samples.

Ground-truth topics in the input (``/ground_truth/...``, from ``msg_tools synth``) are copied to
the output unchanged, so ``msg_tools evaluate`` can compare both in one bag.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message

from kinematic_estimator import conversions
from kinematic_estimator.core.config import EstimatorConfig
from kinematic_estimator.core.differentiation import smooth_rts
from kinematic_estimator.core.pairing import ApproximateTimePairer
from kinematic_estimator.core.pipeline import EstimatorPipeline, FilteredSample, Side
from msg_tools.bag import BagReader, BagWriter, RawMessage
from msg_tools.errors import BagError
from msg_tools.typesupport import get_message_class

__all__ = ["BATCH", "EstimateSummary", "estimate_bag"]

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


@dataclass(frozen=True)
class _Input:
    side: Side | None  # None: the arm offset
    stamp_ns: int
    values: tuple[float, float | None]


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
            msg = deserialize_message(raw.data, classes[raw.topic])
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
            msg = deserialize_message(raw.data, offset_class)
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
    """Pair everything, smooth each contact over its whole record (RTS), read at the pair times."""
    config = pipeline.config
    pairer: ApproximateTimePairer[tuple[float, float | None]] = ApproximateTimePairer(
        config.sync_queue_size, config.sync_slop_ns
    )
    pairs = []
    for item in inputs:
        if item.side is None:
            raise BagError("--offline does not support a moving arm offset yet: run without --offline")
        if not np.isfinite(item.values[0]):
            continue
        emitted, _reason = pairer.add(item.side, item.stamp_ns, item.values)
        pairs.extend(emitted)
    pipeline.counters.received = [pairer.counters.received_right, pairer.counters.received_left]
    if not pairs:
        return
    pair_ns = np.array([p.stamp_ns for p in pairs], dtype=np.int64)
    states = []
    for attr in ("right", "left"):
        stamps = np.array([getattr(p, f"{attr}_stamp_ns") for p in pairs], dtype=np.int64)
        angles = np.array([getattr(p, attr)[0] for p in pairs])
        smoothed = smooth_rts(stamps, angles, config.filter)
        dt = (pair_ns - stamps) * 1e-9  # this contact's measurement may precede the pair's time
        states.append(
            np.stack(
                [
                    smoothed[:, 0] + smoothed[:, 1] * dt + 0.5 * smoothed[:, 2] * dt**2,
                    smoothed[:, 1] + smoothed[:, 2] * dt,
                    smoothed[:, 2],
                ],
                axis=-1,
            )
        )
    offset = np.asarray(config.geometry.left_arm_offset_m, dtype=float)
    zeros = np.zeros(2)
    for i, stamp_ns in enumerate(pair_ns.tolist()):
        yield FilteredSample(
            stamp_ns=stamp_ns,
            theta=np.array([states[0][i, 0], states[1][i, 0]]),
            theta_rate=np.array([states[0][i, 1], states[1][i, 1]]),
            theta_accel=np.array([states[0][i, 2], states[1][i, 2]]),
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
    builder = conversions.EstimateMessages(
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
        for batch in _batches(samples, BATCH):
            for estimate in pipeline.solve(batch):
                summary.estimates += 1
                messages = builder.build(estimate)
                summary.published += bool(messages)
                for topic, msg in messages:
                    writer.write(f"/{topic}", msg, estimate.stamp_ns)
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
