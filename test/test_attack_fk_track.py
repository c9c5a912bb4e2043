"""Attack on the fused forward-kinematics tracking loop (fresh eyes).

What changed and is attacked here: ``forward`` runs one generated loop per
geometry (``geo.track``) that hands back to the reference loop
(``_iterate``) on any case that is not the common one; ``near=result`` is
taken without re-validating the result; ``Mechanism._evaluate`` is
``evaluate`` without its checks of the position.  The claims:

* a converged answer reaches the leg lengths within the tolerance it
  claims (here: plus the test's own rounding, a few ulps; exactly, in
  rationals, in the tolerance tests), every figure finite; it lies on the start pose's side of
  ``det J = 0`` and no pose of the straight segment (position and
  Rodrigues parameters from home) between the two is on the other side;
  its ``det_normalized`` is ``det J_n`` there, with its sign;
* a stale or foreign ``near`` is never trusted where it must not be;
* ``forward`` is ``_reference`` bit for bit (every field);
* only the documented errors (``ValueError``) escape.

Judged with formulas of this file: the rotation of a quaternion (any norm)
as ``(w^2 - v.v) I + 2 v v^T + 2 w [v]_x`` over ``|q|^2``; leg lengths
``|t + R a_i - B_i|``; ``J`` with columns ``(u_i; (P_i - t) x u_i)`` and
``det J_n = det J / (prod d_i L^3)`` by ``np.linalg.det``, and where floats
are in doubt (``|det J_n| < 1e-8``) the exact determinant in rationals
(``fractions.Fraction``, every product exact); Rodrigues parameters from
home ``x = v / w`` of ``conj(q_home) q`` and ``R = R_home R(x)`` with
``R(x) = (2 (x x^T + [x]_x) + (1 - x.x) I) / (1 + x.x)`` (MATH.md, Eq. 20)
along the segment.

The defects this file found (2026-12-18) are fixed and its tests of them
pass: a ZeroDivisionError of a capped step without rotation; a stale or
foreign ``near.evaluation`` (a replaced pose, another mechanism's) and a
duck-typed ``near`` trusted as the start; the fused loop bypassing an
overridden ``evaluate``; a converged residual within the tolerance only
on the rounded leg lengths (now within it plus ``LEG_ROUNDING``); a
writable ``Mechanism`` whose caches kept the old joint centres; option
errors other than ValueError.  ``FPM_GUARD_SOAK=1`` runs about 20 times the
cases.  The tests can fail: ``test_the_judge_catches_wrong_answers`` is
the judge's positive control, and these mutants (applied by a pytest
plugin, by hand) each fail the walks or the jumps: in the fused loop
``norm <= last`` for ``norm < last``, the sign test dropped, the step cap
dropped, ``it > limit`` for ``it >= limit``, the chord test's clamp at
0.5, the start's first residual off by 1 ulp; ``check_step`` always
clear.
"""

import dataclasses
from fractions import Fraction
import functools
import math
from pathlib import Path

from fpm_guard.core import batch
from fpm_guard.core import forward as fk
from fpm_guard.core import Mechanism
from fpm_guard.core.forward import forward
from fpm_guard.core.forward import forward_batch
from fpm_guard.core.forward import ForwardResult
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
FILES = GEOMETRY_FILES

#: Cases per test: a few seconds by default, 20 times as many in a soak.
SCALE = soak(1, 20)
SOAK = SCALE > 1

#: Below this ``|det J_n|`` the exact determinant decides a sign.
SIGN_FLOOR = 1e-8

#: Poses of the straight segment start -> answer judged (ends included).
PATH_SAMPLES = 33


def fuzz(examples):
    """Hypothesis settings: bounded, no deadline, the same examples."""
    return soak_settings(examples)


# -- formulas of the test -------------------------------------------------------

