"""Forward kinematics: round trips, assembly modes, singularities, input.

Every answer is judged with formulas written here: the leg lengths of a
pose (inverse kinematics), the rotation of a quaternion and ``det J`` from
numpy's own determinant of the Jacobian built here from the definition.
"""

import dataclasses
import io
import json
from pathlib import Path

from fpm_guard.core import Mechanism
from fpm_guard.core.forward import check_lengths
from fpm_guard.core.forward import forward
from fpm_guard.core.forward import forward_batch
from fpm_guard.core.segment import SignCheck
from helpers import GEOMETRY_FILES
from helpers import quaternion_product
from helpers import random_mechanism
from helpers import random_pose
from helpers import random_quaternion
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GEOMETRIES = GEOMETRY_FILES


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
    """Leg lengths |t + R a_i - B_i|."""
    p = np.asarray(t) + mech.platform_points @ rot(q).T
    return np.linalg.norm(p - mech.base_points, axis=1)


def det_n(mech, t, q):
    """``det J / (prod d_i L^3)`` from numpy's determinant of J."""
    t = np.asarray(t, dtype=float)
    p = t + mech.platform_points @ rot(q).T
    u = p - mech.base_points
    v = np.cross(p - t, u)
    det = np.linalg.det(np.vstack([u.T, v.T]))
    return det / (np.prod(np.linalg.norm(u, axis=1))
                  * mech.characteristic_length ** 3)


def cond_n(mech, t, q):
    """Condition number of J_n, columns (u/d; (P - t) x u / (d L))."""
    t = np.asarray(t, dtype=float)
    p = t + mech.platform_points @ rot(q).T
    u = p - mech.base_points
    d = np.linalg.norm(u, axis=1)[:, None]
    v = np.cross(p - t, u) / mech.characteristic_length
    s = np.linalg.svd(np.vstack([(u / d).T, (v / d).T]), compute_uv=False)
    return s[0] / s[-1]


def rotation_gap(q1, q2):
    """Angle of the rotation between two quaternions, radians."""
    r = rot(q1).T @ rot(q2)
    # atan2 of the skew and symmetric parts: well conditioned near 0,
    # where arccos of the trace resolves only ~1e-8 rad
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return float(np.arctan2(np.linalg.norm(w) / 2, (np.trace(r) - 1) / 2))


