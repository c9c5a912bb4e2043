"""``fpm-guard``: check poses and segments, export the polynomial.

Every command takes ``--geometry FILE`` (default: the bundled demo hexapod)
and ``--json``.  Errors print one line ``fpm-guard: error: ...`` on stderr
and exit with status 2; there is never a traceback for bad input.
"""

import argparse
from collections import Counter
import csv
import io
import json
import math
import sys

from fpm_guard.core.guard import GuardConfig
import numpy as np

POSE_HELP = 'x y z qx qy qz qw (metres; quaternion in geometry_msgs order)'


class InputError(Exception):
    """Bad user input: printed as one line, exit status 2."""


def _float(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}')


def _protect_negative_numbers(argv):
    """Let values such as ``-1.2e-05`` through argparse as numbers."""
    out = []
    for token in argv:
        if token.startswith('-') and len(token) > 1:
            try:
                float(token)
            except ValueError:
                pass
            else:
                token = ' ' + token
        out.append(token)
    return out


def _json(obj):
    """One line of strict JSON; non-finite numbers become null."""
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v
    return json.dumps(clean(obj), allow_nan=False) + '\n'


def _pose(values):
    return np.array(values[:3]), np.array(values[3:])


def _read_poses(path):
    """Yield ``(line number, position, orientation)`` from JSON lines or CSV."""
    try:
        text = open(path, encoding='utf-8').read()
    except OSError as e:
        raise InputError(f'{path}: cannot read: {e.strerror or e}') from None
    lines = text.splitlines()
    first = next((ln.strip() for ln in lines if ln.strip()), '')
    if first.startswith('{'):
        for number, line in enumerate(lines, 1):
            if not line.strip() or line.lstrip().startswith('#'):
                continue
            try:
                obj = json.loads(line)
                pos = [float(v) for v in obj['position']]
                ori = [float(v) for v in obj['orientation']]
            except json.JSONDecodeError as e:
                raise InputError(f'{path}:{number}: invalid JSON: '
                                 f'{e.msg}') from None
            except (KeyError, TypeError, ValueError) as e:
                raise InputError(
                    f'{path}:{number}: expected {{"position": [x, y, z], '
                    f'"orientation": [qx, qy, qz, qw]}} ({e!r})') from None
            if len(pos) != 3 or len(ori) != 4:
                raise InputError(f'{path}:{number}: expected 3 position and '
                                 f'4 orientation values, got {len(pos)} and '
                                 f'{len(ori)}')
            yield number, np.array(pos), np.array(ori)
        return
    reader = csv.reader(io.StringIO(text))
    for number, row in enumerate(reader, 1):
        cells = [c.strip() for c in row]
        if not cells or not any(cells) or cells[0].startswith('#'):
            continue
        try:
            values = [float(c) for c in cells]
        except ValueError:
            if number == 1:          # a header line
                continue
            raise InputError(f'{path}:{number}: expected 7 numbers '
                             f'(x,y,z,qx,qy,qz,qw), got {row!r}') from None
        if len(values) != 7:
            raise InputError(f'{path}:{number}: expected 7 numbers '
                             f'(x,y,z,qx,qy,qz,qw), got {len(values)}')
        yield number, np.array(values[:3]), np.array(values[3:])


def _load(args):
    from fpm_guard.core import GeometryError
    from fpm_guard.core import Mechanism
    try:
        return Mechanism.from_file(args.geometry)
    except GeometryError as e:
        raise InputError(str(e)) from None


def _fmt(v):
    return f'{v: .6g}'


def _evaluate(mech, position, orientation, where):
    try:
        return mech.evaluate(position, orientation)
    except ValueError as e:
        raise InputError(f'{where}: {e}') from None


def cmd_check(args, out):
    """Evaluate one pose or a file of poses."""
    mech = _load(args)
    if args.pose is not None:
        items = [('--pose', *_pose(args.pose))]
    else:
        items = ((f'{args.poses}:{n}', p, q) for n, p, q in
                 _read_poses(args.poses))
    for where, position, orientation in items:
        result = _evaluate(mech, position, orientation, where).as_dict()
        if args.json:
            out.write(_json(result))
            continue
        out.write(f'pose {where}: position {result["position"]}, '
                  f'orientation {result["orientation"]}\n')
        for key in ('det_j', 'det_normalized', 'distance', 'polynomial'):
            out.write(f'  {key:<16}{_fmt(result[key])}\n')
        for key in ('gradient', 'rodrigues', 'leg_lengths'):
            out.write(f'  {key:<16}' + ' '.join(_fmt(v) for v in result[key])
                      + '\n')
        out.write(f'  {"type":<16}{result["mechanism_type"]}\n'
                  f'  {"rank":<16}{result["rank"]}\n'
                  f'  {"conditions":<16}'
                  f'{", ".join(result["conditions"]) or "none"}\n')
        if result['twist'] is not None:
            out.write(f'  {"twist":<16}'
                      + ' '.join(_fmt(v) for v in result['twist']) + '\n')
    return 0


