"""A hostile stream against the live node (its own process, Fast DDS).

More than 1,000 garbage and edge inputs -- truncated and mutated
serialized poses, random bytes, wrong encapsulations, NaN and infinity,
``z = 1e155``, a pose with a zero-length leg, 100 kB and non-UTF-8 frame
ids -- interleaved with valid poses and with parameter updates (bands,
metric, mode, on_reject, refused values among them), all from one writer
so that the verdicts come back in order.  Empty (0-byte) samples go out
from a writer of their own: Fast DDS never delivers such a sample to a
reliable reader in another process, and holds back that writer's later
samples until the empty one leaves its history (see
``test_node.py::test_an_empty_sample_stalls_its_writer_not_the_node``),
so they are not inputs that reach the node.  And what reaches the node is
padded with zero bytes to a multiple of 4 (rmw_fastrtps, measured; the
encapsulation options stay 0): a pose cut short by 1 to 3 bytes arrives
as a well-formed pose whose last float (``orientation.w``) has lost its
high-order bytes, which the node cannot tell from a pose sent that way.
The garbage here is garbage after that padding (:func:`delivered`).

The stream runs once (the ``run`` fixture); each test checks one
property of what came back, so that a failure names the property.
"""

import math
import random
import struct
import time

from forkserver import start_node
from fpm_guard.ros import wire
from fpm_guard.ros.client import status_values
from fpm_guard.ros.client import stop_node
from geometry_msgs.msg import PoseStamped
from helpers import twist
import pytest
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosclient import SyncClient

#: The stream is a module fixture: with pytest-xdist's ``--dist
#: loadgroup`` (``make test``) these tests go to one worker, which runs it
#: once (under ``load`` each worker that gets one runs it again).
pytestmark = pytest.mark.xdist_group('test_node_hostile')

#: Inputs between two synchronisation points (all verdicts back, then a
#: parameter update): fewer than the depth of the node's ~/status queue.
BATCH = 40
BATCHES = 27
EMPTY_EVERY = 3             # an empty sample every third batch
#: The demo hexapod's leg 4 has zero length at this pose.
ZERO_LEG = ((-0.01297600000000002, 0.16546399999999997, 0.0),
            (0.0, 0.0, 0.0, 1.0))
ACCEPTED = ('pass', 'flag', 'escape')
RSS_GROWTH_KB = 50 * 1024
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE)

#: Parameter updates, one per synchronisation point, in turn:
#: (atomically, values, expected results).
UPDATES = [
    (False, {'det_normalized.warn_band': 0.3}, [True]),
    (False, {'det_normalized.warn_band': 0.001}, [False]),      # < reject
    (False, {'metric': 'volume'}, [False]),
    (False, {'mode': 'flag_only'}, [True]),
    (False, {'det_normalized.reject_band': -1.0}, [False]),
    (False, {'mode': 'filter'}, [True]),
    (False, {'on_reject': 'hold'}, [True]),
    (False, {'on_reject': 'keep'}, [False]),
    (False, {'det_normalized.reject_band': math.nan}, [False]),
    (False, {'det_normalized.reject_band': math.inf}, [False]),
    (False, {'on_reject': 'drop'}, [True]),
    (True, {'metric': 'distance', 'distance.reject_band': 0.005,
            'distance.warn_band': 0.05},
     True),
    (False, {'leave_factor': 0.5}, [False]),
    (False, {'distance.reject_band': 0.01, 'distance.warn_band': 0.001},
     [True, False]),
    (True, {'metric': 'det_raw', 'det_raw.reject_band': 1e-7,
            'det_raw.warn_band': 1e-6},
     True),
    (False, {'mode': 'nope'}, [False]),
    (False, {'det_normalized.warn_band': 'high'}, [False]),     # a string
    (False, {'qos_depth': 5}, [False]),                 # read-only
    (True, {'metric': 'det_normalized', 'det_normalized.reject_band': 0.02,
            'det_normalized.warn_band': 0.25, 'mode': 'nope'}, False),
    (True, {'metric': 'det_normalized', 'det_normalized.reject_band': 0.02,
            'det_normalized.warn_band': 0.25}, True),
    (False, {'expected_frame_id': 'base'}, [True]),
    (False, {'on_reject': 'hold', 'check_segment': False}, [True, True]),
    (False, {'expected_frame_id': '', 'check_segment': True}, [True, True]),
    (False, {'mode': 'flag_only', 'allow_escape': False}, [True, True]),
    (False, {'mode': 'filter', 'on_reject': 'drop'}, [True, True]),
]


