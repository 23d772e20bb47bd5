"""The two halves of the node benchmark's driver, each its own process (no GIL shared with the other).

``python -m bench.node_driver send --node-pid PID --rates 100 500 --pairs 2000``
    Publishes paired tactile messages (sensor_msgs/JointState, the same header stamp on the right
    and the left message of a pair; angles from :func:`kinematic_estimator.offline.synth.trajectory`, noise 1e-3
    rad) at each rate in turn, paced by ``time.sleep`` against absolute deadlines. The messages are
    serialised before sending starts, so a publish is one ``publish_raw``. Prints ``ready`` once
    DDS has matched both publishers (plus a settle time), waits for ``go`` on stdin, and prints one
    JSON line: per rate, the stamps, the monotonic time (ns) at which each pair's second message was
    handed to rclpy, and the CPU time of the node under test (``/proc/PID/stat``) and of itself.
    Stamps continue from rate to rate (no gap, no time jump), so the node's filters never restart.

``python -m bench.node_driver receive``
    Subscribes (raw bytes, reliable) to ``/object/configuration``, prints ``ready`` once matched,
    records the monotonic receipt time (ns) per header stamp, and at EOF on stdin prints one JSON
    line with them. Raw bytes and the events executor keep its cost per message small.

``python -m bench.node_driver callbacks --pairs 5000``
    In-process, without DDS delivery or an executor: each node class (relay, estimator, the
    packed what-if) is created and its two tactile subscription callbacks are called directly
    with deserialised 1 kHz messages, as the executor would call them; prints one JSON line with
    the CPU time per pair of each and, for the estimators, where it goes (cProfile by stage). The
    difference to the node's CPU per pair over DDS is the executor's and the middleware's share.

Both clocks are CLOCK_MONOTONIC, which is system-wide on Linux, so the two processes' times
compare directly.
"""

from __future__ import annotations

import argparse
import cProfile
import inspect
import json
import math
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory

from bench.common import cpu_seconds, stage_times
from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.interface import CONFIGURATION_TOPIC, INPUT_QOS, absolute
from kinematic_estimator.offline.synth import Scenario, tactile_topics, trajectory
from msg_tools.stamps import ns_to_stamp

__all__ = ["CALLBACK_NODES", "Segment", "main", "plan_segments"]

TACTILE_TOPICS = tactile_topics("angle")
OUTPUT_TOPIC = absolute(CONFIGURATION_TOPIC)
_RECEIVE_QOS = QoSProfile(depth=10000)  # reliable, as the node's outputs: we must not lose any
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time right after the 4-byte CDR encapsulation
_FIRST_STAMP_S = 1.0
_NOISE_RAD = 1e-3
_MATCH_TIMEOUT_S = 30.0
_SETTLE_S = 0.5


@dataclass(frozen=True)
class Segment:
    """One rate's worth of pairs: stamps (ns) and the serialised right and left messages."""

    rate_hz: float
    stamps_ns: list[int]
    right: list[bytes]
    left: list[bytes]


def plan_segments(rates_hz: Sequence[float], pairs: int) -> list[Segment]:
    """The pairs to send at each rate: a continuous stamp timeline, real angles of the paper's scenario."""
    offset = estimator_config(default_values()).geometry.left_arm_offset_m
    segments = []
    start_ns = round(_FIRST_STAMP_S * 1e9)
    for index, rate in enumerate(rates_hz):
        scenario = Scenario(
            rate_hz=rate, duration_s=pairs / rate, start_time_s=start_ns * 1e-9, noise_rad=_NOISE_RAD, seed=index
        )
        traj = trajectory(scenario, offset)
        stamps = traj.measured_stamps_ns[:, 0].tolist()
        sides = [_serialised(stamps, traj.measured[:, side].tolist(), side) for side in (0, 1)]
        segments.append(Segment(rate, stamps, sides[0], sides[1]))
        start_ns = stamps[-1] + round(1e9 / rates_hz[min(index + 1, len(rates_hz) - 1)])
    return segments


def _serialised(stamps_ns: list[int], angles: list[float], side: int) -> list[bytes]:
    frame, name = (("right_arm", "theta1"), ("left_arm", "theta2"))[side]
    return [
        serialize_message(
            JointState(header=Header(stamp=ns_to_stamp(stamp), frame_id=frame), name=[name], position=[angle])
        )
        for stamp, angle in zip(stamps_ns, angles, strict=True)
    ]


# -- sender ---------------------------------------------------------------------------------


