"""``Mechanism.evaluate``'s generated function equals its definition, bit for bit.

``Mechanism.evaluate`` runs one function generated per mechanism
(``evaluation._evaluate_source``); ``evaluation.evaluate_reference`` after
``_floats`` of the position (``evaluation._reference``) is the definition,
and the generated function hands it every pose it does not finish.  Here
both run on the same input, on the bundled geometries, random ones (some
with a home orientation other than the identity) and hostile ones (km off
the origin, mm-sized, planes of zero coordinates, an exactly singular
one), and every outcome must be the same: each field of the
:class:`PoseEvaluation` to the bit (``struct``: signed zeros, NaN
payloads), its types, or the exception's type, code and message.  The
hand-overs are counted: ordinary poses must be the generated function's
own (else the comparison would test the reference against itself), and
each rare path must reach the reference.
"""

import functools
import itertools
import math
import struct

from fpm_guard.core import evaluation as ev
from fpm_guard.core import Mechanism
from fpm_guard.core import rotations as rot
from fpm_guard.core.jacobian import columns_det
from fpm_guard.core.jacobian import columns_floats
from fpm_guard.core.jacobian import det_floats_loop
from fpm_guard.core.jacobian import sum_lines as _sum_lines
from helpers import float_bits
from helpers import GEOMETRY_FILES
from helpers import quaternion_product
from helpers import random_mechanism
from helpers import random_pose
from helpers import random_quaternion
from helpers import ReadOnce
from helpers import twist
import numpy as np
import pytest


def _outcome(fn, *args):
    try:
        e = fn(*args)
    except Exception as exc:        # any type: it must be the same
        return ('raised', type(exc), getattr(exc, 'code', None), str(exc))
    return ('evaluated', id(e.mechanism), type(e).__name__) + tuple(
        float_bits(getattr(e, name)) for name in (
            't', 'q', 'x', 'polynomial', 'det_j', 'det_normalized',
            'lengths', 'polynomial_error', 'certain'))


class _Counted:
    """Count the hand-overs: the calls of ``evaluation._floats``.

    Only ``evaluation._reference`` calls it (its first step), and every
    hand-over of the generated function is a call of ``_reference``.
    """

    def __init__(self, monkeypatch):
        self.calls = 0
        plain = ev._floats

        def counted(value, size, name):
            self.calls += 1
            return plain(value, size, name)
        monkeypatch.setattr(ev, '_floats', counted)

    def compare(self, mech, position, orientation, fresh=None):
        """Compare ``evaluate`` with its definition; return hand-overs.

        ``fresh``: a function of no argument that returns the
        ``(position, orientation)`` to pass (one-shot iterables are made
        anew for each call).
        """
        def args():
            return fresh() if fresh else (position, orientation)
        before = self.calls
        got = _outcome(mech.evaluate, *args())
        handed = self.calls - before
        want = _outcome(ev._reference, mech, *args())
        assert got == want, (position, orientation, got, want)
        if got[0] == 'evaluated' and fresh is None:
            t = tuple(map(float, position))
            # the forward kinematics' entry: a tuple of finite floats
            before = self.calls
            inner = _outcome(mech._evaluate, t, orientation)
            assert self.calls - before == handed
            assert inner == got == _outcome(mech._evaluate_reference, t,
                                            orientation)
        if fresh is None:
            self._floats(mech, position, orientation)
        return handed

    def _floats(self, mech, position, orientation):
        """Compare the fused loop's entry (tuples of floats, ``floats``)."""
        try:
            t = tuple(map(float, position))
            q = tuple(map(float, orientation))
        except (TypeError, ValueError, OverflowError):
            return
        if len(t) != 3 or len(q) != 4 or not all(map(math.isfinite, t)):
            return
        fused = mech._fused_evaluate or mech._compile_evaluate()
        got = _outcome(fused, mech, t, q, True)
        assert got == _outcome(mech._evaluate_reference, t, q), (t, q)
        assert got == _outcome(mech.evaluate, t, q)


