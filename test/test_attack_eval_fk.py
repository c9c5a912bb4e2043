"""Attack on evaluate's fused det J and on the forward kinematics' chord steps.

Two changes attacked with fresh eyes:

1. ``Mechanism.evaluate`` takes ``det J`` and the leg lengths from one
   generated function per mechanism (``jacobian.columns_det``); the claim
   is the bits of ``columns_floats`` then the elimination loop
   (``det_floats_loop``), always, and ``det_floats`` of a 6x6 the loop's
   bits too.  Its ``certain`` flag must never be true where the exact
   ``det J`` has the other sign or is 0.
2. ``forward(..., near=result)`` reuses the result's factorization for
   chord steps; ``forward_batch`` was rewritten pose last.  A converged
   answer must still be on the start's side of ``det J = 0`` and reach the
   leg lengths within the tolerance.

Judged with formulas of this file: ``J`` from the definition (columns
``(u_i; (P_i - t) x u_i)``, ``u_i = t + R a_i - B_i``), ``np.linalg.det``,
and where floats are in doubt exact rationals (``fractions.Fraction``:
the rotation of the quaternion as given, ``R = M(q) / |q|^2``, every
product exact); inverse kinematics ``|t + R a_i - B_i|`` by numpy.

``FPM_GUARD_SOAK=1`` runs a larger soak (about 20 times the cases).
"""

import dataclasses
from fractions import Fraction
import functools
import math
from pathlib import Path

from fpm_guard.core import forward as fk
from fpm_guard.core import Mechanism
from fpm_guard.core.forward import forward
from fpm_guard.core.forward import forward_batch
from fpm_guard.core.jacobian import columns_det
from fpm_guard.core.jacobian import columns_floats
from fpm_guard.core.jacobian import det_floats
from fpm_guard.core.jacobian import det_floats_loop
from fpm_guard.core.rotations import pose_floats
from helpers import fraction_det
from helpers import GEOMETRY_FILES
from helpers import quaternion_product
from helpers import random_mechanism
from helpers import random_quaternion
from helpers import soak
from helpers import soak_settings
from helpers import twist
from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
BUNDLED = GEOMETRY_FILES

#: Cases per test: the default run stays at a few seconds; 20 times as many
#: with FPM_GUARD_SOAK=1 (helpers.soak).
SCALE = soak(1, 20)
SOAK = SCALE > 1

#: Where the numpy determinant is trusted for a sign (|det J_n|); below
#: it the exact rational determinant decides.
NUMPY_SIGN_FLOOR = 1e-8


def fuzz(examples):
    """Hypothesis settings: bounded, no deadline, the same examples."""
    return soak_settings(examples)


# -- formulas of the test ------------------------------------------------------

def rot(q):
    """Rotation matrix of a quaternion (x, y, z, w), any norm."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z),
         2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z,
         2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x),
         w * w - x * x - y * y + z * z]])


def ik(mech, t, q):
    """Leg lengths ``|t + R a_i - B_i|``."""
    p = np.asarray(t, dtype=float) + mech.platform_points @ rot(q).T
    return np.linalg.norm(p - mech.base_points, axis=1)


def det_n(mech, t, q):
    """``det J / (prod d_i L^3)`` by numpy, J from the definition."""
    t = np.asarray(t, dtype=float)
    p = t + mech.platform_points @ rot(q).T
    u = p - mech.base_points
    v = np.cross(p - t, u)
    det = np.linalg.det(np.vstack([u.T, v.T]))
    return det / (np.prod(np.linalg.norm(u, axis=1))
                  * mech.characteristic_length ** 3)


def exact_rotation(q):
    """Return the rotation of the quaternion as given, in rationals."""
    x, y, z, w = (Fraction(float(v)) for v in q)
    n = x * x + y * y + z * z + w * w
    return [[(w * w + x * x - y * y - z * z) / n, 2 * (x * y - w * z) / n,
             2 * (x * z + w * y) / n],
            [2 * (x * y + w * z) / n, (w * w - x * x + y * y - z * z) / n,
             2 * (y * z - w * x) / n],
            [2 * (x * z - w * y) / n, 2 * (y * z + w * x) / n,
             (w * w - x * x - y * y + z * z) / n]]


def exact_det(base, plat, t, q):
    """``det J`` of the float pose ``(t, q)``, exactly (a Fraction)."""
    r = exact_rotation(q)
    t = [Fraction(float(v)) for v in t]
    rows = []
    for a, b in zip(plat, base):
        a = [Fraction(float(v)) for v in a]
        b = [Fraction(float(v)) for v in b]
        p = [r[i][0] * a[0] + r[i][1] * a[1] + r[i][2] * a[2]
             for i in range(3)]
        u = [t[i] + p[i] - b[i] for i in range(3)]
        rows.append(u + [p[1] * u[2] - p[2] * u[1], p[2] * u[0] - p[0] * u[2],
                         p[0] * u[1] - p[1] * u[0]])
    return fraction_det(rows)


def exact_det_of(mech, t, q):
    return exact_det(mech.base_points.tolist(), mech.platform_points.tolist(),
                     list(t), list(q))


def side(mech, t, q):
    """Sign of det J at a pose: numpy where clear, else exact; 0 on it."""
    d = det_n(mech, t, q)
    if abs(d) > NUMPY_SIGN_FLOOR:
        return 1 if d > 0 else -1
    e = exact_det_of(mech, t, q)
    return (e > 0) - (e < 0)


def tolerance(mech):
    return fk.TOLERANCE * max(mech.size, mech.characteristic_length)


def same_bits(a, b):
    """Equal floats, zeros of one sign, or both NaN."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def scaled(mech, s, offset=(0.0, 0.0, 0.0)):
    """Build the mechanism with its numbers times ``s``, the base moved."""
    o = np.asarray(offset, dtype=float)
    return Mechanism(mech.base_points * s + o, mech.platform_points * s,
                     mech.home_position * s + o, mech.home_orientation,
                     mech.characteristic_length * s)


