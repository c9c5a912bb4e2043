"""``geometry_msgs/PoseStamped`` in its serialized form (no ROS imports).

The node subscribes and publishes serialized messages, so that an accepted
command is forwarded as the very bytes that arrived (unchanged by
construction) and no message object is built per input.  This module reads
the few fields the guard needs and restamps a held pose.

Layout (OMG CDR, as ``rmw`` hands it over): a 4-byte encapsulation header,
then ``header.stamp.sec`` (int32), ``header.stamp.nanosec`` (uint32),
``header.frame_id`` (uint32 length counting the terminating NUL, the bytes,
the NUL), padding, and the seven float64 of ``pose`` (position x y z,
orientation x y z w).  Offsets of the body count from the end of the
encapsulation header; 8-byte values align to 8 in classic CDR (XCDR1, what
ROS 2 uses) and to 4 in XCDR2.  Encodings other than these four return
``None``: the caller falls back to rclpy's deserializer.
"""

import struct

#: Encapsulation id -> (byte order, alignment of float64).
ENCAPSULATIONS = {
    b'\x00\x00': ('>', 8),      # CDR_BE (XCDR1)
    b'\x00\x01': ('<', 8),      # CDR_LE (XCDR1)
    b'\x00\x06': ('>', 4),      # PLAIN_CDR2_BE (XCDR2)
    b'\x00\x07': ('<', 4),      # PLAIN_CDR2_LE (XCDR2)
}
_HEAD = {order: struct.Struct(order + 'iII') for order in '<>'}
_POSE = {order: struct.Struct(order + '7d') for order in '<>'}
_BODY = 4                       # the body starts after the encapsulation


def read_pose_stamped(data):
    """Read a serialized ``PoseStamped``.

    Parameters
    ----------
    data : bytes

    Returns
    -------
    (int, int, str, tuple of 7 floats) or None
        ``(sec, nanosec, frame_id, (px, py, pz, qx, qy, qz, qw))``, or None
        when ``data`` is not one of the four encodings of
        :data:`ENCAPSULATIONS` or does not hold a well-formed message.

    Notes
    -----
    Never raises for bytes-like input.  Well-formed means: the whole
    message and no more than 7 bytes of padding after it, and a
    ``frame_id`` that is UTF-8 with a single NUL, the terminating one.
    rclpy (Fast CDR) reads a ``frame_id`` with a NUL inside as the text
    before it, one without its NUL as if it had one, and invalid UTF-8
    with replacement characters: here all three are malformed, so that
    the guard never judges a frame other than the one its readers see.
    """
    data = bytes(data)
    encoding = ENCAPSULATIONS.get(data[:2])
    if encoding is None or len(data) < _BODY + 12:
        return None
    order, align = encoding
    sec, nanosec, size = _HEAD[order].unpack_from(data, _BODY)
    text_end = _BODY + 12 + size
    body = 12 + size
    start = _BODY + body + (-body % align)
    extra = len(data) - start - 56
    if size < 1 or extra < 0 or extra >= 8:
        return None
    text = data[_BODY + 12:text_end]
    if text.find(0) != size - 1:        # one NUL, the terminating one
        return None
    try:
        frame_id = text[:-1].decode('utf-8')
    except UnicodeDecodeError:
        return None
    return sec, nanosec, frame_id, _POSE[order].unpack_from(data, start)


def write_pose_stamped(sec, nanosec, frame_id, values,
                       encapsulation=b'\x00\x01'):
    """Serialize a ``PoseStamped`` (the inverse of :func:`read_pose_stamped`).

    ``encapsulation`` is one of :data:`ENCAPSULATIONS` (default: CDR_LE,
    byte for byte what rclpy's ``serialize_message`` gives).
    """
    order, align = ENCAPSULATIONS[encapsulation]
    text = frame_id.encode('utf-8') + b'\x00'
    body = 12 + len(text)
    return b''.join([
        encapsulation, b'\x00\x00',
        _HEAD[order].pack(sec, nanosec, len(text)), text,
        b'\x00' * (-body % align), _POSE[order].pack(*values)])


def restamp(held, data):
    """``held`` with the ``header.stamp`` of ``data``, both serialized.

    Returns None when the two differ in encapsulation (the stamp would not
    be where it is in ``held``); the caller then builds the message.
    """
    if held[:2] != data[:2] or data[:2] not in ENCAPSULATIONS or \
            len(data) < _BODY + 8:
        return None
    return held[:_BODY] + data[_BODY:_BODY + 8] + held[_BODY + 8:]