def perturbed(rng, t, q, move=2e-3, turn=0.02):
    """Return a start near a pose: position and rotation moved a little."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = turn / 2
    dq = np.concatenate([axis * np.sin(half), [np.cos(half)]])
    x1, y1, z1, w1 = dq
    x2, y2, z2, w2 = q
    q2 = np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                   w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                   w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                   w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])
    return np.asarray(t) + rng.normal(size=3) * move / np.sqrt(3), q2


def assert_answer(mech, result, t, q, atol=1e-8):
    assert result.converged, result.reason
    assert np.allclose(result.position, t, atol=atol, rtol=0)
    assert rotation_gap(result.orientation, q) < atol / \
        mech.characteristic_length
    lengths = ik(mech, result.position, result.orientation)
    target = ik(mech, t, q)
    assert np.max(np.abs(lengths - target)) < 1e-9
    assert result.residual == pytest.approx(
        np.max(np.abs(lengths - target)), abs=1e-13)
    assert result.det_normalized == pytest.approx(
        det_n(mech, result.position, result.orientation), rel=1e-6)


# -- round trips ----------------------------------------------------------------

@pytest.mark.parametrize('path', GEOMETRIES, ids=lambda p: p.stem)
def test_round_trip_bundled(path):
    mech = Mechanism.from_file(path)
    rng = np.random.default_rng(1)
    done = 0
    for _ in range(40):
        t = mech.home_position + rng.uniform(-0.04, 0.04, 3)
        rel = random_quaternion(rng, 0.4)
        q = quaternion_product(mech.home_orientation, rel)
        start = perturbed(rng, t, q)
        if np.sign(det_n(mech, *start)) != np.sign(det_n(mech, t, q)) or \
                abs(det_n(mech, t, q)) < 1e-2:
            continue
        result = forward(mech, ik(mech, t, q), near=start)
        assert_answer(mech, result, t, q)
        assert 1 <= result.iterations <= 10
        done += 1
    assert done >= 20


@pytest.mark.parametrize('seed', range(6))
def test_round_trip_random_geometries(seed):
    rng = np.random.default_rng(100 + seed)
    mech = random_mechanism(rng)
    done = 0
    for _ in range(30):
        t, q = random_pose(rng, max_angle=0.6)
        t = t * [0.3, 0.3, 1.0]
        if abs(det_n(mech, t, q)) < 1e-2 or min(ik(mech, t, q)) < 0.05:
            continue
        start = perturbed(rng, t, q, move=1e-3, turn=0.01)
        if np.sign(det_n(mech, *start)) != np.sign(det_n(mech, t, q)):
            continue
        result = forward(mech, ik(mech, t, q), near=start)
        assert_answer(mech, result, t, q, atol=1e-7)
        done += 1
    assert done >= 10


def _singular_point(mech, a, b):
    """Find where det J = 0 between two poses of opposite sign (bisection).

    Linear in the position and in the quaternion (renormalized), judged by
    the test's own det J.
    """
    (ta, qa), (tb, qb) = a, b
    fa = det_n(mech, ta, qa)
    assert np.sign(fa) != np.sign(det_n(mech, tb, qb))
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        f = det_n(mech, ta + mid * (tb - ta), qa + mid * (qb - qa))
        if np.sign(f) == np.sign(fa):
            lo = mid
        else:
            hi = mid
    return lo


def _twist_path(mech):
    """Demo hexapod: a twist about z from home to beyond the Fichter pose."""
    t = np.array([0.0, 0.0, 0.30])
    qa = np.array([0.0, 0.0, 0.0, 1.0])
    h = np.radians(100.0) / 2
    qb = np.array([0.0, 0.0, np.sin(h), np.cos(h)])
    return t, qa, qb


def test_near_singular_round_trips_and_conditioning():
    mech = Mechanism.from_file(GEOMETRIES[0])
    t, qa, qb = _twist_path(mech)
    t = t + [0.01, -0.005, 0.0]
    s0 = _singular_point(mech, (t, qa), (t, qb))
    rng = np.random.default_rng(7)
    dets, conds = [], []
    for gap in (1e-1, 1e-2, 1e-3, 1e-4):
        s = s0 * (1 - gap)
        q = qa + s * (qb - qa)
        q = q / np.linalg.norm(q)
        start = perturbed(rng, t, q, move=1e-7, turn=1e-7)
        assert np.sign(det_n(mech, *start)) == np.sign(det_n(mech, t, q))
        result = forward(mech, ik(mech, t, q), near=start)
        assert_answer(mech, result, t, q, atol=1e-6)
        dets.append(abs(det_n(mech, t, q)))
        conds.append(result.condition)
        assert result.condition == pytest.approx(cond_n(mech, t, q),
                                                 rel=1e-6)
    assert all(a > b for a, b in zip(dets, dets[1:]))
    assert all(a < b for a, b in zip(conds, conds[1:]))
    assert conds[-1] > 100 * conds[0]


def plain_newton(mech, lengths, t, q, steps=50):
    """Undamped Newton with no branch check, written here (numpy solve)."""
    t = np.array(t, dtype=float)
    q = np.array(q, dtype=float)
    for _ in range(steps):
        r = mech.platform_points @ rot(q).T
        u = t + r - mech.base_points
        d = np.linalg.norm(u, axis=1)
        e = lengths - d
        if np.max(np.abs(e)) < 1e-12:
            return t, q
        unit = u / d[:, None]
        s = np.linalg.solve(np.hstack([unit, np.cross(r, unit)]), e)
        t = t + s[:3]
        q = quaternion_product(np.r_[s[3:] / 2, 1.0], q)
        q /= np.linalg.norm(q)
    return None


def test_never_another_branch_across_the_locus():
    mech = Mechanism.from_file(GEOMETRIES[0])
    t, qa, qb = _twist_path(mech)
    s0 = _singular_point(mech, (t, qa), (t, qb))
    for gap_a, gap_b in ((1e-3, 0.3), (1e-3, 1e-3), (1e-5, 1e-5),
                         (1e-7, 1e-7)):
        q_a = qa + s0 * (1 - gap_a) * (qb - qa)
        q_b = qa + s0 * (1 + gap_b) * (qb - qa)
        q_a, q_b = q_a / np.linalg.norm(q_a), q_b / np.linalg.norm(q_b)
        sign = np.sign(det_n(mech, t, q_a))
        assert sign != np.sign(det_n(mech, t, q_b))
        if gap_b == 0.3:
            # The lengths of a pose well across the locus, from a start on
            # this side very close to it: plain Newton jumps across.
            jump = plain_newton(mech, ik(mech, t, q_b), t, q_a)
            assert jump is not None
            assert np.sign(det_n(mech, *jump)) != sign
        result = forward(mech, ik(mech, t, q_b), near=(t, q_a))
        if result.converged:
            # Only the mirror solution on the start's side is acceptable.
            assert np.sign(det_n(mech, result.position,
                                 result.orientation)) == sign
            assert np.max(np.abs(ik(mech, result.position,
                                    result.orientation)
                                 - ik(mech, t, q_b))) < 1e-9
            assert np.linalg.norm(np.asarray(result.position) - t) + \
                rotation_gap(result.orientation, q_b) > 1e-12
        else:
            assert result.position is None and result.reason


def test_beyond_the_fold_reports_non_convergence():
    mech = Mechanism.from_file(GEOMETRIES[0])
    t, qa, qb = _twist_path(mech)
    s0 = _singular_point(mech, (t, qa), (t, qb))
    qs = qa + s0 * (qb - qa)
    qs /= np.linalg.norm(qs)
    q_a = qa + s0 * (1 - 1e-4) * (qb - qa)
    q_a /= np.linalg.norm(q_a)
    sign = np.sign(det_n(mech, t, q_a))
    # Left null vector of D^-1 J^T at the singular pose: moving the
    # lengths along it (one way) leaves the image of every nearby pose.
    p = t + mech.platform_points @ rot(qs).T
    u = p - mech.base_points
    d = np.linalg.norm(u, axis=1)
    rows = np.hstack([u, np.cross(p - t, u)]) / d[:, None]
    w = np.linalg.svd(rows.T)[2][-1]
    failures = 0
    for eps in (1e-4, -1e-4):
        target = ik(mech, t, qs) + eps * w
        result = forward(mech, target, near=(t, q_a))
        if result.converged:
            assert np.sign(det_n(mech, result.position,
                                 result.orientation)) == sign
            assert np.max(np.abs(ik(mech, result.position,
                                    result.orientation) - target)) < 1e-9
        else:
            failures += 1
            assert result.reason
    assert failures >= 1


# -- assembly modes --------------------------------------------------------------

def _planar_mechanism(rng):
    base = np.zeros((6, 3))
    plat = np.zeros((6, 3))
    ang = np.sort(rng.uniform(0, 2 * np.pi, 6))
    base[:, :2] = np.c_[np.cos(ang), np.sin(ang)] * rng.uniform(
        0.2, 0.35, (6, 1))
    ang = np.sort(rng.uniform(0, 2 * np.pi, 6))
    plat[:, :2] = np.c_[np.cos(ang), np.sin(ang)] * rng.uniform(
        0.1, 0.2, (6, 1))
    return Mechanism(base, plat, [0.0, 0.0, 0.3])


def _modes(mech, lengths, rng, starts=400):
    found = []
    for _ in range(starts):
        t = rng.uniform([-0.3, -0.3, -0.5], [0.3, 0.3, 0.5])
        q = random_quaternion(rng, 2.5)
        try:
            r = forward(mech, lengths, near=(t, q))
        except ValueError:
            continue                # a start at a half turn from home
        if not r.converged:
            continue
        if not any(np.linalg.norm(np.asarray(r.position) - f[0]) < 1e-6
                   and rotation_gap(r.orientation, f[1]) < 1e-6
                   for f in found):
            found.append((np.asarray(r.position), np.asarray(
                r.orientation)))
    return found


def test_many_assembly_modes_each_returned_from_nearby():
    rng = np.random.default_rng(5)
    mech = _planar_mechanism(rng)
    t = np.array([0.02, -0.01, 0.28])
    q = random_quaternion(rng, 0.3)
    lengths = ik(mech, t, q)
    modes = _modes(mech, lengths, rng)
    # Planar base and platform: every mode has its mirror image below the
    # base, so the modes come in pairs.
    assert len(modes) >= 6
    for mt, mq in modes:
        assert np.max(np.abs(ik(mech, mt, mq) - lengths)) < 1e-9
        start = perturbed(rng, mt, mq, move=1e-3, turn=0.01)
        if np.sign(det_n(mech, *start)) != np.sign(det_n(mech, mt, mq)):
            continue
        result = forward(mech, lengths, near=start)
        assert result.converged, result.reason
        assert np.allclose(result.position, mt, atol=1e-7)
        assert rotation_gap(result.orientation, mq) < 1e-6


# -- batches ----------------------------------------------------------------------

def _recording(mech, n=600):
    s = np.linspace(0.0, 1.0, n)
    t = np.stack([0.03 * np.sin(6 * s), 0.02 * np.cos(4 * s),
                  0.3 + 0.02 * np.sin(3 * s)], axis=1)
    ang = 0.3 * np.sin(5 * s)
    q = np.stack([0.1 * np.sin(ang / 2), 0 * s, np.sin(ang / 2),
                  np.cos(ang / 2)], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    lengths = np.array([ik(mech, a, b) for a, b in zip(t, q)])
    return t, q, lengths


@pytest.mark.parametrize('chunk', [1, 64, 512])
def test_batch_recording_matches_repeated_calls(chunk):
    mech = Mechanism.from_file(GEOMETRIES[2])
    t, q, lengths = _recording(mech)
    t = t + mech.home_position - [0.0, 0.0, 0.3]
    q = np.array([quaternion_product(mech.home_orientation, v) for v in q])
    lengths = np.array([ik(mech, a, b) for a, b in zip(t, q)])
    batch = forward_batch(mech, lengths, near=(t[0], q[0]), chunk=chunk)
    assert batch.converged.all(), set(batch.reason)
    assert np.allclose(batch.position, t, atol=1e-9)
    prev = (t[0], q[0])
    for i in range(0, 600, 37):
        prev = (batch.position[i - 1], batch.orientation[i - 1]) if i \
            else (t[0], q[0])
        single = forward(mech, lengths[i], near=prev)
        assert np.allclose(single.position, batch.position[i], atol=1e-12)
        assert rotation_gap(single.orientation, batch.orientation[i]) < \
            1e-10
        assert batch.det_normalized[i] == pytest.approx(
            det_n(mech, t[i], q[i]), rel=1e-6)
    d = batch.as_dict(5)
    assert d['converged'] and d['reason'] is None
    assert d['condition'] == pytest.approx(cond_n(mech, t[5], q[5]),
                                           rel=1e-6)


def test_batch_independent_starts_and_failures():
    mech = Mechanism.from_file(GEOMETRIES[0])
    rng = np.random.default_rng(3)
    n = 200
    t = mech.home_position + rng.uniform(-0.03, 0.03, (n, 3))
    q = np.array([random_quaternion(rng, 0.3) for _ in range(n)])
    lengths = np.array([ik(mech, a, b) for a, b in zip(t, q)])
    starts = np.array([perturbed(rng, a, b, 1e-3, 0.01)[0]
                       for a, b in zip(t, q)])
    batch = forward_batch(mech, lengths, near=(starts, q))
    assert batch.converged.all()
    assert np.allclose(batch.position, t, atol=1e-9)
    # Across the Fichter twist: the starts are on the other side.
    tt, qa, qb = _twist_path(mech)
    s0 = _singular_point(mech, (tt, qa), (tt, qb))
    q_b = qa + s0 * 1.001 * (qb - qa)
    q_b /= np.linalg.norm(q_b)
    q_a = qa + s0 * 0.999 * (qb - qa)
    q_a /= np.linalg.norm(q_a)
    across = forward_batch(mech, [ik(mech, tt, q_b)] * 3,
                           near=([tt] * 3, [q_a] * 3))
    for i in range(3):
        if across.converged[i]:
            assert np.sign(det_n(mech, across.position[i],
                                 across.orientation[i])) == np.sign(
                det_n(mech, tt, q_a))
        else:
            assert across.reason[i]
            assert np.all(np.isnan(across.position[i]))


def test_recording_across_the_locus_matches_repeated_calls(monkeypatch):
    """Poses that fail mid-recording: the batch is the sequential result.

    A twist towards the Fichter pose and on across it, then back: the
    answers beyond the locus fail (or are mirror solutions on the start's
    side), and every pose after a failure starts from the last converged
    answer.  Small blocks and chunks make the proofs of a block fail in its
    middle, so that the poses after it are solved again.
    """
    from fpm_guard.core import forward as module
    monkeypatch.setattr(module, 'BLOCK', 40)
    mech = Mechanism.from_file(GEOMETRIES[0])
    t, qa, qb = _twist_path(mech)
    s0 = _singular_point(mech, (t, qa), (t, qb))
    s = np.concatenate([np.linspace(s0 - 0.05, s0 + 0.03, 70),
                        np.linspace(s0 + 0.03, s0 - 0.05, 50)])
    q = qa + s[:, None] * (qb - qa)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    lengths = np.array([ik(mech, t, v) for v in q])
    start = (t, q[0])
    batch = forward_batch(mech, lengths, near=start, chunk=16)
    prev = start
    sign = np.sign(det_n(mech, *start))
    for i in range(len(s)):
        single = forward(mech, lengths[i], near=prev)
        assert batch.converged[i] == single.converged, i
        if single.converged:
            # two answers within the residual tolerance of the same
            # lengths differ by up to the condition number times it
            gap = 1e-12 + 4.0 * single.condition * module.TOLERANCE
            assert np.all(np.abs(batch.position[i] - single.position)
                          <= gap), i
            assert rotation_gap(batch.orientation[i],
                                single.orientation) <= gap, i
            assert np.sign(det_n(mech, single.position,
                                 single.orientation)) == sign
            prev = single
        else:
            assert batch.reason[i] and np.all(np.isnan(batch.position[i]))


def test_recording_after_an_unproved_answer(monkeypatch):
    """A pose whose proof fails mid-block: the next starts from the last.

    The proof of one answer is made to fail (the certificate wrapped
    here); the batch must report that pose as not converged and solve the
    poses after it again, from the last proved answer, as repeated
    :func:`forward` calls that skip that pose do.
    """
    from fpm_guard.core import forward as module
    monkeypatch.setattr(module, 'BLOCK', 40)
    mech = Mechanism.from_file(GEOMETRIES[0])
    t, q, lengths = _recording(mech, 200)
    unproved = (57, 58, 131)
    original = module._certify

    def certify(mech_, geo, ta, xa, na, ea, tb, xb, nb, eb):
        ok = original(mech_, geo, ta, xa, na, ea, tb, xb, nb, eb)
        for k in unproved:
            ok &= np.linalg.norm(tb - t[k], axis=1) > 1e-7
        return ok
    monkeypatch.setattr(module, '_certify', certify)
    batch = forward_batch(mech, lengths, near=(t[0], q[0]), chunk=16)
    prev = (t[0], q[0])
    for i in range(len(t)):
        if i in unproved:
            assert not batch.converged[i]
            assert 'not proved clear' in batch.reason[i]
            continue
        assert batch.converged[i], (i, batch.reason[i])
        single = forward(mech, lengths[i], near=prev)
        assert np.allclose(batch.position[i], single.position, atol=1e-12)
        assert batch.iterations[i] == single.iterations, i
        prev = single


# -- the eliminations -------------------------------------------------------------

def test_solve6_against_numpy():
    from fpm_guard.core.forward import solve6
    rng = np.random.default_rng(11)
    for _ in range(200):
        a = rng.normal(size=(6, 6))
        b = rng.normal(size=6)
        x, det = solve6(np.column_stack([a, b]).tolist())
        assert np.allclose(a @ np.array(x), b, atol=1e-9 * np.abs(a).sum())
        assert det == pytest.approx(np.linalg.det(a), rel=1e-9)
    # A zero pivot column (a zero column, and two equal rows after a
    # step): no solution, det 0.
    a = rng.normal(size=(6, 6))
    a[:, 2] = 0.0
    assert solve6(np.column_stack([a, np.ones(6)]).tolist()) == (None, 0.0)
    a = np.ones((6, 6))
    assert solve6(np.column_stack([a, np.ones(6)]).tolist()) == (None, 0.0)


def test_solve_batch_against_numpy_and_solve6():
    from fpm_guard.core.forward import solve6
    from fpm_guard.core.forward import solve_batch
    rng = np.random.default_rng(12)
    n = 300
    a = rng.normal(size=(n, 6, 6))
    # Scaled rows and columns (pivoting matters), and singular systems.
    a *= np.exp(rng.normal(scale=2.0, size=(n, 6, 1)))
    a[:3, :, 4] = 0.0
    a[3:6] = 1.0
    b = rng.normal(size=(n, 6))
    packed = np.empty((6, 7, n))
    packed[:, :6] = a.transpose(1, 2, 0)
    packed[:, 6] = b.T
    x, det = solve_batch(packed)
    assert np.all(det[:6] == 0.0)
    good = slice(6, None)
    scale = np.abs(a[good]).sum(axis=2)
    assert np.all(np.abs(np.einsum('nij,nj->ni', a[good], x[good])
                         - b[good]) <= 1e-9 * scale * (
        1.0 + np.abs(x[good]).max(axis=1, keepdims=True)))
    assert np.allclose(det[good] / np.linalg.det(a[good]), 1.0, atol=1e-9)
    for i in range(6, n, 29):
        xs, ds = solve6(np.column_stack([a[i], b[i]]).tolist())
        assert np.allclose(xs, x[i], rtol=1e-12, atol=1e-12 * max(
            1.0, np.abs(x[i]).max()))
        assert ds == pytest.approx(det[i], rel=1e-12)


def test_tracking_with_the_kept_factorization_is_newton():
    """``near=result`` reuses the result's factorization (chord steps).

    Chained along a recording, along the twist towards the Fichter
    singularity and on a creeping platform, the answers equal those from
    ``near=(position, orientation)`` (Newton steps only) to the condition
    number times the tolerance, within one iteration, with the same
    failures.  (The spy on ``geo.chord`` sends ``forward`` through
    ``_iterate``; the fused loop's bits are ``_iterate``'s, tested
    below.)
    """
    from fpm_guard.core import forward as module
    mech = Mechanism.from_file(GEOMETRIES[0])
    t, q, lengths = _recording(mech, 300)
    tt, qa, qb = _twist_path(mech)
    s0 = _singular_point(mech, (tt, qa), (tt, qb))
    s = np.linspace(s0 - 0.05, s0 + 0.02, 120)
    qs = qa + s[:, None] * (qb - qa)
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    twist = np.array([ik(mech, tt, v) for v in qs])
    geo = module._geometry(mech)
    chord = geo.chord
    calls = []

    def counted(*args):
        calls.append(args[4])
        return chord(*args)
    geo.chord = counted
    slow = t[:1] + np.linspace(0.0, 1e-5, 40)[:, None]   # 0.25 um steps
    creep = np.array([ik(mech, v, q[0]) for v in slow])
    try:
        for legs, start in ((lengths, (t[0], q[0])), (twist, (tt, qs[0])),
                            (creep, (slow[0], q[0]))):
            kept = plain = forward(mech, legs[0], near=start)
            reused = 0
            del calls[:]
            for row in legs[1:]:
                a = forward(mech, row, near=kept)
                b = forward(mech, row,
                            near=(plain.position, plain.orientation))
                assert a.converged == b.converged, (a.reason, b.reason)
                if not a.converged:
                    break
                assert a.factors is not None
                reused += a.factors is kept.factors
                # two answers within the residual tolerance differ by up
                # to the condition number times it
                gap = 1e-12 + 4.0 * a.condition * module.TOLERANCE
                assert np.all(np.abs(np.subtract(a.position, b.position))
                              <= gap)
                assert rotation_gap(a.orientation, b.orientation) <= gap
                assert abs(a.iterations - b.iterations) <= 1
                kept, plain = a, b
            assert len(calls) > 20          # chord steps were taken
        assert reused > 30          # a creeping platform keeps one matrix
    finally:
        geo.chord = chord


def test_newton_step_against_the_definition():
    """One Newton step of the plain-float path, against numpy's solve."""
    from fpm_guard.core.forward import _geometry
    rng = np.random.default_rng(13)
    for path in GEOMETRIES:
        mech = Mechanism.from_file(path)
        step, chord = _geometry(mech).step, _geometry(mech).chord
        for _ in range(20):
            t = mech.home_position + rng.normal(scale=0.02, size=3)
            q = random_quaternion(rng, 0.5)
            q = np.asarray(q) / np.linalg.norm(q)
            target = ik(mech, t, q) + rng.normal(scale=1e-3, size=6)
            p = np.asarray(t) + mech.platform_points @ rot(q).T
            u = p - mech.base_points
            d = np.linalg.norm(u, axis=1)
            n = u / d[:, None]
            m = np.hstack([n, np.cross(p - t, n)])
            e = target - d
            pose = tuple(map(float, t)), tuple(q.tolist())
            norm, worst, s, det, factors = step(*pose, target.tolist(), -1.0)
            assert worst == pytest.approx(np.max(np.abs(e)), rel=1e-9)
            assert norm == pytest.approx(e @ e, rel=1e-9)
            assert np.allclose(s, np.linalg.solve(m, e), rtol=1e-7,
                               atol=1e-12)
            assert det == pytest.approx(np.linalg.det(m), rel=1e-7)
            # Within tol: not solved.
            assert step(*pose, target.tolist(), 1.0)[2:] == (None, None,
                                                             None)
            # The chord step with this pose's own factorization is the
            # Newton step, bit for bit; with a neighbour's (1e-5 m, 1e-5
            # rad away) it solves the neighbour's matrix against this
            # pose's residual.
            assert chord(*pose, target.tolist(), -1.0, factors) == (
                norm, worst, s, det)
            t2 = np.asarray(t) + 1e-5
            q2 = np.asarray(q) + 5e-6 * np.array([1.0, -1.0, 0.5, 0.0])
            q2 /= np.linalg.norm(q2)
            other = step(tuple(t2.tolist()), tuple(q2.tolist()),
                         target.tolist(), -1.0)[4]
            p2 = t2 + mech.platform_points @ rot(q2).T
            u2 = p2 - mech.base_points
            n2 = u2 / np.linalg.norm(u2, axis=1)[:, None]
            m2 = np.hstack([n2, np.cross(p2 - t2, n2)])
            n_, w_, s2, d2 = chord(*pose, target.tolist(), -1.0, other)
            assert (n_, w_) == (norm, worst)
            assert np.allclose(s2, np.linalg.solve(m2, e), rtol=1e-7,
                               atol=1e-12)
            assert d2 == pytest.approx(np.linalg.det(m2), rel=1e-7)
            assert chord(*pose, target.tolist(), 1.0, other)[2:] == (None,
                                                                     None)


