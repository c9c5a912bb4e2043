"""Attacks on ``certify`` and ``workspace`` (issue 11), judged by our own det J.

The judge is written here from MATH.md, independently of the core and of
test/test_certify.py: the relative rotation from the Rodrigues formula
(Eq. 20), composed with the home rotation as a matrix; the Jacobian rows
``[u_i / d_i, (R a_i) x u_i / (d_i L)]`` (unit leg lines, moments about
the platform origin over the characteristic length); numpy's
determinant.  The core is used once, at one generic pose, to check that
the judge's normalization and sign agree with it, and never to judge.

A certified region is sampled densely (random, a grid, all corners, the
face centres, the centre): ``det J_n`` keeps the reported sign and never
falls below the certified bound.  A singular answer's witness must lie in
the region and be singular by the judge.  Hostile regions: slabs and
faces on the Fichter locus, poses of the locus constructed by bisection
and put on a region's corner or face, point regions, a leg of zero length,
huge rotation ranges, far from home, the 6-4 geometry, the irregular one,
random geometries, and a geometry in millimetres.
"""

import functools
from pathlib import Path

from fpm_guard.core import Mechanism
from fpm_guard.core.certify import certify
from fpm_guard.core.certify import workspace
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / 'config' / 'geometry' / 'demo_hexapod.yaml'
SIX_FOUR = ROOT / 'config' / 'geometry' / 'hexapod_6_4.yaml'
IRREGULAR = ROOT / 'test' / 'data' / 'irregular_hexapod.yaml'


@functools.lru_cache(maxsize=None)
def mechanism(path):
    """Return the mechanism of a geometry file, loaded once (~0.1 s each).

    Nothing here changes a mechanism: the tests share one per file.
    """
    return Mechanism.from_file(path)


# -- the judge --------------------------------------------------------------
def _skew(v):
    """Cross-product matrices of vectors (n, 3) -> (n, 3, 3)."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1),
                     np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], -2)


def rodrigues_matrix(x):
    """Eq. (20): ``R = [2 (x x^T + [x]_x) + (1 - x.x) I] / (1 + x.x)``."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    xx = np.sum(x * x, axis=1)[:, None, None]
    outer = x[:, :, None] * x[:, None, :]
    return (2.0 * (outer + _skew(x)) + (1.0 - xx) * np.eye(3)) / (1.0 + xx)


