"""The guard's decision logic in the core, without ROS."""

import math

from fpm_guard.core import Mechanism
from fpm_guard.core.guard import Guard
from fpm_guard.core.guard import GuardConfig
from helpers import twist
from helpers import unit_quaternion_matrix
import numpy as np
import pytest


def run(guard, angles):
    out = []
    for a in angles:
        v = guard.assess(*twist(a))
        if v.accepted:
            guard.commit(v)
        out.append(v.verdict)
    return out


@pytest.fixture(scope='module')
def mech():
    """Return the demo mechanism (nothing here changes it: one per module)."""
    return Mechanism.from_file()


def test_verdict_sequence(mech):
    g = Guard(mech)
    assert run(g, [0, 60, 85, 90, 95, 80, 75]) == [
        'pass', 'pass', 'flag', 'reject_band', 'reject_crossing', 'flag',
        'pass']


def test_escape_and_config_change_keep_the_last_pose(mech):
    g = Guard(mech)
    run(g, [80])
    g.config = g.config.updated(reject_band=0.5, warn_band=1.0)
    assert g.last is not None
    assert run(g, [75, 77]) == ['escape', 'reject_band']
    g.config = g.config.updated(allow_escape=False)
    assert run(g, [74]) == ['reject_band']


def test_metric_choice(mech):
    e = mech.evaluate(*twist(80))
    for metric, value in (('det_normalized', abs(e.det_normalized)),
                          ('det_raw', abs(e.det_j)),
                          ('distance', e.distance)):
        g = Guard(mech, GuardConfig(metric=metric))
        assert g.assess(*twist(80)).metric == pytest.approx(value)


def test_frame_check(mech):
    g = Guard(mech, GuardConfig(expected_frame_id='base'))
    assert g.assess(*twist(0), 'base').verdict == 'pass'
    v = g.assess(*twist(0), 'world')
    assert v.verdict == 'reject_invalid' and "'world'" in v.reason
    assert g.assess(*twist(0)).verdict == 'pass'      # no frame to check


@pytest.mark.parametrize('changes,match', [
    ({'warn_band': 0.001}, 'warn_band'),
    ({'reject_band': -1.0}, 'reject_band must be >= 0'),
    ({'leave_factor': 0.9}, 'leave_factor must be >= 1'),
    ({'metric': 'volume'}, 'metric must be one of'),
    ({'mode': 'x'}, 'mode must be one of'),
    ({'on_reject': 'x'}, 'on_reject must be one of'),
    ({'reject_band': math.nan}, 'finite'),
    ({'colour': 1}, "unknown setting 'colour'"),
])
def test_invalid_settings(changes, match):
    with pytest.raises(ValueError, match=match):
        GuardConfig().updated(**changes)


def test_guard_segment_and_trajectory_agree_on_every_step(tmp_path):
    """One step check: the guard, ``segment`` and ``trajectory`` agree.

    On the demo geometry without its limits (the twists go past its joint
    cones): the singularity check alone.
    """
    from fpm_guard import cli
    from fpm_guard.core.loading import read_geometry
    import numpy as np
    import yaml
    data, _ = read_geometry()
    data = {k: v for k, v in data.items() if k != 'limits'}
    mech = Mechanism.from_dict(data)
    free = tmp_path / 'free.yaml'
    free.write_text(yaml.safe_dump(data))
    rng = np.random.default_rng(21)
    cfg = GuardConfig(reject_band=0.0, warn_band=0.0, allow_escape=False)
    rows = []
    for k in range(60):
        start = twist(rng.uniform(-120, 120), rng.uniform(0.25, 0.35))
        end = twist(rng.uniform(-120, 120), rng.uniform(0.25, 0.35))
        g = Guard(mech, cfg)
        first = g.step(*start)
        if first.forwarded is None:
            continue
        verdict = g.step(*end).verdict
        if verdict == 'reject_band':
            continue            # the end itself is undecidable
        crosses = mech.segment(start, end).crosses
        assert crosses == (verdict == 'reject_crossing'), (start, end)
        rows.append((start, end, crosses))
    assert 10 < sum(c for *_, c in rows) < len(rows)
    for start, end, crosses in rows[:12]:
        path = tmp_path / 'two.csv'
        path.write_text(''.join(','.join(map(str, (*p, *q))) + '\n'
                                for p, q in (start, end)))
        code = cli.main(['trajectory', '--geometry', str(free), '--poses',
                         str(path), '--json'],
                        out=open(tmp_path / 'out.jsonl', 'w'))
        assert code == (1 if crosses else 0)


