"""The batched designer tools give the per-pose answers (issue 8).

Each batched path is compared with a pose-by-pose loop written here: the
core's own per-pose calls (``Mechanism.evaluate``, ``Mechanism.segment``,
``Guard.step``), and for the figures a det J from numpy's own Jacobian.
At least 10,000 poses each, crossing segments and rejected commands
included.
"""

import csv
import io
import json
import math

from fpm_guard.cli import main
from fpm_guard.cli import poses as pose_files
from fpm_guard.core import batch
from fpm_guard.core import Guard
from fpm_guard.core import GuardConfig
from fpm_guard.core import Mechanism
from helpers import unit_quaternion_matrix
import numpy as np
import pytest


@pytest.fixture(scope='module')
def mech():
    return Mechanism.from_file()


def _stream(n, seed=2):
    """Twists about z sweeping across 90 degrees (singular), with noise."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 6.0 * np.pi, n)
    deg = 60.0 + 40.0 * np.sin(s) + rng.normal(0.0, 0.3, n)
    h = np.radians(deg) / 2.0
    t = np.c_[rng.normal(0.0, 1e-4, (n, 2)), 0.3 + 0.01 * np.sin(3 * s)]
    q = np.c_[np.zeros((n, 2)), np.sin(h), np.cos(h)] * rng.uniform(
        0.5, 2.0, (n, 1))
    q[100] = [0.0, 0.0, 0.0, 0.0]           # invalid: zero quaternion
    t[200] = [np.nan, 0.0, 0.0]             # invalid: not finite
    q[300] = [0.0, 0.0, 1.0, 1e-9]          # invalid: half turn
    return t, q


def _random(n, seed=1):
    rng = np.random.default_rng(seed)
    t = np.c_[rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(0.2, 0.4, n)]
    axis = rng.normal(size=(n, 3))
    axis[:, 2] += 3.0
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    angle = rng.uniform(-2.0, 2.0, n)
    q = np.c_[axis * np.sin(angle / 2)[:, None], np.cos(angle / 2)]
    return t, q * rng.uniform(0.5, 2.0, (n, 1))


def _det_numpy(mech, t, q):
    """Return det J from numpy: rotation from the quaternion, J = [u; (P - t) x u]."""
    x, y, z, w = np.asarray(q) / np.linalg.norm(q)
    r = unit_quaternion_matrix((x, y, z, w))
    p = np.asarray(t) + mech.platform_points @ r.T
    u = p - mech.base_points
    return np.linalg.det(np.c_[u, np.cross(p - t, u)].T)


def test_batched_evaluation_is_the_per_pose_one_bit_for_bit(mech):
    t, q = _random(12000)
    t[9] = [0.0, 0.0, 1e300]
    q[5] = [0.0, 0.0, 0.0, 0.0]
    t[11] = [0.149784, 0.071495, 0.0]
    q[11] = [0.0, 0.0, 0.0, 1.0]               # leg 1 of zero length
    q[10001] = [0.0, 0.0, 0.0, 0.0]            # in a later block
    ev = batch.evaluate(mech, t, q)
    assert batch.BLOCK < len(t) and sorted(ev.errors) == [5, 9, 11, 10001]
    refused = 0
    for i in range(len(t)):
        try:
            e = mech.evaluate(tuple(t[i].tolist()), tuple(q[i].tolist()))
        except ValueError as exc:
            refused += 1
            assert not ev.ok[i] and ev.errors[i] == str(exc)
            continue
        assert ev.ok[i]
        assert (e.polynomial, e.det_j, e.det_normalized, e.polynomial_error,
                e.certain) == (ev.polynomial[i], ev.det_j[i],
                               ev.det_normalized[i], ev.polynomial_error[i],
                               ev.certain[i]), i
        assert e.x == tuple(ev.x[i]) and e.q == tuple(ev.q[i])
        assert e.lengths == tuple(ev.lengths[i])
    assert refused == 4
    for i in range(0, len(t), 997):            # against numpy's own det J
        if ev.ok[i]:
            assert ev.det_j[i] == pytest.approx(_det_numpy(mech, t[i], q[i]),
                                                rel=1e-9, abs=1e-18)


def _write_csv(path, t, q, header=True):
    rows = np.c_[t, q].tolist()
    with open(path, 'w') as f:
        if header:
            f.write('x,y,z,qx,qy,qz,qw\n')
        f.write(''.join(','.join(map(repr, r)) + '\n' for r in rows))


def _reference_poses(path):
    """Poses of a plain CSV pose file, read here with csv and float."""
    out = []
    with open(path, newline='') as f:
        for number, row in enumerate(csv.reader(f), 1):
            try:
                values = [float(c) for c in row]
            except ValueError:
                continue                        # the header
            out.append((number, values))
    return out


def test_chunked_reader_gives_the_lines_and_values(tmp_path, monkeypatch):
    monkeypatch.setattr(pose_files, 'BLOCK', 4096)
    monkeypatch.setattr(pose_files, 'FIRST_BLOCK', 512)
    t, q = _random(3000, seed=5)
    path = tmp_path / 'p.csv'
    _write_csv(path, t, q)
    chunks = list(pose_files.read_chunks(path, size=700))
    assert max(len(c) for c in chunks) <= 700
    lines = np.concatenate([c.lines for c in chunks])
    values = np.concatenate([np.c_[c.positions, c.orientations]
                             for c in chunks])
    ref = _reference_poses(path)
    assert lines.tolist() == [n for n, _ in ref]
    assert values.tolist() == [v for _, v in ref]
    # a bad line far into the file: the poses before it, then file:line
    text = path.read_text().splitlines()
    text[2500] = '0,0,0.3,0,0,x,1'
    text[2700] = ''
    path.write_text('\n'.join(text) + '\n')
    seen = []
    with pytest.raises(pose_files.InputError, match=r'p\.csv:2501: '
                       'expected 7 numbers'):
        for c in pose_files.read_chunks(path, size=700):
            seen.extend(c.lines.tolist())
    assert seen == list(range(2, 2501))


def test_check_poses_json_is_the_per_pose_as_dict(mech, tmp_path, capsys):
    t, q = _random(10000, seed=7)
    h = math.sin(math.radians(45))
    t[17], q[17] = [0.0, 0.0, 0.3], [0.0, 0.0, h, h]       # singular
    path = tmp_path / 'p.csv'
    _write_csv(path, t, q)
    assert main(['check', '--poses', str(path), '--json', '--quiet']) == 0
    rows = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert len(rows) == 10000
    for i in list(range(0, 10000, 41)) + [17]:
        e = mech.evaluate(tuple(t[i].tolist()), tuple(q[i].tolist()))
        ref = e.as_dict()
        row = rows[i]
        assert row['line'] == i + 2
        for key in ('position', 'orientation', 'det_j', 'det_normalized',
                    'polynomial', 'rodrigues', 'leg_lengths', 'rank',
                    'conditions', 'mechanism_type'):
            assert row[key] == ref[key], (i, key)
        assert row['certain'] == e.certain
        assert row['polynomial_error'] == e.polynomial_error
        scale = np.max(np.abs(ref['gradient']))
        assert np.allclose(row['gradient'], ref['gradient'], rtol=1e-9,
                           atol=1e-12 * scale)
        assert row['distance'] == pytest.approx(ref['distance'], rel=1e-9,
                                                abs=1e-15)
        assert row['min_singular_value'] == pytest.approx(
            ref['min_singular_value'], rel=1e-9, abs=1e-12)
        assert (row['twist'] is None) == (ref['twist'] is None)
    assert rows[17]['rank'] == 5 and rows[17]['twist'] is not None


def test_check_fields_and_csv(tmp_path, capsys):
    t, q = _random(50, seed=3)
    path = tmp_path / 'p.csv'
    _write_csv(path, t, q, header=False)
    assert main(['check', '--poses', str(path), '--json', '--fields',
                 'det_normalized,line']) == 0
    rows = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    assert all(set(r) == {'line', 'det_normalized'} for r in rows)
    assert main(['check', '--poses', str(path), '--csv', '--fields',
                 'position,det_j,twist,conditions']) == 0
    table = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(table) == 50 and float(table[3]['y']) == t[3, 1]
    assert list(table[0]) == ['x', 'y', 'z', 'det_j', 'conditions',
                              'twist_vx', 'twist_vy', 'twist_vz',
                              'twist_wx', 'twist_wy', 'twist_wz']
    assert float(table[3]['det_j']) == pytest.approx(
        _det_numpy(Mechanism.from_file(), t[3], q[3]), rel=1e-9)
    code = main(['check', '--poses', str(path), '--fields', 'volume'])
    assert code == 2 and "unknown field 'volume'" in capsys.readouterr().err


def test_trajectory_is_the_per_pose_segment_loop(mech, tmp_path, capsys):
    t, q = _stream(10000)
    keep = np.ones(len(t), dtype=bool)
    keep[[100, 200, 300]] = False              # trajectory refuses them
    t, q = t[keep], q[keep]
    path = tmp_path / 'traj.csv'
    _write_csv(path, t, q)
    code = main(['trajectory', '--poses', str(path), '--json', '--quiet'])
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    reported, summary = lines[:-1], lines[-1]['summary']
    ref = {}
    for k in range(len(t) - 1):
        check = mech.segment((t[k], q[k]), (t[k + 1], q[k + 1]))
        if check.crosses:
            ref[k] = check
    assert code == 1 and len(ref) > 10
    assert [r['segment'] for r in reported] == sorted(ref)
    for r in reported:
        check = ref[r['segment']]
        assert r['status'] == check.status
        assert r['crossings'] == check.crossings.tolist()
        assert r['lines'] == [r['segment'] + 2, r['segment'] + 3]
        assert r['start']['position'] == t[r['segment']].tolist()
    assert summary['crossing_segments'] == len(ref)
    assert summary['poses'] == len(t)
    worst = min(abs(mech.evaluate(a, b).det_normalized) for a, b in zip(t, q))
    assert summary['min_abs_det_normalized'] <= worst


CONFIGS = [GuardConfig(), GuardConfig(mode='flag_only'),
           GuardConfig(on_reject='hold'),
           GuardConfig(metric='det_raw', reject_band=1e-7, warn_band=2e-6),
           GuardConfig(allow_escape=False, check_segment=False),
           GuardConfig(reject_band=0.1, warn_band=0.5, leave_factor=1.5)]


@pytest.mark.parametrize('config', CONFIGS)
def test_replay_is_guard_step_pose_by_pose(config):
    t, q = _stream(10000)
    g = Guard(Mechanism.from_file(), config)
    ref = [g.step(tuple(a.tolist()), tuple(b.tolist())) for a, b in zip(t, q)]
    mech = Mechanism.from_file()
    replay = batch.Replay(mech, config)
    got = []
    for lo in range(0, len(t), 3000):
        ev = batch.evaluate(mech, t[lo:lo + 3000], q[lo:lo + 3000])
        chunk = replay.feed(ev)
        for i in range(len(ev)):
            v = chunk.details.get(i)
            if v is None:
                got.append((batch.VERDICTS[chunk.verdict[i]],
                            chunk.metric[i], 'forward',
                            (tuple(ev.raw_t[i]), tuple(ev.raw_q[i]))))
            else:
                got.append((v.verdict, v.metric,
                            ('forward', 'hold', 'drop')[chunk.action[i]],
                            v.forwarded))
    verdicts = [v.verdict for v in ref]
    assert {'reject_band', 'reject_crossing'} & set(verdicts)
    assert 'reject_crossing' in verdicts or config != GuardConfig()
    assert verdicts.count('reject_invalid') == 3
    assert replay.bulk > 1000
    for k, (v, (verdict, metric, action, sent)) in enumerate(zip(ref, got)):
        assert verdict == v.verdict, k
        assert metric == v.metric or (math.isnan(metric)
                                      and math.isnan(v.metric)), k
        want = 'drop' if v.forwarded is None else (
            'hold' if v.held else 'forward')
        assert action == want, k
        assert sent == v.forwarded, k


#: Limits around the stream of :func:`_hostile`: its calm part stays well
#: inside them (the bulk path), its bumps run into every kind.
LIMITS = {'leg_length': [0.30, 0.48], 'base_joint_angle': 51.3,
          'platform_joint_angle': 53,
          'position': {'min': [-0.015, -0.015, 0.29],
                       'max': [0.015, 0.015, 0.31]},
          'rotation': 97}

#: Bumps of :func:`_hostile`, in turn: what each pushes past its limit.
BUMPS = ('z_up', 'x_out', 'twist', 'z_down', 'tilt', 'y_out')


def _limited(extra=None):
    from fpm_guard.core.limits import Limits
    m = Mechanism.from_file()
    m.limits = Limits.from_mechanism(dict(LIMITS, **(extra or {})), m)
    return m


def _qmul(a, b):
    """Hamilton products of rows of quaternions (x, y, z, w)."""
    x1, y1, z1, w1 = a.T
    x2, y2, z2, w2 = b.T
    return np.c_[w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                 w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                 w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                 w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2]


def _hostile(n, seed=5, width=40, every=800, first=400):
    """Calm twists about z inside :data:`LIMITS`, with a bump every 800.

    Each bump (``width`` commands, a half sine) pushes one figure past its
    limit and back (:data:`BUMPS`): the height up and down (the box, the
    strokes), x and y out of the box, a tilt (the platform joints), and a
    twist to 100 degrees (across the Fichter singularity at 90, then past
    the strokes, the base joints and the rotation from home).  So most
    commands are clear of every limit and a few hundred are not.
    """
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 6.0 * np.pi, n)
    deg = 45.0 + 20.0 * np.sin(s) + rng.normal(0.0, 0.3, n)
    t = np.c_[rng.normal(0.0, 1e-4, (n, 2)), 0.3 + 0.003 * np.sin(3 * s)]
    tilt = np.zeros(n)
    bump = np.sin(np.pi * np.arange(width) / (width - 1))
    for k, start in enumerate(range(first, n - width, every)):
        w = slice(start, start + width)
        kind = BUMPS[k % len(BUMPS)]
        if kind in ('z_up', 'z_down'):
            t[w, 2] += (0.016 if kind == 'z_up' else -0.016) * bump
        elif kind in ('x_out', 'y_out'):
            t[w, 0 if kind == 'x_out' else 1] += 0.025 * bump
        elif kind == 'twist':
            deg[w] += (100.0 - deg[w]) * bump
        else:
            tilt[w] += 25.0 * bump
    h = np.radians(tilt) / 2.0
    q = _qmul(np.c_[np.sin(h), np.zeros((n, 2)), np.cos(h)],
              np.c_[np.zeros((n, 2)), np.sin(np.radians(deg) / 2.0),
                    np.cos(np.radians(deg) / 2.0)])
    q *= rng.uniform(0.5, 2.0, (n, 1))
    q[100] = [0.0, 0.0, 0.0, 0.0]           # invalid: zero quaternion
    t[200] = [np.nan, 0.0, 0.0]             # invalid: not finite
    q[300] = [0.0, 0.0, 1.0, 1e-9]          # invalid: half turn
    return t, q


def _replayed(mech, config, t, q, size=3000):
    """Return what :class:`batch.Replay` says of every command, in order.

    Rows decided in bulk carry no codes, no fraction and no limits (as the
    guard's ``pass`` and ``flag``).
    """
    replay = batch.Replay(mech, config)
    got = []
    for lo in range(0, len(t), size):
        ev = batch.evaluate(mech, t[lo:lo + size], q[lo:lo + size])
        chunk = replay.feed(ev)
        for i in range(len(ev)):
            v = chunk.details.get(i)
            action = ('forward', 'hold', 'drop')[chunk.action[i]]
            if v is None:
                got.append((batch.VERDICTS[chunk.verdict[i]],
                            chunk.metric[i], action,
                            (tuple(ev.raw_t[i]), tuple(ev.raw_q[i])), (),
                            None, ()))
            else:
                assert batch.VERDICTS[chunk.verdict[i]] == v.verdict
                got.append((v.verdict, v.metric, action, v.forwarded,
                            v.codes, v.executable_fraction, v.limits))
    return replay, got


def _stepped(mech, config, t, q):
    """Return what :meth:`Guard.step` says of every command, in order."""
    g = Guard(mech, config)
    return [g.step(tuple(a.tolist()), tuple(b.tolist())) for a, b in zip(t, q)]


def _same(ref, got):
    """Assert that every row of a replay is the guard's verdict."""
    for k, (v, row) in enumerate(zip(ref, got)):
        verdict, metric, action, sent, codes, fraction, limits = row
        assert verdict == v.verdict, k
        assert metric == v.metric or (math.isnan(metric)
                                      and math.isnan(v.metric)), k
        want = 'drop' if v.forwarded is None else (
            'hold' if v.held else 'forward')
        assert action == want, k
        assert sent == v.forwarded, k
        assert (codes, fraction, limits) == (
            v.codes, v.executable_fraction, v.limits), k


LIMIT_CONFIGS = [GuardConfig(), GuardConfig(on_reject='clamp'),
                 GuardConfig(on_reject='hold'),
                 GuardConfig(mode='flag_only'),
                 GuardConfig(on_reject='clamp', check_segment=False),
                 GuardConfig(on_reject='clamp', allow_escape=False)]


@pytest.mark.parametrize('config', LIMIT_CONFIGS)
def test_replay_with_limits_and_clamp_is_guard_step(config):
    t, q = _hostile(10000)
    ref = _stepped(_limited(), config, t, q)
    # chunks of 2810: a chunk ends inside the bump at 2800
    replay, got = _replayed(_limited(), config, t, q, size=2810)
    verdicts = [v.verdict for v in ref]
    families = {c.partition(':')[0] for v in ref for c in v.codes}
    assert {'leg_length_max', 'leg_length_min', 'base_joint_angle',
            'platform_joint_angle', 'position_max', 'position_min',
            'rotation', 'invalid'} <= families
    assert verdicts.count('reject_invalid') == 3
    if config.check_segment:
        assert 'crossing' in families       # the Fichter twist, inside
    if config.mode == 'filter':
        assert verdicts.count('reject_limits') > 50
    if config.on_reject == 'clamp':
        clamps = [v for v in ref if v.verdict == 'clamp']
        assert len(clamps) > 15
        assert all(v.clamped and 0.0 < v.executable_fraction < 1.0
                   for v in clamps)
        held = [v for v in ref if v.held]
        assert held and all(v.executable_fraction == 0.0 for v in held
                            if v.verdict != 'reject_invalid')
    # most commands in bulk, a few hundred by the guard itself
    assert replay.bulk > 9000
    assert 150 < len(t) - replay.bulk < 1000
    _same(ref, got)


def test_replay_with_step_limits_is_guard_step():
    t, q = _hostile(1500, seed=6, every=300, first=100)
    extra = {'step': {'translation': 0.0015, 'rotation': 1.5}}
    config = GuardConfig(on_reject='clamp')
    ref = _stepped(_limited(extra), config, t, q)
    _, got = _replayed(_limited(extra), config, t, q, size=500)
    codes = {c for v in ref for c in v.codes}
    assert {'step_rotation', 'step_translation'} <= codes
    assert 'clamp' in {v.verdict for v in ref}
    _same(ref, got)


def _write_bag(path, t, q, frame='base'):
    from fpm_guard.ros.client import pose_msg
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/pose_cmd', 'geometry_msgs/msg/PoseStamped',
                                typestore=typestore)
        for k, (a, b) in enumerate(zip(t.tolist(), q.tolist())):
            f = frame if k % 7 else 'base_link_long_name'
            w.write(conn, 1000 + k, serialize_message(pose_msg(a, b, f,
                                                               1000 + k)))


