"""Attack on the generated ``Mechanism.evaluate`` (fresh eyes, own ``det J``).

``Mechanism.evaluate`` runs one function generated per mechanism
(``evaluation._evaluate_source``), meant to give the bits and the
exceptions of its definition (``evaluation._reference``: ``_floats`` of the
position, then ``evaluation.evaluate_reference``) and handing it every
rare path.  Here, on geometries built to be awkward (coordinates whose
``repr`` is long, negative zeros and subnormals among them, 1e5 m and
2.5e-6 m and 1e-6 m mechanisms, ``L`` at both ends of its range, homes that are not
the identity, a platform frame far from the platform, a 6-4, a subclass)
and on hostile inputs (quaternions of scale 1e-11 .. 1e300 and subnormal
components, -0.0 everywhere, half turns and the tolerance itself,
positions at the range limit, numpy scalars and arrays of every dtype,
Fractions, Decimals, strings, objects with ``__float__``, one-shot
iterables), every outcome is compared with the reference (every field to
the bit, the exception's type, code and message), also through the
forward kinematics' entries (``Mechanism._evaluate`` and the generated
function's ``floats=True``), and, where a pose is evaluated, with the
former computation written here from the plain definitions
(``columns_floats``, ``det_floats_loop``, the ``*_floats`` rotations): the
generated column lines (``leg_lines``' sums without the zero terms) are
so checked against every product and sum, and their column entries
directly, signed zeros included (which ``det`` and the lengths cannot
show).  The mechanism object too: a subclass, read-only arrays, copies,
pickling, threads racing the generation, many mechanisms and their
collection.

The proof itself is judged by this file's own ``det J``: exact rationals
from the float inputs, with the rotation of the quaternion as given
(``R = M(q) / |q|^2``, no square root), so ``|polynomial - (1 + x.x)^3
det J| <= polynomial_error`` and the sign whenever ``certain``, on
near-singular poses found by bisection to the last bit.

What holds is a test; the six defects it found were strict xfails with
minimal reproducers, and are tests now that they are fixed (see the
comments above them).
"""

import contextlib
import copy
import decimal
from fractions import Fraction
import gc
import itertools
import math
import pickle
import sys
import threading
import warnings
import weakref

from fpm_guard.core import evaluation as ev
from fpm_guard.core import Mechanism
from fpm_guard.core import rotations as rot
from fpm_guard.core.jacobian import column_lines
from fpm_guard.core.jacobian import columns_det
from fpm_guard.core.jacobian import columns_floats
from fpm_guard.core.jacobian import det_floats_loop
from fpm_guard.core.jacobian import rotation_lines
from fpm_guard.core.rotations import InvalidPoseError
from helpers import DEMO_GEOMETRY
from helpers import float_bits
from helpers import GEOMETRY_FILES
from helpers import Lazy
from helpers import ReadOnce
from helpers import soak_settings
from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest


# -- outcomes, bit for bit ---------------------------------------------------

FIELDS = ('t', 'q', 'x', 'polynomial', 'det_j', 'det_normalized',
          'lengths', 'polynomial_error', 'certain')


def _fields(e):
    return tuple(float_bits(getattr(e, name)) for name in FIELDS)


def _outcome(fn, *args):
    """Return what ``fn(*args)`` gives: its fields' bits, or its exception."""
    try:
        e = fn(*args)
    except Exception as exc:        # noqa: B902 - any type must match
        return ('raised', type(exc), getattr(exc, 'code', None), str(exc))
    return ('evaluated', id(e.mechanism), type(e).__name__) + _fields(e)


def _legs(mech):
    """``(a_i, B_i)`` as plain floats, from the public arrays."""
    return tuple(zip(map(tuple, mech.platform_points.tolist()),
                     map(tuple, mech.base_points.tolist())))


def _former(mech, t, orientation):
    """Return the former computation's fields (bits), by the definitions.

    ``t`` a tuple of 3 finite floats within range.  The position's copy,
    the quaternion's normalization, Rodrigues from home and the matrix
    (``rotations.pose_floats``), the columns and the lengths of
    ``columns_floats`` (every product and sum), the elimination of
    ``det_floats_loop`` (the loop, not the generated lines), then the
    formulas of the rounding bound of ``RoundingModel``'s docstring.
    """
    home = tuple(float(v) for v in mech.home_orientation)
    q, x, r = rot.pose_floats(orientation, home)
    columns, lengths = columns_floats(t, r, _legs(mech))
    det = det_floats_loop([c[:] for c in columns])
    model = mech.rounding_model
    s = 1.0 + x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
    s3 = s * s * s
    prod = math.prod(lengths)
    reach = abs(t[0]) + abs(t[1]) + abs(t[2])
    rho = model.error_base + (model.error_elimination * max(lengths)
                              + model.error_per_metre * reach
                              + model.error_per_leg) / min(lengths)
    if rho > 0.01:
        error = math.inf
    else:
        error = (model.error_scale * prod * math.expm1(2.02 * rho)
                 + 1.1e-15 * abs(det)) * s3
    polynomial = det * s3
    values = (t, q, x, polynomial, det, det / (prod * model.length_cubed),
              tuple(lengths), error, abs(polynomial) > error)
    return tuple(float_bits(v) for v in values)


def _check(mech, position, orientation, fresh=None):
    """Compare evaluate with its definition (and the former code); return it.

    ``fresh``: makes the ``(position, orientation)`` anew for each call
    (one-shot iterables).  Returns the generated function's outcome.
    """
    def args():
        return fresh() if fresh else (position, orientation)
    got = _outcome(mech.evaluate, *args())
    want = _outcome(ev._reference, mech, *args())
    assert got == want, (position, orientation, got, want)
    if got[0] == 'evaluated':
        assert got[3:] == _former(mech, tuple(map(float, args()[0])),
                                  args()[1]), (position, orientation)
        if fresh is None:
            t = tuple(map(float, position))
            # the forward kinematics' entries: a tuple of finite floats,
            # and the generated function's floats=True (tuples of 3 and 4
            # floats, taken as they are)
            assert _outcome(mech._evaluate, t, orientation) == got
    if fresh is None:
        _check_floats(mech, position, orientation)
    return got


