"""Fuzz :func:`fpm_guard.ros.wire.read_pose_stamped` (hypothesis).

Random bytes, and truncations and mutations of valid serialized messages
in all four encodings: the reader never raises, returns None or a
well-formed tuple, reads back exactly what was written, and agrees with
rclpy's deserializer (Fast CDR) wherever that reads the same bytes too.
"""

import math
import struct

from fpm_guard.ros import wire
from geometry_msgs.msg import PoseStamped
from hypothesis import given
from hypothesis import settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message

FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                database=None)
ENCODINGS = sorted(wire.ENCAPSULATIONS)

floats = st.floats(allow_nan=True, allow_infinity=True)
frames = st.one_of(
    st.text(max_size=12),
    st.text(alphabet='ab/_\x00é', max_size=12),
    st.sampled_from(['', 'base', 'x' * 7, 'x' * 8, 'x' * 9]))
messages = st.tuples(
    st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1), frames,
    st.tuples(*[floats] * 7), st.sampled_from(ENCODINGS))


def serialized(message):
    sec, nanosec, frame_id, values, encapsulation = message
    return wire.write_pose_stamped(sec, nanosec, frame_id, values,
                                   encapsulation)


def bits(values):
    """Compare floats bit for bit (NaN payloads, -0.0)."""
    return struct.pack('<7d', *values)


def rclpy_fields(data):
    try:
        msg = deserialize_message(data, PoseStamped)
    except Exception:  # noqa: BLE001 - rclpy does not read these bytes
        return None
    p, o = msg.pose.position, msg.pose.orientation
    return (msg.header.stamp.sec, msg.header.stamp.nanosec,
            msg.header.frame_id, (p.x, p.y, p.z, o.x, o.y, o.z, o.w))


def check(data):
    """Read ``data``; check the result's shape and rclpy's reading."""
    got = wire.read_pose_stamped(data)
    if got is None:
        return None
    sec, nanosec, frame_id, values = got
    assert data[:2] in wire.ENCAPSULATIONS
    assert isinstance(sec, int) and -2**31 <= sec < 2**31
    assert isinstance(nanosec, int) and 0 <= nanosec < 2**32
    assert isinstance(frame_id, str) and '\x00' not in frame_id
    assert isinstance(values, tuple) and len(values) == 7
    assert all(isinstance(v, float) for v in values)
    # exact: the same fields written again are the same bytes, but for
    # the options, the alignment padding and up to 7 bytes after the end
    again = wire.write_pose_stamped(sec, nanosec, frame_id, values, data[:2])
    assert len(data) - 8 < len(again) <= len(data)
    text_end = 16 + len(frame_id.encode('utf-8')) + 1
    pose = len(again) - 56
    assert again[4:text_end] == data[4:text_end]
    assert again[pose:] == data[pose:len(again)]
    theirs = rclpy_fields(data)
    if theirs is not None:
        assert theirs[:3] == got[:3]
        assert bits(theirs[3]) == bits(values)
    return got


@FUZZ
@given(st.binary(max_size=160))
def test_random_bytes(data):
    check(data)


@FUZZ
@given(st.sampled_from(ENCODINGS), st.binary(max_size=120))
def test_random_bodies_of_known_encodings(encapsulation, body):
    check(encapsulation + body)


@FUZZ
@given(messages)
def test_valid_messages_read_back_exactly(message):
    data = serialized(message)
    sec, nanosec, frame_id, values, _ = message
    got = check(data)
    if '\x00' in frame_id:                  # rclpy reads the text before it
        assert got is None
        return
    assert got[:3] == (sec, nanosec, frame_id)
    assert bits(got[3]) == bits(values)
    theirs = rclpy_fields(data)     # Fast CDR reads all four encodings
    assert theirs is not None and theirs[:3] == got[:3]


@FUZZ
@given(messages, st.data())
def test_truncations_are_none(message, data):
    whole = serialized(message)
    n = data.draw(st.integers(0, len(whole) - 1))
    assert check(whole[:n]) is None


@FUZZ
@given(messages, st.binary(max_size=12))
def test_bytes_after_the_end(message, tail):
    data = serialized(message) + tail
    got = check(data)
    if len(tail) >= 8 or '\x00' in message[2]:
        assert got is None
    else:
        assert got is not None and got[2] == message[2]


@FUZZ
@given(messages, st.lists(st.tuples(st.integers(0, 10**6),
                                    st.integers(0, 255)),
                          min_size=1, max_size=4),
       st.sampled_from(['replace', 'insert', 'delete']))
def test_mutations(message, edits, how):
    data = bytearray(serialized(message))
    for position, value in edits:
        i = position % (len(data) + (how == 'insert'))
        if how == 'replace':
            data[i % len(data)] = value
        elif how == 'insert':
            data.insert(i, value)
        elif len(data) > 1:
            del data[i % len(data)]
    got = check(bytes(data))
    if got is not None and how == 'replace':
        assert len(got[2].encode('utf-8')) == len(message[2].encode('utf-8'))


@FUZZ
@given(messages, st.integers(0, 2**32 - 1))
def test_frame_id_lengths(message, size):
    # the length field is what a hostile sender sets first
    data = bytearray(serialized(message))
    order = wire.ENCAPSULATIONS[bytes(data[:2])][0]
    struct.pack_into(order + 'I', data, 12, size)
    got = check(bytes(data))
    if got is not None:
        assert len(got[2].encode('utf-8')) == size - 1


def test_bytes_like_input():
    data = serialized((1, 2, 'base', (0.5,) * 7, b'\x00\x01'))
    for kind in (bytearray, memoryview):
        assert wire.read_pose_stamped(kind(data)) == (1, 2, 'base',
                                                      (0.5,) * 7)
    assert all(math.isfinite(v) for v in wire.read_pose_stamped(data)[3])