def cmd_segment(args, out):
    """Exact check of the straight segment between two poses."""
    mech = _load(args)
    try:
        check = mech.segment(_pose(args.start), _pose(args.end))
    except ValueError as e:
        raise InputError(str(e)) from None
    result = check.as_dict()
    if args.json:
        out.write(_json(result))
        return 0
    out.write('crosses det J = 0: '
              + ('yes' if check.crosses else 'no') + '\n')
    if check.on_locus:
        out.write('  the whole segment lies on the locus\n')
    out.write('  crossings (s)   '
              + (' '.join(f'{s:.9f}' for s in check.crossings) or 'none')
              + '\n  min |det J_n|   ' + _fmt(check.min_abs_det_normalized)
              + '\n  N(s) coefficients (low to high):\n    '
              + ' '.join(_fmt(c) for c in check.coefficients) + '\n')
    return 0


def cmd_trajectory(args, out):
    """Check every pose of a trajectory and every segment between them.

    Exit status 1 when a segment crosses or touches the locus (or a pose is
    singular), 0 when the whole trajectory is clear, 2 for bad input.
    """
    mech = _load(args)
    poses = []
    for n, p, q in _read_poses(args.poses):
        e = _evaluate(mech, p, q, f'{args.poses}:{n}')
        poses.append((n, p, q, e))
    if not poses:
        raise InputError(f'{args.poses}: no poses')
    crossing = 0
    worst = min(abs(e.det_normalized) for *_, e in poses)
    if not args.json:
        out.write(f'{"segment":>8} {"lines":>13}  {"min |det J_n|":>14}'
                  '  crossings (s)\n')
    for k, (a, b) in enumerate(zip(poses, poses[1:])):
        check = mech.segment((a[1], a[2]), (b[1], b[2]))
        worst = min(worst, check.min_abs_det_normalized)
        crossing += check.crosses
        if args.json:
            row = dict(check.as_dict(), segment=k, lines=[a[0], b[0]])
            out.write(_json(row))
        else:
            out.write(f'{k:>8} {a[0]:>6}-{b[0]:<6}  '
                      f'{check.min_abs_det_normalized:>14.6g}  '
                      + (' '.join(f'{s:.6f}' for s in check.crossings)
                         or '-') + '\n')
    singular = sum(abs(e.det_normalized) == 0.0 or e.rank < 6
                   for *_, e in poses)
    summary = {'poses': len(poses), 'segments': len(poses) - 1,
               'crossing_segments': int(crossing),
               'singular_poses': int(singular),
               'min_abs_det_normalized': float(worst)}
    if args.json:
        out.write(_json({'summary': summary}))
    else:
        out.write(f'{len(poses)} poses, {len(poses) - 1} segments: '
                  f'{crossing} cross det J = 0, {singular} singular poses; '
                  f'min |det J_n| {worst:.6g}\n')
    return 1 if crossing or singular else 0


def cmd_locus(args, out):
    """Slice of the singularity locus at one orientation and height."""
    from fpm_guard.core.locus import slice_grid, slice_segments, svg
    mech = _load(args)
    try:
        axis, values = slice_grid(mech, args.orientation, args.z,
                                  args.extent, args.resolution)
    except ValueError as e:
        raise InputError(str(e)) from None
    segments = slice_segments(axis, values)
    if args.svg:
        title = (f'{mech.name}: det J = 0 at z = {args.z:g} m, q = '
                 + ' '.join(f'{v:g}' for v in args.orientation))
        try:
            with open(args.svg, 'w', encoding='utf-8') as f:
                f.write(svg(segments, args.extent, title, mech.base_points))
        except OSError as e:
            raise InputError(f'{args.svg}: cannot write: '
                             f'{e.strerror or e}') from None
    result = {'z': args.z, 'orientation': list(args.orientation),
              'extent': args.extent, 'resolution': args.resolution,
              'count': int(len(segments)), 'segments': segments.tolist()}
    if args.json:
        out.write(_json(result))
    else:
        out.write(f'{len(segments)} segments of det J = 0 in the slice '
                  f'z = {args.z:g} m, |x|, |y| <= {args.extent:g} m'
                  + (f'; drawn in {args.svg}' if args.svg else '') + '\n')
    return 0