def _check_floats(mech, position, orientation):
    """Compare the generated function's ``floats=True`` with the reference.

    Its callers' contract: tuples of 3 and 4 floats, the position finite
    (the forward kinematics' iterates); taken without a copy.
    """
    try:
        t = tuple(map(float, position))
        o = tuple(map(float, orientation))
    except Exception:               # noqa: B902 - not such tuples
        return
    if len(t) == 3 and len(o) == 4 and all(map(math.isfinite, t)):
        fused = mech._fused_evaluate or mech._compile_evaluate()
        got = _outcome(fused, mech, t, o, True)
        assert got == _outcome(ev._reference, mech, t, o), (t, o)


# -- this file's own det J, in rationals --------------------------------------

def _integer_det(rows):
    """Return the determinant of a square matrix of ints (Bareiss, exact)."""
    a = [list(r) for r in rows]
    n = len(a)
    sign, last = 1, 1
    for k in range(n - 1):
        if a[k][k] == 0:
            swap = next((i for i in range(k + 1, n) if a[i][k] != 0), None)
            if swap is None:
                return 0
            a[k], a[swap] = a[swap], a[k]
            sign = -sign
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                a[i][j] = (a[i][j] * a[k][k] - a[i][k] * a[k][j]) // last
        last = a[k][k]
    return sign * a[n - 1][n - 1]


def exact_det(mech, t, q):
    """``det J`` at position ``t`` and the rotation of ``q``, exactly.

    ``q`` any non-zero quaternion ``(x, y, z, w)`` of floats: ``R = M /
    n`` with ``n = |q|^2`` and ``M`` quadratic in ``q`` (no square root,
    so exact).  Column ``i`` of ``J`` is ``(u_i; (R a_i) x u_i)`` with
    ``u_i = t + R a_i - B_i`` (MATH.md; any moment point gives the same
    det).  With ``p = M a`` and ``w = n u`` the rows ``(w; p x w)`` are
    the columns scaled by ``n`` (three) and ``n^2`` (three): ``det J =
    det / n^9``.
    """
    x, y, z, w = (Fraction(float(v)) for v in q)
    n = x * x + y * y + z * z + w * w
    m = ((w * w + x * x - y * y - z * z, 2 * (x * y - z * w),
          2 * (x * z + y * w)),
         (2 * (x * y + z * w), w * w - x * x + y * y - z * z,
          2 * (y * z - x * w)),
         (2 * (x * z - y * w), 2 * (y * z + x * w),
          w * w - x * x - y * y + z * z))
    tt = [Fraction(float(v)) for v in t]
    rows = []
    for a, b in _legs(mech):
        a = [Fraction(v) for v in a]
        b = [Fraction(v) for v in b]
        p = [m[r][0] * a[0] + m[r][1] * a[1] + m[r][2] * a[2]
             for r in range(3)]
        u = [n * (tt[r] - b[r]) + p[r] for r in range(3)]
        rows.append(u + [p[1] * u[2] - p[2] * u[1],
                         p[2] * u[0] - p[0] * u[2],
                         p[0] * u[1] - p[1] * u[0]])
    scale = 1
    for row in rows:
        for v in row:
            scale = max(scale, v.denominator)   # powers of two: the lcm
    ints = [[int(v * scale) for v in row] for row in rows]
    return Fraction(_integer_det(ints), scale ** 6) / n ** 9


def _judge(mech, e, position, orientation):
    """Assert the proof of ``e`` against the exact ``det J`` of the input.

    ``N = (1 + x.x)^3 det J`` with ``x`` as computed (docs/safety.md:
    ``N`` is that of the computed Rodrigues parameters) and ``det J`` of
    the position and the quaternion as given.  Returns ``certain``.
    """
    det = exact_det(mech, position, orientation)
    s = 1 + sum(Fraction(v) ** 2 for v in e.x)
    exact = s ** 3 * det
    if e.polynomial_error != math.inf:
        assert abs(Fraction(e.polynomial) - exact) <= \
            Fraction(e.polynomial_error), (position, orientation)
    if e.certain:
        assert (e.polynomial > 0.0) == (det > 0) and det != 0, (
            position, orientation, e.polynomial, float(det))
    return e.certain


# -- geometries built to be awkward -------------------------------------------

DEMO = Mechanism.from_file(DEMO_GEOMETRY)
B0, P0 = DEMO.base_points.copy(), DEMO.platform_points.copy()


class Sub(Mechanism):
    """A subclass of its own (no override)."""


def _quarter(axis, degrees):
    h = math.radians(degrees) / 2
    out = [0.0, 0.0, 0.0, math.cos(h)]
    out[axis] = math.sin(h)
    return out


def _home_turned(q):
    """Demo geometry with home orientation ``q``: the platform so turned."""
    q = np.asarray(q, dtype=float)
    r = rot.matrix_from_quaternion(q / np.linalg.norm(q))
    return Mechanism(B0, P0 @ r, [0.0, 0.0, 0.3], q)


def _long_repr():
    # every coordinate 17 significant digits
    rng = np.random.default_rng(77)
    long = B0 * (1.0 + rng.uniform(-1e-9, 1e-9, B0.shape)) + 1.0 / 3e7
    return Mechanism(long, P0 + math.pi * 1e-9, [0.0, 0.0, 0.3])