def rot(q):
    """Rotation of a quaternion ``(x, y, z, w)`` of any norm (floats)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    v, w = q[:3], q[3]
    cross = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]],
                      [-v[1], v[0], 0.0]])
    return (w * w - v @ v) * np.eye(3) + 2.0 * np.outer(v, v) \
        + 2.0 * w * cross


def rot_exact(q):
    """Return the same rotation in rationals: the quaternion as given."""
    x, y, z, w = (Fraction(float(c)) for c in q)
    n = x * x + y * y + z * z + w * w
    s = w * w - x * x - y * y - z * z
    return [[(s + 2 * x * x) / n, 2 * (x * y - w * z) / n,
             2 * (x * z + w * y) / n],
            [2 * (x * y + w * z) / n, (s + 2 * y * y) / n,
             2 * (y * z - w * x) / n],
            [2 * (x * z - w * y) / n, 2 * (y * z + w * x) / n,
             (s + 2 * z * z) / n]]


def rodrigues_matrix(x):
    """``R(x)`` of Rodrigues parameters, (..., 3) -> (..., 3, 3)."""
    x = np.asarray(x, dtype=float)
    xx = np.einsum('...i,...i->...', x, x)[..., None, None]
    cross = np.zeros(x.shape[:-1] + (3, 3))
    cross[..., 0, 1], cross[..., 0, 2] = -x[..., 2], x[..., 1]
    cross[..., 1, 0], cross[..., 1, 2] = x[..., 2], -x[..., 0]
    cross[..., 2, 0], cross[..., 2, 1] = -x[..., 1], x[..., 0]
    outer = x[..., :, None] * x[..., None, :]
    return (2.0 * (outer + cross) + (1.0 - xx) * np.eye(3)) / (1.0 + xx)


def rodrigues_matrix_exact(x):
    x = [Fraction(float(c)) for c in x]
    xx = sum(c * c for c in x)
    cross = [[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]]
    return [[(2 * (x[i] * x[j] + cross[i][j]) + (1 - xx) * (i == j))
             / (1 + xx) for j in range(3)] for i in range(3)]


def matmul_exact(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)]
            for i in range(3)]


def legs(mech, t, r):
    """Leg lengths ``|t + R a_i - B_i|`` for a rotation matrix ``r``."""
    p = np.asarray(t, dtype=float) + mech.platform_points @ np.asarray(r).T
    return np.linalg.norm(p - mech.base_points, axis=1)


def ik(mech, t, q):
    return legs(mech, t, rot(q))


def det_n_many(mech, t, r):
    """``det J_n`` at poses ``t`` (n, 3), rotations ``r`` (n, 3, 3)."""
    t = np.asarray(t, dtype=float)
    p = t[:, None, :] + np.einsum('nij,kj->nki', r, mech.platform_points)
    u = p - mech.base_points
    v = np.cross(p - t[:, None, :], u)
    j = np.concatenate([u, v], axis=2).transpose(0, 2, 1)
    d = np.linalg.norm(u, axis=2)
    return np.linalg.det(j) / (np.prod(d, axis=1)
                               * mech.characteristic_length ** 3)


def det_exact(mech, t, r):
    """``det J`` of the pose ``(t, r)`` (rationals), exactly."""
    t = [Fraction(float(c)) for c in t]
    rows = []
    for a, b in zip(mech.platform_points.tolist(), mech.base_points.tolist()):
        p = [sum(r[i][k] * Fraction(a[k]) for k in range(3))
             for i in range(3)]
        u = [t[i] + p[i] - Fraction(b[i]) for i in range(3)]
        rows.append(u + [p[1] * u[2] - p[2] * u[1], p[2] * u[0] - p[0] * u[2],
                         p[0] * u[1] - p[1] * u[0]])
    return fraction_det(rows)


def sign_of(value):
    return int(value > 0) - int(value < 0)


def side(mech, t, q):
    """Sign of ``det J`` at a pose: numpy where clear, else exact."""
    d = det_n_many(mech, [t], rot(q)[None])[0]
    if abs(d) > SIGN_FLOOR:
        return sign_of(d)
    return sign_of(det_exact(mech, t, rot_exact(q)))


def conjugate(q):
    return np.array([-q[0], -q[1], -q[2], q[3]], dtype=float)


def rodrigues(mech, q):
    """Rodrigues parameters of ``q`` measured from home."""
    rel = quaternion_product(conjugate(mech.home_orientation),
                             np.asarray(q, dtype=float))
    return rel[:3] / rel[3]


def path_sides(mech, ta, qa, tb, qb):
    """Signs of ``det J`` along the straight segment in ``(t, x)``."""
    xa, xb = rodrigues(mech, qa), rodrigues(mech, qb)
    s = np.linspace(0.0, 1.0, PATH_SAMPLES)[:, None]
    t = np.asarray(ta, dtype=float) + s * (np.asarray(tb) - ta)
    x = xa + s * (xb - xa)
    home = rot(mech.home_orientation)
    r = home @ rodrigues_matrix(x)
    d = det_n_many(mech, t, r)
    out = []
    home_exact = rot_exact(mech.home_orientation)
    for k in range(PATH_SAMPLES):
        if abs(d[k]) > SIGN_FLOOR:
            out.append(sign_of(d[k]))
        else:
            r_exact = matmul_exact(home_exact, rodrigues_matrix_exact(x[k]))
            out.append(sign_of(det_exact(mech, t[k], r_exact)))
    return out


def exact_residual_within(mech, t, q, lengths, tol):
    """Whether every exact ``|d_i - l_i|`` is within ``tol`` (rationals)."""
    r = rot_exact(q)
    t = [Fraction(float(c)) for c in t]
    tol = Fraction(float(tol))
    for a, b, length in zip(mech.platform_points.tolist(),
                            mech.base_points.tolist(), lengths):
        length = Fraction(float(length))
        u = [t[i] + sum(r[i][k] * Fraction(a[k]) for k in range(3))
             - Fraction(b[i]) for i in range(3)]
        d2 = sum(c * c for c in u)
        low = max(length - tol, Fraction(0))
        if not low * low <= d2 <= (length + tol) ** 2:
            return False
    return True


def scaled(mech, s, offset=(0.0, 0.0, 0.0)):
    """Build the mechanism with its numbers times ``s``, the base moved."""
    o = np.asarray(offset, dtype=float)
    return Mechanism(mech.base_points * s + o, mech.platform_points * s,
                     mech.home_position * s + o, mech.home_orientation,
                     mech.characteristic_length * s)


def fixture_321():
    """Build a 3-2-1 fixture: every leg along an axis at home (exact ties).

    Three vertical legs, two along x, one along y, each 2 m at home
    (the platform origin at 0): the rows of the Newton matrix are small
    integers, so its elimination is exact and ties of pivots abound.
    """
    plat = np.array([[1.0, 0.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0],
                     [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 0.5]])
    axes = np.array([[0.0, 0.0, 2.0]] * 3 + [[2.0, 0.0, 0.0]] * 2
                    + [[0.0, 2.0, 0.0]])
    return Mechanism(plat - axes, plat, [0.0, 0.0, 0.0], name='fixture-321')


@functools.lru_cache(maxsize=None)
def mechanism(name):
    """Return an attacked geometry, built once (0.1 s apiece)."""
    if name in ('demo', 'six_four', 'irregular'):
        return Mechanism.from_file(
            FILES[('demo', 'six_four', 'irregular').index(name)])
    demo = mechanism('demo')
    if name == 'mm':                # a 0.3 mm hexapod
        return scaled(demo, 1e-3)
    if name == 'km':                # a 2.5 km one, far from the origin
        return scaled(demo, 1e4, (3e4, -2e4, 1e4))
    if name == 'micro':             # 0.3 um joint radius, irregular
        return scaled(mechanism('irregular'), 1e-5)
    if name == 'far':               # 1e3 sizes from the origin
        return scaled(demo, 1.0, (250.0, -250.0, 80.0))
    if name == 'subnormal':         # the zero coordinates 5e-324
        base = np.where(demo.base_points == 0.0, 5e-324, demo.base_points)
        plat = np.where(demo.platform_points == 0.0, -5e-324,
                        demo.platform_points)
        return Mechanism(base, plat, demo.home_position,
                         demo.home_orientation, demo.characteristic_length)
    if name == 'fixture':
        return fixture_321()
    if name.startswith('random'):
        rng = np.random.default_rng(int(name[6:]))
        home = random_quaternion(rng, 0.6) if int(name[6:]) % 2 else None
        return random_mechanism(rng, home)
    raise KeyError(name)


NAMES = ['demo', 'six_four', 'irregular', 'mm', 'km', 'micro', 'far',
         'subnormal', 'fixture', 'random3', 'random4']


def tolerance_of(mech, options):
    tol = options.get('tolerance')
    return fk.TOLERANCE * max(mech.size, mech.characteristic_length) \
        if tol is None else float(tol)


# -- the judge --------------------------------------------------------------------

def start_pose(near, mech):
    """Return the start pose a caller means by ``near``."""
    if near is None:
        return mech.home_position, mech.home_orientation
    if isinstance(near, ForwardResult):
        return near.position, near.orientation
    if hasattr(near, 'certain'):
        return near.t, near.q
    return near


def judge(mech, result, lengths, near, options):
    """Check a result against the test's own formulas; return its sign."""
    tol = tolerance_of(mech, options)
    if not result.converged:
        assert result.position is None and result.orientation is None
        assert isinstance(result.reason, str) and result.reason
        return None
    t0, q0 = start_pose(near, mech)
    t, q = result.position, result.orientation
    assert len(t) == 3 and len(q) == 4
    figures = list(t) + list(q) + [result.residual, result.det_normalized]
    assert all(math.isfinite(v) for v in figures), figures
    assert result.reason is None
    limit = int(options.get('max_iterations', fk.MAX_ITERATIONS))
    assert 0 <= result.iterations <= max(limit, 0), result.iterations
    assert result.residual <= tol
    # the legs by the test (its own rounding: a few ulps of the numbers)
    mine = ik(mech, t, q)
    ulps = 4e-16 * (np.max(lengths) + np.sum(np.abs(t))
                    + np.max(np.abs(mech.platform_points))
                    + np.max(np.abs(mech.base_points)))
    worst = float(np.max(np.abs(mine - lengths)))
    assert worst <= tol + ulps, (worst, tol)
    # det J_n at the answer: the figure and its sign
    d = det_n_many(mech, [t], rot(q)[None])[0]
    assert abs(result.det_normalized - d) <= 1e-11 + 1e-7 * abs(d), (
        result.det_normalized, d)
    sign = side(mech, t, q)
    assert sign != 0 and sign_of(result.det_normalized) == sign
    # the start's side, and every sampled pose of the segment between
    start = side(mech, t0, q0)
    assert start == sign, ('another side of det J = 0', start, sign)
    sides = path_sides(mech, t0, q0, t, q)
    assert all(s == start for s in sides), sides
    return sign


