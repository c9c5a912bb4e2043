"""Latency and loss of the guard node against a relay baseline, one run.

Usage: ``python bench/node.py [--duration 60] [--rate 1000] [--json]``.

Both nodes run in their own process with the same QoS (reliable, keep
last ``--depth``, default 100 as the guard); one client process publishes
``pose_cmd`` at a fixed rate and times each ``pose_safe`` reply
(``time.perf_counter`` at publish and in the subscription callback, matched
by the stamp).  The commands are generic
poses near home, all accepted, so the guard runs its full path (evaluation
and the exact segment check).  Then each node is driven at increasing rates
for a few seconds to find the highest one it sustains with no loss.
"""

import argparse
import json
from pathlib import Path
import statistics
import sys
import time

from fpm_guard.client import GuardClient
from fpm_guard.client import ros_environment
from fpm_guard.client import start_node
from fpm_guard.client import stop_node
import rclpy

HERE = Path(__file__).resolve().parent


def _poses(n):
    out = []
    for i in range(n):
        a = 0.02 * ((i % 200) / 200.0 - 0.5)
        out.append(((0.01 * a, 0.0, 0.3 + a), (0.0, 0.0, a, 1.0)))
    return out


def drive(client, rate, duration):
    """Publish at ``rate`` for ``duration`` s; latencies (s) and loss."""
    client.clear()
    n = int(rate * duration)
    poses = _poses(min(n, 2000))
    sent = {}
    period = 1.0 / rate
    start = time.perf_counter()
    for i in range(n):
        wait = start + i * period - time.perf_counter()
        if wait > 0:
            time.sleep(wait)         # no busy wait: the nodes need the cores
        p, q = poses[i % len(poses)]
        sent[i + 1] = time.perf_counter()
        client.send(p, q, stamp_ns=i + 1)
    deadline = time.perf_counter() + 2.0
    while time.perf_counter() < deadline:
        with client.lock:
            if len(client.safe) >= n:
                break
        time.sleep(0.01)
    with client.lock:
        got = list(client.safe)
    lat = [t - sent[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec]
           for t, m in got]
    achieved = n / (time.perf_counter() - start)
    return lat, n - len(got), achieved


def _summary(lat, lost, sent):
    lat = sorted(lat)
    if not lat:
        return {'median_us': None, 'p99_us': None, 'lost': lost,
                'sent': sent}
    return {'median_us': statistics.median(lat) * 1e6,
            'p99_us': lat[min(len(lat) - 1, int(0.99 * len(lat)))] * 1e6,
            'lost': lost, 'sent': sent}


def measure(kind, args):
    """Run one node kind ('relay' or 'guard') through the whole bench."""
    env = ros_environment()
    if kind == 'relay':
        import subprocess
        proc = subprocess.Popen([sys.executable, str(HERE / 'relay_node.py'),
                                 str(args.depth)],
                                env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        client = GuardClient(node_name='relay', watch_status=False)
    else:
        proc = start_node(['-p', f'qos_depth:={args.depth}'], env=env)
        client = GuardClient(watch_status=False)
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (
                client.pub.get_subscription_count()
                and client.safe_sub.get_publisher_count()):
            time.sleep(0.05)
        time.sleep(0.5)
        drive(client, args.rate, 1.0)                       # warm-up
        lat, lost, _ = drive(client, args.rate, args.duration)
        result = _summary(lat, lost, int(args.rate * args.duration))
        result['max_rate_hz'] = 0
        for rate in args.rates:
            lat, lost, achieved = drive(client, rate, args.probe)
            if lost or achieved < 0.95 * rate:
                break
            result['max_rate_hz'] = rate
        return result
    finally:
        client.close()
        stop_node(proc)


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
    args = parser.parse_args()
    ros_environment()
    rclpy.init()
    try:
        res = {k: measure(k, args) for k in ('relay', 'guard')}
    finally:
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
    if 'added_median_us' in res:
        print(f'guard adds {res["added_median_us"]:.0f} us median, '
              f'{res["added_p99_us"]:.0f} us p99 '
              f'(x{res["ratio_median"]:.2f} median)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
