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
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

from fpm_guard.client import pose_msg
from fpm_guard.client import ros_environment
from fpm_guard.client import start_node
from fpm_guard.client import stop_node
from geometry_msgs.msg import PoseStamped
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

HERE = Path(__file__).resolve().parent
END = 'end-of-bench'


def _qos(depth):
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE)


def receive(out_path):
    """Receiver process: record (stamp, receipt) until the end marker."""
    rclpy.init()
    node = Node('bench_receiver')
    got = []
    done = []

    def callback(msg):
        now = time.monotonic_ns()
        if msg.header.frame_id == END:
            done.append(True)
            return
        got.append((msg.header.stamp.sec * 1_000_000_000
                    + msg.header.stamp.nanosec, now))
    sub = node.create_subscription(PoseStamped, 'pose_safe', callback,
                                   _qos(10000))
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
    out = []
    for i in range(n):
        a = 0.02 * ((i % 200) / 200.0 - 0.5)
        out.append(((0.01 * a, 0.0, 0.3 + a), (0.0, 0.0, a, 1.0)))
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
        p, q = POSES[i % len(POSES)]
        stamp = time.monotonic_ns()
        pub.publish(pose_msg(p, q, 'base', stamp))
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


def measure(kind, args, node):
    """Run one node kind ('relay' or 'guard') through the whole bench."""
    env = ros_environment()
    if kind == 'relay':
        proc = subprocess.Popen(
            [sys.executable, str(HERE / 'relay_node.py'), str(args.depth)],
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
        phases = [('main', args.rate) + drive(pub, args.rate,
                                              args.duration)]
        for rate in args.rates:
            time.sleep(0.5)
            phases.append(('probe', rate) + drive(pub, rate, args.probe))
        time.sleep(1.0)
        for _ in range(20):
            pub.publish(pose_msg(*POSES[0], END, 1))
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
    parser.add_argument('--json', action='store_true')
    parser.add_argument('--receive', metavar='FILE', help=argparse.SUPPRESS)
    args = parser.parse_args()
    ros_environment()
    if args.receive:
        return receive(args.receive)
    rclpy.init()
    node = Node('bench_publisher')
    try:
        res = {k: measure(k, args, node) for k in ('relay', 'guard')}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    r, g = res['relay'], res['guard']
    if r['median_us'] and g['median_us']:
        res['added_median_us'] = g['median_us'] - r['median_us']
        res['added_p99_us'] = g['p99_us'] - r['p99_us']
        res['ratio_median'] = g['median_us'] / r['median_us']
    if args.json:
        print(json.dumps(res))
        return 0
    print(f'{args.rate:g} Hz for {args.duration:g} s, keep-last depth '
          f'{args.depth}')
    print(f'{"":8}{"median us":>12}{"p99 us":>12}{"lost":>8}{"sent":>8}'
          f'{"max Hz":>10}')
    for k in ('relay', 'guard'):
        v = res[k]
        print(f'{k:8}{v["median_us"] or 0:>12.0f}{v["p99_us"] or 0:>12.0f}'
              f'{v["lost"]:>8}{v["sent"]:>8}{v["max_rate_hz"]:>10g}')
        for rate, p in v['probes'].items():
            print(f'  probe {rate:>6} Hz: achieved {p["achieved_hz"]:.0f} Hz,'
                  f' lost {p["lost"]} of {p["sent"]}, median '
                  f'{p["median_us"] or 0:.0f} us')
    if 'added_median_us' in res:
        print(f'guard adds {res["added_median_us"]:.0f} us median, '
              f'{res["added_p99_us"]:.0f} us p99 '
              f'(x{res["ratio_median"]:.2f} median)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