def same(a, b):
    """Two ForwardResults equal field by field, the bits of every float."""
    def ev(e):
        return None if e is None else (e.t, e.q, e.x, repr(e.polynomial),
                                       repr(e.det_j), repr(e.det_normalized),
                                       e.lengths, repr(e.polynomial_error),
                                       e.certain)
    fields = ('position', 'orientation', 'converged', 'iterations', 'reason',
              'last', 'factors')
    for f in fields:
        if getattr(a, f) != getattr(b, f):
            return f
    for f in ('residual', 'det_normalized'):
        if repr(getattr(a, f)) != repr(getattr(b, f)):
            return f
    if ev(a.evaluation) != ev(b.evaluation):
        return 'evaluation'
    return None


def reference(mech, lengths, near, options):
    """``fk._reference`` with the start and options as ``forward`` takes them."""
    geo = fk._geometry(mech)
    target = fk._check(geo, lengths, None)
    tol = fk._tolerance(geo, options.get('tolerance'))
    limit = int(options.get('max_iterations', fk.MAX_ITERATIONS))
    if type(near) is ForwardResult and near.mechanism is mech and \
            near.converged and near.evaluation is not None:
        start, factors = near.evaluation, near.factors
    else:
        start = fk._start(mech, near)
        factors = near.factors if isinstance(near, ForwardResult) and \
            near.mechanism is mech else None
    return fk._reference(mech, geo, target, start, tol, limit, factors)


def attack(mech, lengths, near, options, tally=None):
    """Run ``forward`` and ``_reference``; compare every bit; judge."""
    geo = fk._geometry(mech)
    # the same cache of box bounds for both (kept warm from call to call,
    # as in a stream: the box is one tuple, replaced whole)
    box = geo.certificate._box
    ref = reference(mech, lengths, near, options)
    geo.certificate._box = box
    track = geo.fused()
    seen = []

    def counted(*args):
        out = track(*args)
        seen.append('fused' if out is not None else 'handed')
        return out
    geo.track = counted                 # counts which loop answered
    try:
        got = forward(mech, lengths, near=near, **options)
    finally:
        geo.track = track
    differ = same(got, ref)
    assert differ is None, (differ, got, ref)
    judge(mech, got, lengths, near, options)
    if tally is not None:
        for key in [got.converged] + seen:
            tally[key] = tally.get(key, 0) + 1
    return got


# -- 1. hostile tracking walks: fused = reference, answers proved -----------------

def _options(rng, geo):
    k = rng.integers(0, 16)
    if k == 0:
        return {'max_iterations': int(rng.choice([0, 1, 2, 3]))}
    if k == 1:
        return {'max_iterations': 10 ** 6}
    if k == 2:
        return {'tolerance': float(np.nextafter(geo.tolerance, 0.0))}
    if k == 3:
        return {'tolerance': float(np.nextafter(geo.tolerance, np.inf))}
    if k == 4:
        return {'tolerance': float(10.0 ** rng.uniform(-15, -12)
                                   * geo.scale)}
    if k == 5:
        return {'tolerance': float(10.0 ** rng.uniform(-8, -3) * geo.scale)}
    if k == 6:
        return {'tolerance': 1e300}
    if k == 7:
        return {'max_iterations': True}
    if k == 8:          # below the rounding: the residual stalls
        return {'tolerance': float(rng.choice([5e-324, 1e-20 * geo.scale,
                                               1e-17 * geo.scale]))}
    return {}


