"""One definition per formula: each array function against its plain-float twin.

The core defines each formula of the guard once, as an array function,
with a twin for the single-pose path.  Where the two compute the same
operations they must agree bit for bit (on seeded random inputs and on
edge inputs); each is also checked against the formula written out here
with numpy, to a stated tolerance.
"""

from itertools import product
import math
from math import comb
from pathlib import Path
import re

from fpm_guard.core import forward as forward_module
from fpm_guard.core import Mechanism
from fpm_guard.core import polynomial as poly
from fpm_guard.core import rotations as rot
from fpm_guard.core import RoundingModel
from fpm_guard.core.certify import _pose_dict
from fpm_guard.core.certify import _sample
from fpm_guard.core.evaluation import _POINT_ROUNDING
from fpm_guard.core.jacobian import columns_floats
from fpm_guard.core.jacobian import det_floats
from fpm_guard.core.jacobian import det_normalized
from fpm_guard.core.jacobian import det_normalized_expression
from fpm_guard.core.jacobian import det_normalized_floats
from helpers import random_mechanism
from helpers import random_pose
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

#: Relative agreement asked of two formulas that round differently.
CLOSE = 1e-12


def _bits(a):
    """Return the float64 bit patterns (NaN compares equal to NaN)."""
    return np.asarray(a, dtype=np.float64).view(np.int64)


def _unit_quaternions(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _matrix(q):
    """Rotation matrix of a unit quaternion (x, y, z, w), written out here."""
    x, y, z, w = q
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z),
         2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z,
         2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x),
         w * w - x * x - y * y + z * z]])


def _rodrigues_matrix(x):
    """Eq. (20), written out here."""
    x = np.asarray(x, dtype=float)
    skew = np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]],
                     [-x[1], x[0], 0.0]])
    xx = x @ x
    return (2 * (np.outer(x, x) + skew) + (1 - xx) * np.eye(3)) / (1 + xx)


# -- quaternion -> Rodrigues parameters from home ---------------------------

def _edge_quaternions():
    h = math.sqrt(0.5)
    tol = rot.REPRESENTATION_TOLERANCE

    def unit(k):
        return math.sqrt(1.0 - (k * tol) ** 2)
    near = unit(1.0)
    return [
        (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, -1.0), (-0.0, 0.0, -0.0, 1.0),
        (0.0, 0.0, h, h), (0.0, 0.0, h, -h), (h, 0.0, 0.0, -h),
        (0.5, 0.5, 0.5, 0.5), (-0.5, 0.5, -0.5, -0.5),
        (0.0, 0.0, near, tol), (0.0, near, 0.0, -tol),
        (0.0, 0.0, unit(2.0), 2 * tol), (1e-300, 0.0, 0.0, 1.0),
        (0.0, 0.0, 1.0, 0.0), (-1.0, 0.0, 0.0, -0.0),       # half turns
        (0.0, unit(0.5), 0.0, 0.5 * tol),
        (0.6 * unit(0.999), 0.8 * unit(0.999), 0.0, -0.999 * tol),
    ]


HOMES = [(0.0, 0.0, 0.0, 1.0), (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)),
         tuple(_unit_quaternions(np.random.default_rng(11), 1)[0])]


@pytest.mark.parametrize('home', HOMES)
def test_rodrigues_twins_agree_bit_for_bit(home):
    rng = np.random.default_rng(0)
    edges = np.array(_edge_quaternions())
    q = np.concatenate([_unit_quaternions(rng, 3000), edges,
                        rot.quaternion_multiply(home, edges)])
    array = rot.rodrigues_from_quaternion(q, home, errors='nan')
    # qw of conj(home) * q is the 4-vector dot product: cos(theta / 2).
    cos_half = np.abs(q @ np.array(home))
    tol = rot.REPRESENTATION_TOLERANCE
    refused = 0
    for i, qi in enumerate(q.tolist()):
        try:
            one = rot.rodrigues_from_quaternion_floats(qi, home)
        except rot.RepresentationSingularityError:
            refused += 1
            assert cos_half[i] < tol * (1 + 1e-9)
            assert np.all(np.isnan(array[i]))
            with pytest.raises(rot.RepresentationSingularityError):
                rot.rodrigues_from_quaternion(qi, home)
            continue
        assert cos_half[i] >= tol * (1 - 1e-9)
        assert np.array_equal(_bits(one), _bits(array[i])), (i, qi)
        assert np.array_equal(_bits(rot.rodrigues_from_quaternion(qi, home)),
                              _bits(array[i]))
    assert refused >= 4              # the half-turn edges relative to home