def assert_answer(mech, result, lengths, sign):
    """Check a converged answer: on the ``sign`` side, lengths within tol."""
    assert result.converged, result.reason
    got = side(mech, result.position, result.orientation)
    assert got == sign, (got, sign, result.det_normalized)
    residual = np.max(np.abs(ik(mech, result.position, result.orientation)
                             - lengths))
    # numpy's own rounding of the legs: a few ulps of the leg length
    assert residual <= tolerance(mech) + 8e-16 * np.max(lengths), residual


@functools.lru_cache(maxsize=None)
def _bundled(i):
    """Load a bundled geometry once (building one takes ~0.1 s)."""
    return Mechanism.from_file(BUNDLED[i])


@functools.lru_cache(maxsize=None)
def _scaled(i, s, offset=(0.0, 0.0, 0.0)):
    return scaled(_bundled(i), s, offset)


def _demo():
    return _bundled(0)


@pytest.fixture(scope='module')
def demo():
    return _demo()


# -- 1. columns_det and det_floats against the loop, bit for bit -------------

SPECIALS = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-300,
            -1e-300, 1e-150, 1e150, -1e150, 1e300, 1.0, -1.0, 0.5, 3.0,
            -2.0, 1e-8, 1e8, 0.1, 1.7976931348623157e308]


def _hostile_legs(rng):
    """Joint centres (6, 2, 3) of many kinds, as nested tuples of floats."""
    out = []
    for mech in map(_bundled, range(3)):
        legs = np.stack([mech.platform_points, mech.base_points], axis=1)
        out += [legs, legs * 1e3, legs * 1e-3, legs * 1e6, -legs,
                legs + [1e5, -1e5, 3e4]]
    for _ in range(4 * SCALE):
        out.append(rng.normal(size=(6, 2, 3)) * 10.0 ** rng.integers(-8, 8))
        out.append(rng.choice(SPECIALS, size=(6, 2, 3)))
        out.append(rng.integers(-2, 3, size=(6, 2, 3)).astype(float))
        out.append(rng.normal(size=(6, 2, 3))
                   * 10.0 ** rng.integers(-300, 300, size=(6, 2, 3)))
    a = np.array([[0.1, 0.0, -0.0], [0.1, 0.0, 0.0], [-0.0, 0.2, 0.0],
                  [0.0, -0.2, -0.0], [0.3, 0.3, 0.0], [-0.3, 0.3, 0.0]])
    out.append(np.stack([a, a * 2.0], axis=1))       # repeated rows, ties
    out.append(np.stack([a, a * -0.0], axis=1))      # the base at -0.0
    return [tuple((tuple(map(float, p)), tuple(map(float, b)))
                  for p, b in legs) for legs in out]


def _hostile_poses(rng, n):
    yield [0.0, 0.0, 0.0], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    yield [-0.0, -0.0, -0.0], [[-0.0, 1.0, 0.0], [1.0, 0.0, -0.0],
                               [0.0, -0.0, 1.0]]
    for k in range(n):
        if k % 3 == 0:
            yield (rng.choice(SPECIALS, size=3).tolist(),
                   rng.choice(SPECIALS, size=(3, 3)).tolist())
        elif k % 3 == 1:
            yield (rng.integers(-2, 3, size=3).astype(float).tolist(),
                   rng.integers(-1, 2, size=(3, 3)).astype(float).tolist())
        else:
            _, _, r = pose_floats(random_quaternion(rng, 3.0).tolist())
            yield rng.normal(scale=10.0 ** rng.integers(-3, 4),
                             size=3).tolist(), r


def _check_fused(pairs, t, r, fused=None):
    fused = fused or columns_det(pairs)
    with np.errstate(all='ignore'):
        columns, lengths = columns_floats(t, r, pairs)
        det, got = fused(t, r)
        want = det_floats_loop([c[:] for c in columns])
        unrolled = det_floats([c[:] for c in columns])
    assert same_bits(det, want), (pairs, t, r, det, want)
    assert same_bits(unrolled, want), (pairs, t, r, unrolled, want)
    assert len(got) == 6 and all(map(same_bits, got, lengths))


