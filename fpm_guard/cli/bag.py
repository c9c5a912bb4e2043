"""``fpm-guard bag``: replay a recorded pose stream through the guard."""

from itertools import repeat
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
    return decode_buffer(buf, starts, sizes, stamped)


def decode_buffer(buf, starts, sizes, stamped):
    """:func:`decode_poses` of messages at ``buf[starts[k]:][:sizes[k]]``."""
    import numpy as np
    if not len(starts):
        return [], np.zeros((0, 3)), np.zeros((0, 4))
    if np.any(sizes < 60) or np.any(starts + sizes > len(buf)) or \
            np.any(buf[starts + 1] != 1):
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
        frames = _frames(buf, starts, flen)
    else:
        if np.any(sizes != 60):
            return None
        data = starts + 4
    values = buf[data[:, None] + np.arange(56)].copy().view('<f8')
    values = values.reshape(-1, 7)
    return frames, values[:, :3], values[:, 3:]


def _frames(buf, starts, flen):
    """Frame ids (bytes, NUL dropped): one object when all are the same."""
    import numpy as np
    first = bytes(buf[starts[0] + 16:starts[0] + 15 + flen[0]])
    if np.all(flen == flen[0]):
        if flen[0] == 1:
            return [first] * len(starts)
        text = buf[starts[:, None] + 16 + np.arange(flen[0] - 1)]
        if np.all(text == text[0]):
            return [first] * len(starts)
    return [bytes(buf[s + 16:s + 15 + n])
            for s, n in zip(starts.tolist(), flen.tolist())]


# -- MCAP, read directly ------------------------------------------------------

_MAGIC = b'\x89MCAP0\r\n'


class _NotFast(Exception):
    """The bag is not one this reader takes: rosbags reads it."""


def _mcap_file(path):
    """Return the one MCAP file of a rosbag2 folder, or None."""
    from pathlib import Path
    folder = Path(path)
    meta = folder / 'metadata.yaml'
    if not folder.is_dir() or not meta.is_file():
        return None
    import yaml
    try:
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        files = info['relative_file_paths']
        storage = info.get('storage_identifier')
        compression = info.get('compression_mode') or ''
    except Exception:  # noqa: BLE001 - rosbags says what is wrong
        return None
    if storage != 'mcap' or compression or len(files) != 1 or \
            not str(files[0]).endswith('.mcap'):
        return None
    file = folder / files[0]
    return file if file.is_file() else None


def _string(data, at):
    import struct
    n, = struct.unpack_from('<I', data, at)
    return bytes(data[at + 4:at + 4 + n]).decode('utf-8'), at + 4 + n