def _near_variant(rng, kept):
    """Return the kept result, or the same start in another form."""
    k = rng.integers(0, 12)
    if k == 0:
        return (kept.position, kept.orientation)
    if k == 1:
        return kept.evaluation
    if k == 2:
        return dataclasses.replace(kept, factors=None)
    if k == 3:
        return dataclasses.replace(kept, evaluation=None)
    if k == 4:
        return Sub(**{f.name: getattr(kept, f.name)
                      for f in dataclasses.fields(kept)})
    return kept


@dataclasses.dataclass
class Sub(ForwardResult):
    """A subclass of ForwardResult (the isinstance path of near)."""


def _walk(mech, rng, steps):
    """Yield tracking cases ``(lengths, near, options)`` of one geometry.

    Random walks with steps from 1e-9 to 1e-2 mechanism sizes (and ten
    times that in radians), lengths 1 ulp from the start's, the start's
    own lengths, options at their edges, and every form of ``near``.  Each
    ``send`` of the previous result gets the next case.
    """
    geo = fk._geometry(mech)
    t = np.array(mech.home_position, dtype=float)
    q = np.array(mech.home_orientation, dtype=float)
    kept = forward(mech, ik(mech, t, q), near=(t, q))
    assert kept.converged, kept.reason
    for _ in range(steps):
        k = rng.integers(0, 12)
        if k == 0:          # one leg one ulp from the start's own length
            lengths = np.array(kept.evaluation.lengths)
            i = rng.integers(0, 6)
            lengths[i] = np.nextafter(lengths[i],
                                      np.inf if rng.uniform() < 0.5 else 0.0)
        elif k == 1:        # the start's own lengths
            lengths = np.array(kept.evaluation.lengths)
        elif k == 2:        # a jump: capped and halved steps, far answers
            t = np.asarray(kept.position) + rng.normal(
                scale=rng.uniform(0.05, 0.4) * mech.size, size=3)
            q = quaternion_product(random_quaternion(rng, 0.8),
                                   kept.orientation)
            lengths = ik(mech, t, q)
            try:
                fk._check(geo, lengths, None)
            except ValueError:
                lengths = np.array(kept.evaluation.lengths)
        else:
            step = 10.0 ** rng.uniform(-9, -2) * mech.size
            t = np.asarray(kept.position) + rng.normal(scale=step, size=3)
            q = quaternion_product(random_quaternion(
                rng, 10.0 * step / mech.size), kept.orientation)
            lengths = ik(mech, t, q)
        r = yield lengths, _near_variant(rng, kept), _options(rng, geo)
        if r.converged and rng.uniform() < 0.9:
            kept = r


@pytest.mark.parametrize('name', NAMES)
def test_hostile_walks_fused_is_reference_and_answers_proved(name):
    """Every result is ``_reference``'s bits, every answer proved by the test.

    Geometries: the three files, a 0.3 mm and a 2.5 km hexapod (the latter
    3e4 m from the origin), a 0.3 um irregular one, one 1e3 sizes off the
    origin, one with subnormal joint coordinates, a 3-2-1 fixture (exact
    pivot ties), two random ones (one with a turned home).
    """
    mech = mechanism(name)
    rng = np.random.default_rng(sum(map(ord, name)))
    cases = _walk(mech, rng, 200 * SCALE)
    tally = {}
    result = None
    while True:
        try:
            lengths, near, options = cases.send(result)
        except StopIteration:
            break
        result = attack(mech, lengths, near, options, tally)
    # the walk exercises both outcomes (iteration limits, tolerances; 'far'
    # fails closed on most steps: its proofs are not decided in floats)
    assert tally.get(True, 0) >= 30 * SCALE, tally
    assert tally.get(False, 0) >= SCALE, tally
    assert tally.get('fused', 0) >= 100 * SCALE, tally
    assert tally.get('handed', 0) >= SCALE, tally


@pytest.mark.parametrize('name', ['demo', 'six_four', 'irregular', 'km',
                                  'random3', 'random4'])
def test_jumps_far_from_the_start(name):
    """Answers far from their starts: capped, halved, other modes nearby.

    Targets 0.1 to 0.6 sizes and up to 1.2 rad from the start (home or a
    random pose near it), from the pose and from its result: the answer
    must be joined to the start by a segment the test finds on one side
    throughout (the proof at the answer is all that keeps a jump that
    skips over the locus from being reported).
    """
    mech = mechanism(name)
    rng = np.random.default_rng(sum(map(ord, name)) + 1)
    tally = {}
    for _ in range(40 * SCALE):
        t0 = np.asarray(mech.home_position) + rng.normal(
            scale=0.05 * mech.size, size=3)
        q0 = quaternion_product(random_quaternion(rng, 0.3),
                                mech.home_orientation)
        t = t0 + rng.normal(scale=rng.uniform(0.1, 0.6) * mech.size, size=3)
        q = quaternion_product(random_quaternion(rng, 1.2), q0)
        lengths = ik(mech, t, q)
        try:
            fk._check(fk._geometry(mech), lengths, None)
            start = forward(mech, ik(mech, t0, q0), near=(t0, q0))
        except ValueError:
            continue                # no pose reaches them; a zero leg
        for near in ((t0, q0), start) if start.converged else ((t0, q0),):
            attack(mech, lengths, near, {}, tally)
    assert tally.get(True, 0) > 10 * SCALE, tally
    assert tally.get('handed', 0) > 10 * SCALE, tally


# -- 2. the Fichter locus, the fold, constructed singular poses ------------------

def _singular_twist(mech, height=0.3, tilt=(0.0, 0.0), offset=(0, 0, 0),
                    bracket=(80.0, 100.0)):
    """Bisect the twist angle (degrees) where the test's det J vanishes.

    Returns the last floats ``lo, hi`` on either side (60 halvings of the
    bracket).
    """
    def at(deg):
        t, q = twist(deg, height, tilt=tilt)
        return np.asarray(t) + offset, q
    lo, hi = bracket
    s_lo = side(mech, *at(lo))
    assert s_lo != side(mech, *at(hi))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if side(mech, *at(mid)) == s_lo:
            lo = mid
        else:
            hi = mid
    return lo, hi


