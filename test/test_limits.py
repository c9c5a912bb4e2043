"""Limits of admissible motion, judged by formulas written in the test.

Leg lengths, joint angles and rotation angles come from plain numpy here
(a rotation from the unit quaternion of the Rodrigues parameters, not the
core's matrix), sampled densely along each segment and refined by
bisection where a limit is first crossed.
"""

import math

from fpm_guard.core import Mechanism
from fpm_guard.core.limits import clamp_fraction
from fpm_guard.core.limits import interpolate
from fpm_guard.core.limits import Limits
import numpy as np
import pytest

DEMO = {'leg_length': [0.28, 0.42], 'base_joint_angle': 35,
        'platform_joint_angle': 40,
        'position': {'min': [-0.05, -0.05, 0.25], 'max': [0.05, 0.05, 0.35]},
        'rotation': 25}


@pytest.fixture(scope='module')
def mech():
    return Mechanism.from_file()


def quat_matrix(q):
    """Rotation matrix of a unit quaternion (x, y, z, w), textbook form."""
    a, b, c, w = q
    return np.array([
        [w * w + a * a - b * b - c * c, 2 * (a * b - c * w),
         2 * (a * c + b * w)],
        [2 * (a * b + c * w), w * w - a * a + b * b - c * c,
         2 * (b * c - a * w)],
        [2 * (a * c - b * w), 2 * (b * c + a * w),
         w * w - a * a - b * b + c * c]])


def rotation(mech, x):
    """``R_home R(x)`` through the quaternion ``(x, 1) / |(x, 1)|``."""
    x = np.asarray(x, dtype=float)
    q = np.append(x, 1.0) / math.sqrt(1.0 + x @ x)
    h = np.asarray(mech.home_orientation, dtype=float)
    return quat_matrix(h / np.linalg.norm(h)) @ quat_matrix(q)


def angle(a, b):
    cos = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def figures(mech, limits, t, x):
    """Every limit's (value, bound, kind) at a pose, by the test's formulas.

    ``kind`` +1: the value must not exceed the bound; -1: not fall below.
    """
    t = np.asarray(t, dtype=float)
    r = rotation(mech, x)
    out = {}
    for i in range(6):
        u = t + r @ mech.platform_points[i] - mech.base_points[i]
        if limits.leg_length is not None:
            lo, hi = limits.leg_length[i]
            out[f'leg_length_max:{i + 1}'] = (np.linalg.norm(u), hi, 1)
            if lo > 0:
                out[f'leg_length_min:{i + 1}'] = (np.linalg.norm(u), lo, -1)
        if limits.base_joint_angle is not None:
            out[f'base_joint_angle:{i + 1}'] = (
                angle(u, limits.base_joint_axes[i]),
                limits.base_joint_angle[i], 1)
        if limits.platform_joint_angle is not None:
            out[f'platform_joint_angle:{i + 1}'] = (
                angle(-u, r @ limits.platform_joint_axes[i]),
                limits.platform_joint_angle[i], 1)
    for k, axis in enumerate('xyz'):
        if limits.position_max is not None:
            out[f'position_max:{axis}'] = (t[k], limits.position_max[k], 1)
        if limits.position_min is not None:
            out[f'position_min:{axis}'] = (t[k], limits.position_min[k], -1)
    if limits.rotation is not None:
        # Angle of R(x) itself: trace formula on the test's matrix.
        rel = rotation(mech, x) @ rotation(mech, np.zeros(3)).T
        cos = (np.trace(rel) - 1.0) / 2.0
        out['rotation'] = (math.degrees(math.acos(max(-1.0, min(1.0, cos)))),
                           limits.rotation, 1)
    return out


def excess(mech, limits, t, x):
    """Code -> how far past its bound (positive: violated)."""
    return {code: kind * (value - bound)
            for code, (value, bound, kind) in
            figures(mech, limits, t, x).items()}


def first_violation(mech, limits, ta, xa, tb, xb, n=4001, tol=0.0):
    """First ``s`` where some limit is violated by more than ``tol``.

    Dense samples, then bisection on the test's formulas; 2.0 if none.
    """
    def worst(s):
        t, x = interpolate(ta, xa, tb, xb, s)
        return max(excess(mech, limits, t, x).values())

    s = np.linspace(0.0, 1.0, n)
    values = np.array([worst(v) for v in s])
    bad = np.flatnonzero(values > tol)
    if not bad.size:
        return 2.0
    k = bad[0]
    if k == 0:
        return 0.0
    lo, hi = s[k - 1], s[k]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if worst(mid) > tol:
            hi = mid
        else:
            lo = mid
    return hi


def without_home(mech, data):
    return Limits.from_dict(data, mech.base_points, mech.platform_points, 1.0,
                            mech.home_rotation)


def random_pose(rng, mech, spread=0.06, turn=0.15):
    return (mech.home_position + rng.uniform(-spread, spread, 3),
            rng.uniform(-turn, turn, 3))


# -- at a pose ---------------------------------------------------------------

