"""RViz markers of the forwarded pose, judged by formulas in the test.

Pure message building, no node: the joint centres come from the geometry
file read here and a rotation matrix built from an axis and an angle
(Rodrigues' formula, not the core's quaternion matrix); the Jacobian is
written from its definition (a row per leg: ``u_i = P_i - B_i`` and its
moment ``(P_i - t) x u_i``, so that ``J (v_t, omega)`` lists ``u_i .
dP_i/dt``), its smallest singular vector from numpy's SVD.
"""

import math
from pathlib import Path

from builtin_interfaces.msg import Time
from fpm_guard.core import Guard
from fpm_guard.core import GuardConfig
from fpm_guard.core import Mechanism
from fpm_guard.core.guard import Verdict
from fpm_guard.ros.markers import arrow_of
from fpm_guard.ros.markers import AXIS_RANGE
from fpm_guard.ros.markers import leg_of
from fpm_guard.ros.markers import MarkerBuilder
from fpm_guard.ros.markers import screw_axis
import numpy as np
import pytest
from visualization_msgs.msg import Marker
import yaml

DEMO = Path(__file__).resolve().parents[1] / 'config' / 'geometry' / \
    'demo_hexapod.yaml'
STAMP = (1234, 567890)


@pytest.fixture(scope='module')
def data():
    with open(DEMO) as f:
        return yaml.safe_load(f)


@pytest.fixture(scope='module')
def mech():
    return Mechanism.from_file(DEMO)


def axis_angle(axis, degrees):
    """``(R, quaternion)`` of a rotation, R by Rodrigues' formula."""
    n = np.asarray(axis, dtype=float)
    n = n / np.linalg.norm(n)
    a = math.radians(degrees)
    k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    r = np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k
    q = (*(math.sin(a / 2) * n), math.cos(a / 2))
    return r, tuple(float(c) for c in q)


def joints(data, t, r):
    """``(B, P)``: base points and ``P_i = t + R a_i``, (6, 3) each."""
    b = np.array(data['base_points'], dtype=float)
    a = np.array(data['platform_points'], dtype=float)
    return b, np.asarray(t, dtype=float) + a @ r.T


def jacobian_rows(b, p, t, length=None):
    """Rows ``(u_i ; (P_i - t) x u_i)``; unit lines with moments / L if L."""
    u = p - b
    rows = np.hstack([u, np.cross(p - t, u)])
    if length is not None:
        rows = rows / np.linalg.norm(u, axis=1)[:, None]
        rows[:, 3:] /= length
    return rows


def xyz(point):
    return np.array([point.x, point.y, point.z])


def rgba(colour):
    return colour.r, colour.g, colour.b, colour.a


def hue(colour):
    """Name a marker colour by its channels (independent of the module)."""
    r, g, b, a = rgba(colour)
    assert a > 0.5
    if r > 0.5 and g > 0.5 and b < 0.5:
        return 'yellow'
    if g > 0.5 and r < 0.5 and b < 0.5:
        return 'green'
    if r > 0.5 and b > 0.5 and g < 0.5:
        return 'magenta'
    if r > 0.5 and g < 0.5 and b < 0.5:
        return 'red'
    return 'other'


def leg_hues(array):
    """Return the hue of each leg (both ends of a leg share it)."""
    legs = array.markers[0]
    assert len(legs.colors) == len(legs.points) == 12
    out = []
    for k in range(6):
        ends = hue(legs.colors[2 * k]), hue(legs.colors[2 * k + 1])
        assert ends[0] == ends[1]
        out.append(ends[0])
    return out


def arrow_axis(array):
    """``(start, end)`` of the twist arrow (id 3)."""
    arrow = array.markers[3]
    assert arrow.id == 3 and arrow.type == Marker.ARROW
    assert arrow.action == Marker.ADD and len(arrow.points) == 2
    return xyz(arrow.points[0]), xyz(arrow.points[1])