def _same(a, b):
    """Two ForwardResults equal field by field, the bits of every float."""
    def ev(e):
        return None if e is None else (e.t, e.q, e.x, e.polynomial, e.det_j,
                                       e.det_normalized, e.lengths,
                                       e.polynomial_error, e.certain)
    fa = (a.position, a.orientation, a.converged, a.iterations,
          repr(a.residual), repr(a.det_normalized), a.reason, a.last,
          a.factors, ev(a.evaluation))
    fb = (b.position, b.orientation, b.converged, b.iterations,
          repr(b.residual), repr(b.det_normalized), b.reason, b.last,
          b.factors, ev(b.evaluation))
    return fa == fb


def _tracking_cases(rng):
    """Yield ``(mech, lengths, near, options)``: tracking steps of all kinds.

    Random walks of 1e-6 to 1e-2 (m, about 10x that in rad) on the three
    bundled geometries and two random ones, with a few iteration limits
    and tolerances, and jumps from each walk's last answer (capped and
    halved steps, other assembly modes); the demo's twist towards, about
    (to 1e-7 of the twist) and across the Fichter locus; lengths beyond
    the fold; chord steps handed a factorization of the other branch
    (wrong signs of det); proofs refused after chord steps (solved again
    with Newton steps only).  Each ``send`` of the previous result gets
    the next case.
    """
    mechs = [Mechanism.from_file(p) for p in GEOMETRIES] + [
        random_mechanism(np.random.default_rng(s)) for s in (1, 2)]
    for mech in mechs:
        for scale in (1e-6, 1e-5, 1e-4, 1e-3, 1e-2):
            t = np.array(mech.home_position, dtype=float)
            q = np.array(mech.home_orientation, dtype=float)
            kept = forward(mech, ik(mech, t, q), near=(t, q))
            for _ in range(80):
                t = t + rng.normal(scale=scale, size=3)
                q = quaternion_product(random_quaternion(rng, 10 * scale), q)
                lengths = ik(mech, t, q)
                options = {}
                if rng.uniform() < 0.1:
                    options = {'max_iterations': int(rng.integers(0, 3))}
                elif rng.uniform() < 0.1:
                    options = {'tolerance': float(10 ** rng.uniform(-17, -8))}
                r = yield mech, lengths, kept, options
                if r.converged:
                    kept = r
        for _ in range(8):
            # jumps: capped steps, halvings, other assembly modes
            t, q = random_pose(rng, 0.8)
            t = t - [0.0, 0.0, 0.4] + mech.home_position
            yield mech, ik(mech, t, quaternion_product(
                mech.home_orientation, q)), kept, {}
    mech = mechs[0]
    tt, qa, qb = _twist_path(mech)
    s0 = _singular_point(mech, (tt, qa), (tt, qb))
    s = np.concatenate([np.linspace(s0 - 0.05, s0 - 1e-4, 20),
                        s0 + rng.normal(scale=1e-3, size=30),
                        s0 + rng.normal(scale=1e-7, size=30),
                        np.linspace(s0 + 0.05, s0 - 0.05, 20)])
    qs = qa + s[:, None] * (qb - qa)
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    kept = forward(mech, ik(mech, tt, qs[0]), near=(tt, qs[0]))
    for v in qs[1:]:
        r = yield mech, ik(mech, tt + rng.normal(scale=1e-4, size=3), v), \
            kept, {}
        if r.converged:
            kept = r
    q_s = qa + s0 * (qb - qa)
    q_s /= np.linalg.norm(q_s)
    p = tt + mech.platform_points @ rot(q_s).T
    u = p - mech.base_points
    rows = np.hstack([u, np.cross(p - tt, u)]) / np.linalg.norm(
        u, axis=1)[:, None]
    w = np.linalg.svd(rows.T)[2][-1]
    near = forward(mech, ik(mech, tt, qs[19]), near=(tt, qs[19]))
    for eps in (1e-4, 1e-6, 0.0, -1e-6, -1e-4):
        yield mech, ik(mech, tt, q_s) + eps * w, near, {}
    q_b = qa + s0 * 1.01 * (qb - qa)
    q_b /= np.linalg.norm(q_b)
    across = forward(mech, ik(mech, tt, q_b), near=(tt, q_b))
    assert np.sign(det_n(mech, tt, q_b)) != np.sign(det_n(mech, *near.last))
    for _ in range(20):
        # chord steps with the other branch's matrix, labelled as ours
        fake = dataclasses.replace(near, factors=(
            across.factors[0], near.evaluation.t, near.evaluation.q))
        v = qs[19] + rng.normal(scale=1e-3, size=4)
        yield mech, ik(mech, tt, v / np.linalg.norm(v)), fake, {}
    # Proofs that fail after chord steps: solved again by Newton steps
    # only (a segment refused for half of the answers, by their bits).
    flaky = Mechanism.from_file(GEOMETRIES[0])
    check_step = flaky.check_step

    def refuse_some(start, end, *args, **kw):
        if hash(end.t) % 2:
            return SignCheck('touch', 0, [], [0.5])
        return check_step(start, end, *args, **kw)
    flaky.check_step = refuse_some
    t, q = np.array(tt), qs[0]
    kept = forward(flaky, ik(flaky, t, q), near=(t, q))
    for _ in range(40):
        t = t + rng.normal(scale=1e-4, size=3)
        q = quaternion_product(random_quaternion(rng, 1e-3), q)
        r = yield flaky, ik(flaky, t, q), kept, {}
        if r.converged:
            kept = r