def test_home_inside_and_no_limits(mech):
    limits = Limits.from_mechanism(DEMO, mech)
    assert limits.violations(mech.home_position, np.zeros(3)) == []
    empty = Limits.from_mechanism(None, mech)
    assert empty.empty
    assert empty.violations([5.0, 0.0, -3.0], [9.0, 0.0, 0.0]) == []
    assert empty.check_segment([0, 0, 0.3], [0, 0, 0], [9, 9, 9],
                               [3, 0, 0]).executable_fraction == 1.0


@pytest.mark.parametrize('seed', range(6))
def test_violations_match_numpy(mech, seed):
    rng = np.random.default_rng(seed)
    limits = Limits.from_mechanism(DEMO, mech)
    seen = set()
    for _ in range(60):
        t, x = random_pose(rng, mech, 0.09, 0.3)
        found = {v.code: v for v in limits.violations(t, x)}
        for code, (value, bound, kind) in figures(mech, limits, t,
                                                  x).items():
            past = kind * (value - bound)
            if past > 1e-9:
                assert code in found, (code, value, bound)
                assert found[code].value == pytest.approx(value, abs=1e-9)
                assert found[code].bound == pytest.approx(bound)
                seen.add(code.split(':')[0])
            elif past < -1e-9:
                assert code not in found, (code, value, bound)
    assert len(seen) >= 4                    # several kinds were exercised


def test_violation_codes_and_legs_numbered_from_one(mech):
    limits = Limits.from_mechanism(DEMO, mech)
    t = np.array([0.0, 0.0, 0.45])
    codes = {v.code for v in limits.violations(t, np.zeros(3))}
    assert codes == {f'leg_length_max:{i}' for i in range(1, 7)} | {
        'position_max:z'}
    # Leg 1 alone too short: move towards B_1 - a_1 and down.
    target = mech.base_points[0] - mech.platform_points[0]
    t = np.array([target[0], target[1], 0.27])
    by_code = {v.code: v for v in limits.violations(t, np.zeros(3))}
    assert 'leg_length_min:1' in by_code
    assert by_code['leg_length_min:1'].value == pytest.approx(0.27)


def test_wide_joint_angles_and_six_axes(mech):
    """Angles above 90 degrees and one axis per joint, against numpy."""
    rng = np.random.default_rng(7)
    axes = rng.normal(size=(6, 3))
    angles = [100.0, 120.0, 60.0, 90.0, 150.0, 30.0]
    limits = Limits.from_dict(
        {'base_joint_angle': angles, 'base_joint_axes': axes.tolist(),
         'platform_joint_angle': angles[::-1],
         'platform_joint_axes': (-axes).tolist()},
        mech.base_points, mech.platform_points, 1.0, mech.home_rotation)
    checked = 0
    for _ in range(200):
        t, x = random_pose(rng, mech, 0.1, 0.4)
        found = {v.code for v in limits.violations(t, x)}
        for code, past in excess(mech, limits, t, x).items():
            if abs(past) > 1e-7:
                assert (code in found) == (past > 0), (code, past)
                checked += 1
    assert checked > 2000


def test_step_limits_at_a_pose(mech):
    limits = Limits.from_mechanism(
        {'step': {'translation': 0.01, 'rotation': 5}}, mech)
    t0, x0 = np.array([0.0, 0.0, 0.3]), np.array([0.02, 0.0, 0.0])
    assert limits.violations(t0 + [0.0, 0.006, 0.0079], x0,
                             previous=(t0, x0)) == []
    bad = limits.violations(t0 + [0.0, 0.006, 0.0081], x0, previous=(t0, x0))
    assert [v.code for v in bad] == ['step_translation']
    assert bad[0].value == pytest.approx(math.hypot(0.006, 0.0081))
    # 4.9 deg and 5.1 deg about an axis not through home.
    for deg, ok in ((4.9, True), (5.1, False)):
        rel = np.array([0.0, 1.0, 1.0]) / math.sqrt(2) * math.tan(
            math.radians(deg) / 2)
        # Compose the quaternions in the test: q1 = q0 * rel.
        q0 = np.append(x0, 1.0) / math.sqrt(1 + x0 @ x0)
        qr = np.append(rel, 1.0) / math.sqrt(1 + rel @ rel)
        w = q0[3] * qr[3] - q0[:3] @ qr[:3]
        v = q0[3] * qr[:3] + qr[3] * q0[:3] + np.cross(q0[:3], qr[:3])
        x1 = v / w
        found = limits.violations(t0, x1, previous=(t0, x0))
        assert (found == []) == ok
        if not ok:
            assert found[0].code == 'step_rotation'
            assert found[0].value == pytest.approx(deg, rel=1e-9)


def test_units_scale_lengths_not_angles(mech):
    data = {'leg_length': [280, 420], 'position': {'max': [50, 50, 350]},
            'step': {'translation': 20, 'rotation': 5},
            'base_joint_angle': 35}
    limits = Limits.from_mechanism(data, mech, scale=0.001)
    assert limits.leg_length[0].tolist() == pytest.approx([0.28, 0.42])
    assert limits.position_max.tolist() == pytest.approx([0.05, 0.05, 0.35])
    assert limits.position_min is None
    assert limits.step_translation == pytest.approx(0.02)
    assert limits.step_rotation == 5.0
    assert limits.base_joint_angle == (35.0,) * 6