def rss_kb(pid):
    """Resident set size of a process, kB (``VmRSS``)."""
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    raise RuntimeError(f'no VmRSS for {pid}')


def bits(values):
    return struct.pack('<7d', *values)


def delivered(data):
    """Return the bytes the node gets: padded with zeros to a multiple of 4."""
    return data + bytes(-len(data) % 4)


def undecodable(data):
    """Return whether the node can make no message of what it gets."""
    data = delivered(data)
    return wire.read_pose_stamped(data) is None and (
        data[:2] in wire.ENCAPSULATIONS or not rclpy_reads(data))


def rclpy_reads(data):
    """Return whether rclpy's deserializer (the node's fallback) reads it."""
    try:
        deserialize_message(data, PoseStamped)
    except Exception:  # noqa: BLE001 - not a PoseStamped
        return False
    return True


class Input:
    """One command as sent, with what the node must make of it."""

    def __init__(self, kind, data, stamp=None, frame_id=None, values=None,
                 invalid=False):
        self.kind, self.data = kind, data
        #: ``(sec, nanosec)`` if the node can decode it, else None.
        self.stamp, self.frame_id, self.values = stamp, frame_id, values
        #: True where the values alone make it reject_invalid.
        self.invalid = invalid
        self.status = None      # {key: value} of its ~/status
        self.header = None      # (sec, nanosec, frame_id) of its ~/status
        self.config = None      # the node's settings when it was sent