def axis_residual(rows, t, point, direction):
    """``min |J_n y| / |y|`` over the twists y about an axis, any pitch.

    The twist about the axis through ``point`` along the unit ``n`` with
    pitch h has ``omega = n`` and the velocity of ``t`` equal to ``h n + n
    x (t - point)``; with the moments divided by L the twist is ``y = (v,
    L omega)``.  So y spans ``alpha (n x (t - point), L n) + beta (n, 0)``
    and the minimum is the smallest singular value of ``J_n Q``, Q an
    orthonormal basis of that 2-D subspace.
    """
    n = direction / np.linalg.norm(direction)
    m = np.column_stack([
        np.concatenate([np.cross(n, t - point), rows.length * n]),
        np.concatenate([n, np.zeros(3)])])
    q, _ = np.linalg.qr(m)
    return float(np.linalg.svd(rows.matrix @ q, compute_uv=False)[-1])


class Rows:
    """The test's J_n at a pose, with its L."""

    def __init__(self, b, p, t, length):
        self.matrix = jacobian_rows(b, p, t, length)
        self.length = length


def build(builder, verdict_name, pose, **fields):
    return builder.build(Verdict(verdict_name, forwarded=pose, **fields),
                         'world', STAMP)


# -- the markers' layout ----------------------------------------------------

def test_layout_frame_stamp_and_ids(mech, data):
    builder = MarkerBuilder(mech)
    r, q = axis_angle([0.2, -0.1, 1.0], 7.0)
    pose = ((0.01, -0.02, 0.31), q)
    first = build(builder, 'pass', pose)
    assert [m.id for m in first.markers] == [0, 1, 2, 3]
    assert [m.type for m in first.markers] == [
        Marker.LINE_LIST, Marker.LINE_STRIP, Marker.LINE_STRIP, Marker.ARROW]
    for m in first.markers:
        assert m.ns == 'fpm_guard'
        assert m.header.frame_id == 'world'
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == STAMP
        assert m.pose.orientation.w == 1.0
        assert m.scale.x > 0.0
    # a builtin_interfaces/Time stamp and another frame, the same ids
    second = builder.build(Verdict('flag', forwarded=pose), 'base_link',
                           Time(sec=7, nanosec=8))
    assert [(m.ns, m.id, m.type) for m in second.markers] == [
        ('fpm_guard', 0, Marker.LINE_LIST), ('fpm_guard', 1, Marker.LINE_STRIP),
        ('fpm_guard', 2, Marker.LINE_STRIP), ('fpm_guard', 3, Marker.ARROW)]
    for m in second.markers:
        assert m.header.frame_id == 'base_link'
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (7, 8)


def test_nothing_forwarded_is_none(mech):
    builder = MarkerBuilder(mech)
    assert builder.build(Verdict('reject_band'), 'world', STAMP) is None
    assert builder.build(Verdict('reject_invalid'), 'world', STAMP) is None


@pytest.mark.parametrize('axis, degrees, t', [
    ([0, 0, 1], 0.0, (0.0, 0.0, 0.3)),
    ([0.3, -0.5, 1.0], 12.0, (0.02, -0.015, 0.29)),
    ([1.0, 0.4, -0.2], 9.0, (-0.03, 0.01, 0.34))])
def test_legs_and_outlines(mech, data, axis, degrees, t):
    r, q = axis_angle(axis, degrees)
    b, p = joints(data, t, r)
    array = build(MarkerBuilder(mech), 'pass', (t, q))
    legs, base, platform = array.markers[:3]
    ends = np.array([xyz(c) for c in legs.points]).reshape(6, 2, 3)
    np.testing.assert_allclose(ends[:, 0], b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ends[:, 1], p, rtol=0, atol=1e-12)
    for marker, want in ((base, b), (platform, p)):
        got = np.array([xyz(c) for c in marker.points])
        assert got.shape == (7, 3)
        np.testing.assert_allclose(got[:6], want, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got[6], got[0])     # closed