# -- parsing -----------------------------------------------------------------

@pytest.mark.parametrize('data, match', [
    ('nope', r'^limits: expected a mapping'),
    ({'legs': [1, 2]}, r'^limits: unknown key .legs.'),
    ({'leg_length': [0.42, 0.28]}, r'^limits.leg_length: expected min < max'),
    ({'leg_length': [0.3, 0.3]}, r'^limits.leg_length: expected min < max'),
    ({'leg_length': [-0.1, 0.3]}, r'^limits.leg_length: expected min >= 0'),
    ({'leg_length': [0.2, float('nan')]}, r'^limits.leg_length max: '
                                          r'expected a finite number'),
    ({'leg_length': [0.2, float('inf')]}, r'finite'),
    ({'leg_length': [0.2, True]}, r'^limits.leg_length max: expected a '
                                  r'number'),
    ({'leg_length': [[0.2, 0.4]] * 5}, r'^limits.leg_length: expected '
                                       r'\[min, max\] or six'),
    ({'leg_length': [[0.2, 0.4]] * 5 + [[0.5, 0.4]]},
     r'^limits.leg_length\[5\]: expected min < max'),
    ({'leg_length': [0.2, 0.3, 0.4]}, r'^limits.leg_length: expected'),
    ({'leg_length': 0.3}, r'^limits.leg_length: expected a list'),
    ({'base_joint_angle': 0}, r'^limits.base_joint_angle: expected an angle '
                              r'in \(0, 180\)'),
    ({'base_joint_angle': 180}, r'\(0, 180\)'),
    ({'platform_joint_angle': -5}, r'^limits.platform_joint_angle: '),
    ({'base_joint_angle': [30] * 5}, r'^limits.base_joint_angle: expected '
                                     r'one angle or six'),
    ({'base_joint_angle': 30, 'base_joint_axes': [[0, 0, 0]]},
     r'^limits.base_joint_axes\[0\]: expected a non-zero axis'),
    ({'base_joint_angle': 30, 'base_joint_axes': [[0, 0, 1]] * 4},
     r'^limits.base_joint_axes: expected one row'),
    ({'platform_joint_angle': 30, 'platform_joint_axes': [[0, 1]]},
     r'^limits.platform_joint_axes\[0\]: expected \[x, y, z\]'),
    ({'base_joint_axes': [[0, 0, 1]]}, r'given without base_joint_angle'),
    ({'position': {'min': [0, 0, 0.4], 'max': [0.1, 0.1, 0.3]}},
     r'^limits.position: expected min < max, got min 0.4 and max 0.3 in z'),
    ({'position': {'low': [0, 0, 0]}}, r'^limits.position: unknown key'),
    ({'position': {'max': [0, 0]}}, r'^limits.position.max: expected'),
    ({'position': [0, 0, 0]}, r'^limits.position: expected a mapping'),
    ({'rotation': 200}, r'^limits.rotation: expected an angle'),
    ({'rotation': 'x'}, r'^limits.rotation: expected a number'),
    ({'step': {'translation': 0}}, r'^limits.step.translation: expected a '
                                   r'positive'),
    ({'step': {'rotation': 0}}, r'^limits.step.rotation: expected an angle'),
    ({'step': {'speed': 1}}, r'^limits.step: unknown key'),
])
def test_bad_limits_one_line_errors(mech, data, match):
    with pytest.raises(ValueError, match=match) as info:
        Limits.from_mechanism(data, mech)
    assert '\n' not in str(info.value)


def test_home_outside_limits_is_refused(mech):
    with pytest.raises(ValueError, match=r'home pose is outside the limits '
                                         r'\(leg_length_max:1'):
        Limits.from_mechanism({'leg_length': [0.2, 0.3]}, mech)
    with pytest.raises(ValueError, match=r'position_min:z'):
        Limits.from_mechanism({'position': {'min': [-1, -1, 0.31]}}, mech)
    with pytest.raises(ValueError, match=r'base_joint_angle:1'):
        Limits.from_mechanism({'base_joint_angle': 20}, mech)


def test_numbers_as_strings_parse(mech):
    limits = Limits.from_mechanism({'leg_length': ['2.8e-1', '0.42'],
                                    'rotation': '25'}, mech)
    assert limits.leg_length[3].tolist() == [0.28, 0.42]


# -- along a segment ---------------------------------------------------------

def check_fraction(mech, limits, ta, xa, tb, xb, tol=1e-7):
    """Soundness and tightness of the executable fraction; returns it."""
    result = limits.check_segment(ta, xa, tb, xb)
    f = result.executable_fraction
    first = first_violation(mech, limits, ta, xa, tb, xb)
    # Sound: every sampled pose of [0, f] admissible by the test's formulas.
    for s in np.linspace(0.0, f, 257):
        t, x = interpolate(ta, xa, tb, xb, s)
        assert max(excess(mech, limits, t, x).values()) <= 1e-12, s
    if first > 1.0:
        assert f == 1.0
        assert result.admissible and result.stopped_by is None
    else:
        assert f <= first + 1e-12
        assert f >= first - tol, (f, first)
        assert not result.admissible
    return result