class Stream:
    """Seeded generator of the inputs (one writer, unique stamps)."""

    def __init__(self, seed=7):
        self.rng = random.Random(seed)
        self.count = 0

    def pose(self, position, orientation, frame_id='base', kind='valid',
             invalid=False, encapsulation=b'\x00\x01'):
        self.count += 1
        stamp = (self.count, self.rng.randrange(10**9))
        values = tuple(map(float, (*position, *orientation)))
        data = wire.write_pose_stamped(*stamp, frame_id, values,
                                       encapsulation)
        return Input(kind, data, stamp, frame_id, values, invalid)

    def garbage(self, kind, data):
        assert undecodable(data), kind
        assert data, 'empty samples go out on their own writer'
        return Input(kind, data)

    def generic(self):
        r = self.rng
        choice = r.random()
        if choice < 0.4:                      # near home
            position = (r.uniform(-0.03, 0.03), r.uniform(-0.03, 0.03),
                        r.uniform(0.26, 0.34))
            half = math.radians(r.uniform(0, 20)) / 2
        elif choice < 0.7:                    # about the Fichter twist
            return self.pose(*twist(r.uniform(70, 110)))
        else:                                 # anywhere, anyhow
            position = (r.uniform(-0.2, 0.2), r.uniform(-0.2, 0.2),
                        r.uniform(-0.1, 0.6))
            half = math.radians(r.uniform(0, 170)) / 2
        axis = [r.gauss(0, 1) for _ in range(3)]
        norm = math.sqrt(sum(a * a for a in axis)) or 1.0
        s = math.sin(half) / norm
        frame = r.choice(['base'] * 6 + ['world', 'base_link', 'é'])
        return self.pose(position, (axis[0] * s, axis[1] * s, axis[2] * s,
                                    math.cos(half)), frame)

    def hostile(self):
        """One garbage or edge input."""
        r = self.rng
        good = self.pose(*self.generic_values()).data
        self.count -= 1             # only the kinds below use a stamp
        kind = r.choice([
            'truncated', 'truncated', 'random', 'random', 'nan', 'inf',
            'zero_quaternion', 'half_turn', 'far', 'zero_leg', 'huge_frame',
            'non_utf8', 'nul_in_frame', 'no_nul', 'tail', 'length',
            'encapsulation', 'encapsulation', 'big_endian', 'xcdr2',
            'tiny', 'huge_values'])
        if kind == 'truncated':         # by 4 bytes or more (see above)
            return self.garbage(kind, good[:r.randrange(1, len(good) - 3)])
        if kind == 'random':
            while True:
                data = bytes(r.randrange(256)
                             for _ in range(r.randrange(1, 200)))
                if undecodable(data):
                    return self.garbage(kind, data)
        if kind in ('nan', 'inf'):
            values = list(self.generic_values()[0]) + [0.0, 0.0, 0.0, 1.0]
            values[r.randrange(7)] = math.nan if kind == 'nan' else \
                r.choice([math.inf, -math.inf])
            return self.pose(values[:3], values[3:], kind=kind, invalid=True)
        if kind == 'zero_quaternion':
            return self.pose((0, 0, 0.3), (0, 0, 0, 0), kind=kind,
                             invalid=True)
        if kind == 'half_turn':
            return self.pose((0, 0, 0.3), (0, 0, 1, 0), kind=kind,
                             invalid=True)
        if kind == 'far':
            return self.pose((0, 0, 1e155), (0, 0, 0, 1), kind=kind)
        if kind == 'zero_leg':
            return self.pose(*ZERO_LEG, kind=kind)
        if kind == 'huge_frame':
            return self.pose((0, 0, 0.3), (0, 0, 0, 1), 'f' * 100_000,
                             kind=kind)
        if kind == 'huge_values':
            return self.pose((1e300, -1e300, 1e-310), (5e-324, 0, 0, 1),
                             kind=kind)
        if kind == 'tiny':
            return self.pose((0, 0, 0.3), (0, 0, 1e-300, 1e-300), kind=kind)
        if kind == 'big_endian':
            return self.pose(*self.generic_values(), kind=kind,
                             encapsulation=b'\x00\x00')
        if kind == 'xcdr2':
            return self.pose(*self.generic_values(), kind=kind,
                             encapsulation=r.choice([b'\x00\x06',
                                                     b'\x00\x07']))
        text_at = 16            # the frame id 'base' of ``good``
        if kind == 'non_utf8':
            data = bytearray(good)
            data[text_at:text_at + 2] = b'\xff\xfe'
            return self.garbage(kind, bytes(data))
        if kind == 'nul_in_frame':
            data = bytearray(good)
            data[text_at + 2] = 0
            return self.garbage(kind, bytes(data))
        if kind == 'no_nul':
            data = bytearray(good)
            data[text_at + 4] = ord('x')
            return self.garbage(kind, bytes(data))
        if kind == 'tail':
            return self.garbage(kind, good + bytes(r.randrange(8, 64)))
        if kind == 'length':
            data = bytearray(good)
            struct.pack_into('<I', data, 12, r.choice(
                [0, 2**32 - 1, 2**31, len(good), 6]))
            return self.garbage(kind, bytes(data))
        # an encapsulation the node does not read itself: rclpy's
        # deserializer decides, as it does in the node
        data = r.choice([b'\x00\x02', b'\x00\x03', b'\x00\x08', b'\x00\x09',
                         b'\x00\x0a', b'\x00\x0b', b'\x00\x10', b'\x01\x01',
                         b'\xff\xff']) + good[2:]
        if undecodable(data):
            return self.garbage(kind, data)
        # a unique stamp, in place (the body is little-endian)
        self.count += 1
        data = data[:4] + struct.pack('<iI', self.count,
                                      self.rng.randrange(10**9)) + data[12:]
        msg = deserialize_message(data, PoseStamped)
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        assert stamp[0] == self.count, kind
        p, o = msg.pose.position, msg.pose.orientation
        values = (p.x, p.y, p.z, o.x, o.y, o.z, o.w)
        return Input(kind, data, stamp, msg.header.frame_id, values,
                     invalid=not all(map(math.isfinite, values)))

    def generic_values(self):
        r = self.rng
        return ((r.uniform(-0.02, 0.02), r.uniform(-0.02, 0.02),
                 r.uniform(0.27, 0.33)), (0.0, 0.0, 0.0, 1.0))

    def batch(self):
        return [self.hostile() if self.rng.random() < 0.55 else
                self.generic() for _ in range(BATCH)]


