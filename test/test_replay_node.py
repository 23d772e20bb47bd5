"""replay_node as a separate process on real DDS (loopback), read back by a probe node.

The reference is what :class:`msg_tools.bag.BagReader` reads from the same bag: the probe receives
the serialised bytes the node publishes (``raw=True``), so content and order are compared byte for
byte, and the times the node published them (the writer's source timestamp DDS delivers with each
message: what the replay's schedule decides, not when a busy test process got round to it) are
compared with the recorded log times. The main fixture is ``talker``, recorded by rosbag2 itself; another
bag is written by rosbags, an implementation independent of ours.
"""

from __future__ import annotations

import itertools
import re
import shutil
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
from rcl_interfaces.msg import Log
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from kinematic_estimator.interface import absolute
from msg_tools.bag import BagReader, BagWriter, RawMessage
from msg_tools.errors import BagCorruptError
from msg_tools.replay_node import CLOCK_TOPIC, NODE_NAME, PAUSE_SERVICE, RESUME_SERVICE
from msg_tools.stamps import stamp_to_ns
from ros_harness import ROOT, Probe, node_env, ros_args, start_node

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.usefixtures("ros_context")]

NODE = "msg_tools.replay_node"
FIXTURES = ROOT / "test" / "fixtures" / "rosbag2"
TALKER = FIXTURES / "talker"
TIMING_MEDIAN_TOLERANCE_S = 0.005
TIMING_MAX_TOLERANCE_S = 0.050


class Arrivals:
    """Every message on one topic as received (serialised bytes), with the time it was published (ns)."""

    def __init__(self, probe: Probe, msg_type: type, topic: str) -> None:
        self.msg_type = msg_type
        self.data: list[bytes] = []
        self.times_ns: list[int] = []
        probe.node.create_subscription(msg_type, topic, self._on_message, 10000, raw=True)

    def _on_message(self, data: bytes, info: dict) -> None:
        self.times_ns.append(info["source_timestamp"])  # the writer's clock at publish
        self.data.append(bytes(data))

    def decoded(self) -> list:
        return [deserialize_message(d, self.msg_type) for d in self.data]


def on_the_wire(data: bytes) -> bytes:
    """``data`` as a subscriber in another process receives it.

    Fast DDS pads a serialised payload with zeros to a multiple of 4 bytes on the wire (measured
    here: a 21-byte String arrives as 24 bytes, raw or not), so what rosbag2 records is already
    aligned (the talker fixture) and a bag written offline differs by that padding only.
    """
    return data + bytes(-len(data) % 4)


def recorded(bag: Path, topic: str) -> list[RawMessage]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with BagReader(bag, topics=[topic]) as reader:
            return list(reader.messages())


def replay(probe: Probe, tmp_path: Path, bag: Path, *, extra: tuple[str, ...] = (), timeout_s: float = 30.0, **params):
    """Run the replay node to its end (waiting for the probe's subscriptions); returns (exit code, log)."""
    log = tmp_path / f"replay_{time.monotonic_ns()}.log"
    args = [*ros_args({"bag": str(bag), "wait_for_subscribers": 1, **params}), *extra]
    with start_node(NODE, args, log) as process:
        probe.spin_until(lambda: process.poll() is not None, timeout_s)
        code = process.poll()
    probe.spin_for(0.3)  # callbacks of the last messages (they were acknowledged before the node exited)
    assert code is not None, f"replay did not end within {timeout_s} s:\n{log.read_text()}"
    return code, log.read_text()


def run_quietly(args: list[str], timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    """Run the node without a probe (for bags that must fail), capturing its output."""
    return subprocess.run(
        [sys.executable, "-m", NODE, *args], env=node_env(), cwd=ROOT, capture_output=True, text=True, timeout=timeout_s
    )


def error_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if "cannot replay" in line]


# --------------------------------------------------------------------------------------------
# the rosbag2 talker fixture
# --------------------------------------------------------------------------------------------