def test_fused_tracking_loop_is_the_reference_bit_for_bit():
    """``geo.track`` (the fused loop) gives :func:`_reference`'s results.

    Every field of every result the same bits (answers, iterations,
    residuals, reasons, the kept factorization, the evaluation), on 2,200
    tracking steps of all kinds, 160 failures included; most of them taken
    by the fused loop to the end (it hands the rest back).
    """
    from fpm_guard.core import forward as module
    rng = np.random.default_rng(29)
    cases = _tracking_cases(rng)
    fused = handed = failed = 0
    result = None
    while True:
        try:
            mech, lengths, near, options = cases.send(result)
        except StopIteration:
            break
        geo = module._geometry(mech)
        tol = options.get('tolerance', geo.tolerance)
        limit = options.get('max_iterations', module.MAX_ITERATIONS)
        start = near.evaluation
        target = module._check(geo, lengths, None)
        # each from the same cache of box bounds (the proofs' certificate)
        geo.certificate._box = None
        ref = module._reference(mech, geo, target, start, tol, limit,
                                near.factors)
        geo.certificate._box = None
        result = forward(mech, lengths, near=near, **options)
        assert _same(result, ref), (result, ref)
        out = geo.fused()(start, target, tol, near.factors,
                          start.polynomial > 0.0, 0.01 * tol * geo.shortest,
                          limit, mech._fused_evaluate, mech)
        fused += out is not None
        handed += out is None
        failed += not result.converged
    assert fused > 1800 and handed > 150 and failed > 100, (
        fused, handed, failed)