def test_cdr_decoding_is_the_deserializer(tmp_path):
    pytest.importorskip('rosbags')
    from fpm_guard.cli import bag
    t, q = _random(300, seed=9)
    path = tmp_path / 'run'
    _write_bag(path, t, q)
    fast = list(bag._read_bag(path, '/pose_cmd'))
    slow = list(bag._read_bag(path, '/pose_cmd', fast=False))
    assert len(fast) == len(slow) == 1
    for a, b in zip(fast[0], slow[0]):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert fast[0][1][0] == 'base_link_long_name' and fast[0][1][1] == 'base'


def test_bag_command_is_guard_step(tmp_path, capsys):
    pytest.importorskip('rosbags')
    t, q = _stream(10000, seed=4)
    path = tmp_path / 'run'
    _write_bag(path, t, q)
    argv = ['bag', str(path), '--json', '--quiet', '--on-reject', 'hold',
            '--expected-frame-id', 'base']
    code = main(argv)
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    g = Guard(Mechanism.from_file(), GuardConfig(on_reject='hold',
                                                 expected_frame_id='base'))
    for k, (a, b) in enumerate(zip(t.tolist(), q.tolist())):
        frame = 'base' if k % 7 else 'base_link_long_name'
        v = g.step(tuple(a), tuple(b), frame)
        line = lines[k]
        assert (line['verdict'], line['reason']) == (v.verdict, v.reason), k
        assert (line['codes'], line['executable_fraction']) == (
            list(v.codes), v.executable_fraction), k
        sent = line['forwarded']
        assert (sent is None) == (v.forwarded is None), k
        if sent is not None:
            assert (tuple(sent['position']), tuple(sent['orientation'])) \
                == v.forwarded
    assert code == 1 and lines[-1]['summary']['messages'] == 10000
    assert lines[-1]['summary']['counts']['reject_invalid'] >= 1428


