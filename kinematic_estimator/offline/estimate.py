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
serialised straight from the numbers by
:class:`~kinematic_estimator.output_encoder.OutputEncoder`.
"""

from __future__ import annotations

import math
import sys
from array import array
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from kinematic_estimator import conversions
from kinematic_estimator.core.config import EstimatorConfig
from kinematic_estimator.core.differentiation import smooth_rts
from kinematic_estimator.core.pairing import ApproximateTimePairer
from kinematic_estimator.core.pipeline import EstimatorPipeline, FilteredSample, Side
from kinematic_estimator.interface import (
    GROUND_TRUTH_NAMESPACE,
    LEFT_OFFSET_TOPIC,
    LEFT_OFFSET_TYPE,
    OUTPUT_TYPES,
    TACTILE_TOPICS,
    TACTILE_TYPES,
    absolute,
)
from kinematic_estimator.offline.topics import Remapping, check_tactile_inputs
from kinematic_estimator.output_encoder import OutputEncoder
from msg_tools.arguments import check_not_an_input
from msg_tools.bag import BagReader, BagWriter, RawMessage, bag_info, decode_message
from msg_tools.errors import BagError
from msg_tools.typesupport import get_message_class

__all__ = ["BATCH", "EstimateSummary", "estimate_bag", "terminal_progress"]

BATCH = 4096
_GROUND_TRUTH_PREFIX = absolute(GROUND_TRUTH_NAMESPACE) + "/"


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


def _inputs(
    reader: BagReader,
    config: EstimatorConfig,
    summary: EstimateSummary,
    passthrough: Callable[[RawMessage], None],
    remapping: Remapping,
) -> Iterator[_Input]:
    """Decode the tactile and offset messages of the bag into the pipeline's inputs.

    Ground-truth messages go to ``passthrough`` as they come, so the output keeps log-time order.
    """
    mode = config.input_mode
    right, left = (remapping.topic(name) for name in TACTILE_TOPICS[mode])
    sides = {right: Side.RIGHT, left: Side.LEFT}
    tactile_class = get_message_class(TACTILE_TYPES[mode])
    offset_topic, offset_class = remapping.topic(LEFT_OFFSET_TOPIC), get_message_class(LEFT_OFFSET_TYPE)
    truth = _GROUND_TRUTH_PREFIX
    for raw in reader.messages():
        if raw.topic in sides:
            summary.inputs += 1
            msg = decode_message(raw, tactile_class, reader.info.path)
            try:
                stamp_ns, angle, rate = conversions.tactile_to_angle(msg, config.geometry.arm_radius_m)
            except conversions.InvalidMessageError as exc:
                summary.rejected[exc.reason] = summary.rejected.get(exc.reason, 0) + 1
                continue
            yield _Input(sides[raw.topic], stamp_ns, (angle, rate))
        elif raw.topic == offset_topic:
            msg = decode_message(raw, offset_class, reader.info.path)
            yield _Input(None, conversions.stamp_to_ns(msg.header.stamp), (msg.point.x, msg.point.y))
        elif raw.topic.startswith(truth):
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
    remapping: Remapping | None = None,
) -> EstimateSummary:
    """Run the estimator over ``in_bag`` and write its outputs (plus any ground truth) to ``out_bag``.

    ``remapping`` names the bag topics of the node's inputs and outputs (default: the node's names
    in the root namespace). ``out_bag`` may never be, hold or lie inside ``in_bag``.

    Raises:
        BagError: the input cannot be read (what was estimated before the damage is kept), or it
            lacks the tactile inputs (nothing is written then).
        ValueError: ``out_bag`` would overwrite ``in_bag``.
    """
    remapping = remapping or Remapping()
    check_not_an_input(out_bag, [in_bag])
    check_tactile_inputs(bag_info(in_bag), config.input_mode, remapping)
    summary = EstimateSummary()
    pipeline = EstimatorPipeline(config)
    encoder = OutputEncoder(config.base_frame_id, config.geometry, config.publish_markers)
    with BagReader(in_bag) as reader, BagWriter(out_bag, overwrite=overwrite) as writer:
        total = reader.info.message_count
        topics = {topic: remapping.topic(topic) for topic in OUTPUT_TYPES}
        for topic, type_name in OUTPUT_TYPES.items():
            writer.add_topic(topics[topic], type_name)
        truth_topics = [t for t in reader.info.topics if t.name.startswith(_GROUND_TRUTH_PREFIX)]
        for topic in truth_topics:
            writer.add_topic(topic.name, topic.type)

        def copy(raw: RawMessage) -> None:
            writer.write_raw(raw.topic, raw.data, raw.log_time_ns, raw.publish_time_ns)

        inputs = _counted(_inputs(reader, config, summary, copy, remapping), progress, total)
        samples = _offline(pipeline, inputs) if offline else _online(pipeline, inputs)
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