def test_talker_replays_every_message_in_order_with_its_timing(probe: Probe, tmp_path: Path) -> None:
    topic, rosout = Arrivals(probe, String, "/topic"), Arrivals(probe, Log, "/rosout")
    code, log = replay(probe, tmp_path, TALKER)
    assert code == 0, log
    expected = recorded(TALKER, "/topic")
    assert len(expected) == 10
    assert topic.data == [on_the_wire(m.data) for m in expected]  # byte for byte, in order
    assert [m.data for m in topic.decoded()] == [f"Hello, world! {i}" for i in range(10)]
    # /rosout: the 10 recorded Log messages are replayed too, among the replay node's own live logs
    recorded_logs = [on_the_wire(m.data) for m in recorded(TALKER, "/rosout")]
    assert [d for d in rosout.data if d in recorded_logs] == recorded_logs
    assert {m.name for m in deserialize_all(recorded_logs)} == {"minimal_publisher"}

    errors = timing_errors_s(topic.times_ns, [m.log_time_ns for m in expected], rate=1.0)
    median, worst = statistics.median(errors), max(errors)
    print(f"talker replay timing error: median {median * 1e3:.2f} ms, max {worst * 1e3:.2f} ms over {len(errors)} gaps")
    assert median < TIMING_MEDIAN_TOLERANCE_S and worst < TIMING_MAX_TOLERANCE_S, errors


def deserialize_all(data: list[bytes]) -> list[Log]:
    return [deserialize_message(d, Log) for d in data]


def timing_errors_s(received_ns: list[int], log_times_ns: list[int], rate: float) -> list[float]:
    """|gap between publications - recorded gap / rate| of consecutive messages, in seconds."""
    assert len(received_ns) == len(log_times_ns)
    pairs = zip(itertools.pairwise(received_ns), itertools.pairwise(log_times_ns), strict=False)
    return [abs((r1 - r0) - (l1 - l0) / rate) * 1e-9 for (r0, r1), (l0, l1) in pairs]


def test_rate_two_halves_the_duration(probe: Probe, tmp_path: Path) -> None:
    topic, _rosout = Arrivals(probe, String, "/topic"), Arrivals(probe, Log, "/rosout")
    code, log = replay(probe, tmp_path, TALKER, rate=2.0)
    assert code == 0, log
    expected = recorded(TALKER, "/topic")
    assert topic.data == [on_the_wire(m.data) for m in expected]
    recorded_span = (expected[-1].log_time_ns - expected[0].log_time_ns) * 1e-9  # 4.53 s
    span = (topic.times_ns[-1] - topic.times_ns[0]) * 1e-9
    assert abs(span - recorded_span / 2) < 0.1, (span, recorded_span)
    assert max(timing_errors_s(topic.times_ns, [m.log_time_ns for m in expected], rate=2.0)) < TIMING_MAX_TOLERANCE_S


def test_topics_filter_replays_only_the_selected_topic(probe: Probe, tmp_path: Path) -> None:
    topic, rosout = Arrivals(probe, String, "/topic"), Arrivals(probe, Log, "/rosout")
    code, log = replay(probe, tmp_path, TALKER, rate=4.0, topics="[/rosout]")
    assert code == 0, log
    assert topic.data == []
    recorded_logs = [on_the_wire(m.data) for m in recorded(TALKER, "/rosout")]
    assert [d for d in rosout.data if d in recorded_logs] == recorded_logs
    assert "/topic" not in re.search(r"replaying .*", log).group(0)