def test_bag_command_with_limits_and_clamp_is_guard_step(tmp_path, capsys):
    pytest.importorskip('rosbags')
    from fpm_guard.core import geometry_dir
    text = (geometry_dir() / 'demo_hexapod.yaml').read_text()
    text = text.partition('\nlimits:')[0] + '\n'       # the demo's own off
    geometry = tmp_path / 'g.yaml'
    geometry.write_text(text + f'limits: {json.dumps(LIMITS)}\n')
    t, q = _hostile(2000, every=300, first=150)
    path = tmp_path / 'run'
    _write_bag(path, t, q)
    code = main(['bag', str(path), '--geometry', str(geometry), '--json',
                 '--quiet', '--on-reject', 'clamp'])
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    g = Guard(Mechanism.from_file(geometry), GuardConfig(on_reject='clamp'))
    families = {}
    for k, (a, b) in enumerate(zip(t.tolist(), q.tolist())):
        frame = 'base' if k % 7 else 'base_link_long_name'
        v = g.step(tuple(a), tuple(b), frame)
        line = lines[k]
        assert (line['verdict'], line['reason'], line['codes'],
                line['executable_fraction']) == (
                    v.verdict, v.reason, list(v.codes),
                    v.executable_fraction), k
        assert [tuple(d.values()) for d in line['limits']] == [
            tuple(x) for x in v.limits], k
        sent = line['forwarded']
        assert (sent is None) == (v.forwarded is None), k
        if sent is not None:
            assert (tuple(sent['position']), tuple(sent['orientation'])) \
                == v.forwarded, k
        for c in v.codes:
            families[c.partition(':')[0]] = families.get(
                c.partition(':')[0], 0) + 1
    summary = lines[-1]['summary']
    assert code == 1 and summary['messages'] == 2000
    assert summary['codes'] == dict(sorted(families.items()))
    assert summary['counts']['clamp'] > 5 and 'rotation' in families


