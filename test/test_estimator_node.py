"""estimator_node as a separate process on real DDS (loopback), fed and read back by a probe node.

Reference values are the exact ground truth of a synthesised trajectory (closed-form angles,
rates and accelerations through eqs. 7, 11-19, which test_kinematics checks against sympy); the
node's path to its numbers -- messages, pairing, filtering, the pipeline -- is independent of it.
"""

from __future__ import annotations

import math
import signal
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Point, PointStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

from kinematic_estimator.conversions import ns_to_stamp, stamp_to_ns
from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.interface import (
    CONFIGURATION_TOPIC,
    DIAGNOSTICS_TOPIC,
    JOINT_NAMES,
    LEFT_OFFSET_TOPIC,
    LEFT_OFFSET_TYPE,
    PASSIVE_JOINT_TOPIC,
    RESET_SERVICE,
    TACTILE_TYPES,
    absolute,
)
from kinematic_estimator.offline.synth import Scenario, SineTerm, ground_truth, tactile_topics, trajectory
from ros_harness import Feeder, Probe, reliable_inputs, ros_args, start_node

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.usefixtures("ros_context")]

NODE = "kinematic_estimator.estimator_node"
CONFIG = estimator_config(default_values())


class Feed:
    """A trajectory's samples sent to the node's inputs from a feeder process (``test/feeder.py``),
    paced in real time, and the node's outputs collected by the probe.

    Build the timeline with :meth:`samples`, :meth:`message` / :meth:`send` and :meth:`sync`, then
    :meth:`run` it. The feeder's publishers are reliable; whether the node's inputs are is the
    node's QoS (default: sensor data, best effort; :func:`reliable_inputs`: reliable, keep all).
    """

    def __init__(self, probe: Probe, tmp_path: Path, mode: str = "angle", offset: bool = False) -> None:
        self.probe, self.tmp_path, self.mode = probe, tmp_path, mode
        self.topics = [(topic, TACTILE_TYPES[mode], True) for topic in tactile_topics(mode)]
        if offset:
            self.topics.append((absolute(LEFT_OFFSET_TOPIC), LEFT_OFFSET_TYPE, True))
        self.events: list[tuple] = []
        self.time_s = 0.0
        self.configs = probe.subscribe(JointTrajectory, absolute(CONFIGURATION_TOPIC))
        self.joints = probe.subscribe(MultiDOFJointTrajectory, absolute(PASSIVE_JOINT_TOPIC))
        self.diagnostics = probe.subscribe(DiagnosticArray, DIAGNOSTICS_TOPIC)
        probe.wait_for_publisher(absolute(CONFIGURATION_TOPIC))
        self._runs = 0

    def message(self, side: int, stamp_ns: int, angle: float):
        header = Header(stamp=ns_to_stamp(stamp_ns))
        if self.mode == "angle":
            return JointState(header=header, position=[angle])
        r = CONFIG.geometry.arm_radius_m
        return PointStamped(header=header, point=Point(x=r * math.cos(angle), y=r * math.sin(angle)))

    def send(self, side: int, msg) -> None:
        """One message on input ``side`` (0 right, 1 left, 2 arm offset), now on the timeline."""
        self.events.append((self.time_s, side, msg))

    def sync(self, label: str) -> None:
        """A point where the feeder waits for the test (see :meth:`run`)."""
        self.events.append((self.time_s, "sync", label))

    def samples(self, stamps_ns, angles, rate_hz: float, offsets=None, skip=None, sync_after=()) -> None:
        """Sample i of both sides (and the offset) at i / rate_hz after the current end of the timeline;
        ``skip(i, side)`` leaves a message out; a sync point after each sample in ``sync_after``."""
        start = self.time_s
        for i in range(len(stamps_ns)):
            self.time_s = start + i / rate_hz
            stamp = int(stamps_ns[i])
            if offsets is not None:
                point = Point(x=float(offsets[i][0]), y=float(offsets[i][1]))
                self.send(2, PointStamped(header=Header(stamp=ns_to_stamp(stamp)), point=point))
            for side in range(2):
                if skip is None or not skip(i, side):
                    self.send(side, self.message(side, stamp, float(angles[i][side])))
            if i in sync_after:
                self.sync(str(i))
        self.time_s = start + len(stamps_ns) / rate_hz

    def run(self, on_sync=None, keep_gaps: bool = False) -> float:
        """Send the timeline (the probe collects meanwhile); returns the most a message was late (ms)."""
        self._runs += 1
        feeder = Feeder(self.probe, self.tmp_path / f"plan_{self._runs}.pkl", self.topics, self.events, keep_gaps)
        try:
            feeder.wait_ready()
            return feeder.run(on_sync)
        finally:
            feeder.close()
            self.events, self.time_s = [], 0.0

    def publish(self, stamps_ns, angles, rate_hz: float, offsets=None) -> None:
        """:meth:`samples`, then :meth:`run`."""
        self.samples(stamps_ns, angles, rate_hz, offsets)
        self.run()

    def wait_outputs(self, count: int, timeout_s: float = 10.0) -> bool:
        return self.probe.spin_until(lambda: len(self.configs) >= count, timeout_s)

    def latest_status(self, task: str) -> DiagnosticStatus | None:
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name.endswith(f": {task}"):
                    return status
        return None

    def status_after(self, task: str, right: int, left: int, timeout_s: float = 15.0) -> DiagnosticStatus:
        """``task``'s status in the first /diagnostics published after the node had received at least
        ``right`` and ``left`` tactile messages (it says what the node knew then, whatever the timing)."""
        seen = 0
        found: list[DiagnosticStatus] = []

        def arrived() -> bool:
            nonlocal seen
            while seen < len(self.diagnostics):
                array = self.diagnostics[seen]
                seen += 1
                statuses = {s.name.split(": ", 1)[1]: s for s in array.status}
                pairing = values(statuses["pairing"])
                if int(pairing["received_right"]) >= right and int(pairing["received_left"]) >= left:
                    found.append(statuses[task])
                    return True
            return False

        assert self.probe.spin_until(arrived, timeout_s), f"no /diagnostics after {right}, {left} messages"
        return found[0]


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def scenario(**changes) -> Scenario:
    return Scenario(**({"duration_s": 3.0, "noise_rad": 0.0} | changes))


