"""Damaged files: truncation at every record boundary, byte flips (seeded fuzz through bag reading
and rclpy decoding), a zip bomb, metadata that disagrees with the data, split bags missing a file,
YAML tags -- read by the library, by ``msg_tools`` (exit 1, one line, no traceback) and by the
replay node.

References: the record layout of the MCAP files comes from walking their records and is checked
against the offsets mcap's own reader reports (chunk indexes, summary start); which messages are
intact before a cut follows from the chunks wholly before it.
"""

from __future__ import annotations

import shutil
import struct
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
from test_reliability_support import CONFIG, REPLAY, run_module

from kinematic_estimator.conversions import ns_to_stamp
from kinematic_estimator.offline.synth import Scenario, tactile_topics, write_bag
from msg_tools import cli
from msg_tools.bag import BagReader, BagWriter, RawMessage
from msg_tools.errors import BagCorruptError, BagError, BagMetadataError, BagWarning, MessageDecodeError
from msg_tools.typesupport import message_definition
from ros_harness import ROOT, node_env

MAGIC = b"\x89MCAP0\r\n"
TACTILE_RIGHT = tactile_topics("angle")[0]  # the estimator's right tactile input, as a bag names it
OP_CHUNK, OP_DATA_END = 0x06, 0x0F


def records(raw: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, end offset) of every top-level record of an MCAP file."""
    out, pos = [], len(MAGIC)
    while pos < len(raw) - len(MAGIC):
        opcode, length = struct.unpack_from("<BQ", raw, pos)
        out.append((pos, opcode, pos + 9 + length))
        pos += 9 + length
    return out


def read_all(path: Path) -> tuple[list[RawMessage], BagError | None]:
    """Every message the reader yields, and the error it ends with (None: the whole bag)."""
    got: list[RawMessage] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagWarning)
        try:
            with BagReader(path) as reader:
                got.extend(reader.messages())
        except BagError as exc:
            return got, exc
    return got, None


def string_bag(path: Path, compression: str, count: int = 12) -> Path:
    """``count`` Strings at log times 1000 + i, chunks of about 200 bytes; returns the .mcap file."""
    with BagWriter(path, chunk_size=200, compression=compression) as writer:
        for i in range(count):
            writer.write("/s", String(data=f"message-{i:04d}"), 1000 + i)
    return path / f"{path.name}_0.mcap"


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_truncation_at_every_record_boundary(tmp_path: Path, compression: str) -> None:
    source = string_bag(tmp_path / "bag", compression)
    raw = source.read_bytes()
    with source.open("rb") as fh:
        summary_reader = make_reader(fh)
        chunks = summary_reader.get_summary().chunk_indexes
    layout = records(raw)
    ends = {end for _start, _op, end in layout}
    assert {c.chunk_start_offset + c.chunk_length for c in chunks} <= ends  # our walk agrees with mcap
    assert {c.chunk_start_offset for c in chunks} <= {start for start, _op, _end in layout}
    assert len(chunks) >= 4
    everything, error = read_all(source)
    assert error is None and len(everything) == 12
    data_end = next(end for _s, op, end in layout if op == OP_DATA_END)
    for cut in sorted({len(MAGIC), *ends, len(raw) - len(MAGIC)} - {len(raw)}):
        damaged = tmp_path / f"cut{cut}.mcap"
        damaged.write_bytes(raw[:cut])
        got, error = read_all(damaged)
        spans = [
            (c.message_start_time, c.message_end_time) for c in chunks if c.chunk_start_offset + c.chunk_length <= cut
        ]
        assert got == [m for m in everything if any(a <= m.log_time_ns <= b for a, b in spans)], cut
        if cut >= data_end:  # only the summary is cut: nothing is lost
            assert error is None and got == everything, cut
        else:
            assert isinstance(error, BagCorruptError) and damaged.name in str(error), cut
            assert error.intact_messages == len(got), cut


_BOMB: dict[str, bytes] = {}


def zip_bomb(path: Path) -> Path:
    """A 20 kB bag whose only chunk inflates to 600 MB (its header says a few hundred bytes)."""
    if "raw" not in _BOMB:
        _BOMB["raw"] = _make_bomb(path.parent / "bomb_source")
    path.write_bytes(_BOMB["raw"])
    return path


def _make_bomb(work_dir: Path) -> bytes:
    source = string_bag(work_dir, "zstd", count=3)
    raw = source.read_bytes()
    start, _op, end = next(r for r in records(raw) if r[1] == OP_CHUNK)
    body = raw[start + 9 : end]
    compression_length = struct.unpack_from("<I", body, 28)[0]
    data_at = 32 + compression_length
    squeezer = zstandard.ZstdCompressor().compressobj()
    zeros = bytes(1 << 20)
    bomb = b"".join(squeezer.compress(zeros) for _ in range(600)) + squeezer.flush()
    body = body[:data_at] + struct.pack("<Q", len(bomb)) + bomb
    return raw[:start] + struct.pack("<BQ", OP_CHUNK, len(body)) + body + raw[end:]


def test_zip_bomb_is_damage_read_in_bounded_memory(tmp_path: Path) -> None:
    bomb = zip_bomb(tmp_path / "bomb.mcap")
    assert bomb.stat().st_size < 40_000
    started = time.process_time()  # the work done (CPU time), whatever else the machine runs
    got, error = read_all(bomb)
    assert time.process_time() - started < 2.0
    assert got == [] and isinstance(error, BagCorruptError) and "more than the" in str(error)
    result = subprocess.run(
        [sys.executable, "-c", _PEAK_RSS, sys.executable, "-m", "msg_tools.cli", "echo", str(bomb)],
        env=node_env(),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    status, peak_kib = map(int, result.stdout.split())
    assert status == 1
    assert peak_kib < 300 * 1024, f"peak RSS {peak_kib} KiB"  # 600 MB if inflated whole
    assert_one_error_line(result.stderr, "echo", "bomb.mcap")


#: Runs a command and prints its exit status and peak RSS (KiB). A child's ru_maxrss starts at its
#: parent's when it is forked (Linux carries the high-water mark through fork and exec), so measured
#: from the test process it would be the test process's own, which grows with the suite; from this
#: small launcher it is the command's.
_PEAK_RSS = (
    "import os, subprocess, sys\n"
    "child = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)\n"
    "_pid, status, usage = os.wait4(child.pid, 0)\n"
    "print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)\n"
)


# --------------------------------------------------------------------------------------------
# fuzz: byte flips through bag reading and rclpy decoding
# --------------------------------------------------------------------------------------------

_FUZZ: dict[str, tuple[bytes, list[tuple[int, int]]]] = {}


def crc_free_joint_states() -> tuple[bytes, list[tuple[int, int]]]:
    """An uncompressed MCAP file without CRCs (flips reach the CDR decoder), with the (start, end)
    byte ranges of its 30 JointState payloads, stored verbatim."""
    if not _FUZZ:
        import io

        buffer = io.BytesIO()
        writer = Writer(buffer, chunk_size=400, compression=CompressionType.NONE, enable_crcs=False)
        writer.start(profile="ros2", library="test")
        definition = message_definition("sensor_msgs/msg/JointState").encode()
        schema = writer.register_schema("sensor_msgs/msg/JointState", "ros2msg", definition)
        channel = writer.register_channel(TACTILE_RIGHT, "cdr", schema)
        payloads = []
        for i in range(30):
            msg = JointState(header=Header(stamp=ns_to_stamp(10**9 + i)), name=["theta1"], position=[0.1 * i])
            payloads.append(serialize_message(msg))
            writer.add_message(channel, log_time=10**9 + i, data=payloads[-1], publish_time=10**9 + i)
        writer.finish()
        raw = buffer.getvalue()
        _FUZZ["raw"] = (raw, [(raw.index(p), raw.index(p) + len(p)) for p in payloads])
    return _FUZZ["raw"]


@settings(max_examples=200, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(
    anywhere=st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), max_size=3),
    in_payload=st.lists(
        st.tuples(st.integers(0, 29), st.floats(0, 1, exclude_max=True), st.integers(1, 255)), max_size=3
    ),
)
def test_byte_flips_raise_only_bag_errors_through_reading_and_decoding(
    tmp_path_factory: pytest.TempPathFactory, anywhere: list, in_payload: list
) -> None:
    raw, spans = crc_free_joint_states()
    data = bytearray(raw)
    for where, mask in anywhere:
        data[int(where * len(data))] ^= mask
    for message, where, mask in in_payload:
        start, end = spans[message]
        data[start + int(where * (end - start))] ^= mask
    path = tmp_path_factory.mktemp("flip") / "flipped.mcap"
    path.write_bytes(bytes(data))
    started = time.process_time()  # the work done (CPU time), whatever else the machine runs
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BagWarning)
        try:
            with BagReader(path) as reader:
                for _raw, msg in reader.decoded():
                    assert isinstance(msg, JointState)
        except BagError:
            pass  # the documented outcome; any other exception fails the test
    assert time.process_time() - started < 2.0


@settings(max_examples=150, deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))
@given(st.binary(max_size=80))
def test_garbage_payloads_in_an_intact_bag_give_message_decode_errors(
    tmp_path_factory: pytest.TempPathFactory, payload: bytes
) -> None:
    bag = tmp_path_factory.mktemp("garbage") / "bag"
    with BagWriter(bag) as writer:
        writer.add_topic(TACTILE_RIGHT, "sensor_msgs/msg/JointState")
        writer.write_raw(TACTILE_RIGHT, payload, 1000)
    with BagReader(bag) as reader:
        try:
            decoded = list(reader.decoded())
        except MessageDecodeError as exc:
            assert TACTILE_RIGHT in str(exc) and "\n" not in str(exc)
        else:
            assert len(decoded) == 1 and isinstance(decoded[0][1], JointState)


# --------------------------------------------------------------------------------------------
# metadata, split bags, YAML tags
# --------------------------------------------------------------------------------------------


def synth_bag(path: Path, duration_s: float = 0.2) -> Path:
    write_bag(path, Scenario(duration_s=duration_s, noise_rad=0.0), CONFIG)
    return path


def edit_metadata(bag: Path, change: Callable[[dict], None]) -> None:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    change(meta["rosbag2_bagfile_information"])
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))


def split_bag(tmp_path: Path) -> Path:
    """A bag of two .mcap files (the first 0.2 s, the next 0.2 s), as rosbag2 splits one."""
    first, second = synth_bag(tmp_path / "a"), tmp_path / "b"
    write_bag(second, Scenario(duration_s=0.2, start_time_s=1.2, noise_rad=0.0), CONFIG)
    bag = tmp_path / "split"
    bag.mkdir()
    shutil.copy(first / "a_0.mcap", bag / "split_0.mcap")
    shutil.copy(second / "b_0.mcap", bag / "split_1.mcap")
    meta = yaml.safe_load((first / "metadata.yaml").read_text())
    info, other = meta["rosbag2_bagfile_information"], yaml.safe_load((second / "metadata.yaml").read_text())
    info["relative_file_paths"] = ["split_0.mcap", "split_1.mcap"]
    info["files"][0]["path"] = "split_0.mcap"
    info["files"].append(dict(other["rosbag2_bagfile_information"]["files"][0], path="split_1.mcap"))
    info["message_count"] *= 2
    info["duration"]["nanoseconds"] = 390_000_000
    for topic in info["topics_with_message_count"]:
        topic["message_count"] *= 2
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return bag


def test_split_bag_reads_whole_and_refuses_a_missing_file(tmp_path: Path) -> None:
    bag = split_bag(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", BagWarning)  # the metadata agrees with the files
        whole, error = read_all(bag)
    assert error is None and len(whole) == 160
    assert [m.log_time_ns for m in whole] == sorted(m.log_time_ns for m in whole)
    (bag / "split_1.mcap").unlink()
    with pytest.raises(BagMetadataError, match=r"split_1\.mcap"):
        BagReader(bag)
    (bag / "metadata.yaml").unlink()  # without metadata, the files present are the bag
    with pytest.warns(BagWarning, match="metadata.yaml: missing"), BagReader(bag) as reader:
        assert list(reader.messages()) == whole[:80]


def test_metadata_that_disagrees_with_the_files_warns_and_the_data_wins(tmp_path: Path) -> None:
    bag = synth_bag(tmp_path / "bag")

    def disagree(info: dict) -> None:
        listed = info["topics_with_message_count"]
        ghost = dict(listed[0], message_count=5)
        ghost["topic_metadata"] = dict(listed[0]["topic_metadata"], name="/ghost")
        info["topics_with_message_count"] = [*listed[1:], ghost]  # one topic unlisted, one that is not there
        info["starting_time"]["nanoseconds_since_epoch"] += 1

    edit_metadata(bag, disagree)
    with pytest.warns(BagWarning) as caught, BagReader(bag) as reader:
        info = reader.info
        messages = list(reader.messages())
    texts = [str(w.message) for w in caught]
    assert any("'/ghost' has message_count 5, the data files hold 0" in t for t in texts)
    assert any(f"does not list topic '{TACTILE_RIGHT}'" in t for t in texts)
    assert any("starting_time/duration" in t for t in texts)
    assert info.topic("/ghost").message_count == 0 and info.topic(TACTILE_RIGHT).message_count == 20
    assert len(messages) == info.message_count == 80


def test_yaml_tags_are_refused_not_executed(tmp_path: Path) -> None:
    marker = tmp_path / "executed"
    bag = synth_bag(tmp_path / "bag")
    text = (bag / "metadata.yaml").read_text()
    tag = f"!!python/object/apply:os.system ['touch {marker}']"
    (bag / "metadata.yaml").write_text(text.replace("storage_identifier: mcap", f"storage_identifier: {tag}"))
    with pytest.raises(BagMetadataError, match="python/object/apply") as excinfo:
        BagReader(bag)
    assert "\n" not in str(excinfo.value)
    result = run_module(REPLAY, ["--ros-args", "-p", f"bag:={bag}"])
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode == 1 and len(lines) == 1 and lines[0].startswith("replay_node: cannot replay:"), lines
    assert "Traceback" not in result.stdout + result.stderr
    assert not marker.exists()


# --------------------------------------------------------------------------------------------
# msg_tools on damaged bags
# --------------------------------------------------------------------------------------------


def assert_one_error_line(stderr: str, command: str, names: str) -> None:
    """Exactly one error line, naming the file; everything else one-line warnings; no traceback."""
    lines = [line for line in stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith(f"msg_tools {command}: error: ")]
    assert len(errors) == 1 and names in errors[0], lines
    assert all(line in errors or line.startswith(f"msg_tools {command}: warning: ") for line in lines), lines
    assert "Traceback" not in stderr


def damaged(kind: str, tmp_path: Path) -> tuple[Path, str]:
    """A damaged bag of ``kind`` and the name its error must mention."""
    if kind == "missing":
        return tmp_path / "absent", "absent"
    if kind == "empty":
        (tmp_path / "empty.mcap").write_bytes(b"")
        return tmp_path / "empty.mcap", "empty.mcap"
    if kind == "not_mcap":
        (tmp_path / "notes.mcap").write_text("not an MCAP file\n" * 4)
        return tmp_path / "notes.mcap", "notes.mcap"
    if kind == "zip_bomb":
        return zip_bomb(tmp_path / "bomb.mcap"), "bomb.mcap"
    bag = synth_bag(tmp_path / "bag")
    mcap_file = bag / "bag_0.mcap"
    raw = mcap_file.read_bytes()
    if kind == "truncated":
        mcap_file.write_bytes(raw[: len(raw) // 2])
        return bag, "bag_0.mcap"
    if kind == "flipped":
        start, _op, end = next(r for r in records(raw) if r[1] == OP_CHUNK)
        flipped = bytearray(raw)
        flipped[(start + end) // 2] ^= 0x5A
        mcap_file.write_bytes(bytes(flipped))
        return bag, "bag_0.mcap"
    if kind == "python_tag":
        text = (bag / "metadata.yaml").read_text()
        (bag / "metadata.yaml").write_text(text.replace("version: 9", "version: !!python/object/apply:os.getcwd []"))
        return bag, "metadata.yaml"
    if kind == "bad_yaml":
        (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [1, 2\nversion: 9\n")
        return bag, "metadata.yaml"
    if kind == "type_disagrees":
        edit_metadata(
            bag, lambda info: info["topics_with_message_count"][0]["topic_metadata"].update(type="std_msgs/msg/Int32")
        )
        return bag, "Int32"
    if kind == "split_missing":
        split = split_bag(tmp_path)
        (split / "split_1.mcap").unlink()
        return split, "split_1.mcap"
    if kind == "garbage_cdr":
        bag = tmp_path / "garbage"
        with BagWriter(bag) as writer:
            writer.add_topic(TACTILE_RIGHT, "sensor_msgs/msg/JointState")
            writer.write_raw(TACTILE_RIGHT, b"\x00\x01\x00\x00garbage", 1000)
        return bag, TACTILE_RIGHT
    raise AssertionError(kind)


# Exit codes of info / echo / estimate. info reads the index (the summary) only: a flipped byte
# in a chunk, or a payload that does not decode, shows only when the messages are read.
EXPECTED = {
    "missing": (1, 1, 1),
    "empty": (1, 1, 1),
    "not_mcap": (1, 1, 1),
    "zip_bomb": (1, 1, 1),
    "truncated": (1, 1, 1),
    "flipped": (0, 1, 1),
    "python_tag": (1, 1, 1),
    "bad_yaml": (1, 1, 1),
    "type_disagrees": (1, 1, 1),
    "split_missing": (1, 1, 1),
    "garbage_cdr": (0, 1, 1),
}
CASES = [pytest.param(kind, command) for kind in EXPECTED for command in ("info", "echo", "estimate")]


@pytest.mark.parametrize(("kind", "command"), CASES)
def test_msg_tools_on_a_damaged_bag_exits_1_with_one_line(
    kind: str, command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, names = damaged(kind, tmp_path)
    argv = {
        "info": ["info", str(bag)],
        "echo": ["echo", str(bag)],
        "estimate": ["estimate", str(bag), str(tmp_path / "out")],
    }
    code = cli.main(argv[command])
    stderr = capsys.readouterr().err
    expected = EXPECTED[kind][("info", "echo", "estimate").index(command)]
    assert code == expected, stderr
    if expected == 1:
        assert_one_error_line(stderr, command, names)


@pytest.mark.parametrize(
    ("kind", "command"), [("truncated", "info"), ("flipped", "echo"), ("split_missing", "estimate")]
)
def test_msg_tools_process_on_a_damaged_bag(kind: str, command: str, tmp_path: Path) -> None:
    bag, names = damaged(kind, tmp_path)
    extra = [str(tmp_path / "out")] if command == "estimate" else []
    result = run_module("msg_tools.cli", [command, str(bag), *extra])
    assert result.returncode == 1
    assert_one_error_line(result.stderr, command, names)
