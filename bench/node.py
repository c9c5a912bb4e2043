"""Latency and loss of the guard node against a relay baseline, one run.

Usage: ``python bench/node.py [--duration 60] [--rate 1000] [--json]``.

Three processes per node under test, so that no two share a Python
interpreter (and its GIL): the node (the guard, or ``bench/relay_node.py``,
a pass-through relay with the same QoS: reliable, keep last ``--depth``,
default 100 as the guard), a publisher (this process) that sends
``pose_cmd`` at a fixed rate with ``header.stamp`` = ``CLOCK_MONOTONIC`` at
publish, and a receiver (this file with ``--receive``) that records
``CLOCK_MONOTONIC`` at each ``pose_safe`` callback.  ``CLOCK_MONOTONIC`` is
one clock for every process of the machine, so latency = receipt - stamp.
The commands are generic poses near home, all accepted, so the guard runs
its full path (evaluation and the exact segment check).  After the main
phase each node is driven at increasing rates for ``--probe`` seconds to
find the highest rate it sustains with no loss.
"""

import argparse
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

from fpm_guard.ros.client import ros_environment
from fpm_guard.ros.client import start_node
from fpm_guard.ros.client import stop_node
from fpm_guard.ros.transport import waiting
from fpm_guard.ros.wire import read_pose_stamped
from fpm_guard.ros.wire import write_pose_stamped
from geometry_msgs.msg import PoseStamped
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

HERE = Path(__file__).resolve().parent
END = 'end-of-bench'
KINDS = ('relay', 'relay_raw', 'guard', 'baseline')


def _qos(depth):
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE)


def receive(out_path):
    """Receiver process: record (stamp, receipt) until the end marker.

    Serialized messages (``raw=True``) and the queue drained at each
    wake-up, as the guard does: the receiver must not be what limits the
    rate.
    """
    rclpy.init()
    node = Node('bench_receiver')
    got = []
    done = []

    def record(data):
        now = time.monotonic_ns()
        sec, nanosec, frame_id, _ = read_pose_stamped(data)
        if frame_id == END:
            done.append(True)
            return
        got.append((sec * 1_000_000_000 + nanosec, now))

    def callback(data):
        record(data)
        for queued in waiting(sub, limit=10000):
            record(queued)
    sub = node.create_subscription(PoseStamped, 'pose_safe', callback,
                                   _qos(10000), raw=True)
    while sub.get_publisher_count() < 1:
        rclpy.spin_once(node, timeout_sec=0.05)
    print('ready', flush=True)
    while not done:
        rclpy.spin_once(node, timeout_sec=0.1)
    Path(out_path).write_text(json.dumps(got))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _poses(n):
    """Seven numbers (position, quaternion) per pose."""
    out = []
    for i in range(n):
        a = 0.02 * ((i % 200) / 200.0 - 0.5)
        out.append((0.01 * a, 0.0, 0.3 + a, 0.0, 0.0, a, 1.0))
    return out


POSES = _poses(200)


def drive(pub, rate, duration):
    """Publish at ``rate`` for ``duration`` s; returns the stamps sent."""
    n = int(rate * duration)
    period = 1.0 / rate
    stamps = []
    start = time.perf_counter()
    for i in range(n):
        wait = start + i * period - time.perf_counter()
        if wait > 0:
            time.sleep(wait)         # no busy wait: the nodes need the cores
        stamp = time.monotonic_ns()
        pub.publish(write_pose_stamped(stamp // 1_000_000_000,
                                       stamp % 1_000_000_000, 'base',
                                       POSES[i % len(POSES)]))
        stamps.append(stamp)
    achieved = n / (time.perf_counter() - start)
    return stamps, achieved


def _summary(stamps, received):
    lat = sorted((received[s] - s) / 1000.0 for s in stamps if s in received)
    lost = len(stamps) - len(lat)
    if not lat:
        return {'median_us': None, 'p99_us': None, 'lost': lost,
                'sent': len(stamps)}
    return {'median_us': statistics.median(lat),
            'p99_us': lat[min(len(lat) - 1, int(0.99 * len(lat)))],
            'lost': lost, 'sent': len(stamps)}


