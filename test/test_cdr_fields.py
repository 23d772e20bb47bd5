"""msg_tools.cdr_fields: fields read from CDR bytes against rclpy's own deserialisation.

The reference is ``rclpy.serialization.deserialize_message`` of the same bytes. Messages come
from rclpy's ``serialize_message`` (with its surplus bytes), cut to their exact length
(``typesupport.serialize``) and padded as Fast DDS puts them on the wire, with every frame, names
and element count hypothesis finds; then damaged ones: cut short, another encapsulation, garbage.
"""

from __future__ import annotations

import math
import struct
import warnings

import pytest
from geometry_msgs.msg import Point, PointStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from msg_tools import cdr_fields
from msg_tools.errors import MessageDecodeError
from msg_tools.typesupport import serialize

STAMPS = st.tuples(st.integers(0, 2**31 - 1), st.integers(0, 999_999_999))
TEXT = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)
FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
VALUES = st.lists(FLOATS, max_size=4)


def header(stamp: tuple[int, int], frame: str) -> Header:
    msg = Header(frame_id=frame)
    msg.stamp.sec, msg.stamp.nanosec = stamp
    return msg


def the_forms(msg: object) -> list[bytes]:
    """The bytes of ``msg`` as they may reach a subscriber: rclpy's, exact, padded to 4 as on the wire."""
    exact = serialize(msg)
    return [serialize_message(msg), exact, exact + bytes(-len(exact) % 4)]


def same(a: tuple, b: tuple) -> bool:
    return all(x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


@settings(max_examples=300, deadline=None)
@given(STAMPS, TEXT, st.lists(TEXT, max_size=3), VALUES, VALUES, VALUES)
def test_joint_state_fields_are_what_rclpy_reads(stamp, frame, names, position, velocity, effort) -> None:
    msg = JointState(header=header(stamp, frame), name=names, position=position, velocity=velocity, effort=effort)
    expected = (
        stamp[0] * 1_000_000_000 + stamp[1],
        position[0] if position else None,
        velocity[0] if velocity else None,
    )
    for data in the_forms(msg):
        assert same(cdr_fields.joint_state_fast(data), expected)
        assert same(cdr_fields.joint_state_exact(data), expected)


@settings(max_examples=200, deadline=None)
@given(STAMPS, TEXT, FLOATS, FLOATS, FLOATS)
def test_point_stamped_fields_are_what_rclpy_reads(stamp, frame, x, y, z) -> None:
    msg = PointStamped(header=header(stamp, frame), point=Point(x=x, y=y, z=z))
    expected = (stamp[0] * 1_000_000_000 + stamp[1], x, y)
    for data in the_forms(msg):
        assert same(cdr_fields.point_stamped_fast(data), expected)
        assert same(cdr_fields.point_stamped_exact(data), expected)


@settings(max_examples=100, deadline=None)
@given(STAMPS, TEXT, st.lists(TEXT, max_size=2), VALUES, VALUES)
def test_cut_short_bytes_are_never_misread(stamp, frame, names, position, velocity) -> None:
    """Every prefix: the walk reads the same fields or declines, and ``read`` agrees with rclpy or raises."""
    msg = JointState(header=header(stamp, frame), name=names, position=position, velocity=velocity)
    data = serialize(msg)
    whole = cdr_fields.joint_state_exact(data)
    reader = cdr_fields.joint_state_fields(verify_every=1)
    for size in range(len(data)):
        cut = data[:size]
        fast = cdr_fields.joint_state_fast(cut)
        assert fast is None or same(fast, whole)
        try:
            values = reader.read(cut)
        except MessageDecodeError:
            continue
        assert same(values, whole)
    assert not reader.exact_only


def test_another_encapsulation_takes_the_exact_path() -> None:
    big_endian = bytearray(serialize(JointState(header=header((5, 6), "f"), position=[0.5])))
    big_endian[1] = 0x00  # CDR_BE: our walk reads little endian only
    reader = cdr_fields.joint_state_fields()
    assert cdr_fields.joint_state_fast(bytes(big_endian)) is None
    try:
        values = reader.read(bytes(big_endian))  # rclpy reads it (byte-swapped) or refuses it
    except MessageDecodeError:
        values = None
    assert values is None or values == cdr_fields.joint_state_exact(bytes(big_endian))
    assert reader.exact_reads == 1


@pytest.mark.parametrize("data", [b"", b"\x00\x01\x00\x00", bytes(range(40)), b"\x00\x01\x00\x00" + b"\xff" * 60])
def test_garbage_is_a_decode_error_never_a_number(data: bytes) -> None:
    reader = cdr_fields.joint_state_fields()
    with pytest.raises(MessageDecodeError):
        reader.read(data)


def test_a_walk_that_disagrees_with_rclpy_is_dropped_with_a_warning() -> None:
    def wrong(data: bytes):
        stamp_ns, position, velocity = cdr_fields.joint_state_fast(data)
        return stamp_ns, position + 1.0, velocity

    reader = cdr_fields.CdrFields("JointState", wrong, cdr_fields.joint_state_exact)
    data = serialize(JointState(header=header((1, 2), ""), position=[0.25]))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert reader.read(data) == (1_000_000_002, 0.25, None)
    assert reader.exact_only and any("rclpy from here on" in str(w.message) for w in caught)
    assert reader.read(data) == (1_000_000_002, 0.25, None)


def test_verification_runs_on_new_lengths_and_every_nth_message() -> None:
    calls = []

    def exact(data: bytes):
        calls.append(len(data))
        return cdr_fields.joint_state_exact(data)

    reader = cdr_fields.CdrFields("JointState", cdr_fields.joint_state_fast, exact, verify_every=10)
    short, long = (serialize(JointState(position=[0.1] * n, header=header((1, 0), ""))) for n in (1, 2))
    for _ in range(25):
        reader.read(short)
    reader.read(long)
    assert calls == [len(short), len(short), len(short), len(long)]  # 1st, 10th, 20th, and the new length


def test_the_walk_reads_a_realistic_message_in_place() -> None:
    """A tactile driver's message: frame, joint name, angle and rate (what the node and bench receive)."""
    msg = JointState(header=header((12, 345), "right_arm"), name=["theta1"], position=[0.7], velocity=[-0.2])
    data = serialize_message(msg)
    sec_nanosec = struct.unpack_from("<iI", data, 4)
    assert sec_nanosec == (12, 345)
    assert cdr_fields.joint_state_fields().read(data) == (12_000_000_345, 0.7, -0.2)
    assert deserialize_message(data, JointState).position[0] == 0.7