def _read_bag(path, topic):
    """Yield ``(time_ns, frame_id, position, orientation)`` from a ROS bag.

    Reads rosbag2 (sqlite3 or mcap) and rosbag1 files with the ``rosbags``
    library; ``topic`` carries ``geometry_msgs/msg/PoseStamped`` or
    ``geometry_msgs/msg/Pose``.
    """
    from pathlib import Path

    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import get_typestore, Stores
    except ImportError:
        raise InputError('reading bags needs the rosbags package (pip '
                         'install rosbags)') from None
    types = ('geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/Pose')
    try:
        with AnyReader([Path(path)], default_typestore=get_typestore(
                Stores.ROS2_JAZZY)) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                have = ', '.join(f'{c.topic} ({c.msgtype})'
                                 for c in reader.connections) or 'none'
                raise InputError(f'{path}: no topic {topic} (topics: '
                                 f'{have})')
            bad = [c.msgtype for c in conns if c.msgtype not in types]
            if bad:
                raise InputError(f'{path}: {topic} is {bad[0]}, expected '
                                 + ' or '.join(types))
            for conn, stamp, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                frame = None                   # a bare Pose has no frame
                if conn.msgtype == types[0]:
                    frame, msg = msg.header.frame_id, msg.pose
                p, o = msg.position, msg.orientation
                yield stamp, frame, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - any reader error: one line
        raise InputError(f'{path}: cannot read the bag: {e}') from None


def cmd_bag(args, out):
    """Replay a recorded pose stream through the guard's decision logic.

    Exit status 1 when the guard would have rejected a command, 0 when it
    would have accepted them all, 2 for bad input.
    """
    from fpm_guard.core.guard import Guard
    mech = _load(args)
    try:
        config = GuardConfig(
            metric=args.metric, reject_band=args.reject_band,
            warn_band=args.warn_band, leave_factor=args.leave_factor,
            check_segment=not args.no_segment, allow_escape=not args.no_escape,
            expected_frame_id=args.expected_frame_id).validated()
    except ValueError as e:
        raise InputError(str(e)) from None
    guard = Guard(mech, config)
    counts = Counter()
    worst = math.inf
    for k, (stamp, frame, p, q) in enumerate(_read_bag(args.bag,
                                                       args.topic)):
        v = guard.assess(p, q, frame)
        if v.accepted:
            guard.commit(v)
        counts[v.verdict] += 1
        if v.metric < worst:
            worst = v.metric
        if args.json:
            out.write(_json({'index': k, 'time_ns': int(stamp),
                             'verdict': v.verdict, 'metric': v.metric,
                             'reason': v.reason, 'crossing_s': v.crossing_s}))
        elif not v.verdict == 'pass' or args.verbose:
            out.write(f'{k:>7} {stamp:>20} {v.verdict:<16} '
                      f'{v.metric:>12.6g}  {v.reason}\n')
    total = sum(counts.values())
    rejected = sum(n for name, n in counts.items()
                   if name.startswith('reject'))
    summary = {'messages': total, 'counts': dict(counts),
               'rejected': rejected, 'min_metric': worst,
               'metric': config.metric}
    if args.json:
        out.write(_json({'summary': summary}))
    else:
        out.write(f'{total} messages on {args.topic}: '
                  + ', '.join(f'{name} {n}' for name, n in
                              sorted(counts.items()))
                  + f'; smallest {config.metric} {worst:.6g}\n')
    return 1 if rejected else 0


def cmd_polynomial(args, out):
    """Export the singularity polynomial's terms."""
    mech = _load(args)
    terms = mech.polynomial.terms(args.tolerance)
    result = {'variables': ['t1', 't2', 't3', 'x1', 'x2', 'x3'],
              'terms': [{'exponents': [int(e) for e in exps],
                         'coefficient': float(c)} for exps, c in terms],
              'degrees': {'position': 3, 'rodrigues': 6, 'total': 9},
              'count': len(terms)}
    if args.json:
        out.write(_json(result))
        return 0
    out.write(f'# N(t, x) = (1 + x.x)^3 det J for {mech.name}: '
              f'{len(terms)} terms\n# t1 t2 t3 x1 x2 x3  coefficient\n')
    for exps, c in terms:
        out.write(' '.join(f'{int(e):2d}' for e in exps) + f'  {c:.17g}\n')
    return 0


