"""The serialized PoseStamped reader against rclpy's own serializer."""

import random

from fpm_guard.ros import wire
from geometry_msgs.msg import PoseStamped
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message

FRAMES = ['', 'a', 'ab', 'abc', 'abcd', 'base', 'base_link', 'world/é',
          'x' * 7, 'x' * 8, 'x' * 9, 'x' * 63]


def message(sec, nanosec, frame_id, values):
    msg = PoseStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = frame_id
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = values
    return msg


def fields(msg):
    p, o = msg.pose.position, msg.pose.orientation
    return (msg.header.stamp.sec, msg.header.stamp.nanosec,
            msg.header.frame_id, (p.x, p.y, p.z, o.x, o.y, o.z, o.w))


def random_fields(rng, frame_id):
    return (rng.randint(-2**31, 2**31 - 1), rng.randint(0, 2**32 - 1),
            frame_id, tuple(rng.uniform(-10, 10) for _ in range(7)))


@pytest.mark.parametrize('frame_id', FRAMES)
def test_reads_what_rclpy_serializes(frame_id):
    rng = random.Random(frame_id)
    for _ in range(5):
        f = random_fields(rng, frame_id)
        assert wire.read_pose_stamped(serialize_message(message(*f))) == f


@pytest.mark.parametrize('encapsulation', sorted(wire.ENCAPSULATIONS))
@pytest.mark.parametrize('frame_id', FRAMES)
def test_written_encodings_deserialize_in_rclpy(encapsulation, frame_id):
    # rclpy (Fast CDR) reads the encapsulation itself: an independent check
    # of the byte order and the XCDR1/XCDR2 alignment of every encoding.
    rng = random.Random(frame_id)
    f = random_fields(rng, frame_id)
    data = wire.write_pose_stamped(*f, encapsulation=encapsulation)
    assert fields(deserialize_message(data, PoseStamped)) == f
    assert wire.read_pose_stamped(data) == f


def test_special_values_survive():
    values = (float('nan'), float('inf'), -0.0, 0.0, 0.0, 0.0, 0.0)
    data = serialize_message(message(0, 0, 'base', values))
    got = wire.read_pose_stamped(data)[3]
    assert got[0] != got[0] and got[1] == float('inf')
    assert str(got[2]) == '-0.0'


@pytest.mark.parametrize('data', [
    b'',
    b'\x00\x01\x00\x00',
    b'\x00\x01\x00\x00garbage',
    b'\x00\x02' + bytes(74),                      # unknown encapsulation
    b'\x00\x01\x00\x00' + bytes(8) + b'\xff\xff\xff\xff' + bytes(64),
    b'\x00\x01\x00\x00' + bytes(8) + b'\x00\x00\x00\x00' + bytes(64),
])
def test_malformed_input_is_none(data):
    assert wire.read_pose_stamped(data) is None


def test_malformed_variants_of_a_good_message():
    good = serialize_message(message(1, 2, 'base', (0.0,) * 7))
    assert wire.read_pose_stamped(good) is not None
    assert wire.read_pose_stamped(good[:-1]) is None            # truncated
    assert wire.read_pose_stamped(good + bytes(8)) is None      # too long
    no_nul = bytearray(good)
    no_nul[16 + 4] = ord('x')                   # the NUL after 'base'
    assert wire.read_pose_stamped(bytes(no_nul)) is None
    bad_text = bytearray(good)
    bad_text[16] = 0xff                         # not UTF-8
    assert wire.read_pose_stamped(bytes(bad_text)) is None


def test_frame_ids_that_rclpy_would_misread_are_malformed():
    # Fast CDR reads these without complaint, as a frame other than the
    # bytes say: the guard would judge one frame and its readers see
    # another, so the reader refuses them (and the node does not fall
    # back to rclpy for the encodings it knows)
    values = (0.0,) * 7
    nul = wire.write_pose_stamped(1, 2, 'ba\x00se', values)
    assert deserialize_message(nul, PoseStamped).header.frame_id == 'ba'
    assert wire.read_pose_stamped(nul) is None
    good = wire.write_pose_stamped(1, 2, 'base', values)
    no_nul = good[:20] + b'x' + good[21:]
    assert deserialize_message(no_nul, PoseStamped).header.frame_id == \
        'basex'
    assert wire.read_pose_stamped(no_nul) is None
    not_utf8 = good[:16] + b'\xff' + good[17:]
    assert deserialize_message(not_utf8, PoseStamped).header.frame_id == \
        '\ufffdase'
    assert wire.read_pose_stamped(not_utf8) is None


def test_restamp_keeps_everything_but_the_stamp():
    held = serialize_message(message(1, 2, 'held_frame', (0.5,) * 7))
    new = serialize_message(message(30, 40, 'b', (0.25,) * 7))
    out = deserialize_message(wire.restamp(held, new), PoseStamped)
    assert fields(out) == (30, 40, 'held_frame', (0.5,) * 7)
    big_endian = wire.write_pose_stamped(30, 40, 'b', (0.25,) * 7,
                                         encapsulation=b'\x00\x00')
    assert wire.restamp(held, big_endian) is None