@pytest.fixture
def counted(monkeypatch):
    return _Counted(monkeypatch)


def _offset_mechanism(rng, offset, scale=1.0):
    base = rng.normal(scale=0.3, size=(6, 3)) * scale
    plat = rng.normal(scale=0.15, size=(6, 3)) * scale
    base[:, 2] *= 0.2
    plat[:, 2] *= 0.2
    return Mechanism(base + offset, plat,
                     np.array([0.0, 0.0, 0.4 * scale]) + offset)


def _planar_mechanism(rng):
    """Joint centres in z = 0 (zero literals in every leg's lines)."""
    base = rng.normal(scale=0.3, size=(6, 3))
    plat = rng.normal(scale=0.15, size=(6, 3))
    base[:, 2] = 0.0
    plat[:, 2] = -0.0
    plat[0, 0] = 0.0
    base[1, 1] = -0.0
    return Mechanism(base, plat, [0.0, 0.0, 0.4])


@functools.cache
def geometries():
    """Return the geometries of these tests (built at first use)."""
    rng = np.random.default_rng(2024)
    out = [Mechanism.from_file(path) for path in GEOMETRY_FILES]
    out += [random_mechanism(rng) for _ in range(3)]
    out += [random_mechanism(rng, random_quaternion(rng, 3.0))
            for _ in range(3)]
    out += [_offset_mechanism(rng, [2e3, -1e3, 500.0]),
            _offset_mechanism(rng, [0.0, 0.0, 0.0], 1e-3),
            _planar_mechanism(rng)]
    return out


def _hostile_quaternions(rng, q):
    """``q`` scaled oddly, negated, with zero and -0.0 components."""
    q = np.asarray(q, dtype=float)
    yield q
    yield -q
    for k in rng.uniform(-11.9, 149.9, 4):
        yield q * 10.0 ** k
    for k in (0.99, 0.9999999, 1.0, 1.0000001, 3.0, 9.99):
        yield q * (k * 1e-12)      # about the zero quaternion's 1e-12
    yield q * 1.5e150
    yield q * 1e300
    for _ in range(3):
        z = q.copy()
        z[rng.random(4) < 0.5] = 0.0
        z[rng.random(4) < 0.3] = -0.0
        yield z


def _hostile_positions(rng, t):
    t = np.asarray(t, dtype=float)
    yield t
    z = t.copy()
    z[rng.integers(3)] = -0.0
    yield z
    yield t * (1.0 + rng.normal(scale=1e-15, size=3))


def _near_home(mech, rng):
    """Return a random pose about home, scaled to the mechanism (arrays)."""
    t, q = random_pose(rng)
    return (mech.home_position + (t - [0.0, 0.0, 0.4]) * mech.size,
            quaternion_product(mech.home_orientation, q))


def test_random_poses_all_geometries(counted):
    rng = np.random.default_rng(7)
    handed = compared = 0
    for mech in geometries():
        for _ in range(60):
            t, q = _near_home(mech, rng)
            handed += counted.compare(mech, t.tolist(), q.tolist())
            handed += counted.compare(mech, tuple(t.tolist()), tuple(q))
            handed += counted.compare(mech, t, q)
            compared += 3
    # ordinary poses: the generated function's own answers
    assert handed == 0 and compared > 2000


def test_hostile_scales_and_zeros(counted):
    rng = np.random.default_rng(8)
    handed = evaluated = 0
    for mech in geometries():
        for _ in range(8):
            t, q = _near_home(mech, rng)
            for tt, qq in itertools.product(_hostile_positions(rng, t),
                                            _hostile_quaternions(rng, q)):
                out = counted.compare(mech, tt.tolist(), qq.tolist())
                handed += out
                evaluated += out == 0
        # the home pose itself, in its own and in negated components
        counted.compare(mech, mech.home_position.tolist(),
                        (-mech.home_orientation).tolist())
    # the huge quaternions are rescaled by the reference, the tiny ones
    # refused there; the others are the generated function's
    assert handed > 500 and evaluated > 1500