class Run:
    """Everything the stream left behind, for the tests to check."""

    inputs = ()
    safe = ()
    extra_statuses = ()
    empty_sent = 0
    empty_arrived = 0
    updates = ()
    config = None
    #: /diagnostics totals before the stream (wait_ready's probes).
    before = None
    sentinel = None     # the verdict of the sentinel after the stream
    rss = (0, 0)
    alive = False
    final = None
    diagnostics = None
    rc, stderr = None, ''


def totals(values):
    """Return the ``total_<verdict>`` counts of a ``/diagnostics`` summary."""
    return {k: int(v) for k, v in values.items() if k.startswith('total_')}


def is_empty_verdict(values):
    return 'undecodable message: 0 bytes' in values.get('reason', '')


def collect(client, count, timeout=20.0):
    """Wait for ``count`` verdicts (of inputs, not of empty samples)."""
    deadline = time.monotonic() + timeout
    while True:
        with client.lock:
            statuses = [m for _, m in client.status]
        got = sum(not is_empty_verdict(status_values(m)) for m in statuses)
        if got >= count:
            return statuses
        assert time.monotonic() < deadline, (
            f'{got} ~/status for {count} inputs')
        time.sleep(0.01)


@pytest.fixture(scope='module')
def run(ros):
    proc = start_node(['-p', 'qos_depth:=1000'])
    client = SyncClient()
    result = Run()
    try:
        client.wait_ready(proc=proc)
        # the summary that shows the metric of wait_ready's sentinel (each
        # has its own) counts every probe: the totals before the stream
        _, start = client.wait_diagnostics(
            lambda d: d.get('metric') == client.last_probe['metric'])
        result.before = totals(start)
        _stream(client, proc, result)
    finally:
        client.close()
        result.rc, _, result.stderr = stop_node(proc)
    return result


def _stream(client, proc, result):
    stream = Stream()
    empty = client.node.create_publisher(PoseStamped, 'pose_cmd', RELIABLE)
    deadline = time.monotonic() + 10
    while empty.get_subscription_count() < 1 and \
            time.monotonic() < deadline:
        time.sleep(0.02)
    config = {'mode': 'filter', 'on_reject': 'drop',
              'expected_frame_id': '', 'metric': 'det_normalized',
              'det_normalized.reject_band': 0.02,
              'det_normalized.warn_band': 0.25, 'leave_factor': 1.2}
    inputs, updates = [], []
    for b in range(BATCHES):
        batch = stream.batch()
        for item in batch:
            item.config = dict(config)
            client.pub.publish(item.data)
        if b % EMPTY_EVERY == 1:
            empty.publish(b'')
            result.empty_sent += 1
        inputs += batch
        # all verdicts back before the settings change (one writer: in
        # order), so that each input's settings are known
        collect(client, len(inputs))
        if b == 0:
            rss_before = rss_kb(proc.pid)       # after a warm-up batch
        atomic, values, expected = UPDATES[b % len(UPDATES)]
        if atomic:
            got = client.set_parameters_atomically(**values)[0]
            applied = {k: got for k in values}
        else:
            got = [ok for ok, _ in client.set_parameters(**values)]
            applied = dict(zip(values, got))
        updates.append((values, expected, got))
        for name, ok in applied.items():
            if ok:
                config[name] = values[name]
    result.rss = (rss_before, rss_kb(proc.pid))
    collect(client, len(inputs))
    # a sentinel after the stream: what came before it is all there is.
    # ~/reset first, so that the last forwarded pose (anywhere) cannot
    # get it refused; the state no longer matters
    assert client.reset()[0]
    got = client.sync()
    statuses, result.safe = got.status, got.safe
    mine = []
    for m in statuses:
        v = status_values(m)
        if is_empty_verdict(v):
            result.empty_arrived += 1
        else:
            mine.append((m, v))
    result.extra_statuses = mine[len(inputs):]
    for item, (m, v) in zip(inputs, mine):
        item.status = v
        item.header = (m.header.stamp.sec, m.header.stamp.nanosec,
                       m.header.frame_id)
    result.inputs, result.updates, result.config = inputs, updates, config
    # the node still serves, and its /diagnostics add up
    client.clear()
    last = stream.pose((0, 0, 0.3), (0, 0, 0, 1))
    client.pub.publish(last.data)
    result.final = [status_values(m) for m in client.wait_status(1)]
    result.alive = proc.poll() is None
    # the stream, the empty samples that arrived, the sentinel and the
    # last command since ``before``
    want = (sum(result.before.values()) + len(inputs)
            + result.empty_arrived + 2)
    result.sentinel = got.probe['verdict']
    try:
        _, result.diagnostics = client.wait_diagnostics(
            lambda d: sum(totals(d).values()) == want)
    except RuntimeError:
        pass                    # test_diagnostics_count_every_verdict says