def test_quaternion_need_not_be_unit(mech, data):
    """A forwarded command's quaternion is drawn as the guard read it."""
    r, q = axis_angle([0.1, 0.2, 1.0], 10.0)
    t = (0.0, 0.01, 0.3)
    b, p = joints(data, t, r)
    array = build(MarkerBuilder(mech), 'pass', (t, tuple(3.0 * c for c in q)))
    ends = np.array([xyz(c) for c in array.markers[0].points]).reshape(6, 2, 3)
    np.testing.assert_allclose(ends[:, 1], p, rtol=0, atol=1e-12)


# -- colours ------------------------------------------------------------------

@pytest.mark.parametrize('verdict, colour', [
    ('pass', 'green'), ('flag', 'yellow'), ('escape', 'yellow'),
    ('clamp', 'yellow'), ('reject_band', 'red'), ('reject_crossing', 'red'),
    ('reject_limits', 'red')])
def test_leg_colour_per_verdict(mech, verdict, colour):
    builder = MarkerBuilder(mech)
    pose = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
    assert leg_hues(build(builder, verdict, pose)) == [colour] * 6
    # and back: the colours are refilled on every build
    other = 'green' if colour != 'green' else 'yellow'
    name = 'pass' if other == 'green' else 'flag'
    assert leg_hues(build(builder, name, pose)) == [other] * 6


def test_held_pose_drawn_red_where_it_is(mech, data):
    """``on_reject: hold``: the held pose, not the rejected command."""
    guard = Guard(mech, GuardConfig(on_reject='hold'))
    r0, q0 = axis_angle([0, 0, 1], 20.0)
    home = ((0.0, 0.0, 0.3), q0)
    assert guard.step(*home).verdict == 'pass'
    verdict = guard.step((0.0, 0.0, 0.3), axis_angle([0, 0, 1], 90.0)[1])
    assert verdict.verdict.startswith('reject') and verdict.held
    array = MarkerBuilder(mech).build(verdict, 'world', STAMP)
    b, p = joints(data, home[0], r0)
    ends = np.array([xyz(c) for c in array.markers[0].points]).reshape(6, 2, 3)
    np.testing.assert_allclose(ends[:, 1], p, rtol=0, atol=1e-12)
    assert leg_hues(array) == ['red'] * 6


@pytest.mark.parametrize('codes, limits, legs', [
    (('leg_length_max:3',), (), {2}),
    (('leg_length_min:1', 'platform_joint_angle:2'), (), {0, 1}),
    ((), (('base_joint_angle:5', 40.0, 35.0),), {4}),
    (('leg_length_max:6',), (('leg_length_max:6', 0.43, 0.42),
                             ('leg_length_min:4', 0.27, 0.28)), {3, 5}),
    (('position_max:z', 'rotation', 'step_translation', 'band',
      'crossing:touch', 'invalid:frame'), (), set())])
def test_limit_legs_magenta(mech, codes, limits, legs):
    builder = MarkerBuilder(mech)
    pose = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
    for verdict, colour in (('clamp', 'yellow'), ('reject_limits', 'red')):
        hues = leg_hues(build(builder, verdict, pose, codes=codes,
                              limits=limits))
        assert hues == ['magenta' if k in legs else colour
                        for k in range(6)]
    # the next pose without codes has no magenta leg left
    assert leg_hues(build(builder, 'pass', pose)) == ['green'] * 6


def test_leg_of():
    assert [leg_of(c) for c in ('leg_length_max:1', 'leg_length_min:6',
                                'base_joint_angle:5',
                                'platform_joint_angle:2')] == [0, 5, 4, 1]
    for code in ('leg_length_max:0', 'leg_length_max:7', 'leg_length_max',
                 'leg_length_max:x', 'position_min:x', 'step_rotation',
                 'crossing:start', ''):
        assert leg_of(code) is None