def by_stamp(configs: list[JointTrajectory]) -> dict[int, JointTrajectory]:
    return {stamp_to_ns(m.header.stamp): m for m in configs}


def assert_matches_truth(configs, traj, truth, warmup_s=0.5, tol=(3e-4, 3e-2, 1.0)):
    """Positions, velocities, accelerations of every output match the exact truth at its stamp.

    Sliding d is measured from the node's reference sample, its first output: the truth's d is
    re-referenced to that sample (eq. 12 is a difference, so d_ref(i) = d(i) - d(ref)).
    """
    index = {int(s): i for i, s in enumerate(traj.stamps_ns)}
    t0 = int(traj.stamps_ns[0])
    d_ref = truth.d[index[stamp_to_ns(configs[0].header.stamp)]]
    checked = 0
    for msg in configs:
        stamp = stamp_to_ns(msg.header.stamp)
        i = index[stamp]
        assert list(msg.joint_names) == list(JOINT_NAMES)
        point = msg.points[0]
        d = truth.d[i] - d_ref
        expected_pos = [*traj.theta[i], *truth.l[i], *d, traj.theta[i, 1] - traj.theta[i, 0]]
        np.testing.assert_allclose(point.positions, expected_pos, atol=tol[0])
        if stamp - t0 < warmup_s * 1e9:
            continue
        expected_vel = [
            *traj.theta_rate[i],
            *truth.l_rate[i],
            *truth.d_rate[i],
            np.diff(traj.theta_rate[i])[0],
        ]
        expected_acc = [
            *traj.theta_accel[i],
            *truth.l_accel[i],
            *truth.d_accel[i],
            np.diff(traj.theta_accel[i])[0],
        ]
        np.testing.assert_allclose(point.velocities, expected_vel, atol=tol[1])
        np.testing.assert_allclose(point.accelerations, expected_acc, atol=tol[2])
        checked += 1
    assert checked > 0


@pytest.mark.parametrize("rate_hz", [100.0, 1000.0])
def test_outputs_match_truth_and_every_pair_comes_out(probe: Probe, rate_hz: float, tmp_path: Path) -> None:
    sc = scenario(rate_hz=rate_hz, duration_s=3.0 if rate_hz == 100.0 else 2.0)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    truth = ground_truth(traj, CONFIG)
    # The node's default input QoS (sensor data: best effort): the feeder paces itself in its own
    # process and the node drains its queues, so nothing is dropped however the machine is loaded.
    with start_node(NODE, ros_args({"publish_markers": False}), tmp_path / "node.log"):
        feed = Feed(probe, tmp_path)
        feed.publish(traj.stamps_ns, traj.measured, rate_hz)
        assert feed.wait_outputs(len(traj.stamps_ns)), f"{len(feed.configs)} of {len(traj.stamps_ns)} out"
        probe.spin_for(0.3)
    assert len(feed.configs) == len(traj.stamps_ns) == len(feed.joints)
    stamps = [stamp_to_ns(m.header.stamp) for m in feed.configs]
    assert stamps == sorted(traj.stamps_ns.tolist())
    assert_matches_truth(feed.configs, traj, truth)
    # Passive joint: p3 through eq. 7, its rate through eq. 14.
    last = feed.joints[-1]
    i = len(traj.stamps_ns) - 1
    np.testing.assert_allclose(
        [last.points[0].transforms[0].translation.x, last.points[0].transforms[0].translation.y],
        truth.p3[i],
        atol=1e-4,
    )
    np.testing.assert_allclose(
        [last.points[0].velocities[0].linear.x, last.points[0].velocities[0].linear.y],
        truth.p3_rate[i],
        atol=2e-2,
    )
    assert last.points[0].velocities[0].angular.z == pytest.approx(traj.theta_rate[i, 0], abs=2e-2)


