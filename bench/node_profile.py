"""Where the guard's time goes inside its own process, under real traffic.

Usage: ``python bench/node_profile.py [--duration 5] [--rate 1000]``.

A tight loop in one process flatters the per-message path (hot caches, an
idle second core); this runs the real node in its own process, fed over
Fast DDS by this process, with its steps timed where they run:
``--child`` starts a :class:`GuardNode` whose callback, ``assess``,
``evaluate``, ``step_certified`` and ``publish`` are wrapped with
``perf_counter_ns``.  It prints the median of each step (the wrappers add
about a microsecond each) and the CPU time per message of each thread of
the node's process (``/proc/PID/task``).
"""

import argparse
from collections import defaultdict
import os
from pathlib import Path
import subprocess
import sys
import time

from fpm_guard.ros.client import ros_environment
from fpm_guard.ros.client import stop_node
from fpm_guard.ros.wire import write_pose_stamped
from geometry_msgs.msg import PoseStamped
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy


def child():
    """Run the instrumented node; print the step medians at shutdown."""
    from fpm_guard.ros import node as guard_node
    from fpm_guard.ros import transport
    from rclpy.executors import SingleThreadedExecutor
    times = defaultdict(list)
    clock = time.perf_counter_ns

    def timed(obj, name, label):
        inner = getattr(obj, name)

        def wrapper(*args):
            start = clock()
            out = inner(*args)
            times[label].append(clock() - start)
            return out
        setattr(obj, name, wrapper)

    class Timed(guard_node.GuardNode):
        def __init__(self):
            super().__init__()
            timed(self, '_handle', 'one command')
            timed(self.guard, 'assess', '  Guard.assess')
            timed(self.mechanism, 'evaluate', '    Mechanism.evaluate')
            timed(self.guard, 'certificate', '    StepCertificate')
            timed(self.safe_pub, 'publish', '  publish pose_safe')
            timed(self, '_report', '  counts and status')

    rclpy.init()
    executor = SingleThreadedExecutor()
    node = Timed()
    try:
        transport.spin(node, executor)
    finally:
        for label, values in times.items():
            values.sort()
            print(f'{label:<32}{values[len(values) // 2] / 1000:8.1f} us'
                  f'  (n {len(values)})', flush=True)
    return 0


def _thread_ticks(pid):
    out = {}
    for task in Path(f'/proc/{pid}/task').iterdir():
        try:
            stat = (task / 'stat').read_text()
        except OSError:
            continue
        name = stat[stat.index('(') + 1:stat.rindex(')')]
        fields = stat.rsplit(')', 1)[1].split()
        out[(task.name, name)] = int(fields[11]) + int(fields[12])
    return out


def main():
    """Drive the instrumented node; print its step and thread figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=5.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--child', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    env = ros_environment()
    if args.child:
        return child()
    proc = subprocess.Popen([sys.executable, __file__, '--child'], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    rclpy.init()
    node = Node('profile_publisher')
    pub = node.create_publisher(PoseStamped, 'pose_cmd', QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=100,
        reliability=ReliabilityPolicy.RELIABLE))
    try:
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError('the node did not match')
            time.sleep(0.05)
        time.sleep(1.0)
        before = _thread_ticks(proc.pid)
        n = int(args.rate * args.duration)
        start = time.perf_counter()
        for i in range(n):
            wait = start + i / args.rate - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            a = 0.02 * ((i % 200) / 200.0 - 0.5)
            stamp = time.monotonic_ns()
            pub.publish(write_pose_stamped(
                stamp // 1_000_000_000, stamp % 1_000_000_000, 'base',
                (0.01 * a, 0.0, 0.3 + a, 0.0, 0.0, a, 1.0)))
        time.sleep(0.5)
        after = _thread_ticks(proc.pid)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        _, out, _ = stop_node(proc)
    print(f'{n} commands at {args.rate:g} Hz; medians in the node process:')
    print(out, end='')
    tick = 1e6 / os.sysconf('SC_CLK_TCK') / n
    print('CPU per command by thread of the node process:')
    for key in sorted(after, key=lambda k: -(after[k] - before.get(k, 0))):
        used = (after[key] - before.get(key, 0)) * tick
        if used > 0:
            print(f'  {key[1]:<30}{used:8.1f} us')
    return 0


if __name__ == '__main__':
    sys.exit(main())
