"""The ``msg_tools`` CLI's live tools (``record``, ``echo TOPIC``) and its bag ``echo``/``info``.

``record`` and live ``echo`` run as separate processes on real DDS (loopback), talking to a probe
node in the test process. What ``record`` wrote is checked against what the probe published (the
serialised bytes, with Fast DDS's wire padding), with our :class:`BagReader` and with rosbags'
``AnyReader``, an independent implementation. Bag ``echo`` is compared with the exact text
``ros2 topic echo`` prints for the rosbag2 talker fixture.
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest
import rclpy
import rclpy.duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from msg_tools.bag import BagReader, RawMessage
from msg_tools.cli import main as cli_main
from msg_tools.errors import BagWarning
from msg_tools.typesupport import serialize
from ros_harness import RELIABLE, ROOT, Probe, node_env, start_node

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.usefixtures("ros_context")]

CLI = "msg_tools.cli"
TALKER = ROOT / "test" / "fixtures" / "rosbag2" / "talker"
BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


class MatchedPublisher:
    """A probe publisher that knows when DDS has matched it with a subscription.

    The graph's subscription count can run ahead of the DDS match, and a message published in
    between does not reach that subscription; the ``matched`` event says when it will.
    """

    def __init__(self, probe: Probe, msg_type: type, topic: str, qos: QoSProfile = RELIABLE) -> None:
        self.probe = probe
        self.matched = 0
        callbacks = PublisherEventCallbacks(matched=self._on_matched)
        self.publisher = probe.node.create_publisher(msg_type, topic, qos, event_callbacks=callbacks)

    def _on_matched(self, info) -> None:
        self.matched = info.current_count

    def wait_matched(self, timeout_s: float = 15.0) -> None:
        assert self.probe.spin_until(lambda: self.matched > 0, timeout_s), "the tool never subscribed"

    def publish_all(self, messages: list, gap_s: float = 0.01) -> None:
        for msg in messages:
            self.publisher.publish(msg)
            self.probe.spin_for(gap_s)


def on_the_wire(data: bytes) -> bytes:
    """``data`` as another process receives it: Fast DDS pads payloads with zeros to 4-byte multiples."""
    return data + bytes(-len(data) % 4)


def read_bag(path: Path) -> list[RawMessage]:
    """Every message of the bag; a warning (metadata disagreeing with the data) fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", BagWarning)
        with BagReader(path) as reader:
            return list(reader.messages())


def read_with_rosbags(path: Path) -> list[tuple[str, object]]:
    """(topic, rosbags message) of every message, deserialised with the bag's embedded schemas."""
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        return [(conn.topic, reader.deserialize(data, conn.msgtype)) for conn, _t, data in reader.messages()]


def texts(count: int, prefix: str) -> list[String]:
    """Strings of every length modulo 4, so that the wire padding is exercised."""
    return [String(data=f"{prefix} {i}" + "." * (i % 4)) for i in range(count)]


# --------------------------------------------------------------------------------------------
# record
# --------------------------------------------------------------------------------------------


def test_record_writes_exactly_what_was_published(probe: Probe, tmp_path: Path) -> None:
    out, log = tmp_path / "rec", tmp_path / "record.log"
    chatter = MatchedPublisher(probe, String, "/chatter")
    sent = texts(25, "hello")
    joints = [
        JointState(name=["theta1", "theta2"], position=[0.1 * i, -0.2 * i], velocity=[1.0, 2.0], effort=[3.0, float(i)])
        for i in range(15)
    ]
    before = time.time_ns()
    # a relative name (made absolute) and a topic that only appears once recording runs
    with start_node(CLI, ["record", str(out), "chatter", "/late_joints", "--duration", "6"], log) as process:
        chatter.wait_matched()
        chatter.publish_all(sent)
        late = MatchedPublisher(probe, JointState, "/late_joints", BEST_EFFORT)  # best effort: must be matched so
        late.wait_matched()
        late.publish_all(joints)
        assert probe.spin_until(lambda: process.poll() is not None, 15.0), "record did not stop at --duration"
    after = time.time_ns()
    output = log.read_text()
    assert process.returncode == 0, output
    assert "recorded 40 messages" in output and "/chatter 25, /late_joints 15" in output

    messages = read_bag(out)
    by_topic = {topic: [m for m in messages if m.topic == topic] for topic in ("/chatter", "/late_joints")}
    assert [m.data for m in by_topic["/chatter"]] == [on_the_wire(serialize(m)) for m in sent]
    assert [m.data for m in by_topic["/late_joints"]] == [on_the_wire(serialize(m)) for m in joints]
    assert len(messages) == 40 and all(m.type.startswith(("std_msgs/", "sensor_msgs/")) for m in messages)
    log_times = [m.log_time_ns for m in by_topic["/chatter"]]
    assert log_times == sorted(log_times) and before <= log_times[0] and log_times[-1] <= after
    with BagReader(out) as reader:
        info = reader.info
    assert "reliability: reliable" in info.topic("/chatter").offered_qos_profiles
    assert "reliability: best_effort" in info.topic("/late_joints").offered_qos_profiles

    theirs = read_with_rosbags(out)
    assert [m.data for t, m in theirs if t == "/chatter"] == [m.data for m in sent]
    assert [list(m.position) for t, m in theirs if t == "/late_joints"] == [list(m.position) for m in joints]


