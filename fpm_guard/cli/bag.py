"""``fpm-guard bag``: replay a recorded pose stream through the guard."""

import math

from fpm_guard.cli import common
from fpm_guard.cli import progress
from fpm_guard.cli.common import InputError
from fpm_guard.core.guard import default_bands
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
                   'for a rejected command: nothing, the last forwarded '
                   'pose again, or the farthest admissible pose along its '
                   f'step (clamp; default {defaults.on_reject})')
    p.add_argument('--reject-band', type=common.number, default=None,
                   help="(default: the node's for --metric: "
                   f'{defaults.reject_band} for det_normalized, the same '
                   'fraction of the home value for det_raw and distance)')
    p.add_argument('--warn-band', type=common.number, default=None,
                   help=f'(default: likewise; {defaults.warn_band} for '
                   'det_normalized)')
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
    progress.add_argument(p)
    p.set_defaults(func=cmd_bag)


#: Messages decided together.
CHUNK = 1 << 15

_TYPES = ('geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/Pose')


def decode_poses(raws, stamped):
    """Poses of CDR messages with numpy: ``(frames, t (k, 3), q (k, 4))``.

    Little-endian CDR of ``geometry_msgs/msg/PoseStamped`` (header: stamp
    8 bytes, frame id as a uint32 length with its NUL, then the 7 doubles
    aligned to 8) or ``Pose`` (the 7 doubles).  Returns None for the whole
    batch when any message is not laid out so (then the deserializer
    reads them); ``frames`` are bytes.
    """
    import numpy as np
    if not raws:
        return [], np.zeros((0, 3)), np.zeros((0, 4))
    sizes = np.fromiter(map(len, raws), dtype=np.int64, count=len(raws))
    buf = np.frombuffer(b''.join(raws), dtype=np.uint8)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    if np.any(sizes < 60) or np.any(buf[starts + 1] != 1):
        return None                       # not little-endian CDR
    frames = None
    if stamped:
        idx = starts[:, None] + 12 + np.arange(4)
        flen = buf[idx].copy().view('<u4').reshape(-1).astype(np.int64)
        body = 12 + flen
        offset = body + (-body) % 8
        if np.any(sizes != 4 + offset + 56) or np.any(flen < 1):
            return None
        if np.any(buf[starts + 16 + flen - 1] != 0):
            return None                   # the frame id's NUL
        data = starts + 4 + offset
        frames = [bytes(buf[s + 16:s + 15 + n])
                  for s, n in zip(starts.tolist(), flen.tolist())]
    else:
        if np.any(sizes != 60):
            return None
        data = starts + 4
    values = buf[data[:, None] + np.arange(56)].copy().view('<f8')
    values = values.reshape(-1, 7)
    return frames, values[:, :3], values[:, 3:]


def _read_bag(path, topic, fast=True):
    """Yield chunks ``(stamps, frames, positions, orientations)`` of a bag.

    Reads rosbag2 (sqlite3 or mcap) and rosbag1 files with the ``rosbags``
    library; ``topic`` carries ``geometry_msgs/msg/PoseStamped`` or
    ``geometry_msgs/msg/Pose``.  The CDR bytes are decoded with numpy
    (:func:`decode_poses`, checked against rosbags' deserializer in the
    tests); anything else goes through the deserializer.  ``frames`` is a
    list of str (None for a bare Pose).
    """
    from pathlib import Path

    import numpy as np
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import get_typestore, Stores
    except ImportError:
        raise InputError('reading bags needs the rosbags package (pip '
                         'install rosbags)') from None
    try:
        with AnyReader([Path(path)], default_typestore=get_typestore(
                Stores.ROS2_JAZZY)) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                have = ', '.join(f'{c.topic} ({c.msgtype})'
                                 for c in reader.connections) or 'none'
                raise InputError(f'{path}: no topic {topic} (topics: '
                                 f'{have})')
            bad = [c.msgtype for c in conns if c.msgtype not in _TYPES]
            if bad:
                raise InputError(f'{path}: {topic} is {bad[0]}, expected '
                                 + ' or '.join(_TYPES))
            stamps, raws, kinds = [], [], []
            for conn, stamp, raw in reader.messages(connections=conns):
                stamps.append(stamp)
                raws.append(raw)
                kinds.append(conn.msgtype)
                if len(raws) >= CHUNK:
                    yield _decode(reader, stamps, raws, kinds, fast, np)
                    stamps, raws, kinds = [], [], []
            if raws:
                yield _decode(reader, stamps, raws, kinds, fast, np)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - any reader error: one line
        raise InputError(f'{path}: cannot read the bag: {e}') from None


def _decode(reader, stamps, raws, kinds, fast, np):
    one = kinds[0] if all(k == kinds[0] for k in kinds) else None
    got = decode_poses(raws, one == _TYPES[0]) if fast and one else None
    if got is not None:
        frames, t, q = got
        if frames is not None:
            frames = [f.decode('utf-8') for f in frames]
        return stamps, frames, t, q
    frames, t, q = [], [], []
    for raw, kind in zip(raws, kinds):
        msg = reader.deserialize(raw, kind)
        frame = None                       # a bare Pose has no frame
        if kind == _TYPES[0]:
            frame, msg = msg.header.frame_id, msg.pose
        p, o = msg.position, msg.orientation
        frames.append(frame)
        t.append((p.x, p.y, p.z))
        q.append((o.x, o.y, o.z, o.w))
    return stamps, frames, np.array(t, dtype=float).reshape(-1, 3), \
        np.array(q, dtype=float).reshape(-1, 4)


