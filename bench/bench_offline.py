"""Part 2: offline throughput of ``msg_tools estimate`` against merely reading the bag, and the core alone.

* A large bag of paired tactile samples (sensor_msgs/JointState on both tactile topics, 1 kHz,
  noise 1e-3 rad, the paper's scenario; no ground truth, as a recording has none) is written once
  by :func:`write_tactile_bag` and cached under ``out/bench/bags``.
* In a fresh subprocess each (so that peak memory, ``VmHWM``, belongs to that job alone):
  reading it (:class:`~msg_tools.bag.BagReader` + rclpy deserialisation of the tactile messages),
  :func:`kinematic_estimator.offline.estimate.estimate_bag` on it (online, the default), and ``--offline`` (RTS).
  Two bag sizes show whether memory stays flat as the bag grows.
* The core alone, in this process: :func:`~kinematic_estimator.core.kinematics.solve` vectorised,
  :func:`~kinematic_estimator.core.kinematics.solve_one` per sample, the pipeline per pair, and
  the output messages per estimate.
* Where ``estimate_bag``'s time goes: cProfile, grouped by stage (builtins charged to their
  callers' stage).

Run: ``python -m bench.bench_offline [--quick]`` (or as part of ``python -m bench``).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import random
import shutil
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.common import (
    OUT_DIR,
    ROOT,
    child_env,
    cpu_seconds,
    domain_id,
    peak_rss_mb,
    per_second,
    print_table,
    stage_times,
)
from kinematic_estimator.interface import JOINT_NAMES
from kinematic_estimator.offline.synth import ARM_FRAMES, tactile_topics

__all__ = [
    "HEADER",
    "OfflineResults",
    "bag_path",
    "core_speeds",
    "ensure_bag",
    "main",
    "profile_estimate",
    "read_bag",
    "run",
    "write_tactile_bag",
]

HEADER = "== 2. Offline throughput: msg_tools estimate (estimate_bag) against reading the bag =="
SIZES, QUICK_SIZES = (250_000, 1_000_000), (5_000, 20_000)
PROFILE_SAMPLES, QUICK_PROFILE_SAMPLES = 50_000, 5_000
RATE_HZ = 1000.0
NOISE_RAD = 1e-3
BAG_DIR = OUT_DIR / "bags"
_BAG_VERSION = 1  # bump when write_tactile_bag changes what it writes
_TOPICS = tuple(zip(tactile_topics("angle"), ARM_FRAMES, JOINT_NAMES[:2], strict=True))
_STAMP = struct.Struct("<iI")  # header.stamp, right after the 4-byte CDR encapsulation
_DOUBLE = struct.Struct("<d")
_SENTINEL = 0.1234567890123  # a value whose bytes occur once in the template message
_KINDS = ("read", "estimate", "estimate --offline")


# -- the bag --------------------------------------------------------------------------------


def bag_path(samples: int) -> Path:
    """Where the cached bag of ``samples`` paired samples lives."""
    return BAG_DIR / f"tactile_1khz_v{_BAG_VERSION}_{samples}"


def _templates() -> list[tuple[bytes, int]]:
    """Per side: exact CDR bytes of a JointState as ``msg_tools synth`` writes it, and the angle's offset."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    from msg_tools.stamps import ns_to_stamp
    from msg_tools.typesupport import serialize

    out = []
    for _topic, frame, name in _TOPICS:
        msg = JointState(header=Header(stamp=ns_to_stamp(1), frame_id=frame), name=[name], position=[_SENTINEL])
        data = serialize(msg)
        out.append((data, data.index(_DOUBLE.pack(_SENTINEL))))
    return out


def _patched(template: tuple[bytes, int], stamp_ns: int, angle: float) -> bytes:
    data = bytearray(template[0])
    _STAMP.pack_into(data, 4, *divmod(stamp_ns, 1_000_000_000))
    _DOUBLE.pack_into(data, template[1], angle)
    return bytes(data)


