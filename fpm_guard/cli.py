"""``fpm-guard``: check poses and segments, export the polynomial.

Every command takes ``--geometry FILE`` (default: the bundled demo hexapod)
and ``--json``.  Errors print one line ``fpm-guard: error: ...`` on stderr
and exit with status 2; there is never a traceback, whatever the input
(:func:`main` turns anything unforeseen into one line naming its type).
What a user can ask for is bounded (:data:`LIMITS`, shown by ``--help``).
"""

import argparse
from collections import Counter
import csv
import json
import math
import os
import sys

from fpm_guard.core.guard import GuardConfig
from fpm_guard.core.guard import METRICS
from fpm_guard.core.guard import MODES
from fpm_guard.core.guard import ON_REJECT
from fpm_guard.core.locus import RESOLUTION_LIMIT
from fpm_guard.core.mechanism import GEOMETRY_FILE_LIMIT
import numpy as np

POSE_HELP = 'x y z qx qy qz qw (metres; quaternion in geometry_msgs order)'

#: Longest line of a pose file, bytes (newline included); files are read
#: line by line, so ``check`` holds one pose at a time.
POSE_LINE_LIMIT = 1 << 16

#: Deepest nesting of brackets in a JSON line (a pose nests 2 deep).
JSON_DEPTH_LIMIT = 16

#: Most poses ``trajectory`` holds (about 2 kB each).
TRAJECTORY_LIMIT = 100_000

LIMITS = f"""limits:
  geometry files   UTF-8 YAML, at most {GEOMETRY_FILE_LIMIT:,} bytes;
                   |coordinate| <= 1e6 m, joint centres spread over at
                   least 1e-6 m, characteristic_length 1e-6 to 1e6 times
                   the mechanism's size
  pose files       UTF-8 JSON lines or CSV, read line by line; lines at
                   most {POSE_LINE_LIMIT:,} bytes, JSON nested at most \
{JSON_DEPTH_LIMIT} deep;
                   trajectory holds at most {TRAJECTORY_LIMIT:,} poses
  positions        within 1e6 mechanism sizes of the base (the core's
                   range)
  locus            --resolution 2 to {RESOLUTION_LIMIT}, |--z| and --extent \
at most 1e6 m"""


class InputError(Exception):
    """Bad user input: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (exit status 2)."""

    def error(self, message):
        raise InputError(f'{self.prog}: {message} (see {self.prog} --help)')


def _float(text):
    text = text.strip()          # see _protect_negative_numbers
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected a number, got {_brief(text)}') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(
            f'expected a finite number, got {_brief(text)}')
    return value


def _brief(text, limit=40):
    """``repr(text)``, cut to ``limit`` characters (for messages)."""
    text = str(text)
    return repr(text) if len(text) <= limit else repr(text[:limit]) + '...'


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
    return tuple(values[:3]), tuple(values[3:])


def _json_depth(text):
    """Deepest nesting of ``[`` and ``{`` outside strings in a JSON text."""
    depth = deepest = 0
    in_string = escaped = False
    for c in text:
        if in_string:
            if escaped:
                escaped = False
            elif c == '\\':
                escaped = True
            elif c == '"':
                in_string = False
        elif c == '"':
            in_string = True
        elif c in '[{':
            depth += 1
            deepest = max(deepest, depth)
        elif c in ']}':
            depth -= 1
    return deepest


def _json_numbers(value, size, name):
    """``size`` JSON numbers as floats (not booleans, not strings)."""
    if not isinstance(value, list) or len(value) != size or any(
            isinstance(v, bool) or not isinstance(v, (int, float))
            for v in value):
        raise ValueError(f'{name}: expected a list of {size} numbers')
    try:
        return tuple(map(float, value))
    except OverflowError:
        raise ValueError(f'{name}: number too large for a float') from None