def test_record_sigint_before_the_end_leaves_a_complete_bag(probe: Probe, tmp_path: Path) -> None:
    out, log = tmp_path / "rec", tmp_path / "record.log"
    chatter = MatchedPublisher(probe, String, "/chatter")
    sent = texts(12, "interrupted")
    with start_node(CLI, ["record", str(out), "/chatter", "--duration", "60"], log) as process:
        chatter.wait_matched()
        chatter.publish_all(sent)
        assert chatter.publisher.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
        probe.spin_for(1.0)  # acknowledged by DDS; give the recorder's callbacks time to write them
        process.send_signal(signal.SIGINT)
        stopped_at = time.monotonic()
        process.wait(10)
        took = time.monotonic() - stopped_at
    assert process.returncode == 0, log.read_text()
    assert took < 9.0  # at once, not after --duration 60 (and within process.wait's 10 s)
    assert (out / "metadata.yaml").is_file()
    assert [m.data for m in read_bag(out)] == [on_the_wire(serialize(m)) for m in sent]
    assert [m.data for _t, m in read_with_rosbags(out)] == [m.data for m in sent]


def test_record_stops_after_count_messages(probe: Probe, tmp_path: Path) -> None:
    out, log = tmp_path / "rec", tmp_path / "record.log"
    chatter = MatchedPublisher(probe, String, "/chatter")
    sent = texts(10, "counted")
    with start_node(CLI, ["record", str(out), "/chatter", "--count", "4"], log) as process:
        chatter.wait_matched()
        chatter.publish_all(sent)
        assert probe.spin_until(lambda: process.poll() is not None, 10.0), "record did not stop at --count"
    assert process.returncode == 0, log.read_text()
    assert [m.data for m in read_bag(out)] == [on_the_wire(serialize(m)) for m in sent[:4]]


# --------------------------------------------------------------------------------------------
# echo: bag
# --------------------------------------------------------------------------------------------


def run_cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = cli_main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_echo_bag_prints_like_ros2_topic_echo(capsys: pytest.CaptureFixture[str]) -> None:
    assert run_cli(capsys, "echo", TALKER, "--topic", "/topic", "--once") == (0, "data: Hello, world! 0\n---\n", "")
    code, out, _ = run_cli(capsys, "echo", TALKER, "--topic", "/topic")
    assert (code, out) == (0, "".join(f"data: Hello, world! {i}\n---\n" for i in range(10)))
    code, out, _ = run_cli(capsys, "echo", TALKER, "--topic", "/topic", "--field", "data")
    assert (code, out) == (0, "".join(f"Hello, world! {i}\n---\n" for i in range(10)))
    code, out, _ = run_cli(capsys, "echo", TALKER, "--topic", "/topic", "--csv")
    assert (code, out.splitlines()) == (0, [f"Hello, world! {i}" for i in range(10)])


def test_echo_bag_of_several_topics_labels_each_message(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "echo", TALKER, "--once")
    assert code == 0
    assert out.startswith(
        "# /rosout\nstamp:\n  sec: 1585866235\n  nanosec: 112130688\nlevel: 20\nname: minimal_publisher\n"
    )
    assert out.endswith("line: 38\n---\n") and out.count("---") == 1
    code, out, _ = run_cli(capsys, "echo", TALKER, "--csv")
    lines = out.splitlines()
    assert code == 0 and len(lines) == 20
    assert lines[:2] == [
        "/rosout,1585866235,112130688,20,minimal_publisher,Publishing: 'Hello, world! 0',"
        "/opt/ros2_ws/eloquent/src/ros2/examples/rclcpp/minimal_publisher/lambda.cpp,operator(),38",
        "/topic,Hello, world! 0",
    ]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (("--topic", "/topic", "--field", "nope"), "invalid field 'nope'"),
        (("--topic", "/nope"), "no topic '/nope' in the bag"),
        (("--field", "data"), "choose one topic with --topic"),  # /rosout has no field data
    ],
)
def test_echo_bag_errors_are_one_line(capsys: pytest.CaptureFixture[str], args: tuple[str, ...], expected: str) -> None:
    code, out, err = run_cli(capsys, "echo", TALKER, *args)
    assert (code, out) == (1, "")
    assert err.count("\n") == 1 and err.startswith("msg_tools echo: error:") and expected in err