def test_near_a_half_turn(counted):
    rng = np.random.default_rng(9)
    tol = rot.REPRESENTATION_TOLERANCE
    handed = evaluated = 0
    for mech in geometries()[:6]:
        for _ in range(20):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            for w in (tol * (1 + 1e-9), tol, tol * (1 - 1e-9), tol * 2,
                      tol * 0.5, 0.0, -tol, -tol * (1 + 1e-9)):
                rel = np.concatenate([axis * math.sqrt(1 - w * w), [w]])
                q = quaternion_product(mech.home_orientation, rel)
                out = counted.compare(mech, mech.home_position.tolist(),
                                      q.tolist())
                handed += out
                evaluated += out == 0
    assert handed > 100 and evaluated > 100


def test_near_singular_poses(counted):
    demo = geometries()[0]
    handed = 0
    for degrees in np.concatenate([90.0 + np.geomspace(1e-9, 1.0, 60),
                                   90.0 - np.geomspace(1e-9, 1.0, 60),
                                   [-90.0, 90.0]]):
        for tilt in ((0.0, 0.0), (1e-7, 0.0), (0.0, -1e-5)):
            t, q = twist(degrees, tilt=tilt)
            handed += counted.compare(demo, list(t), list(q))
    # the rounding bound: uncertain signs among them (certain False)
    got = [demo.evaluate(*twist(d)).certain
           for d in 90.0 + np.geomspace(1e-12, 1e-6, 20)]
    assert not all(got) and handed == 0


def test_an_exactly_singular_pose_hands_over(counted):
    # platform and base points with the same x, leg by leg: at R = I and
    # t_x = 0 every leg has u_x = 0 exactly, a zero pivot column
    rng = np.random.default_rng(12)
    plat = rng.normal(scale=0.15, size=(6, 3))
    base = rng.normal(scale=0.3, size=(6, 3))
    base[:, 0] = plat[:, 0]
    mech = Mechanism(base, plat, [0.0, 0.0, 0.4])
    for t in ([0.0, 0.0, 0.4], [-0.0, 0.1, 0.35], [0.0, -0.05, 0.5]):
        assert counted.compare(mech, t, [0.0, 0.0, 0.0, 1.0]) == 1
        e = mech.evaluate(t, [0.0, 0.0, 0.0, 1.0])
        assert e.det_j == 0.0 and not e.certain
    # a hair off it: the generated function's own answer
    assert counted.compare(mech, [1e-9, 0.0, 0.4], [0, 0, 0, 1.0]) == 0


def test_positions_at_the_range_and_tiny(counted):
    handed = expected = 0
    for mech in geometries():
        # 6: out of range or not finite; 4 more where the joint centres
        # lie in z = 0 (u_z = 0 for every leg at t_z = 0: a zero pivot
        # column)
        expected += 6 + 4 * (not np.any(mech.base_points[:, 2])
                             and not np.any(mech.platform_points[:, 2]))
        limit = mech.position_limit
        q = mech.home_orientation.tolist()
        for t in ([limit, 0.0, 0.0], [0.0, -limit, 0.0],
                  [limit / 2, limit / 4, limit / 4],
                  [math.nextafter(limit, math.inf), 0.0, 0.0],
                  [limit * (1 + 1e-12), 0.0, 0.0], [1e300, 0.0, 0.0],
                  [5e-324, -5e-324, 1e-300], [-0.0, -0.0, -0.0],
                  [0.0, 0.0, 0.0], [math.inf, 0.0, 0.0],
                  [0.0, math.nan, 0.0], [-math.inf, 1.0, 1.0]):
            handed += counted.compare(mech, t, q)
    assert handed == expected


