"""Benchmark of the designer tools at batch speed (issue 8).

One run, everything on the same machine in the same sitting:

* baseline: ``numpy.loadtxt`` of the pose CSV plus a batched
  ``np.linalg.det`` of the same poses' Jacobians (built with numpy);
* ``fpm-guard trajectory --poses`` (summary output) on that CSV;
* ``fpm-guard check --poses --json`` (all fields) on that CSV;
* ``fpm-guard bag`` on an MCAP recording of the same poses as
  ``PoseStamped`` messages.

Each command runs in a fresh process (wall and CPU time of ``main``,
output to /dev/null; peak RSS of that process: ``VmHWM``).  The baseline
is timed twice, by the wall clock and by CPU time; CPU time is what to
compare on a loaded machine (the load average is printed before and
after).  Usage::

    .venv/bin/python bench/cli.py [--n 1000000] [--dir /tmp/fpm_bench]
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import time

import numpy as np

_RUN = r"""
import json, os, sys, time
from fpm_guard.cli import main
argv = json.loads(sys.argv[1])
out = open(os.devnull, 'w')
start = time.perf_counter()
cpu = time.process_time()
code = main(argv, out)
cpu = time.process_time() - cpu
wall = time.perf_counter() - start
rss = 0.0
for line in open('/proc/self/status'):      # VmHWM: reset by exec
    if line.startswith('VmHWM:'):
        rss = int(line.split()[1]) / 1024.0
print(json.dumps({'code': code, 'wall': wall, 'cpu': cpu, 'rss_mb': rss}))
"""


def smooth_poses(n):
    """Return a smooth trajectory: slow sweeps of position and orientation."""
    s = np.linspace(0.0, 40.0 * np.pi, n)
    t = np.c_[0.02 * np.sin(s), 0.02 * np.cos(0.7 * s),
              0.3 + 0.02 * np.sin(0.3 * s)]
    angle = np.radians(30.0) * np.sin(0.2 * s)
    axis = np.c_[0.2 * np.sin(0.1 * s), 0.2 * np.cos(0.1 * s), np.ones(n)]
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    q = np.c_[axis * np.sin(angle / 2)[:, None], np.cos(angle / 2)]
    return t, q


def write_csv(path, t, q):
    with open(path, 'w') as f:
        f.write('x,y,z,qx,qy,qz,qw\n')
        rows = np.c_[t, q]
        for lo in range(0, len(rows), 100000):
            f.write(''.join(','.join(map(repr, r)) + '\n'
                            for r in rows[lo:lo + 100000].tolist()))


def write_bag(path, t, q):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    stamped = store.types['geometry_msgs/msg/PoseStamped']
    header = store.types['std_msgs/msg/Header']
    stamp = store.types['builtin_interfaces/msg/Time']
    pose = store.types['geometry_msgs/msg/Pose']
    point = store.types['geometry_msgs/msg/Point']
    quat = store.types['geometry_msgs/msg/Quaternion']
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/pose_cmd', 'geometry_msgs/msg/PoseStamped',
                                typestore=store)
        for k, (a, b) in enumerate(zip(t.tolist(), q.tolist())):
            ns = 1000000 * k
            msg = stamped(header(stamp(ns // 10**9, ns % 10**9), 'base'),
                          pose(point(*a), quat(*b)))
            w.write(conn, ns, store.serialize_cdr(msg, stamped.__msgtype__))


def baseline(path, mech, clock=time.perf_counter):
    """Time loadtxt of the CSV and a batched det J of the same poses."""
    start = clock()
    v = np.loadtxt(path, delimiter=',', skiprows=1)
    load = clock() - start
    start = clock()
    t, q = v[:, :3], v[:, 3:] / np.linalg.norm(v[:, 3:], axis=1)[:, None]
    x, y, z, w = q.T
    r = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w),
                  2 * (x * z + y * w), 2 * (x * y + z * w),
                  1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                  2 * (x * z - y * w), 2 * (y * z + x * w),
                  1 - 2 * (x * x + y * y)], axis=1).reshape(-1, 3, 3)
    p = t[:, None, :] + np.matmul(r, mech.platform_points.T).transpose(
        0, 2, 1)
    u = p - mech.base_points
    j = np.concatenate([u, np.cross(p - t[:, None, :], u)], axis=2)
    build = clock() - start
    start = clock()
    np.linalg.det(j)
    return load, build, clock() - start


def run(argv):
    env = dict(os.environ)
    env['PYTHONPATH'] = str(Path(__file__).resolve().parents[1])
    proc = subprocess.run([sys.executable, '-c', _RUN, json.dumps(argv)],
                          capture_output=True, text=True, env=env)
    if proc.returncode:
        raise SystemExit(proc.stderr)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--n', type=int, default=1_000_000)
    parser.add_argument('--dir', default='/tmp/fpm_bench')
    parser.add_argument('--no-bag', action='store_true')
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from fpm_guard.core import Mechanism
    folder = Path(args.dir)
    folder.mkdir(parents=True, exist_ok=True)
    csv = folder / f'smooth_{args.n}.csv'
    bag = folder / f'smooth_{args.n}_bag'
    t, q = smooth_poses(args.n)
    if not csv.exists():
        write_csv(csv, t, q)
    if not args.no_bag and not bag.exists():
        write_bag(bag, t, q)
    mech = Mechanism.from_file()
    print(f'{args.n:,} smooth poses, {csv.stat().st_size / 1e6:.0f} MB CSV; '
          f'load average {_load()}; OPENBLAS_NUM_THREADS='
          f'{os.environ.get("OPENBLAS_NUM_THREADS", "(unset)")}')
    load, build, det = baseline(csv, mech)
    base = load + det
    cload, cbuild, cdet = baseline(csv, mech, time.process_time)
    cbase = cload + cdet
    print(f'baseline: loadtxt {load:.2f} s + batched det J {det:.2f} s = '
          f'{base:.2f} s (building the Jacobians: {build:.2f} s more); '
          f'CPU {cload:.2f} + {cdet:.2f} = {cbase:.2f} s')
    rows = [('trajectory', ['trajectory', '--poses', str(csv), '--quiet']),
            ('check --json', ['check', '--poses', str(csv), '--json',
                              '--quiet'])]
    if not args.no_bag:
        rows.append(('bag (mcap)', ['bag', str(bag), '--quiet']))
    for name, argv in rows:
        r = run(argv)
        rate = args.n / r['wall']
        print(f'{name:<14} {r["wall"]:7.2f} s  {r["wall"] / base:5.2f}x '
              f'baseline  {rate:>10,.0f} /s  CPU {r["cpu"]:6.2f} s '
              f'{r["cpu"] / cbase:5.2f}x  peak RSS {r["rss_mb"]:.0f} MB'
              f'  (exit {r["code"]})')
    print(f'load average {_load()}')


def _load():
    """Return the 1, 5 and 15 minute load averages, as text."""
    try:
        return ' '.join(f'{v:.2f}' for v in os.getloadavg())
    except OSError:
        return '?'


if __name__ == '__main__':
    main()
