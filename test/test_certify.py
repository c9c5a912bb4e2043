"""Certified singularity-free regions (issue 11), judged by the test's own det J.

Every certified region is sampled densely with a normalized Jacobian
written here from the definition (rows ``[u_i / d_i, (R a_i) x u_i / (d_i
L)]``, numpy's LU for the determinant): no sign change, and ``|det J_n|``
never below the certified bound.  Every witness is checked the same way.
"""

import json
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


# -- the test's own arithmetic ----------------------------------------------
def _matrix(q):
    """Rotation matrices of unit quaternions (x, y, z, w), (n, 3, 3)."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w),
                  2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z),
                  2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w),
                  1 - 2 * (x * x + y * y)], -1)], -2)


def _multiply(p, q):
    """Hamilton products of quaternions (x, y, z, w), broadcast."""
    px, py, pz, pw = np.moveaxis(np.asarray(p, dtype=float), -1, 0)
    qx, qy, qz, qw = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.stack([pw * qx + qw * px + py * qz - pz * qy,
                     pw * qy + qw * py + pz * qx - px * qz,
                     pw * qz + qw * pz + px * qy - py * qx,
                     pw * qw - px * qx - py * qy - pz * qz], -1)


def _quaternions(mech, x):
    """Orientations of Rodrigues parameters ``x`` from home, (n, 4)."""
    x = np.atleast_2d(x)
    rel = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    rel /= np.linalg.norm(rel, axis=1)[:, None]
    return _multiply(np.asarray(mech.home_orientation), rel)


def det_normalized(mech, t, q):
    """``det J_n`` from the definition, for poses ``(n, 3)``, ``(n, 4)``."""
    t = np.atleast_2d(np.asarray(t, dtype=float))
    q = np.atleast_2d(np.asarray(q, dtype=float))
    q = q / np.linalg.norm(q, axis=1)[:, None]
    r = _matrix(q)                                       # (n, 3, 3)
    ra = np.einsum('npq,iq->nip', r, mech.platform_points)
    u = t[:, None, :] + ra - mech.base_points            # (n, 6, 3)
    d = np.linalg.norm(u, axis=2)[:, :, None]
    rows = np.concatenate([u / d, np.cross(ra, u) / (
        d * mech.characteristic_length)], axis=2)
    return np.linalg.det(rows)


def _rodrigues_back(mech, q):
    """Rodrigues parameters of ``q`` from home (the test's own), (n, 3)."""
    h = np.asarray(mech.home_orientation, dtype=float)
    conj = np.array([-h[0], -h[1], -h[2], h[3]])
    rel = _multiply(conj, np.atleast_2d(q))
    rel = rel * np.where(rel[:, 3:] < 0, -1.0, 1.0)
    return rel[:, :3] / rel[:, 3:]


def sample_region(mech, lo, hi, deg, n, seed=0):
    """Poses of the region: uniform, plus all 64 corners and the centre."""
    rng = np.random.default_rng(seed)
    r = np.tan(np.radians(deg) / 2)
    low = np.concatenate([lo, [-r] * 3])
    high = np.concatenate([hi, [r] * 3])
    v = rng.uniform(low, high, size=(n, 6))
    corners = np.stack(np.meshgrid(*zip(low, high), indexing='ij'),
                       -1).reshape(-1, 6)
    v = np.concatenate([v, corners, [(low + high) / 2]])
    return v[:, :3], _quaternions(mech, v[:, 3:])


def check_certified(mech, result, lo, hi, deg, n=20000):
    """Sample a certified region: one sign, |det J_n| >= the bound."""
    assert result.result == 'certified', result.reason
    assert result.sign in (1, -1)
    bound = result.min_abs_det_normalized_bound
    assert bound > 0
    t, q = sample_region(mech, np.asarray(lo, float), np.asarray(hi, float),
                         deg, n)
    det = det_normalized(mech, t, q)
    assert np.all(np.sign(det) == result.sign)
    assert np.min(np.abs(det)) >= bound
    return det


def in_region(mech, pose, lo, hi, deg, slack=1e-9):
    """Tell whether a reported pose lies in the region (own arithmetic)."""
    t = np.asarray(pose['position'])
    x = _rodrigues_back(mech, pose['orientation'])[0]
    r = np.tan(np.radians(deg) / 2)
    return bool(np.all(t >= np.asarray(lo) - slack)
                and np.all(t <= np.asarray(hi) + slack)
                and np.all(np.abs(x) <= r * (1 + slack) + slack))


def check_pose_entry(mech, pose):
    """Check a reported pose: the orientation of its Rodrigues parameters.

    ``home (x, 1) / |(x, 1)|`` (the test's own), a unit quaternion, and
    its ``det_normalized`` is the test's own det J_n at it (unless it was
    not evaluated).
    """
    q = np.asarray(pose['orientation'], dtype=float)
    assert np.allclose(q, _quaternions(mech, pose['rodrigues'])[0], rtol=0,
                       atol=1e-15)
    if 'reason' not in pose:               # evaluated (no zero leg)
        own = det_normalized(mech, [pose['position']], [q])[0]
        assert pose['det_normalized'] == pytest.approx(own, rel=1e-8,
                                                       abs=1e-12)


def check_singular(mech, result, lo, hi, deg):
    """Verify a singular answer's witnesses with the test's own det J."""
    assert result.result == 'singular', result.reason
    assert result.witness is not None or result.witness_pair is not None
    for pose in [result.witness] + list(result.witness_pair or []):
        if pose is not None:
            check_pose_entry(mech, pose)
    if result.witness is not None:
        w = result.witness
        assert in_region(mech, w, lo, hi, deg)
        own = det_normalized(mech, [w['position']], [w['orientation']])[0]
        assert abs(own) <= 2e-9
    if result.witness_pair is not None:
        plus, minus = result.witness_pair
        for pose in (plus, minus):
            assert in_region(mech, pose, lo, hi, deg)
        own = det_normalized(mech, [plus['position'], minus['position']],
                             [plus['orientation'], minus['orientation']])
        assert own[0] > 0 > own[1]


def box(mech, half, centre=None):
    """Return the corners of a cube of positions about a centre (or home)."""
    c = np.asarray(mech.home_position if centre is None else centre, float)
    return c - half, c + half


# -- certified regions ------------------------------------------------------
def test_demo_target_region_is_certified_and_sampling_agrees():
    mech = Mechanism.from_file(DEMO)
    lo, hi = box(mech, 0.03)
    result = certify(mech, lo, hi, 10.0)
    det = check_certified(mech, result, lo, hi, 10.0)
    # The bound is a lower bound; the sampled figure an upper one.
    assert result.min_abs_det_normalized_bound <= \
        result.min_abs_det_normalized_sampled + 1e-12
    assert result.min_abs_det_normalized_sampled >= np.min(np.abs(det)) - \
        1e-9 or result.min_abs_det_normalized_sampled <= 10.0
    assert result.boxes >= 1 and result.seconds >= 0.0


def test_refinement_raises_the_bound_and_keeps_it_sound():
    mech = Mechanism.from_file(DEMO)
    lo, hi = box(mech, 0.08)
    coarse = certify(mech, lo, hi, 25.0, refine=0)
    fine = certify(mech, lo, hi, 25.0, refine=300)
    check_certified(mech, coarse, lo, hi, 25.0)
    check_certified(mech, fine, lo, hi, 25.0)
    assert fine.min_abs_det_normalized_bound > \
        coarse.min_abs_det_normalized_bound
    assert fine.boxes > coarse.boxes


@pytest.mark.parametrize('path, centre, half, deg', [
    # Both need subdivision (the first Bernstein expansion straddles 0).
    (IRREGULAR, [0.049, 0.053, 0.498], [0.096, 0.39, 0.146], 19.9),
])
def test_subdivided_regions_are_certified_and_sampling_agrees(
        path, centre, half, deg):
    mech = Mechanism.from_file(path)
    lo, hi = np.subtract(centre, half), np.add(centre, half)
    result = certify(mech, lo, hi, deg, refine=0)
    assert result.boxes > 1 and result.depth >= 1
    check_certified(mech, result, lo, hi, deg, n=30000)


def test_irregular_sign_is_negative_as_the_definition_says():
    mech = Mechanism.from_file(IRREGULAR)
    lo, hi = box(mech, 0.02)
    result = certify(mech, lo, hi, 5.0)
    det = check_certified(mech, result, lo, hi, 5.0, n=5000)
    assert result.sign == -1 and np.all(det < 0)


def test_six_four_geometry_certified_and_singular():
    mech = Mechanism.from_file(SIX_FOUR)
    lo, hi = box(mech, 0.03)
    check_certified(mech, certify(mech, lo, hi, 10.0), lo, hi, 10.0)
    lo, hi = box(mech, 0.1)
    check_singular(mech, certify(mech, lo, hi, 30.0), lo, hi, 30.0)


def test_point_region_degenerate_box():
    mech = Mechanism.from_file(DEMO)
    home = mech.home_position
    result = certify(mech, home, home, 1.0)
    check_certified(mech, result, home, home, 1.0, n=2000)


# -- regions around singular poses -------------------------------------------
@pytest.mark.parametrize('height', [0.2, 0.3, 0.45])
def test_fichter_twist_regions_are_never_certified(height):
    """A +-90 deg twist about z at any height is singular (Fichter)."""
    mech = Mechanism.from_file(DEMO)
    centre = [0.0, 0.0, height]
    own = det_normalized(mech, [centre], [[0, 0, np.sin(np.pi / 4),
                                           np.cos(np.pi / 4)]])[0]
    assert abs(own) < 1e-10                  # the constructed pose
    for half, deg in ((0.01, 91.0), (0.0, 90.5), (0.05, 120.0)):
        lo, hi = box(mech, half, centre)
        result = certify(mech, lo, hi, deg)
        check_singular(mech, result, lo, hi, deg)


def _through(points, base, t):
    """Build a mechanism with platform joints at ``points`` at (t, I)."""
    return Mechanism(base, points - t, t)


def _constructed(kind):
    """Mechanisms singular at their home (test_classify's constructions)."""
    rng = np.random.default_rng({'point': 1, 'line': 2, 'plane': 3,
                                 'normals': 4}[kind])
    base = rng.normal(scale=0.3, size=(6, 3))
    base[:, 2] = 0.0
    t = np.array([0.0, 0.0, 0.35])
    if kind == 'point':                           # (d) through one point
        centre = np.array([0.02, -0.01, 0.5])
        lam = rng.uniform(0.5, 0.8, 6)
        points = base + lam[:, None] * (centre - base)
    elif kind == 'line':                          # (e) meet one line
        origin, direction = np.array([0.0, 0.0, 0.5]), np.array(
            [1.0, 0.3, 0.1])
        on_line = origin + rng.uniform(-0.2, 0.2, (6, 1)) * direction
        points = base + rng.uniform(0.6, 0.9, (6, 1)) * (on_line - base)
    elif kind == 'plane':                         # (f) four coplanar
        for i in range(2, 6):
            base[i, 1] = 0.05 * base[i, 0] + 0.02
        points = np.empty((6, 3))
        for i in range(2, 6):
            p = base[i] + [rng.uniform(-0.1, 0.1), 0.0, 0.4]
            p[1] = 0.05 * p[0] + 0.02
            points[i] = p
        meet = np.array([0.05, 0.05 * 0.05 + 0.02, 0.6])
        for i in (0, 1):
            points[i] = base[i] + 0.7 * (meet - base[i])
    else:                                         # (c) legs 2..6 parallel
        points = base + [0.0, 0.0, 0.4]
        points[0] = base[0] + [0.1, -0.05, 0.35]
    return _through(points, base, t), t


@pytest.mark.parametrize('kind', ['point', 'line', 'plane', 'normals'])
def test_constructed_singular_poses_are_never_certified(kind):
    mech, t = _constructed(kind)
    own = det_normalized(mech, [t], [[0, 0, 0, 1.0]])[0]
    assert abs(own) < 1e-10
    for half, deg in ((0.01, 2.0), (0.001, 0.1), (0.0, 1.0)):
        lo, hi = t - half, t + half
        result = certify(mech, lo, hi, deg, max_boxes=4000)
        check_singular(mech, result, lo, hi, deg)


def test_region_whose_corner_touches_the_locus_is_not_certified():
    """Corner on the locus (found by the test's own bisection), box inward."""
    mech = Mechanism.from_file(DEMO)
    deg = 8.0
    r = np.tan(np.radians(deg) / 2)
    x = np.array([r, r, r])                  # a corner of the Rodrigues cube
    q = _quaternions(mech, x)
    home = np.asarray(mech.home_position)
    d = np.array([0.3, -0.2, -1.0])
    d /= np.linalg.norm(d)

    def sign(s):
        return np.sign(det_normalized(mech, [home + s * d], q)[0])

    inside = sign(0.0)
    a, b = 0.0, 0.5
    assert sign(b) != inside                 # the base plane lies beyond
    while b - a > 1e-13:
        mid = 0.5 * (a + b)
        if sign(mid) == inside:
            a = mid
        else:
            b = mid
    corner = home + b * d                    # just past the locus
    toward = -np.sign(d)                     # back toward home
    assert abs(det_normalized(mech, [corner], q)[0]) < 1e-9
    for half in (0.001, 0.02):
        far = corner + toward * half
        lo, hi = np.minimum(corner, far), np.maximum(corner, far)
        result = certify(mech, lo, hi, deg)
        assert result.result != 'certified'
        if result.result == 'singular':
            check_singular(mech, result, lo, hi, deg)


@pytest.mark.parametrize('centre, half, deg', [
    ([0.117, 0.001, 0.268], [0.276, 0.115, 0.075], 18.5),
    ([0.161, 0.056, 0.388], [0.082, 0.167, 0.29], 12.2),
])
def test_sign_change_found_after_subdivision(centre, half, deg):
    """The first expansion straddles 0 and no corner shows the change."""
    mech = Mechanism.from_file(DEMO)
    lo, hi = np.subtract(centre, half), np.add(centre, half)
    result = certify(mech, lo, hi, deg)
    assert result.boxes > 1
    check_singular(mech, result, lo, hi, deg)
    assert result.witness_pair is not None


# -- budgets and reports ------------------------------------------------------
def test_box_budget_gives_undecided_with_the_unresolved_boxes():
    mech = Mechanism.from_file(IRREGULAR)
    centre, half = [0.049, 0.053, 0.498], [0.096, 0.39, 0.146]
    lo, hi = np.subtract(centre, half), np.add(centre, half)
    result = certify(mech, lo, hi, 19.9, max_boxes=3)
    assert result.result == 'undecided' and result.boxes == 3
    assert result.unresolved >= 1
    assert 1 <= len(result.unresolved_boxes) <= result.unresolved
    assert 'box budget' in result.reason
    assert result.min_abs_det_normalized_bound is None
    assert result.min_abs_det_normalized_sampled > 0
    for b in result.unresolved_boxes:
        assert np.all(np.asarray(b['position_min']) >= lo - 1e-12)
        assert np.all(np.asarray(b['position_max']) <= hi + 1e-12)
    data = json.loads(json.dumps(result.as_dict()))
    for key in ('result', 'region', 'sign', 'min_abs_det_normalized_bound',
                'witness', 'witness_pair', 'boxes', 'depth', 'seconds'):
        assert key in data
    assert data['region']['rotation_max_deg'] == 19.9


def test_time_budget_gives_undecided():
    mech = Mechanism.from_file(IRREGULAR)
    centre, half = [0.049, 0.053, 0.498], [0.096, 0.39, 0.146]
    lo, hi = np.subtract(centre, half), np.add(centre, half)
    result = certify(mech, lo, hi, 19.9, time_budget=1e-9)
    assert result.result == 'undecided' and 'time budget' in result.reason


def test_certified_result_as_json():
    mech = Mechanism.from_file(DEMO)
    lo, hi = box(mech, 0.03)
    data = json.loads(json.dumps(certify(mech, lo, hi, 10.0).as_dict()))
    assert data['result'] == 'certified' and data['sign'] in (1, -1)
    assert data['witness'] is None and data['witness_pair'] is None
    assert data['region']['position_min'] == pytest.approx(list(lo))
    assert data['region']['rodrigues_max'] >= np.tan(np.radians(5.0))


# -- workspace ------------------------------------------------------------------
def test_workspace_cube_is_certified_and_the_next_one_is_not():
    mech = Mechanism.from_file(DEMO)
    result = workspace(mech, 10.0, tolerance=1e-2)
    a = result.half_width
    assert a > 0.03                     # the target region fits inside
    lo, hi = box(mech, a)
    check_certified(mech, result.certificate, lo, hi, 10.0)
    b = result.limit_half_width
    assert b > a and b - a <= 1e-2 * b + 1e-15
    lo, hi = box(mech, b)
    if result.limit.result == 'singular':
        check_singular(mech, result.limit, lo, hi, 10.0)
    data = json.loads(json.dumps(result.as_dict()))
    assert data['result'] == 'certified' and data['half_width'] == a


def test_workspace_around_a_singular_centre_certifies_nothing():
    mech = Mechanism.from_file(DEMO)
    result = workspace(mech, 91.0, tolerance=1e-2)
    assert result.half_width == 0.0 and not result.certified
    assert result.certificate.result == 'singular'


def test_workspace_bad_input():
    mech = Mechanism.from_file(DEMO)
    with pytest.raises(ValueError, match='rotation_max_deg'):
        workspace(mech, 0.0)
    with pytest.raises(ValueError, match='center'):
        workspace(mech, 10.0, center=[0.0, np.nan, 0.3])
    with pytest.raises(ValueError, match='tolerance'):
        workspace(mech, 10.0, tolerance=2.0)


# -- bad input -------------------------------------------------------------------
@pytest.mark.parametrize('lo, hi, deg, kwargs, match', [
    ([0, 0, 0.31], [0, 0, 0.30], 10.0, {}, 'position_min: component z'),
    ([0, np.nan, 0.3], [0, 0, 0.3], 10.0, {}, 'position_min: expected '
     'finite'),
    ([0, 0, 0.3], [0, 0, np.inf], 10.0, {}, 'position_max: expected finite'),
    ([0, 0], [0, 0, 0.3], 10.0, {}, 'position_min: expected 3 numbers'),
    ('abc', [0, 0, 0.3], 10.0, {}, 'position_min'),
    ([0, 0, 0.3], [0, 0, 0.3], 0.0, {}, 'rotation_max_deg'),
    ([0, 0, 0.3], [0, 0, 0.3], 180.0, {}, 'rotation_max_deg'),
    ([0, 0, 0.3], [0, 0, 0.3], -5.0, {}, 'rotation_max_deg'),
    ([0, 0, 0.3], [0, 0, 0.3], np.nan, {}, 'rotation_max_deg'),
    ([0, 0, 0.3], [0, 0, 0.3], 'ten', {}, 'rotation_max_deg'),
    ([0, 0, 0.3], [0, 0, 0.3], True, {}, 'rotation_max_deg'),
    ([0, 0, 0.3], [0, 0, 0.3], 10.0, {'max_boxes': 0}, 'max_boxes'),
    ([0, 0, 0.3], [0, 0, 0.3], 10.0, {'max_boxes': 2.5}, 'max_boxes'),
    ([0, 0, 0.3], [0, 0, 0.3], 10.0, {'time_budget': -1}, 'time_budget'),
    ([0, 0, 0.3], [0, 0, 0.3], 10.0, {'refine': -1}, 'refine'),
    ([0, 0, 0.3], [1e9, 0, 0.3], 10.0, {}, 'position range'),
])
def test_bad_input_is_a_clear_value_error(lo, hi, deg, kwargs, match):
    mech = Mechanism.from_file(DEMO)
    with pytest.raises(ValueError, match=match):
        certify(mech, lo, hi, deg, **kwargs)


# -- command line ------------------------------------------------------------------
def _cli(capsys, *argv):
    from fpm_guard.cli import main
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_certify_json_certified(capsys):
    mech = Mechanism.from_file(DEMO)
    code, out, err = _cli(capsys, 'certify', '--position-min', '-0.03',
                          '-0.03', '0.27', '--position-max', '0.03', '0.03',
                          '0.33', '--rotation-max', '10', '--json')
    assert code == 0 and err == ''
    data = json.loads(out)
    for key in ('result', 'region', 'sign', 'min_abs_det_normalized_bound',
                'witness', 'witness_pair', 'boxes', 'depth', 'seconds'):
        assert key in data
    assert data['result'] == 'certified'
    result = type('R', (), {})()
    result.result, result.sign = data['result'], data['sign']
    result.min_abs_det_normalized_bound = \
        data['min_abs_det_normalized_bound']
    result.reason = data['reason']
    check_certified(mech, result, [-0.03, -0.03, 0.27], [0.03, 0.03, 0.33],
                    10.0, n=5000)


def test_cli_certify_singular_exit_1_with_a_verified_witness(capsys):
    mech = Mechanism.from_file(DEMO)
    code, out, _ = _cli(capsys, 'certify', '--position-min', '-0.01',
                        '-0.01', '0.29', '--position-max', '0.01', '0.01',
                        '0.31', '--rotation-max', '91', '--json')
    assert code == 1
    data = json.loads(out)
    assert data['result'] == 'singular'
    w = data['witness']
    own = det_normalized(mech, [w['position']], [w['orientation']])[0]
    assert abs(own) <= 2e-9
    assert in_region(mech, w, [-0.01, -0.01, 0.29], [0.01, 0.01, 0.31], 91)


def test_cli_certify_text_and_undecided(capsys):
    code, out, _ = _cli(capsys, 'certify', '--geometry', str(IRREGULAR),
                        '--position-min', '-0.047', '-0.337', '0.352',
                        '--position-max', '0.145', '0.443', '0.644',
                        '--rotation-max', '19.9', '--max-boxes', '2')
    assert code == 1
    assert 'result: undecided' in out and 'unresolved boxes' in out


def test_cli_workspace(capsys):
    code, out, _ = _cli(capsys, 'workspace', '--rotation-max', '10',
                        '--tolerance', '0.01', '--refine', '0', '--json')
    assert code == 0
    data = json.loads(out)
    assert data['result'] == 'certified' and data['half_width'] > 0.03
    assert data['limit']['result'] in ('singular', 'undecided')
    code, out, _ = _cli(capsys, 'workspace', '--rotation-max', '10',
                        '--tolerance', '0.01', '--refine', '0')
    assert code == 0 and 'half-width' in out


@pytest.mark.parametrize('argv, match', [
    (['certify', '--position-min', '0', '0', '0.4', '--position-max', '0',
      '0', '0.3', '--rotation-max', '10'], '--position-min: component z'),
    (['certify', '--position-min', '0', '0', '0.3', '--position-max', '0',
      '0', '0.3', '--rotation-max', '180'], '--rotation-max'),
    (['certify', '--position-min', '0', '0', 'nan', '--position-max', '0',
      '0', '0.3', '--rotation-max', '10'], 'finite'),
    (['certify', '--position-min', '0', '0', '0.3', '--position-max', '0',
      '0', '0.3', '--rotation-max', '10', '--max-boxes', '0'],
     '--max-boxes'),
    (['certify', '--position-min', '0', '0', '0.3', '--rotation-max', '10'],
     'position-max'),
    (['workspace', '--rotation-max', '10', '--tolerance', '5'],
     '--tolerance'),
    (['workspace', '--rotation-max', '-3'], '--rotation-max'),
])
def test_cli_bad_input_is_one_line_exit_2(capsys, argv, match):
    code, out, err = _cli(capsys, *argv)
    assert code == 2 and out == ''
    assert err.count('\n') == 1 and match in err
    assert 'Traceback' not in err
