"""Shared test helpers: seeded random geometries and poses (no ROS).

Test support only: ``test/`` is not a package and is not installed
(``setup.py`` finds packages without it); ``conftest.py`` puts this folder
on ``sys.path``.  The node client, and the demo's own ``z_twist``, are in
:mod:`fpm_guard.ros.client`; the tests make their twists with
:func:`twist`.
"""

from collections.abc import Mapping
from fractions import Fraction
import math
import os
from pathlib import Path
import struct

from fpm_guard.core import Mechanism
import numpy as np
import yaml


def soak(default, long):
    """Return the size of a long walk: ``default``, or ``long`` for a soak.

    The default run walks every code path with thousands of judged steps
    in seconds; ``FPM_GUARD_SOAK=1`` runs the long walks (``long``), and
    ``FPM_GUARD_SOAK=<factor>`` ``factor`` times as long.
    """
    factor = float(os.environ.get('FPM_GUARD_SOAK') or 0.0)
    return max(1, int(long * factor)) if factor > 0.0 else default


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


def quaternion_product(a, b):
    """Return the Hamilton product ``a * b`` of ``(x, y, z, w)`` quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def twist(degrees, height=0.3, position=None, tilt=(0.0, 0.0)):
    """Return a pose turned ``degrees`` about z from home, then tilted.

    The test poses about the Fichter twist (singular at +-90 degrees on
    the demo hexapod).  The position is ``(0, 0, height)``, or
    ``position``; ``tilt`` ``(ax, ay)`` (radians) is a rotation about the
    horizontal axis ``(ax, ay, 0)`` by ``|(ax, ay)|``, applied after the
    twist (in the base frame).

    Returns
    -------
    tuple of tuple of float
        ``(position, quaternion)``: ``(x, y, z)`` and ``(x, y, z, w)``.
    """
    h = math.radians(degrees) / 2
    q = (0.0, 0.0, math.sin(h), math.cos(h))
    ax, ay = tilt
    a = math.hypot(ax, ay)
    if a > 0:
        q = quaternion_product((ax / a * math.sin(a / 2),
                                ay / a * math.sin(a / 2), 0.0,
                                math.cos(a / 2)), q)
    if position is None:
        position = (0.0, 0.0, height)
    return tuple(map(float, position)), tuple(map(float, q))


def z_rotation(degrees):
    """Quaternion of a rotation about z."""
    h = np.radians(degrees) / 2
    return np.array([0.0, 0.0, np.sin(h), np.cos(h)])


#: The bundled demo hexapod, read here with PyYAML (not the package).
DEMO_GEOMETRY = (Path(__file__).resolve().parents[1] / 'config' / 'geometry'
                 / 'demo_hexapod.yaml')

#: The three geometry files of the tests: the demo hexapod, the 6-4 and
#: the irregular hexapod (test/data).
GEOMETRY_FILES = [DEMO_GEOMETRY, DEMO_GEOMETRY.parent / 'hexapod_6_4.yaml',
                  Path(__file__).resolve().parent / 'data'
                  / 'irregular_hexapod.yaml']


def _rodrigues_matrix(x):
    """Rotation of Rodrigues parameters ``x`` (MATH.md, Eq. 20)."""
    xx = x @ x
    cross = np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]],
                      [-x[1], x[0], 0.0]])
    return (2.0 * (np.outer(x, x) + cross) + (1.0 - xx) * np.eye(3)) / (
        1.0 + xx)


def demo_figures(position, orientation, step=1e-6):
    """Return the figures of ``~/status`` for the demo hexapod, by numpy.

    Written from MATH.md, not with the package: ``J`` with column ``i``
    ``(u_i; (P_i - t) x u_i)``, ``u_i = P_i - B_i``; ``det_normalized =
    det J / (prod d_i L^3)``; ``polynomial N = (1 + x.x)^3 det J`` with
    ``x`` the Rodrigues parameters (the home orientation is the identity);
    ``gradient`` ``(dN/dt, dN/dx)`` by central differences of ``step``;
    ``distance = |N| / sqrt(|dN/dt|^2 + |dN/dx|^2 / L^2)``.
    """
    geometry = yaml.safe_load(DEMO_GEOMETRY.read_text())
    assert geometry['units'] == 'm'
    assert geometry['home']['orientation'] == [0.0, 0.0, 0.0, 1.0]
    base = np.array(geometry['base_points'], dtype=float)
    plat = np.array(geometry['platform_points'], dtype=float)
    length = float(geometry['characteristic_length'])

    def det_j(y):
        t = y[:3]
        points = t + plat @ _rodrigues_matrix(y[3:]).T
        u = points - base
        v = np.cross(points - t, u)
        return np.linalg.det(np.vstack([u.T, v.T])), np.linalg.norm(u, axis=1)

    def n_of(y):
        return (1.0 + y[3:] @ y[3:]) ** 3 * det_j(y)[0]

    q = np.asarray(orientation, dtype=float)
    y = np.concatenate([np.asarray(position, dtype=float), q[:3] / q[3]])
    det, legs = det_j(y)
    n = n_of(y)
    gradient = np.array([(n_of(y + step * e) - n_of(y - step * e)) / (2 * step)
                         for e in np.eye(6)])
    return {'det_j': det, 'det_normalized': det / (np.prod(legs) * length ** 3),
            'polynomial': n, 'gradient': gradient,
            'distance': abs(n) / np.sqrt(gradient[:3] @ gradient[:3]
                                         + gradient[3:] @ gradient[3:]
                                         / length ** 2)}


def fraction_det(rows):
    """Return the determinant of a square matrix of Fractions, exactly.

    Gaussian elimination in rationals (every operation exact), the first
    non-zero entry of a column as its pivot; ``rows`` is changed.  For
    the attack tests' own ``det J`` where floats are in doubt.
    """
    det = Fraction(1)
    n = len(rows)
    for k in range(n):
        pivot = next((i for i in range(k, n) if rows[i][k] != 0), None)
        if pivot is None:
            return Fraction(0)
        if pivot != k:
            rows[k], rows[pivot] = rows[pivot], rows[k]
            det = -det
        det *= rows[k][k]
        for i in range(k + 1, n):
            f = rows[i][k] / rows[k][k]
            if f:
                for j in range(k + 1, n):
                    rows[i][j] -= f * rows[k][j]
    return det


def soak_settings(examples, factor=20):
    """Hypothesis settings of the attack tests: bounded, no deadline.

    ``examples`` examples, ``factor`` times as many with
    ``FPM_GUARD_SOAK`` (:func:`soak`); the same examples every run unless
    soaking (derandomized), no example database.
    """
    from hypothesis import HealthCheck
    from hypothesis import settings
    scale = soak(1, factor)
    return settings(max_examples=examples * scale, deadline=None,
                    derandomize=scale == 1, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.data_too_large])


class ReadOnce:
    """A number whose conversion works once (a second read is an error).

    For the tests that a number handed to ``Mechanism.evaluate`` is
    converted to a float once, on every path.
    """

    def __init__(self, v):
        self.v, self.reads = v, 0

    def __float__(self):
        self.reads += 1
        if self.reads > 1:
            raise TypeError('read twice')
        return self.v


def unit_quaternion_matrix(q):
    """Return the rotation matrix of a unit quaternion ``(x, y, z, w)``.

    The usual formula as it is (not normalized here: a rotation only for a
    unit quaternion), written in the tests, independently of the package.
    """
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w),
                      2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z),
                      2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w),
                      1 - 2 * (x * x + y * y)]])


def float_bits(v):
    """Return a float's 8 bytes (signed zeros, NaN payloads), tuples too."""
    if type(v) is float:
        return struct.pack('<d', v)
    if type(v) is tuple:
        return ('tuple',) + tuple(float_bits(e) for e in v)
    return (type(v).__name__, v)


class Lazy(Mapping):
    """Named objects, each built on first use and kept.

    A module that builds its geometries when it is imported builds them in
    every pytest process that collects it, whether or not its tests run:
    this builds them in the tests that use them.
    """

    def __init__(self, builders):
        self._builders = dict(builders)
        self._built = {}

    def __getitem__(self, name):
        if name not in self._built:
            self._built[name] = self._builders[name]()
        return self._built[name]

    def __iter__(self):
        return iter(self._builders)

    def __len__(self):
        return len(self._builders)
