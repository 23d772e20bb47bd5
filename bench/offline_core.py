"""Part 2 (continued): the offline path's pieces alone, and where ``estimate_bag``'s time goes.

* The core alone, in this process: :func:`~kinematic_estimator.core.kinematics.solve` vectorised and
  :func:`~kinematic_estimator.core.kinematics.solve_one` per sample; the pipeline per message (the
  node's path) and in batches (:meth:`EstimatorPipeline.add_angles`, what ``msg_tools estimate``
  uses); the output messages built and serialised, packed one by one (the node's
  :class:`~kinematic_estimator.output_encoder.OutputEncoder`) and in batches
  (:class:`~kinematic_estimator.offline.batch_encoder.BatchEncoder`).
* Where ``estimate_bag``'s time goes: cProfile, grouped by stage (builtins charged to their
  callers' stage).
"""

from __future__ import annotations

import cProfile
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bench.common import OUT_DIR, per_second, stage_times

__all__ = ["core_speeds", "profile_estimate"]

RATE_HZ = 1000.0
NOISE_RAD = 1e-3


def _estimate(path: Path, offline: bool) -> int:
    """estimate_bag with the default parameters (as ``msg_tools estimate IN OUT``); returns estimates."""
    from kinematic_estimator.core.config import default_values, estimator_config
    from kinematic_estimator.offline.estimate import estimate_bag

    out = OUT_DIR / "tmp" / f"profile_{path.name}{'_offline' if offline else ''}"
    try:
        summary = estimate_bag(path, out, estimator_config(default_values()), offline=offline, overwrite=True)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return summary.estimates


def core_speeds(quick: bool) -> list[tuple[str, float]]:
    """(what, items/s) for the kinematics, the pipeline and the output messages, no bag and no DDS."""
    from kinematic_estimator import conversions
    from kinematic_estimator.core import kinematics
    from kinematic_estimator.core.config import default_values, estimator_config
    from kinematic_estimator.core.pipeline import EstimatorPipeline, Side
    from kinematic_estimator.offline.synth import Scenario, trajectory
    from msg_tools.typesupport import serialize

    config = estimator_config(default_values())
    n_batch, n_loop = (100_000, 5_000) if quick else (1_000_000, 50_000)
    traj = trajectory(Scenario(rate_hz=RATE_HZ, duration_s=n_batch / RATE_HZ, noise_rad=NOISE_RAD), (-0.6, 0.0))
    geometry, threshold = config.geometry, config.singularity_threshold
    ref = (traj.theta[0], kinematics.link_lengths(traj.theta[0], geometry.arm_radius_m, geometry.left_arm_offset_m))
    rows = []

    def batch() -> int:
        kinematics.solve(traj.theta, traj.theta_rate, traj.theta_accel, geometry, *ref, threshold)
        return n_batch

    rows.append((f"kinematics.solve, N = {n_batch:.0e} (vectorised)", per_second(batch, 2)))
    lists = [a[:n_loop].tolist() for a in (traj.theta, traj.theta_rate, traj.theta_accel)]
    ref_lists = (ref[0].tolist(), ref[1].tolist())

    def one_by_one() -> int:
        for theta, rate, accel in zip(*lists, strict=True):
            kinematics.solve_one(theta, rate, accel, geometry, *ref_lists, threshold)
        return n_loop

    rows.append(("kinematics.solve_one, per sample", per_second(one_by_one, 2)))
    inputs = [
        (side, int(traj.measured_stamps_ns[i, side]), float(traj.measured[i, side]))
        for i in range(n_loop)
        for side in (Side.RIGHT, Side.LEFT)
    ]

    def pipeline(batched: bool) -> Callable[[], int]:
        def feed() -> int:
            p, pending, count = EstimatorPipeline(config), [], 0
            for side, stamp, angle in inputs:
                samples = p.add_angle(side, stamp, angle)[1]
                if batched:
                    pending.extend(samples)
                    if len(pending) >= 4096:
                        count += len(p.solve(pending))
                        pending = []
                else:
                    count += len(p.solve(samples))
            return count + len(p.solve(pending))

        return feed

    rows.append(("EstimatorPipeline: add_angle + solve in batches of 4096, per pair", per_second(pipeline(True), 2)))
    rows.append(("EstimatorPipeline: add_angle + solve per pair (the node's path)", per_second(pipeline(False), 2)))
    sides = np.array([side for side, _stamp, _angle in inputs])
    stamps = np.array([stamp for _side, stamp, _angle in inputs])
    angles = np.array([angle for _side, _stamp, angle in inputs])

    def batched() -> int:
        p, count = EstimatorPipeline(config), 0
        for k in range(0, sides.size, 8192):
            batch = p.add_angles(sides[k : k + 8192], stamps[k : k + 8192], angles[k : k + 8192])
            p.solve_batch(batch)
            count += len(batch)
        return count

    rows.append(("EstimatorPipeline: add_angles + solve_batch (msg_tools estimate), per pair", per_second(batched, 2)))
    p = EstimatorPipeline(config)
    estimates = [e for side, stamp, angle in inputs for e in p.solve(p.add_angle(side, stamp, angle)[1])][:20_000]
    builder = conversions.EstimateMessages("base", geometry, False)

    def messages() -> int:
        for estimate in estimates:
            for _topic, msg in builder.build(estimate):
                serialize(msg)
        return len(estimates)

    rows.append(("output messages: EstimateMessages.build + serialize, per estimate", per_second(messages, 1)))
    rows += _encoder_speed(estimates, config)
    rows += _batch_encoder_speed(config, sides[:40_000], stamps[:40_000], angles[:40_000])
    return rows