def _left_null(mech, t, q):
    """Return the left null vector of the rows ``(n_i, r_i x n_i)``."""
    r = rot(q)
    p = np.asarray(t) + mech.platform_points @ r.T
    u = p - mech.base_points
    rows = np.hstack([u, np.cross(p - t, u)]) / np.linalg.norm(
        u, axis=1)[:, None]
    return np.linalg.svd(rows.T)[2][-1]


@pytest.mark.parametrize('name', ['demo', 'mm', 'km', 'subnormal'])
def test_tracking_into_the_fichter_locus(name):
    """Walks into, along and across ``det J = 0`` and beyond the fold.

    Starts on either side at 1e-2 to 1e-9 degrees from the singular twist
    (found by the test's bisection), lengths of poses on the other side,
    at the locus itself (the test's last float before it), along the left
    null vector (beyond the fold and back), each from the previous answer
    and from the pose; tilts and heights varied.
    """
    mech = mechanism(name)
    s = mech.size / mechanism('demo').size
    rng = np.random.default_rng(5)
    tally = {}
    for k in range(3 * SCALE):
        height = 0.3 + rng.uniform(-0.02, 0.02)
        tilt = tuple(rng.normal(scale=0.02, size=2)) if k else (0.0, 0.0)
        lo, hi = _singular_twist(mech, height * s, tilt, _offset(name))

        def pose(deg):
            t, q = twist(deg, height * s, tilt=tilt)
            return np.asarray(t) + _offset(name), q
        for start_deg in (lo - 1e-2, lo - 1e-5, lo, hi, hi + 1e-6, hi + 1e-2):
            t0, q0 = pose(start_deg)
            if side(mech, t0, q0) == 0:
                continue
            kept = forward(mech, ik(mech, t0, q0), near=(t0, q0))
            for deg in (lo - 3e-2, lo - 1e-9, lo, hi, hi + 1e-9, hi + 3e-2,
                        start_deg + rng.normal(scale=1e-3)):
                t, q = pose(deg)
                lengths = ik(mech, t, q)
                near = kept if kept.converged else (t0, q0)
                r = attack(mech, lengths, near, {}, tally)
                if r.converged:
                    kept = r
            # beyond the fold and back along the left null vector
            w = _left_null(mech, *pose(lo))
            base = ik(mech, *pose(lo))
            for eps in (1e-3, 1e-6, 1e-9, 0.0, -1e-9, -1e-6, -1e-3):
                lengths = base + eps * s * w
                attack(mech, lengths, (t0, q0), {}, tally)
                if kept.converged:
                    attack(mech, lengths, kept, {}, tally)
    assert tally.get(True, 0) > 20 and tally.get(False, 0) > 5, tally
    assert tally.get('fused', 0) > 20 and tally.get('handed', 0) > 5, tally


def _offset(name):
    return np.array([3e4, -2e4, 1e4]) if name == 'km' else np.zeros(3)


@pytest.mark.parametrize('name, bracket', [
    ('demo', (80.0, 100.0)), ('six_four', (-70.0, -45.0)),
    ('irregular', (80.0, 100.0))])
def test_constructed_singular_starts_and_targets(name, bracket):
    """Starts and answers at the last floats on both sides of the locus.

    Twists about z (tilted or not) bisected to adjacent floats of the
    angle where the test's ``det J`` changes sign (``|det J_n| ~ 1e-16``,
    undecidable in floats): as starts (their own lengths, a 1-ulp change
    of them, a tolerance of 1e-300) and as targets from clear starts
    half a degree away on each side.
    """
    tally = {}
    mech = mechanism(name)
    height = float(mech.home_position[2])
    for tilt in ((0.0, 0.0), (0.01, -0.02)):
        lo, hi = _singular_twist(mech, height, tilt, bracket=bracket)
        for deg in (lo, hi):
            t, q = twist(deg, height, tilt=tilt)
            ev = mech.evaluate(t, q)
            lengths = np.array(ev.lengths)
            for near in ((t, q), ev):
                attack(mech, lengths, near, {}, tally)
                bumped = lengths.copy()
                bumped[3] = np.nextafter(bumped[3], np.inf)
                attack(mech, bumped, near, {}, tally)
                attack(mech, lengths, near, {'tolerance': 1e-300}, tally)
            # from a clear start on each side, the locus's lengths
            for start_deg in (lo - 0.5, hi + 0.5):
                attack(mech, lengths, twist(start_deg, height, tilt=tilt),
                       {}, tally)
                # and the locus's neighbours, 1e-9 degrees away
                near = twist(start_deg, height, tilt=tilt)
                for d in (-1e-9, 1e-9):
                    attack(mech, ik(mech, *twist(deg + d, height,
                                                 tilt=tilt)), near, {}, tally)
    assert tally.get(False, 0) > 5 and tally.get(True, 0) > 5, tally


# -- 3. hypothesis walks --------------------------------------------------------

STEP = st.tuples(st.integers(-10, -1), st.integers(0, 2 ** 32 - 1),
                 st.sampled_from([None, 0, 1, 2, 60]),
                 st.sampled_from([None, 5e-324, 1e-14, 1e-9, 1e-3]))


@fuzz(40)
@given(st.sampled_from(['demo', 'six_four', 'irregular', 'fixture', 'km',
                        'random3']),
       st.lists(STEP, min_size=1, max_size=12),
       st.floats(-100.0, 100.0))
def test_tracking_hypothesis(name, steps, twist_deg):
    """Chains of steps drawn by hypothesis, from a twisted start."""
    mech = mechanism(name)
    t0 = np.asarray(mech.home_position, dtype=float)
    q0 = quaternion_product(mech.home_orientation,
                            np.asarray(twist(twist_deg * 0.5)[1]))
    try:
        kept = attack(mech, ik(mech, t0, q0), (t0, q0), {})
    except ValueError:
        return                      # a start evaluate refuses (a zero leg)
    for exponent, seed, limit, tol in steps:
        rng = np.random.default_rng(seed)
        scale = 10.0 ** exponent * mech.size
        base = (kept.position, kept.orientation) if kept.converged \
            else (t0, q0)
        t = np.asarray(base[0]) + rng.normal(scale=scale, size=3)
        q = quaternion_product(random_quaternion(rng, 3.0 * scale
                                                 / mech.size), base[1])
        options = {}
        if limit is not None:
            options['max_iterations'] = limit
        if tol is not None:
            options['tolerance'] = max(tol * mech.size, 5e-324)
        near = kept if kept.converged else base
        try:
            lengths = ik(mech, t, q)
            fk._check(fk._geometry(mech), lengths, None)
        except ValueError:
            continue                # lengths no pose reaches
        r = attack(mech, lengths, near, options)
        if r.converged:
            kept = r


