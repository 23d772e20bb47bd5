"""A test's publisher in its own process: serialised messages on a timeline, paced, with sync points.

``python test/feeder.py PLAN`` reads a pickled plan (:func:`write_plan`):

* ``topics``: ``[(topic, type name, reliable)]`` -- one publisher each (depth 10000);
* ``events``: ``[(due s, topic index, CDR bytes)]`` in publishing order, or ``(due s, "sync", label)``;
* ``keep_gaps``: if true, a message never goes out sooner after the previous one than planned (a
  late feeder stretches the timeline instead of catching up, so silences are never shortened).

It prints ``ready`` once DDS has matched every publisher with a subscription, waits for ``go`` on
stdin, then publishes each message at its due time after the start (``time.sleep`` to absolute
deadlines: a late message is published at once, never skipped). At a sync point it prints
``sync <label>`` and waits for ``go`` again; the timeline after it shifts by the wait. At the end
it waits until reliable publishers' messages are acknowledged and prints ``done <most late, ms>``.

Publishing from its own process, the test's Python (its probe node, its assertions) can never hold
the sender back, and the sender can never hold back the test.
"""

from __future__ import annotations

import pickle
import sys
import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from msg_tools.typesupport import get_message_class

MATCH_TIMEOUT_S = 30.0
SETTLE_S = 0.3  # the subscriptions' own view of the match lags ours a little


def write_plan(path: Path, topics: list[tuple[str, str, bool]], events: list[tuple], keep_gaps: bool = False) -> Path:
    """Write a feeder plan (see the module docstring) and return its path."""
    with open(path, "wb") as file:
        pickle.dump({"topics": topics, "events": events, "keep_gaps": keep_gaps}, file)
    return path


def main(argv: list[str]) -> int:
    with open(argv[1], "rb") as file:
        plan = pickle.load(file)
    rclpy.init()
    node = rclpy.create_node(f"feeder_{time.monotonic_ns()}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    matched = [0] * len(plan["topics"])
    publishers = []
    for index, (topic, type_name, reliable) in enumerate(plan["topics"]):
        qos = QoSProfile(depth=10000)
        if not reliable:
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        callbacks = PublisherEventCallbacks(matched=lambda info, i=index: matched.__setitem__(i, info.current_count))
        publishers.append(node.create_publisher(get_message_class(type_name), topic, qos, event_callbacks=callbacks))
    deadline = time.monotonic() + MATCH_TIMEOUT_S
    while min(matched) == 0 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    if min(matched) == 0:
        print(f"error: not matched: {[t for (t, _, _), m in zip(plan['topics'], matched, strict=True) if not m]}")
        return 1
    end = time.monotonic() + SETTLE_S
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
    print("ready", flush=True)
    if sys.stdin.readline().strip() != "go":
        return 1
    start, late_s = time.monotonic(), 0.0
    keep_gaps = plan.get("keep_gaps", False)
    for due_s, index, payload in plan["events"]:
        if index == "sync":
            paused = time.monotonic()
            print(f"sync {payload}", flush=True)
            if sys.stdin.readline().strip() != "go":
                return 1
            start += time.monotonic() - paused
            continue
        delay = start + due_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif keep_gaps:
            start -= delay  # behind: move the rest of the timeline, keep its gaps
        else:
            late_s = max(late_s, -delay)
        publishers[index].publish(payload)
    for publisher, (_topic, _type, reliable) in zip(publishers, plan["topics"], strict=True):
        if reliable:
            publisher.wait_for_all_acked(Duration(seconds=10))
    print(f"done {late_s * 1e3:.1f}", flush=True)
    sys.stdin.readline()  # stay matched until the test lets us go
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