class _Sender:
    """Publishers on both tactile topics whose DDS matches are tracked."""

    def __init__(self) -> None:
        self.node: Node = rclpy.create_node("bench_sender")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._matched = [0, 0]
        self.publishers = [self._publisher(topic, i) for i, topic in enumerate(TACTILE_TOPICS)]

    def _publisher(self, topic: str, index: int):
        callbacks = PublisherEventCallbacks(matched=lambda info: self._matched.__setitem__(index, info.current_count))
        return self.node.create_publisher(JointState, topic, INPUT_QOS, event_callbacks=callbacks)

    def wait_matched(self, timeout_s: float) -> bool:
        """Spin until both publishers are matched, then settle; False on timeout."""
        ok = _spin_until(self.executor, lambda: min(self._matched) > 0, timeout_s)
        _spin_until(self.executor, lambda: False, _SETTLE_S)
        return ok

    def send(self, segment: Segment, node_pid: int, drain_s: float) -> dict[str, object]:
        """Publish a segment paced at its rate; then wait ``drain_s`` for the node to catch up."""
        right_pub, left_pub = self.publishers
        period_ns = 1e9 / segment.rate_hz
        published = [0] * len(segment.stamps_ns)
        node_cpu0, own_cpu0 = cpu_seconds(node_pid), cpu_seconds()
        start = time.monotonic_ns()
        for i, (right, left) in enumerate(zip(segment.right, segment.left, strict=True)):
            delay_ns = start + i * period_ns - time.monotonic_ns()
            if delay_ns > 0:
                time.sleep(delay_ns * 1e-9)
            right_pub.publish(right)
            published[i] = time.monotonic_ns()
            left_pub.publish(left)
        end = time.monotonic_ns()
        own_cpu = cpu_seconds() - own_cpu0
        time.sleep(drain_s)
        return {
            "rate_hz": segment.rate_hz,
            "stamps_ns": segment.stamps_ns,
            "published_ns": published,
            "send_s": (end - start) * 1e-9,
            "window_s": (time.monotonic_ns() - start) * 1e-9,
            "node_cpu_s": cpu_seconds(node_pid) - node_cpu0,
            "driver_cpu_s": own_cpu,
        }


def _spin_until(executor: SingleThreadedExecutor, condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.01)
    return condition()


def _send(args: argparse.Namespace) -> int:
    segments = plan_segments(args.rates, args.pairs)
    rclpy.init()
    try:
        sender = _Sender()
        if not sender.wait_matched(_MATCH_TIMEOUT_S):
            print("error: the node under test never matched the tactile publishers", file=sys.stderr)
            return 1
        print("ready", flush=True)
        if sys.stdin.readline().strip() != "go":
            return 1
        results = [sender.send(segment, args.node_pid, args.drain_s) for segment in segments]
        print(json.dumps(results), flush=True)
    finally:
        rclpy.try_shutdown()
    return 0


# -- receiver -------------------------------------------------------------------------------


class _Receiver:
    """Records the receipt time of every output message by its header stamp."""

    def __init__(self) -> None:
        self.node: Node = rclpy.create_node("bench_receiver")
        self.stamps: list[int] = []
        self.received: list[int] = []
        self.matched = 0
        callbacks = SubscriptionEventCallbacks(matched=lambda info: setattr(self, "matched", info.current_count))
        self.node.create_subscription(
            JointTrajectory, OUTPUT_TOPIC, self._on_message, _RECEIVE_QOS, event_callbacks=callbacks, raw=True
        )

    def _on_message(self, data: bytes) -> None:
        now = time.monotonic_ns()
        sec, nanosec = _STAMP.unpack_from(data, 4)
        self.stamps.append(sec * 1_000_000_000 + nanosec)
        self.received.append(now)


def _make_executor():
    try:
        from rclpy.experimental.events_executor import EventsExecutor

        return EventsExecutor()
    except ImportError:  # older rclpy: the default executor (slower per message)
        return SingleThreadedExecutor()


def _receive(_args: argparse.Namespace) -> int:
    rclpy.init()
    try:
        receiver = _Receiver()
        executor = _make_executor()
        executor.add_node(receiver.node)
        stop = threading.Event()
        threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
        deadline = time.monotonic() + _MATCH_TIMEOUT_S
        while not receiver.matched and time.monotonic() < deadline and not stop.is_set():
            executor.spin_once(timeout_sec=0.01)
        print("ready" if receiver.matched else "error: never matched", flush=True)
        cpu0 = cpu_seconds()
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
        result = {"stamps_ns": receiver.stamps, "received_ns": receiver.received, "cpu_s": cpu_seconds() - cpu0}
        print(json.dumps(result), flush=True)
    finally:
        rclpy.try_shutdown()
    return 0


# -- callbacks alone -------------------------------------------------------------------------