def quaternion_matrix(q):
    """Rotation of a unit quaternion (x, y, z, w), via Rodrigues' axis form."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    q = q / np.linalg.norm(q, axis=1)[:, None]
    v, w = q[:, :3], q[:, 3]
    s = _skew(v)
    return np.eye(3) + 2.0 * w[:, None, None] * s + 2.0 * s @ s


def home_matrix(mech):
    """Return the home rotation matrix (the judge's own)."""
    return quaternion_matrix(mech.home_orientation)[0]


def det_n(mech, t, rotations):
    """``det J_n`` at positions (n, 3) and rotation matrices (n, 3, 3)."""
    t = np.atleast_2d(np.asarray(t, dtype=float))
    ra = np.einsum('npq,iq->nip', rotations, mech.platform_points)
    u = t[:, None, :] + ra - mech.base_points
    d = np.sqrt(np.sum(u * u, axis=2))[:, :, None]
    moment = np.cross(ra, u)
    rows = np.concatenate(
        [u / d, moment / (d * mech.characteristic_length)], axis=2)
    return np.linalg.det(rows)


def det_tx(mech, v):
    """``det J_n`` at poses ``(t, x)`` (n, 6), ``x`` Rodrigues from home."""
    v = np.atleast_2d(np.asarray(v, dtype=float))
    r = home_matrix(mech) @ rodrigues_matrix(v[:, 3:])
    return det_n(mech, v[:, :3], r)


def det_pose(mech, pose):
    """``det J_n`` of a reported pose dict (position, quaternion)."""
    return float(det_n(mech, [pose['position']],
                       quaternion_matrix(pose['orientation']))[0])


def _hamilton(p, q):
    """Hamilton product of two quaternions (x, y, z, w)."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return np.array([pw * qx + qw * px + py * qz - pz * qy,
                     pw * qy + qw * py + pz * qx - px * qz,
                     pw * qz + qw * pz + px * qy - py * qx,
                     pw * qw - px * qx - py * qy - pz * qz])


def rodrigues_of(mech, pose):
    """Rodrigues parameters from home of a reported pose (own arithmetic)."""
    h = np.asarray(mech.home_orientation, float)
    q = np.asarray(pose['orientation'], float)
    rel = _hamilton([-h[0], -h[1], -h[2], h[3]], q / np.linalg.norm(q))
    return rel[:3] / rel[3]


def region_bounds(lo, hi, deg):
    """Return the region's corners in ``(t, x)``."""
    r = np.tan(np.radians(deg) / 2.0)
    return (np.concatenate([np.asarray(lo, float), [-r] * 3]),
            np.concatenate([np.asarray(hi, float), [r] * 3]))


def samples(lo, hi, deg, n=3000, seed=0):
    """Poses ``(t, x)`` of the region: random, grid, corners, faces."""
    low, high = region_bounds(lo, hi, deg)
    rng = np.random.default_rng(seed)
    parts = [rng.uniform(low, high, size=(n, 6))]
    axes = [np.linspace(a, b, 3) for a, b in zip(low, high)]
    parts.append(np.stack(np.meshgrid(*axes, indexing='ij'),
                          -1).reshape(-1, 6))
    centre = 0.5 * (low + high)
    for k in range(6):
        for end in (low[k], high[k]):
            face = rng.uniform(low, high, size=(50, 6))
            face[:, k] = end
            parts.append(face)
            c = centre.copy()
            c[k] = end
            parts.append(c[None])
    return np.concatenate(parts)


def in_region(mech, pose, lo, hi, deg, slack=1e-9):
    """Tell whether a reported pose lies in the region (own arithmetic)."""
    t = np.asarray(pose['position'], float)
    x = rodrigues_of(mech, pose)
    r = np.tan(np.radians(deg) / 2.0)
    # Positions exactly (the core clips them to the box).
    return bool(np.all(t >= np.asarray(lo, float))
                and np.all(t <= np.asarray(hi, float))
                and np.all(np.abs(x) <= r * (1 + 1e-7) + slack))


def judge(mech, result, lo, hi, deg, n=3000):
    """Check any answer of certify against the judge; return sampled dets."""
    dets = det_tx(mech, samples(lo, hi, deg, n))
    if result.result == 'certified':
        assert result.sign in (1, -1)
        assert np.all(np.sign(dets) == result.sign), 'sign change sampled'
        bound = result.min_abs_det_normalized_bound
        assert 0.0 < bound <= np.min(np.abs(dets)), \
            (bound, float(np.min(np.abs(dets))))
    elif result.result == 'singular':
        assert result.witness is not None or result.witness_pair is not None
        if result.witness is not None:
            assert in_region(mech, result.witness, lo, hi, deg)
            w = result.witness
            if 'reason' not in w:       # a zero leg is singular as well
                assert abs(det_pose(mech, w)) <= 1e-8, det_pose(mech, w)
        if result.witness_pair is not None:
            plus, minus = result.witness_pair
            assert in_region(mech, plus, lo, hi, deg)
            assert in_region(mech, minus, lo, hi, deg)
            assert det_pose(mech, plus) > 0 > det_pose(mech, minus)
    else:
        assert result.result == 'undecided'
    return dets


def locus_point(mech, a, b, iterations=80):
    """Bisect ``det J_n`` between poses ``a``, ``b`` of opposite signs."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    da = det_tx(mech, a)[0]
    assert da * det_tx(mech, b)[0] < 0
    for _ in range(iterations):
        m = 0.5 * (a + b)
        dm = det_tx(mech, m)[0]
        if dm == 0.0:
            return m
        if np.sign(dm) == np.sign(da):
            a, da = m, dm
        else:
            b = m
    return 0.5 * (a + b)


def random_mechanism(rng, scale=1.0):
    """Build a random 6-6 hexapod (angles, radii, heights jittered)."""
    base_r = rng.uniform(0.2, 0.3)
    plat_r = rng.uniform(0.1, 0.18)
    ang_b = np.radians(np.repeat([0.0, 120.0, 240.0], 2)
                       + np.tile([-1, 1], 3) * rng.uniform(5, 20)
                       + rng.uniform(-4, 4, 6))
    ang_p = np.radians(np.repeat([60.0, 180.0, 300.0], 2)
                       + np.tile([1, -1], 3) * rng.uniform(5, 20)
                       + rng.uniform(-4, 4, 6) - 60.0)
    ang_p = np.roll(ang_p, -1) if rng.uniform() < 0.5 else ang_p
    base = np.stack([base_r * np.cos(ang_b), base_r * np.sin(ang_b),
                     rng.uniform(-0.01, 0.01, 6)], 1)
    plat = np.stack([plat_r * np.cos(ang_p), plat_r * np.sin(ang_p),
                     rng.uniform(-0.01, 0.01, 6)], 1)
    return Mechanism(base * scale, plat * scale,
                     home_position=[0.0, 0.0, 0.3 * scale],
                     characteristic_length=plat_r * scale)


# -- the judge's own checks -------------------------------------------------
def test_judge_agrees_with_the_core_at_one_generic_pose():
    mech = mechanism(IRREGULAR)
    t = mech.home_position + np.array([0.011, -0.007, 0.013])
    x = np.array([0.03, -0.05, 0.08])
    rel = np.concatenate([x, [1.0]]) / np.sqrt(1.0 + x @ x)
    q = _hamilton(mech.home_orientation, rel)
    own = det_tx(mech, np.concatenate([t, x]))[0]
    assert own == pytest.approx(mech.evaluate(t, q).det_normalized,
                                rel=1e-9)
    assert own == pytest.approx(det_pose(
        mech, {'position': t, 'orientation': q}), rel=1e-12)
    back = rodrigues_of(mech, {'position': t, 'orientation': q})
    assert back == pytest.approx(x, abs=1e-12)


def test_judge_sees_the_fichter_twist_and_a_sign_change():
    mech = mechanism(DEMO)
    assert abs(det_tx(mech, [0, 0, 0.3, 0, 0, 1.0])[0]) < 1e-12
    a, b = det_tx(mech, [[0, 0, 0.3, 0, 0, 0.9], [0, 0, 0.3, 0, 0, 1.1]])
    assert a * b < 0
    # A planted fault: judge() refuses a "certified" with a too-high bound.
    lo, hi = mech.home_position - 0.02, mech.home_position + 0.02
    good = certify(mech, lo, hi, 5.0, refine=0)
    judge(mech, good, lo, hi, 5.0, n=500)
    good.min_abs_det_normalized_bound = 1e3
    with pytest.raises(AssertionError):
        judge(mech, good, lo, hi, 5.0, n=500)


# -- the Fichter locus --------------------------------------------------------
@pytest.mark.parametrize('deg', [90.0, 90.0000001, 120.0, 179.0, 179.999])
@pytest.mark.parametrize('slab', [(0.0, 0.0), (0.0, 1e-9), (-0.02, 0.02)])
def test_regions_holding_the_fichter_twist_are_never_certified(deg, slab):
    mech = mechanism(DEMO)
    lo = [-1e-3, 1e-3 * 0, 0.3 + slab[0]]
    hi = [1e-3, 1e-3 * 0, 0.3 + slab[1]]
    result = certify(mech, lo, hi, deg, max_boxes=3000, refine=0)
    assert not result.certified
    judge(mech, result, lo, hi, deg, n=500)


@pytest.mark.parametrize('deg', [89.0, 89.99, 89.9999])
def test_rotation_just_short_of_the_twist(deg):
    mech = mechanism(DEMO)
    lo, hi = [0.0, 0.0, 0.3], [0.0, 0.0, 0.3]
    result = certify(mech, lo, hi, deg, max_boxes=4000, refine=50)
    judge(mech, result, lo, hi, deg, n=4000)


# -- constructed locus poses on a corner or a face ------------------------------
def _constructed(mech, rng, spread):
    """Find a locus pose by the judge's bisection between random poses."""
    home = np.concatenate([mech.home_position, [0.0, 0.0, 0.0]])
    while True:
        v = home + rng.uniform(-1, 1, (400, 6)) * spread
        d = det_tx(mech, v)
        i, j = int(np.argmax(d)), int(np.argmin(d))
        if d[i] > 0 > d[j]:
            return locus_point(mech, v[i], v[j])


@pytest.mark.parametrize('path', [DEMO, SIX_FOUR, IRREGULAR])
def test_constructed_locus_poses_on_a_face_or_corner(path):
    mech = mechanism(path)
    rng = np.random.default_rng(7)
    spread = np.array([0.15, 0.15, 0.1, 0.7, 0.7, 0.7])
    for _ in range(3):
        p = _constructed(mech, rng, spread)
        assert abs(det_tx(mech, p)[0]) < 1e-10
        t, x = p[:3], p[3:]
        # Rodrigues cube whose face holds x: DEG = 2 atan(max |x_k|).
        deg = float(np.degrees(2.0 * np.arctan(np.max(np.abs(x)))))
        for lo, hi in [(t, t), (t, t + 0.01), (t - 0.01, t),
                       (t - [0.01, 0, 0], t + [0, 0.005, 0.0])]:
            result = certify(mech, lo, hi, deg, max_boxes=2000, refine=0)
            assert not result.certified, (p.tolist(), deg)
            judge(mech, result, lo, hi, deg, n=300)


def test_a_position_of_the_locus_at_home_orientation_in_a_point_region():
    mech = mechanism(DEMO)
    # At home orientation, along z: the locus of the cubic (z = 0 is the
    # planar case (a): every leg horizontal).
    for z in (0.0,):
        t = [0.0, 0.0, z]
        for deg in (1e-6, 1.0):
            result = certify(mech, t, t, deg, max_boxes=2000, refine=0)
            assert not result.certified
            judge(mech, result, t, t, deg, n=200)
    # A locus point of the cubic at home orientation, off the axis.
    a = np.array([0.25, 0.1, 0.05, 0, 0, 0])
    b = np.array([-0.05, -0.2, 0.6, 0, 0, 0])
    if det_tx(mech, a)[0] * det_tx(mech, b)[0] < 0:
        p = locus_point(mech, a, b)
        for lo, hi in [(p[:3], p[:3]), (p[:3], p[:3] + 1e-6)]:
            result = certify(mech, lo, hi, 1e-6, max_boxes=2000, refine=0)
            assert not result.certified
            judge(mech, result, lo, hi, 1e-6, n=200)


def test_a_region_holding_a_leg_of_zero_length_is_not_certified():
    mech = mechanism(DEMO)
    t = mech.base_points[0] - mech.platform_points[0] + [0, 0, 0.01]
    lo, hi = t - [0.01, 0.01, 0.02], t + [0.01, 0.01, 0.0]
    result = certify(mech, lo, hi, 2.0, max_boxes=3000, refine=0)
    assert not result.certified
    judge(mech, result, lo, hi, 2.0, n=300)


# -- certified regions, sampled ------------------------------------------------
@pytest.mark.parametrize('path', [DEMO, SIX_FOUR, IRREGULAR])
def test_hostile_regions_of_the_bundled_geometries(path):
    mech = mechanism(path)
    h = mech.home_position
    regions = [
        (h, h, 1e-9),                                    # a point, tiny
        (h - [0.1, 0, 0], h + [0.1, 0, 0], 3.0),         # a line
        (h - [0.05, 0.05, 0], h + [0.05, 0.05, 0], 12.0),   # a plane
        (h - 1e-7, h + 1e-7, 1e-4),                      # tiny
        (h + [0.15, 0.1, 0.2], h + [0.2, 0.12, 0.25], 4.0),  # far from home
        (h - [0.2, 0.2, 0.1], h + [0.2, 0.2, 0.1], 2.0),  # wide
        (h, h, 60.0), (h, h, 85.0), (h - 0.01, h + 0.01, 40.0),
    ]
    certified = 0
    for lo, hi, deg in regions:
        result = certify(mech, lo, hi, deg, max_boxes=3000, refine=100)
        judge(mech, result, lo, hi, deg, n=1500)
        certified += result.certified
    assert certified >= 3


def test_random_geometries_and_regions():
    rng = np.random.default_rng(11)
    certified = singular = 0
    for _ in range(4):
        mech = random_mechanism(rng)
        for _ in range(3):
            centre = mech.home_position + rng.uniform(-0.05, 0.05, 3)
            half = rng.uniform(0.0, 0.08, 3) * (rng.uniform(size=3) < 0.8)
            deg = float(rng.choice([0.5, 5.0, 15.0, 30.0, 60.0]))
            lo, hi = centre - half, centre + half
            result = certify(mech, lo, hi, deg, max_boxes=1500,
                             refine=int(rng.choice([0, 300])))
            judge(mech, result, lo, hi, deg, n=600)
            certified += result.certified
            singular += result.result == 'singular'
    assert certified >= 2 and singular >= 1


def test_refinement_with_a_large_budget_stays_below_the_sampled_minimum():
    mech = mechanism(IRREGULAR)
    lo, hi = mech.home_position - 0.06, mech.home_position + 0.06
    result = certify(mech, lo, hi, 20.0, refine=1500)
    dets = judge(mech, result, lo, hi, 20.0, n=6000)
    assert result.certified
    # The minimum sits at a corner: search near each corner too.
    low, high = region_bounds(lo, hi, 20.0)
    rng = np.random.default_rng(3)
    corners = np.stack(np.meshgrid(*zip(low, high), indexing='ij'),
                       -1).reshape(-1, 6)
    near = corners[:, None] + rng.uniform(-1, 1, (64, 40, 6)) * \
        (high - low) * 0.02
    near = np.clip(near.reshape(-1, 6), low, high)
    least = min(float(np.min(np.abs(dets))),
                float(np.min(np.abs(det_tx(mech, near)))))
    assert result.min_abs_det_normalized_bound <= least


def test_millimetre_geometry_gives_the_same_answers():
    text = DEMO.read_text().replace('units: m', 'units: mm')
    lines = []
    for line in text.splitlines():
        if line.lstrip().startswith('- [') or 'position:' in line or \
                'characteristic_length' in line:
            def scaled(token):
                try:
                    return repr(float(token) * 1000.0)
                except ValueError:
                    return token
            import re
            line = re.sub(r'-?\d+\.\d+', lambda m: scaled(m.group()), line)
        lines.append(line)
    import yaml
    data = yaml.safe_load('\n'.join(lines))
    data.pop('limits', None)
    mm = Mechanism.from_dict(data)
    m = mechanism(DEMO)
    assert mm.base_points == pytest.approx(m.base_points, abs=1e-12)
    assert mm.characteristic_length == pytest.approx(0.15)
    h = m.home_position
    for lo, hi, deg in [(h - 0.03, h + 0.03, 10.0),
                        (h - [0, 0, 0.02], h + [0, 0, 0.02], 91.0)]:
        a = certify(m, lo, hi, deg, max_boxes=2000, refine=0)
        b = certify(mm, lo, hi, deg, max_boxes=2000, refine=0)
        assert a.result == b.result
        judge(mm, b, lo, hi, deg, n=800)
        if a.certified:
            assert a.sign == b.sign
            assert b.min_abs_det_normalized_bound == pytest.approx(
                a.min_abs_det_normalized_bound, rel=1e-6)


# -- workspace ------------------------------------------------------------------
@pytest.mark.parametrize('path, deg', [(DEMO, 10.0), (SIX_FOUR, 20.0),
                                       (IRREGULAR, 5.0), (DEMO, 89.0)])
def test_workspace_cube_is_singularity_free_by_the_judge(path, deg):
    mech = mechanism(path)
    result = workspace(mech, deg, tolerance=1e-2, refine=50)
    a = result.half_width
    c = np.asarray(result.center)
    if a > 0:
        cert = result.certificate
        assert cert.certified
        judge(mech, cert, c - a, c + a, deg, n=4000)
    if result.limit is not None:
        b = result.limit_half_width
        assert b > a or a == b == 0.0
        judge(mech, result.limit, c - b, c + b, deg, n=300)


def test_workspace_off_home_centre():
    mech = mechanism(DEMO)
    c = np.array([0.08, -0.05, 0.35])
    result = workspace(mech, 15.0, center=c, tolerance=1e-2, refine=0)
    a = result.half_width
    if a > 0:
        judge(mech, result.certificate, c - a, c + a, 15.0, n=4000)
    if result.limit is not None:
        b = result.limit_half_width
        judge(mech, result.limit, c - b, c + b, 15.0, n=300)


# -- equivalences and exact arithmetic ------------------------------------------
@pytest.mark.parametrize('q', [[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]])
def test_a_home_orientation_that_maps_the_cube_to_itself(q):
    # Platform points pre-rotated by a home rotation that permutes the
    # Rodrigues cube (180 deg about x; 120 deg about the diagonal): the
    # same physical region, so the same answers.
    demo = mechanism(DEMO)
    turned = Mechanism(demo.base_points,
                       demo.platform_points @ quaternion_matrix(q)[0],
                       home_position=demo.home_position, home_orientation=q,
                       characteristic_length=demo.characteristic_length)
    h = demo.home_position
    for lo, hi, deg in [(h - 0.03, h + 0.03, 10.0), (h, h, 90.0),
                        (h - [0.1, 0.1, 0], h + [0.1, 0.1, 0.1], 30.0)]:
        a = certify(demo, lo, hi, deg, max_boxes=2000, refine=20)
        b = certify(turned, lo, hi, deg, max_boxes=2000, refine=20)
        assert a.result == b.result
        judge(turned, b, lo, hi, deg, n=800)
        if a.certified:
            assert a.sign == b.sign
            assert b.min_abs_det_normalized_bound == pytest.approx(
                a.min_abs_det_normalized_bound, rel=1e-9)


def _exact_det_n(mech, v):
    """``det J_n`` with ``det J`` in exact rationals (Eq. 20, x rational)."""
    from fractions import Fraction
    t = [Fraction(float(c)) for c in v[:3]]
    x = [Fraction(float(c)) for c in v[3:]]
    xx = sum(c * c for c in x)
    sk = [[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]]
    rel = [[(2 * (x[i] * x[j] + sk[i][j]) + (1 - xx) * (i == j)) / (1 + xx)
            for j in range(3)] for i in range(3)]
    home = [[Fraction(float(c)) for c in row] for row in home_matrix(mech)]
    r = [[sum(home[i][k] * rel[k][j] for k in range(3)) for j in range(3)]
         for i in range(3)]
    rows, lengths = [], []
    for a, b in zip(mech.platform_points, mech.base_points):
        ra = [sum(r[i][k] * Fraction(float(a[k])) for k in range(3))
              for i in range(3)]
        u = [t[i] + ra[i] - Fraction(float(b[i])) for i in range(3)]
        rows.append(u + [ra[1] * u[2] - ra[2] * u[1],
                         ra[2] * u[0] - ra[0] * u[2],
                         ra[0] * u[1] - ra[1] * u[0]])
        lengths.append(float(sum(c * c for c in u)) ** 0.5)
    det = Fraction(1)
    for c in range(6):
        p = next((k for k in range(c, 6) if rows[k][c] != 0), None)
        if p is None:
            return 0.0
        if p != c:
            rows[c], rows[p] = rows[p], rows[c]
            det = -det
        det *= rows[c][c]
        for k in range(c + 1, 6):
            f = rows[k][c] / rows[c][c]
            rows[k] = [rows[k][j] - f * rows[c][j] for j in range(6)]
    return float(det) / float(np.prod(lengths)) / \
        mech.characteristic_length ** 3


def test_far_from_home_at_the_position_range_exact_judge():
    # Near the mechanism's position range (|det J_n| ~ 1e-17): the judge's
    # float det is checked against exact rationals at corners and inside.
    mech = mechanism(DEMO)
    far = 0.9 * mech.position_limit
    lo, hi = [0.0, 0.0, far], [0.0, 0.0, 1.05 * far]
    result = certify(mech, lo, hi, 5.0, max_boxes=2000, refine=50)
    judge(mech, result, lo, hi, 5.0, n=1000)
    low, high = region_bounds(lo, hi, 5.0)
    rng = np.random.default_rng(5)
    pts = np.concatenate([rng.uniform(low, high, (3, 6)),
                          np.stack([low, high])])
    exact = np.array([_exact_det_n(mech, p) for p in pts])
    assert det_tx(mech, pts) == pytest.approx(exact, rel=1e-6)
    if result.certified:
        assert np.all(np.sign(exact) == result.sign)
        assert result.min_abs_det_normalized_bound <= np.min(np.abs(exact))


def test_point_regions_next_to_the_locus_exact_judge():
    # Random geometries (the bundled ones have no sign change of the cubic
    # near home at home orientation).  Locus points of the cubic at home
    # orientation (the judge's bisection
    # along a segment of positions), then point regions at 1e-3 .. 1e-13
    # on either side: a certified one has the exact sign and a bound under
    # the exact |det J_n|; a witness is singular by exact arithmetic.
    rng = np.random.default_rng(3)
    kinds = set()
    for mech in [random_mechanism(rng) for _ in range(3)]:
        h = mech.home_position
        found = 0
        for _ in range(300):
            if found == 2:
                break
            a = np.concatenate([h + rng.uniform(-0.3, 0.3, 3), [0, 0, 0]])
            b = np.concatenate([h + rng.uniform(-0.3, 0.3, 3), [0, 0, 0]])
            if det_tx(mech, a)[0] * det_tx(mech, b)[0] >= 0:
                continue
            found += 1
            p = locus_point(mech, a, b)
            n = (b - a)[:3] / np.linalg.norm((b - a)[:3])
            for delta in (1e-3, 1e-7, 1e-9, 1e-11, 1e-13):
                t = p[:3] + delta * n * (-1) ** found
                result = certify(mech, t, t, 1e-9, max_boxes=200, refine=0)
                kinds.add(result.result)
                if result.certified:
                    exact = _exact_det_n(mech, np.concatenate([t, [0] * 3]))
                    assert np.sign(exact) == result.sign
                    assert result.min_abs_det_normalized_bound <= abs(exact)
                elif result.witness is not None:
                    w = result.witness
                    assert abs(_exact_det_n(mech, np.concatenate(
                        [w['position'], rodrigues_of(mech, w)]))) <= 1e-8
                    assert in_region(mech, w, t, t, 1e-9)
    assert kinds == {'certified', 'singular'}


def test_workspace_near_the_position_range_does_not_raise():
    mech = mechanism(DEMO)
    # A valid centre (inside the position range), found by a search for a
    # centre where |c_k| + 3 (room / 3) rounds past the range.
    c = np.array([81334.86503982986, 107164.40622646728, 27686.02102958267])
    assert np.sum(np.abs(c)) < mech.position_limit
    result = workspace(mech, 1.0, center=c, tolerance=0.5, refine=0,
                       max_half_width=1e12)
    a = result.half_width
    assert a > 0
    judge(mech, result.certificate, c - a, c + a, 1.0, n=300)