def test_real_limit_verdicts(data):
    """A guard with a stroke limit: flag_only and clamp verdicts."""
    with_limits = dict(data, limits={'leg_length': [0.30, 0.38]})
    mech = Mechanism.from_dict(with_limits)
    command = ((0.06, 0.0, 0.33), (0.0, 0.0, 0.0, 1.0))
    b, p = joints(data, command[0], np.eye(3))
    over = {k for k in range(6) if np.linalg.norm(p[k] - b[k]) > 0.38}
    assert over == {2, 5}                   # the test's own leg lengths
    for config, verdict, colour in (
            (GuardConfig(mode='flag_only'), 'reject_limits', 'red'),
            (GuardConfig(on_reject='clamp'), 'clamp', 'yellow')):
        guard = Guard(mech, config)
        assert guard.step((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0)).accepted
        v = guard.step(*command)
        assert v.verdict == verdict
        array = MarkerBuilder(mech).build(v, 'world', STAMP)
        assert leg_hues(array) == ['magenta' if k in over else colour
                                   for k in range(6)]
        t = v.forwarded[0]
        b, p = joints(data, t, np.eye(3))
        ends = np.array([xyz(c) for c in array.markers[0].points])
        np.testing.assert_allclose(ends.reshape(6, 2, 3)[:, 1], p, rtol=0,
                                   atol=1e-12)


# -- the uncontrolled twist ---------------------------------------------------

def own_det_normalized(data, t, r):
    b, p = joints(data, t, r)
    return np.linalg.det(jacobian_rows(b, p, np.asarray(t),
                                       data['characteristic_length']))


def test_no_arrow_far_from_the_locus(mech, data):
    builder = MarkerBuilder(mech)
    r, q = axis_angle([0, 0, 1], 90.0)
    near = build(builder, 'flag', ((0.0, 0.0, 0.3), q))
    assert near.markers[3].action == Marker.ADD
    r0, q0 = axis_angle([0.1, 0.0, 1.0], 5.0)
    t0 = (0.0, 0.0, 0.3)
    assert abs(own_det_normalized(data, t0, r0)) > 1.0
    far = build(builder, 'pass', (t0, q0))
    arrow = far.markers[3]
    assert (arrow.ns, arrow.id, arrow.action) == ('fpm_guard', 3,
                                                  Marker.DELETE)
    assert arrow.header.frame_id == 'world'


def test_near_threshold(mech, data):
    r, q = axis_angle([0, 0, 1], 85.0)
    t = (0.0, 0.0, 0.3)
    det = abs(own_det_normalized(data, t, r))
    assert 0.05 < det < 0.25
    assert build(MarkerBuilder(mech), 'flag', (t, q)).markers[3].action == \
        Marker.ADD                                  # default near = 0.25
    assert build(MarkerBuilder(mech, near=0.05), 'flag', (t, q)).markers[
        3].action == Marker.DELETE
    assert build(MarkerBuilder(mech, near=det * 1.01), 'flag', (t, q)
                 ).markers[3].action == Marker.ADD
    assert build(MarkerBuilder(mech, near=det * 0.99), 'flag', (t, q)
                 ).markers[3].action == Marker.DELETE


def test_near_threshold_is_the_guards_det_normalized(mech, data):
    """The arrow's test is ``|det J_n| < near`` on evaluate's own bits.

    The markers compute ``det J_n`` by the core's single-pose path: near
    one ulp above ``|det_normalized|`` of :meth:`Mechanism.evaluate`
    draws the arrow, near equal to it does not, at poses around the
    Fichter twist (which the test's own det J_n puts below 0.25).
    """
    rng = np.random.default_rng(3)
    for degrees in rng.uniform(80.0, 100.0, 12):
        r, q = axis_angle(rng.normal(scale=0.05, size=3) + [0, 0, 1],
                          degrees)
        t = tuple(rng.normal(scale=0.01, size=3) + [0.0, 0.0, 0.3])
        assert abs(own_det_normalized(data, t, r)) < 0.25
        det = abs(mech.evaluate(t, q).det_normalized)
        above = float(np.nextafter(det, np.inf))
        assert build(MarkerBuilder(mech, near=above), 'flag', (t, q)
                     ).markers[3].action == Marker.ADD
        assert build(MarkerBuilder(mech, near=det), 'flag', (t, q)
                     ).markers[3].action == Marker.DELETE


