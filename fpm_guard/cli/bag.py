"""``fpm-guard bag``: replay a recorded pose stream through the guard."""

from collections import Counter
import math

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError
from fpm_guard.core.guard import GuardConfig
from fpm_guard.core.guard import METRICS
from fpm_guard.core.guard import MODES
from fpm_guard.core.guard import ON_REJECT


def register(command):
    """Add ``bag`` to the command line."""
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
    p.add_argument('--reject-band', type=common.number,
                   default=defaults.reject_band,
                   help=f'(default {defaults.reject_band})')
    p.add_argument('--warn-band', type=common.number,
                   default=defaults.warn_band,
                   help=f'(default {defaults.warn_band})')
    p.add_argument('--leave-factor', type=common.number,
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
    mech = common.load_mechanism(args)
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
            out.write(common.json_line({
                'index': k, 'time_ns': int(stamp), 'verdict': v.verdict,
                'metric': v.metric, 'reason': v.reason,
                'crossing_s': v.crossing_s, 'action': action,
                'forwarded': sent}))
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
        out.write(common.json_line({'summary': summary}))
    else:
        out.write(f'{total} messages on {args.topic}: '
                  + ', '.join(f'{name} {n}' for name, n in
                              sorted(counts.items()))
                  + f'; smallest {config.metric} {worst:.6g}; '
                  f'{config.mode}: forwarded {actions["forward"]}, held '
                  f'{actions["hold"]}, dropped {actions["drop"]}\n')
    return 1 if rejected else 0