def decodable(run):
    return [i for i in run.inputs if i.stamp is not None]


def test_the_stream_is_hostile_enough(run):
    kinds = {i.kind for i in run.inputs}
    assert len(run.inputs) >= 1000
    assert sum(i.kind != 'valid' for i in run.inputs) >= 500
    assert {'truncated', 'random', 'nan', 'inf', 'far', 'zero_leg',
            'huge_frame', 'non_utf8', 'encapsulation'} <= kinds
    assert run.empty_sent >= 5
    assert len(run.updates) == BATCHES


def test_exactly_one_status_per_input(run):
    assert all(i.status is not None for i in run.inputs), (
        f'{sum(i.status is None for i in run.inputs)} inputs without a '
        '~/status')
    assert list(run.extra_statuses) == []
    # empty samples never arrive (Fast DDS); if one does, it is rejected
    assert run.empty_arrived <= run.empty_sent
    for item in run.inputs:
        if item.stamp is None:
            assert item.header == (0, 0, ''), item.kind
        else:
            assert item.header == (*item.stamp, item.frame_id), item.kind


def test_undecodable_inputs_are_rejected_with_a_reason(run):
    for item in run.inputs:
        if item.stamp is None:
            assert item.status['verdict'] == 'reject_invalid', item.kind
            assert 'undecodable' in item.status['reason'], item.kind
            size = len(delivered(item.data))
            assert f'{size} bytes' in item.status['reason'], item.kind


def test_invalid_values_are_rejected_with_a_reason(run):
    for item in decodable(run):
        if item.invalid:
            assert item.status['verdict'] == 'reject_invalid', (
                item.kind, item.values, item.status)
            assert item.status['reason'], item.kind


def test_frame_check(run):
    for item in decodable(run):
        expected = item.config['expected_frame_id']
        if expected and item.frame_id != expected:
            assert item.status['verdict'] == 'reject_invalid'
            assert 'not the expected' in item.status['reason']


def test_far_away_and_zero_leg_poses_are_rejected(run):
    # z = 1e155 overflows det J's terms (the core once passed it with a
    # NaN metric); the zero leg divides by zero (a ZeroDivisionError
    # before the node's last-resort catch)
    edge = [i for i in run.inputs if i.kind in ('far', 'zero_leg')]
    assert {i.kind for i in edge} == {'far', 'zero_leg'}
    for item in edge:
        assert item.status['verdict'].startswith('reject'), (
            item.kind, item.status)
        assert 'internal error' not in item.status.get('reason', ''), (
            item.kind, item.status)