#: The node classes timed by ``callbacks`` (module:class).
CALLBACK_NODES = {
    "relay": "bench.relay_node:RelayNode",
    "estimator": "kinematic_estimator.estimator_node:EstimatorNode",
    "est.packed": "bench.packed_estimator_node:PackedEstimatorNode",
}
_CALLBACK_STAGES = (  # (stage, path fragments), first match wins; builtins named "publish" are publishing
    ("pipeline (core: pairing, filters, kinematics)", ("kinematic_estimator/core/",)),
    ("messages (conversions, msg classes, in and out)", ("conversions.py", "_msgs/msg/", "builtin_interfaces")),
    ("encode (OutputEncoder)", ("msg_tools/estimate.py", "msg_tools/typesupport.py")),
    ("publish (rclpy)", ("rclpy/publisher.py",)),
    (
        "node (the node's callback, clock, logging)",
        ("estimator_node.py", "diagnostics.py", "relay_node.py", "rclpy/"),
    ),
)


def _callback_stage(func: tuple[str, int, str]) -> str | None:
    filename, _line, name = func
    if filename == "~":
        return "publish (rclpy)" if "publish" in name else None
    for stage, fragments in _CALLBACK_STAGES:
        if any(fragment in filename for fragment in fragments):
            return stage
    return None


def _tactile_callbacks(node: Node) -> list[Callable[[JointState, int], None]]:
    """The node's two tactile subscription callbacks, each as f(msg, sequence number)."""
    by_topic = {sub.topic_name: sub.callback for sub in node.subscriptions}
    out = []
    for topic in TACTILE_TOPICS:
        callback = by_topic[topic]
        try:  # rclpy passes the message info only to callbacks that cannot take the message alone
            inspect.signature(callback).bind(object())
            out.append(lambda msg, _seq, cb=callback: cb(msg))
        except TypeError:
            out.append(lambda msg, seq, cb=callback: cb(msg, {"publication_sequence_number": seq}))
    return out


def _time_callbacks(
    node: Node, pairs: list[tuple[JointState, JointState]], warmup: int, timed: int
) -> tuple[float, cProfile.Profile]:
    """CPU s per pair of the node's tactile callbacks: ``warmup`` pairs, ``timed`` pairs timed, the
    rest (later stamps: the node must see new pairs) profiled."""
    right, left = _tactile_callbacks(node)
    profiler = cProfile.Profile()
    start = 0.0
    for seq, (msg_r, msg_l) in enumerate(pairs, 1):
        if seq == warmup + 1:
            start = time.process_time()
        elif seq == warmup + timed + 1:
            per_pair = (time.process_time() - start) / timed
            profiler.enable()
        right(msg_r, seq)
        left(msg_l, seq)
    profiler.disable()
    return per_pair, profiler


def _callbacks(args: argparse.Namespace) -> int:
    import importlib

    warmup = 300
    segment = plan_segments([1000.0], warmup + args.pairs + args.pairs // 2)[0]
    pairs = [
        (deserialize_message(r, JointState), deserialize_message(l, JointState))
        for r, l in zip(segment.right, segment.left, strict=True)
    ]
    rclpy.init(args=["node_driver", "--ros-args", "-p", "publish_markers:=false"])
    result: dict[str, object] = {}
    try:
        for name, target in CALLBACK_NODES.items():
            module, cls = target.split(":")
            try:
                node = getattr(importlib.import_module(module), cls)()
            except Exception as exc:  # a what-if that no longer fits the node: skip it, say why
                result[name] = {"error": f"{type(exc).__name__}: {exc}"}
                continue
            per_pair, profiler = _time_callbacks(node, pairs, warmup, args.pairs)
            total, stages = stage_times(profiler, _callback_stage, "other")
            result[name] = {"us_per_pair": per_pair * 1e6, "stages": [(k, v / total) for k, v in stages]}
            node.destroy_node()
    finally:
        rclpy.try_shutdown()
    print(json.dumps(result), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``send``, ``receive`` or ``callbacks`` (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    roles = parser.add_subparsers(dest="role", required=True)
    send = roles.add_parser("send", help="publish paired tactile messages at rising rates")
    send.add_argument("--node-pid", type=int, required=True, help="process whose CPU time is measured")
    send.add_argument("--rates", type=float, nargs="+", required=True, help="pair rates (Hz)")
    send.add_argument("--pairs", type=int, required=True, help="pairs per rate")
    send.add_argument("--drain-s", type=float, default=1.0, help="wait after each rate (s)")
    roles.add_parser("receive", help="record output receipt times by stamp")
    callbacks = roles.add_parser("callbacks", help="time the nodes' callbacks in-process")
    callbacks.add_argument("--pairs", type=int, default=5000, help="pairs to time (after 300 warm-up pairs)")
    args = parser.parse_args(argv)
    if any(not (math.isfinite(r) and r > 0) for r in getattr(args, "rates", [1.0])):
        parser.error("rates must be positive")
    return {"send": _send, "receive": _receive, "callbacks": _callbacks}[args.role](args)


if __name__ == "__main__":
    sys.exit(main())