def _pose_from_json(text, where):
    """``(position, orientation)`` from one JSON line."""
    if (text.count('[') + text.count('{') > JSON_DEPTH_LIMIT
            and _json_depth(text) > JSON_DEPTH_LIMIT):
        raise InputError(f'{where}: JSON nested deeper than '
                         f'{JSON_DEPTH_LIMIT} levels')
    try:
        obj = json.loads(text)
    except RecursionError:
        raise InputError(f'{where}: JSON nested too deeply') from None
    except ValueError as e:          # JSONDecodeError, over 4300 digits
        raise InputError(f'{where}: invalid JSON: '
                         f'{getattr(e, "msg", None) or e}') from None
    try:
        if not isinstance(obj, dict):
            raise ValueError(f'a JSON {type(obj).__name__}')
        return (_json_numbers(obj.get('position'), 3, 'position'),
                _json_numbers(obj.get('orientation'), 4, 'orientation'))
    except ValueError as e:
        raise InputError(f'{where}: expected {{"position": [x, y, z], '
                         f'"orientation": [qx, qy, qz, qw]}}, got {e}') \
            from None


def _pose_from_csv(text, where, header_allowed):
    """``(position, orientation)`` from one CSV line, or None: a header."""
    try:
        row = next(csv.reader([text]))
    except csv.Error as e:
        raise InputError(f'{where}: invalid CSV: {e}') from None
    cells = [c.strip() for c in row]
    if not any(cells):
        return None
    values = []
    for c in cells:
        try:
            values.append(float(c))
        except ValueError:
            values.append(None)
    if None in values:
        if header_allowed and all(v is None for v in values):
            return None                  # a header line
        raise InputError(f'{where}: expected 7 numbers (x,y,z,qx,qy,qz,qw), '
                         f'got {_brief(text, 80)}')
    if len(values) != 7:
        raise InputError(f'{where}: expected 7 numbers (x,y,z,qx,qy,qz,qw), '
                         f'got {len(values)}')
    return _pose(values)


def _read_poses(path):
    """Yield ``(line number, position, orientation)`` from JSON lines or CSV.

    The format is that of the first line that is neither blank nor a
    ``#`` comment: JSON when it starts with ``{``.  A CSV file may start
    with a header line (no numbers in it).  Read line by line, each at
    most :data:`POSE_LINE_LIMIT` bytes of UTF-8.
    """
    try:
        f = open(path, 'rb')
    except OSError as e:
        raise InputError(f'{path}: cannot read: {e.strerror or e}') from None
    except ValueError as e:              # e.g. a NUL in the name
        raise InputError(f'{_brief(path)}: cannot read: {e}') from None
    with f:
        fmt = None
        number = 0
        while True:
            try:
                raw = f.readline(POSE_LINE_LIMIT + 1)
            except OSError as e:
                raise InputError(f'{path}: cannot read: '
                                 f'{e.strerror or e}') from None
            if not raw:
                return
            number += 1
            where = f'{path}:{number}'
            if len(raw) > POSE_LINE_LIMIT:
                raise InputError(f'{where}: line longer than '
                                 f'{POSE_LINE_LIMIT} bytes')
            try:
                text = raw.decode('utf-8-sig' if number == 1 else 'utf-8')
            except UnicodeDecodeError as e:
                raise InputError(f'{where}: not UTF-8 text (byte '
                                 f'0x{raw[e.start]:02x} at column '
                                 f'{e.start + 1})') from None
            text = text.strip()
            if not text or text.startswith('#'):
                continue
            if fmt is None:
                fmt = 'json' if text.startswith('{') else 'csv'
                first = True
            if fmt == 'json':
                pose = _pose_from_json(text, where)
            else:
                pose = _pose_from_csv(text, where, first)
            first = False
            if pose is not None:
                yield number, *pose


def _load(args):
    from fpm_guard.core import GeometryError
    from fpm_guard.core import Mechanism
    try:
        return Mechanism.from_file(args.geometry)
    except GeometryError as e:
        raise InputError(str(e)) from None
    except (ValueError, ArithmeticError) as e:
        raise InputError(f'{args.geometry or "the bundled geometry"}: cannot '
                         f'use this geometry ({type(e).__name__}: {e})') \
            from None


