"""Getting messages in and out: queued messages, decoding, spinning.

Only ROS here.  The node takes ``pose_cmd`` serialized (``raw=True``):
:mod:`fpm_guard.ros.wire` reads the bytes, rclpy's deserializer is the
fallback for the encodings it does not know, and an accepted command goes
out as the bytes that came in.
"""

import gc

from fpm_guard.ros.wire import ENCAPSULATIONS
from fpm_guard.ros.wire import read_pose_stamped
from geometry_msgs.msg import PoseStamped
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message

#: Commands taken per executor wake-up beyond the first (see
#: :meth:`GuardNode._on_pose`).
DRAIN = 50


def waiting(subscription, limit=DRAIN):
    """Yield the messages already queued on a subscription, oldest first.

    At most ``limit``; serialized bytes for a ``raw=True`` subscription.
    Called from the subscription's callback, this serves a burst in one
    executor wake-up.
    """
    handle = subscription.handle
    for _ in range(limit):
        with handle:
            taken = handle.take_message(subscription.msg_type,
                                        subscription.raw)
        if taken is None:
            return
        yield taken[0]


def decode(data):
    """Return :func:`read_pose_stamped`'s fields, or None if undecodable.

    rclpy's deserializer reads the encodings that :mod:`fpm_guard.ros.wire`
    does not know; bytes in one that it knows and rejects are malformed
    (rclpy would read some of them, e.g. a ``frame_id`` with a NUL inside,
    as another message than the one the guard would judge).
    """
    fields = read_pose_stamped(data)
    if fields is not None or data[:2] in ENCAPSULATIONS or len(data) < 4:
        return fields
    try:
        msg = deserialize_message(data, PoseStamped)
    except Exception:  # noqa: BLE001 - any failure is an undecodable input
        return None
    p, o = msg.pose.position, msg.pose.orientation
    return (msg.header.stamp.sec, msg.header.stamp.nanosec,
            msg.header.frame_id, (p.x, p.y, p.z, o.x, o.y, o.z, o.w))


def held_message(held, stamp):
    """Build the held pose (serialized) as a message with a new stamp."""
    msg = deserialize_message(held, PoseStamped)
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    return msg


def spin(node, executor=None):
    """Spin ``node`` until SIGINT or SIGTERM, then shut down cleanly.

    Pass an ``executor`` made before the node (as :func:`main` does) so that
    a signal arriving during start-up finds it complete.  rclpy's
    experimental ``EventsExecutor`` was tried and, with these wheels, spun
    at 100 % CPU without delivering messages and ignored SIGTERM.
    """
    executor = executor or SingleThreadedExecutor()
    try:
        # Keep the objects made at start-up out of the collector's way:
        # fewer and shorter pauses on the per-message path.
        gc.collect()
        gc.freeze()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:        # rclpy's RCLError
        if rclpy.ok():
            raise
        # SIGINT or SIGTERM shut the context down before spin() started.
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