def test_stroke_left_and_reentered_between_admissible_ends(mech):
    """Leg 1 passes through its shortest length in the middle of the step."""
    limits = Limits.from_mechanism(
        {'leg_length': [[0.31, 0.6]] + [[0.1, 0.6]] * 5}, mech)
    c = mech.base_points[0] - mech.platform_points[0]
    ta = np.array([c[0] + 0.05, c[1] - 0.1, 0.3])
    tb = np.array([c[0] - 0.05, c[1] + 0.1, 0.3])
    x = np.zeros(3)
    mid = excess(mech, limits, 0.5 * (ta + tb), x)['leg_length_min:1']
    assert mid == pytest.approx(0.01)                   # 0.30 < 0.31
    assert max(excess(mech, limits, ta, x).values()) < 0
    assert max(excess(mech, limits, tb, x).values()) < 0
    result = check_fraction(mech, limits, ta, x, tb, x)
    assert result.stopped_by == 'leg_length_min:1'
    # Exact: |u_1|^2 = 0.09 + 0.0125 (1 - 2s)^2 = 0.31^2 at two places.
    d = math.sqrt((0.31 ** 2 - 0.09) / 0.0125)
    exact = [(1 - d) / 2, (1 + d) / 2]
    assert result.executable_fraction == pytest.approx(exact[0], abs=1e-9)
    full = limits.check_segment(ta, x, tb, x, first_only=False)
    assert [(c.code, c.kind) for c in full.crossings] == [
        ('leg_length_min:1', 'exit'), ('leg_length_min:1', 'entry')]
    assert [c.s for c in full.crossings] == pytest.approx(exact, abs=1e-9)
    assert full.executable_fraction == result.executable_fraction


def test_base_joint_angle_excursion_between_admissible_ends(mech):
    # Joint 5 alone at 24.1 deg (home, at 29 deg, is outside: no home
    # check), the others at 179 deg (the wide-cone clauses).
    limits = without_home(mech, {'base_joint_angle': [179] * 4 + [24.1, 179]})
    ta, tb = [-0.0165, -0.0383, 0.2525], [-0.0455, -0.0455, 0.3398]
    xa, xb = [-0.096, -0.1166, 0.0992], [0.1383, 0.0703, -0.1281]
    for t, x in ((ta, xa), (tb, xb)):
        assert max(excess(mech, limits, t, x).values()) < -0.1
    result = check_fraction(mech, limits, ta, xa, tb, xb)
    assert result.stopped_by == 'base_joint_angle:5'
    full = limits.check_segment(ta, xa, tb, xb, first_only=False)
    kinds = [c.kind for c in full.crossings if c.code == 'base_joint_angle:5']
    assert kinds == ['exit', 'entry']


def test_platform_joint_angle_excursion_between_admissible_ends(mech):
    limits = without_home(mech,
                          {'platform_joint_angle': [179, 32.8] + [179] * 4})
    ta, tb = [0.0569, -0.0286, 0.2814], [-0.0473, 0.0243, 0.3322]
    xa, xb = [0.076, 0.133, -0.1256], [-0.1432, -0.0107, 0.0762]
    for t, x in ((ta, xa), (tb, xb)):
        assert max(excess(mech, limits, t, x).values()) < -0.1
    result = check_fraction(mech, limits, ta, xa, tb, xb)
    assert result.stopped_by == 'platform_joint_angle:2'
    full = limits.check_segment(ta, xa, tb, xb, first_only=False)
    kinds = [c.kind for c in full.crossings
             if c.code == 'platform_joint_angle:2']
    assert kinds == ['exit', 'entry']


def test_rotation_exit(mech):
    """The angle from home along the segment, exit and entry."""
    limits = Limits.from_mechanism({'rotation': 20}, mech)
    # x from -0.3 to 0.3 about (1, 1, 0): 33 deg on each side, home inside.
    xa = np.array([-0.3, -0.3, 0.0]) / math.sqrt(2)
    xb = -xa
    t = mech.home_position
    full = limits.check_segment(t, xa, t, xb, first_only=False)
    assert full.executable_fraction == 0.0
    half = math.tan(math.radians(10)) / 0.3            # |x(s)| = 0.3 |1 - 2s|
    exact = [(1 - half) / 2, (1 + half) / 2]
    assert [(c.kind, c.s) for c in full.crossings] == [
        ('exit', 0.0), ('entry', pytest.approx(exact[0], abs=1e-9)),
        ('exit', pytest.approx(exact[1], abs=1e-9))]
    result = check_fraction(mech, limits, t, np.zeros(3), t, xb)
    assert result.executable_fraction == pytest.approx(
        math.tan(math.radians(10)) / 0.3, abs=1e-9)


def test_start_outside_gives_zero(mech):
    limits = Limits.from_mechanism(DEMO, mech)
    result = limits.check_segment([0, 0, 0.36], [0, 0, 0], [0, 0, 0.3],
                                  [0, 0, 0])
    assert result.executable_fraction == 0.0
    assert result.stopped_by == 'position_max:z'