def test_columns_det_is_the_loop_on_hostile_geometries():
    rng = np.random.default_rng(2026)
    for pairs in _hostile_legs(rng):
        fused = columns_det(pairs)
        for t, r in _hostile_poses(rng, 6):
            _check_fused(pairs, t, r, fused)


def test_columns_det_at_exactly_singular_poses():
    # planar (every leg in the base plane), legs through one point, a
    # Fichter twist of the demo: the fused function's bits, and the
    # determinant 0 or tiny, as the loop's
    a = [(0.125, 0.0625, 0.0), (0.0625, 0.125, 0.0), (-0.125, 0.0625, 0.0),
         (-0.125, -0.0625, 0.0), (0.0625, -0.125, 0.0), (0.0, -0.125, 0.0)]
    flat = tuple((p, (2 * p[0] + 0.0625, -p[1] * 1.5, 0.0)) for p in a)
    eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for t in ([0.0, 0.0, 0.0], [0.0, 0.0, -0.0], [0.01, -0.02, 0.0]):
        _check_fused(flat, t, eye)
        assert columns_det(flat)(t, eye)[0] == 0.0
    concurrent = _concurrent_mechanism()
    t, q = (0.0, 0.0, 0.25), (0.0, 0.0, 0.0, 1.0)
    _, _, r = pose_floats(q)
    _check_fused(concurrent._legs, list(t), r)
    assert exact_det_of(concurrent, t, q) == 0
    demo = _demo()
    for deg in (90.0, -90.0, 89.99999999999999, 90.00000000000001):
        t, q = twist(deg, 0.3)
        _, _, r = pose_floats(q)
        _check_fused(demo._legs, list(t), r)


_FLOAT = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, allow_subnormal=True),
    st.floats(min_value=-4.0, max_value=4.0, allow_subnormal=True),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 2.0, 0.5, 5e-324, 1e-300]))


def _numbers(n, mix=None):
    """Draw lists of n floats: a hostile mix, or full mantissas at one scale.

    The mix overflows to NaN in most examples, and hypothesis favours
    simple values; numbers drawn from a seed have full mantissas, where
    every rounding shows (a reassociated sum changes the bits in about
    one case in five).
    """
    def generic(seed):
        rng = np.random.default_rng(seed)
        v = rng.uniform(-1.0, 1.0, n) * 10.0 ** rng.integers(-3, 4)
        v[rng.uniform(size=n) < 0.2] = 0.0           # zeros and ties
        return v.tolist()
    return st.one_of(st.lists(_FLOAT if mix is None else mix, min_size=n,
                              max_size=n),
                     st.integers(0, 2 ** 32 - 1).map(generic))


@fuzz(60)
@given(_numbers(36), _numbers(12))
def test_columns_det_is_the_loop_hypothesis(coords, pose):
    pairs = tuple((tuple(coords[6 * i:6 * i + 3]),
                   tuple(coords[6 * i + 3:6 * i + 6])) for i in range(6))
    t = pose[:3]
    r = [pose[3:6], pose[6:9], pose[9:12]]
    _check_fused(pairs, t, r)


_ENTRY = st.one_of(
    st.floats(allow_subnormal=True),                 # NaN and inf too
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 2.0, -2.0, 5e-324, -5e-324]),
    st.integers(-2, 2).map(float))


@fuzz(150)
@given(_numbers(36, _ENTRY))
def test_det_floats_unrolled_is_the_loop_hypothesis(entries):
    rows = [entries[6 * i:6 * i + 6] for i in range(6)]
    with np.errstate(all='ignore'):
        got = det_floats([r[:] for r in rows])
        want = det_floats_loop([r[:] for r in rows])
    assert same_bits(got, want), (rows, got, want)


def test_evaluate_takes_the_loops_bits():
    # end to end: Mechanism.evaluate's det_j and lengths are the loop's on
    # the pose's own rotation rows, on bundled, random and scaled geometries
    rng = np.random.default_rng(8)
    mechs = [_bundled(i) for i in range(3)] + [random_mechanism(rng)]
    mechs += [_scaled(0, 1e3), _scaled(0, 1e-3),
              _scaled(1, 1.0, (2e4, -1e4, 5e3))]
    for mech in mechs:
        legs = tuple(zip(map(tuple, mech.platform_points.tolist()),
                         map(tuple, mech.base_points.tolist())))
        home = tuple(mech.home_orientation.tolist())
        for _ in range(8 * SCALE):
            t = (mech.home_position
                 + rng.normal(scale=0.1 * mech.size, size=3)).tolist()
            q = quaternion_product(home, random_quaternion(rng, 1.2)).tolist()
            ev = mech.evaluate(t, q)
            _, _, r = pose_floats(q, home)
            columns, lengths = columns_floats(tuple(t), r, legs)
            assert same_bits(ev.det_j, det_floats_loop(columns))
            assert ev.lengths == tuple(lengths)