# -- 4. near: stale, foreign, hand-made, alien ------------------------------------

def _pair():
    """Results at 89 and 91 degrees of twist: opposite sides of the locus."""
    demo = mechanism('demo')
    a = forward(demo, ik(demo, *twist(89.0)), near=twist(89.0))
    b = forward(demo, ik(demo, *twist(91.0)), near=twist(91.0))
    assert a.converged and b.converged
    assert side(demo, a.position, a.orientation) != \
        side(demo, b.position, b.orientation)
    return demo, a, b


def test_foreign_results_are_re_evaluated():
    """Results of other mechanisms: as if near were their pose.

    A twin loaded from the same file, the 6-4 (another geometry), the demo
    scaled by 1 + 2^-40 (nearly the same numbers): their results, their
    evaluations and subclasses of their results give bit for bit what
    ``near=(position, orientation)`` gives, and are judged.
    """
    demo = mechanism('demo')
    twin = Mechanism.from_file(FILES[0])
    close = scaled(demo, 1.0 + 2.0 ** -40)
    rng = np.random.default_rng(8)
    for other in (twin, mechanism('six_four'), close):
        t, q = twist(rng.uniform(-60.0, 60.0), 0.3)
        r = forward(other, ik(other, t, q), near=(t, q))
        assert r.converged
        sub = Sub(**{f.name: getattr(r, f.name)
                     for f in dataclasses.fields(r)})
        for _ in range(4):
            move = rng.normal(scale=1e-4, size=3)
            lengths = ik(demo, np.asarray(r.position) + move, r.orientation)
            plain = forward(demo, lengths, near=(r.position, r.orientation))
            for near in (r, r.evaluation, sub):
                got = attack(demo, lengths, near, {})
                assert same(got, plain) in (None, 'factors'), (
                    same(got, plain), got, plain)


def test_results_that_cannot_be_starts_are_refused():
    """Not converged, NaN inside, a batch, a batch evaluation: ValueError."""
    demo, a, _ = _pair()
    lengths = ik(demo, *twist(89.2))
    failed = forward(demo, lengths, near=a, max_iterations=0)
    assert not failed.converged
    hand = ForwardResult(demo, a.position, a.orientation, False, 0, 0.0, 0.0,
                         evaluation=a.evaluation, factors=a.factors)
    nan = dataclasses.replace(a, position=(math.nan, 0.0, 0.3),
                              evaluation=None)
    inf_q = dataclasses.replace(a, orientation=(0.0, 0.0, math.inf, 1.0),
                                evaluation=None)
    none = dataclasses.replace(a, position=None, evaluation=None)
    rows = forward_batch(demo, [lengths, lengths], near=twist(89.0))
    many = batch.evaluate(demo, [a.position] * 2, [a.orientation] * 2)
    one = batch.evaluate(demo, [a.position], [a.orientation])
    for near in (failed, hand, nan, inf_q, none, rows, many, one):
        with pytest.raises(ValueError):
            forward(demo, lengths, near=near)


def test_hand_made_consistent_results_are_sound():
    """Results made by hand, their fields consistent: answers proved.

    A ForwardResult of the demo's own evaluation without factors; with
    factors of the other side of the locus; of NaN factors (a lying
    factorization), from either side.
    """
    demo, a, b = _pair()
    nan_factors = (tuple([0] * 5 + [math.nan] * (len(a.factors[0]) - 5)),
                   a.factors[1], a.factors[2])
    rng = np.random.default_rng(4)
    tally = {}
    for start, other in ((a, b), (b, a)):
        hands = [
            ForwardResult(demo, start.position, start.orientation, True, 0,
                          0.0, start.det_normalized,
                          evaluation=start.evaluation),
            dataclasses.replace(start, factors=(other.factors[0],
                                                start.factors[1],
                                                start.factors[2])),
            dataclasses.replace(start, factors=(nan_factors[0],
                                                start.factors[1],
                                                start.factors[2])),
        ]
        for hand in hands:
            for _ in range(6):
                deg = (89.0 if start is a else 91.0) + rng.normal(scale=0.5)
                lengths = ik(demo, *twist(deg, 0.3 + rng.normal(scale=1e-3)))
                attack(demo, lengths, hand, {}, tally)
    assert tally.get(True, 0) > 10, tally


@pytest.mark.parametrize('near', ['ab', 3.0, ((0.0, 0.0, 0.3),),
                                  {'t': 1, 'q': 2}, np.zeros((2, 3)),
                                  ((0.0, 0.0, 0.3), (0, 0, 0, 1), 1.0)])
def test_alien_near_objects(near):
    """Objects that are no start pose: ValueError (or a proved answer)."""
    demo = mechanism('demo')
    lengths = ik(demo, *twist(10.0))
    try:
        r = forward(demo, lengths, near=near)
    except ValueError:
        return
    judge(demo, r, lengths, near, {})


def test_duck_typed_evaluation_is_not_trusted():
    """An object that only looks like a PoseEvaluation, as near.

    Expected: ValueError (no start pose) or an answer proved from the pose
    it names; got: AttributeError.
    """
    demo = mechanism('demo')
    lengths = ik(demo, *twist(10.0))

    class Duck:
        polynomial_error, certain = 0.0, True
        t, q = (0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0)
    try:
        r = forward(demo, lengths, near=Duck())
    except ValueError:
        return
    judge(demo, r, lengths, Duck(), {})