def _signed_zeros():
    zeros = B0.copy()
    plat = P0.copy()
    zeros[0, 2], zeros[1, 2] = -0.0, 5e-324
    zeros[2, 2], plat[3, 2] = -5e-324, 1e-310
    plat[0, 2], plat[1, 2] = -0.0, -2.2250738585072014e-308
    return Mechanism(zeros, plat, [0.0, 0.0, 0.3])


def _awkward():
    """Builders of the awkward geometries, by name (built on first use)."""
    out = {'demo': lambda: DEMO}
    out.update({f'file{k}': (lambda p=p: Mechanism.from_file(p))
                for k, p in enumerate(GEOMETRY_FILES[1:])})
    out['long_repr'] = _long_repr
    out['signed_zeros'] = _signed_zeros
    out['huge'] = lambda: Mechanism(B0 * 1e5, P0 * 1e5, [0.0, 0.0, 3e4])
    out['tiny'] = lambda: Mechanism(B0 * 1e-5, P0 * 1e-5, [0.0, 0.0, 3e-6])
    # the smallest size allowed (SIZE_LIMIT, 1e-6 m), a hair above it
    out['tiniest'] = lambda: Mechanism(B0 * 4.0001e-6, P0 * 4.0001e-6,
                                       [0.0, 0.0, 1.2e-6])
    out['L_small'] = lambda: Mechanism(
        B0, P0, [0.0, 0.0, 0.3], characteristic_length=DEMO.size * 1.0001e-6)
    out['L_large'] = lambda: Mechanism(
        B0, P0, [0.0, 0.0, 0.3], characteristic_length=DEMO.size * 100.0)
    out['home_w_-1'] = lambda: Mechanism(B0, P0, [0.0, 0.0, 0.3],
                                         [0, 0, 0, -1.0])
    out['home_signed'] = lambda: Mechanism(B0, P0, [0.0, 0.0, 0.3],
                                           [-0.0, 0.0, -0.0, 2.0])
    out['home_half_x'] = lambda: _home_turned([1.0, 0.0, 0.0, 0.0])
    out['home_quarter_z'] = lambda: _home_turned(_quarter(2, 90.0))
    out['home_odd'] = lambda: _home_turned([0.3, -0.2, 0.7, 0.1])
    out['home_subnormal'] = lambda: Mechanism(B0, P0, [0.0, 0.0, 0.3],
                                              [5e-324, -0.0, 1e-300, 1.0])
    out['far_frame'] = lambda: Mechanism(B0, P0 - [0.0, 0.0, 1e3],
                                         [0.0, 0.0, 1e3 + 0.3])
    out['km_off'] = lambda: Mechanism(B0 + [2e3, -1e3, 5e2], P0,
                                      [2e3, -1e3, 5e2 + 0.3])
    out['subclass'] = lambda: Sub(B0, P0, [0.0, 0.0, 0.3])
    return out


GEOMETRIES = Lazy(_awkward())
NAMES = sorted(GEOMETRIES)


def _pose(mech, rng, angle=1.2):
    """Draw a random pose about the geometry's home, scaled by its size."""
    t = mech.home_position + rng.normal(scale=0.05, size=3) * mech.size
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = rng.uniform(-angle, angle) / 2
    rel = np.concatenate([axis * math.sin(half), [math.cos(half)]])
    return t, rot.quaternion_multiply(mech.home_orientation, rel)


# -- bit for bit --------------------------------------------------------------

SCALES = (1.0, -1.0, 1e-11, 1.0000001e-12, 0.9999999e-12, 3e-7, 1e149,
          9.99e149, 1e150, 1.5e150, 1e300, -1e300)


@pytest.mark.parametrize('name', NAMES)
def test_ordinary_poses_are_the_generated_functions_own(name, monkeypatch):
    # _floats is called only by _reference, the hand-over: none here, so
    # the comparisons below test the generated function, not the
    # reference against itself
    calls = []
    plain = ev._floats
    monkeypatch.setattr(ev, '_floats', lambda *a: calls.append(a) or
                        plain(*a))
    mech = GEOMETRIES[name]
    rng = np.random.default_rng(17)
    for _ in range(10):
        t, q = _pose(mech, rng)
        assert _check(mech, t.tolist(), q.tolist())[0] == 'evaluated'
        before = len(calls)
        mech.evaluate(t.tolist(), q.tolist())
        mech.evaluate(t, tuple(q))
        assert len(calls) == before
    before = len(calls)
    mech.evaluate(t, q * 1e200)     # a quaternion to rescale: handed over
    assert len(calls) == before + 1


@pytest.mark.parametrize('name', NAMES)
def test_awkward_geometries_bit_for_bit(name):
    mech = GEOMETRIES[name]
    rng = np.random.default_rng(NAMES.index(name))
    seen = set()
    for k in range(25):
        t, q = _pose(mech, rng)
        scale = SCALES[k % len(SCALES)]
        qq = q * scale
        if k % 5 == 0:
            qq[rng.integers(4)] = -0.0
        tt = t.copy()
        if k % 4 == 0:
            tt[rng.integers(3)] = -0.0
        for pos, ori in ((tt.tolist(), qq.tolist()),
                         (tuple(tt.tolist()), tuple(qq.tolist())), (tt, qq)):
            seen.add(_check(mech, pos, ori)[0])
    # the home pose, its quaternion negated and with signed zeros
    home_q = mech.home_orientation.tolist()
    for ori in (home_q, [-v for v in home_q], [v * 1e-11 for v in home_q]):
        _check(mech, mech.home_position.tolist(), ori)
    assert 'evaluated' in seen


# hypothesis: hostile poses on every awkward geometry
_finite = st.floats(-1.0, 1.0, allow_nan=False)
_special = st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-300, 1e-160, 1.0,
                            -1.0, 0.5])