def cmd_bag(args, out):
    """Replay a recorded pose stream through the guard's decision logic.

    Each message is judged by :meth:`Guard.step`'s policy, the node's own
    (``--mode``, ``--on-reject``), decided in bulk where every per-pose
    check agrees (:class:`fpm_guard.core.batch.Replay`): the verdicts and
    what goes out are the node's.  Exit status 1 when the guard would have
    rejected a command (in either mode), 0 when it would have accepted
    them all, 2 for bad input.
    """
    import numpy as np

    from fpm_guard.core import batch
    mech = common.load_mechanism(args)
    try:
        # the node's defaults: bands per metric (default_bands)
        bands = default_bands(mech).get(args.metric, (None, None))
        reject = bands[0] if args.reject_band is None else args.reject_band
        warn = bands[1] if args.warn_band is None else args.warn_band
        config = GuardConfig(
            metric=args.metric, reject_band=reject,
            warn_band=warn, leave_factor=args.leave_factor,
            mode=args.mode, on_reject=args.on_reject,
            check_segment=not args.no_segment, allow_escape=not args.no_escape,
            expected_frame_id=args.expected_frame_id).validated()
    except ValueError as e:
        raise InputError(str(e)) from None
    replay = batch.Replay(mech, config)
    counts = np.zeros(len(batch.VERDICTS), dtype=np.int64)
    actions = np.zeros(3, dtype=np.int64)
    worst = math.inf
    total = 0
    bar = progress.Bar(args, unit='msg')
    names = ('forward', 'hold', 'drop')
    families = {}
    for stamps, frames, t, q in _read_bag(args.bag, args.topic):
        ev = batch.evaluate(mech, t, q)
        result = replay.feed(ev, frames)
        for v in result.details.values():
            for code in v.codes:
                family = code.partition(':')[0]
                families[family] = families.get(family, 0) + 1
        counts += np.bincount(result.verdict, minlength=len(counts))
        actions += np.bincount(result.action, minlength=3)
        metric = result.metric.copy()
        for i, v in result.details.items():
            metric[i] = v.metric
        with np.errstate(invalid='ignore'):
            finite = metric[~np.isnan(metric)]
        if finite.size:
            worst = min(worst, float(finite.min()))
        if args.json or args.verbose or result.details:
            _write(out, args, total, stamps, result, ev, replay, names)
        total += len(ev)
        bar.update(len(ev))
    bar.close()
    counts_named = {batch.VERDICTS[k]: int(n) for k, n in enumerate(counts)
                    if n}
    rejected = sum(n for name, n in counts_named.items()
                   if name.startswith('reject'))
    summary = {'messages': total, 'counts': counts_named,
               'rejected': rejected, 'min_metric': worst,
               'metric': config.metric, 'mode': config.mode,
               'on_reject': config.on_reject,
               'forwarded': int(actions[0]), 'held': int(actions[1]),
               'dropped': int(actions[2]),
               'codes': dict(sorted(families.items())),
               'history_dependent': replay.checker.history_dependent}
    if args.json:
        out.write(common.json_line({'summary': summary}))
    else:
        out.write(f'{total} messages on {args.topic}: '
                  + ', '.join(f'{name} {n}' for name, n in
                              sorted(counts_named.items()))
                  + f'; smallest {config.metric} {worst:.6g}; '
                  f'{config.mode}: forwarded {actions[0]}, held '
                  f'{actions[1]}, dropped {actions[2]}\n')
    return 1 if rejected else 0


def _write(out, args, base, stamps, result, ev, replay, names):
    """Write the per-message lines of a chunk (JSON, or text: non-passes)."""
    from fpm_guard.core import batch
    text = []
    metric = result.metric.tolist()
    for i in range(len(stamps)):
        v = result.details.get(i)
        if v is None:
            verdict = batch.VERDICTS[result.verdict[i]]
            if not (args.json or args.verbose or verdict != 'pass'):
                continue
            m, reason, crossing, action = metric[i], '', [], 'forward'
            codes, fraction, found = [], None, []
            sent = (ev.raw_t[i].tolist(), ev.raw_q[i].tolist())
        else:
            verdict, m, reason, crossing = (v.verdict, v.metric, v.reason,
                                            v.crossing_s)
            if not (args.json or args.verbose or verdict != 'pass'):
                continue
            action = names[result.action[i]]
            codes, fraction = list(v.codes), v.executable_fraction
            found = [{'code': c, 'value': float(x), 'bound': float(b)}
                     for c, x, b in v.limits]
            sent = None if v.forwarded is None else tuple(
                map(list, v.forwarded))
        k = base + i
        if args.json:
            text.append(common.json_line({
                'index': k, 'time_ns': int(stamps[i]), 'verdict': verdict,
                'metric': m, 'reason': reason, 'crossing_s': crossing,
                'codes': codes, 'executable_fraction': fraction,
                'limits': found,
                'action': action, 'forwarded': None if sent is None else {
                    'position': list(sent[0]),
                    'orientation': list(sent[1])}}))
        else:
            text.append(f'{k:>7} {stamps[i]:>20} {verdict:<16} '
                        f'{action:<8}{m:>12.6g}  {reason}\n')
    out.write(''.join(text))