def test_start_offset_and_playback_duration_select_a_window(probe: Probe, tmp_path: Path) -> None:
    topic = Arrivals(probe, String, "/topic")
    code, log = replay(probe, tmp_path, TALKER, rate=4.0, topics="[/topic]", start_offset=1.0, playback_duration=2.0)
    assert code == 0, log
    with BagReader(TALKER) as reader:
        start = reader.info.start_ns
    window = [m for m in recorded(TALKER, "/topic") if start + 1_000_000_000 <= m.log_time_ns <= start + 3_000_000_000]
    assert topic.data == [on_the_wire(m.data) for m in window]
    assert [m.data for m in topic.decoded()] == [f"Hello, world! {i}" for i in (2, 3, 4, 5)]


def test_remap_publishes_on_the_new_name(probe: Probe, tmp_path: Path) -> None:
    original, renamed = Arrivals(probe, String, "/topic"), Arrivals(probe, String, "/renamed")
    code, log = replay(probe, tmp_path, TALKER, rate=4.0, topics="[/topic]", extra=("-r", "/topic:=/renamed"))
    assert code == 0, log
    assert renamed.data == [on_the_wire(m.data) for m in recorded(TALKER, "/topic")]
    assert original.data == []


# --------------------------------------------------------------------------------------------
# clock, pause/resume, loop
# --------------------------------------------------------------------------------------------


def test_publish_clock_ticks_monotonically_inside_the_bag_time_range(probe: Probe, tmp_path: Path) -> None:
    clock, topic = Arrivals(probe, Clock, CLOCK_TOPIC), Arrivals(probe, String, "/topic")
    code, log = replay(probe, tmp_path, TALKER, rate=4.0, topics="[/topic]", publish_clock=True, clock_rate_hz=50.0)
    assert code == 0, log
    assert len(topic.data) == 10
    with BagReader(TALKER) as reader:
        start, end = reader.info.start_ns, reader.info.end_ns
    ticks = [stamp_to_ns(c.clock) for c in clock.decoded()]
    # 50 Hz of bag time over 4.53 s: about 226 ticks, also between the messages (0.5 s apart)
    assert len(ticks) > 150, len(ticks)
    assert all(start <= t <= end for t in ticks)
    assert all(b > a for a, b in itertools.pairwise(ticks))


def test_pause_holds_the_messages_and_resume_releases_the_rest(probe: Probe, tmp_path: Path) -> None:
    topic, _rosout = Arrivals(probe, String, "/topic"), Arrivals(probe, Log, "/rosout")
    args = ros_args({"bag": str(TALKER), "wait_for_subscribers": 1, "rate": 2.0})  # a message every 0.25 s
    with start_node(NODE, args, tmp_path / "replay.log") as process:
        assert probe.spin_until(lambda: len(topic.data) >= 3, 20.0), "replay did not start"
        assert probe.call(Trigger, absolute(PAUSE_SERVICE, node=NODE_NAME), Trigger.Request()).success
        probe.spin_for(0.2)  # a message already on its way may still land
        held = len(topic.data)
        probe.spin_for(1.5)  # six messages' worth of time
        assert len(topic.data) == held < 10
        assert process.poll() is None
        assert probe.call(Trigger, absolute(RESUME_SERVICE, node=NODE_NAME), Trigger.Request()).success
        assert probe.spin_until(lambda: process.poll() is not None, 15.0)
        probe.spin_for(0.3)
    assert process.returncode == 0
    assert topic.data == [on_the_wire(m.data) for m in recorded(TALKER, "/topic")]


def test_loop_plays_the_bag_again(probe: Probe, tmp_path: Path) -> None:
    topic = Arrivals(probe, String, "/topic")
    args = ros_args({"bag": str(TALKER), "wait_for_subscribers": 1, "rate": 4.0, "topics": "[/topic]", "loop": True})
    log = tmp_path / "replay.log"
    with start_node(NODE, args, log) as process:
        assert probe.spin_until(lambda: len(topic.data) >= 25, 20.0), f"got {len(topic.data)}"
        assert process.poll() is None  # still looping
    once = [on_the_wire(m.data) for m in recorded(TALKER, "/topic")]
    assert topic.data[:25] == (once * 3)[:25]
    assert process.returncode == 0  # SIGINT ends it cleanly
    assert "Traceback" not in log.read_text()