def _check_templates(templates: list[tuple[bytes, int]], stamps: np.ndarray, angles: np.ndarray) -> None:
    """The patched bytes must equal msg_tools' own serialisation: checked on a sample of messages."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header

    from msg_tools.stamps import ns_to_stamp
    from msg_tools.typesupport import serialize

    picks = {0, len(stamps) - 1, *random.Random(0).sample(range(len(stamps)), min(50, len(stamps)))}
    for i in sorted(picks):
        for side, (_topic, frame, name) in enumerate(_TOPICS):
            stamp, angle = int(stamps[i]), float(angles[i, side])
            header = Header(stamp=ns_to_stamp(stamp), frame_id=frame)
            expected = serialize(JointState(header=header, name=[name], position=[angle]))
            if _patched(templates[side], stamp, angle) != expected:
                raise AssertionError(f"bench bag writer: message {i} differs from msg_tools' serialisation")


def write_tactile_bag(path: Path, samples: int, rate_hz: float = RATE_HZ, noise_rad: float = NOISE_RAD) -> int:
    """Write ``samples`` pairs of the paper's scenario (noisy angles) to a bag at ``path``; returns samples.

    The messages are those of ``msg_tools synth`` (same frames, names, layout), without its
    ground-truth topics; their bytes come from one template per side with the stamp and the angle
    patched in, checked against :func:`msg_tools.typesupport.serialize` on a sample of them.
    """
    from kinematic_estimator.core.config import default_values, estimator_config
    from kinematic_estimator.offline.synth import Scenario, trajectory
    from msg_tools.bag import BagWriter

    offset = estimator_config(default_values()).geometry.left_arm_offset_m
    traj = trajectory(Scenario(rate_hz=rate_hz, duration_s=samples / rate_hz, noise_rad=noise_rad), offset)
    stamps, angles = traj.measured_stamps_ns[:, 0], traj.measured
    templates = _templates()
    _check_templates(templates, stamps, angles)
    with BagWriter(path, overwrite=True) as writer:
        for topic, _frame, _name in _TOPICS:
            writer.add_topic(topic, "sensor_msgs/msg/JointState")
        (right_topic, *_), (left_topic, *_) = _TOPICS
        right_t, left_t = templates
        for stamp, right, left in zip(stamps.tolist(), angles[:, 0].tolist(), angles[:, 1].tolist(), strict=True):
            writer.write_raw(right_topic, _patched(right_t, stamp, right), stamp)
            writer.write_raw(left_topic, _patched(left_t, stamp, left), stamp)
    return len(stamps)


def ensure_bag(samples: int) -> tuple[Path, float | None]:
    """The cached bag of ``samples`` pairs, written if missing; (path, seconds spent writing or None)."""
    from msg_tools.bag import bag_info
    from msg_tools.errors import BagError

    path = bag_path(samples)
    try:
        if bag_info(path).message_count == 2 * samples:
            return path, None
    except (BagError, OSError):
        pass
    BAG_DIR.mkdir(parents=True, exist_ok=True)
    if path.exists():
        shutil.rmtree(path)
    start = time.perf_counter()
    write_tactile_bag(path, samples)
    return path, time.perf_counter() - start


# -- measurements (child side) --------------------------------------------------------------


def read_bag(path: Path) -> int:
    """The bare read: every message of the bag, the tactile ones deserialised; returns pairs."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from msg_tools.bag import BagReader

    classes = {topic: JointState for topic, _frame, _name in _TOPICS}
    count = 0
    with BagReader(path) as reader:
        for raw in reader.messages():
            cls = classes.get(raw.topic)
            if cls is not None:
                deserialize_message(raw.data, cls)
                count += 1
    return count // 2


