"""Exact segment checks against dense sampling and constructed crossings."""

from math import comb

from fpm_guard.core import Mechanism
from fpm_guard.core import sign_on_unit_interval
from helpers import random_mechanism
from helpers import random_pose
from helpers import z_rotation
import numpy as np
import pytest


def _dense_sign_changes(mech, start, end, n=4001):
    ta, tb = np.asarray(start[0]), np.asarray(end[0])
    xa, xb = mech.rodrigues(start[1]), mech.rodrigues(end[1])
    s = np.linspace(0, 1, n)
    t = ta + s[:, None] * (tb - ta)
    x = xa + s[:, None] * (xb - xa)
    r = mech.rotation(x)
    p = t[:, None, :] + np.einsum('npq,iq->nip', r, mech.platform_points)
    u = p - mech.base_points
    v = np.cross(p - t[:, None, :], u)
    det = np.linalg.det(np.concatenate([u, v], axis=2).swapaxes(1, 2))
    flips = np.flatnonzero(np.sign(det[:-1]) != np.sign(det[1:]))
    return s[flips] + 0.5 / (n - 1)


@pytest.mark.parametrize('seed', range(8))
def test_roots_match_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    mech = random_mechanism(rng)
    start, end = random_pose(rng), random_pose(rng)
    check = mech.segment(start, end)
    expected = _dense_sign_changes(mech, start, end)
    assert len(check.crossings) == len(expected)
    assert np.allclose(check.crossings, expected, atol=1e-3)


def test_coefficients_reproduce_the_polynomial():
    rng = np.random.default_rng(11)
    mech = random_mechanism(rng)
    start, end = random_pose(rng), random_pose(rng)
    check = mech.segment(start, end)
    xa, xb = mech.rodrigues(start[1]), mech.rodrigues(end[1])
    for s in np.linspace(0, 1, 13):
        t = start[0] + s * (end[0] - start[0])
        x = xa + s * (xb - xa)
        assert np.polyval(check.coefficients[::-1], s) == pytest.approx(
            mech.polynomial(t, x), rel=1e-7, abs=1e-12)


def test_segment_built_to_cross_twice_between_safe_poses():
    """A twist about z from -112.6 to +112.6 deg passes both Fichter poses."""
    mech = Mechanism.from_file()
    t = [0.0, 0.0, 0.3]
    angle = np.degrees(2 * np.arctan(1.5))              # x3 = -1.5 .. 1.5
    start, end = (t, z_rotation(-angle)), (t, z_rotation(angle))
    for pose in (start, end):
        assert abs(mech.evaluate(*pose).det_normalized) > 0.05
    check = mech.segment(start, end)
    assert check.crosses and not check.on_locus
    assert np.allclose(check.crossings, [1 / 6, 5 / 6], atol=1e-9)
    assert check.min_abs_det_normalized < 1e-9
    short = mech.segment(start, (t, z_rotation(-100)))
    assert not short.crosses and short.min_abs_det_normalized > 0.05


P = np.polynomial.polynomial


def _padded(c):
    """Bernstein form of monomials (low to high), tiny honest bounds."""
    from fpm_guard.core.segment import bernstein
    c = np.concatenate([c, np.zeros(10 - len(c))])
    return bernstein(c, 1e-15 * np.abs(c) + 1e-300)


def test_touch_is_found():
    # (s - 0.3)^2 (s + 2) (s - 3): a double root inside, no sign change.
    check = sign_on_unit_interval(*_padded(P.polyfromroots(
        [0.3, 0.3, -2.0, 3.0])), first_only=False)
    assert check.status == 'touch' and not check.clear
    assert np.allclose(check.touches, [0.3], atol=1e-6)


def test_close_pair_and_endpoint_roots():
    check = sign_on_unit_interval(*_padded(P.polyfromroots(
        [0.5, 0.5 + 1e-6, 1.7, -1.0])), first_only=False)
    assert not check.clear
    assert all(abs(s - 0.5) < 1e-5 for s in check.crossings + check.touches)
    check = sign_on_unit_interval(*_padded(P.polyfromroots([0.0, 2.0, 3.0])))
    assert check.status == 'start' and check.first == 0.0
    check = sign_on_unit_interval(*_padded(P.polyfromroots([1.0, 2.0, 3.0])))
    assert check.status == 'end' and check.first == 1.0