@pytest.mark.parametrize('bad', [math.inf, -math.inf, math.nan])
def test_columns_det_non_finite_joint_centres(bad):
    pairs = (((bad, 0.1, 0.0), (0.0, 0.0, 0.0)),) + tuple(
        ((0.1 * i, 0.0, 0.0), (0.0, 0.2 * i, 0.3)) for i in range(1, 6))
    eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    _check_fused(pairs, [0.0, 0.0, 0.3], eye)


# -- 2. the certain flag against the exact det J --------------------------------

def _concurrent_mechanism():
    """Build a 6-6 whose legs all pass through (0, 0, 1) at t = (0, 0, 0.25).

    Dyadic numbers: the platform points, the pose and the base points
    ``C + lambda_i (P_i - C)`` are exact in floats, and the exact det J
    there is 0.
    """
    a = np.array([[0.125, 0.0625, 0.0], [0.0625, 0.125, 0.0],
                  [-0.125, 0.0625, 0.0], [-0.125, -0.0625, 0.0],
                  [0.0625, -0.125, 0.0], [0.0, -0.125, 0.0]])
    c = np.array([0.0, 0.0, 1.0])
    lam = np.array([2.0, 2.5, 3.0, 2.0, 2.5, 3.0])
    base = c + lam[:, None] * (np.array([0.0, 0.0, 0.25]) + a - c)
    return Mechanism(base, a, [0.0, 0.0, 0.3])


def _judge_evaluation(mech, t, q):
    """Evaluate; check the bound and the certain flag against exact det J.

    Returns the exact det J.
    """
    ev = mech.evaluate(t, q)
    exact = exact_det_of(mech, t, q)
    if ev.certain:
        assert exact != 0, (t, q, ev.det_j)
        assert (exact > 0) == (ev.polynomial > 0), (t, q, ev.det_j,
                                                    float(exact))
    if math.isfinite(ev.polynomial_error):
        # the bound itself: |det_computed - det| <= error / (1 + x.x)^3
        x = ev.x
        s3 = (1.0 + x[0] * x[0] + x[1] * x[1] + x[2] * x[2]) ** 3
        assert abs(Fraction(ev.det_j) - exact) <= Fraction(
            ev.polynomial_error / s3 * (1.0 + 1e-9)), (t, q)
    return exact


def _twist_locus(mech, height, lo=80.0, hi=100.0):
    """Adjacent float angles of the twist about z with opposite exact signs."""
    def sign_at(deg):
        e = exact_det_of(mech, *twist(deg, height))
        return (e > 0) - (e < 0)
    first = sign_at(lo)
    assert first != 0 and sign_at(hi) == -first
    while True:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            return lo, hi
        if sign_at(mid) == first:
            lo = mid
        else:
            hi = mid


def test_certain_never_wrong_at_the_fichter_twist(demo):
    lo, hi = _twist_locus(demo, 0.3)
    assert hi == math.nextafter(lo, math.inf)
    checked = certain = 0
    # poses within 1e-15 relative of the locus, then farther out to where
    # the flag is true (|det J_n| ~ 1e-10)
    steps = [k * 1e-16 for k in range(-20, 21)]
    steps += [s * 10.0 ** -e for e in range(5, 15) for s in (-3, -1, 1, 3)]
    for rel in steps:
        for height in (0.3, 0.3 + 1e-9):
            exact = _judge_evaluation(demo, *twist(lo * (1 + rel), height))
            checked += 1
            certain += demo.evaluate(*twist(lo * (1 + rel), height)).certain
            assert exact != 0
    assert 20 < certain < checked - 20          # both kinds were judged


def test_certain_never_wrong_at_constructed_singular_poses():
    concurrent = _concurrent_mechanism()
    t, q = (0.0, 0.0, 0.25), (0.0, 0.0, 0.0, 1.0)
    assert not concurrent.evaluate(t, q).certain
    rng = np.random.default_rng(31)
    for eps in [0.0] + [10.0 ** -e for e in range(6, 16)]:
        for _ in range(3 * SCALE):
            dt = rng.normal(size=3) * eps
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            h = eps * rng.uniform() / 2
            dq = np.concatenate([axis * math.sin(h), [math.cos(h)]])
            _judge_evaluation(concurrent, (np.array(t) + dt).tolist(),
                              dq.tolist())
    # planar: platform and base in one plane, the platform in it (every
    # u_z = 0: det J = 0 exactly), then lifted by subnormal to tiny heights
    plat = np.array([[0.1, 0.0, 0.0], [0.05, 0.09, 0.0], [-0.05, 0.09, 0.0],
                     [-0.1, 0.0, 0.0], [-0.05, -0.09, 0.0],
                     [0.05, -0.09, 0.0]])
    base = np.array([[0.25, 0.05, 0.0], [0.2, 0.18, 0.0],
                     [-0.1, 0.22, 0.0], [-0.24, 0.02, 0.0],
                     [-0.12, -0.2, 0.0], [0.1, -0.21, 0.0]])
    planar = Mechanism(base, plat, [0.0, 0.0, 0.2])
    for z in (0.0, -0.0, 5e-324, 1e-300, 1e-200, 1e-100, 1e-20, 1e-12):
        for deg in (0.0, 7.5, -20.0):
            exact = _judge_evaluation(planar, (0.0, 0.0, z),
                                      twist(deg)[1])
            if z == 0.0:
                assert exact == 0
                assert not planar.evaluate((0.0, 0.0, z),
                                           twist(deg)[1]).certain


