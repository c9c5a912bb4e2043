"""Identities of the core on seeded random geometries and poses."""

import math

from fpm_guard.core import det_laplace
from fpm_guard.core import GeometryError
from fpm_guard.core import jacobian
from fpm_guard.core import matrix_from_quaternion
from fpm_guard.core import matrix_from_rodrigues
from fpm_guard.core import Mechanism
from fpm_guard.core import normalize_quaternions
from fpm_guard.core import platform_points_in_base
from fpm_guard.core import RepresentationSingularityError
from fpm_guard.core import rodrigues_from_quaternion
from fpm_guard.core.jacobian import columns_floats
from fpm_guard.core.jacobian import det_floats
from helpers import random_mechanism
from helpers import random_pose
from helpers import random_quaternion
from helpers import z_rotation
import numpy as np
import pytest

SEEDS = range(6)


@pytest.mark.parametrize('seed', SEEDS)
def test_three_determinants_agree(seed):
    rng = np.random.default_rng(seed)
    mech = random_mechanism(rng)
    for _ in range(5):
        t, q = random_pose(rng)
        lu = mech.det(t, q, 'lu')
        assert mech.det(t, q, 'eq8') == pytest.approx(lu, rel=1e-9)
        assert mech.det(t, q, 'eq10') == pytest.approx(lu, rel=1e-9)


@pytest.mark.parametrize('seed', SEEDS)
def test_det_independent_of_reference_point(seed):
    rng = np.random.default_rng(seed)
    mech = random_mechanism(rng)
    t, q = random_pose(rng)
    dets = [np.linalg.det(mech.jacobian(t, q, reference=rng.normal(size=3)))
            for _ in range(4)]
    assert np.allclose(dets, dets[0], rtol=1e-9, atol=0)


@pytest.mark.parametrize('seed', SEEDS)
def test_polynomial_equals_scaled_determinant(seed):
    rng = np.random.default_rng(seed)
    mech = random_mechanism(rng)
    for _ in range(5):
        t, q = random_pose(rng)
        x = mech.rodrigues(q)
        expected = (1 + x @ x) ** 3 * mech.det(t, q)
        assert mech.polynomial(t, x) == pytest.approx(expected, rel=1e-9)
        det = mech.det(t, q)
        assert mech.evaluate(t, q).det_j == pytest.approx(det, rel=1e-9)


@pytest.mark.parametrize('seed', SEEDS)
def test_plain_float_path_matches_arrays_and_polynomial(seed):
    # evaluate() takes det J from columns_floats/det_floats; check it
    # against numpy's LU of jacobian() and against the polynomial's own
    # single-pose evaluation (two formulas for one determinant).
    rng = np.random.default_rng(seed)
    mech = random_mechanism(rng)
    for _ in range(5):
        t, q = random_pose(rng)
        x = mech.rodrigues(q)
        r = matrix_from_quaternion(normalize_quaternions(q))
        legs = list(zip(mech.platform_points.tolist(),
                        mech.base_points.tolist()))
        cols, lengths = columns_floats(t.tolist(), r.tolist(), legs)
        j = jacobian(platform_points_in_base(t, r, mech.platform_points),
                     mech.base_points, t)
        assert np.allclose(np.array(cols).T, j, rtol=1e-12, atol=1e-15)
        assert np.allclose(lengths, np.linalg.norm(j[:3].T, axis=1))
        e = mech.evaluate(t, q)
        single = mech.polynomial._single_value(
            *mech.polynomial._single_monomials(t.tolist(), x.tolist()))
        assert e.polynomial == pytest.approx(single, rel=1e-9)
        assert e.det_j == pytest.approx(np.linalg.det(j), rel=1e-9)
        assert np.allclose(e.points, mech.points(t, q))
        assert np.allclose(e.rodrigues, x)


def test_det_floats_against_lapack():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 6):
        for _ in range(20):
            a = rng.normal(size=(n, n))
            assert det_floats(a.tolist()) == pytest.approx(
                np.linalg.det(a), rel=1e-10, abs=1e-14)
    singular = rng.normal(size=(6, 6))
    singular[:, 4] = 0.0                       # a zero pivot column
    assert det_floats(singular.tolist()) == 0.0
    swapped = np.eye(6)[[1, 0, 2, 3, 4, 5]]    # one row swap: -1
    assert det_floats(swapped.tolist()) == -1.0
    rank5 = rng.normal(size=(6, 5)) @ rng.normal(size=(5, 6))
    assert abs(det_floats(rank5.tolist())) < 1e-12