def test_step_never_raises_and_reads_its_inputs_once(mech):
    for mode in ('filter', 'flag_only'):
        g = Guard(mech, GuardConfig(mode=mode))
        for pose in (([10 ** 400, 0, 0], [0, 0, 0, 1]),
                     ([0, 0, 0.3], [10 ** 400, 0, 0, 1]),
                     (None, [0, 0, 0, 1]), ([0, 0, 0.3], 'abcd'),
                     ([0, 0], [0, 0, 0, 1])):
            v = g.step(*pose)
            assert v.verdict == 'reject_invalid' and v.forwarded is None
        v = g.step(iter([0.0, 0.0, 0.3]), iter([0.0, 0.0, 0.0, 1.0]))
        assert v.verdict == 'pass'
        assert v.forwarded == ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))


def test_flag_only_never_forwards_an_invalid_command(mech):
    """The next filter step starts from what was really sent (attack)."""
    g = Guard(mech)
    assert g.step(*twist(0)).verdict == 'pass'
    g.config = g.config.updated(mode='flag_only')
    w = 5e-7                                    # a half turn about z
    v = g.step((0.0, 0.0, 0.3), (0.0, 0.0, math.sqrt(1 - w * w), w))
    assert v.verdict == 'reject_invalid' and v.forwarded is None
    v = g.step(*twist(89.99))               # rejected, evaluated: goes out
    assert v.verdict == 'reject_band' and v.forwarded is not None
    g.config = g.config.updated(mode='filter', on_reject='hold')
    v = g.step(*twist(100))                 # from 89.99 deg: crosses 90
    assert v.verdict in ('reject_band', 'reject_crossing')
    assert v.held and v.forwarded == tuple(map(tuple, twist(89.99)))


@pytest.mark.parametrize('geometry', ['demo_hexapod.yaml', 'hexapod_6_4.yaml'])
def test_default_bands_give_home_the_same_verdict_with_every_metric(
        geometry):
    from fpm_guard.core import geometry_dir
    from fpm_guard.core.guard import default_bands
    from fpm_guard.core.guard import METRICS
    m = Mechanism.from_file(geometry_dir() / geometry)
    bands = default_bands(m)
    e = m.evaluate(m.home_position, m.home_orientation)
    values = {'det_normalized': abs(e.det_normalized),
              'det_raw': abs(e.det_j), 'distance': e.distance}
    seen = set()
    for metric in METRICS:
        reject, warn = bands[metric]
        assert 0.0 < reject < warn < values[metric]
        # the same fraction of the home value as det_normalized's bands
        assert reject / values[metric] == pytest.approx(
            0.02 / values['det_normalized'], rel=5e-3)
        config = GuardConfig(metric=metric, reject_band=reject,
                             warn_band=warn)
        seen.add(Guard(m, config).step(m.home_position.tolist(),
                                       m.home_orientation.tolist()).verdict)
    assert seen == {'pass'}


def test_verdicts_carry_codes(mech):
    g = Guard(mech)
    assert g.step((math.nan, 0, 0.3), (0, 0, 0, 1)).codes == (
        'invalid:non_finite',)
    assert g.step((0, 0, 0.3), (0, 0, 0, 0)).codes == (
        'invalid:zero_quaternion',)
    assert g.step((0, 0, 0.3), (0, 0, 1, 0)).codes == ('invalid:half_turn',)
    assert g.step((0, 0, 0.3), (0, 0, 0, 1)).codes == ()
    v = g.step(*twist(100))
    assert v.verdict == 'reject_crossing' and v.codes == ('crossing:crossing',)


def test_two_guards_on_one_mechanism_keep_their_own_certificates(mech):
    near, far = Guard(mech), Guard(mech)
    assert near.certificate is not far.certificate
    lone = Guard(Mechanism.from_file())          # the same stream, alone

    for k in range(60):             # interleaved: the boxes differ
        a = near.step(*twist(0.5 * k))
        b = far.step(*twist(85.0 - 0.2 * k, 0.33))
        c = lone.step(*twist(0.5 * k))
        assert a.verdict == c.verdict and a.codes == c.codes
        assert b.accepted