@pytest.mark.parametrize('kind', ['demo', '6-4', 'irregular', 'mm', 'km',
                                  'offset', 'far_origin', 'small_L',
                                  'random'])
def test_certain_and_bound_near_the_locus_on_hostile_geometries(kind):
    rng = np.random.default_rng(sum(map(ord, kind)))
    demo = _demo()
    mech = {
        'demo': lambda: demo,
        '6-4': lambda: _bundled(1),
        'irregular': lambda: _bundled(2),
        'mm': lambda: _scaled(0, 1e3),
        'km': lambda: _scaled(0, 1e6),
        'offset': lambda: _scaled(0, 1.0, (3e4, -2e4, 1e4)),
        'far_origin': lambda: Mechanism(
            demo.base_points, demo.platform_points + [5.0, 0.0, 0.0],
            [-5.0, 0.0, 0.3]),
        'small_L': lambda: Mechanism(demo.base_points, demo.platform_points,
                                     [0.0, 0.0, 0.3],
                                     characteristic_length=1e-3),
        'random': lambda: random_mechanism(np.random.default_rng(4)),
    }[kind]()
    home_t = mech.home_position
    home_q = mech.home_orientation
    found = 0
    for _ in range(12 * SCALE):
        # a sign change along a random rotation from home, by numpy; its
        # ends bisected to adjacent floats of the parameter, exactly
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        move = rng.normal(scale=0.02 * mech.size, size=3)

        def pose(s):
            h = s / 2
            return ((home_t + s * move).tolist(), quaternion_product(
                home_q, [*(axis * math.sin(h)), math.cos(h)]).tolist())
        grid = np.linspace(0.0, 2.0, 41)
        signs = [np.sign(det_n(mech, *pose(s))) for s in grid]
        change = [i for i in range(40) if signs[i] != signs[i + 1]]
        if not change:
            continue
        lo, hi = grid[change[0]], grid[change[0] + 1]
        first = signs[change[0]]
        for _ in range(70):
            mid = 0.5 * (lo + hi)
            if mid in (lo, hi):
                break
            e = exact_det_of(mech, *pose(mid))
            if (e > 0) - (e < 0) == first:
                lo = mid
            else:
                hi = mid
        found += 1
        for rel in (0.0, 1e-15, -1e-15, 1e-12, -1e-12, 1e-9, -1e-9, 1e-6):
            _judge_evaluation(mech, *pose(lo * (1 + rel)))
        _judge_evaluation(mech, *pose(hi))
        if found >= SCALE:
            break
    assert found >= 1


# -- 3. forward: tracking with the kept factorization ------------------------