def _estimate(path: Path, offline: bool) -> int:
    """estimate_bag with the default parameters (as ``msg_tools estimate IN OUT``); returns estimates."""
    from kinematic_estimator.core.config import default_values, estimator_config
    from kinematic_estimator.offline.estimate import estimate_bag

    out = OUT_DIR / "tmp" / f"estimate_{path.name}{'_offline' if offline else ''}"
    try:
        summary = estimate_bag(path, out, estimator_config(default_values()), offline=offline, overwrite=True)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    return summary.estimates


def _measure_here(kind: str, path: Path) -> dict[str, object]:
    """One measurement in this (fresh) process: time, CPU, RSS after imports and peak RSS."""
    import rclpy.serialization  # noqa: F401 - imports before the baseline RSS, as the job needs them

    import kinematic_estimator.offline.estimate  # noqa: F401

    rss_start = peak_rss_mb()
    cpu0, start = cpu_seconds(), time.perf_counter()
    count = read_bag(path) if kind == "read" else _estimate(path, offline=kind == "estimate --offline")
    seconds = time.perf_counter() - start
    return {
        "kind": kind,
        "count": count,
        "seconds": seconds,
        "cpu_s": cpu_seconds() - cpu0,
        "rss_start_mb": rss_start,
        "peak_rss_mb": peak_rss_mb(),
    }


def measure(kind: str, path: Path) -> dict[str, object]:
    """:func:`_measure_here` in a fresh subprocess (its own peak RSS)."""
    env = child_env(domain_id())
    args = [sys.executable, "-m", "bench.bench_offline", "--measure", kind, str(path)]
    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- the core alone -------------------------------------------------------------------------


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


# -- profile --------------------------------------------------------------------------------

_STAGES = (  # (stage, path fragments); the first match wins
    (
        "write bag (mcap writer, BagWriter)",
        ("msg_tools/bag/writer.py", "mcap/writer", "mcap/_chunk_builder", "mcap/records", "mcap/data_stream"),
    ),
    ("read bag (mcap records, BagReader)", ("msg_tools/bag/", "mcap/")),
    ("serialise output (typesupport.serialize)", ("msg_tools/typesupport.py", "rosidl_parser")),
    ("conversions (input decode, marker messages)", ("conversions.py",)),
    ("filters (differentiation)", ("core/differentiation/",)),
    ("pairing", ("core/pairing.py",)),
    ("kinematics", ("core/kinematics.py",)),
    ("pipeline (sample assembly, batching, counters)", ("core/pipeline.py",)),
    ("estimate.py (decode loop, batching, encoding)", ("offline/estimate.py", "kinematic_estimator/output_encoder.py")),
)


def _stage(func: tuple[str, int, str]) -> str | None:
    """The stage a function's own time belongs to, or None: charge it to its callers."""
    filename, _line, name = func
    if filename == "~":  # a builtin: by name, or charged to its callers
        if "rclpy_deserialize" in name:
            return "deserialise input (rclpy, msg classes)"
        if "rclpy_serialize" in name:
            return "serialise output (typesupport.serialize)"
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


def profile_estimate(path: Path) -> tuple[float, list[tuple[str, float]]]:
    """estimate_bag under cProfile: (total profiled s, [(stage, s)] largest first)."""
    profiler = cProfile.Profile()
    profiler.runcall(_estimate, path, False)
    return stage_times(profiler, _stage, _OTHER)


# -- the whole part -------------------------------------------------------------------------


@dataclass
class OfflineResults:
    """Everything part 2 measured."""

    bags: list[tuple[int, float | None]] = field(default_factory=list)  # (samples, seconds to write or None)
    jobs: dict[tuple[str, int], dict] = field(default_factory=dict)
    core: list[tuple[str, float]] = field(default_factory=list)
    profile: tuple[int, float, list[tuple[str, float]]] | None = None