def test_zero_legs_and_short_legs(counted):
    handed = evaluated = 0
    rng = np.random.default_rng(10)
    for mech in geometries():
        for _ in range(4):
            q = quaternion_product(mech.home_orientation,
                                   random_quaternion(rng, 0.3))
            r = rot.matrix_from_quaternion(q)
            i = int(rng.integers(6))
            # leg i of (nearly) zero length, and just beyond the tolerance
            touch = mech.base_points[i] - r @ mech.platform_points[i]
            tol = mech.coincidence_tolerance
            for gap in (0.0, 1e-3, 0.5, 0.999999, 1.0, 1.000001, 2.0, 10.0):
                t = touch + [gap * tol, 0.0, 0.0]
                out = counted.compare(mech, t.tolist(), q.tolist())
                handed += out
                evaluated += out == 0
    assert handed > 50 and evaluated > 50


def _rho(mech, t, lengths):
    """Return the rounding model's ``rho`` (its formula, written here)."""
    m = mech.rounding_model
    return m.error_base + (m.error_elimination * max(lengths)
                           + m.error_per_metre * sum(map(abs, t))
                           + m.error_per_leg) / min(lengths)


def test_large_rounding_hands_over(counted):
    # far from the origin with one leg nearly zero: rho > 0.01, where the
    # bound is infinite (the reference's result, handed over); gaps found
    # by bisection with rho on both sides of 0.01, to the last bits
    rng = np.random.default_rng(11)
    mech = _offset_mechanism(rng, [6e5, 0.0, 0.0])
    q = mech.home_orientation.tolist()
    r = rot.matrix_from_quaternion(mech.home_orientation)
    touch = mech.base_points[0] - r @ mech.platform_points[0]
    tol = mech.coincidence_tolerance

    def pose(gap):
        return (touch + [0.0, gap * tol, 0.0]).tolist()

    def rho(gap):
        return _rho(mech, pose(gap), mech._evaluate_reference(
            tuple(pose(gap)), q).lengths)
    low, high = 1.5, 3e4
    assert rho(low) > 0.01 > rho(high)
    for _ in range(80):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if rho(mid) > 0.01 else (low, mid)
    seen = set()
    for gap in (1.5, 3.0, low, high, 0.5 * (low + high), high * 1.01,
                low * 0.99, 3e4):
        handed = counted.compare(mech, pose(gap), q)
        infinite = mech.evaluate(pose(gap), q).polynomial_error == math.inf
        assert handed == infinite == (rho(gap) > 0.01)
        seen.add(handed)
    assert seen == {0, 1}


def test_a_leg_exactly_at_the_coincidence_tolerance(counted):
    # a_1 = B_1 = 0 and R = I: leg 1 is exactly |t_1| (sqrt of a square)
    rng = np.random.default_rng(13)
    base = rng.normal(scale=0.3, size=(6, 3))
    plat = rng.normal(scale=0.15, size=(6, 3))
    base[0] = plat[0] = 0.0
    mech = Mechanism(base, plat, [0.0, 0.0, 0.4])
    tol = float(mech.coincidence_tolerance)
    outcomes = []
    for t1 in (tol, math.nextafter(tol, 0.0), math.nextafter(tol, 1.0)):
        outcomes.append(counted.compare(mech, [t1, 0.0, 0.0],
                                        [0.0, 0.0, 0.0, 1.0]))
    assert outcomes == [1, 1, 0]          # zero_leg at <= tol
    with pytest.raises(ValueError, match='leg 1 has zero length'):
        mech.evaluate([tol, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])


class _Floaty:
    def __init__(self, v):
        self.v = v

    def __float__(self):
        return self.v