def _fmt(v):
    return f'{v: .6g}'


def _evaluate(mech, position, orientation, where, fields=False):
    """Evaluate one pose; bad poses become one line naming ``where``.

    With ``fields``, returns the :meth:`PoseEvaluation.as_dict` fields
    (computed here, so that their errors name the pose too).
    """
    try:
        e = mech.evaluate(position, orientation)
        return e.as_dict() if fields else e
    except (ValueError, ArithmeticError) as e:
        raise InputError(f'{where}: {e}') from None


def cmd_check(args, out):
    """Evaluate one pose or a file of poses."""
    mech = _load(args)
    if args.pose is not None:
        items = [('--pose', *_pose(args.pose))]
    else:
        items = ((f'{args.poses}:{n}', p, q) for n, p, q in
                 _read_poses(args.poses))
    count = 0
    for where, position, orientation in items:
        count += 1
        result = _evaluate(mech, position, orientation, where, fields=True)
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
    if not count:
        raise InputError(f'{args.poses}: no poses')
    return 0


#: What each status of the segment check means (the guard's words).
SEGMENT_STATUS = {
    'clear': 'det J keeps one strict sign along the whole segment',
    'crossing': 'det J changes sign',
    'touch': 'det J touches 0, or comes within rounding error of it',
    'start': 'det J at the start cannot be told from 0',
    'end': 'det J at the end cannot be told from 0',
    'on_locus': 'the whole segment lies on det J = 0 as far as floating '
                'point can tell',
    'overflow': 'the check overflows floating point',
}