def test_start_lengths_are_the_kernels_bits():
    """``evaluate``'s leg lengths are those of the kernels at its pose.

    The fused loop's first chord step takes ``start.lengths`` for the
    legs the chord kernel would compute at ``(start.t, start.q)``: with
    the target equal to them, the kernels' residual is exactly zero.
    """
    from fpm_guard.core import forward as module
    rng = np.random.default_rng(31)
    mechs = [Mechanism.from_file(p) for p in GEOMETRIES] + [
        random_mechanism(np.random.default_rng(s)) for s in range(3)]
    for mech in mechs:
        geo = module._geometry(mech)
        for _ in range(300):
            t = mech.home_position + rng.normal(scale=0.05, size=3)
            q = quaternion_product(mech.home_orientation,
                                   random_quaternion(rng, 1.0))
            e = mech.evaluate(t, q * rng.uniform(0.5, 2.0))
            legs = list(e.lengths)
            assert geo.chord(e.t, e.q, legs, 1.0, None)[:2] == (0.0, 0.0)
            assert geo.step(e.t, e.q, legs, 1.0)[:2] == (0.0, 0.0)


# -- input ------------------------------------------------------------------------

@pytest.fixture(scope='module')
def demo():
    return Mechanism.from_file(GEOMETRIES[0])