def test_step_limits_along_the_segment(mech):
    limits = Limits.from_mechanism(
        {'step': {'translation': 0.01, 'rotation': 4}}, mech)
    ta, xa = np.array([0.0, 0.0, 0.3]), np.zeros(3)
    tb = ta + [0.03, 0.0, 0.04]                         # 0.05 m
    result = limits.check_segment(ta, xa, tb, xa)
    assert result.stopped_by == 'step_translation'
    assert result.executable_fraction == pytest.approx(0.2, abs=1e-9)
    assert result.executable_fraction <= 0.2
    xb = np.array([0.0, 0.0, math.tan(math.radians(8) / 2)])  # 8 deg
    result = limits.check_segment(ta, xa, ta, xb)
    assert result.stopped_by == 'step_rotation'
    # About one axis through home: the angle is 2 atan(s |x_b|).
    exact = math.tan(math.radians(2)) / xb[2]
    assert result.executable_fraction == pytest.approx(exact, abs=1e-9)
    assert result.executable_fraction <= exact


@pytest.mark.parametrize('seed', range(10))
def test_fraction_sound_and_tight_on_random_segments(mech, seed):
    rng = np.random.default_rng(100 + seed)
    limits = Limits.from_mechanism(DEMO, mech)
    done = 0
    while done < 3:
        ta, xa = random_pose(rng, mech, 0.05, 0.2)
        if max(excess(mech, limits, ta, xa).values()) > -1e-6:
            continue
        tb, xb = random_pose(rng, mech, 0.09, 0.4)
        check_fraction(mech, limits, ta, xa, tb, xb, tol=1e-6)
        done += 1


def test_irregular_geometry_with_tilted_home():
    mech = Mechanism.from_file(
        __import__('pathlib').Path(__file__).parent / 'data'
        / 'irregular_hexapod.yaml')
    limits = Limits.from_mechanism(
        {'leg_length': [0.3, 0.45], 'base_joint_angle': 45,
         'platform_joint_angle': 45, 'rotation': 20}, mech)
    rng = np.random.default_rng(3)
    for _ in range(6):
        ta, xa = random_pose(rng, mech, 0.03, 0.1)
        tb, xb = random_pose(rng, mech, 0.12, 0.4)
        if max(excess(mech, limits, ta, xa).values()) > -1e-6:
            continue
        check_fraction(mech, limits, ta, xa, tb, xb, tol=1e-6)


def test_overflow_is_not_admissible(mech):
    limits = Limits.from_mechanism(DEMO, mech)
    result = limits.check_segment([0, 0, 0.3], [0, 0, 0], [0, 0, 0.3],
                                  [1e80, 0, 0])
    assert result.executable_fraction == 0.0
    assert limits.violations([0, 0, 0.3], [1e160, 0, 0]) != []


def test_clamp_fraction():
    assert clamp_fraction(1.0) == 1.0
    assert clamp_fraction(0.0) == 0.0
    assert clamp_fraction(0.5) == pytest.approx(0.495)
    assert clamp_fraction(0.5, margin=0.1) == pytest.approx(0.45)
    assert clamp_fraction(1e-10) == 0.0
    assert clamp_fraction(float('nan')) == 0.0
    with pytest.raises(ValueError, match='margin'):
        clamp_fraction(0.5, margin=1.0)


def test_clamped_pose_and_its_subsegment_admissible(mech):
    """Sliding into a limit: the clamped step is proved and stays inside."""
    limits = Limits.from_mechanism(DEMO, mech)
    ta, xa = mech.home_position.copy(), np.zeros(3)
    tb, xb = ta + [0.0, 0.0, 0.2], np.array([0.05, 0.0, 0.0])
    for _ in range(6):
        f = limits.check_segment(ta, xa, tb, xb).executable_fraction
        s = clamp_fraction(f)
        assert 0.0 <= s < f
        tc, xc = interpolate(ta, xa, tb, xb, s)
        assert limits.check_segment(ta, xa, tc, xc).admissible
        assert max(excess(mech, limits, tc, xc).values()) < 0
        ta, xa = tc, xc
    # The platform has slid to the edge of the position box and stopped.
    assert 0.35 - 1e-6 < ta[2] < 0.35


def test_small_steps_take_the_fast_proof_and_are_sound(mech):
    """Small steps near home: proved (cheaply) and admissible by sampling.

    Near a limit the cheap test must give way to the exact one: steps that
    end just past a limit are never proved.
    """
    limits = Limits.from_mechanism(DEMO, mech)
    rng = np.random.default_rng(21)
    proved = 0
    while proved < 40:
        ta, xa = random_pose(rng, mech, 0.02, 0.05)
        if max(excess(mech, limits, ta, xa).values()) > -0.002:
            continue
        tb = ta + rng.normal(size=3) * 1e-3
        xb = xa + rng.normal(size=3) * 1e-3
        result = limits.check_segment(ta, xa, tb, xb)
        assert first_violation(mech, limits, ta, xa, tb, xb, n=65) > 1.0
        assert result.admissible
        assert limits._clear(ta, xa, tb, xb)         # the cheap proof did it
        proved += 1
    # Just past the top of the box, and just past the stroke of the legs.
    ta, xa = np.array([0.0, 0.0, 0.349]), np.zeros(3)
    for tb in (np.array([0.0, 0.0, 0.35 + 1e-9]),
               np.array([0.0, 0.0, 0.3499999])):
        result = limits.check_segment(ta, xa, tb, xa)
        expected = first_violation(mech, limits, ta, xa, tb, xa, n=65)
        assert result.admissible == (expected > 1.0)
    lim = Limits.from_mechanism({'leg_length': [0.28, 0.343]}, mech)
    start = mech.home_position
    top = np.array([0.0, 0.0, 0.3002])                  # legs 0.343026
    assert first_violation(mech, lim, start, xa, top, xa) < 1.0
    assert not lim.check_segment(start, xa, top, xa).admissible
    assert lim.violations(top, xa)
    assert lim.check_segment(start, xa, start + [0, 0, 1e-6], xa).admissible