def cmd_segment(args, out):
    """Exact check of the straight segment between two poses."""
    mech = _load(args)
    _evaluate(mech, *_pose(args.start), '--from')       # errors name the end
    _evaluate(mech, *_pose(args.end), '--to')
    try:
        check = mech.segment(_pose(args.start), _pose(args.end))
        result = check.as_dict()
    except (ValueError, ArithmeticError) as e:
        raise InputError(f'segment: {e}') from None
    if args.json:
        out.write(_json(result))
        return 0
    out.write('crosses det J = 0: '
              + ('yes' if check.crosses else 'no') + '\n'
              + f'  status          {check.status} '
              f'({SEGMENT_STATUS[check.status]})\n')
    out.write('  crossings (s)   '
              + (' '.join(f'{s:.9f}' for s in check.crossings) or 'none')
              + '\n  touches (s)     '
              + (' '.join(f'{s:.9f}' for s in check.touches) or 'none')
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
    singular = 0
    for n, p, q in _read_poses(args.poses):
        if len(poses) >= TRAJECTORY_LIMIT:
            raise InputError(f'{args.poses}:{n}: more than '
                             f'{TRAJECTORY_LIMIT} poses (split the '
                             'trajectory)')
        where = f'{args.poses}:{n}'
        e = _evaluate(mech, p, q, where)
        try:
            singular += not e.certain or e.rank < 6
        except (ValueError, ArithmeticError) as exc:
            raise InputError(f'{where}: {exc}') from None
        poses.append((n, p, q, e))
    if not poses:
        raise InputError(f'{args.poses}: no poses')
    crossing = 0
    worst = min(abs(e.det_normalized) for *_, e in poses)
    if not args.json:
        out.write(f'{"segment":>8} {"lines":>13}  {"min |det J_n|":>14}'
                  '  crossings (s)\n')
    for k, (a, b) in enumerate(zip(poses, poses[1:])):
        try:
            check = mech.segment((a[1], a[2]), (b[1], b[2]))
        except (ValueError, ArithmeticError) as e:
            raise InputError(f'{args.poses}:{a[0]}-{b[0]}: segment: {e}') \
                from None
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


#: ``|N|`` below this fraction of :attr:`Mechanism.polynomial_scale`
#: counts as zero in a locus slice (round-off, ``|det J_n|`` about 1e-12).
LOCUS_ZERO = 1e-12


def cmd_locus(args, out):
    """Slice of the singularity locus at one orientation and height."""
    from fpm_guard.core.locus import slice_grid, slice_segments, svg
    mech = _load(args)
    try:
        axis, values = slice_grid(mech, args.orientation, args.z,
                                  args.extent, args.resolution)
    except (ValueError, ArithmeticError) as e:
        raise InputError(str(e)) from None
    zero = LOCUS_ZERO * mech.polynomial_scale
    segments = slice_segments(axis, values, zero)
    on_locus = bool(np.all(np.abs(values) <= zero))
    if args.svg:
        title = (f'{mech.name}: det J = 0 at z = {args.z:g} m, q = '
                 + ' '.join(f'{v:g}' for v in args.orientation)
                 + (' (the whole slice)' if on_locus else ''))
        try:
            with open(args.svg, 'w', encoding='utf-8',
                      errors='backslashreplace') as f:
                f.write(svg(segments, args.extent, title, mech.base_points))
        except OSError as e:
            raise InputError(f'{args.svg}: cannot write: '
                             f'{e.strerror or e}') from None
        except ValueError as e:          # e.g. a NUL in the name
            raise InputError(f'{_brief(args.svg)}: cannot write: {e}') \
                from None
    result = {'z': args.z, 'orientation': list(args.orientation),
              'extent': args.extent, 'resolution': args.resolution,
              'on_locus': on_locus,
              'count': int(len(segments)), 'segments': segments.tolist()}
    if args.json:
        out.write(_json(result))
    elif on_locus:
        out.write(f'the whole slice z = {args.z:g} m, |x|, |y| <= '
                  f'{args.extent:g} m lies on det J = 0 (|N| <= {zero:.3g})'
                  + (f'; drawn in {args.svg}' if args.svg else '') + '\n')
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

    Each message goes through :meth:`Guard.step`, the node's own policy
    (``--mode``, ``--on-reject``): the verdicts and what goes out are the
    node's.  Exit status 1 when the guard would have rejected a command
    (in either mode), 0 when it would have accepted them all, 2 for bad
    input.
    """
    from fpm_guard.core.guard import Guard
    mech = _load(args)
    try:
        config = GuardConfig(
            metric=args.metric, reject_band=args.reject_band,
            warn_band=args.warn_band, leave_factor=args.leave_factor,
            mode=args.mode, on_reject=args.on_reject,
            check_segment=not args.no_segment, allow_escape=not args.no_escape,
            expected_frame_id=args.expected_frame_id).validated()
    except ValueError as e:
        raise InputError(str(e)) from None
    guard = Guard(mech, config)
    counts = Counter()
    actions = Counter()
    worst = math.inf
    for k, (stamp, frame, p, q) in enumerate(_read_bag(args.bag,
                                                       args.topic)):
        v = guard.step(p, q, frame)
        action = ('drop' if v.forwarded is None else
                  'hold' if v.held else 'forward')
        counts[v.verdict] += 1
        actions[action] += 1
        if v.metric < worst:
            worst = v.metric
        if args.json:
            sent = None if v.forwarded is None else {
                'position': list(v.forwarded[0]),
                'orientation': list(v.forwarded[1])}
            out.write(_json({'index': k, 'time_ns': int(stamp),
                             'verdict': v.verdict, 'metric': v.metric,
                             'reason': v.reason, 'crossing_s': v.crossing_s,
                             'action': action, 'forwarded': sent}))
        elif not v.verdict == 'pass' or args.verbose:
            out.write(f'{k:>7} {stamp:>20} {v.verdict:<16} {action:<8}'
                      f'{v.metric:>12.6g}  {v.reason}\n')
    total = sum(counts.values())
    rejected = sum(n for name, n in counts.items()
                   if name.startswith('reject'))
    summary = {'messages': total, 'counts': dict(counts),
               'rejected': rejected, 'min_metric': worst,
               'metric': config.metric, 'mode': config.mode,
               'on_reject': config.on_reject,
               'forwarded': actions['forward'], 'held': actions['hold'],
               'dropped': actions['drop']}
    if args.json:
        out.write(_json({'summary': summary}))
    else:
        out.write(f'{total} messages on {args.topic}: '
                  + ', '.join(f'{name} {n}' for name, n in
                              sorted(counts.items()))
                  + f'; smallest {config.metric} {worst:.6g}; '
                  f'{config.mode}: forwarded {actions["forward"]}, held '
                  f'{actions["hold"]}, dropped {actions["drop"]}\n')
    return 1 if rejected else 0


def cmd_polynomial(args, out):
    """Export the singularity polynomial's terms."""
    if not 0.0 <= args.tolerance < 1.0:
        raise InputError(f'--tolerance must be in [0, 1), got '
                         f'{args.tolerance:g}')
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


def _resolution(text):
    text = text.strip()
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected an integer, got {_brief(text)}') from None
    if not 2 <= value <= RESOLUTION_LIMIT:
        raise argparse.ArgumentTypeError(
            f'resolution must be >= 2 and <= {RESOLUTION_LIMIT}, got '
            f'{_brief(text)}')
    return value


def build_parser():
    """Build the argument parser (exposed for documentation and tests)."""
    common = _Parser(add_help=False)
    common.add_argument('--geometry', metavar='FILE', default=None,
                        help='geometry YAML, at most '
                        f'{GEOMETRY_FILE_LIMIT:,} bytes (default: bundled '
                        'demo hexapod)')
    common.add_argument('--json', action='store_true',
                        help='print JSON only on stdout')
    poses_help = (f'JSON lines or CSV of poses, read line by line (lines at '
                  f'most {POSE_LINE_LIMIT:,} bytes)')
    parser = _Parser(
        prog='fpm-guard', description='Singularity checks for Gough-Stewart '
        'platforms and their m-n variants.', epilog=LIMITS,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest='command', metavar='COMMAND',
                                parser_class=_Parser)
    sub.required = True

    def command(name, summary):
        return sub.add_parser(
            name, parents=[common], help=summary, description=summary,
            epilog=LIMITS,
            formatter_class=argparse.RawDescriptionHelpFormatter)

    p = command('check', 'evaluate poses')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--pose', nargs=7, type=_float, metavar='V', help=POSE_HELP)
    g.add_argument('--poses', metavar='FILE', help=poses_help)
    p.set_defaults(func=cmd_check)
    p = command('segment', 'exact check of a straight segment')
    p.add_argument('--from', dest='start', nargs=7, type=_float, required=True,
                   metavar='V', help=POSE_HELP)
    p.add_argument('--to', dest='end', nargs=7, type=_float, required=True,
                   metavar='V', help=POSE_HELP)
    p.set_defaults(func=cmd_segment)
    p = command('trajectory', 'check a trajectory, segments included')
    p.add_argument('--poses', metavar='FILE', required=True,
                   help=f'{poses_help}, in order; at most '
                   f'{TRAJECTORY_LIMIT:,} poses')
    p.set_defaults(func=cmd_trajectory)
    p = command('locus', 'slice of the singularity locus (SVG, JSON)')
    p.add_argument('--orientation', nargs=4, type=_float,
                   default=[0.0, 0.0, 0.0, 1.0], metavar='Q',
                   help='qx qy qz qw of the slice (default: identity)')
    p.add_argument('--z', type=_float, default=0.3,
                   help='height of the slice, metres, |z| <= 1e6 (default '
                   '0.3)')
    p.add_argument('--extent', type=_float, default=0.3,
                   help='half-width of the square slice, metres, 0 to 1e6 '
                   '(default 0.3)')
    p.add_argument('--resolution', type=_resolution, default=201,
                   metavar='N', help=f'grid points per side, 2 to '
                   f'{RESOLUTION_LIMIT} (default 201)')
    p.add_argument('--svg', metavar='FILE', help='write a drawing')
    p.set_defaults(func=cmd_locus)
    p = command('bag', 'replay a recorded pose stream through the guard')
    p.add_argument('bag', help='rosbag2 folder (sqlite3 or mcap) or file')
    p.add_argument('--topic', default='/pose_cmd',
                   help='PoseStamped or Pose topic (default /pose_cmd)')
    defaults = GuardConfig()
    p.add_argument('--metric', default=defaults.metric, choices=METRICS,
                   help=f'(default {defaults.metric})')
    p.add_argument('--mode', default=defaults.mode, choices=MODES,
                   help="the node's mode: filter forwards accepted commands "
                   'only, flag_only every command that could be evaluated '
                   '(default '
                   f'{defaults.mode})')
    p.add_argument('--on-reject', default=defaults.on_reject,
                   choices=ON_REJECT, help='in filter mode, what goes out '
                   'for a rejected command: nothing, or the last forwarded '
                   f'pose again (default {defaults.on_reject})')
    p.add_argument('--reject-band', type=_float, default=defaults.reject_band,
                   help=f'(default {defaults.reject_band})')
    p.add_argument('--warn-band', type=_float, default=defaults.warn_band,
                   help=f'(default {defaults.warn_band})')
    p.add_argument('--leave-factor', type=_float,
                   default=defaults.leave_factor,
                   help=f'(default {defaults.leave_factor})')
    p.add_argument('--no-segment', action='store_true',
                   help='skip the exact segment check between commands')
    p.add_argument('--no-escape', action='store_true',
                   help='never accept escapes from the reject band')
    p.add_argument('--expected-frame-id', default='',
                   help='reject poses in another frame (default: any)')
    p.add_argument('--verbose', action='store_true',
                   help='list passes too (text output)')
    p.set_defaults(func=cmd_bag)
    p = command('polynomial', 'export the singularity polynomial')
    p.add_argument('--tolerance', type=_float, default=1e-12,
                   help='drop terms below this fraction of the largest '
                   'coefficient, 0 to 1 (default 1e-12: round-off)')
    p.set_defaults(func=cmd_polynomial)
    p = command('info', 'geometry summary')
    p.set_defaults(func=cmd_info)
    return parser


def _one_line(message, limit=2000):
    """``message`` as one printable line: control characters escaped."""
    text = ''.join(c if c.isprintable() else
                   c.encode('unicode_escape').decode('ascii')
                   for c in str(message))
    return text if len(text) <= limit else text[:limit] + '...'


class _Output:
    """``out`` that never fails on text it cannot encode (paths, names)."""

    def __init__(self, out):
        self.out = out

    def write(self, text):
        if not text.isascii():
            text = text.encode('utf-8', 'backslashreplace').decode('utf-8')
        return self.out.write(text)


def _fail(message):
    sys.stderr.write(f'fpm-guard: error: {_one_line(message)}\n')
    return 2


def _quiet_stdout():
    """After a broken pipe: point stdout at /dev/null (no second error)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv=None, out=None):
    """Entry point; returns the exit status.

    Bad input is one line ``fpm-guard: error: ...`` on stderr and status 2,
    and so is anything unforeseen (with the exception's type): never a
    traceback.
    """
    out = sys.stdout if out is None else out
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        args = build_parser().parse_args(_protect_negative_numbers(argv))
        return args.func(args, _Output(out))
    except InputError as e:
        return _fail(e)
    except BrokenPipeError:
        if out is sys.stdout:
            _quiet_stdout()
        return 0
    except KeyboardInterrupt:
        sys.stderr.write('fpm-guard: interrupted\n')
        return 130
    except RecursionError:
        return _fail('input nested too deeply (RecursionError)')
    except MemoryError:
        return _fail('out of memory (MemoryError): the input asks for more '
                     'than this machine has')
    except Exception as e:  # noqa: BLE001 - last resort: one line, no trace
        return _fail(f'internal error ({type(e).__name__}): {e}')


if __name__ == '__main__':
    sys.exit(main())