@pytest.mark.parametrize('degrees', [90.0, -90.0])
def test_fichter_twist_axis_is_the_null_twist(mech, data, degrees):
    """At the Fichter singularity the arrow's axis carries J's null twist."""
    t = np.array([0.0, 0.0, 0.3])
    r, q = axis_angle([0, 0, 1], degrees)
    b, p = joints(data, t, r)
    length = data['characteristic_length']
    rows = Rows(b, p, t, length)
    sigma = np.linalg.svd(rows.matrix, compute_uv=False)
    assert sigma[-1] < 1e-12 * sigma[0]             # singular indeed
    start, end = arrow_axis(build(MarkerBuilder(mech), 'reject_band',
                                  (tuple(t), q)))
    direction = end - start
    np.testing.assert_allclose(np.linalg.norm(direction), 2 * length,
                               rtol=1e-9)
    assert axis_residual(rows, t, 0.5 * (start + end), direction) < 1e-9
    # the raw (unnormalized) Jacobian of the definition too
    n = direction / np.linalg.norm(direction)
    mid = 0.5 * (start + end)
    raw = jacobian_rows(b, p, t)
    base = np.concatenate([np.cross(n, t - mid), n])
    pitch = np.concatenate([n, np.zeros(3)])
    h = -((raw @ base) @ (raw @ pitch)) / np.sum((raw @ pitch) ** 2)
    twist = base + h * pitch
    assert np.linalg.norm(raw @ twist) < 1e-9 * np.linalg.norm(raw) * \
        np.linalg.norm(twist)
    # the Fichter axis: vertical, through the platform centre (the
    # geometry's coordinates have 6 digits)
    assert abs(abs(n[2]) - 1.0) < 1e-9
    centre = p.mean(axis=0)
    assert np.linalg.norm((mid - centre)[:2]) < 1e-5
    assert abs(mid[2] - centre[2]) < 1e-9           # the nearest point


def singular_pose(data, axis, t, low, high):
    """Bisect the angle about ``axis`` where the test's det J changes sign."""
    def det(a):
        return own_det_normalized(data, t, axis_angle(axis, a)[0])
    f_low = det(low)
    assert f_low * det(high) < 0.0
    for _ in range(200):
        mid = 0.5 * (low + high)
        if mid in (low, high):
            break
        if (det(mid) < 0.0) == (f_low < 0.0):
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def test_generic_singular_axis(mech, data):
    """A singular pose off the symmetric family: the axis misses the centre.

    The test's own null twist (SVD of its own J_n) gives the axis by the
    test's formula; the arrow lies on it, and J applied to the twist about
    the arrow's axis (best pitch) is ~0.
    """
    t = np.array([0.02, -0.01, 0.32])
    axis = [0.3, -0.2, 1.0]
    degrees = singular_pose(data, axis, t, 60.0, 100.0)
    r, q = axis_angle(axis, degrees)
    b, p = joints(data, t, r)
    length = data['characteristic_length']
    rows = Rows(b, p, t, length)
    _, sigma, vt = np.linalg.svd(rows.matrix)
    assert sigma[-1] < 1e-10 * sigma[0]
    # the test's axis of its null twist, nearest the centre of the P_i
    v, w = vt[-1, :3], vt[-1, 3:] / length
    centre = p.mean(axis=0)
    vc = v + np.cross(w, centre - t)
    foot = centre + np.cross(w, vc) / (w @ w)
    start, end = arrow_axis(build(MarkerBuilder(mech), 'reject_band',
                                  (tuple(t), q)))
    mid = 0.5 * (start + end)
    n = (end - start) / np.linalg.norm(end - start)
    assert abs(abs(n @ w) / np.linalg.norm(w) - 1.0) < 1e-9
    np.testing.assert_allclose(mid, foot, rtol=0, atol=1e-9)
    assert np.linalg.norm(foot - centre) > 1e-3     # not through the centre
    assert axis_residual(rows, t, mid, n) < 1e-9