def _cpu_seconds(pid):
    """User plus system CPU time of a process so far (Linux /proc)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def measure(kind, args, node):
    """Run one node kind (one of KINDS) through the whole bench."""
    env = ros_environment()
    if kind.startswith('relay'):
        cmd = [sys.executable, str(HERE / 'relay_node.py'), str(args.depth)]
        proc = subprocess.Popen(
            cmd + (['--raw'] if kind == 'relay_raw' else []),
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True)
    elif kind == 'baseline':            # the guard of --baseline-tree
        proc = subprocess.Popen(
            [sys.executable, str(HERE / 'tree_node.py'), args.baseline_tree,
             '--ros-args', '-p', f'qos_depth:={args.depth}'],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True)
    else:
        proc = start_node(['-p', f'qos_depth:={args.depth}'], env=env)
    out = Path(tempfile.mkdtemp(prefix='fpm_bench_')) / f'{kind}.json'
    recv = subprocess.Popen([sys.executable, __file__, '--receive', str(out)],
                            env=env, stdout=subprocess.PIPE, text=True)
    pub = node.create_publisher(PoseStamped, 'pose_cmd', _qos(args.depth))
    try:
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                raise RuntimeError(f'{kind} did not match')
            time.sleep(0.05)
        assert recv.stdout.readline().strip() == 'ready'
        time.sleep(0.5)
        drive(pub, args.rate, 1.0)                          # warm-up
        cpu = _cpu_seconds(proc.pid)
        phases = [('main', args.rate) + drive(pub, args.rate,
                                              args.duration)]
        time.sleep(0.2)
        cpu = _cpu_seconds(proc.pid) - cpu
        for rate in args.rates:
            time.sleep(0.5)
            phases.append(('probe', rate) + drive(pub, rate, args.probe))
        time.sleep(1.0)
        for _ in range(20):
            pub.publish(write_pose_stamped(0, 1, END, POSES[0]))
            if recv.poll() is not None:
                break
            time.sleep(0.1)
        recv.wait(timeout=30)
        received = dict(json.loads(out.read_text()))
    finally:
        node.destroy_publisher(pub)
        if recv.poll() is None:
            recv.kill()
        stop_node(proc)
    result = _summary(phases[0][2], received)
    result['cpu_us_per_msg'] = 1e6 * cpu / len(phases[0][2])
    result['max_rate_hz'] = 0
    result['probes'] = {}
    for _, rate, stamps, achieved in phases[1:]:
        s = _summary(stamps, received)
        result['probes'][f'{rate:g}'] = dict(s, achieved_hz=achieved)
        if s['lost'] or achieved < 0.95 * rate:
            break
        result['max_rate_hz'] = rate
    return result


def main():
    """Run the bench; print a table or JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=60.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--probe', type=float, default=3.0,
                        help='seconds per rate when probing the maximum')
    parser.add_argument('--rates', type=float, nargs='+',
                        default=[2000, 3000, 5000, 7500, 10000])
    parser.add_argument('--depth', type=int, default=100,
                        help='keep-last depth of both nodes (qos_depth of '
                        'the guard)')
    parser.add_argument('--nodes', nargs='+', choices=KINDS,
                        default=KINDS[:3],
                        help='nodes to measure, in this order (relay: '
                        'typed messages, relay_raw: serialized bytes, '
                        'baseline: the guard of --baseline-tree)')
    parser.add_argument('--baseline-tree', metavar='TREE',
                        help='a checkout whose guard is the "baseline" node '
                        '(before/after figures in one sitting)')
    parser.add_argument('--json', action='store_true')
    parser.add_argument('--receive', metavar='FILE', help=argparse.SUPPRESS)
    args = parser.parse_args()
    ros_environment()
    if args.receive:
        return receive(args.receive)
    rclpy.init()
    node = Node('bench_publisher')
    try:
        res = {k: measure(k, args, node) for k in args.nodes}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if 'guard' in res:
        for base in ('relay', 'relay_raw', 'baseline'):
            r, g = res.get(base), res['guard']
            if r and r['median_us'] and g['median_us']:
                res[f'added_vs_{base}'] = {
                    'median_us': g['median_us'] - r['median_us'],
                    'p99_us': g['p99_us'] - r['p99_us'],
                    'ratio_median': g['median_us'] / r['median_us']}
    if args.json:
        print(json.dumps(res))
        return 0
    print(f'{args.rate:g} Hz for {args.duration:g} s, keep-last depth '
          f'{args.depth}')
    print(f'{"":10}{"median us":>10}{"p99 us":>10}{"lost":>7}{"sent":>8}'
          f'{"cpu us/msg":>11}{"max Hz":>8}')
    for k in args.nodes:
        v = res[k]
        print(f'{k:10}{v["median_us"] or 0:>10.0f}{v["p99_us"] or 0:>10.0f}'
              f'{v["lost"]:>7}{v["sent"]:>8}{v["cpu_us_per_msg"]:>11.1f}'
              f'{v["max_rate_hz"]:>8g}')
        for rate, p in v['probes'].items():
            print(f'  probe {rate:>6} Hz: achieved {p["achieved_hz"]:.0f} Hz,'
                  f' lost {p["lost"]} of {p["sent"]}, median '
                  f'{p["median_us"] or 0:.0f} us')
    for base in ('relay', 'relay_raw', 'baseline'):
        a = res.get(f'added_vs_{base}')
        if a:
            print(f'guard against {base}: {a["median_us"]:+.0f} us median, '
                  f'{a["p99_us"]:+.0f} us p99 (x{a["ratio_median"]:.2f} '
                  'median)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