def test_columns_det_is_columns_then_det_bit_for_bit():
    # Mechanism.evaluate takes det J and the lengths from the fused,
    # generated columns_det: the same bits as columns_floats then the
    # elimination loop, on random geometries (negative zeros included).
    from fpm_guard.core.jacobian import columns_det
    from fpm_guard.core.jacobian import det_floats_loop
    from fpm_guard.core.rotations import pose_floats
    rng = np.random.default_rng(21)
    geometries = [Mechanism.from_file()] + [random_mechanism(rng)
                                            for _ in range(8)]
    legs = [tuple((tuple(a), tuple(b)) for a, b in g._legs)
            for g in geometries]
    legs.append(tuple(((-0.0, 0.1 * i, 0.0), (0.2, -0.0, -0.0))
                      for i in range(6)))            # zeros, a zero det
    for pairs in legs:
        fused = columns_det(pairs)
        for _ in range(100):
            t = rng.normal(scale=0.2, size=3).tolist()
            _, _, r = pose_floats(random_quaternion(rng).tolist())
            columns, lengths = columns_floats(t, r, pairs)
            det, got = fused(t, r)
            want = det_floats_loop([c[:] for c in columns])
            assert got == lengths
            assert det == want and math.copysign(1.0, det) == \
                math.copysign(1.0, want), (det, want)


def test_det_floats_unrolled_is_the_loop_bit_for_bit():
    # det_floats runs a 6x6 through the generated elimination; it must make
    # the loop's choices and roundings exactly (the rounding bound of
    # Mechanism.evaluate is derived for that elimination).
    from fpm_guard.core.jacobian import det_floats_loop
    rng = np.random.default_rng(11)
    cases = [rng.normal(size=(6, 6)) * 10.0 ** rng.integers(-8, 8)
             for _ in range(300)]
    for _ in range(100):                  # ties, zeros, repeated entries
        a = rng.integers(-2, 3, size=(6, 6)).astype(float)
        cases.append(a)
    for _ in range(50):                   # a zero column, then later ones
        a = rng.normal(size=(6, 6))
        a[:, rng.integers(0, 6)] = 0.0
        cases.append(a)
    for _ in range(50):                   # rank deficient, NaN and inf
        a = rng.normal(size=(6, 3)) @ rng.normal(size=(3, 6))
        cases.append(a)
        b = rng.normal(size=(6, 6))
        b[rng.integers(0, 6), rng.integers(0, 6)] = rng.choice(
            [np.nan, np.inf, -np.inf])
        cases.append(b)
    for a in cases:
        rows = a.tolist()
        got = det_floats([r[:] for r in rows])
        want = det_floats_loop([r[:] for r in rows])
        assert (got == want and math.copysign(1.0, got)
                == math.copysign(1.0, want)) or (
                    math.isnan(got) and math.isnan(want)), (a, got, want)
    # and the same answer as LAPACK where it is well conditioned
    a = rng.normal(size=(6, 6))
    assert det_floats(a.tolist()) == pytest.approx(np.linalg.det(a),
                                                   rel=1e-12)


def test_polynomial_with_a_home_orientation():
    rng = np.random.default_rng(7)
    home = random_quaternion(rng, 1.0)
    mech = random_mechanism(rng, home_orientation=home)
    for _ in range(5):
        t, q = random_pose(rng)
        x = mech.rodrigues(q)
        assert np.allclose(mech.rotation(x), matrix_from_quaternion(q))
        assert mech.polynomial(t, x) == pytest.approx(
            (1 + x @ x) ** 3 * mech.det(t, q), rel=1e-9)
    assert np.allclose(mech.rodrigues(home), 0.0)


@pytest.mark.parametrize('seed', SEEDS)
def test_gradient_against_finite_differences(seed):
    rng = np.random.default_rng(seed)
    mech = random_mechanism(rng)
    t, q = random_pose(rng)
    x = mech.rodrigues(q)
    value, grad = mech.polynomial.value_and_gradient(t, x)
    h = 1e-6
    fd = []
    for e in np.eye(6):
        fd.append((mech.polynomial(t + h * e[:3], x + h * e[3:])
                   - mech.polynomial(t - h * e[:3], x - h * e[3:])) / (2 * h))
    assert value == pytest.approx(mech.polynomial(t, x))
    assert np.allclose(grad, fd, rtol=1e-6, atol=1e-9 * np.max(np.abs(fd)))