# -- limits and clamp (issue 9) ---------------------------------------------

def _limited_mechanism():
    import yaml
    from fpm_guard.core import default_geometry_path
    data = yaml.safe_load(default_geometry_path().read_text())
    data['limits'] = {'leg_length': [0.28, 0.36],
                      'position': {'min': [-0.05, -0.05, 0.25],
                                   'max': [0.05, 0.05, 0.35]},
                      'step': {'translation': 0.05}}
    return Mechanism.from_dict(data)


def _legs(mech, position, orientation):
    """Leg lengths from the quaternion, written here (not the core's)."""
    x, y, z, w = np.asarray(orientation, dtype=float) / np.linalg.norm(
        orientation)
    r = unit_quaternion_matrix((x, y, z, w))
    p = np.asarray(position) + mech.platform_points @ r.T
    return np.linalg.norm(p - mech.base_points, axis=1)


def test_reject_limits_at_the_pose_and_along_the_step():
    from fpm_guard.core.guard import GuardConfig
    mech = _limited_mechanism()
    guard = Guard(mech, GuardConfig())
    q = (0.0, 0.0, 0.0, 1.0)
    assert guard.step((0.0, 0.0, 0.30), q).verdict == 'pass'
    v = guard.step((0.0, 0.0, 0.36), q)             # legs 0.39, z 0.36
    assert v.verdict == 'reject_limits' and v.forwarded is None
    assert 'position_max:z' in v.codes and 'step_translation' in v.codes
    assert all(c.startswith('leg_length_max:') or c.startswith('position')
               or c.startswith('step') for c in v.codes)
    v = guard.step((0.0, 0.0, 0.24), q)             # step 0.06 too
    assert 'step_translation' in v.codes and 'position_min:z' in v.codes
    assert np.all(_legs(mech, (0.0, 0.0, 0.315), q) < 0.36)
    assert guard.step((0.0, 0.0, 0.315), q).verdict == 'pass'


def test_clamp_slides_to_the_limit_and_stops():
    from fpm_guard.core.guard import GuardConfig
    mech = _limited_mechanism()
    guard = Guard(mech, GuardConfig(on_reject='clamp'))
    q = (0.0, 0.0, 0.0, 1.0)
    guard.step((0.0, 0.0, 0.30), q)
    sent = []
    for _ in range(8):
        v = guard.step((0.0, 0.0, 0.33), q)          # legs 0.369 > 0.36
        assert v.forwarded is not None
        sent.append(v)
    first = sent[0]
    assert first.verdict == 'clamp' and first.clamped
    assert 0.0 < first.executable_fraction < 1.0
    assert any(c.startswith('leg_length_max:') for c in first.codes)
    for v in sent:
        legs = _legs(mech, *v.forwarded)
        assert np.all(legs < 0.36), legs            # the test's own legs
    z = [v.forwarded[0][2] for v in sent]
    assert z == sorted(z)                           # it slides, never back
    top = max(_legs(mech, *sent[-1].forwarded))
    assert 0.36 - 1e-4 < top < 0.36                 # and stops at the edge
    assert sent[-1].verdict in ('clamp', 'reject_limits')
    if sent[-1].verdict == 'reject_limits':          # a hold: fraction 0
        assert sent[-1].held and sent[-1].executable_fraction == 0.0


def test_clamp_on_a_band_rejection_forwards_only_accepted_poses(mech):
    guard = Guard(mech, GuardConfig(on_reject='clamp', reject_band=0.3,
                                    warn_band=0.4))
    start = ((0.0, 0.0, 0.30), (0.0, 0.0, 0.0, 1.0))
    assert guard.step(*start).accepted
    # Towards the Fichter twist about z: the band rejects the end.
    end = twist(80)
    v = guard.step(*end)
    assert v.verdict == 'clamp', v.reason
    assert abs(mech.evaluate(*v.forwarded).det_normalized) > 0.3
    check = Guard(mech, GuardConfig(reject_band=0.3, warn_band=0.4))
    check.step(*start)
    assert check.step(*v.forwarded).accepted          # the unclamped check