@pytest.mark.parametrize('home', HOMES)
def test_rodrigues_against_the_relative_rotation(home):
    # R_home R(x) (Eq. 20 written out here) is the rotation of q, and
    # |theta| <= pi: x.x = tan^2(theta / 2) with cos(theta / 2) = |qw_rel|.
    rng = np.random.default_rng(1)
    r_home = _matrix(home)
    for q in _unit_quaternions(rng, 200):
        x = rot.rodrigues_from_quaternion(q, home)
        assert np.allclose(r_home @ _rodrigues_matrix(x), _matrix(q),
                           rtol=0, atol=1e-12 * (1 + x @ x))
        cos_half = abs(np.dot(q, home))
        assert np.sqrt(x @ x) == pytest.approx(
            np.sqrt(1 - cos_half ** 2) / cos_half, rel=1e-9, abs=1e-12)


def test_rodrigues_half_turn_and_bad_mode():
    home = HOMES[1]
    half = rot.quaternion_multiply(home, [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(rot.RepresentationSingularityError, match='half turn'):
        rot.rodrigues_from_quaternion_floats(tuple(half), home)
    with pytest.raises(rot.RepresentationSingularityError, match='half turn'):
        rot.rodrigues_from_quaternion([home, half], home)
    out = rot.rodrigues_from_quaternion([home, half], home, errors='nan')
    assert np.all(out[0] == 0.0) and np.all(np.isnan(out[1]))
    with pytest.raises(ValueError, match="errors 'raise' or 'nan'"):
        rot.rodrigues_from_quaternion(home, home, errors='ignore')


def test_quaternion_from_rodrigues_inverts():
    rng = np.random.default_rng(2)
    for home in HOMES:
        x = rng.normal(scale=2.0, size=(50, 3))
        q = rot.quaternion_from_rodrigues(x, home)
        assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
        assert np.allclose(rot.rodrigues_from_quaternion(q, home), x,
                           rtol=1e-12, atol=1e-14)


def _hamilton(p, q):
    """Hamilton product ``p q`` of quaternions (x, y, z, w), written here."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return np.array([pw * qx + qw * px + py * qz - pz * qy,
                     pw * qy + qw * py + pz * qx - px * qz,
                     pw * qz + qw * pz + px * qy - py * qx,
                     pw * qw - px * qx - py * qy - pz * qz])


def _rodrigues_rows(rng, n):
    x = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-8, 3, (n, 1))
    x[:4] = [[0.0, 0.0, 0.0], [-0.0, 0.0, 1e-300], [1e8, 0.0, 0.0],
             [-1.0, 1.0, -1.0]]
    return x


@pytest.mark.parametrize('home', HOMES)
def test_quaternion_from_rodrigues_rows_agree_bit_for_bit(home):
    # certify turns one pose (_pose_dict) and many (_sample) into
    # quaternions with this one function: a row of a batch is the
    # single call, bit for bit, and both are home (x, 1) / |(x, 1)|
    # written here.
    rng = np.random.default_rng(14)
    x = _rodrigues_rows(rng, 500)
    batch = rot.quaternion_from_rodrigues(x, home)
    for xi, row in zip(x, batch):
        assert np.array_equal(
            _bits(rot.quaternion_from_rodrigues(xi, home)), _bits(row))
        rel = np.r_[xi, 1.0]
        assert np.allclose(row, _hamilton(home, rel / np.linalg.norm(rel)),
                           rtol=0, atol=1e-15)


def test_certify_poses_use_the_one_definition():
    # _pose_dict (witnesses, the bisection) and _sample (the sampled
    # smallest |det J_n|) turn (t, x) into a pose by
    # quaternion_from_rodrigues, bit for bit, and evaluate it as
    # Mechanism.evaluate / evaluate_batch do.
    rng = np.random.default_rng(16)
    mech = random_mechanism(rng, HOMES[2])
    x = _rodrigues_rows(rng, 40) * 1e-3
    v = np.c_[mech.home_position + rng.normal(scale=0.05, size=(40, 3)), x]
    q = rot.quaternion_from_rodrigues(x, mech.home_orientation)
    for vi, qi in zip(v, q):
        entry = _pose_dict(mech, vi)
        assert np.array_equal(_bits(entry['orientation']), _bits(qi))
        assert entry['rodrigues'] == vi[3:].tolist()
        e = mech.evaluate(vi[:3], qi)
        assert entry['det_normalized'] == e.det_normalized
        assert entry['certain'] == e.certain
    least, where = _sample(mech, v)
    det = np.abs(mech.evaluate_batch(v[:, :3], q)['det_normalized'])
    assert least == det.min() and np.array_equal(where, v[np.argmin(det)])


def test_single_pose_det_normalized_is_evaluates():
    # The per-pose chain as ros/markers.py calls it (pose_floats,
    # columns_floats, det_floats, det_normalized_floats with the rounding
    # model's L^3) is Mechanism.evaluate's det_normalized bit for bit, the
    # batch's to rounding, and the test's own det of the unit leg lines.
    rng = np.random.default_rng(15)
    for home in (None, HOMES[2]):
        mech = random_mechanism(rng, home)
        length = mech.characteristic_length
        legs = tuple(zip(map(tuple, mech.platform_points.tolist()),
                         map(tuple, mech.base_points.tolist())))
        home_q = tuple(map(float, mech.home_orientation))
        poses = []
        for _ in range(40):
            t, q = random_pose(rng)
            q = rot.quaternion_multiply(mech.home_orientation, q)
            poses.append((t, q * rng.uniform(0.5, 3.0)))     # not unit
        batch = mech.evaluate_batch([t for t, _ in poses],
                                    [q for _, q in poses])
        for k, (t, q) in enumerate(poses):
            unit, _, r = rot.pose_floats(q.tolist(), home_q)
            columns, lengths = columns_floats(tuple(t.tolist()), r, legs)
            one = det_normalized_floats(
                det_floats([c[:] for c in columns]), math.prod(lengths),
                mech.rounding_model.length_cubed)
            assert _bits(one) == _bits(mech.evaluate(t, q).det_normalized)
            assert one == pytest.approx(batch['det_normalized'][k],
                                        rel=1e-9)
            p = t + mech.platform_points @ _matrix(np.array(unit)).T
            u = p - mech.base_points
            d = np.linalg.norm(u, axis=1)[:, None]
            own = np.linalg.det(np.c_[u / d, np.cross(p - t, u) / (
                d * length)])
            assert one == pytest.approx(own, rel=1e-9, abs=1e-12)


def test_matrix_twins_agree_bit_for_bit():
    rng = np.random.default_rng(3)
    q = np.concatenate([_unit_quaternions(rng, 2000),
                        np.array(_edge_quaternions())])
    array = rot.matrix_from_quaternion(q)
    for i, qi in enumerate(q.tolist()):
        one = rot.matrix_from_quaternion_floats(qi)
        assert np.array_equal(_bits(one), _bits(array[i]))
        assert np.allclose(one, _matrix(qi), rtol=0, atol=1e-15)


def test_pose_floats_is_unit_rodrigues_and_matrix():
    rng = np.random.default_rng(4)
    for home in HOMES:
        for raw in rng.normal(size=(200, 4)) * rng.uniform(1e-3, 1e3):
            q, x, r = rot.pose_floats(raw, home)
            assert q == rot.unit_quaternion_floats(raw)
            assert x == rot.rodrigues_from_quaternion_floats(q, home)
            assert r == rot.matrix_from_quaternion_floats(q)
            assert np.allclose(q, raw / np.linalg.norm(raw), rtol=0,
                               atol=1e-15)


def _sum(terms, values):
    """Evaluate ``(op, (a, b))`` terms left to right, as ``sum_lines``."""
    total = None
    for op, (a, b) in terms:
        term = values.get(a, a) * values.get(b, b)
        total = term if total is None else (
            total + term if op == '+' else total - term)
    return total


def test_relative_quaternion_terms_are_the_rodrigues_twins():
    # the terms that evaluation's generated code writes out with the
    # home's literals are the product of rodrigues_from_quaternion_floats
    rng = np.random.default_rng(41)
    q = np.concatenate([_unit_quaternions(rng, 2000),
                        np.array(_edge_quaternions())])
    for home in HOMES:
        hx, hy, hz, hw = home
        for qi in q.tolist():
            values = dict(zip('xyzw', qi), hx=-hx, hy=-hy, hz=-hz, hw=hw)
            r = {name: _sum(terms, values)
                 for name, terms in rot.RELATIVE_QUATERNION_TERMS}
            rx, ry, rz, rw = r['rx'], r['ry'], r['rz'], r['rw']
            if rw < 0.0:
                rx, ry, rz, rw = -rx, -ry, -rz, -rw
            if not rw >= rot.REPRESENTATION_TOLERANCE:
                with pytest.raises(rot.RepresentationSingularityError):
                    rot.rodrigues_from_quaternion_floats(qi, home)
                continue
            want = rot.rodrigues_from_quaternion_floats(qi, home)
            assert np.array_equal(_bits((rx / rw, ry / rw, rz / rw)),
                                  _bits(want))


@pytest.mark.parametrize('bad,code', [
    ((0.0, 0.0, 0.0, 0.0), 'zero_quaternion'),
    ((0.0, math.nan, 0.0, 1.0), 'non_finite'),
    ((0.0, 0.0, 1.0), 'shape'),
    ((10 ** 400, 0, 0, 1), 'too_large'),
])
def test_unit_quaternion_floats_refuses(bad, code):
    with pytest.raises(rot.InvalidPoseError) as info:
        rot.unit_quaternion_floats(bad)
    assert info.value.code == code


def test_unit_quaternion_floats_of_a_huge_quaternion():
    q = rot.unit_quaternion_floats((1e300, 0.0, 1e300, 0.0))
    assert np.allclose(q, [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0])


# -- the normalized determinant ---------------------------------------------

def test_det_normalized_twins_agree_bit_for_bit():
    rng = np.random.default_rng(5)
    n = 5000
    det = rng.normal(size=n) * 10.0 ** rng.uniform(-30, 10, n)
    d = 10.0 ** rng.uniform(-4, 3, (n, 6))
    length = 10.0 ** rng.uniform(-3, 3, n)
    det[:3] = [0.0, -0.0, math.inf]
    d[3] = [1e-50] * 6                        # a tiny product
    d[4] = [1e50] * 6                         # a huge one
    array = np.array([det_normalized(a, b, c)
                      for a, b, c in zip(det, d, length)])
    one = [det_normalized_floats(a, math.prod(b), c ** 3)
           for a, b, c in zip(det.tolist(), d.tolist(), length.tolist())]
    assert np.array_equal(_bits(one), _bits(array))
    same_length = det_normalized(det, d, 0.25)       # broadcasting
    one = [det_normalized_floats(a, math.prod(b), 0.25 ** 3)
           for a, b in zip(det.tolist(), d.tolist())]
    assert np.array_equal(_bits(one), _bits(same_length))


def test_det_normalized_expression_is_the_floats_twin():
    # the expression evaluation's generated code writes out
    rng = np.random.default_rng(42)
    source = det_normalized_expression('det', 'prod', 'cubed')
    formula = eval(f'lambda det, prod, cubed: {source}')
    for _ in range(2000):
        det, prod, cubed = (float(v) for v in rng.normal(size=3)
                            * 10.0 ** rng.uniform(-30, 30, 3))
        assert np.array_equal(_bits(formula(det, prod, cubed)), _bits(
            det_normalized_floats(det, prod, cubed)))
    literal = det_normalized_expression('det', 'prod', repr(0.1 ** 3))
    assert eval(f'lambda det, prod: {literal}')(2.0, 3.0) == \
        det_normalized_floats(2.0, 3.0, 0.1 ** 3)


@pytest.mark.parametrize('seed', range(3))
def test_det_normalized_is_det_of_unit_leg_lines(seed):
    # det of the columns (u_i / d_i; v_i / (d_i L)), built here.
    rng = np.random.default_rng(seed)
    mech = random_mechanism(rng)
    length = mech.characteristic_length
    for _ in range(5):
        t, q = random_pose(rng)
        e = mech.evaluate(t, q)
        p = t + mech.platform_points @ _matrix(q / np.linalg.norm(q)).T
        u = p - mech.base_points
        d = np.linalg.norm(u, axis=1)
        cols = np.c_[u / d[:, None], np.cross(p - t, u) / (d[:, None] * length)]
        assert e.det_normalized == pytest.approx(np.linalg.det(cols.T),
                                                 rel=1e-9)
        assert e.det_normalized == det_normalized(e.det_j, e.lengths,
                                                  length)


def test_mechanism_uses_the_one_definition():
    rng = np.random.default_rng(6)
    mech = random_mechanism(rng)
    poses = [random_pose(rng) for _ in range(30)]
    t = np.array([p for p, _ in poses])
    q = np.array([q for _, q in poses])
    b = mech.evaluate_batch(t, q)
    length = mech.characteristic_length
    assert np.array_equal(_bits(b['det_normalized']), _bits(
        det_normalized(b['det_j'], b['leg_lengths'], length)))
    assert np.array_equal(_bits(b['distance']), _bits(
        poly.distance(b['polynomial'], b['gradient'], length)))
    assert np.array_equal(_bits(b['rodrigues']), _bits(
        rot.rodrigues_from_quaternion(rot.normalize_quaternions(q),
                                      mech.home_orientation)))
    for ti, qi in poses[:10]:
        e = mech.evaluate(ti, qi)
        assert e.distance == poly.distance_floats(
            e.polynomial, e.gradient.tolist(), length)
        assert e.x == rot.pose_floats(qi, mech._home)[1]


# -- the distance |N| / |grad N| ---------------------------------------------

def test_distance_twins_agree_bit_for_bit():
    rng = np.random.default_rng(7)
    n = 5000
    value = rng.normal(size=n) * 10.0 ** rng.uniform(-20, 5, n)
    grad = rng.normal(size=(n, 6)) * 10.0 ** rng.uniform(-20, 5, (n, 1))
    length = 10.0 ** rng.uniform(-3, 3, n)
    value[:4] = [0.0, 1.0, -0.0, 2.0]
    grad[:4] = 0.0                              # 0 on the locus, else inf
    grad[4, 2] = math.nan
    grad[5, 4] = math.inf
    value[6] = math.nan
    array = np.array([poly.distance(a, b, c)
                      for a, b, c in zip(value, grad, length)])
    one = [poly.distance_floats(a, b, c)
           for a, b, c in zip(value.tolist(), grad.tolist(), length.tolist())]
    assert np.array_equal(_bits(one), _bits(array))
    assert array[:4].tolist() == [0.0, math.inf, 0.0, math.inf]
    batched = poly.distance(value, grad, 0.3)
    one = [poly.distance_floats(a, b, 0.3)
           for a, b in zip(value.tolist(), grad.tolist())]
    assert np.array_equal(_bits(one), _bits(batched))


def test_distance_is_a_length():
    # |N| / sqrt(|dN/dt|^2 + |dN/dx|^2 / L^2), written here.
    rng = np.random.default_rng(8)
    value = rng.normal(size=100)
    grad = rng.normal(size=(100, 6))
    expected = np.abs(value) / np.sqrt(
        np.sum(grad[:, :3] ** 2, axis=1) + np.sum(grad[:, 3:] ** 2, axis=1)
        / 0.2 ** 2)
    assert np.allclose(poly.distance(value, grad, 0.2), expected,
                       rtol=CLOSE, atol=0)


# -- the monomials ------------------------------------------------------------

def test_cross_is_numpys_bit_for_bit():
    # the polynomial's construction writes a x b out (np.cross's axis
    # handling was half the time of building a mechanism): the same
    # rounded products and differences, signed zeros and subnormals too
    rng = np.random.default_rng(5)
    edge = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-300,
            1e300, -1e300, 1.0, -1.0, 1.0 + 2.0 ** -52, 3.0]
    pairs = [(rng.normal(size=3) * 10.0 ** rng.uniform(-200, 200, 3),
              rng.normal(size=3) * 10.0 ** rng.uniform(-200, 200, 3))
             for _ in range(2000)]
    pairs += [(np.array(a), np.array(b)) for a, b in zip(
        product(edge, repeat=3), product(edge[::-1], repeat=3))]
    with np.errstate(all='ignore'):
        for a, b in pairs:
            assert _bits(poly._cross(a, b)).tolist() == _bits(
                np.cross(a, b)).tolist(), (a, b)


def test_degrees_and_monomial_counts():
    assert (poly.POSITION_DEGREE, poly.ROTATION_DEGREE,
            poly.TOTAL_DEGREE) == (3, 6, 9)
    assert (poly.POSITION_MONOMIALS, poly.ROTATION_MONOMIALS,
            poly.POSITION_PARTIAL_MONOMIALS,
            poly.ROTATION_PARTIAL_MONOMIALS) == (20, 84, 10, 56)
    p = Mechanism.from_file().polynomial
    assert p._cx.shape == (20, 84 + 168) and p._ct.shape == (10, 252)
    for degree in range(8):
        e = poly.monomial_exponents(degree)
        assert len(e) == comb(degree + 3, 3) == poly.monomial_count(degree)
        sums = e.sum(axis=1)
        assert np.all(np.diff(sums) >= 0)                 # graded
        assert len({tuple(r) for r in e.tolist()}) == len(e)
        assert sums.max(initial=0) == degree


@pytest.mark.parametrize('degree', [poly.POSITION_DEGREE,
                                    poly.ROTATION_DEGREE])
def test_monomial_twins_agree(degree):
    # Different orders of the same products: at most d - 1 roundings each
    # for a monomial of degree d, so a relative 2 (d - 1) 2^-53 apart,
    # and the same bits up to degree 2.
    rng = np.random.default_rng(9)
    v = rng.normal(size=(3, 3000)) * 10.0 ** rng.uniform(-3, 3, (3, 3000))
    edges = [0.0, -0.0, 1.0, -1.0, 0.5, 2.0 ** 0.5, -3.0, 1e-3]
    extra = np.array(list(product(edges, repeat=3))).T
    v = np.concatenate([v, extra], axis=1)
    e = poly.monomial_exponents(degree)
    order = e.sum(axis=1)
    low = order <= 2
    array = poly.monomials(v, degree)
    for k, (a, b, c) in enumerate(v.T.tolist()):
        one = poly.monomials_floats(a, b, c, degree)
        assert np.array_equal(_bits(one[low]), _bits(array[low, k]))
        bound = 2 * np.maximum(order - 1, 0) * 2.0 ** -53 * (1 + 1e-9)
        assert np.all(np.abs(one - array[:, k]) <= bound * np.abs(one))
    # Against the powers written out here.
    w = v[:, :3000]
    expected = np.prod(w[None, :, :] ** e[:, :, None], axis=1)
    assert np.allclose(array[:, :3000], expected, rtol=CLOSE, atol=0)


def test_monomial_twins_at_overflow():
    # Both give inf (and the same signs) where a monomial overflows.
    with np.errstate(all='ignore'):
        big = poly.monomials(np.array([[1e60], [-1e60], [2.0]]), 6)[:, 0]
        one = poly.monomials_floats(1e60, -1e60, 2.0, 6)
    assert np.array_equal(np.isinf(big), np.isinf(one))
    assert np.array_equal(np.sign(big), np.sign(one))
    assert np.isinf(one).any()


def test_single_pose_monomials_unchanged():
    # The per-pose path's monomials: powers by squaring, then outer
    # products (the products the guard has always used), bit for bit.
    rng = np.random.default_rng(10)
    for t1, t2, t3, x1, x2, x3 in rng.normal(size=(300, 6)).tolist():
        tp = np.multiply.outer(np.multiply.outer(
            [1.0, t1, t1 * t1, t1 * t1 * t1],
            [1.0, t2, t2 * t2, t2 * t2 * t2]),
            [1.0, t3, t3 * t3, t3 * t3 * t3]).ravel()
        px = []
        for v in (x1, x2, x3):
            v2 = v * v
            v4 = v2 * v2
            px.append([1.0, v, v2, v2 * v, v4, v4 * v, v4 * v2])
        xp = np.multiply.outer(np.multiply.outer(px[0], px[1]),
                               px[2]).ravel()
        te = poly.monomial_exponents(3)
        xe = poly.monomial_exponents(6)
        assert np.array_equal(
            _bits(poly.monomials_floats(t1, t2, t3, 3)),
            _bits(tp[te[:, 0] * 16 + te[:, 1] * 4 + te[:, 2]]))
        assert np.array_equal(
            _bits(poly.monomials_floats(x1, x2, x3, 6)),
            _bits(xp[xe[:, 0] * 49 + xe[:, 1] * 7 + xe[:, 2]]))


@pytest.mark.parametrize('seed', range(3))
def test_polynomial_batched_and_single_paths_agree(seed):
    # The batched evaluation (monomials as rows, BLAS products) and the
    # single-pose one (the float twin of the monomials) sum in different
    # orders: they agree to a few units of the terms' magnitude.
    rng = np.random.default_rng(seed)
    mech = random_mechanism(rng)
    p = mech.polynomial
    t = rng.normal(scale=0.1, size=(50, 3)) + [0.0, 0.0, 0.4]
    x = rng.normal(scale=0.5, size=(50, 3))
    value, grad = p.value_and_gradient(t, x)
    mt, mx = p._batch_monomials(t, x)
    scale = np.abs(p.coefficients) @ np.abs(mx)
    for k in range(len(t)):
        tp, xp = p._single_monomials(t[k].tolist(), x[k].tolist())
        assert np.allclose(tp, mt[:, k], rtol=1e-15, atol=0)
        assert np.allclose(xp, mx[:, k], rtol=1e-15, atol=0)
        one, gt, gx = p._single(t[k].tolist(), x[k].tolist())
        bound = 1e-13 * float(np.abs(tp) @ scale[:, k])
        assert abs(one - value[k]) <= bound
        assert one == pytest.approx(p(t[k], x[k]), rel=1e-9)
        assert np.allclose(np.concatenate([gt, gx]), grad[k], rtol=1e-9,
                           atol=1e-12 * np.max(np.abs(grad[k])))


# -- terms and monomials: one meaning each ------------------------------------

def test_terms_are_coefficients_times_monomials():
    mech = Mechanism.from_file()
    t, x = [0.01, -0.02, 0.3], [0.05, -0.1, 0.2]
    terms = mech.polynomial.terms()
    total = sum(c * np.prod(np.power(np.r_[t, x], e)) for e, c in terms)
    assert total == pytest.approx(float(mech.polynomial(t, x)), rel=1e-9)
    assert mech.info()['polynomial_terms'] == len(
        mech.polynomial.terms(1e-12))
    assert mech.info()['degrees'] == {'position': 3, 'rodrigues': 6,
                                      'total': 9}
    e = mech.evaluate(t, [0.0, 0.0, 0.0, 1.0])
    # one meaning of "terms" (coefficient times monomial): a pose has
    # monomials, and the former aliases are gone
    assert not hasattr(e, 'terms') and not hasattr(rot, 'pose_terms')
    assert len(e.monomials[0]) == 20 and len(e.monomials[1]) == 84


# -- the public rounding model --------------------------------------------

def test_rounding_model_is_public_and_read_only():
    rng = np.random.default_rng(12)
    mech = random_mechanism(rng)
    model = mech.rounding_model
    assert isinstance(model, RoundingModel)
    assert model == (mech._error_base, mech._error_elimination,
                     mech._error_per_metre, mech._error_per_leg,
                     mech._error_scale, mech._length_cubed)
    assert model.length_cubed == mech.characteristic_length ** 3
    length = mech.characteristic_length
    assert model.error_base == pytest.approx(
        _POINT_ROUNDING * np.abs(mech.platform_points).sum() / length)
    with pytest.raises(AttributeError):
        mech.rounding_model = model
    with pytest.raises(AttributeError):
        model.error_base = 0.0


def test_rounding_model_reproduces_the_pose_bound():
    # The documented bound, recomputed from the public fields, is the one
    # evaluate() reports, bit for bit.
    rng = np.random.default_rng(13)
    mech = random_mechanism(rng)
    m = mech.rounding_model
    for _ in range(20):
        t, q = random_pose(rng)
        e = mech.evaluate(t, q)
        d = e.lengths
        reach = sum(abs(v) for v in e.t)
        rho = m.error_base + (m.error_elimination * max(d)
                              + m.error_per_metre * reach
                              + m.error_per_leg) / min(d)
        s = 1.0 + e.x[0] * e.x[0] + e.x[1] * e.x[1] + e.x[2] * e.x[2]
        s3 = s * s * s
        bound = (m.error_scale * math.prod(d) * math.expm1(2.02 * rho)
                 + 1.1e-15 * abs(e.det_j)) * s3
        assert bound == e.polynomial_error
        assert e.det_normalized == e.det_j / (math.prod(d) * m.length_cubed)


# -- forward kinematics as methods --------------------------------------------

def test_forward_methods_are_the_functions():
    mech = Mechanism.from_file()
    poses = [([0.01, 0.0, 0.31], [0.0, 0.0, 0.05, 1.0]),
             ([-0.02, 0.01, 0.29], [0.02, 0.0, -0.03, 1.0])]
    lengths = [mech.evaluate(t, q).lengths for t, q in poses]
    for ls in lengths:
        a = mech.forward(ls)
        b = forward_module.forward(mech, ls)
        assert a.converged and b.converged
        assert np.array_equal(a.position, b.position)
        assert np.array_equal(a.orientation, b.orientation)
        near = (poses[0][0], poses[0][1])
        a = mech.forward(ls, near, max_iterations=30)
        b = forward_module.forward(mech, ls, near, max_iterations=30)
        assert np.array_equal(a.position, b.position)
    a = mech.forward_batch(np.array(lengths))
    b = forward_module.forward_batch(mech, np.array(lengths))
    assert np.array_equal(a.converged, b.converged) and a.converged.all()
    assert np.array_equal(a.position, b.position)
    assert np.array_equal(a.orientation, b.orientation)
    assert np.allclose(a.position, [t for t, _ in poses], atol=1e-9)


def test_core_exports():
    import fpm_guard.core as core
    from fpm_guard.core.certify import CertifyResult
    assert core.CertifyResult is CertifyResult
    assert core.ForwardResult is forward_module.ForwardResult
    assert core.forward_batch is forward_module.forward_batch
    # ``forward`` and ``certify`` stay the modules (their functions'
    # names are the modules' names).
    assert core.forward is forward_module
    assert callable(core.certify.certify)


# -- docs/math.md stands on its own -------------------------------------------

def test_math_doc_cites_only_files_in_the_repository():
    text = (ROOT / 'docs' / 'math.md').read_text()
    cited = set(re.findall(r'[\w./-]+\.(?:md|py|txt|yaml)\b', text))
    assert cited, 'expected docs/math.md to name its files'
    for name in cited:
        assert (ROOT / name).exists() or (ROOT / 'docs' / name).exists(), \
            name
    assert 'shared/' not in text and 'seed/' not in text
    for eq in ('5', '6.4', '6.6', '6.8', '7', '8', '9', '10', '14', '16',
               '17', '20', '21'):
        number = re.escape(eq) + r'(?![\d.])'
        assert re.search(r'Eqs?\. \(?' + number, text) or \
            re.search(r'\(' + number + r'\)', text), \
            f'docs/math.md does not name Eq. ({eq})'


def test_math_doc_table_names_what_the_core_defines():
    # "Where each formula lives": every `module.name` is there
    import importlib
    text = (ROOT / 'docs' / 'math.md').read_text()
    table = text[text.index('## Where each formula lives'):]
    named = re.findall(r'`(\w+)\.(\w+)`', table)
    assert len(named) >= 15, named
    for module, name in named:
        if module == 'np':
            continue
        where = importlib.import_module(f'fpm_guard.core.{module}')
        assert hasattr(where, name), f'{module}.{name}'
