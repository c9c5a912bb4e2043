"""Constructed singular poses for each geometric condition (Section 2.1)."""

from fpm_guard.core import Mechanism
from helpers import z_rotation
import numpy as np
import pytest

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def _mechanism_through(points, base, t=np.array([0.0, 0.0, 0.35])):
    """Build a mechanism whose platform joints sit at ``points`` at pose (t, I)."""
    return Mechanism(base, points - t, t), t


def _base(rng):
    b = rng.normal(scale=0.3, size=(6, 3))
    b[:, 2] = 0.0
    return b


def test_generic_pose_is_regular():
    e = Mechanism.from_file().evaluate([0.01, 0.02, 0.3], z_rotation(15))
    assert e.rank == 6 and e.conditions == [] and e.twist is None


def test_fichter_twist_singular_at_any_height():
    mech = Mechanism.from_file()
    for height in (0.2, 0.3, 0.45):
        for angle in (90, -90):
            e = mech.evaluate([0, 0, height], z_rotation(angle))
            assert abs(e.det_normalized) < 1e-10
            assert e.rank == 5
            # the uncontrolled twist is a rotation about the vertical axis
            w = e.twist[3:] / np.linalg.norm(e.twist[3:])
            assert abs(abs(w[2]) - 1.0) < 1e-6
        near = mech.evaluate([0, 0, height], z_rotation(80))
        assert near.rank == 6 and abs(near.det_normalized) > 1e-3


def test_all_legs_parallel_to_a_plane():
    mech = Mechanism.from_file()
    e = mech.evaluate([0.0, 0.0, 0.0], IDENTITY)   # platform in base plane
    assert e.det_j == pytest.approx(0.0, abs=1e-15)
    assert 'parallel_to_plane' in e.conditions and e.rank < 6


def test_zero_leg():
    mech = Mechanism.from_file()
    t = mech.base_points[0] - mech.platform_points[0]
    c = mech.classify(t, IDENTITY)
    assert 'zero_leg' in c['conditions']
    assert c['details']['zero_leg'] == [0]
    # the guard's evaluation refuses the pose with a reason instead
    with pytest.raises(ValueError, match='leg 1 has zero length'):
        mech.evaluate(t, IDENTITY)


def test_all_legs_through_a_point():
    rng = np.random.default_rng(1)
    base = _base(rng)
    centre = np.array([0.02, -0.01, 0.5])
    lam = rng.uniform(0.5, 0.8, 6)
    points = base + lam[:, None] * (centre - base)
    mech, t = _mechanism_through(points, base)
    e = mech.evaluate(t, IDENTITY)
    assert abs(e.det_normalized) < 1e-10
    assert 'through_point' in e.conditions
    assert np.allclose(e.condition_details['through_point'], centre,
                       atol=1e-8)
    assert e.rank <= 3      # every rotation about the point is free
    moved = mech.evaluate(t + [0.02, 0.0, 0.01], z_rotation(10))
    assert 'through_point' not in moved.conditions


def test_all_legs_meet_one_line():
    rng = np.random.default_rng(2)
    base = _base(rng)
    origin, direction = np.array([0.0, 0.0, 0.5]), np.array([1.0, 0.3, 0.1])
    on_line = origin + rng.uniform(-0.2, 0.2, (6, 1)) * direction
    lam = rng.uniform(0.6, 0.9, (6, 1))
    points = base + lam * (on_line - base)
    mech, t = _mechanism_through(points, base)
    e = mech.evaluate(t, IDENTITY)
    assert abs(e.det_normalized) < 1e-10
    assert 'meet_one_line' in e.conditions and e.rank == 5
    # the free twist is a pure rotation about that line
    w = e.twist[3:] / np.linalg.norm(e.twist[3:])
    assert abs(abs(w @ direction) / np.linalg.norm(direction) - 1) < 1e-6


def test_four_coplanar_legs_and_two_meeting_in_that_plane():
    rng = np.random.default_rng(3)
    base = _base(rng)
    # plane y = 0.05 x + 0.02: legs 3..6 lie in it
    normal = np.array([-0.05, 1.0, 0.0])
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
    assert np.allclose((points[2:] - base[2]) @ normal, 0.0)
    mech, t = _mechanism_through(points, base)
    e = mech.evaluate(t, IDENTITY)
    assert abs(e.det_normalized) < 1e-10
    assert 'four_coplanar' in e.conditions
    assert 'four_coplanar_two_meeting' in e.conditions
    assert e.condition_details['four_coplanar'] == [[2, 3, 4, 5]]
    assert e.rank < 6


def test_classify_tolerance_is_a_parameter():
    mech = Mechanism.from_file()
    near = mech.evaluate([0, 0, 0.3], z_rotation(89.999))
    assert near.rank == 6
    loose = mech.classify([0, 0, 0.3], z_rotation(89.999), tolerance=1e-3)
    assert loose['rank'] == 5


def test_one_leg_perpendicular_to_the_common_normals_of_the_others():
    """Legs 2..6 parallel: every u_1jk vanishes (condition (c))."""
    rng = np.random.default_rng(4)
    base = _base(rng)
    points = base + [0.0, 0.0, 0.4]
    points[0] = base[0] + [0.1, -0.05, 0.35]
    mech, t = _mechanism_through(points, base)
    e = mech.evaluate(t, IDENTITY)
    assert abs(e.det_normalized) < 1e-10 and e.rank < 6
    assert 'perpendicular_to_normals' in e.conditions
    assert 0 in e.condition_details['perpendicular_to_normals']
    tilted = np.array([0.1, 0.05, 0.0, 1.0])      # about a horizontal axis
    moved = mech.evaluate(t + [0.01, 0.02, 0.0], tilted)
    assert moved.rank == 6 and moved.conditions == []