@pytest.mark.parametrize('lengths, match', [
    ([0.3] * 5, 'expected 6 leg lengths, got 5'),
    ([0.3] * 7, 'expected 6 leg lengths, got 7'),
    ([0.3] * 5 + [float('nan')], 'leg 6 is nan'),
    ([0.3] * 5 + [float('inf')], 'leg 6 is inf'),
    ([0.0] + [0.3] * 5, 'leg 1 is 0 m: expected a positive'),
    ([-0.3] + [0.3] * 5, 'leg 1 is -0.3 m: expected a positive'),
    (['a'] * 6, 'expected 6 numbers'),
    (None, 'expected 6 numbers'),
    ([0.3] * 5 + [10 ** 400], 'too large'),
])
def test_bad_lengths(demo, lengths, match):
    with pytest.raises(ValueError, match=match):
        forward(demo, lengths)


def test_unreachable_pairs(demo):
    b = np.linalg.norm(demo.base_points[0] - demo.base_points[1])
    c = np.linalg.norm(demo.platform_points[0] - demo.platform_points[1])
    # Legs 1 and 2 differ by more than b + c: no closed chain.
    lengths = [0.3 + b + c + 1e-6, 0.3, 0.3, 0.3, 0.3, 0.3]
    with pytest.raises(ValueError, match='legs 1 and 2 differ by'):
        forward(demo, lengths)
    # Just within: accepted by the check (a pose may or may not exist).
    check_lengths(demo, [0.3 + b + c - 1e-6] + [0.3] * 5)
    # Legs too short to bridge |b - c| (base and platform joints far apart).
    i, j = 0, 3
    b = np.linalg.norm(demo.base_points[i] - demo.base_points[j])
    c = np.linalg.norm(demo.platform_points[i] - demo.platform_points[j])
    gap = abs(b - c)
    lengths = [0.3] * 6
    lengths[i] = lengths[j] = gap / 2 - 1e-6
    with pytest.raises(ValueError, match='legs 1 and 4 sum to'):
        check_lengths(demo, lengths)


