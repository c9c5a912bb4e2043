"""Baseline for bench/node.py: a pass-through relay with the guard's QoS."""

import sys

from geometry_msgs.msg import PoseStamped
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy


class Relay(Node):
    """Republish ``pose_cmd`` on ``pose_safe`` unchanged."""

    def __init__(self):
        super().__init__('relay')
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(PoseStamped, 'pose_safe', qos)
        self.create_subscription(PoseStamped, 'pose_cmd', self.pub.publish,
                                 qos)


def main():
    """Spin the relay until SIGINT or SIGTERM."""
    rclpy.init()
    node = Relay()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