def _twist_chain(rng, s0, n):
    """Twist angles: towards the Fichter pose, about it, beyond it."""
    return np.concatenate([
        np.linspace(60.0, s0 - 1e-3, n // 4),
        s0 + rng.normal(scale=1e-3, size=n // 4),
        s0 + rng.normal(scale=1e-6, size=n // 8),
        s0 + rng.normal(scale=1e-12, size=n // 8) * s0,
        np.linspace(s0, 110.0, n // 4)])


@pytest.mark.parametrize('scale', [1.0, 1e-3, 1e3])
def test_tracking_across_and_along_the_fichter_locus(scale):
    """Every converged answer of a near=result chain is proved and right.

    The chain's lengths cross the locus (90 deg) and wander about it to
    1e-12 relative; each answer must lie on the first start's side by the
    test's det J and reach the lengths by the test's inverse kinematics.
    Where Newton-only from the same start converges too, the two answers
    differ by at most the condition number times the tolerance.
    """
    mech = _demo() if scale == 1.0 else _scaled(0, scale)
    rng = np.random.default_rng(5)
    degrees = _twist_chain(rng, 90.0, 96 * SCALE)
    height = 0.3 * scale
    poses = [twist(d, height, position=(1e-3 * scale * math.sin(d), 0.0,
                                        height)) for d in degrees]
    first = forward(mech, ik(mech, *poses[0]), near=poses[0])
    sign = side(mech, first.position, first.orientation)
    assert_answer(mech, first, ik(mech, *poses[0]), sign)
    kept = first
    converged = agreed = 0
    for pose in poses[1:]:
        lengths = ik(mech, *pose)
        a = forward(mech, lengths, near=kept)
        b = forward(mech, lengths, near=(kept.position, kept.orientation))
        for r in (a, b):
            if r.converged:
                assert_answer(mech, r, lengths, sign)
        if a.converged and b.converged:
            gap = 1e-12 * scale + 4.0 * a.condition * tolerance(mech)
            assert np.max(np.abs(np.subtract(a.position, b.position))) <= gap
            agreed += 1
        if a.converged:
            kept = a
            converged += 1
    assert converged > 0.8 * (len(poses) - 1) and agreed > 0.8 * converged


def _random_chain_case():
    """Return a random 6-6 (random_mechanism's numbers) and a rotation axis.

    Along the axis from home the locus is met at about 0.3175 rad; a
    near=result chain whose targets wander 1e-6 rad about it.
    """
    base = [[-0.24324437497127097, 0.22567314815387784, 0.015206790972488489],
            [0.2687649212332681, -0.1035647130153839, -0.08890909642333267],
            [-0.033003229413375294, -0.13374844590336965,
             0.046519429322854446],
            [0.05808985451314614, -0.48925476973053034, -0.07170978480619199],
            [0.2651367109761766, 0.20392950522535397, -0.038414601954509325],
            [-0.0003146389701842043, 0.13367206613285584,
             0.028104260150836675]]
    plat = [[0.1314363294171525, 0.038472844083234294, -0.002844850169054945],
            [-0.03882720971817683, 0.15836142007998769, -0.06752562825235613],
            [-0.0207982987637006, 0.0049500155976090155, -0.04276046882610563],
            [0.049922041970706994, -0.09769215186650909, 0.025873343889472402],
            [-0.01883881260514908, 0.10037298611841793, 0.03656530815513669],
            [0.05743943740702086, -0.13135817151342682,
             -0.04542955895113915]]
    axis = np.array([-0.31564709116271084, 0.5888523702882572,
                     0.7440563149697881])
    return Mechanism(base, plat, [0.0, 0.0, 0.4]), axis / np.linalg.norm(axis)


def _axis_pose(mech, axis, angle):
    h = angle / 2
    return (mech.home_position.tolist(),
            quaternion_product(mech.home_orientation,
                               [*(axis * math.sin(h)), math.cos(h)]).tolist())


def _axis_locus(mech, axis, lo, hi):
    first = side(mech, *_axis_pose(mech, axis, lo))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if side(mech, *_axis_pose(mech, axis, mid)) == first:
            lo = mid
        else:
            hi = mid
    return lo


def _random_chain(seed):
    """Run a chain about :func:`_random_chain_case`'s locus; judge it.

    Returns the targets where Newton-only from the same start converged
    but near=result (chord steps) did not, with the target's side.
    """
    mech, axis = _random_chain_case()
    a0 = _axis_locus(mech, axis, 0.25, 0.4)
    rng = np.random.default_rng(seed)
    angles = np.concatenate([np.linspace(0.0, a0 * 0.999, 20),
                             a0 + rng.normal(scale=1e-3 * a0, size=60),
                             a0 + rng.normal(scale=1e-6, size=60)])
    start = _axis_pose(mech, axis, angles[0])
    kept = forward(mech, ik(mech, *start), near=start)
    sign = side(mech, kept.position, kept.orientation)
    misses = []
    for angle in angles[1:]:
        pose = _axis_pose(mech, axis, angle)
        lengths = ik(mech, *pose)
        a = forward(mech, lengths, near=kept)
        b = forward(mech, lengths, near=(kept.position, kept.orientation))
        for r in (a, b):
            if r.converged:
                assert_answer(mech, r, lengths, sign)
        if b.converged and not a.converged:
            misses.append((angle - a0, side(mech, *pose) == sign, a.reason))
        if a.converged:
            kept = a
    return misses


def test_random_chain_answers_are_proved():
    for seed in range(SCALE):
        _random_chain(seed)


#: Twist angles (rad) about :func:`_random_chain_case`'s axis, a
#: near=result chain: home, towards the locus (met at 0.3175382311352897),
#: across it, back: each pose solved from the last converged answer.
#: Shrunk from a 250-pose chain that had 28 such cases (14 on the start's
#: side).
CHORD_MISS_CHAIN = (0.0, 0.31672219235424626, 0.3175270787686834,
                    0.3176896447813757, 0.3175387573031346,
                    0.3175380776702889)


def test_tracking_fails_no_more_than_newton():
    mech, axis = _random_chain_case()
    start = _axis_pose(mech, axis, CHORD_MISS_CHAIN[0])
    kept = forward(mech, ik(mech, *start), near=start)
    sign = side(mech, kept.position, kept.orientation)
    last = _axis_pose(mech, axis, CHORD_MISS_CHAIN[-1])
    assert side(mech, *last) == sign            # a pose on the start side
    misses = []
    for angle in CHORD_MISS_CHAIN[1:]:
        pose = _axis_pose(mech, axis, angle)
        lengths = ik(mech, *pose)
        a = forward(mech, lengths, near=kept)
        b = forward(mech, lengths, near=(kept.position, kept.orientation))
        for r in (a, b):
            if r.converged:
                assert_answer(mech, r, lengths, sign)
        if b.converged and not a.converged and side(mech, *pose) == sign:
            misses.append((angle, a.reason))
        if a.converged:
            kept = a
    assert not misses


def test_factors_of_another_mechanism_are_not_used(demo):
    """A result of another Mechanism (same file, or another geometry).

    Passed as near, it gives bit for bit the answer of near=(position,
    orientation): its factorization is never handed to the chord step.
    """
    twin = Mechanism.from_file(BUNDLED[0])
    other = _bundled(1)
    small = scaled(demo, 1.0 + 2.0 ** -40)          # nearly the same numbers
    rng = np.random.default_rng(12)
    t, q = twist(20.0, 0.3)
    r = forward(demo, ik(demo, t, q), near=(t, q))
    assert r.converged and r.factors is not None
    for mech in (twin, other, small):
        geo = fk._geometry(mech)
        chord = geo.chord
        seen = []

        def counted(*args):
            seen.append(args[4])
            return chord(*args)
        geo.chord = counted
        try:
            for _ in range(5 * SCALE):
                move = rng.normal(scale=2e-5, size=3)
                target_t = np.asarray(r.position) + move
                lengths = ik(mech, target_t, r.orientation)
                for near in (r, r.evaluation):
                    a = forward(mech, lengths, near=near)
                    b = forward(mech, lengths,
                                near=(r.position, r.orientation))
                    assert a.converged == b.converged
                    assert (a.position, a.orientation, a.iterations,
                            a.residual, a.reason) == (
                                b.position, b.orientation, b.iterations,
                                b.residual, b.reason)
                    if a.converged:
                        assert_answer(mech, a, lengths,
                                      side(mech, r.position, r.orientation))
            assert not any(f is r.factors[0] for f in seen)
        finally:
            geo.chord = chord
    # the positive control: the same result on its own mechanism is chorded
    geo = fk._geometry(demo)
    chord = geo.chord
    seen = []

    def counted(*args):
        seen.append(args[4])
        return chord(*args)
    geo.chord = counted
    try:
        forward(demo, ik(demo, np.asarray(r.position) + 1e-6, r.orientation),
                near=r)
    finally:
        geo.chord = chord
    assert any(f is r.factors[0] for f in seen)


def test_stale_factors_far_away_are_not_used(demo):
    t, q = twist(30.0, 0.3)
    r = forward(demo, ik(demo, t, q), near=(t, q))
    rng = np.random.default_rng(3)
    geo = fk._geometry(demo)
    chord = geo.chord
    seen = []

    def counted(*args):
        seen.append(args[4])
        return chord(*args)
    geo.chord = counted
    try:
        for _ in range(8 * SCALE):
            # a start 1e-3 to 2e-2 sizes from the factorization's pose
            far_t = np.asarray(r.position) + rng.normal(size=3) * \
                demo.size * rng.uniform(1e-3, 2e-2)
            far_q = twist(30.0 + rng.uniform(-2.0, 2.0), 0.3)[1]
            stale = dataclasses.replace(r, position=tuple(far_t.tolist()),
                                        orientation=far_q, evaluation=None)
            target = (far_t + rng.normal(scale=1e-4, size=3), far_q)
            lengths = ik(demo, *target)
            a = forward(demo, lengths, near=stale)
            b = forward(demo, lengths, near=(stale.position,
                                             stale.orientation))
            assert (a.converged, a.position, a.orientation, a.iterations) \
                == (b.converged, b.position, b.orientation, b.iterations)
            assert_answer(demo, a, lengths, side(demo, far_t, far_q))
        assert not any(f is r.factors[0] for f in seen)
    finally:
        geo.chord = chord


def test_lying_factors_never_make_a_wrong_answer(demo):
    """Factors labelled with the start's pose but of another matrix.

    Another branch's factorization, another geometry's, random numbers:
    the chord steps may wander, but a converged answer is still proved
    (the start's side by the test's det J, the lengths by its IK).
    """
    rng = np.random.default_rng(17)
    across = forward(demo, ik(demo, *twist(91.0)), near=twist(91.0))
    here = forward(demo, ik(demo, *twist(89.0)), near=twist(89.0))
    six_four = _bundled(1)
    alien = forward(six_four, ik(six_four, six_four.home_position,
                                 six_four.home_orientation),
                    near=(six_four.home_position + 1e-4,
                          six_four.home_orientation))
    assert side(demo, across.position, across.orientation) != \
        side(demo, here.position, here.orientation)
    sign = side(demo, here.position, here.orientation)
    sources = [across.factors[0], alien.factors[0]]
    size = len(across.factors[0])
    converged = 0
    for k in range(30 * SCALE):
        if k % 3 == 2:
            f = tuple([int(v) for v in rng.integers(0, 6, size=5)]
                      + rng.normal(size=size - 5).tolist())
        else:
            f = sources[k % 3]
        fake = dataclasses.replace(
            here, factors=(f, here.evaluation.t, here.evaluation.q))
        deg = 89.0 + rng.uniform(-0.5, 1.5)
        lengths = ik(demo, *twist(deg, 0.3 + rng.normal(scale=1e-3)))
        result = forward(demo, lengths, near=fake)
        if result.converged:
            assert_answer(demo, result, lengths, sign)
            converged += 1
    assert converged > 10 * SCALE


def test_starts_on_the_other_branch(demo):
    # starts beyond the Fichter twist, lengths of poses before it: every
    # converged answer keeps the start's side (a mirror pose), for single
    # calls, near=result chains and both kinds of batch
    rng = np.random.default_rng(23)
    starts = [twist(90.0 + d, 0.3) for d in (0.5, 5.0, 1e-4)]
    targets = [twist(90.0 - d, 0.3 + rng.normal(scale=1e-3))
               for d in rng.uniform(1e-6, 3.0, size=8 * SCALE)]
    lengths = np.array([ik(demo, *p) for p in targets])
    converged = 0
    for start in starts:
        sign = side(demo, *start)
        assert sign != side(demo, *targets[0])
        kept = None
        for row in lengths:
            r = forward(demo, row, near=start if kept is None else kept)
            if r.converged:
                assert_answer(demo, r, row, sign)
                kept = r
                converged += 1
        batch = forward_batch(demo, lengths, near=start, chunk=4)
        ind = forward_batch(demo, lengths,
                            near=(np.array([start[0]] * len(lengths)),
                                  np.array([start[1]] * len(lengths))))
        for b in (batch, ind):
            for i in np.flatnonzero(b.converged):
                assert_answer(demo, _row(b, i), lengths[i], sign)
    assert converged > 10


@dataclasses.dataclass
class _Row:
    position: tuple
    orientation: tuple
    converged: bool
    reason: str = None
    det_normalized: float = math.nan


def _row(batch, i):
    return _Row(tuple(batch.position[i]), tuple(batch.orientation[i]),
                bool(batch.converged[i]), batch.reason[i],
                float(batch.det_normalized[i]))


@pytest.mark.parametrize('chunk', [1, 7, 2048])
def test_batch_recording_across_the_locus(demo, chunk):
    """A recording through the Fichter twist, back and forth about it.

    Every converged answer on the first start's side (test's det J), the
    lengths reached (test's IK); the recording's answers are repeated
    forward calls' with near=result (the chain the claim names) within
    cond x tol, away from the locus.
    """
    rng = np.random.default_rng(41)
    degrees = _twist_chain(rng, 90.0, 120 * SCALE)
    poses = [twist(d, 0.3, position=(2e-3 * math.sin(3 * d), 0.0, 0.3))
             for d in degrees]
    lengths = np.array([ik(demo, *p) for p in poses])
    sign = side(demo, *poses[0])
    b = forward_batch(demo, lengths, near=poses[0], chunk=chunk)
    for i in np.flatnonzero(b.converged):
        assert_answer(demo, _row(b, i), lengths[i], sign)
    assert b.converged.mean() > 0.9
    if chunk == 7:
        # Up to the first difference; one is allowed only next to the
        # locus, where answers within the tolerance spread by cond x tol
        # (the soak meets one at |det J_n| ~ 2e-6: the recording's answer
        # lands on the locus and is not proved, forward's is).
        kept = poses[0]
        for i, row in enumerate(lengths):
            r = forward(demo, row, near=kept)
            if r.converged != b.converged[i]:
                assert abs(det_n(demo, *poses[i])) < 1e-4, (
                    i, r.reason, b.reason[i])
                break
            if r.converged:
                gap = 1e-12 + 4.0 * r.condition * tolerance(demo)
                assert np.max(np.abs(np.subtract(r.position,
                                                 b.position[i]))) <= gap
                kept = r


def test_batch_independent_starts_on_both_sides(demo):
    rng = np.random.default_rng(43)
    n = 60 * SCALE
    degrees = 90.0 + rng.normal(scale=1.0, size=n)
    lengths = np.array([ik(demo, *twist(d)) for d in degrees])
    # each start mirrors its target through 90 degrees (half the other
    # side), or sits 1e-3 from it
    starts = [twist(180.0 - d if k % 2 else d + 1e-3)
              for k, d in enumerate(degrees)]
    st_t = np.array([s[0] for s in starts])
    st_q = np.array([s[1] for s in starts])
    b = forward_batch(demo, lengths, near=(st_t, st_q))
    for i in np.flatnonzero(b.converged):
        assert_answer(demo, _row(b, i), lengths[i], side(demo, *starts[i]))
    assert b.converged.sum() > n // 2


@fuzz(12)
@given(st.lists(st.tuples(st.floats(-3.0, 3.0), st.floats(-1e-3, 1e-3),
                          st.sampled_from([1.0, 1e-3, 1e-6, 1e-9])),
                min_size=3, max_size=12))
def test_tracking_hypothesis_about_the_locus(steps):
    demo = _demo()
    start = twist(88.0, 0.3)
    kept = forward(demo, ik(demo, *start), near=start)
    sign = side(demo, *start)
    for deg, dz, scale in steps:
        pose = twist(90.0 + deg * scale, 0.3 + dz)
        lengths = ik(demo, *pose)
        r = forward(demo, lengths, near=kept)
        if r.converged:
            assert_answer(demo, r, lengths, sign)
            kept = r