@soak_settings(300)
@given(name=st.sampled_from(NAMES),
       t=st.tuples(*[st.one_of(_finite, _special)] * 3),
       q=st.tuples(*[st.one_of(_finite, _special)] * 4),
       scale=st.sampled_from(SCALES),
       container=st.sampled_from(['list', 'tuple', 'array', 'float32',
                                  'object']))
def test_hypothesis_hostile_poses(name, t, q, scale, container):
    mech = GEOMETRIES[name]
    pos = mech.home_position + np.array(t) * 0.2 * mech.size
    ori = rot.quaternion_multiply(mech.home_orientation, q) * scale
    if not np.all(np.isfinite(ori)):
        ori = np.array(q) * scale
    make = {'list': list, 'tuple': tuple, 'array': np.array,
            'float32': lambda v: np.array(v, dtype=np.float32),
            'object': lambda v: np.array([Fraction(float(e)) for e in v],
                                         dtype=object)}[container]
    with _quiet():                  # float32 overflow to inf
        _check(mech, make(pos.tolist()), make(ori.tolist()))


@pytest.mark.parametrize('name', ['demo', 'home_odd', 'home_half_x',
                                  'home_w_-1'])
def test_half_turn_and_the_tolerance_exactly(name):
    mech = GEOMETRIES[name]
    tol = rot.REPRESENTATION_TOLERANCE
    rng = np.random.default_rng(5)
    outcomes = set()
    for _ in range(6):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        for w in (tol, math.nextafter(tol, 0.0), math.nextafter(tol, 1.0),
                  -tol, 0.0, -0.0, 2e-6, 5e-7, 1e-300):
            rel = np.concatenate([axis * math.sqrt(1.0 - w * w), [w]])
            q = rot.quaternion_multiply(mech.home_orientation, rel)
            outcomes.add(_check(mech, mech.home_position.tolist(),
                                q.tolist())[0])
    # at home the relative w is the quaternion's own; the norm of this one
    # is 1.0 exactly, so w is the tolerance itself, then the float below
    if name == 'demo':
        x = 0.9999999999995001
        for w, want in ((tol, 'evaluated'),
                        (math.nextafter(tol, 0.0), 'raised')):
            q = [x, 0.0, 0.0, w]
            assert math.sqrt(x * x + w * w) == 1.0
            assert _check(DEMO, [0.0, 0.0, 0.3], q)[0] == want
    assert outcomes == {'evaluated', 'raised'}


@pytest.mark.parametrize('name', ['demo', 'huge', 'tiny', 'L_large',
                                  'km_off'])
def test_positions_at_the_range_limit(name):
    mech = GEOMETRIES[name]
    limit = float(mech.position_limit)
    q = mech.home_orientation.tolist()
    got = []
    for t in ([limit, 0.0, 0.0], [-0.0, -limit, -0.0],
              [limit / 2, limit / 4, limit / 4],
              [math.nextafter(limit, 0.0), -0.0, 0.0],
              [math.nextafter(limit, math.inf), 0.0, 0.0],
              [limit / 3, limit / 3, limit / 3], [-limit, 5e-324, 0.0],
              [1e308, -1e308, 0.0], [5e-324, -0.0, 0.0]):
        got.append(_check(mech, t, q)[0])
    assert 'raised' in got


def test_leg_exactly_at_the_short_leg_tolerance():
    # a_1 = B_1 = 0, R = I, t = (d, 0, 0): leg 1 is exactly |d|; the other
    # base points 0.3 below, so that no pivot column is zero
    base, plat = B0.copy(), P0.copy()
    base[1:, 2] = -0.3
    base[0] = plat[0] = 0.0
    mech = Mechanism(base, plat, [0.0, 0.0, 0.1])
    tol = float(mech.coincidence_tolerance)
    got = [_check(mech, [d, -0.0, 0.0], [0.0, -0.0, 0.0, 1.0])[0]
           for d in (tol, math.nextafter(tol, 0.0), math.nextafter(tol, 1.0),
                     -tol, 0.0, -0.0, 2 * tol, -math.nextafter(tol, 1.0))]
    assert got == ['raised', 'raised', 'evaluated', 'raised', 'raised',
                   'raised', 'evaluated', 'evaluated']
    e = mech.evaluate([math.nextafter(tol, 1.0), 0.0, 0.0], [0, 0, 0, 1.0])
    assert e.lengths[0] == math.nextafter(tol, 1.0) and e.det_j != 0.0


def test_zero_pivot_columns_in_every_column():
    # base and platform in z = 0: at R = I and t_z = 0 the u_z column is
    # zero (the third pivot); base x = platform x: the first one
    base, plat = B0.copy(), P0.copy()
    flat = Mechanism(base, plat, [0.0, 0.0, 0.3])
    for t, q in (([0.01, 0.02, 0.0], [0, 0, 0, 1.0]),
                 ([0.01, 0.02, -0.0], [-0.0, 0, 0, 1.0]),
                 ([0.01, 0.02, 0.0], _quarter(2, 90.0))):
        assert _check(flat, t, q)[0] == 'evaluated'
        e = flat.evaluate(t, q)
        assert e.det_j == 0.0 and not e.certain
    base[:, 0] = plat[:, 0]
    same_x = Mechanism(base, plat, [0.0, 0.0, 0.3])
    for t in ([0.0, 0.0, 0.3], [-0.0, 0.1, 0.2], [5e-324, 0.0, 0.3]):
        out = _check(same_x, t, [0.0, 0.0, 0.0, 1.0])
        assert out[0] == 'evaluated'