def test_jittered_streams_pair_completely(probe: Probe, tmp_path: Path) -> None:
    sc = scenario(jitter_s=0.0008, duration_s=2.0)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    with start_node(NODE, ros_args({"sync.slop_s": 0.002, **reliable_inputs()}), tmp_path / "node.log"):
        feed = Feed(probe, tmp_path)
        for i in range(len(traj.stamps_ns)):
            feed.time_s = i / sc.rate_hz
            for side in sorted(range(2), key=lambda s: traj.measured_stamps_ns[i, s]):
                feed.send(
                    side, feed.message(side, int(traj.measured_stamps_ns[i, side]), float(traj.measured[i, side]))
                )
        feed.run()
        assert feed.wait_outputs(len(traj.stamps_ns))
    stamps = [stamp_to_ns(m.header.stamp) for m in feed.configs]
    assert stamps == traj.stamps_ns.tolist()  # the pair's time is the later of its two stamps


def test_stale_stream_then_recovery(probe: Probe, tmp_path: Path) -> None:
    sc = scenario(duration_s=4.0)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    stall = range(100, 250)  # the left sensor is silent for 1.5 s
    params = {"stale_timeout_s": 0.5, "diagnostics_period_s": 0.2, **reliable_inputs()}
    with start_node(NODE, ros_args(params), tmp_path / "node.log"):
        feed = Feed(probe, tmp_path)
        seen_stale = []

        def check(label: str) -> None:  # the diagnostics once the node had sample 200 (stalled), 399 (flowing)
            i = int(label)
            received = [i + 1, i + 1 - len([k for k in stall if k <= i])]
            status = feed.status_after("tactile inputs", *received)
            seen_stale.append(status.level == DiagnosticStatus.STALE and "left input stale" in status.message)

        feed.samples(
            traj.stamps_ns,
            traj.measured,
            sc.rate_hz,
            skip=lambda i, side: side == 1 and i in stall,
            sync_after=(200, 399),
        )
        feed.run(check, keep_gaps=True)  # the 1.5 s silence is never shortened
        feed.wait_outputs(len(traj.stamps_ns) - len(stall))
        probe.spin_for(0.5)
    assert seen_stale == [True, False]
    stall_stamps = set(traj.stamps_ns[list(stall)].tolist())
    out = [stamp_to_ns(m.header.stamp) for m in feed.configs]
    assert not stall_stamps & set(out), "an output was built from a stale pairing"
    assert len(out) == len(traj.stamps_ns) - len(stall)
    assert int(values(feed.latest_status("pairing"))["unpaired"]) == len(stall)


def test_nan_duplicate_out_of_order_are_rejected_and_counted(probe: Probe, tmp_path: Path) -> None:
    sc = scenario(duration_s=2.0)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    angles = traj.measured.copy()
    angles[50, 0] = math.nan
    with start_node(NODE, ros_args({"diagnostics_period_s": 0.2, **reliable_inputs()}), tmp_path / "node.log"):
        feed = Feed(probe, tmp_path)
        feed.samples(traj.stamps_ns[:100], angles[:100], sc.rate_hz)
        feed.send(0, feed.message(0, int(traj.stamps_ns[99]), 2.0))  # duplicate stamp
        feed.send(0, feed.message(0, int(traj.stamps_ns[90]), 2.0))  # out of order (newest is 99)
        feed.samples(traj.stamps_ns[100:], angles[100:], sc.rate_hz)
        feed.run()
        feed.wait_outputs(len(traj.stamps_ns) - 1)
        probe.spin_for(0.5)
    out = [stamp_to_ns(m.header.stamp) for m in feed.configs]
    assert int(traj.stamps_ns[50]) not in out
    assert len(out) == len(traj.stamps_ns) - 1
    assert all(np.isfinite(m.points[0].positions).all() for m in feed.configs)
    inputs = values(feed.latest_status("tactile inputs"))
    pairing = values(feed.latest_status("pairing"))
    assert inputs["rejected nonfinite"] == "1"
    assert pairing["duplicate"] == "1" and pairing["out_of_order"] == "1"