@pytest.mark.parametrize("target", ["/no/such/run.mcap", "./missing_run"])
def test_echo_of_a_missing_bag_path_is_not_taken_for_a_topic(capsys: pytest.CaptureFixture[str], target: str) -> None:
    started = time.monotonic()
    code, out, err = run_cli(capsys, "echo", target)
    assert (code, out) == (1, "")
    assert err.count("\n") == 1 and "no such file or directory" in err
    assert time.monotonic() - started < 5.0  # no 10 s wait for a topic of that name


def test_echo_bag_of_an_uninstalled_type_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = run_cli(capsys, "echo", ROOT / "test" / "fixtures" / "rosbag2" / "test_bag_for_seek")
    assert (code, out) == (1, "")
    assert err.count("\n") == 1 and "test_msgs/msg/BasicTypes" in err and "not available" in err


def test_echo_bag_through_the_command_line() -> None:
    result = subprocess.run(
        [sys.executable, "-m", CLI, "echo", str(TALKER), "--topic", "/topic", "--once"],
        env=node_env(),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert (result.returncode, result.stdout, result.stderr) == (0, "data: Hello, world! 0\n---\n", "")


def test_info_lists_topics_types_and_counts(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run_cli(capsys, "info", TALKER)
    assert code == 0
    lines = [line.strip() for line in out.splitlines()]
    assert "Messages:          20" in lines and "Duration:          4.531096768s" in lines
    assert lines[-2:] == ["Service:           0", "Service information:"]
    topics = [line.removeprefix("Topic information: ") for line in lines if "Topic: " in line]
    assert topics == [
        "Topic: /topic | Type: std_msgs/msg/String | Count: 10 | Serialization Format: cdr",
        "Topic: /rosout | Type: rcl_interfaces/msg/Log | Count: 10 | Serialization Format: cdr",
        "Topic: /parameter_events | Type: rcl_interfaces/msg/ParameterEvent | Count: 0 | Serialization Format: cdr",
    ]


# --------------------------------------------------------------------------------------------
# echo: live topic
# --------------------------------------------------------------------------------------------


def echo_live(probe: Probe, publisher: MatchedPublisher, prefix: str, *options: str) -> subprocess.CompletedProcess:
    """Run ``msg_tools echo`` on the publisher's topic and publish until it exits."""
    topic = publisher.publisher.topic_name
    process = subprocess.Popen(
        [sys.executable, "-m", CLI, "echo", topic, "--once", "--timeout", "15", *options],
        env=node_env(),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        publisher.wait_matched()
        deadline, i = time.monotonic() + 15.0, 0
        while process.poll() is None and time.monotonic() < deadline:
            publisher.publisher.publish(String(data=f"{prefix} {i}"))
            probe.spin_for(0.1)
            i += 1
        out, err = process.communicate(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return subprocess.CompletedProcess(process.args, process.returncode, out, err)


def test_echo_live_topic_from_a_reliable_publisher(probe: Probe) -> None:
    result = echo_live(probe, MatchedPublisher(probe, String, "/live_chatter"), "live")
    assert result.returncode == 0, result.stderr
    assert re.fullmatch(r"data: live \d+\n---\n", result.stdout), result.stdout


def test_echo_live_topic_from_a_best_effort_publisher_as_csv(probe: Probe) -> None:
    result = echo_live(probe, MatchedPublisher(probe, String, "/live_be", BEST_EFFORT), "fast", "--csv")
    assert result.returncode == 0, result.stderr
    assert re.fullmatch(r"fast \d+\n", result.stdout), result.stdout


def test_echo_of_a_topic_that_never_appears_fails_clearly() -> None:
    started = time.monotonic()
    result = subprocess.run(
        [sys.executable, "-m", CLI, "echo", "/does_not_exist", "--timeout", "1"],
        env=node_env(),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 1
    assert result.stdout == "" and "Traceback" not in result.stderr
    assert result.stderr.count("\n") == 1 and "/does_not_exist did not appear within 1 s" in result.stderr
    assert time.monotonic() - started < 15.0