# -- many poses at once (Limits.clear_many, used by the bag replay) --------

def worst_excess(mech, limits, t, x):
    """Largest excess over every limit of each row (positive: violated).

    The test's formulas of :func:`figures`, for arrays: rotations from the
    unit quaternions ``(x, 1) / |(x, 1)|`` after home, angles by arccos.
    Metres for lengths and positions, degrees for angles.
    """
    t = np.atleast_2d(np.asarray(t, dtype=float))
    x = np.atleast_2d(np.asarray(x, dtype=float))
    with np.errstate(all='ignore'):       # rows of NaN and inf: NaN
        return _worst_excess(mech, limits, t, x)


def _worst_excess(mech, limits, t, x):
    q = np.c_[x, np.ones(len(x))] / np.sqrt(1.0 + np.sum(x * x, 1))[:, None]
    a, b, c, w = q.T
    rq = np.stack([
        np.stack([w * w + a * a - b * b - c * c, 2 * (a * b - c * w),
                  2 * (a * c + b * w)], -1),
        np.stack([2 * (a * b + c * w), w * w - a * a + b * b - c * c,
                  2 * (b * c - a * w)], -1),
        np.stack([2 * (a * c - b * w), 2 * (b * c + a * w),
                  w * w - a * a - b * b + c * c], -1)], 1)
    h = np.asarray(mech.home_orientation, dtype=float)
    r = quat_matrix(h / np.linalg.norm(h)) @ rq                # (n, 3, 3)
    u = (t[:, None, :] + np.einsum('nij,kj->nki', r, mech.platform_points)
         - mech.base_points)                                   # (n, 6, 3)
    length = np.linalg.norm(u, axis=2)

    def degrees(p, n):
        cos = np.sum(p * n, -1) / (np.linalg.norm(p, axis=-1)
                                   * np.linalg.norm(n, axis=-1))
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    parts = [np.full(len(t), -np.inf)]
    if limits.leg_length is not None:
        lo, hi = limits.leg_length[:, 0], limits.leg_length[:, 1]
        parts.append(np.max(length - hi, 1))
        parts.append(np.max(np.where(lo > 0, lo - length, -np.inf), 1))
    if limits.base_joint_angle is not None:
        parts.append(np.max(degrees(u, limits.base_joint_axes)
                            - limits.base_joint_angle, 1))
    if limits.platform_joint_angle is not None:
        n = np.einsum('nij,kj->nki', r, limits.platform_joint_axes)
        parts.append(np.max(degrees(-u, n) - limits.platform_joint_angle, 1))
    if limits.position_max is not None:
        parts.append(np.max(t - limits.position_max, 1))
    if limits.position_min is not None:
        parts.append(np.max(limits.position_min - t, 1))
    if limits.rotation is not None:
        parts.append(np.degrees(2.0 * np.arccos(np.clip(q[:, 3], -1, 1)))
                     - limits.rotation)
    out = np.max(parts, axis=0)
    return np.where(np.isnan(out), np.inf, out)        # NaN: not inside


def worst_along(mech, limits, ta, xa, tb, xb, samples=65):
    """:func:`worst_excess` of each segment, the largest over samples."""
    s = np.linspace(0.0, 1.0, samples)[:, None, None]
    with np.errstate(all='ignore'):
        t = ta[None] * (1.0 - s) + tb[None] * s
        x = xa[None] * (1.0 - s) + xb[None] * s
    n = len(ta)
    return worst_excess(mech, limits, t.reshape(-1, 3),
                        x.reshape(-1, 3)).reshape(samples, n).max(0)


def _first_code(mech, limits, t, x):
    found = limits.violations(t, x)
    return found[0].code.partition(':')[0] if found else None


def near_bounds(mech, limits, rng, rays=120):
    """Poses on and next to the bounds, along rays from home.

    Each ray (a random direction in position and rotation) is followed to
    the first bound that the test's formulas find (bisection), and poses
    at relative offsets -1e-3 ... +1e-6 of that distance are returned,
    with the family of the limit hit there.
    """
    offsets = np.array([-1e-3, -1e-6, -1e-9, -1e-12, -1e-15, 0.0, 1e-15,
                        1e-12, 1e-9, 1e-6])
    home = np.asarray(mech.home_position, dtype=float)
    t_out, x_out, hit = [], [], []
    for _ in range(rays):
        dt = rng.normal(size=3) * rng.choice([0.0, 0.02, 0.1])
        dx = rng.normal(size=3) * rng.choice([0.0, 0.1, 0.5])
        if not np.any(dt) and not np.any(dx):
            dx = rng.normal(size=3)
        lo, hi = 0.0, 1.0
        while worst_excess(mech, limits, home + hi * dt, hi * dx)[0] <= 0:
            lo, hi = hi, 2.0 * hi
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if worst_excess(mech, limits, home + mid * dt, mid * dx)[0] > 0:
                hi = mid
            else:
                lo = mid
        s = lo * (1.0 + offsets)
        t_out.append(home + s[:, None] * dt)
        x_out.append(s[:, None] * dx)
        hit.append(_first_code(mech, limits, home + hi * dt, hi * dx))
    return np.concatenate(t_out), np.concatenate(x_out), hit