def test_singular_passage_publishes_nothing_and_says_why(probe: Probe, tmp_path: Path) -> None:
    # theta1 and theta2 cross (sin(theta1 - theta2) = 0 at t = 0.5 s): a ramp the filters track exactly.
    t = np.arange(100) / 100.0
    stamps = (10**9 + np.round(t * 1e9)).astype(np.int64)
    angles = np.stack([1.5 + 0.2 * t, 1.7 - 0.2 * t], axis=-1)
    margin = np.abs(np.sin(angles[:, 0] - angles[:, 1]))
    params = {"diagnostics_period_s": 0.1, "singularity_threshold": 0.05, **reliable_inputs()}
    with start_node(NODE, ros_args(params), tmp_path / "node.log"):
        feed = Feed(probe, tmp_path)
        levels = []

        def check(label: str) -> None:  # the diagnostics once the node had sample 50 (singular), 99 (clear)
            levels.append(feed.status_after("geometry", int(label) + 1, int(label) + 1).level)

        feed.samples(stamps, angles, 100.0, sync_after=(50, 99))
        feed.run(check)
        feed.wait_outputs(int(np.sum(margin >= 0.05)), timeout_s=3.0)
        probe.spin_for(0.3)
    out = {stamp_to_ns(m.header.stamp) for m in feed.configs}
    assert not out & set(stamps[margin < 0.045].tolist()), "a configuration was published at a singularity"
    assert set(stamps[margin > 0.06].tolist()) <= out
    assert levels == [DiagnosticStatus.ERROR, DiagnosticStatus.OK]
    assert int(values(feed.latest_status("geometry"))["samples singular"]) >= int(np.sum(margin < 0.045))
    assert "no configuration for" in (tmp_path / "node.log").read_text()  # the throttled log line says why


def test_slip_off_is_published_with_a_warning(probe: Probe, tmp_path: Path) -> None:
    sc = scenario(duration_s=1.5)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    truth = ground_truth(traj, CONFIG)
    a1 = float(truth.l[:, 0].min()) - 0.01  # link 1 shorter than its contact distance: slipping off
    params = {"link_lengths": f"[{a1}, 0.8]", "diagnostics_period_s": 0.2, **reliable_inputs()}
    with start_node(NODE, ros_args(params), tmp_path / "n"):
        feed = Feed(probe, tmp_path)
        feed.publish(traj.stamps_ns, traj.measured, sc.rate_hz)
        feed.wait_outputs(len(traj.stamps_ns))
        probe.spin_for(0.5)
    assert len(feed.configs) == len(traj.stamps_ns)
    status = feed.latest_status("geometry")
    assert status.level == DiagnosticStatus.WARN and "slipping off the right arm" in status.message
    assert float(values(status)["slip-off margin a1 - l1 (m)"]) < 0


def test_time_jump_backwards_resets_and_continues(probe: Probe, tmp_path: Path) -> None:
    sc = scenario(duration_s=1.0)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    later = traj.stamps_ns + 100 * 10**9  # first a run at t = 101 s, then the bag "loops" back to 1 s
    with start_node(
        NODE, ros_args({"diagnostics_period_s": 0.2, **reliable_inputs()}), tmp_path / "node.log"
    ) as process:
        feed = Feed(probe, tmp_path)
        feed.samples(later, traj.measured, sc.rate_hz)
        feed.samples(traj.stamps_ns, traj.measured, sc.rate_hz)
        feed.run()
        feed.wait_outputs(2 * len(traj.stamps_ns) - 1)
        probe.spin_for(0.5)
    del process
    out = [stamp_to_ns(m.header.stamp) for m in feed.configs]
    assert out[: len(later)] == later.tolist()
    assert out[-1] == int(traj.stamps_ns[-1])
    assert len(out) >= 2 * len(traj.stamps_ns) - 1  # at most the message that revealed the jump is lost
    assert values(feed.latest_status("tactile inputs"))["time jumps"] == "1"
    assert "time jumped backwards" in (tmp_path / "node.log").read_text()


def _set_parameter(probe: Probe, name: str, value: ParameterValue) -> bool:
    request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)])
    return probe.call(SetParameters, absolute("~/set_parameters"), request).results[0].successful


def _get_parameter(probe: Probe, name: str) -> ParameterValue:
    return probe.call(GetParameters, absolute("~/get_parameters"), GetParameters.Request(names=[name])).values[0]


