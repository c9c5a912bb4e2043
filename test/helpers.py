"""Shared test helpers: seeded random geometries and poses (no ROS)."""

from fpm_guard.core import Mechanism
import numpy as np


def random_mechanism(rng, home_orientation=None):
    """Build a generic 6-6 with base radius ~0.3 m, platform ~0.15 m."""
    base = rng.normal(scale=0.3, size=(6, 3))
    base[:, 2] *= 0.2
    plat = rng.normal(scale=0.15, size=(6, 3))
    plat[:, 2] *= 0.2
    return Mechanism(base, plat, [0.0, 0.0, 0.4], home_orientation)


def random_quaternion(rng, max_angle=1.5):
    """Draw a rotation of at most ``max_angle`` rad about a random axis."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    half = rng.uniform(0.0, max_angle) / 2
    return np.concatenate([axis * np.sin(half), [np.cos(half)]])


def random_pose(rng, max_angle=1.5):
    """Draw a position near the usual workspace and an orientation."""
    t = rng.normal(scale=0.1, size=3) + [0.0, 0.0, 0.4]
    return t, random_quaternion(rng, max_angle)


def z_rotation(degrees):
    """Quaternion of a rotation about z."""
    h = np.radians(degrees) / 2
    return np.array([0.0, 0.0, np.sin(h), np.cos(h)])