def test_degree_structure_of_coefficients():
    mech = random_mechanism(np.random.default_rng(3))
    terms = mech.polynomial.terms(1e-12)
    exps = np.array([e for e, _ in terms])
    assert exps[:, :3].sum(axis=1).max() == 3
    assert exps[:, 3:].sum(axis=1).max() == 6
    assert exps.sum(axis=1).max() <= 9
    assert len(terms) <= 1680


def test_degrees_from_determinant_alone():
    """Independent of the coefficients: finite differences of s^3 det J."""
    rng = np.random.default_rng(4)
    mech = random_mechanism(rng)
    t0, q0 = random_pose(rng)
    x0 = mech.rodrigues(q0)

    def n_lu(t, x):
        r = matrix_from_rodrigues(x)
        p = platform_points_in_base(t, r, mech.platform_points)
        return (1 + x @ x) ** 3 * np.linalg.det(
            jacobian(p, mech.base_points, t))

    d = rng.normal(size=3)
    along_t = [n_lu(t0 + 0.05 * k * d, x0) for k in range(8)]
    along_x = [n_lu(t0, x0 + 0.05 * k * d) for k in range(12)]
    scale_t = np.max(np.abs(along_t))
    scale_x = np.max(np.abs(along_x))
    assert abs(np.diff(along_t, 3)[0]) > 1e-8 * scale_t      # really cubic
    assert np.max(np.abs(np.diff(along_t, 4))) < 1e-9 * scale_t * 16
    assert abs(np.diff(along_x, 6)[0]) > 1e-8 * scale_x      # degree six
    assert np.max(np.abs(np.diff(along_x, 7))) < 1e-8 * scale_x * 128


def test_six_four_identity():
    mech = Mechanism.from_file()
    six_four = Mechanism.from_file(
        str(_geometry('hexapod_6_4.yaml')))
    assert six_four.mechanism_type == '6-4'
    assert mech.mechanism_type == '6-6'
    rng = np.random.default_rng(5)
    for _ in range(5):
        t, q = random_pose(rng, 0.6)
        t = t + [0, 0, -0.1]
        p1 = six_four.points(t, q)[0]
        u, v = six_four.minors(t, q, reference=p1)
        assert u[(0, 1, 2)] * v[(3, 4, 5)] == pytest.approx(
            six_four.det(t, q), rel=1e-9)


def _geometry(name):
    from fpm_guard.core import geometry_dir
    return geometry_dir() / name


def test_normalized_determinant_is_unit_free():
    rng = np.random.default_rng(6)
    metres = random_mechanism(rng)
    mm = Mechanism(metres.base_points * 1000, metres.platform_points * 1000,
                   metres.home_position * 1000,
                   characteristic_length=metres.characteristic_length * 1000)
    t, q = random_pose(rng)
    a, b = metres.evaluate(t, q), mm.evaluate(t * 1000, q)
    assert b.det_normalized == pytest.approx(a.det_normalized, rel=1e-9)
    assert b.det_j == pytest.approx(a.det_j * 1e27, rel=1e-9)     # L^9
    assert b.distance == pytest.approx(a.distance * 1000, rel=1e-9)


def test_units_key_converts_to_metres(tmp_path):
    demo = Mechanism.from_file()
    f = tmp_path / 'mm.yaml'
    f.write_text('units: mm\nbase_points: ' + str(
        (demo.base_points * 1000).tolist()) + '\nplatform_points: '
        + str((demo.platform_points * 1000).tolist())
        + '\nhome: {position: [0, 0, 300]}\ncharacteristic_length: 150\n')
    mm = Mechanism.from_file(f)
    assert np.allclose(mm.base_points, demo.base_points)
    t, q = [0.01, 0.0, 0.3], z_rotation(20)
    assert mm.evaluate(t, q).det_j == pytest.approx(demo.evaluate(t, q).det_j)