def test_a_crossing_right_after_the_start_is_found():
    """The start close to the locus (relative to the coefficients' size)."""
    for root in (1e-6, 1e-9, 1e-12):
        c = P.polyfromroots([root, 5.0, -7.0, 9.0, 11.0]) * 1e4
        check = sign_on_unit_interval(*_padded(c))
        assert check.status == 'crossing', root
        assert check.first < 10 * root


def test_no_roots_and_identically_zero():
    assert sign_on_unit_interval(*_padded(np.array([1.0, 0.5, 0.1]))).clear
    assert sign_on_unit_interval(np.zeros(10),
                                 np.full(10, 1e-20)).status == 'on_locus'


def test_undecidable_is_never_clear():
    """Bounds as large as the polynomial: no decision, no pass."""
    b, _ = _padded(P.polyfromroots([1.5, 2, -1, 3, 4, -2, 5, 6, 7]))
    check = sign_on_unit_interval(b, np.abs(b) * 2)
    assert not check.clear
    check = sign_on_unit_interval(b * np.inf, np.abs(b))
    assert check.status == 'overflow'


def test_segment_on_the_locus():
    mech = Mechanism.from_file()
    q = z_rotation(90)
    check = mech.segment(([0, 0, 0.25], q), ([0, 0, 0.4], q))   # Fichter
    assert check.crosses and check.status in ('on_locus', 'start')


def test_bernstein_certificate():
    assert sign_on_unit_interval(*_padded(P.polyfromroots(
        [1.5, 2, -1, 3, 4, -2, 5, 6, 7]))).clear
    # a dip below zero between samples is never certified away
    check = sign_on_unit_interval(*_padded(P.polyfromroots(
        [0.4, 0.41, 2, 3, 4, 5, 6, 7, 8])), first_only=False)
    assert check.status == 'crossing'
    assert np.allclose(check.crossings, [0.4, 0.41], atol=1e-9)


def test_step_certificate_agrees_with_the_exact_check():
    """Never certifies a step that crosses; certifies small safe steps."""
    rng = np.random.default_rng(12)
    mech = random_mechanism(rng)
    certified = 0
    for _ in range(300):
        (ta, qa) = random_pose(rng)
        size = 10.0 ** rng.uniform(-4, -0.5)
        tb = ta + rng.normal(scale=size, size=3)
        xa = mech.rodrigues(qa)
        xb = xa + rng.normal(scale=size, size=3)
        anchor = max(abs(mech.polynomial(ta, xa)), abs(mech.polynomial(tb,
                                                                       xb)))
        ok = mech.step_certified(ta, xa, tb, xb, anchor)
        if ok:
            certified += 1
            assert mech.crossings(ta, xa, tb, xb)[1].clear
            assert not _dense_sign_changes(
                mech, (ta, qa), (tb, _quaternion(mech, xb))).size
    assert certified > 50


def _quaternion(mech, x):
    """Orientation of Rodrigues parameters ``x`` measured from home."""
    from fpm_guard.core.rotations import quaternion_multiply
    rel = np.concatenate([x, [1.0]]) / np.sqrt(1.0 + x @ x)
    return quaternion_multiply(mech.home_orientation, rel)