def cmd_info(args, out):
    """Summary of the geometry."""
    mech = _load(args)
    info = mech.info()
    if args.json:
        out.write(_json(info))
        return 0
    out.write(f'name                   {info["name"]}\n'
              f'mechanism type         {info["mechanism_type"]}\n'
              f'characteristic length  {info["characteristic_length"]:g} m\n'
              f'home position          {info["home"]["position"]}\n'
              f'home orientation       {info["home"]["orientation"]}\n'
              f'polynomial terms       {info["polynomial_terms"]}\n')
    return 0


def build_parser():
    """Build the argument parser (exposed for documentation and tests)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument('--geometry', metavar='FILE', default=None,
                        help='geometry YAML (default: bundled demo hexapod)')
    common.add_argument('--json', action='store_true',
                        help='print JSON only on stdout')
    parser = argparse.ArgumentParser(
        prog='fpm-guard', description='Singularity checks for Gough-Stewart '
        'platforms and their m-n variants.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    p = sub.add_parser('check', parents=[common], help='evaluate poses')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--pose', nargs=7, type=_float, metavar='V', help=POSE_HELP)
    g.add_argument('--poses', metavar='FILE', help='JSON lines or CSV of '
                   'poses')
    p.set_defaults(func=cmd_check)
    p = sub.add_parser('segment', parents=[common],
                       help='exact check of a straight segment')
    p.add_argument('--from', dest='start', nargs=7, type=_float, required=True,
                   metavar='V', help=POSE_HELP)
    p.add_argument('--to', dest='end', nargs=7, type=_float, required=True,
                   metavar='V', help=POSE_HELP)
    p.set_defaults(func=cmd_segment)
    p = sub.add_parser('trajectory', parents=[common],
                       help='check a trajectory, segments included')
    p.add_argument('--poses', metavar='FILE', required=True,
                   help='JSON lines or CSV of poses, in order')
    p.set_defaults(func=cmd_trajectory)
    p = sub.add_parser('locus', parents=[common],
                       help='slice of the singularity locus (SVG, JSON)')
    p.add_argument('--orientation', nargs=4, type=_float,
                   default=[0.0, 0.0, 0.0, 1.0], metavar='Q',
                   help='qx qy qz qw of the slice (default: identity)')
    p.add_argument('--z', type=_float, default=0.3,
                   help='height of the slice, metres (default 0.3)')
    p.add_argument('--extent', type=_float, default=0.3,
                   help='half-width of the square slice, metres')
    p.add_argument('--resolution', type=int, default=201,
                   help='grid points per side (default 201)')
    p.add_argument('--svg', metavar='FILE', help='write a drawing')
    p.set_defaults(func=cmd_locus)
    p = sub.add_parser('bag', parents=[common],
                       help='replay a recorded pose stream through the guard')
    p.add_argument('bag', help='rosbag2 folder (sqlite3 or mcap) or file')
    p.add_argument('--topic', default='/pose_cmd',
                   help='PoseStamped or Pose topic (default /pose_cmd)')
    defaults = GuardConfig()
    p.add_argument('--metric', default=defaults.metric,
                   help='det_normalized, det_raw or distance')
    p.add_argument('--reject-band', type=_float, default=defaults.reject_band)
    p.add_argument('--warn-band', type=_float, default=defaults.warn_band)
    p.add_argument('--leave-factor', type=_float,
                   default=defaults.leave_factor)
    p.add_argument('--no-segment', action='store_true',
                   help='skip the exact segment check between commands')
    p.add_argument('--no-escape', action='store_true',
                   help='never accept escapes from the reject band')
    p.add_argument('--expected-frame-id', default='')
    p.add_argument('--verbose', action='store_true',
                   help='list passes too (text output)')
    p.set_defaults(func=cmd_bag)
    p = sub.add_parser('polynomial', parents=[common],
                       help='export the singularity polynomial')
    p.add_argument('--tolerance', type=_float, default=1e-12,
                   help='drop terms below this fraction of the largest '
                   'coefficient (default 1e-12: round-off)')
    p.set_defaults(func=cmd_polynomial)
    p = sub.add_parser('info', parents=[common], help='geometry summary')
    p.set_defaults(func=cmd_info)
    return parser


def main(argv=None, out=None):
    """Entry point; returns the exit status."""
    out = sys.stdout if out is None else out
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(_protect_negative_numbers(argv))
    try:
        return args.func(args, out)
    except InputError as e:
        sys.stderr.write(f'fpm-guard: error: {e}\n')
        return 2
    except BrokenPipeError:
        return 0


if __name__ == '__main__':
    sys.exit(main())