def test_batch_matches_single():
    rng = np.random.default_rng(8)
    mech = random_mechanism(rng)
    poses = [random_pose(rng) for _ in range(20)]
    batch = mech.evaluate_batch([p for p, _ in poses], [q for _, q in poses])
    for k, (t, q) in enumerate(poses):
        one = mech.evaluate(t, q)
        for key in ('det_j', 'det_normalized', 'distance', 'polynomial'):
            assert batch[key][k] == pytest.approx(getattr(one, key), rel=1e-9)
        assert np.allclose(batch['gradient'][k], one.gradient, rtol=1e-9)
        assert np.allclose(batch['leg_lengths'][k], one.leg_lengths)
    assert batch['valid'].all()


def test_normalized_determinant_definition():
    rng = np.random.default_rng(9)
    mech = random_mechanism(rng)
    t, q = random_pose(rng)
    e = mech.evaluate(t, q)
    assert e.det_normalized == pytest.approx(
        e.det_j / (np.prod(e.leg_lengths) * mech.characteristic_length ** 3))
    assert e.distance == pytest.approx(abs(e.polynomial) / np.sqrt(
        np.sum(e.gradient[:3] ** 2)
        + np.sum(e.gradient[3:] ** 2) / mech.characteristic_length ** 2))


# -- quaternions and the representation singularity ------------------------

def test_quaternion_normalized_and_sign_free():
    mech = Mechanism.from_file()
    t = [0.01, -0.02, 0.31]
    q = z_rotation(30) + [0.02, 0.0, 0.0, 0.0]
    a = mech.evaluate(t, q)
    b = mech.evaluate(t, 3.0 * q)
    c = mech.evaluate(t, -q)
    assert b.det_j == pytest.approx(a.det_j)
    assert c.det_j == pytest.approx(a.det_j)
    assert np.allclose(c.rodrigues, a.rodrigues)


@pytest.mark.parametrize('bad,match', [
    ([0.0, 0.0, 0.0, 0.0], 'non-zero'),
    ([np.nan, 0.0, 0.0, 1.0], 'finite'),
    ([0.0, np.inf, 0.0, 1.0], 'finite'),
    ([0.0, 0.0, 1.0], r'shape \(4,\)'),
])
def test_bad_quaternions(bad, match):
    with pytest.raises(ValueError, match=match):
        Mechanism.from_file().evaluate([0, 0, 0.3], bad)


def test_bad_position():
    with pytest.raises(ValueError, match='finite'):
        Mechanism.from_file().evaluate([0, np.nan, 0.3], [0, 0, 0, 1])
    with pytest.raises(ValueError, match=r'shape \(3,\)'):
        Mechanism.from_file().evaluate([0, 0.3], [0, 0, 0, 1])


def test_half_turn_is_a_representation_singularity():
    mech = Mechanism.from_file()
    with pytest.raises(RepresentationSingularityError, match='half turn'):
        mech.evaluate([0, 0, 0.3], z_rotation(180))
    batch = mech.evaluate_batch([[0, 0, 0.3]] * 2,
                                [z_rotation(180), z_rotation(10)])
    assert batch['valid'].tolist() == [False, True]
    assert np.isnan(batch['det_j'][0]) and np.isfinite(batch['det_j'][1])


def test_beyond_half_turn_reads_as_the_shorter_rotation():
    mech = Mechanism.from_file()
    t = [0.0, 0.01, 0.3]
    beyond = mech.evaluate(t, z_rotation(200))
    other_way = mech.evaluate(t, z_rotation(-160))
    assert np.allclose(beyond.rodrigues, other_way.rodrigues)
    assert beyond.det_j == pytest.approx(other_way.det_j)
    assert beyond.rodrigues[2] == pytest.approx(np.tan(np.radians(-80)))


def test_rodrigues_convention():
    q = normalize_quaternions([0.1, -0.2, 0.3, 0.9])
    x = rodrigues_from_quaternion(q)
    assert np.allclose(matrix_from_rodrigues(x), matrix_from_quaternion(q))
    assert np.allclose(x, q[:3] / q[3])


def test_laplace_signs_on_random_matrices():
    m = np.random.default_rng(10).normal(size=(50, 6, 6))
    assert np.allclose(det_laplace(m), np.linalg.det(m))


# -- geometry validation ---------------------------------------------------