def test_parameter_change_at_run_time_is_validated(probe: Probe, tmp_path: Path) -> None:
    with start_node(NODE, ros_args(), tmp_path / "node.log"):
        probe.wait_for_publisher(absolute(CONFIGURATION_TOPIC))
        bad = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=-1.0)
        assert not _set_parameter(probe, "arm_radius", bad)
        assert _get_parameter(probe, "arm_radius").double_value == pytest.approx(0.06)
        overlap = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[0.05, 0.0])
        assert not _set_parameter(probe, "left_arm_offset", overlap)  # the arms would overlap
        good = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=3.0)
        assert _set_parameter(probe, "filter.bandwidth_hz", good)
        assert _get_parameter(probe, "filter.bandwidth_hz").double_value == pytest.approx(3.0)
        reset = probe.call(Trigger, absolute(RESET_SERVICE), Trigger.Request())
        assert reset.success


def test_contact_point_input_mode(probe: Probe, tmp_path: Path) -> None:
    sc = scenario(duration_s=2.0)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    truth = ground_truth(traj, CONFIG)
    with start_node(NODE, ros_args({"input_mode": "point", **reliable_inputs()}), tmp_path / "node.log"):
        feed = Feed(probe, tmp_path, mode="point")
        feed.publish(traj.stamps_ns, traj.measured, sc.rate_hz)
        assert feed.wait_outputs(len(traj.stamps_ns))
    assert_matches_truth(feed.configs, traj, truth)


def test_moving_arms_enter_the_rates(probe: Probe, tmp_path: Path) -> None:
    moving = ((SineTerm(0.3, 0.5),), (SineTerm(0.2, 0.4, 0.7),))
    sc = scenario(duration_s=2.5, offset_accel_terms=moving)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    truth = ground_truth(traj, CONFIG)
    fixed = ground_truth(
        trajectory(scenario(duration_s=2.5), CONFIG.geometry.left_arm_offset_m), CONFIG
    )  # what ignoring the motion would give
    assert np.abs(truth.l_rate - fixed.l_rate).max() > 0.05, "the test motion must matter"
    with start_node(NODE, ros_args({"left_arm_offset_source": "topic", **reliable_inputs()}), tmp_path / "node.log"):
        feed = Feed(probe, tmp_path, offset=True)
        feed.publish(traj.stamps_ns, traj.measured, sc.rate_hz, offsets=traj.offset)
        assert feed.wait_outputs(len(traj.stamps_ns) - 2)
    assert_matches_truth(feed.configs, traj, truth, warmup_s=0.5, tol=(2e-4, 3e-2, 0.8))


def test_sigint_finishes_first_every_input_taken_is_out_and_counted(probe: Probe, tmp_path: Path) -> None:
    """Told to stop right after its inputs were delivered, the node still uses them all, and its
    last /diagnostics (published on the way out) accounts for every one."""
    sc = scenario(rate_hz=1000.0, duration_s=0.5)
    traj = trajectory(sc, CONFIG.geometry.left_arm_offset_m)
    # Pairing queues as deep as the feed: fed this fast, one input's delivery can run some ms ahead
    # of the other's on a loaded machine, more than the default 20 messages pair (a "late" pair);
    # what this test is about is the shutdown, not the pairing window.
    params = {"publish_markers": False, "diagnostics_period_s": 1.0, "sync.queue_size": 1000, **reliable_inputs()}
    with start_node(NODE, ros_args(params), tmp_path / "node.log") as process:
        feed = Feed(probe, tmp_path)
        feed.samples(traj.stamps_ns, traj.measured, 4000.0)  # faster than it runs: a backlog at the end
        feed.run()  # returns once the node's input queues hold (acknowledged) every message
        process.send_signal(signal.SIGINT)
        assert process.wait(20) == 0
    probe.spin_for(0.5)
    count = len(traj.stamps_ns)
    assert len(feed.configs) == count == len(feed.joints)
    pairing = values(feed.latest_status("pairing"))
    assert (pairing["received_right"], pairing["received_left"], pairing["published"]) == (str(count),) * 3


def test_bad_parameter_file_is_refused_with_a_clear_message(tmp_path: Path) -> None:
    params = tmp_path / "bad.yaml"
    params.write_text("estimator_node:\n  ros__parameters:\n    arm_radius: -0.5\n")
    log = tmp_path / "node.log"
    with start_node(NODE, ros_args(params_file=params), log) as process:
        process.wait(30)
    assert process.returncode == 2
    text = log.read_text()
    assert "arm_radius" in text and "Traceback" not in text