def test_platform_frame_origin_does_not_move_the_arrow(mech, data):
    """The same physical pose with the platform frame's origin moved.

    ``a_i' = a_i + c`` and ``t' = t - R c`` give the same joint centres:
    the legs and the arrow (an axis in space) must not change, although
    the twist's reference point ``t'`` is now off the platform centre.
    """
    c = np.array([0.03, -0.02, 0.01])
    moved = Mechanism(np.array(data['base_points']),
                      np.array(data['platform_points']) + c,
                      home_position=np.array(data['home']['position']) - c,
                      characteristic_length=data['characteristic_length'])
    t = np.array([0.02, -0.01, 0.32])
    axis = [0.3, -0.2, 1.0]
    r, q = axis_angle(axis, singular_pose(data, axis, t, 60.0, 100.0))
    one = build(MarkerBuilder(mech), 'reject_band', (tuple(t), q))
    ends = [np.array([xyz(k) for k in m.points]) for m in one.markers]
    two = build(MarkerBuilder(moved), 'reject_band', (tuple(t - r @ c), q))
    assert two.markers[3].action == Marker.ADD
    for marker, want in zip(two.markers, ends):
        np.testing.assert_allclose([xyz(k) for k in marker.points], want,
                                   rtol=0, atol=1e-9)


def test_near_arrow_is_the_least_controlled_twist(mech, data):
    """Near (not at) the locus: the twist of J_n's smallest singular value."""
    t = np.array([0.01, 0.02, 0.3])
    r, q = axis_angle([0.1, 0.1, 1.0], 84.0)
    b, p = joints(data, t, r)
    length = data['characteristic_length']
    rows = Rows(b, p, t, length)
    sigma = np.linalg.svd(rows.matrix, compute_uv=False)
    assert 0.02 < abs(np.prod(sigma)) < 0.25
    start, end = arrow_axis(build(MarkerBuilder(mech), 'flag',
                                  (tuple(t), q)))
    # over all twists, |J_n y| / |y| >= sigma_min, with equality only for
    # the smallest singular vector: the arrow's axis reaches it
    got = axis_residual(rows, t, 0.5 * (start + end), end - start)
    np.testing.assert_allclose(got, sigma[-1], rtol=1e-6)
    assert sigma[-2] > 1.5 * sigma[-1]              # and it is the least


def test_arrow_keeps_its_sign(mech):
    builder = MarkerBuilder(mech)
    pose = ((0.0, 0.0, 0.3), axis_angle([0, 0, 1], 90.0)[1])
    start, end = arrow_axis(build(builder, 'flag', pose))
    assert end[2] > start[2]                        # the first points up
    for sign in (1.0, -1.0, 1.0):
        builder.direction = (0.0, 0.0, sign)
        start, end = arrow_axis(build(builder, 'flag', pose))
        assert (end[2] - start[2]) * sign > 0.0
        start2, end2 = arrow_axis(build(builder, 'flag', pose))
        assert (end2[2] - start2[2]) * sign > 0.0
    # the builder remembers the last arrow's direction
    pose = ((0.02, -0.01, 0.32), axis_angle([1.0, 0.0, 0.2], 60.0)[1])
    builder = MarkerBuilder(mech, near=10.0)
    start, end = arrow_axis(build(builder, 'flag', pose))
    np.testing.assert_allclose(builder.direction, (end - start) / np.linalg
                               .norm(end - start), rtol=0, atol=1e-12)


def horizontal_leg_mechanism():
    """Each base joint at the height of its platform joint (pose t = 0).

    At ``t = 0``, ``R = I`` every leg is horizontal, so ``(e_z, 0)`` is a
    null twist; the joints' different heights keep the moments
    independent (rank 5).
    """
    ang = np.radians([0, 60, 120, 180, 240, 300])
    heights = np.array([0.0, 0.05, -0.03, 0.08, 0.02, -0.06])
    a = np.column_stack([0.15 * np.cos(ang + 0.3), 0.15 * np.sin(ang + 0.3),
                         heights])
    b = np.column_stack([0.3 * np.cos(ang - 0.2), 0.3 * np.sin(ang - 0.2),
                         heights])
    return Mechanism(b, a, home_position=[0.0, 0.0, 0.1],
                     characteristic_length=0.15), a, b