def test_the_judge_catches_wrong_answers():
    """The positive controls: the judge and the comparison can fail.

    The mirror answer across the locus, an answer 1 um off its lengths, a
    det_normalized of the wrong sign or off by 1e-6, a segment sampled
    across the locus, and results one field apart.
    """
    demo, a, b = _pair()
    la, lb = ik(demo, *twist(89.0)), ik(demo, *twist(91.0))
    judge(demo, a, la, twist(89.0), {})
    judge(demo, b, lb, twist(91.0), {})
    moved = (a.position[0] + 1e-6, a.position[1], a.position[2])
    wrong = [(b, lb, twist(89.0)),
             (dataclasses.replace(a, position=moved), la, twist(89.0)),
             (dataclasses.replace(a, det_normalized=-a.det_normalized), la,
              twist(89.0)),
             (dataclasses.replace(a, det_normalized=a.det_normalized + 1e-6),
              la, twist(89.0)),
             (dataclasses.replace(a, residual=math.nan), la, twist(89.0)),
             (dataclasses.replace(a, iterations=61), la, twist(89.0))]
    for result, lengths, near in wrong:
        with pytest.raises(AssertionError):
            judge(demo, result, lengths, near, {})
    sides = path_sides(demo, a.position, a.orientation, b.position,
                       b.orientation)
    assert sides[0] == -sides[-1] and set(sides) == {-1, 1}
    for f, v in (('iterations', a.iterations + 1),
                 ('residual', float(np.nextafter(a.residual, 1.0))),
                 ('factors', None), ('reason', 'x')):
        assert same(a, dataclasses.replace(a, **{f: v})) == f


@pytest.mark.parametrize('how', ['replace', 'assign', 'foreign', 'batch'])
def test_stale_evaluation_is_not_trusted(how):
    """A result at 91 degrees relabelled with the pose at 89 degrees.

    Expected: the start is the pose the result reports (89 degrees, the
    negative side), so an answer keeps that side, as
    ``near=(position, orientation)`` gives.  Got: ``converged`` with the
    mirror pose on the positive side (the side of the stale evaluation).
    ``foreign``: a ForwardResult of this mechanism holding the evaluation
    of another mechanism (the demo scaled by 1.001) at 91 degrees;
    ``batch``: the relabelled result as a recording's near.
    """
    demo, a, b = _pair()
    if how == 'batch':
        near = dataclasses.replace(b, position=a.position,
                                   orientation=a.orientation)
        lengths = np.array([ik(demo, *twist(deg)) for deg in (89.2, 89.1)])
        rows = forward_batch(demo, lengths, near=near)
        want = side(demo, a.position, a.orientation)
        for i in np.flatnonzero(rows.converged):
            assert side(demo, rows.position[i], rows.orientation[i]) == want
        return
    if how == 'replace':
        near = dataclasses.replace(b, position=a.position,
                                   orientation=a.orientation)
    elif how == 'assign':
        near = dataclasses.replace(b)
        near.position, near.orientation = a.position, a.orientation
    else:
        other = scaled(demo, 1.001)
        ev = other.evaluate(*twist(91.0))
        near = ForwardResult(demo, a.position, a.orientation, True, 0, 0.0,
                             a.det_normalized, evaluation=ev)
    for deg in (89.2, 88.0, 85.0):
        lengths = ik(demo, *twist(deg))
        r = forward(demo, lengths, near=near)
        judge(demo, r, lengths, near, {})


def test_mutated_mechanism():
    """A mechanism whose joint centres change in place after use.

    Expected: the write is refused, or forward's answer reaches the lengths
    of the changed geometry.  Got: converged, 3.8 mm off the lengths the
    changed geometry needs (the test's inverse kinematics).
    """
    mech = Mechanism.from_file(FILES[0])
    t, q = twist(20.0)
    assert forward(mech, ik(mech, t, q), near=(t, q)).converged
    try:
        mech.base_points[0, 0] += 0.01
    except ValueError:
        return                                  # read-only: refused
    lengths = ik(mech, t, q)
    r = forward(mech, lengths, near=(t, q))
    judge(mech, r, lengths, (t, q), {})


# -- 5. options and steps at their edges ------------------------------------------