def test_batched_elimination_is_det_floats_bit_for_bit():
    from fpm_guard.core.jacobian import det_floats_loop
    rng = np.random.default_rng(11)
    n = 3000
    a = rng.normal(size=(n, 6, 6))
    a[:300, 2, 3] = 0.0                      # zero multipliers
    a[300:600] = np.round(a[300:600])        # ties of |pivot|, exact zeros
    a[600:700, :, 1] = 0.0                   # a zero pivot column
    a[700:800, 0] = -a[700:800, 1]           # equal |values| in a column
    a[800:900, 3, 3] = -0.0
    cols = [[a[:, i, j].copy() for j in range(6)] for i in range(6)]
    det, bad = batch._eliminate(cols)
    assert bad[600:700].all() and bad.sum() < 400
    for k in range(n):
        ref = det_floats_loop(a[k].tolist())
        if bad[k]:
            continue
        assert np.float64(ref).tobytes() == det[k].tobytes(), k


def test_segment_clear_many_implies_the_poses_at_its_ends():
    # trajectory and Replay ask Limits.clear_many once per step: a step
    # proved inside proves its two poses (the pose test with less slack)
    mech = _limited()
    limits = mech.limits
    t, q = _hostile(6000, seed=9, every=200, first=50)
    ev = batch.evaluate(mech, t, q)
    v = batch.ends(ev)
    pose = limits.clear_many(ev.t, ev.x)
    seg = limits.clear_many(v[:-1, :3], v[:-1, 3:], v[1:, :3], v[1:, 3:])
    assert 0.5 < seg.mean() < 0.98 and 0.5 < pose.mean() < 0.99
    assert not np.any(seg & ~pose[:-1]) and not np.any(seg & ~pose[1:])
    # each proved pose inside by the per-pose test too
    for i in np.flatnonzero(pose)[::97].tolist():
        assert limits.violations(tuple(ev.t[i]), tuple(ev.x[i])) == []