@pytest.mark.parametrize('kind', range(24))
def test_input_types_and_errors(counted, kind):
    mech = geometries()[0]
    t, q = [0.01, 0.02, 0.3], [0.05, 0.02, 0.1, 1.0]
    cases = [
        (np.array(t), np.array(q)), (np.array(t, np.float32), q),
        (np.array([0, 0, 1]), np.array([0, 0, 0, 2])),
        ([np.float64(v) for v in t], [np.float32(v) for v in q]),
        ([True, False, 1], [0, 0, 0, True]),
        (t, [0, 0, 0, 0]), (t, [0.0, 0.0, 0.0, math.nan]),
        (t, [math.inf, 0, 0, 1]), (t, q[:3]), (t, q + [1.0]),
        (t[:2], q), (t + [0.0], q), ('abc', q), (t, 'abcd'),
        (None, q), (t, None), (t, 3.0), ([10 ** 400, 0, 0], q),
        (t, [10 ** 400, 0, 0, 1]), (np.array([t]), q),
        ([_Floaty(v) for v in t], [_Floaty(v) for v in q]),
        (t, [[0.0, 0.0], [0.0, 1.0]]), ((0, 0, 1), (0, 0, 0, 2)),
        (tuple(map(np.float64, t)), tuple(map(np.float64, q))),
    ]
    position, orientation = cases[kind]
    counted.compare(mech, position, orientation)


def test_one_shot_iterables_go_to_the_reference_unread(counted):
    mech = geometries()[0]
    t, q = [0.01, 0.02, 0.3], [0.05, 0.02, 0.1, 1.0]
    for make in (lambda: (iter(t), q), lambda: (t, iter(q)),
                 lambda: ((v for v in t), (v for v in q)),
                 lambda: (iter(['x', 0.01, 0.02, 0.3]), q),
                 lambda: (t, iter(['x', 0.05, 0.02, 0.1, 1.0])),
                 lambda: (range(3), q), lambda: (t, range(1, 5))):
        assert counted.compare(mech, None, None, fresh=make) == 1
    # a sequence that fails is read twice, with the same error
    assert counted.compare(mech, t, ['x', 0.0, 0.0, 1.0]) == 1


def test_the_constants_are_read_back_exactly():
    # the literals of the generated source are the mechanism's own floats
    for mech in geometries():
        source = ev._evaluate_source(mech)
        model = mech.rounding_model
        for value in (model.error_base, model.error_elimination,
                      model.error_per_metre, model.error_per_leg,
                      model.error_scale, model.length_cubed,
                      float(mech._short_leg)):
            assert repr(float(value)) in source
            assert float(repr(float(value))) == value


def _whole(terms):
    """Return the sum of ``terms`` written out in full (the test's own)."""
    def product(factors):
        return ' * '.join(f if isinstance(f, str) else f'({float(f)!r})'
                          for f in factors)
    return product(terms[0][1]) + ''.join(
        f' {op} {product(f)}' for op, f in terms[1:])


def test_sum_lines_is_the_whole_sum_bit_for_bit():
    # the generated sums leave out zero and unit literals: the bits of the
    # whole sum, signed zeros included, for any values of the locals
    rng = np.random.default_rng(14)
    literals = [0.0, -0.0, 1.0, -1.0, 0.5, -0.114907, 3e-300]
    values = [0.0, -0.0, 1.0, -1.0, 5e-324, -5e-324, 1e300, 0.75, -0.3]
    names = ['v0', 'v1', 'v2', 'v3']
    checked = 0
    for _ in range(400):
        terms = []
        for k in range(int(rng.integers(1, 5))):
            op = '+' if rng.random() < 0.5 else '-'
            kind = rng.integers(3)
            if kind == 0:
                factors = (str(rng.choice(names)),
                           float(rng.choice(literals)))
            elif kind == 1:
                factors = (float(rng.choice(literals)),
                           str(rng.choice(names)))
            else:
                factors = (str(rng.choice(names)),) if rng.random() < 0.5 \
                    else (float(rng.choice(literals)),)
            terms.append((op, factors))
        lines = ['def f(v0, v1, v2, v3):']
        _sum_lines(lambda line: lines.append('    ' + line), 's', terms)
        lines.append('    return s')
        space = {}
        exec('\n'.join(lines) + '\n', space)
        exec(f'def g(v0, v1, v2, v3):\n    return {_whole(terms)}\n', space)
        for _ in range(30):
            args = [float(v) for v in rng.choice(values, 4)]
            got, want = space['f'](*args), space['g'](*args)
            assert struct.pack('<d', got) == struct.pack('<d', want), (
                lines, args, got, want)
            checked += 1
    assert checked == 12000


