"""Resume a paused ``replay_node`` once everything that must hear it is subscribed.

``python -m kinematic_estimator.offline.resume_replay TIMEOUT_S TOPIC=N ...`` waits (a node of its
own, in its own process) until each ``TOPIC`` has at least ``N`` subscribers in the ROS graph, gives
both ends of each match half a second, then calls ``/replay_node/resume`` (std_srvs/Trigger).
Exit status 0 when resumed; 1 when the subscribers did not come within ``TIMEOUT_S``; 2 when the
service did not appear; 3 when it did not answer with success. The demo and the soak start
``replay_node`` paused (``start_paused:=true``) and the estimator and the recorder with it, then
run this: no message is published before its consumers can take it.

:func:`resume_when_ready` runs it and says whether the replay was resumed.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence

from msg_tools.replay_node import NODE_NAME as REPLAY_NODE_NAME
from msg_tools.replay_node import RESUME_SERVICE

__all__ = ["main", "resume_when_ready"]

_SETTLE_S = 0.5  # after the graph shows a match, both of its ends see it within this
_SERVICE_TIMEOUT_S = 10.0


def resume_when_ready(env: dict[str, str], timeout_s: float, subscribers: Mapping[str, int]) -> bool:
    """Run this module in a child process with ``env``; True once the replay was resumed."""
    args = [f"{topic}={count}" for topic, count in subscribers.items()]
    result = subprocess.run([sys.executable, "-m", __name__, str(timeout_s), *args], env=env, timeout=timeout_s + 30)
    return result.returncode == 0


def _wanted(specs: Sequence[str]) -> dict[str, int]:
    wanted = {}
    for spec in specs:
        topic, _, count = spec.rpartition("=")
        if not topic or not count.isdigit():
            raise SystemExit(f"resume_replay: expected TOPIC=N, got {spec!r}")
        wanted[topic] = int(count)
    return wanted


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="resume_replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("timeout_s", type=float)
    parser.add_argument("subscribers", nargs="+", metavar="TOPIC=N")
    args = parser.parse_args(argv)
    wanted = _wanted(args.subscribers)

    import rclpy
    from std_srvs.srv import Trigger

    rclpy.init()
    try:
        node = rclpy.create_node("resume_replay_probe")

        def ready() -> bool:
            return all(node.count_subscribers(topic) >= count for topic, count in wanted.items())

        deadline = time.monotonic() + args.timeout_s
        while time.monotonic() < deadline and not ready():
            time.sleep(0.1)
        if not ready():
            return 1
        time.sleep(_SETTLE_S)
        client = node.create_client(Trigger, f"/{REPLAY_NODE_NAME}/{RESUME_SERVICE.removeprefix('~/')}")
        if not client.wait_for_service(timeout_sec=_SERVICE_TIMEOUT_S):
            return 2
        future = client.call_async(Trigger.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=_SERVICE_TIMEOUT_S)
        return 0 if future.done() and future.result().success else 3
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