class _Mcap:
    """Messages of one topic of an MCAP file, in rosbags' order.

    Reads the records itself: the chunks (uncompressed, zstd or lz4, CRC
    checked as rosbags does), the schemas and channels, and the message
    records of the topic's channel, located in bulk where consecutive
    records have one size.  rosbags yields the messages of each chunk
    sorted by log time (stably) and merges the chunks by time; here the
    chunks must be in file order and not overlap in time (else
    :class:`_NotFast`), and each chunk is sorted stably.
    """

    def __init__(self, file, topic):
        self.file = open(file, 'rb')
        self.topic = topic
        self.schemas = {}
        self.channels = {}
        self.chunks = []
        try:
            self._scan()
        except BaseException:
            self.file.close()
            raise

    def close(self):
        """Close the file."""
        self.file.close()

    def _read(self, at, size):
        self.file.seek(at)
        data = self.file.read(size)
        if len(data) != size:
            raise _NotFast
        return data

    def _scan(self):
        """Walk the top-level records: chunks, schemas, channels."""
        import os
        import struct
        total = os.fstat(self.file.fileno()).st_size
        if total < 2 * len(_MAGIC) + 9 or self._read(0, 8) != _MAGIC or \
                self._read(total - 8, 8) != _MAGIC:
            raise _NotFast
        at, end = 8, total - 8
        while at < end:
            op, size = struct.unpack('<BQ', self._read(at, 9))
            body = at + 9
            if body + size > end:
                raise _NotFast
            if op == 0x06:
                head = self._read(body, min(size, 1 << 12))
                start, stop, raw_size, crc = struct.unpack_from(
                    '<QQQI', head, 0)
                compression, c = _string(head, 28)
                length, = struct.unpack_from('<Q', head, c)
                if c + 8 + length > size:
                    raise _NotFast
                self.chunks.append((start, stop, raw_size, crc,
                                    compression, body + c + 8, length))
            elif op == 0x05:
                raise _NotFast            # a message outside the chunks
            elif op in (0x03, 0x04):
                self._record(op, self._read(body, size), 0, size)
            at = body + size
        for (_, a, *_), (b, *_) in zip(self.chunks, self.chunks[1:]):
            if b < a:
                raise _NotFast            # chunks overlap in time

    def _record(self, op, data, body, size):
        """Keep a schema or channel record (others are skipped)."""
        import struct
        if op == 0x03:
            sid, = struct.unpack_from('<H', data, body)
            name, _ = _string(data, body + 2)
            self.schemas[sid] = name
        elif op == 0x04:
            cid, sid = struct.unpack_from('<HH', data, body)
            topic, at = _string(data, body + 4)
            encoding, _ = _string(data, at)
            self.channels[cid] = (topic, sid, encoding)

    def connections(self):
        """Return ``(channel ids of the topic, their types, all topics)``."""
        ids = sorted(c for c, (t, _, _) in self.channels.items()
                     if t == self.topic)
        types = [self.schemas.get(self.channels[c][1]) for c in ids]
        every = sorted({(t, self.schemas.get(s))
                        for t, s, _ in self.channels.values()})
        return ids, types, every

    def _chunk(self, info):
        """Return the uncompressed records of a chunk, as bytes."""
        import zlib
        start, stop, raw_size, crc, compression, at, length = info
        self.file.seek(at)
        raw = self.file.read(length)
        if len(raw) != length:
            raise ValueError('truncated chunk')
        if compression == 'zstd':             # as rosbags decompresses
            try:
                from compression import zstd
            except ImportError:
                from backports import zstd
            raw = zstd.decompress(raw)
        elif compression == 'lz4':
            import lz4.frame
            raw = lz4.frame.decompress(raw)
        elif compression:
            raise ValueError(f'Unsupported chunk compression '
                             f'{compression!r}.')
        if len(raw) != raw_size:
            raise ValueError(f'Chunk size mismatch: expected {raw_size} '
                             f'bytes, got {len(raw)}.')
        if crc and zlib.crc32(raw) != crc:
            raise ValueError('Chunk checksum mismatch.')
        return raw

    def messages(self, channel):
        """Yield ``(stamps, buf, starts, sizes)`` per chunk, in order."""
        import struct

        import numpy as np
        for info in self.chunks:
            raw = self._chunk(info)
            buf = np.frombuffer(raw, dtype=np.uint8)
            # the little-endian uint64 at every byte offset
            head = np.ndarray((max(len(raw) - 7, 0),), dtype='<u8',
                              buffer=raw, strides=(1,))
            found = []                    # (offsets of records) per run
            at, end = 0, len(raw)
            while at < end:
                if at + 9 > end:
                    raise ValueError('truncated record in a chunk')
                op, size = struct.unpack_from('<BQ', raw, at)
                if at + 9 + size > end:
                    raise ValueError('truncated record in a chunk')
                if op != 0x05:
                    self._record(op, raw, at + 9, size)
                    at += 9 + size
                    continue
                # a run of message records of this size, found in bulk
                step = 9 + size
                count = min((end - at) // step, 4096)
                offs = at + step * np.arange(count)
                same = (buf[offs] == 5) & (head[offs + 1] == size)
                run = count if same.all() else int(np.argmin(same))
                found.append(offs[:run])
                at += step * run
            if not found:
                continue
            offs = np.concatenate(found)
            sizes = head[offs + 1].astype(np.int64) - 22
            ids = buf[offs + 9].astype(np.int64) | (
                buf[offs + 10].astype(np.int64) << 8)
            stamps = head[offs + 15]
            start, stop = info[0], info[1]
            if np.any(sizes < 0) or np.any(stamps < start) or \
                    np.any(stamps > stop):
                raise ValueError("message outside its chunk's time range")
            keep = ids == channel
            offs, sizes, stamps = offs[keep], sizes[keep], stamps[keep]
            order = np.argsort(stamps, kind='stable')
            yield (stamps[order], buf, offs[order] + 31, sizes[order])


def _read_mcap(path, topic, file):
    """Yield the chunks of :func:`_read_bag` from an MCAP file directly.

    Raises :class:`_NotFast` (before yielding anything) for a file this
    reader does not take (several channels on the topic, a message
    outside the chunks, chunks that overlap in time).
    """
    import struct
    try:
        mcap = _Mcap(file, topic)
    except (_NotFast, OSError, ValueError, struct.error):
        raise _NotFast from None              # rosbags reads it, or says
    try:
        yield from _mcap_chunks(path, topic, mcap)
    finally:
        mcap.close()


def _mcap_chunks(path, topic, mcap):
    """Yield the chunks of :func:`_read_mcap` (see there)."""
    ids, types, every = mcap.connections()
    if not ids:
        have = ', '.join(f'{t} ({m})' for t, m in every) or 'none'
        raise InputError(f'{path}: no topic {topic} (topics: {have})')
    if len(ids) > 1:
        raise _NotFast
    kind = types[0]
    if kind not in _TYPES:
        raise InputError(f'{path}: {topic} is {kind}, expected '
                         + ' or '.join(_TYPES))
    if mcap.channels[ids[0]][2] != 'cdr':
        raise _NotFast
    stamped = kind == _TYPES[0]
    store = None
    pending = []
    held = 0
    for stamps, buf, starts, sizes in mcap.messages(ids[0]):
        got = decode_buffer(buf, starts, sizes, stamped)
        if got is None:
            if store is None:
                from rosbags.typesys import get_typestore, Stores
                store = get_typestore(Stores.ROS2_JAZZY)
            raws = [bytes(buf[a:a + n]) for a, n in
                    zip(starts.tolist(), sizes.tolist())]
            got = _deserialized(store.deserialize_cdr, raws,
                                repeat(kind))
        frames, t, q = got
        if frames is None:
            frames = [None] * len(t)
        pending.append((stamps, frames, t, q))
        held += len(t)
        while held >= CHUNK:
            out, pending, held = _split(pending, CHUNK)
            yield out
    if held:
        yield _split(pending, held)[0]


def _split(pending, size):
    """Return the first ``size`` pending messages, and the rest."""
    import numpy as np
    stamps = np.concatenate([p[0] for p in pending])
    frames = [f for p in pending for f in p[1]]
    t = np.concatenate([p[2] for p in pending])
    q = np.concatenate([p[3] for p in pending])
    first = (stamps[:size].tolist(), _text_frames(frames[:size]),
             t[:size], q[:size])
    rest = [(stamps[size:], frames[size:], t[size:], q[size:])]
    return first, rest if len(t) > size else [], len(t) - size


def _text_frames(frames):
    """Frames as str (None for a bare Pose), decoding each id once."""
    if frames and frames.count(frames[0]) == len(frames):
        f = frames[0]                     # one frame (the common case)
        return [f if f is None or isinstance(f, str)
                else f.decode('utf-8')] * len(frames)
    seen = {}
    return [None if f is None else (f if isinstance(f, str) else (
        seen[f] if f in seen else seen.setdefault(f, f.decode('utf-8'))))
        for f in frames]


def _deserialized(deserialize, raws, kinds):
    """``(frames, t, q)`` of messages by rosbags' ``deserialize(raw, kind)``.

    ``kinds`` the message type of each of ``raws`` (an iterable as long).
    """
    import numpy as np
    frames, t, q = [], [], []
    for raw, kind in zip(raws, kinds):
        msg = deserialize(raw, kind)
        frame = None                       # a bare Pose has no frame
        if kind == _TYPES[0]:
            frame, msg = msg.header.frame_id, msg.pose
        p, o = msg.position, msg.orientation
        frames.append(frame)
        t.append((p.x, p.y, p.z))
        q.append((o.x, o.y, o.z, o.w))
    return frames, np.array(t, dtype=float).reshape(-1, 3), \
        np.array(q, dtype=float).reshape(-1, 4)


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
    file = _mcap_file(path) if fast else None
    if file is not None:
        try:
            yield from _read_mcap(path, topic, file)
            return
        except _NotFast:
            pass                          # nothing yielded: rosbags reads
        except InputError:
            raise
        except Exception as e:  # noqa: BLE001 - any reader error: one line
            raise InputError(f'{path}: cannot read the bag: {e}') from None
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
                    yield _decode(reader, stamps, raws, kinds, fast)
                    stamps, raws, kinds = [], [], []
            if raws:
                yield _decode(reader, stamps, raws, kinds, fast)
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - any reader error: one line
        raise InputError(f'{path}: cannot read the bag: {e}') from None


def _decode(reader, stamps, raws, kinds, fast):
    one = kinds[0] if all(k == kinds[0] for k in kinds) else None
    got = decode_poses(raws, one == _TYPES[0]) if fast and one else None
    if got is not None:
        frames, t, q = got
        if frames is not None:
            frames = [f.decode('utf-8') for f in frames]
        return stamps, frames, t, q
    return (stamps,) + _deserialized(reader.deserialize, raws, kinds)


def cmd_bag(args, out):
    """Replay a recorded pose stream through the guard's decision logic.

    Each message is judged by :meth:`Guard.step`'s policy, the node's own
    (``--mode``, ``--on-reject``), decided in bulk where every per-pose
    check agrees (:class:`fpm_guard.core.batch.Replay`): the verdicts and
    what goes out are the node's.  Exit status 1 when the guard would have
    rejected a command (in either mode), 0 when it would have accepted
    them all, 2 for bad input.
    """
    with common.no_cycle_collection():     # many small lists per chunk
        return _bag(args, out)


def _bag(args, out):
    """Do :func:`cmd_bag` (the cyclic GC paused)."""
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
