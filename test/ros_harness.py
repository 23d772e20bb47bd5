"""Shared test machinery for tests that run real nodes over real DDS (loopback, own domain id).

A node under test runs as a separate process (``python -m kinematic_estimator.estimator_node``,
``python -m msg_tools.replay_node``, ...), started by :func:`start_node`; the test talks to it
through a :class:`Probe`, an ordinary rclpy node in the test process with publishers and
subscribers. Nothing here fakes rclpy or DDS.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile

from msg_tools.processes import ros_env, stop_process

ROOT = Path(__file__).resolve().parents[1]
RELIABLE = QoSProfile(depth=10000)


def node_env() -> dict[str, str]:
    """The environment for a node subprocess: loopback DDS, this test process's domain id."""
    return ros_env(python_path=[ROOT])


def ros_args(parameters: dict[str, Any] | None = None, params_file: Path | None = None) -> list[str]:
    """``--ros-args -p name:=value ...`` for a node subprocess."""
    args = ["--ros-args"]
    if params_file is not None:
        args += ["--params-file", str(params_file)]
    for name, value in (parameters or {}).items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ["-p", f"{name}:={text}"]
    return args


@contextlib.contextmanager
def start_node(module: str, args: Sequence[str] = (), log_path: Path | None = None) -> Iterator[subprocess.Popen]:
    """Run ``python -m <module> <args>`` for the duration of the block, then SIGINT it (kill if stuck)."""
    log = open(log_path, "w") if log_path is not None else subprocess.DEVNULL  # noqa: SIM115
    process = subprocess.Popen(
        [sys.executable, "-m", module, *args], env=node_env(), cwd=ROOT, stdout=log, stderr=subprocess.STDOUT
    )
    try:
        yield process
    finally:
        stop_process(process)
        if log is not subprocess.DEVNULL:
            log.close()


class Probe:
    """The test's own rclpy node: publish, collect, and spin until a condition holds."""

    def __init__(self, name: str = "probe") -> None:
        self.node: Node = rclpy.create_node(name)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.received: dict[str, list[Any]] = {}
        self._matched: dict[Any, int] = {}

    def subscribe(self, msg_type: type, topic: str, qos: QoSProfile = RELIABLE) -> list[Any]:
        """Collect every message on ``topic`` into the returned list."""
        bucket = self.received.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, bucket.append, qos)
        return bucket

    def publisher(self, msg_type: type, topic: str, qos: QoSProfile = RELIABLE):
        """A publisher whose DDS matches are tracked (see :meth:`wait_matched`)."""
        holder: list[Any] = []
        callbacks = PublisherEventCallbacks(
            matched=lambda info: self._matched.__setitem__(holder[0], info.current_count)
        )
        publisher = self.node.create_publisher(msg_type, topic, qos, event_callbacks=callbacks)
        holder.append(publisher)
        self._matched[publisher] = 0
        return publisher

    def wait_matched(self, publishers: Sequence[Any], timeout_s: float = 15.0) -> None:
        """Wait for DDS's matched event on every publisher: the graph's subscription count can run
        ahead of the match, and what is published in between is lost to that subscription."""
        ok = self.spin_until(lambda: all(self._matched.get(p, 0) > 0 for p in publishers), timeout_s)
        assert ok, "the node under test never matched our publishers (did it start?)"

    def spin_until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        """Spin until ``condition()`` or the timeout; returns whether the condition held."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def spin_for(self, duration_s: float) -> None:
        self.spin_until(lambda: False, duration_s)

    def wait_for_subscribers(self, publishers: Sequence[Any], timeout_s: float = 15.0) -> None:
        ok = self.spin_until(lambda: all(p.get_subscription_count() > 0 for p in publishers), timeout_s)
        assert ok, "the node under test never subscribed (did it start?)"

    def wait_for_publisher(self, topic: str, timeout_s: float = 15.0) -> None:
        ok = self.spin_until(lambda: self.node.count_publishers(topic) > 0, timeout_s)
        assert ok, f"nobody publishes {topic} (did the node start?)"

    def call(self, srv_type: type, name: str, request: Any, timeout_s: float = 20.0) -> Any:
        """Call a service, resending every 2 s until answered (for idempotent requests only).

        Resending matters after a server was killed: its endpoint lingers in discovery, so
        ``wait_for_service`` can succeed before the request can reach the server that replaced it.
        """
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout_s), f"service {name} not available"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            future = client.call_async(request)
            if self.spin_until(future.done, min(2.0, max(0.0, deadline - time.monotonic()))):
                return future.result()
        raise AssertionError(f"service {name} did not answer")

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