def _encoder_speed(estimates: list, config: object) -> list[tuple[str, float]]:
    """The output messages through the offline tools' direct CDR encoder."""
    from kinematic_estimator.output_encoder import OutputEncoder

    encoder = OutputEncoder("base", config.geometry, False)  # type: ignore[attr-defined]

    def encode() -> int:
        for item in estimates:
            encoder.encode(item)
        return len(estimates)

    return [("output messages: OutputEncoder (direct CDR), per estimate", per_second(encode, 1))]


def _batch_encoder_speed(config, sides, stamps, angles) -> list[tuple[str, float]]:
    """The output messages of a FilteredBatch at once (msg_tools estimate's encoder)."""
    from kinematic_estimator.core.pipeline import EstimatorPipeline
    from kinematic_estimator.offline.batch_encoder import BatchEncoder

    p = EstimatorPipeline(config)
    batch = p.add_angles(sides, stamps, angles)
    solution = p.solve_batch(batch)

    def encode() -> int:
        BatchEncoder("base", config.geometry, config.publish_markers).encode(batch, solution)
        return len(batch)

    return [("output messages: BatchEncoder (rows, markers included), per estimate", per_second(encode, 2))]


# -- profile --------------------------------------------------------------------------------

_STAGES = (  # (stage, path fragments); the first match wins
    (
        "write bag (McapWriter, BagWriter)",
        ("msg_tools/bag/writer.py", "msg_tools/bag/mcap_writer.py", "mcap/records", "mcap/data_stream"),
    ),
    ("read bag (records, batches, BagReader)", ("msg_tools/bag/", "mcap/")),
    ("decode input (InputDecoder, FixedLayout)", ("offline/input_decoder.py", "msg_tools/cdr_columns.py")),
    (
        "encode output (BatchEncoder, markers)",
        ("offline/batch_encoder.py", "msg_tools/typesupport.py", "conversions.py"),
    ),
    ("filters (differentiation)", ("core/differentiation/",)),
    ("pairing", ("core/pairing.py",)),
    ("kinematics", ("core/kinematics.py",)),
    ("pipeline (batches, samples, counters)", ("core/pipeline.py", "core/samples.py")),
    ("estimate.py, smoothing.py (phases, rows)", ("offline/estimate.py", "offline/smoothing.py")),
)


def _stage(func: tuple[str, int, str]) -> str | None:
    """The stage a function's own time belongs to, or None: charge it to its callers."""
    filename, _line, name = func
    if filename == "~":  # a builtin: by name, or charged to its callers
        if "rclpy_deserialize" in name:
            return "deserialise input (rclpy, msg classes)"
        if "rclpy_serialize" in name:
            return "encode output (BatchEncoder, markers)"
        if "compress" in name:
            return _STAGES[1][0] if "decompress" in name else _STAGES[0][0]
        return None
    if "_msgs/msg/" in filename or "builtin_interfaces" in filename:
        return None  # message classes: made by deserialisation (input) or by conversions (markers)
    for stage, fragments in _STAGES:
        if any(fragment in filename for fragment in fragments):
            return stage
    return None  # the Python runtime (importlib, enum, dataclasses, copy, ...): charged to callers


_OTHER = "other (profiler, interpreter, top level)"


def profile_estimate(path: Path, offline: bool = False) -> tuple[float, list[tuple[str, float]]]:
    """estimate_bag under cProfile: (total profiled s, [(stage, s)] largest first)."""
    profiler = cProfile.Profile()
    profiler.runcall(_estimate, path, offline)
    return stage_times(profiler, _stage, _OTHER)