def test_types():
    demo = Mechanism.from_file()
    b, a = demo.base_points.copy(), demo.platform_points.copy()
    home = [0, 0, 0.3]
    assert Mechanism(b, a, home).mechanism_type == '6-6'
    a64 = a.copy()
    a64[1] = a64[2] = a64[0]
    assert Mechanism(b, a64, home).mechanism_type == '6-4'
    b36 = b.copy()
    b36[1], b36[3], b36[5] = b36[0], b36[2], b36[4]
    assert Mechanism(b36, a, home).mechanism_type == '3-6'
    a33 = a.copy()
    a33[2], a33[4], a33[0] = a33[1], a33[3], a33[5]
    assert Mechanism(b36, a33, home).mechanism_type == '3-3'


@pytest.mark.parametrize('change,match', [
    (lambda b, a: (b[:5], a), r'base_points: expected shape \(6, 3\)'),
    (lambda b, a: (b, a[:, :2]), r'platform_points: expected shape \(6, 3\)'),
    (lambda b, a: (np.where(np.arange(3) == 0, np.nan, b), a),
     'base_points: expected finite'),
    (lambda b, a: (np.vstack([b[:5], b[:1]]), np.vstack([a[:5], a[:1]])),
     'legs 1 and 6 join the same pair'),
])
def test_invalid_geometry(change, match):
    demo = Mechanism.from_file()
    b, a = change(demo.base_points.copy(), demo.platform_points.copy())
    with pytest.raises(GeometryError, match=match):
        Mechanism(b, a, [0, 0, 0.3])


def test_zero_leg_at_home_refused():
    demo = Mechanism.from_file()
    a = demo.platform_points.copy()
    home = demo.base_points[2] - a[2]
    with pytest.raises(GeometryError, match='leg 3 has zero length'):
        Mechanism(demo.base_points, a, home)


def test_architecture_probes_are_the_seeded_draws():
    """The check's 32 probe poses are default_rng(12345)'s, bit for bit."""
    from fpm_guard.core import _probes
    rng = np.random.default_rng(12345)
    for draw, table in ((rng.uniform(-0.3, 0.3, (32, 3)), _probes.OFFSETS),
                        (rng.normal(size=(32, 3)), _probes.AXES),
                        (rng.uniform(0.0, 0.25, (32, 1)),
                         _probes.HALF_ANGLES)):
        assert np.array(table).tobytes() == draw.tobytes()


def test_architecture_singularities_refused():
    demo = Mechanism.from_file()
    b = demo.base_points
    # base and platform similar hexagons at the same angles
    with pytest.raises(GeometryError, match='architecture singularity'):
        Mechanism(b, 0.6 * b, [0, 0, 0.3])
    # all base joints on one line: every leg meets that line at every pose
    line = np.array([[x, 0.0, 0.0] for x in np.linspace(-0.2, 0.2, 6)])
    with pytest.raises(GeometryError, match='architecture singularity'):
        Mechanism(line, demo.platform_points, [0, 0, 0.3])


@pytest.mark.parametrize('factor', [1e-6, 1e-3, 1.0, 1e3, 1e5])
def test_architecture_check_is_the_same_for_any_characteristic_length(
        factor):
    """The check scales by the platform's radius, not by the given L."""
    demo = Mechanism.from_file()
    b, length = demo.base_points, factor * demo.size
    Mechanism(b, demo.platform_points, [0, 0, 0.3],
              characteristic_length=length)           # sound: accepted
    line = np.array([[x, 0.0, 0.0] for x in np.linspace(-0.2, 0.2, 6)])
    for base, plat in ((b, 0.6 * b), (line, demo.platform_points)):
        with pytest.raises(GeometryError, match='architecture singularity'):
            Mechanism(base, plat, [0, 0, 0.3], characteristic_length=length)


