"""Baseline for bench/node.py: a pass-through relay with the guard's QoS.

It spins with the guard's own executor choice (``fpm_guard.node.spin``), so
the two differ only in what the callback does.
"""

import sys

from fpm_guard.node import spin
from geometry_msgs.msg import PoseStamped
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy


class Relay(Node):
    """Republish ``pose_cmd`` on ``pose_safe`` unchanged."""

    def __init__(self, depth):
        super().__init__('relay')
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(PoseStamped, 'pose_safe', qos)
        self.create_subscription(PoseStamped, 'pose_cmd', self.pub.publish,
                                 qos)


def main():
    """Spin the relay until SIGINT or SIGTERM."""
    rclpy.init()
    spin(Relay(int(sys.argv[1]) if len(sys.argv) > 1 else 10))
    return 0


if __name__ == '__main__':
    sys.exit(main())