def test_step_certificate_is_its_written_out_loops():
    """The written-out arithmetic of StepCertificate makes the loops' decisions.

    The reference below is the certificate as loops over the six
    coordinates (corner, reuse test, slope as a left-to-right sum); on a
    random walk with jumps, NaN and negative zeros both give the same
    answers and keep the same boxes.
    """
    import math
    from fpm_guard.core import certificate as cert

    class Loops:
        def __init__(self, polynomial, length):
            self.polynomial = polynomial
            self.pad = [cert.PAD * length] * 3 + [cert.PAD] * 3
            self.box = None

        def __call__(self, ta, xa, tb, xb, anchor):
            a, b = [*ta, *xa], [*tb, *xb]
            corner = [max(abs(u), abs(v)) for u, v in zip(a, b)]
            box = self.box
            if box is None or any(
                    c > o or o > cert.REUSE_FACTOR * c + cert.PAD_REUSE * p
                    for c, o, p in zip(corner, box[0], self.pad)):
                outer = [cert.GROWTH * c + p
                         for c, p in zip(corner, self.pad)]
                value, partials = self.polynomial.box_bounds(outer[:3],
                                                             outer[3:])
                partials = partials.tolist()
                if not all(map(math.isfinite, partials)):
                    return False
                box = self.box = (outer, value, partials)
            slope = sum(abs(v - u) * g for u, v, g in zip(a, b, box[2]))
            return anchor > cert.SLOPE_MARGIN * slope

    m = Mechanism.from_file()
    new = cert.StepCertificate(m.polynomial, m.characteristic_length)
    ref = Loops(m.polynomial, m.characteristic_length)
    rng = np.random.default_rng(1)
    t, x = np.array([0.0, 0.0, 0.3]), np.zeros(3)
    certified = 0
    for i in range(4000):
        if rng.random() < 0.01:
            t = rng.normal(scale=0.05, size=3) + [0.0, 0.0, 0.3]
            x = rng.normal(scale=0.2, size=3)
        dt = rng.normal(scale=10 ** rng.uniform(-7, -2), size=3)
        dx = rng.normal(scale=10 ** rng.uniform(-7, -2), size=3)
        if rng.random() < 0.02:
            dt[rng.integers(3)] = np.nan
        if rng.random() < 0.02:
            x[rng.integers(3)] = -0.0
        args = t.tolist(), x.tolist(), (t + dt).tolist(), (x + dx).tolist()
        anchor = 10 ** rng.uniform(-9, -3)
        got = new(*args, anchor)
        assert got == ref(*args, anchor), i
        assert (new._box is None) == (ref.box is None), i
        if new._box is not None:
            assert new._box[0] == ref.box[0] and new._box[2] == ref.box[2]
        certified += got
        if np.all(np.isfinite(dt)):
            t, x = t + dt, x + dx
    assert 1000 < certified < 3900


def test_coefficient_bounds_hold_against_extended_precision():
    """The bounds of the polynomial's coefficients cover their rounding."""
    from fpm_guard.core.polynomial import _factors, _tables
    if np.finfo(np.longdouble).eps > 1e-18:
        pytest.skip('no extended precision on this platform')
    demo = Mechanism.from_file()
    offset = [Mechanism(demo.base_points + d, demo.platform_points,
                        [0.0, 0.0, 0.3])
              for d in ([-167.491, -420.668, -212.096], [485.155, -388.841, -321.6])]
    for mech in offset + [random_mechanism(np.random.default_rng(seed))
                          for seed in range(3)]:
        base, plat = mech.base_points, mech.platform_points
        f = [np.asarray(k, dtype=np.longdouble)
             for k in _factors(base.astype(np.longdouble),
                               plat.astype(np.longdouble),
                               mech.home_rotation.astype(np.longdouble))]
        _, _, mt, mx = _tables()
        tensor = np.einsum('nap,nbq,ncr->abcpqr', *f)
        exact = mt.T.astype(np.longdouble) @ (
            tensor.reshape(64, 1000) @ mx.astype(np.longdouble))
        diff = np.abs(exact - mech.polynomial.coefficients)
        assert np.all(diff <= mech.polynomial.error)