def run(quick: bool = False, offline_mode: bool = True, repeat: int = 1) -> OfflineResults:
    """Write (or reuse) the bags, time each job in its own process, the core, and the profile.

    With ``repeat`` > 1 every job runs that many times (each in a fresh process) and keeps its
    fastest run: on a shared machine the others' load only ever makes a run slower.
    """
    results = OfflineResults()
    sizes = QUICK_SIZES if quick else SIZES
    kinds = _KINDS if offline_mode else _KINDS[:2]
    for samples in sizes:
        path, seconds = ensure_bag(samples)
        results.bags.append((samples, seconds))
        for kind in kinds:
            runs = [measure(kind, path) for _ in range(max(1, repeat))]
            results.jobs[(kind, samples)] = min(runs, key=lambda job: job["seconds"])
    results.core = core_speeds(quick)
    profile_samples = QUICK_PROFILE_SAMPLES if quick else PROFILE_SAMPLES
    path, _seconds = ensure_bag(profile_samples)
    results.profile = (profile_samples, *profile_estimate(path))
    return results


def print_results(results: OfflineResults, command: str) -> None:
    """The throughput table, the memory verdict, the core table and the profile."""
    print(HEADER)
    print(f"command: {command}")
    for samples, seconds in results.bags:
        how = "cached" if seconds is None else f"written in {seconds:.1f} s"
        print(f"bag: {samples} paired samples at {RATE_HZ:g} Hz, {2 * samples} JointState messages ({how})")
    rows = []
    for (kind, samples), job in results.jobs.items():
        read = results.jobs[("read", samples)]
        rate = job["count"] / job["seconds"]
        rows.append(
            (
                kind,
                samples,
                f"{job['seconds']:.2f}",
                f"{rate:,.0f}",
                f"{job['seconds'] / read['seconds']:.2f}",
                f"{job['cpu_s']:.2f}",
                f"{job['rss_start_mb']:.0f}",
                f"{job['peak_rss_mb']:.0f}",
            )
        )
    headers = ("job (fresh process each)", "samples", "time s", "samples/s", "x read", "CPU s")
    print_table((*headers, "RSS start MiB", "peak RSS MiB"), rows)
    _print_verdicts(results)
    print()
    print_table(
        ("core alone (no bag, no DDS)", "items/s", "us/item"),
        [(k, f"{v:,.0f}", f"{1e6 / v:.2f}") for k, v in results.core],
    )
    if results.profile is not None:
        samples, total, stages = results.profile
        print(f"\nwhere estimate_bag's time goes (cProfile, {samples} samples, {total:.2f} s profiled)")
        print_table(("stage", "s", "share %"), [(k, f"{v:.2f}", f"{100 * v / total:.1f}") for k, v in stages])
    sys.stdout.flush()


def _print_verdicts(results: OfflineResults) -> None:
    sizes = sorted({samples for _kind, samples in results.jobs})
    large, small = sizes[-1], sizes[0]
    ratio = results.jobs[("estimate", large)]["seconds"] / results.jobs[("read", large)]["seconds"]
    print(f"estimate / read at {large} samples: {ratio:.2f}x (target <= 2x): {'met' if ratio <= 2.0 else 'missed'}")
    grow = results.jobs[("estimate", large)]["peak_rss_mb"] - results.jobs[("estimate", small)]["peak_rss_mb"]
    print(f"estimate peak RSS, {large} vs {small} samples: {grow:+.0f} MiB ({'flat' if abs(grow) < 20 else 'grows'})")


def main(argv: Sequence[str] | None = None) -> int:
    """Run part 2 alone (or, with --measure, one measurement of a subprocess)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"bags of {QUICK_SIZES} samples instead of {SIZES}")
    parser.add_argument("--no-offline-mode", action="store_true", help="skip estimate --offline")
    parser.add_argument("--repeat", type=int, default=1, help="run each job N times, keep the fastest")
    parser.add_argument("--measure", nargs=2, metavar=("KIND", "BAG"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.measure:
        kind, path = args.measure
        print(json.dumps(_measure_here(kind, Path(path))))
        return 0
    results = run(args.quick, not args.no_offline_mode, args.repeat)
    print_results(results, "python -m bench.bench_offline " + " ".join(sys.argv[1:] if argv is None else argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