#: Limits that rays from home reach in every kind first (somewhere).
EDGES = {'leg_length': [0.3, 0.38], 'base_joint_angle': 38,
         'platform_joint_angle': 42,
         'position': {'min': [-0.08, -0.08, 0.265],
                      'max': [0.08, 0.08, 0.335]},
         'rotation': 12}


def test_clear_many_implies_the_per_pose_proof(mech):
    """Where ``clear_many`` says True, the per-pose calls prove the limits.

    On random poses and segments, and on poses and segments within
    1e-15 ... 1e-3 of every kind of bound: a True row must be proved by
    :meth:`Limits.violations` (no violation) and, for a segment, by
    :meth:`Limits.check_segment` (fraction 1), and be admissible by the
    test's own formulas (at the pose, and at 65 samples of the segment).
    Rows on or past a bound, or within 1e-13 of one, are never True; rows
    well inside are.
    """
    limits = Limits.from_mechanism(EDGES, mech)
    rng = np.random.default_rng(11)
    n = 2000
    t = mech.home_position + rng.uniform(-0.03, 0.03, (n, 3))
    x = rng.uniform(-0.07, 0.07, (n, 3))
    tn, xn, hit = near_bounds(mech, limits, rng)
    assert {'leg_length_max', 'leg_length_min', 'base_joint_angle',
            'platform_joint_angle', 'position_max', 'position_min',
            'rotation'} <= set(hit)
    t, x = np.r_[t, tn], np.r_[x, xn]
    t[5], x[6], t[7] = [np.nan, 0.0, 0.3], [np.inf, 0.0, 0.0], [0, 0, 1e301]
    worst = worst_excess(mech, limits, t, x)
    fast = limits.clear_many(t, x)
    assert not fast[5:8].any()
    for i in np.flatnonzero(fast):
        assert limits.violations(t[i], x[i]) == [], i
        assert limits._clear(t[i], x[i]), i
    assert np.all(worst[fast] < -1e-13)
    assert not np.any(fast[worst > -1e-13])
    inside = worst < -1e-6            # metres, degrees: 1.7e-8 rad
    assert fast[inside].mean() > 0.99                  # not vacuous
    assert (worst[n:] > 0).sum() > 200 and fast[n:].sum() > 200
    # Segments: short steps from every row, and from inside to the rows
    # next to the bounds.
    m = len(t)
    scale = rng.choice([1e-6, 1e-4, 1e-3, 1e-2], m)[:, None]
    ta, xa = t, x
    tb = ta + rng.normal(size=(m, 3)) * scale
    xb = xa + rng.normal(size=(m, 3)) * scale
    inner = np.flatnonzero(worst[n:] < -1e-6)
    ta = np.r_[ta, tn[inner] - 0.2 * (tn[inner] - mech.home_position)]
    xa = np.r_[xa, 0.8 * xn[inner]]
    tb, xb = np.r_[tb, tn[inner]], np.r_[xb, xn[inner]]
    along = worst_along(mech, limits, ta, xa, tb, xb)
    fast = limits.clear_many(ta, xa, tb, xb)
    for i in np.flatnonzero(fast):
        check = limits.check_segment(ta[i], xa[i], tb[i], xb[i])
        assert check.executable_fraction == 1.0, i
        assert limits.violations(tb[i], xb[i]) == [], i
    assert np.all(along[fast] < -1e-13)
    assert fast.sum() > 1000 and (~fast & (along < 0)).sum() > 100