def test_reach_quick_test_agrees_with_every_pair(demo):
    # check_lengths passes most lengths by a quick test on the extremes;
    # it must accept exactly what the test's own pair inequalities accept
    # (slack aside: cases within 1e-9 of a bound are skipped).
    base, plat = demo.base_points, demo.platform_points
    pairs = [(i, j, np.linalg.norm(base[i] - base[j]),
              np.linalg.norm(plat[i] - plat[j]))
             for i in range(6) for j in range(i + 1, 6)]
    rng = np.random.default_rng(5)
    seen = {True: 0, False: 0}
    for _ in range(3000):
        lengths = rng.uniform(0.02, 0.6, 6)
        margin = min(min(b + c - abs(lengths[i] - lengths[j]),
                         lengths[i] + lengths[j] - abs(b - c))
                     for i, j, b, c in pairs)
        if abs(margin) < 1e-9:
            continue
        try:
            check_lengths(demo, lengths)
            ok = True
        except ValueError as e:
            assert 'no pose reaches' in str(e)
            ok = False
        assert ok == (margin > 0), (lengths, margin)
        seen[ok] += 1
    assert seen[True] > 100 and seen[False] > 100, seen


def test_strokes_and_options(demo):
    lengths = ik(demo, [0.0, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0])
    assert forward(demo, lengths, limits=(0.2, 0.5)).converged
    with pytest.raises(ValueError, match=r'leg 1 is .* outside its stroke'):
        forward(demo, lengths, limits=(lengths[0] + 0.01, 0.5))
    with pytest.raises(ValueError, match='limits'):
        forward(demo, lengths, limits=(0.5, 0.2))
    with pytest.raises(ValueError, match='tolerance'):
        forward(demo, lengths, tolerance=-1.0)
    with pytest.raises(ValueError, match='near'):
        forward(demo, lengths, near=5.0)
    with pytest.raises(ValueError, match='orientation'):
        forward(demo, lengths, near=([0, 0, 0.3], [0, 0, 0, 0]))
    with pytest.raises(ValueError, match=r'row 2: lengths: leg 3 is nan'):
        forward_batch(demo, [lengths, lengths, [0.3, 0.3, np.nan, 0.3, 0.3,
                                                0.3]])
    with pytest.raises(ValueError, match=r'shape \(n, 6\)'):
        forward_batch(demo, [0.3] * 6)