def test_far_off_base_cluster_is_never_certified_across_the_locus():
    """A base far from its frame's origin: heavy cancellation (attack).

    The step crosses det J = 0 (shown in exact rational arithmetic) just
    before its end; the coefficients' rounding bounds must cover the
    cancellation, so that the check never calls it clear.
    """
    demo = Mechanism.from_file()
    mech = Mechanism(demo.base_points + [-167.491, -420.668, -212.096],
                     demo.platform_points, [0.0, 0.0, 0.3])
    a = ((0.37193773158929844, -0.2624200905351627, -0.03995412203429087),
         (0.014036684852148417, -0.07313379547428482, -0.6415990864979737,
          0.7634166828428971))
    b = ((0.40992611407515467, -0.29385608441329125, -0.07019305138878315),
         (0.02023706697241724, -0.0725116003030705, -0.6471779235875922,
          0.7586127234384447))
    assert mech.segment(a, b).crosses
    for m in (demo, random_mechanism(np.random.default_rng(0))):
        assert np.max(m.polynomial.error) < 1e-9 * np.max(
            np.abs(m.polynomial.coefficients))


def test_along_matches_direct_evaluation_and_bounds_it():
    rng = np.random.default_rng(14)
    mech = random_mechanism(rng)
    for _ in range(20):
        (ta, qa), (tb, qb) = random_pose(rng), random_pose(rng)
        xa, xb = mech.rodrigues(qa), mech.rodrigues(qb)
        b, e = mech.polynomial.along(ta, xa, tb, xb)
        s = np.linspace(0, 1, 11)
        direct = mech.polynomial(ta + s[:, None] * (tb - ta),
                                 xa + s[:, None] * (xb - xa))
        basis = np.array([[comb(9, k) * v ** k * (1 - v) ** (9 - k)
                           for k in range(10)] for v in s])
        assert np.all(np.abs(basis @ b - direct)
                      <= basis @ e + 1e-12 * np.abs(direct))
        # the ends are the ends' values
        assert b[0] == pytest.approx(direct[0], rel=1e-12)
        assert b[-1] == pytest.approx(direct[-1], rel=1e-12)


def test_pose_error_bound_covers_the_difference_to_lu():
    """Plain-float det J against LAPACK, within the stated bound."""
    rng = np.random.default_rng(15)
    mech = random_mechanism(rng)
    for _ in range(200):
        t, q = random_pose(rng)
        e = mech.evaluate(t, q)
        lu = mech.det(t, q) * (1 + e.rodrigues @ e.rodrigues) ** 3
        assert abs(e.polynomial - lu) <= 2 * e.polynomial_error
        # in det J_n units: the guard decides down to |det J_n| ~ 1e-9
        assert e.polynomial_error * abs(e.det_normalized) < \
            1e-9 * abs(e.polynomial)


def test_box_bounds_bound_the_partials():
    rng = np.random.default_rng(13)
    mech = random_mechanism(rng)
    t_abs, x_abs = np.array([0.1, 0.1, 0.5]), np.array([0.3, 0.3, 0.3])
    value, partials = mech.polynomial.box_bounds(t_abs, x_abs)
    for _ in range(200):
        t = rng.uniform(-1, 1, 3) * t_abs
        x = rng.uniform(-1, 1, 3) * x_abs
        v, g = mech.polynomial.value_and_gradient(t, x)
        assert abs(v) <= value and np.all(np.abs(g) <= partials)


@pytest.mark.parametrize('scale', [1e-4, 1e-2, 1.0, 1e4])
def test_pose_bound_does_not_depend_on_the_units(scale):
    """A micro-hexapod is decided as well as a big one (moments over L)."""
    demo = Mechanism.from_file()
    mech = Mechanism(demo.base_points * scale, demo.platform_points * scale,
                     demo.home_position * scale)
    rng = np.random.default_rng(16)
    for _ in range(20):
        t, q = random_pose(rng, 0.5)
        t = (t - [0.0, 0.0, 0.4]) * 0.2 * scale + mech.home_position
        e = mech.evaluate(t, q)
        assert e.certain
        assert e.polynomial_error / abs(e.polynomial) * abs(
            e.det_normalized) < 1e-9


def test_a_sub_micron_mechanism_is_refused():
    """Below a micrometre the rounding bounds underflow (adversarial)."""
    from fpm_guard.core import GeometryError
    demo = Mechanism.from_file()
    with pytest.raises(GeometryError, match='less than 1e-06 m'):
        Mechanism(demo.base_points * 5e-35, demo.platform_points * 5e-35,
                  demo.home_position * 5e-35)
