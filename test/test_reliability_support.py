"""Shared machinery of the ``test_reliability_*`` tests (this module holds no tests).

:class:`Estimator` is a probe's view of one ``estimator_node`` process: publishers on its tactile
inputs, and every configuration and /diagnostics message it publishes. The helpers read
diagnostics values, resident memory and synthetic trajectories.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Point, PointStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory

from bench.soak import rss_kib
from kinematic_estimator.conversions import ns_to_stamp, stamp_to_ns
from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.interface import CONFIGURATION_TOPIC, DIAGNOSTICS_TOPIC, absolute
from kinematic_estimator.offline.synth import Scenario, Trajectory, tactile_topics, trajectory
from ros_harness import ROOT, Probe, node_env

__all__ = [
    "CONFIG",
    "ESTIMATOR",
    "REPLAY",
    "Estimator",
    "assert_positions_match",
    "diagnostics_values",
    "rss_kib",
    "run_module",
    "stamps_of",
    "synthetic",
]

ESTIMATOR = "kinematic_estimator.estimator_node"
REPLAY = "msg_tools.replay_node"
CONFIG = estimator_config(default_values())


def synthetic(duration_s: float, rate_hz: float = 100.0, **changes: Any) -> Trajectory:
    """The default scenario's exact, noise-free trajectory (closed form, see kinematic_estimator.offline.synth)."""
    scenario = Scenario(**({"duration_s": duration_s, "rate_hz": rate_hz, "noise_rad": 0.0} | changes))
    return trajectory(scenario, CONFIG.geometry.left_arm_offset_m)


def stamps_of(messages: Sequence[Any]) -> list[int]:
    """The header stamps (ns) of ``messages``, in arrival order."""
    return [stamp_to_ns(m.header.stamp) for m in messages]


def diagnostics_values(array: DiagnosticArray, task: str) -> dict[str, str] | None:
    """The key/values of status ``estimator_node: <task>`` in one DiagnosticArray (None if absent)."""
    for status in array.status:
        if status.name.endswith(f": {task}"):
            return {kv.key: kv.value for kv in status.values}
    return None


def run_module(module: str, args: Sequence[str], timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    """``python -m module args`` to its end, output captured (for processes that must fail)."""
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        env=node_env(),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


class Estimator:
    """A probe's publishers on an estimator's inputs and subscriptions on its outputs."""

    def __init__(self, probe: Probe, mode: str = "angle", publish: bool = True) -> None:
        self.probe = probe
        self.mode = mode
        self.configs: list[JointTrajectory] = probe.subscribe(JointTrajectory, absolute(CONFIGURATION_TOPIC))
        self.diagnostics: list[DiagnosticArray] = probe.subscribe(DiagnosticArray, DIAGNOSTICS_TOPIC)
        self.pubs: list[Any] = []
        if publish:
            msg_type = JointState if mode == "angle" else PointStamped
            self.pubs = [probe.publisher(msg_type, topic) for topic in tactile_topics(mode)]
            probe.wait_matched(self.pubs)
        self.hear_new_node()

    def hear_new_node(self) -> None:
        """Wait until a (new) estimator's /diagnostics reach us: discovery is through, both ways."""
        seen = len(self.diagnostics)
        assert self.probe.spin_until(lambda: len(self.diagnostics) > seen, 20.0), "no estimator heard"
        self.probe.spin_for(0.3)  # its other endpoints match about as fast

    def message(self, stamp_ns: int, angle: float) -> JointState | PointStamped:
        """The tactile message of ``angle`` at ``stamp_ns`` in this input mode."""
        header = Header(stamp=ns_to_stamp(stamp_ns))
        if self.mode == "angle":
            return JointState(header=header, position=[angle])
        r = CONFIG.geometry.arm_radius_m
        return PointStamped(header=header, point=Point(x=r * math.cos(angle), y=r * math.sin(angle)))

    def send(self, side: int, msg: Any) -> None:
        """Publish one message on the right (0) or left (1) input."""
        self.pubs[side].publish(msg)

    def pace(self, start: float, i: int, rate_hz: float) -> None:
        """Serve callbacks, then sleep until sample ``i + 1`` is due."""
        self.probe.spin_until(lambda: False, max(0.0, start + (i + 1) / rate_hz - time.monotonic()))

    def wait_outputs(self, count: int, timeout_s: float = 10.0) -> bool:
        return self.probe.spin_until(lambda: len(self.configs) >= count, timeout_s)

    def settle(self, period_s: float) -> dict[str, dict[str, str]]:
        """Wait for two more /diagnostics (the last one is after everything sent); its values by task."""
        seen = len(self.diagnostics)
        assert self.probe.spin_until(lambda: len(self.diagnostics) >= seen + 2, 4 * period_s + 5.0)
        return self.latest()

    def latest(self) -> dict[str, dict[str, str]]:
        """Every task's values in the latest /diagnostics of the estimator."""
        array = self.diagnostics[-1]
        return {s.name.split(": ", 1)[1]: {kv.key: kv.value for kv in s.values} for s in array.status}

    def latest_level(self, task: str) -> tuple[bytes, str] | None:
        """(level, message) of ``task`` in the latest /diagnostics."""
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name.endswith(f": {task}"):
                    return status.level, status.message
        return None


def assert_positions_match(configs: Sequence[JointTrajectory], traj: Trajectory, atol: float = 5e-4) -> None:
    """theta1, theta2 of every output equal the true angles at its stamp (pairs are never mixed up)."""
    index = {int(s): i for i, s in enumerate(traj.stamps_ns)}
    for msg in configs:
        i = index[stamp_to_ns(msg.header.stamp)]
        np.testing.assert_allclose(msg.points[0].positions[:2], traj.theta[i], atol=atol)