def _jn_numpy(mech, t, q):
    """Return J_n from numpy: unit leg vectors and their moments over L."""
    x, y, z, w = np.asarray(q) / np.linalg.norm(q)
    r = unit_quaternion_matrix((x, y, z, w))
    p = np.asarray(t) + mech.platform_points @ r.T
    u = p - mech.base_points
    n = u / np.linalg.norm(u, axis=1)[:, None]
    return np.c_[n, np.cross(p - t, n) / mech.characteristic_length]


def test_classify_screen_near_the_singularity(mech):
    # a sweep across the twist singularity, 1e-7 deg steps near it
    h = np.radians(np.r_[np.linspace(60.0, 120.0, 1500),
                         90.0 + np.linspace(-1e-4, 1e-4, 1500)]) / 2.0
    q = np.c_[np.zeros((len(h), 2)), np.sin(h), np.cos(h)]
    t = np.tile([0.0, 0.0, 0.3], (len(h), 1))
    ev = batch.evaluate(mech, t, q)
    rows = np.flatnonzero(ev.ok)
    plain, sigma = batch.classify_screen(ev, rows)
    assert 0 < (~plain).sum() < len(rows) and plain.sum() > 1000
    for k, i in enumerate(rows.tolist()):
        ref = np.linalg.svd(_jn_numpy(mech, t[i], q[i]), compute_uv=False)
        assert sigma[k] == pytest.approx(ref[-1], rel=1e-9, abs=1e-13), i
        if plain[k]:
            assert ref[-1] > 1e-6 * ref[0], i
            if k % 10 == 0:
                d = ev.pose_evaluation(i).as_dict()
                assert d['rank'] == 6 and d['conditions'] == [], i