def test_zero_coordinates_at_exact_rotations():
    # columns_det (leg_lines' sums without the zero coordinates) against
    # columns_floats (every product and sum) where rotation entries and
    # positions are exact zeros of either sign: quarter and half turns
    s = math.sqrt(0.5)
    quaternions = [(0.0, 0.0, 0.0, 1.0), (-0.0, 0.0, -0.0, 1.0),
                   (0.0, 0.0, s, s), (s, 0.0, 0.0, s), (0.0, -s, 0.0, s),
                   (0.0, 0.0, 1.0, 0.0), (0.5, 0.5, 0.5, 0.5),
                   (-0.5, 0.5, -0.5, 0.5)]
    positions = [(0.0, 0.0, 0.0), (-0.0, -0.0, -0.0), (0.0, -0.0, 0.3),
                 (0.246202, 0.0, -0.0), (-0.0, 0.043412, 0.0)]
    pairs = [mech._legs for mech in geometries() if not np.all(
        mech.platform_points[:, 2]) or not np.all(mech.base_points[:, 2])]
    pairs.append(tuple(((0.0, -0.0, 0.0), (-0.0, 0.0, -0.0))
                       for _ in range(6)))
    pairs.append(tuple(((-0.0, 0.1 * i, 0.0), (0.2, -0.0, -0.0))
                       for i in range(6)))
    for legs in pairs:
        fused = columns_det(legs)
        for q in quaternions:
            r = rot.matrix_from_quaternion_floats(q)
            for t in positions:
                columns, want = columns_floats(t, r, legs)
                want = [det_floats_loop([c[:] for c in columns])] + want
                det, got = fused(t, r)
                got = [det] + got
                assert [struct.pack('<d', v) for v in got] == \
                    [struct.pack('<d', v) for v in want], (legs, q, t)


def test_numbers_read_once_on_the_rare_paths():
    # a hand-over after the position (and the orientation) was read passes
    # the floats read: no number is converted twice
    mech = geometries()[0]
    t = [0.01, 0.02, 0.3]
    for q in ([0.0, 0.0, 0.0, 1e200], [0.0, 0.0, 1.0, 0.0],
              [0.0, 0.0, 0.0, 1e-13], [0.05, 0.02, 0.1, 1.0]):
        for far in (False, True):
            tt = [1e300, 0.0, 0.0] if far else t
            want = _outcome(ev._reference, mech, tt, q)
            position = [ReadOnce(v) for v in tt]
            orientation = [ReadOnce(v) for v in q]
            got = _outcome(mech.evaluate, position, orientation)
            assert got == want, (tt, q, got, want)
            assert [v.reads for v in position] == [1, 1, 1]
            assert [v.reads for v in orientation] == [0 if far else 1] * 4


def test_one_geometry_shares_its_compiled_code():
    # two mechanisms of one geometry: one generated function (compiled
    # once), each evaluation its own mechanism's; another geometry, its own
    a, b = (Mechanism.from_file(GEOMETRY_FILES[0]) for _ in range(2))
    c = Mechanism.from_file(GEOMETRY_FILES[1])
    t, q = [0.01, 0.02, 0.3], [0.05, 0.02, 0.1, 1.0]
    ea, eb, ec = (m.evaluate(t, q) for m in (a, b, c))
    assert a._fused_evaluate is b._fused_evaluate is not c._fused_evaluate
    assert ea.mechanism is a and eb.mechanism is b and ec.mechanism is c
    assert float_bits(ea.polynomial) == float_bits(eb.polynomial)
    assert float_bits(ea.polynomial) != float_bits(ec.polynomial)
