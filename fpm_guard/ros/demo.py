"""``python -m fpm_guard.ros.demo``: the guard live on the demo hexapod.

Starts the guard node in its own process, then streams a trajectory that
twists the platform about the vertical axis from 0 into the Fichter
singularity at 90 degrees and back out, plus one malformed command, and
prints each verdict as it comes back.  A second phase sets ``on_reject:
clamp`` and commands a pose that drives leg 6 past its stroke (the demo
geometry's limits): the guard forwards the farthest admissible pose of
the step instead, and the fraction of the step that went out is printed.
Then a summary.
"""

from collections import Counter
import math
import sys
import time

from fpm_guard.ros.client import GuardClient
from fpm_guard.ros.client import ros_environment
from fpm_guard.ros.client import start_node
from fpm_guard.ros.client import status_values
from fpm_guard.ros.client import stop_node
from fpm_guard.ros.client import z_twist
import rclpy


def trajectory():
    """(label, position, orientation) of the demo sweep."""
    out = []
    angles = list(range(0, 100, 5)) + list(range(95, -1, -5))
    for a in angles:
        p, q = z_twist(a)
        out.append((f'twist {a:3d} deg', p, q))
        if a == 60 and len(out) < 20:
            out.append(('NaN position', (math.nan, 0.0, 0.3), q))
    return out


#: Phase 2: from home, a pose inside the position box whose leg 6 is past
#: the demo's 0.50 m stroke (0.503 m).
PAST_STROKE = ('leg 6 > stroke', (0.09, 0.09, 0.41), (0.0, 0.0, 0.0, 1.0))
HOME = ('home', (0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))


def _row(k, label, v):
    det_n = abs(float(v.get('det_normalized', 'nan')))
    dist = float(v.get('distance', 'nan'))
    note = v.get('reason', '')
    if 'executable_fraction' in v:
        note = f'fraction {float(v["executable_fraction"]):.3f}; {note}'
    return (f'{k:>3}  {label:<16}{v["verdict"]:<17}{det_n:>11.4g}'
            f'{dist:>12.4g}  {note}')


def main(rate_hz=20.0):
    """Run the demo; returns the exit code."""
    env = ros_environment()
    proc = start_node(env=env)
    rclpy.init()
    client = GuardClient()
    code = 0
    try:
        client.wait_matched(proc=proc)
        poses = trajectory()
        print(f'{"#":>3}  {"command":<16}{"verdict":<17}{"|det J_n|":>11}'
              f'{"distance m":>12}  note')
        seen = 0
        for i, (label, p, q) in enumerate(poses):
            client.send(p, q)
            statuses = client.wait_status(i + 1, timeout=5.0)
            for k in range(seen, len(statuses)):
                print(_row(k + 1, poses[k][0],
                           status_values(statuses[k])))
            seen = len(statuses)
            time.sleep(1.0 / rate_hz)
        print('\nphase 2: on_reject clamp; a command past a leg stroke')
        result = client.set_parameters(on_reject='clamp')
        if result != [(True, '')]:
            raise RuntimeError(f'cannot set on_reject: {result}')
        for label, p, q in (HOME, PAST_STROKE):
            poses.append((label, p, q))
            client.send(p, q)
            statuses = client.wait_status(len(poses), timeout=5.0)
            for k in range(seen, len(statuses)):
                print(_row(k + 1, poses[k][0],
                           status_values(statuses[k])))
            seen = len(statuses)
        safe = client.drain_safe()
        if safe:
            p = safe[-1].pose.position
            print(f'     pose_safe: ({p.x:.4f}, {p.y:.4f}, {p.z:.4f}) '
                  f'instead of {PAST_STROKE[1]}')
        statuses = client.wait_status(len(poses))
        counts = Counter(status_values(s)['verdict'] for s in statuses)
        print(f'\nsummary: {len(poses)} commands, {len(statuses)} verdicts, '
              f'{len(safe)} republished on pose_safe; '
              + ', '.join(f'{k} {n}' for k, n in sorted(counts.items())))
        if len(statuses) != len(poses):
            code = 1
    except RuntimeError as e:
        print(f'fpm_guard demo: error: {e}', file=sys.stderr)
        code = 1
    finally:
        client.close()
        rclpy.try_shutdown()
        rc, _, err = stop_node(proc)
        if rc != 0:
            print(f'guard node exited with {rc}: {err.strip()[-500:]}',
                  file=sys.stderr)
            code = code or rc
    return code


if __name__ == '__main__':
    sys.exit(main())