@pytest.mark.parametrize('fields', [None, 'line,det_j,certain,limits',
                                    'position,rank,twist,gradient'])
@pytest.mark.parametrize('form', ['--json', '--csv'])
def test_check_fast_rows_are_the_dict_rows(tmp_path, capsys, monkeypatch,
                                           fields, form):
    # the preformatted path (plain rows from columns, orjson per run) and
    # one dict per row give the same bytes, rows with limits found and
    # singular rows (the per-pose classification) included
    pytest.importorskip('orjson')
    from fpm_guard.cli import check
    from fpm_guard.core import geometry_dir
    text = (geometry_dir() / 'demo_hexapod.yaml').read_text()
    text = text.partition('\nlimits:')[0] + '\n'       # the demo's own off
    geometry = tmp_path / 'g.yaml'
    geometry.write_text(text + f'limits: {json.dumps(LIMITS)}\n')
    t, q = _hostile(3000, seed=4, every=300, first=100)
    keep = np.ones(len(t), dtype=bool)
    keep[[100, 200, 300]] = False              # check refuses them
    t, q = t[keep], q[keep]
    h = math.sin(math.radians(45))
    t[7], q[7] = [0.0, 0.0, 0.3], [0.0, 0.0, h, h]        # singular
    path = tmp_path / 'p.csv'
    _write_csv(path, t, q)
    argv = ['check', '--poses', str(path), '--geometry', str(geometry),
            form, '--quiet'] + (['--fields', fields] if fields else [])
    out = {}
    for fast in (True, False):
        monkeypatch.setattr(check, 'FAST_JSON', fast)
        code = main(argv)
        got = capsys.readouterr()
        out[fast] = got.out
        assert code == 0, got.err
    assert out[True] == out[False]
    if form == '--csv':
        table = list(csv.DictReader(io.StringIO(out[True])))
        assert len(table) == len(t)
        assert [float(r['det_j']) for r in table[:50]] == pytest.approx(
            [_det_numpy(Mechanism.from_file(), a, b)
             for a, b in zip(t[:50], q[:50])], rel=1e-9) \
            if 'det_j' in table[0] else True
        return
    rows = [json.loads(ln) for ln in out[True].splitlines()]
    assert len(rows) == len(t)
    if fields is None or 'limits' in fields:
        assert 50 < sum(bool(r['limits']) for r in rows) < len(t) - 1000
    if fields is None or 'rank' in fields:
        assert rows[7]['rank'] == 5 and rows[7]['twist'] is not None
    if fields:
        assert all(list(r) == [f for f in check.FIELDS
                               if f in fields.split(',')] for r in rows)


