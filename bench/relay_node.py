"""Baselines for bench/node.py: pass-through relays with the guard's QoS.

Usage: ``relay_node.py [DEPTH] [--raw]``.

- Plain: a typed subscription whose callback publishes the message, the
  relay any rclpy user would write.
- ``--raw``: the guard's transport without its checks.  It takes the
  serialized bytes (``raw=True``, no message conversion), forwards them,
  and drains the commands that queued up meanwhile at each wake-up, as
  the guard does.

Both spin with the guard's own executor choice (``fpm_guard.ros.transport.spin``).
"""

import sys

from fpm_guard.ros.transport import spin
from fpm_guard.ros.transport import waiting
from geometry_msgs.msg import PoseStamped
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy


class Relay(Node):
    """Republish ``pose_cmd`` on ``pose_safe`` unchanged."""

    def __init__(self, depth, raw=False):
        super().__init__('relay')
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(PoseStamped, 'pose_safe', qos)
        self.sub = self.create_subscription(
            PoseStamped, 'pose_cmd', self._drain if raw else self.pub.publish,
            qos, raw=raw)

    def _drain(self, data):
        self.pub.publish(data)
        for queued in waiting(self.sub):
            self.pub.publish(queued)


def main():
    """Spin the relay until SIGINT or SIGTERM."""
    rclpy.init()
    args = [a for a in sys.argv[1:] if a != '--raw']
    spin(Relay(int(args[0]) if args else 10, raw='--raw' in sys.argv))
    return 0


if __name__ == '__main__':
    sys.exit(main())