def test_translation_arrow_from_the_centre():
    mech, a, b = horizontal_leg_mechanism()
    t = np.zeros(3)
    p = t + a
    rows = Rows(b, p, t, 0.15)
    sigma = np.linalg.svd(rows.matrix, compute_uv=False)
    assert sigma[-1] < 1e-12 and sigma[-2] > 1e-3   # rank 5
    assert np.linalg.norm(rows.matrix @ [0, 0, 1, 0, 0, 0]) < 1e-15
    array = build(MarkerBuilder(mech), 'reject_band',
                  ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    start, end = arrow_axis(array)
    np.testing.assert_allclose(start, p.mean(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.abs(end - start), [0, 0, 0.15], rtol=0,
                               atol=1e-9)


# -- screw_axis ---------------------------------------------------------------

def test_screw_axis_of_known_screws():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        c = rng.normal(size=3)
        ref = rng.normal(size=3)
        h = rng.normal()
        speed = rng.uniform(0.5, 2.0)
        w = speed * n
        v_ref = h * w + np.cross(w, ref - c)        # velocity of ref
        point, direction, pitch = screw_axis(np.concatenate([v_ref, w]), ref)
        foot = c + ((ref - c) @ n) * n              # nearest point to ref
        np.testing.assert_allclose(point, foot, rtol=0, atol=1e-12)
        np.testing.assert_allclose(direction, n, rtol=0, atol=1e-12)
        assert pitch == pytest.approx(h, abs=1e-12)


def test_screw_axis_translation_and_errors():
    point, direction, pitch = screw_axis([0, 3.0, 4.0, 0, 0, 0], [1, 2, 3])
    assert point == (1.0, 2.0, 3.0) and pitch is None
    np.testing.assert_allclose(direction, [0, 0.6, 0.8])
    for bad in ([0.0] * 6, [math.nan, 0, 0, 0, 0, 1], [math.inf] + [0] * 5):
        with pytest.raises(ValueError, match='non-zero twist'):
            screw_axis(bad, [0, 0, 0])
    with pytest.raises(ValueError, match='6 and `reference` of 3'):
        screw_axis([0, 0, 1], [0, 0, 0])


def test_arrow_of_axis_translation_and_far_axis():
    centre = np.array([0.1, -0.2, 0.3])
    length = 0.15
    rng = np.random.default_rng(1)
    for scale, far in ((0.5, False), (AXIS_RANGE * 1.2, True)):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        off = np.cross(n, rng.normal(size=3))
        off *= scale * length / np.linalg.norm(off)  # axis point - centre
        h = 0.03
        w = 2.0 * n
        v = h * w + np.cross(w, centre - (centre + off))   # at the centre
        start, end = map(np.array, arrow_of(np.concatenate([v, w]), centre,
                                            length, previous=-n))
        if far:                 # drawn as the centre's velocity
            np.testing.assert_allclose(start, centre, rtol=0, atol=1e-15)
            want = v / np.linalg.norm(v)
            if want @ -n < 0.0:
                want = -want
            np.testing.assert_allclose(end - start, length * want, rtol=0,
                                       atol=1e-12)
        else:                   # on the axis, centred, along -n (previous)
            np.testing.assert_allclose(0.5 * (start + end), centre + off,
                                       rtol=0, atol=1e-12)
            np.testing.assert_allclose(end - start, -2 * length * n, rtol=0,
                                       atol=1e-12)
    start, end = arrow_of([0.0, 0.0, -2.0, 0.0, 0.0, 0.0], centre, length)
    np.testing.assert_allclose(start, centre, rtol=0, atol=0)
    np.testing.assert_allclose(end, centre + [0, 0, length], rtol=0,
                               atol=1e-15)


def test_bad_arguments(mech):
    with pytest.raises(ValueError, match='line_width > 0'):
        MarkerBuilder(mech, line_width=0.0)
    with pytest.raises(ValueError, match='near >= 0'):
        MarkerBuilder(mech, near=-1.0)