@contextlib.contextmanager
def _quiet():
    """Ignore the warnings of odd inputs (complex, ndim > 0 to scalar)."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        yield


class _Floaty:
    def __init__(self, v):
        self.v = v

    def __float__(self):
        return self.v


class _Stop:
    def __float__(self):
        raise StopIteration


class _Boom:
    def __float__(self):
        raise RuntimeError('boom')


_T = [0.01, 0.02, 0.3]
_Q = [0.05, 0.02, 0.1, 1.0]
_INPUTS = [
    (np.array(_T), np.array(_Q)), (np.array(_T, np.float32), _Q),
    (np.array(_T, np.float16), np.array(_Q, np.longdouble)),
    (np.array([0, 0, 1]), np.array([0, 0, 0, 2], np.int8)),
    (np.array([True, False, True]), [0, 0, 0, True]),
    (np.array(_T, dtype=object), np.array(_Q, dtype=complex)),
    (np.array(_T)[::-1], np.array(_Q * 2)[::2]), (np.array([_T]), _Q),
    (np.array(_T).reshape(3, 1), _Q), (np.array(0.3), _Q),
    ([np.float64(v) for v in _T], [np.float32(v) for v in _Q]),
    ([np.complex128(v) for v in _T], _Q), ([True, False, 1], [0, 0, 0, 1]),
    ([Fraction(1, 100), Fraction(1, 50), Fraction(3, 10)],
     [Fraction(1, 3), 0, 0, 1]),
    ([decimal.Decimal('0.01'), 0.02, 0.3],
     [decimal.Decimal('1e400'), 0, 0, 1]),
    ([decimal.Decimal('sNaN'), 0, 0.3], _Q),
    ([decimal.Decimal('NaN'), 0, 0.3], _Q),
    (['0.01', ' 2e-2 ', '0.3'], ['0', '0', '0', '1']), ('abc', _Q),
    (_T, 'abcd'), (b'abc', _Q), ({0.01: 1, 0.02: 2, 0.3: 3}, _Q),
    ({0.01, 0.02, 0.3}, _Q), (None, _Q), (_T, None), (_T, 3.0),
    ([10 ** 400, 0, 0], _Q), (_T, [10 ** 400, 0, 0, 1]),
    ([Fraction(10 ** 400), 0, 0], _Q), ([_Floaty(v) for v in _T],
                                        [_Floaty(v) for v in _Q]),
    ([_Floaty(1), 0, 0], _Q), ([0.0, 0.0, _Stop()], _Q),
    (_T, [_Stop(), 0, 0, 1]), ([_Boom(), 0, 0], _Q), (_T, [0, 0, 0, _Boom()]),
    ([1e300, 0, _Boom()], _Q), (_T, [[0.0, 0.0], [0.0, 1.0]]),
    ((0, 0, 1), (0, 0, 0, 2)), (_T + [0.0], _Q), (_T[:2], _Q),
    (_T, _Q[:3]), (_T, _Q + [1.0]), ([], []), ([[1], [2], [3]], _Q),
    (_T, [0.0, 0.0, 0.0, 0.0]), (_T, [-0.0, -0.0, -0.0, -0.0]),
    (_T, [math.nan, 0, 0, 1]), (_T, [math.inf, 0, 0, 1]),
    (_T, [5e-324, 5e-324, 5e-324, 5e-324]), (_T, [0.0, 0.0, 1e-160, 1e-160]),
    (_T, [1e308, 1e308, 1e308, 1e308]), (_T, [0, 0, 0, 1.7976931348623157e308]),
]


@pytest.mark.parametrize('kind', range(len(_INPUTS)))
def test_input_types(kind):
    position, orientation = _INPUTS[kind]
    with _quiet():
        _check(DEMO, position, orientation)


def test_one_shot_iterables_and_other_sequences():
    for make in (lambda: (iter(_T), _Q), lambda: (_T, iter(_Q)),
                 lambda: ((v for v in _T), (v for v in _Q)),
                 lambda: (range(3), _Q), lambda: (_T, range(1, 5)),
                 lambda: (map(float, _T), map(float, _Q)),
                 lambda: (memoryview(np.array(_T)), _Q),
                 lambda: (np.matrix(_T), _Q),
                 lambda: (np.ma.array(_T), np.ma.array(_Q)),
                 lambda: (reversed(_T), _Q)):
        with _quiet():              # np.matrix is pending deprecation
            _check(DEMO, None, None, fresh=make)


def test_a_list_subclass_and_a_float_subclass():
    class L(list):
        pass

    class F(float):
        pass
    with _quiet():
        _check(DEMO, L(_T), L(_Q))
        _check(DEMO, [F(v) for v in _T], tuple(F(v) for v in _Q))


# -- the generated lines against the plain definitions -----------------------

_COORD = st.one_of(st.floats(-1.0, 1.0), st.sampled_from(
    [0.0, -0.0, 5e-324, -5e-324, 1e-310, 1.0, -1.0, 0.1, 1e5, -1e-5]))
_POINT = st.tuples(_COORD, _COORD, _COORD)


def _exact_rotations():
    s = math.sqrt(0.5)
    return [(0.0, 0.0, 0.0, 1.0), (-0.0, 0.0, -0.0, 1.0), (0.0, 0.0, s, s),
            (s, 0.0, 0.0, -s), (0.0, -s, 0.0, s), (1.0, 0.0, 0.0, 0.0),
            (0.0, 0.0, 1.0, -0.0), (0.5, 0.5, -0.5, 0.5)]


@soak_settings(150)
@given(legs=st.lists(st.tuples(_POINT, _POINT), min_size=6, max_size=6),
       t=_POINT, q=st.one_of(st.sampled_from(_exact_rotations()),
                             st.tuples(_COORD, _COORD, _COORD, _COORD)))
def test_columns_det_is_columns_floats_and_the_loop(legs, t, q):
    n = math.sqrt(sum(v * v for v in q))
    if not n >= 1e-12:
        q = (0.0, 0.0, 0.0, 1.0)
    else:
        q = tuple(v / n for v in q)
    r = rot.matrix_from_quaternion_floats(q)
    legs = tuple(legs)
    columns, want = columns_floats(t, r, legs)
    assert float_bits(tuple(map(tuple, columns))) == \
        float_bits(tuple(map(tuple, _column_function(legs)(t, r)[0])))
    want = [det_floats_loop([c[:] for c in columns])] + want
    det, got = columns_det(legs)(t, r)
    assert [float_bits(v) for v in [det] + got] == [float_bits(v) for v in want]


@soak_settings(200)
@given(q=st.tuples(*[st.one_of(st.floats(-1.0, 1.0), st.sampled_from(
    [0.0, -0.0, 5e-324, -5e-324, 1e-160, 1.0, -1.0]))] * 4))
def test_rotation_lines_are_the_matrix_of_the_quaternion(q):
    lines = ['def f(x, y, z, w):']
    rotation_lines(lambda line: lines.append('    ' + line))
    lines.append('    return ((r00, r01, r02), (r10, r11, r12), '
                 '(r20, r21, r22))')
    space = {}
    exec('\n'.join(lines) + '\n', space)
    assert float_bits(space['f'](*q)) == \
        float_bits(rot.matrix_from_quaternion_floats(q))


def _column_function(legs):
    """Compile ``column_lines`` alone: every column entry and leg length."""
    lines = ['def f(t, r):', '    t1, t2, t3 = t',
             '    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r']
    column_lines(lambda line: lines.append('    ' + line), legs)
    lines.append('    return [' + ', '.join(
        '[' + ', '.join(f'a{i}{j}' for j in range(6)) + ']'
        for i in range(6)) + '], [' + ', '.join(
        f'd{i}' for i in range(6)) + ']')
    space = {'sqrt': math.sqrt}
    exec('\n'.join(lines) + '\n', space)
    return space['f']


def test_column_lines_at_signed_zero_sums():
    # exact rotations, zero and -0.0 coordinates and positions: the sums
    # whose terms are all zeros of either sign, where leaving one out
    # would change the sign of the zero.  det and the lengths cannot show
    # a zero's sign (a zero is never a pivot): the column entries can
    rng = np.random.default_rng(21)
    picks = [0.0, -0.0, 0.0, -0.0, 0.1, -0.2]
    positions = list(itertools.product([0.0, -0.0, 0.25], repeat=3))
    for _ in range(10):
        legs = tuple((tuple(float(v) for v in rng.choice(picks, 3)),
                      tuple(float(v) for v in rng.choice(picks, 3)))
                     for _ in range(6))
        lined, fused = _column_function(legs), columns_det(legs)
        for q in _exact_rotations():
            r = rot.matrix_from_quaternion_floats(q)
            for t in positions:
                columns, lengths = columns_floats(t, r, legs)
                assert float_bits(tuple(map(tuple, columns))) == float_bits(tuple(
                    map(tuple, lined(t, r)[0]))), (legs, q, t)
                det, got = fused(t, r)
                want = det_floats_loop([c[:] for c in columns])
                assert float_bits(tuple([det] + got)) == \
                    float_bits(tuple([want] + lengths))


# -- the proof, judged by the exact det J --------------------------------------

def _bisect(f, lo, hi):
    """Return adjacent floats about a sign change of ``f`` on [lo, hi]."""
    flo = f(lo) > 0.0
    assert flo != (f(hi) > 0.0)
    while True:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            return lo, hi
        if (f(mid) > 0.0) == flo:
            lo = mid
        else:
            hi = mid


@pytest.mark.parametrize('name', ['demo', 'huge', 'tiny', 'tiniest',
                                  'km_off', 'home_odd', 'home_quarter_z',
                                  'L_small', 'L_large', 'far_frame',
                                  'long_repr'])
def test_the_bound_at_the_fichter_twist_to_the_last_bit(name):
    # the demo's twist about the platform's normal is singular near 90
    # degrees (exactly, for the regular hexapod; near it here): the sign
    # change found to adjacent floats of the angle, the poses about it
    # judged by the exact det J
    mech = GEOMETRIES[name]
    home = mech.home_orientation
    # the base's normal in the platform frame at home
    axis = rot.matrix_from_quaternion(home).T @ [0.0, 0.0, 1.0]
    t = mech.home_position.tolist()

    def quat(angle):
        rel = [*(math.sin(angle / 2) * axis), math.cos(angle / 2)]
        return rot.quaternion_multiply(home, rel).tolist()

    def det(angle):
        return mech.evaluate(t, quat(angle)).det_j
    lo, hi = _bisect(det, math.radians(80.0), math.radians(100.0))
    certain = []
    for angle in [lo, hi] + [a for d in np.geomspace(2e-16, 1e-2, 16)
                             for a in (lo - d, hi + d)]:
        q = quat(angle)
        e = mech.evaluate(t, q)
        _check(mech, t, q)
        certain.append(_judge(mech, e, t, q))
    # undecided at the crossing; decided far enough from it, but for the
    # geometries whose |a_i| / L is huge (L 1e-6 of the size, a platform
    # frame 1 km off): their bound (Hadamard on moments about that far
    # origin) never decides, which fails closed
    assert not certain[0] and not certain[1]
    assert any(certain) == (name not in ('L_small', 'far_frame'))


def test_the_bound_across_random_crossings():
    # straight segments in (t, x) between random poses of every awkward
    # geometry (the guard's own segments); where det J changes sign, the
    # crossing to adjacent floats of s, and poses 1e-16 .. 1e-6 from it
    rng = np.random.default_rng(99)
    judged = certain = 0
    for trial in range(40):
        mech = GEOMETRIES[NAMES[trial % len(NAMES)]]
        (t0, q0), (t1, q1) = _pose(mech, rng, 2.5), _pose(mech, rng, 2.5)
        x0, x1 = (rot.rodrigues_from_quaternion(q, mech.home_orientation)
                  for q in (q0, q1))

        def pose(s):
            q = rot.quaternion_from_rodrigues(x0 + s * (x1 - x0),
                                              mech.home_orientation)
            return (t0 + s * (t1 - t0)).tolist(), q.tolist()

        def det(s):
            return mech.evaluate(*pose(s)).det_j
        if (det(0.0) > 0.0) == (det(1.0) > 0.0):
            continue
        lo, hi = _bisect(det, 0.0, 1.0)
        for s in [lo, hi] + [v for d in np.geomspace(1e-16, 1e-6, 8)
                             for v in (lo - d, hi + d)]:
            t, q = pose(s)
            certain += _judge(mech, mech.evaluate(t, q), t, q)
            judged += 1
    assert judged > 250 and 50 < certain < judged


@pytest.mark.parametrize('name', NAMES)
def test_the_bound_on_random_and_hostile_poses(name):
    mech = GEOMETRIES[name]
    rng = np.random.default_rng(31)
    for k in range(12):
        t, q = _pose(mech, rng, angle=3.0)
        q = q * SCALES[k % len(SCALES)]
        if k % 3 == 0:
            q[rng.integers(4)] = 0.0
        try:
            e = mech.evaluate(t.tolist(), q.tolist())
        except InvalidPoseError:
            continue
        _judge(mech, e, t, q)


def test_the_bound_on_exactly_singular_poses():
    # legs all parallel to the plane z = 0 at t_z = 0.3 exactly (platform
    # at z = -0.3 in its frame), and a hair off it: exact det J = 0, or
    # tiny, the computed one whatever rounding gives
    mech = Mechanism(B0, P0 - [0.0, 0.0, 0.3], [0.0, 0.0, 0.6])
    certain = []
    for tz in (0.0, 5e-324, 1e-300, 1e-17, -1e-17, 1e-12, 1e-6, 1e-3,
               -1e-2):
        for q in ([0.0, 0.0, 0.0, 1.0], _quarter(2, 90.0), _quarter(2, 30.0),
                  [0.0, 0.0, 0.6, 0.8]):
            t = [0.01, -0.02, 0.3 + tz]
            try:
                e = mech.evaluate(t, q)
            except InvalidPoseError:
                continue
            certain.append(_judge(mech, e, t, q))
    assert not all(certain) and any(certain)


# -- the mechanism object: subclass, mutation, copies, threads ----------------

def test_a_subclass_gives_the_bits_of_its_base_class():
    sub, demo_like = GEOMETRIES['subclass'], Mechanism(B0, P0, [0, 0, 0.3])
    rng = np.random.default_rng(3)
    for _ in range(20):
        t, q = _pose(sub, rng)
        a = _check(sub, t.tolist(), q.tolist())
        b = _check(demo_like, t.tolist(), q.tolist())
        assert a[2:] == b[2:] and a[1] == id(sub)
    assert type(Sub.from_file(DEMO_GEOMETRY)) is Sub


def test_the_arrays_are_read_only_and_position_limit_is_read_live():
    mech = Mechanism(B0, P0, [0.0, 0.0, 0.3])
    mech.evaluate([0.0, 0.0, 0.3], [0, 0, 0, 1.0])     # generated now
    for array in (mech.base_points, mech.platform_points,
                  mech.home_position, mech.home_orientation,
                  mech.home_rotation):
        with pytest.raises(ValueError, match='read-only'):
            array[0] = 1.0
    # position_limit is public and read at each call by both
    mech.position_limit = 0.31
    for t in ([0.0, 0.0, 0.3], [0.0, 0.0, 0.31], [0.0, 0.01, 0.305]):
        _check(mech, t, [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(InvalidPoseError, match='out of range'):
        mech.evaluate([0.0, 0.01, 0.305], [0, 0, 0, 1.0])


def test_copies_evaluate_as_the_original():
    mech = Mechanism(B0, P0, [0.0, 0.0, 0.3])
    rng = np.random.default_rng(4)
    poses = [_pose(mech, rng) for _ in range(10)]
    mech.evaluate(*poses[0])
    for other in (copy.copy(mech), copy.deepcopy(mech),
                  pickle.loads(pickle.dumps(Mechanism(B0, P0,
                                                      [0.0, 0.0, 0.3])))):
        for t, q in poses:
            a = _check(other, t.tolist(), q.tolist())
            assert a[2:] == _outcome(mech.evaluate, t.tolist(),
                                     q.tolist())[2:]
            assert other.evaluate(t, q).mechanism is other


def test_many_mechanisms_equal_geometries_and_weak_references():
    rng = np.random.default_rng(6)
    twins = [Mechanism(B0, P0, [0.0, 0.0, 0.3]) for _ in range(3)]
    others = [Mechanism(B0 * (1 + 0.01 * k), P0, [0.0, 0.0, 0.3])
              for k in range(1, 6)]
    poses = [_pose(DEMO, rng) for _ in range(8)]
    for t, q in poses:              # interleaved
        got = [_check(m, t.tolist(), q.tolist()) for m in twins + others]
        assert len({g[2:] for g in got[:3]}) == 1
        assert {g[1] for g in got} == {id(m) for m in twins + others}
        assert len({g[-3] for g in got[2:]}) == len(others) + 1  # lengths
    # no cycle through the generated function or the forward kinematics'
    # cache: the mechanism goes when its last reference goes
    mech = Mechanism(B0, P0, [0.0, 0.0, 0.3])
    lengths = mech.evaluate([0.01, 0.0, 0.31], [0, 0, 0.05, 1.0]).lengths
    assert mech.forward(lengths).converged
    ref = weakref.ref(mech)
    del mech
    gc.collect()
    assert ref() is None


def test_threads_while_the_function_is_generated():
    mech = Mechanism(B0, P0, [0.0, 0.0, 0.3])
    assert mech._fused_evaluate is None
    rng = np.random.default_rng(8)
    poses = [[_pose(mech, rng) for _ in range(30)] for _ in range(6)]
    want = [[_outcome(ev._reference, mech, t.tolist(), q.tolist())
             for t, q in chunk] for chunk in poses]
    got = [None] * 6
    barrier = threading.Barrier(6)

    def work(k):
        barrier.wait()
        got[k] = [_outcome(mech.evaluate, t.tolist(), q.tolist())
                  for t, q in poses[k]]
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        threads = [threading.Thread(target=work, args=(k,))
                   for k in range(6)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
    finally:
        sys.setswitchinterval(interval)
    assert got == want


# -- defects --------------------------------------------------------------------

def _far_frame(height):
    """Build the demo hexapod, its platform frame ``height`` above the platform."""
    return Mechanism(B0, P0 - [0.0, 0.0, height], [0.0, 0.0, height + 0.3])


def _short_first_leg(mech, factor):
    """Return a position whose leg 1 is ``factor`` tolerances long (q home)."""
    return (mech.base_points[0] - mech.platform_points[0]
            + [0.0, factor * mech.coincidence_tolerance, 0.0]).tolist()


# fixed (was a strict xfail): expm1(2.02 rho) was computed before the
# rho > 0.01 test and raised OverflowError past rho ~ 351
def test_rho_beyond_351_gives_an_infinite_bound():
    mech = _far_frame(2e4)
    t = _short_first_leg(mech, 1.01)
    e = mech.evaluate(t, [0.0, 0.0, 0.0, 1.0])
    assert e.polynomial_error == math.inf and not e.certain


def test_rho_beyond_the_cut_below_351_is_infinite():
    # what holds: 0.01 < rho < 351 gives an infinite bound, not certain
    mech = _far_frame(1e3)
    t = _short_first_leg(mech, 2)
    e = mech.evaluate(t, [0.0, 0.0, 0.0, 1.0])
    assert e.polynomial_error == math.inf and not e.certain
    _check(mech, t, [0.0, 0.0, 0.0, 1.0])


def test_a_rare_path_reads_each_number_once():
    # since 8fde888 a pose handed over after its numbers were read goes
    # with the floats read: a number that converts once is read once, as
    # by the former evaluate
    for position, orientation in (
            ([ReadOnce(0.01), 0.02, 0.3], [0.0, 0.0, 0.0, 1e200]),
            ([0.01, 0.02, 0.3], [ReadOnce(0.0), 0.0, 0.0, 1e200]),
            ([ReadOnce(0.01), 0.02, 0.3], [0.0, 0.0, 0.0, 1e-300]),
            ([ReadOnce(0.01), 0.02, 0.3], [1.0, 0.0, 0.0, 0.0])):
        a = _outcome(DEMO.evaluate, position, orientation)
        assert a[0] in ('evaluated', 'raised') and 'numbers' not in a[-1]
    e = DEMO.evaluate([ReadOnce(0.01), 0.02, 0.3], [0.0, 0.0, 0.0, 1e200])
    assert e.t == (0.01, 0.02, 0.3)
    with pytest.raises(InvalidPoseError, match='out of range'):
        DEMO.evaluate([ReadOnce(0.01), 0.02, 1e300], [0.0, 0.0, 0.0, 1.0])


# fixed (was a strict xfail): a sequence of the wrong length was converted
# by the generated function, then again by the reference
def test_a_position_of_the_wrong_length_is_read_once():
    position = [ReadOnce(0.01), 0.02, 0.3, 0.4]
    with pytest.raises(InvalidPoseError) as e:
        DEMO.evaluate(position, [0.0, 0.0, 0.0, 1.0])
    assert str(e.value) == ('Expected `position` to have shape (3,), got '
                            '(4,).')


# fixed (was a strict xfail): the compiled functions could not be pickled
def test_an_evaluated_mechanism_pickles():
    mech = Mechanism(B0, P0, [0.0, 0.0, 0.3])
    mech.evaluate([0.0, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0])
    other = pickle.loads(pickle.dumps(mech))
    a = mech.evaluate([0.01, 0.0, 0.3], [0.0, 0.0, 0.1, 1.0])
    b = other.evaluate([0.01, 0.0, 0.3], [0.0, 0.0, 0.1, 1.0])
    assert b.certain and (b.polynomial, b.polynomial_error, b.lengths) == (
        a.polynomial, a.polynomial_error, a.lengths)


# fixed (was a strict xfail): copies had writeable joint centres
def test_copies_keep_the_joint_centres_read_only():
    mech = Mechanism(B0, P0, [0.0, 0.0, 0.3])
    for other in (copy.deepcopy(mech), pickle.loads(pickle.dumps(mech))):
        for array in (other.base_points, other.platform_points,
                      other.home_position, other.home_orientation,
                      other.home_rotation):
            assert not array.flags.writeable


# fixed (was a strict xfail): the caller's home_position array was kept
# and frozen
def test_the_callers_home_position_array_is_left_alone():
    home = np.array([0.0, 0.0, 0.3])
    mech = Mechanism(B0, P0, home)
    assert home.flags.writeable and mech.home_position is not home


# fixed (was a strict xfail): the check measured det J_n, which falls as
# 1 / L^3, at probes 0.3 L from home
def test_a_large_characteristic_length_is_not_an_architecture_singularity():
    mech = Mechanism(B0, P0, [0.0, 0.0, 0.3],
                     characteristic_length=DEMO.size * 1e3)
    assert mech.evaluate([0.0, 0.0, 0.3], [0, 0, 0, 1.0]).certain