def test_geometry_file_errors(tmp_path):
    with pytest.raises(GeometryError, match='cannot read'):
        Mechanism.from_file(tmp_path / 'missing.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('name: x\nbase_points: [[0, 0, 0]\nplatform_points: 3\n')
    with pytest.raises(GeometryError, match=r'bad\.yaml:\d+: invalid YAML'):
        Mechanism.from_file(bad)
    unknown = tmp_path / 'unknown.yaml'
    unknown.write_text('bases: []\n')
    with pytest.raises(GeometryError, match="unknown key 'bases'"):
        Mechanism.from_file(unknown)
    missing = tmp_path / 'missing_key.yaml'
    missing.write_text('base_points: [[0, 0, 0]]\n')
    with pytest.raises(GeometryError, match='missing platform_points'):
        Mechanism.from_file(missing)


def _nested(style, depth):
    """YAML of ``depth`` collections in all (the top mapping included)."""
    if style == 'flow':
        return 'a: ' + '[' * (depth - 1) + ']' * (depth - 1) + '\n'
    if style == 'mixed':
        return 'a: ' + '{b: ' * (depth - 1) + '}' * (depth - 1) + '\n'
    return ''.join(' ' * (2 * k) + 'a:\n' for k in range(depth)) + \
        ' ' * (2 * depth) + '1\n'


@pytest.mark.parametrize('style', ['flow', 'mixed', 'block'])
def test_yaml_nesting_limit_is_exact(tmp_path, style):
    """YAML_DEPTH_LIMIT collections are read; one more is refused as such."""
    from fpm_guard.core.loading import read_geometry
    from fpm_guard.core.loading import YAML_DEPTH_LIMIT
    f = tmp_path / 'deep.yaml'
    f.write_text(_nested(style, YAML_DEPTH_LIMIT))
    data, _ = read_geometry(f)
    depth = 0
    while isinstance(data, (dict, list)):
        data = next(iter(data.values())) if isinstance(data, dict) else (
            data[0] if data else None)
        depth += 1
    assert depth == YAML_DEPTH_LIMIT
    f.write_text(_nested(style, YAML_DEPTH_LIMIT + 1))
    with pytest.raises(GeometryError, match=f'nested deeper than '
                       f'{YAML_DEPTH_LIMIT} levels'):
        read_geometry(f)
    # a run of flow collections far deeper, unclosed: the same refusal
    f.write_text('a: ' + '[' * 200_000 + '\n')
    with pytest.raises(GeometryError, match='nested deeper'):
        read_geometry(f)


def test_bundled_geometries_load():
    demo = Mechanism.from_file()
    assert demo.name == 'demo-hexapod'
    assert demo.characteristic_length == pytest.approx(0.15)
    home = demo.evaluate(demo.home_position, demo.home_orientation)
    assert abs(home.det_normalized) > 1.0 and home.rank == 6


@pytest.mark.parametrize('position,orientation,match', [
    ([0, 0, 0.3], 5.0, r'orientation.*shape \(4,\)'),
    ([0, 0, 0.3], [[0, 0, 0, 1], [0, 0, 0, 1]], r'shape \(4,\), got \(2, 4\)'),
    ([0, 0, 0.3], None, r'orientation.*shape \(4,\)'),
    (5.0, [0, 0, 0, 1], 'position: expected 3 numbers'),
    (None, [0, 0, 0, 1], 'position: expected 3 numbers'),
    ([0, 0], [0, 0, 0, 1], r'position.*shape \(3,\)'),
])
def test_malformed_arguments_raise_value_errors(position, orientation, match):
    with pytest.raises(ValueError, match=match):
        Mechanism.from_file().evaluate(position, orientation)


def test_ament_index_lookup_reads_the_markers(tmp_path, monkeypatch):
    # what ament_index_python finds, read without importing it (no ROS in
    # the core): a prefix counts only with the package's marker
    from fpm_guard.core import loading
    with_marker, without = tmp_path / 'a', tmp_path / 'b'
    marker = (with_marker / 'share' / 'ament_index' / 'resource_index'
              / 'packages' / 'fpm_guard')
    marker.parent.mkdir(parents=True)
    marker.write_text('')
    (without / 'share' / 'fpm_guard').mkdir(parents=True)
    second = tmp_path / 'c'
    (second / marker.relative_to(with_marker)).parent.mkdir(parents=True)
    (second / marker.relative_to(with_marker)).write_text('')
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{without}:{with_marker}::'
                       f'{tmp_path / "absent"}:{second}')
    # the first marked prefix, as get_package_share_directory
    assert loading._ament_share() == with_marker / 'share' / 'fpm_guard'
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{without}:')
    assert loading._ament_share() is None
    monkeypatch.delenv('AMENT_PREFIX_PATH')
    assert loading._ament_share() is None