def _write_mixed_bag(path, t, q, stamps, compress=False):
    """Write PoseStamped on /pose_cmd, Pose on /pose, PoseStamped on /other."""
    from fpm_guard.ros.client import pose_msg
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
    from rosbags.typesys import get_typestore, Stores
    typestore = get_typestore(Stores.ROS2_JAZZY)
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        cmd = w.add_connection('/pose_cmd', 'geometry_msgs/msg/PoseStamped',
                               typestore=typestore)
        bare = w.add_connection('/pose', 'geometry_msgs/msg/Pose',
                                typestore=typestore)
        other = w.add_connection('/other', 'geometry_msgs/msg/PoseStamped',
                                 typestore=typestore)
        for k, (a, b) in enumerate(zip(t.tolist(), q.tolist())):
            msg = pose_msg(a, b, 'base' if k % 5 else 'b' * (k % 13),
                           stamps[k])
            w.write(cmd, stamps[k], serialize_message(msg))
            if k % 3 == 0:
                w.write(bare, stamps[k], serialize_message(msg.pose))
            if k % 4 == 0:
                w.write(other, stamps[k] + 1, serialize_message(msg))


@pytest.mark.parametrize('compress,order,n', [(False, 'sorted', 15000),
                                              (True, 'sorted', 15000),
                                              (False, 'local', 3000),
                                              (False, 'shuffled', 15000)])