# --------------------------------------------------------------------------------------------
# other bags: rosbags-written, old-style type names, damage
# --------------------------------------------------------------------------------------------


def test_bag_written_by_rosbags_replays(probe: Probe, tmp_path: Path) -> None:
    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    RbString, RbJointState = store.types["std_msgs/msg/String"], store.types["sensor_msgs/msg/JointState"]
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    bag = tmp_path / "rosbags_bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        text_conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        joint_conn = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        for i in range(5):
            t = 1_000_000_000 + i * 100_000_000
            text = RbString(data=f"rosbags {i}")
            writer.write(text_conn, t, store.serialize_cdr(text, text.__msgtype__))
            joints = RbJointState(
                header=Header(stamp=Time(sec=i, nanosec=7), frame_id="base"),
                name=["theta1", "theta2"],
                position=np.array([0.25 * i, -0.5 * i]),
                velocity=np.array([], dtype=np.float64),
                effort=np.array([], dtype=np.float64),
            )
            writer.write(joint_conn, t + 1000, store.serialize_cdr(joints, joints.__msgtype__))
    chatter, joints_in = Arrivals(probe, String, "/chatter"), Arrivals(probe, JointState, "/joint_states")
    code, log = replay(probe, tmp_path, bag)
    assert code == 0, log
    assert [m.data for m in chatter.decoded()] == [f"rosbags {i}" for i in range(5)]
    received = joints_in.decoded()
    assert [list(m.position) for m in received] == [[0.25 * i, -0.5 * i] for i in range(5)]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) for m in received] == [
        (i, 7, "base") for i in range(5)
    ]
    assert all(list(m.name) == ["theta1", "theta2"] and not len(m.velocity) for m in received)


def test_old_style_type_of_an_uninstalled_package_fails_clearly(tmp_path: Path) -> None:
    bag = tmp_path / "seek"
    shutil.copytree(FIXTURES / "test_bag_for_seek", bag)
    result = run_quietly(ros_args({"bag": str(bag)}))
    output = result.stdout + result.stderr
    assert result.returncode == 1, output
    assert "Traceback" not in output
    assert len(error_lines(result.stderr)) == 1 and "no topic of a known message type" in result.stderr
    assert "test_msgs/msg/BasicTypes" in output  # the warning says which type is missing


@pytest.mark.parametrize("kind", ["missing", "empty_dir"])
def test_no_bag_fails_with_one_line(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "nothing"
    if kind == "empty_dir":
        path.mkdir()
    result = run_quietly(ros_args({"bag": str(path)}))
    assert result.returncode == 1
    assert "Traceback" not in result.stdout + result.stderr
    lines = error_lines(result.stderr)
    assert len(lines) == 1 and str(path) in lines[0], result.stderr


def test_truncated_mcap_publishes_the_intact_messages_then_fails(probe: Probe, tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    with BagWriter(whole, chunk_size=150, compression="none") as writer:
        for i in range(40):
            writer.write("/chatter", String(data=f"message-{i:04d}"), 1_000_000_000 + i * 10_000_000)
    raw = (whole / "whole_0.mcap").read_bytes()
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(raw[: len(raw) // 2])
    intact: list[bytes] = []
    with warnings.catch_warnings(), pytest.raises(BagCorruptError):  # what our reader recovers
        warnings.simplefilter("ignore")
        with BagReader(damaged) as reader:
            intact.extend(on_the_wire(m.data) for m in reader.messages())
    assert 5 < len(intact) < 40
    chatter = Arrivals(probe, String, "/chatter")
    code, log = replay(probe, tmp_path, damaged)
    assert code == 1
    assert "Traceback" not in log
    lines = error_lines(log)
    assert len(lines) == 1 and "damaged.mcap" in lines[0] and f"after {len(intact)} intact" in lines[0], log
    assert chatter.data == intact