def test_capped_step_without_rotation():
    """A translation of 2 m (0.85 sizes) of the 3-2-1 fixture from home.

    The Newton step at home is (0.83, 0.83, 2.0, 0.0, -0.0, 0.0): beyond
    the translation cap, no rotation.  Expected: a result (``forward_batch``
    converges on these lengths); got: ``ZeroDivisionError`` from
    ``forward``.
    """
    mech = mechanism('fixture')
    home = (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
    for dz in (1.5, 2.0, 3.0):
        lengths = ik(mech, [0.0, 0.0, dz], home[1])
        assert forward_batch(mech, [lengths], near=home).converged[0]
        r = forward(mech, lengths, near=home)
        judge(mech, r, lengths, home, {})


#: A start and lengths (from the test's search) whose answer at a
#: tolerance of 3e-15 m (about 50 ulps of the legs) has the computed
#: residual 2.9976e-15 m: within it, but not exactly.
NEAR_EDGE = ((-0.015109153942022231, 0.022398474886081297, 0.2782568509647181),
             (-0.030433641402566, -0.08995924596504504, -0.028528941071125337,
              0.9950714683165932),
             (0.3526858610455136, 0.3420350387181799, 0.3172379298674453,
              0.2846114317265081, 0.3196892653593323, 0.3358186234496828))


@pytest.mark.parametrize('tol', [5e-324, 1e-300, 1e-17, 3e-15])
def test_the_tolerance_is_met_exactly(tol):
    """A converged answer's exact residual is within the tolerance.

    The start's own lengths at a tolerance below their rounding, and
    ``NEAR_EDGE`` at 3e-15 m.  Judged exactly: ``(l - tol)^2 <= |t + R a -
    B|^2 <= (l + tol)^2`` in rationals, ``R`` the reported quaternion's.
    """
    demo = mechanism('demo')
    if tol == 3e-15:
        t, q, lengths = NEAR_EDGE
    else:
        t, q = (0.01, -0.02, 0.31), (0.01, 0.02, 0.05, 1.0)
        lengths = demo.evaluate(t, q).lengths
    try:
        r = forward(demo, lengths, near=(t, q), tolerance=tol)
    except ValueError:
        return
    if r.converged:
        assert exact_residual_within(demo, r.position, r.orientation,
                                     lengths, tol)


def test_the_tolerance_is_met_to_the_rounding_of_the_legs():
    """The exact residual of a converged answer is within the tolerance.

    Tolerances from 1e-15 m to 1e-10 m on walks of the demo and the 6-4
    (chord steps included), in rationals.
    """
    rng = np.random.default_rng(31)
    checked = 0
    for name in ('demo', 'six_four'):
        mech = mechanism(name)
        kept = forward(mech, ik(mech, mech.home_position,
                                mech.home_orientation))
        for _ in range(12 * SCALE):
            t = np.asarray(kept.position) + rng.normal(scale=1e-4, size=3)
            q = quaternion_product(random_quaternion(rng, 1e-3),
                                   kept.orientation)
            lengths = ik(mech, t, q)
            tol = float(rng.choice([1e-15, 3e-15, 1e-14, 1e-12, 1e-10]))
            r = attack(mech, lengths, kept, {'tolerance': tol})
            if r.converged:
                # exactly within tol (the answer's LEG_ROUNDING margin)
                assert exact_residual_within(mech, r.position,
                                             r.orientation, lengths, tol)
                checked += 1
                kept = r
    assert checked > 10


class Picky(Mechanism):
    """A mechanism whose evaluate refuses poses above z = 0.305 m."""

    def evaluate(self, position, orientation):
        """Refuse a pose above 0.305 m, else :meth:`Mechanism.evaluate`."""
        ev = super().evaluate(position, orientation)
        if ev.t[2] > 0.305:
            raise ValueError('above the workspace (0.305 m)')
        return ev


@pytest.mark.parametrize('how', ['subclass', 'instance'])
def test_an_overridden_evaluate_is_honoured(how):
    """``forward`` is ``_reference`` with evaluate overridden.

    Expected: both fail (the answer above 0.305 m refused); got: forward
    converged at z = 0.31.
    """
    if how == 'subclass':
        mech = Picky.from_file(FILES[0])
    else:
        mech = Mechanism.from_file(FILES[0])
        plain = mech.evaluate

        def evaluate(position, orientation):
            ev = plain(position, orientation)
            if ev.t[2] > 0.305:
                raise ValueError('above the workspace (0.305 m)')
            return ev
        mech.evaluate = evaluate
    home = (mech.home_position, mech.home_orientation)
    lengths = ik(mech, [0.0, 0.0, 0.31], [0.0, 0.0, 0.0, 1.0])
    ref = reference(mech, lengths, home, {})
    assert not ref.converged
    got = forward(mech, lengths, near=home)
    assert same(got, ref) is None, (got, ref)


@pytest.mark.parametrize('options, match', [
    ({'tolerance': [1e-9]}, 'tolerance'),
    ({'tolerance': 10 ** 400}, 'tolerance'),
    ({'max_iterations': math.inf}, 'max_iterations'),
    ({'max_iterations': None}, 'max_iterations'),
    ({'max_iterations': math.nan}, 'max_iterations'),
    ({'limits': (0.0, 10 ** 400)}, 'limits'),
    ({'tolerance': -1.0}, 'tolerance'),
    ({'tolerance': math.nan}, 'tolerance'),
    ({'tolerance': math.inf}, 'tolerance'),
    ({'tolerance': 0.0}, 'tolerance'),
    ({'limits': (0.0, math.inf)}, 'limits'),
    ({'limits': (0.0, [1.0] * 5)}, 'limits'),
])
def test_bad_options_raise_value_error(options, match):
    """Every bad option: a ValueError that names it (the documented error)."""
    demo = mechanism('demo')
    lengths = ik(demo, *twist(10.0))
    with pytest.raises(ValueError, match=match):
        forward(demo, lengths, **options)


def test_leg_rounding_bounds_the_computed_leg_lengths():
    """``LEG_ROUNDING`` bounds ``|d_computed - d_exact|`` at any pose.

    ``evaluate``'s leg lengths (the kernels' bits) against the exact
    ``|t + R a - B|`` in rationals, ``R`` of the reported quaternion as it
    is: on the three files, a km geometry 3e4 m off the origin, a mm one,
    random poses (positions up to twice the size, rotations up to 2 rad).
    The bound is at least the observed error, and not loose by more than
    a factor of about 100 (it is meant as a few ulps, not a fudge).
    """
    rng = np.random.default_rng(47)
    demo = mechanism('demo')
    mechs = [Mechanism.from_file(f) for f in FILES] + [
        scaled(demo, 5000.0, (3e4, -2e4, 1e3)), scaled(demo, 1e-3)]
    worst = 0.0
    for mech in mechs:
        geo = fk._geometry(mech)
        size = geo.scale
        for _ in range(40 * SCALE):
            t = np.asarray(mech.home_position) + rng.uniform(
                -size, size, 3) * 2.0
            q = quaternion_product(random_quaternion(rng, 1.0),
                                   mech.home_orientation)
            try:
                ev = mech.evaluate(t, q)
            except ValueError:
                continue
            r = rot_exact(ev.q)
            te = [Fraction(c) for c in ev.t]
            bound = fk.LEG_ROUNDING * (sum(abs(c) for c in ev.t)
                                       + geo.joint_reach)
            for a, b, d in zip(mech.platform_points.tolist(),
                               mech.base_points.tolist(), ev.lengths):
                u = [te[i] + sum(r[i][k] * Fraction(a[k]) for k in range(3))
                     - Fraction(b[i]) for i in range(3)]
                exact = math.sqrt(float(sum(c * c for c in u)))
                # |d - exact| through the rational square: exact is rounded
                # (one ulp), so allow that ulp on top of the bound
                err = abs(Fraction(d) - Fraction(exact))
                assert err <= Fraction(bound) + Fraction(
                    float(np.spacing(exact))), (mech.name, t, q)
                worst = max(worst, float(err) / bound)
    # observed: up to 0.11 of the bound (a few ulps of the coordinates)
    assert 0.01 < worst