def test_non_convergence_within_the_bound(demo):
    t, q = [0.03, 0.02, 0.33], [0.05, 0.02, 0.1, 1.0]
    result = forward(demo, ik(demo, t, q), max_iterations=1)
    assert not result.converged
    assert result.position is None
    assert 'no convergence in 1 iterations' in result.reason
    d = result.as_dict()
    assert d['converged'] is False and d['position'] is None
    json.dumps(d)


def test_tracking_with_the_previous_result(demo):
    rng = np.random.default_rng(11)
    t = np.array([0.0, 0.0, 0.3])
    q = np.array([0.0, 0.0, 0.0, 1.0])
    prev = forward(demo, ik(demo, t, q))
    for _ in range(50):
        t = t + rng.normal(scale=1e-4, size=3)
        q = quaternion_product(random_quaternion(rng, 1e-3), q)
        r = forward(demo, ik(demo, t, q), near=prev)
        assert_answer(demo, r, t, q)
        prev = r


# -- command line ----------------------------------------------------------------

def _cli(argv):
    from fpm_guard.cli import main
    out = io.StringIO()
    return main(argv, out=out), out.getvalue()


def test_cli_fk_single(capsys):
    mech = Mechanism.from_file(GEOMETRIES[0])
    t, q = [0.01, -0.02, 0.31], [0.02, 0.0, 0.05, 1.0]
    lengths = ik(mech, t, q)
    rc, text = _cli(['fk', '--json', '--lengths',
                     *map(repr, lengths.tolist())])
    assert rc == 0
    data = json.loads(text)
    assert data['converged'] is True
    assert np.allclose(data['position'], t, atol=1e-9)
    assert rotation_gap(data['orientation'], q) < 1e-8
    rc, text = _cli(['fk', '--lengths', *map(repr, lengths.tolist())])
    assert rc == 0 and 'converged' in text and 'det_normalized' in text
    # From a start across the Fichter twist, or too few iterations: 1.
    rc, text = _cli(['fk', '--json', '--lengths',
                     *map(repr, lengths.tolist()), '--near', '0', '0', '0.3',
                     '0', '0', '0.7071', '0.7071'])
    assert rc in (0, 1)
    if rc == 1:
        assert json.loads(text)['converged'] is False
    rc, _ = _cli(['fk', '--lengths', '0.3', '0.3'])
    assert rc == 2
    assert 'lengths' in capsys.readouterr().err


def test_cli_fk_file(tmp_path, capsys):
    mech = Mechanism.from_file(GEOMETRIES[0])
    t, q, lengths = _recording(mech, 50)
    csv = tmp_path / 'legs.csv'
    csv.write_text('\n'.join(','.join(repr(v) for v in row.tolist())
                             for row in lengths) + '\n')
    rc, text = _cli(['fk', '--json', '--lengths-file', str(csv),
                     '--near', *map(repr, t[0].tolist()),
                     *map(repr, q[0].tolist())])
    assert rc == 0
    lines = [json.loads(v) for v in text.splitlines()]
    assert len(lines) == 50
    assert np.allclose([v['position'] for v in lines], t, atol=1e-9)
    jsonl = tmp_path / 'legs.jsonl'
    jsonl.write_text('\n'.join(json.dumps(row.tolist()) for row in lengths)
                     + '\n')
    rc, text = _cli(['fk', '--json', '--lengths-file', str(jsonl),
                     '--near', *map(repr, t[0].tolist()),
                     *map(repr, q[0].tolist())])
    assert rc == 0 and len(text.splitlines()) == 50
    bad = tmp_path / 'bad.csv'
    bad.write_text('0.3,0.3,0.3,0.3,0.3,0.3\n0.3,0.3,x,0.3,0.3,0.3\n')
    rc, text = _cli(['fk', '--lengths-file', str(bad)])
    assert rc == 2
    err = capsys.readouterr().err
    assert f'{bad}:2' in err and 'Traceback' not in err