def test_mcap_reader_is_rosbags(tmp_path, monkeypatch, compress, order, n):
    # the direct MCAP reader gives rosbags' messages in rosbags' order:
    # several topics and frames, zstd chunks, equal stamps, stamps out of
    # order within a chunk (local: 3,000 messages, one chunk); shuffled:
    # the chunks overlap in time, and rosbags reads the bag
    pytest.importorskip('rosbags')
    from fpm_guard.cli import bag
    monkeypatch.setattr(bag, 'CHUNK', 1000)
    rng = np.random.default_rng(3)
    t, q = _random(n, seed=12)
    stamps = np.arange(n) // 3 * 1000 + 10**9          # ties
    if order == 'local':
        stamps = stamps + rng.integers(-600, 600, n)
    elif order == 'shuffled':
        stamps = rng.permutation(stamps)
    path = tmp_path / 'run'
    _write_mixed_bag(path, t, q, stamps.tolist(), compress)
    taken = []
    real = bag._read_mcap

    def spy(*args):
        for item in real(*args):
            taken.append(len(item[0]))
            yield item
    monkeypatch.setattr(bag, '_read_mcap', spy)
    for topic in ('/pose_cmd', '/pose'):
        got, want = ([np.concatenate([np.asarray(
            c[k] if c[k] is not None else [None] * len(c[0]),
            dtype=object if k == 1 else None) for c in chunks])
            for k in range(4)]
            for chunks in (list(bag._read_bag(path, topic)),
                           list(bag._read_bag(path, topic, fast=False))))
        assert len(got[0]) == (n if topic == '/pose_cmd' else (n + 2) // 3)
        for a, b in zip(got, want):
            assert np.array_equal(a, b)
        if topic == '/pose_cmd':
            assert 'base' in set(got[1]) and '' in set(got[1])
    assert (sum(taken) == n + (n + 2) // 3) == (order != 'shuffled')
    if order == 'sorted':                   # several chunks merged
        mcap = bag._Mcap(bag._mcap_file(path), '/pose_cmd')
        assert len(mcap.chunks) > 1
        mcap.close()
    if order == 'local':
        assert np.any(np.diff(stamps) < 0)
    with pytest.raises(bag.InputError, match='no topic /nothing'):
        list(bag._read_bag(path, '/nothing'))


def _plain_fields(rng, n):
    """Decimal fields in many spellings, each with its ``float``."""
    v = rng.normal(size=n) * 10.0 ** rng.integers(-30, 30, n)
    out = []
    for k, x in enumerate(v.tolist()):
        style = k % 9
        if style == 0:
            s = repr(x)
        elif style == 1:
            s = f'{x:.{k % 20}e}'
        elif style == 2:
            s = f'{x:.{k % 25}f}'
        elif style == 3:
            s = f'{x:.{1 + k % 25}g}'.upper()
        elif style == 4:                # integers and long digit strings
            s = str(rng.integers(0, 10 ** 18)) + '0' * (k % 8)
        elif style == 5:                # leading zeros, signs, bare points
            s = ('+' if k % 2 else '-') + '000' + f'{abs(x):.9f}'
            s = s.rstrip('0') if k % 4 == 1 else s
        elif style == 6:
            s = '.' + str(rng.integers(0, 10 ** 17)).rjust(17, '0')
        elif style == 7:                # exponents at the fast paths' edges
            s = f'{rng.integers(1, 10 ** 16)}e{rng.integers(-30, 31):+d}'
        else:                           # 'E', exponents with a zero
            m, e = f'{x:.3e}'.split('e')
            s = m + ('e' if k % 2 else 'E') + e[0] + '0' + e[1:]
        out.append(s)
    # halfway cases and their neighbours, zeros, the range's edges
    out += ['9007199254740993', '9007199254740992.5', '9007199254740995',
            '2.2250738585072014e-308', '1e-310', '1.7976931348623157e308',
            '0', '-0', '-0.0', '0.0e5', '5.', '.5', '1e22', '1e23',
            '123456789012345678901234', '0.1000000000000000055511151231257827',
            '4.35679719185166e-05', '1e0000', '1E-0004', '+7']
    out += [f'{m}e{e}' for m in ('9007199254740993', '18014398509481985')
            for e in (-27, -26, -23, -22, 0, 5, 22, 27, 28)]
    return out


def test_plain_csv_parser_is_float():
    rng = np.random.default_rng(13)
    fields = _plain_fields(rng, 20000)
    fields += fields[:(-len(fields)) % 7]
    lines = [','.join(fields[i:i + 7]) for i in range(0, len(fields), 7)]
    block = ('\n'.join(lines) + '\n').encode()
    if not pose_files._tables()[3]:
        pytest.skip('no x87 long double here: numpy.loadtxt parses')
    got = pose_files._plain_csv(block, len(lines))
    want = np.array([float(f) for f in fields]).reshape(-1, 7)
    assert got.tobytes() == want.tobytes()
    for bad in ('1.2.3', '1e5e5', '--1', '1-', '+', '.', 'e5', '1e', '1e+',
                '1e12345', '1.e', '1+1', '', '0x10'):
        line = ','.join(['1.0'] * 6 + [bad]) + '\n'
        assert pose_files._plain_csv(line.encode() * 3, 3) is None, bad
    six = ('1,2,3,4,5,6\n1,2,3,4,5,6,7,8\n').encode()
    assert pose_files._plain_csv(six, 2) is None


def _lz4_copy(source, target):
    """Copy a rosbag2 MCAP folder with every chunk recompressed by lz4.

    Only the chunk records change (the summary's offsets go stale: the
    direct reader walks the records and never reads them).
    """
    import shutil
    import struct
    import lz4.frame
    shutil.copytree(source, target)
    file = next(target.glob('*.mcap'))
    data = file.read_bytes()
    out, at = [data[:8]], 8
    while at < len(data) - 8:
        op, size = struct.unpack_from('<BQ', data, at)
        body = data[at + 9:at + 9 + size]
        if op == 0x06:
            head = body[:28]
            n, = struct.unpack_from('<I', body, 28)
            length, = struct.unpack_from('<Q', body, 32 + n)
            records = body[40 + n:40 + n + length]
            packed = lz4.frame.compress(records)
            body = head + struct.pack('<I', 3) + b'lz4' + struct.pack(
                '<Q', len(packed)) + packed
        out.append(struct.pack('<BQ', op, len(body)) + body)
        at += 9 + size
    out.append(data[-8:])
    file.write_bytes(b''.join(out))


def test_mcap_reader_lz4_chunks(tmp_path, monkeypatch):
    pytest.importorskip('rosbags')
    pytest.importorskip('lz4')
    from fpm_guard.cli import bag
    n = 12000
    t, q = _random(n, seed=14)
    path = tmp_path / 'run'
    _write_mixed_bag(path, t, q, (np.arange(n) * 1000).tolist())
    _lz4_copy(path, tmp_path / 'lz4')
    mcap = bag._Mcap(bag._mcap_file(tmp_path / 'lz4'), '/pose_cmd')
    assert len(mcap.chunks) > 1 and {c[4] for c in mcap.chunks} == {'lz4'}
    mcap.close()
    taken = []
    real = bag._read_mcap

    def spy(*args):
        for item in real(*args):
            taken.append(len(item[0]))
            yield item
    monkeypatch.setattr(bag, '_read_mcap', spy)
    got = list(bag._read_bag(tmp_path / 'lz4', '/pose_cmd'))
    assert sum(taken) == n                  # read by the direct reader
    want = list(bag._read_bag(path, '/pose_cmd', fast=False))
    for k in range(4):
        a = np.concatenate([np.asarray(c[k], dtype=object if k == 1
                                       else None) for c in got])
        b = np.concatenate([np.asarray(c[k], dtype=object if k == 1
                                       else None) for c in want])
        assert np.array_equal(a, b)