@pytest.mark.parametrize('depth', [1e-2, 1e-6, 1e-10, 1e-13, 0.0, -1e-13])
def test_clear_many_false_on_excursions_between_admissible_ends(mech, depth):
    """A limit left and re-entered mid-step (by ``depth``): never True.

    The cases of the exact tests above (a stroke, a base and a platform
    joint leave their range in the middle of a step whose ends are well
    inside), with the limit moved so that the excursion is ``depth`` deep
    (metres or degrees; 0: it touches the limit, -1e-13: it stays that
    close).
    """
    c = mech.base_points[0] - mech.platform_points[0]
    ta = np.array([c[0] + 0.05, c[1] - 0.1, 0.3])
    tb = np.array([c[0] - 0.05, c[1] + 0.1, 0.3])
    x = np.zeros(3)
    # (limits, the ends, where the excursion peaks, its code)
    cases = [({'leg_length': [[0.3 + depth, 0.6]] + [[0.1, 0.6]] * 5},
              (ta, x, tb, x), 0.5, 'leg_length_min:1')]
    for key, joint, ends in (
            ('base_joint_angle', 4, ([-0.0165, -0.0383, 0.2525],
                                     [-0.096, -0.1166, 0.0992],
                                     [-0.0455, -0.0455, 0.3398],
                                     [0.1383, 0.0703, -0.1281])),
            ('platform_joint_angle', 1, ([0.0569, -0.0286, 0.2814],
                                         [0.076, 0.133, -0.1256],
                                         [-0.0473, 0.0243, 0.3322],
                                         [-0.1432, -0.0107, 0.0762]))):
        ends = [np.array(v) for v in ends]
        wide = without_home(mech, {key: [179] * 6})
        # the joint's largest angle along the step, by the test's formulas
        # (dense samples, then golden-section refinement)

        def angle(v):
            return figures(mech, wide, *interpolate(*ends, v))[
                f'{key}:{joint + 1}'][0]
        s = np.linspace(0.0, 1.0, 401)
        k = int(np.argmax([angle(v) for v in s]))
        lo, hi = s[max(k - 1, 0)], s[min(k + 1, 400)]
        for _ in range(80):
            a, b = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
            lo, hi = (a, hi) if angle(a) < angle(b) else (lo, b)
        angles = [179] * 6
        angles[joint] = angle(0.5 * (lo + hi)) - depth
        cases.append(({key: angles}, ends, 0.5 * (lo + hi),
                      f'{key}:{joint + 1}'))
    for data, (ta, xa, tb, xb), peak, code in cases:
        limits = without_home(mech, data)
        assert worst_excess(mech, limits, ta, xa)[0] < -1e-3
        assert worst_excess(mech, limits, tb, xb)[0] < -1e-3
        assert excess(mech, limits, *interpolate(ta, xa, tb, xb, peak))[
            code] == pytest.approx(depth, abs=1e-14)
        assert not limits.clear_many(ta, xa, tb, xb)[0], data
        assert limits.clear_many(ta, xa, ta, xa)[0]     # the ends are
        assert limits.clear_many(tb, xb, tb, xb)[0]


def test_clear_many_with_step_limits_is_the_cheap_test(mech):
    """With step limits too: True rows are :meth:`_clear`'s, steps within."""
    limits = Limits.from_mechanism(
        dict(DEMO, step={'translation': 0.004, 'rotation': 2}), mech)
    rng = np.random.default_rng(12)
    n = 3000
    ta = mech.home_position + rng.uniform(-0.04, 0.04, (n, 3))
    xa = rng.uniform(-0.15, 0.15, (n, 3))
    tb = ta + rng.normal(size=(n, 3)) * rng.choice([1e-4, 2e-3], (n, 1))
    xb = xa + rng.normal(size=(n, 3)) * rng.choice([1e-4, 1e-2], (n, 1))
    fast = limits.clear_many(ta, xa, tb, xb)
    slow = np.array([limits._clear(ta[i], xa[i], tb[i], xb[i])
                     for i in range(n)])
    assert not np.any(fast & ~slow)
    assert 200 < fast.sum() and fast.sum() >= 0.99 * slow.sum()
    moved = np.linalg.norm(tb - ta, axis=1)
    # the relative rotation, from the test's quaternions
    qa = np.c_[xa, np.ones(n)] / np.sqrt(1 + np.sum(xa * xa, 1))[:, None]
    qb = np.c_[xb, np.ones(n)] / np.sqrt(1 + np.sum(xb * xb, 1))[:, None]
    turned = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(qa * qb, 1)),
                                              0, 1)))
    assert np.all(moved[fast] < 0.004) and np.all(turned[fast] < 2.0)
    assert (moved > 0.004).any() and (turned > 2.0).any()


@pytest.mark.parametrize('data', [
    dict(DEMO, step={'translation': 0.004, 'rotation': 2}),
    {'rotation': 30, 'step': {'rotation': 5}},
    {'position': {'max': [0.1, 0.1, 0.4]}, 'step': {'translation': 0.01}},
    {'platform_joint_angle': 60, 'step': {'translation': 0.01}}])
def test_step_rows_alone_are_the_whole_sets_rows(mech, data):
    """``violations`` with step limits builds their rows alone: the same.

    The whole set's rows are elevated to the largest degree; the step rows
    alone to :meth:`Limits._degree`, which must be that degree.
    """
    limits = without_home(mech, data)
    rng = np.random.default_rng(13)
    for _ in range(20):
        ta, xa = random_pose(rng, mech, 0.03, 0.2)
        tb = ta + rng.normal(size=3) * 0.01
        xb = xa + rng.normal(size=3) * 0.05
        codes, b, e = limits._conditions(ta, xa, tb, xb)
        assert b.shape[1] - 1 == limits._degree(True)
        steps, b2, e2 = limits._conditions(ta, xa, tb, xb, limits=False)
        whole = [(c, cl) for c, cl in codes if c.startswith('step_')]
        assert [c for c, _ in steps] == [c for c, _ in whole]
        for (_, cl), (_, cl2) in zip(whole, steps):
            rows, rows2 = sum(cl, []), sum(cl2, [])
            assert np.array_equal(b[rows], b2[rows2])
            assert np.array_equal(e[rows], e2[rows2])
