"""Exact segment checks against dense sampling and constructed crossings."""

from fpm_guard.core import Mechanism
from fpm_guard.core import roots_in_unit_interval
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


def test_touch_is_found():
    # (s - 0.3)^2 (s + 2) (s - 3): a double root inside, no sign change.
    c = np.polynomial.polynomial.polyfromroots([0.3, 0.3, -2.0, 3.0])
    roots, on_locus = roots_in_unit_interval(c)
    assert not on_locus
    assert np.allclose(roots, [0.3], atol=1e-7)


def test_close_pair_and_endpoint_roots():
    c = np.polynomial.polynomial.polyfromroots([0.5, 0.5 + 1e-6, 1.7, -1.0])
    roots, _ = roots_in_unit_interval(c)
    assert roots.size >= 1 and np.all(np.abs(roots - 0.5) < 1e-5)
    c = np.polynomial.polynomial.polyfromroots([0.0, 2.0, 3.0])
    assert np.allclose(roots_in_unit_interval(c)[0], [0.0])


def test_no_roots_and_identically_zero():
    assert roots_in_unit_interval([1.0, 0.5, 0.1])[0].size == 0
    roots, on_locus = roots_in_unit_interval(np.zeros(10))
    assert on_locus


def test_segment_on_the_locus():
    mech = Mechanism.from_file()
    q = z_rotation(90)
    check = mech.segment(([0, 0, 0.25], q), ([0, 0, 0.4], q))   # Fichter
    assert check.on_locus and check.crosses


def test_bernstein_certificate():
    from fpm_guard.core.segment import sign_certified
    P = np.polynomial.polynomial
    assert sign_certified(P.polyfromroots([1.5, 2, -1, 3, 4, -2, 5, 6, 7]))
    # a dip below zero between samples is never certified away
    assert not sign_certified(P.polyfromroots([0.4, 0.41, 2, 3, 4, 5, 6, 7,
                                               8]))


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
        _, roots, on_locus = mech.crossings(ta, xa, tb, xb)
        if ok:
            certified += 1
            assert roots.size == 0 and not on_locus
    assert certified > 50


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