def test_no_internal_errors(run):
    errors = [(i.kind, i.values, i.status['reason']) for i in run.inputs
              if 'internal error' in i.status.get('reason', '')]
    assert errors == []


def test_accepted_verdicts_have_finite_metrics(run):
    for item in decodable(run):
        if item.status['verdict'] in ACCEPTED:
            assert math.isfinite(float(item.status['metric'])), (
                item.kind, item.values, item.status)
            assert all(map(math.isfinite, item.values)), item.kind


def expected_safe(run):
    """Return what goes out on pose_safe, in order: (stamp, frame, values)."""
    out, last = [], None
    for item in decodable(run):
        cfg, verdict = item.config, item.status['verdict']
        evaluated = 'det_j' in item.status
        if verdict in ACCEPTED or (cfg['mode'] == 'flag_only'
                                   and evaluated):
            out.append((item.stamp, item.frame_id, bits(item.values)))
            last = item
        elif cfg['on_reject'] == 'hold' and last is not None:
            out.append((item.stamp, last.frame_id, bits(last.values)))
    return out


def received_safe(run):
    out = []
    for m in run.safe:
        p, o = m.pose.position, m.pose.orientation
        out.append(((m.header.stamp.sec, m.header.stamp.nanosec),
                    m.header.frame_id,
                    bits((p.x, p.y, p.z, o.x, o.y, o.z, o.w))))
    return out


def test_filter_drop_forwards_only_accepted_finite_poses(run):
    by_stamp = {i.stamp: i for i in decodable(run)}
    for stamp, _, raw in received_safe(run):
        item = by_stamp.get(stamp)
        assert item is not None, f'pose_safe {stamp} matches no input'
        cfg = item.config
        if cfg['mode'] == 'filter' and cfg['on_reject'] == 'drop':
            assert item.status['verdict'] in ACCEPTED, (item.kind,
                                                        item.status)
            assert all(map(math.isfinite, struct.unpack('<7d', raw)))


def test_pose_safe_follows_the_forwarding_policy(run):
    # accepted: the command; flag_only: every command that could be
    # evaluated (an invalid one never goes out); otherwise, with hold: the
    # last forwarded pose with the rejected one's stamp
    got, want = received_safe(run), expected_safe(run)
    assert len(got) == len(want)
    assert got == want


def test_parameter_updates_are_applied_or_refused(run):
    for values, expected, got in run.updates:
        assert got == expected, values
    cfg, diag = run.config, run.diagnostics
    assert diag is not None, '/diagnostics never added up'
    assert diag['metric_name'] == cfg['metric']
    assert diag['mode'] == cfg['mode']
    metric = cfg['metric']
    assert float(diag['reject_band']) == pytest.approx(
        cfg[f'{metric}.reject_band'])
    assert float(diag['warn_band']) == pytest.approx(
        cfg[f'{metric}.warn_band'])
    assert float(diag['leave_factor']) == pytest.approx(cfg['leave_factor'])


def test_diagnostics_count_every_verdict(run):
    assert run.diagnostics is not None
    counted = {k[len('total_'):]: n - run.before.get(k, 0)
               for k, n in totals(run.diagnostics).items()}
    verdicts = [i.status['verdict'] for i in run.inputs] + \
        ['reject_invalid'] * run.empty_arrived + [run.sentinel,
                                                  run.final[0]['verdict']]
    assert counted == {v: verdicts.count(v) for v in counted}


def test_node_survives_and_exits_cleanly(run):
    assert run.alive
    assert len(run.final) == 1          # home: its verdict depends on where
    assert 'internal error' not in run.final[0].get('reason', '')
    assert run.rc == 0, run.stderr[-2000:]
    assert 'Traceback' not in run.stderr


def test_memory_stays_bounded(run):
    before, after = run.rss
    assert before > 0
    assert after - before < RSS_GROWTH_KB, f'RSS {before} -> {after} kB'
