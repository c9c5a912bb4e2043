"""Quaternions, rotation matrices and Rodrigues parameters (numpy only).

Quaternions are in ``geometry_msgs`` order ``(qx, qy, qz, qw)``.  Rodrigues
parameters are ``x = tan(theta / 2) n`` for a rotation of angle ``theta``
about the unit axis ``n`` (Di Gregorio, Eq. 20).
"""

import math

import numpy as np

#: Smallest ``|qw|`` of a relative rotation accepted as finite Rodrigues
#: parameters: ``|x| <= 1e6``, i.e. within about 2e-6 rad of a half turn.
REPRESENTATION_TOLERANCE = 1e-6

#: The identity rotation, ``(qx, qy, qz, qw)``.
IDENTITY = (0.0, 0.0, 0.0, 1.0)

_HALF_TURN = ('Orientation is a half turn from the home orientation: the '
              'Rodrigues parameters are infinite (representation '
              'singularity).')


class InvalidPoseError(ValueError):
    """A pose that cannot be evaluated; :attr:`code` says why.

    Codes: ``shape``, ``too_large`` (a number beyond a float), ``non_finite``,
    ``zero_quaternion``, ``half_turn`` (from :mod:`fpm_guard.core.rotations`)
    and ``position_range``, ``zero_leg``, ``overflow`` (from
    :meth:`Mechanism.evaluate`).
    """

    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


class RepresentationSingularityError(InvalidPoseError):
    """A rotation at a half turn from home: the Rodrigues parameters are infinite."""

    def __init__(self, message):
        super().__init__('half_turn', message)


def normalize_quaternions(quaternions):
    """Return unit quaternions, checking shape and values.

    Parameters
    ----------
    quaternions : array-like, shape (..., 4)
        ``(qx, qy, qz, qw)``; any non-zero norm.

    Returns
    -------
    ndarray, shape (..., 4)
        Unit quaternions.

    Raises
    ------
    ValueError
        Wrong shape, a non-finite value, or a zero quaternion.
    """
    q = np.asarray(quaternions, dtype=float)
    if q.shape[-1:] != (4,):
        raise InvalidPoseError(
            'shape',
            f'Expected `orientation` to have shape (..., 4), got {q.shape}.')
    if not np.all(np.isfinite(q)):
        raise InvalidPoseError('non_finite', 'Expected a finite orientation '
                               'quaternion, got a NaN or '
                               'infinite component.')
    # Scaled by the largest component first, so that no finite quaternion
    # overflows (unit_quaternion_floats scales only a huge one).
    big = np.max(np.abs(q), axis=-1, keepdims=True)
    scaled = q / np.where(big > 0.0, big, 1.0)
    norm = np.sqrt(np.sum(scaled * scaled, axis=-1, keepdims=True))
    if np.any(norm * big < 1e-12):
        raise InvalidPoseError('zero_quaternion', 'Expected a non-zero '
                               'orientation quaternion, got a '
                               'zero one.')
    return scaled / norm


def quaternion_multiply(p, q):
    """Hamilton product ``p * q`` of quaternions ``(x, y, z, w)``, broadcast."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pv, pw = p[..., :3], p[..., 3:]
    qv, qw = q[..., :3], q[..., 3:]
    v = pw * qv + qw * pv + np.cross(pv, qv)
    w = pw * qw - np.sum(pv * qv, axis=-1, keepdims=True)
    return np.concatenate([v, w], axis=-1)


def quaternion_conjugate(q):
    """Conjugate (the inverse for unit quaternions), ``(x, y, z, w)``."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def matrix_from_quaternion(q):
    """Rotation matrices from unit quaternions.

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Unit quaternions ``(x, y, z, w)``.

    Returns
    -------
    ndarray, shape (..., 3, 3)

    Notes
    -----
    :func:`matrix_from_quaternion_floats` is the one-pose twin (the same
    expressions, the same bits).
    """
    q = np.asarray(q, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (y * y + z * z)
    r[..., 0, 1] = 2 * (x * y - z * w)
    r[..., 0, 2] = 2 * (x * z + y * w)
    r[..., 1, 0] = 2 * (x * y + z * w)
    r[..., 1, 1] = 1 - 2 * (x * x + z * z)
    r[..., 1, 2] = 2 * (y * z - x * w)
    r[..., 2, 0] = 2 * (x * z - y * w)
    r[..., 2, 1] = 2 * (y * z + x * w)
    r[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def matrix_from_rodrigues(x):
    r"""Rotation matrices from Rodrigues parameters (Eq. 20).

    .. math::

        R = \frac{2 (x x^T + [x]_\times) + (1 - x \cdot x) I}{1 + x \cdot x}

    Parameters
    ----------
    x : array-like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)

    References
    ----------
    Di Gregorio, Eq. (20).

    >>> matrix_from_rodrigues([0.0, 0.0, 1.0]).round(12)  # 90 deg about z
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    x = np.asarray(x, dtype=float)
    xx = np.sum(x * x, axis=-1)[..., None, None]
    outer = x[..., :, None] * x[..., None, :]
    skew = np.zeros(x.shape[:-1] + (3, 3))
    skew[..., 0, 1] = -x[..., 2]
    skew[..., 0, 2] = x[..., 1]
    skew[..., 1, 0] = x[..., 2]
    skew[..., 1, 2] = -x[..., 0]
    skew[..., 2, 0] = -x[..., 1]
    skew[..., 2, 1] = x[..., 0]
    return (2 * (outer + skew) + (1 - xx) * np.eye(3)) / (1 + xx)


def rodrigues_from_quaternion(q, home=IDENTITY, tolerance=REPRESENTATION_TOLERANCE,
                              errors='raise'):
    r"""Rodrigues parameters of ``q`` measured from the home orientation.

    The relative rotation is ``q_rel = conj(home) * q`` (so ``R = R_home
    R(x)``) and ``x = q_rel,v / q_rel,w`` (Eq. 20's parameters, ``x =
    tan(theta / 2) n``).  ``q`` and ``-q`` are the same rotation: the sign
    with ``qw_rel >= 0`` is taken, so a rotation "beyond" a half turn is
    read as the shorter rotation the other way round and ``|theta| <= pi``
    always.

    .. math::

        q_{rel} = \bar{h} \, q, \qquad
        x = \operatorname{sign}(q_{rel,w}) \, q_{rel,v} / |q_{rel,w}|

    Parameters
    ----------
    q : array-like, shape (..., 4)
        Unit quaternions ``(x, y, z, w)``.
    home : array-like, shape (4,) or (..., 4)
        Unit home quaternion.
    tolerance : float
        Smallest accepted ``qw_rel``.
    errors : {'raise', 'nan'}
        What a rotation within ``tolerance`` of a half turn gives: an
        exception, or NaN parameters in its row (the batched callers).

    Returns
    -------
    ndarray, shape (..., 3)

    Raises
    ------
    RepresentationSingularityError
        ``qw_rel < tolerance`` (``errors='raise'``): the rotation is (within
        ``tolerance``) a half turn from home, where the Rodrigues
        parameters are infinite.

    Notes
    -----
    :func:`rodrigues_from_quaternion_floats` is the one-pose twin: the
    same operations in the same order (the product written out
    component by component), so the same bits.

    >>> h = 0.5 ** 0.5                      # a quarter turn about z
    >>> rodrigues_from_quaternion([0.0, 0.0, h, h]).tolist()
    [0.0, 0.0, 1.0]
    """
    q = np.asarray(q, dtype=float)
    h = np.asarray(home, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    hx, hy, hz, hw = -h[..., 0], -h[..., 1], -h[..., 2], h[..., 3]
    rw = hw * w - hx * x - hy * y - hz * z
    rx = hw * x + w * hx + hy * z - hz * y
    ry = hw * y + w * hy + hz * x - hx * z
    rz = hw * z + w * hz + hx * y - hy * x
    flip = rw < 0.0
    rx, ry, rz, rw = (np.where(flip, -v, v) for v in (rx, ry, rz, rw))
    valid = rw >= tolerance
    if errors == 'raise':
        if not np.all(valid):
            raise RepresentationSingularityError(_HALF_TURN)
    elif errors != 'nan':
        raise ValueError(f"Expected errors 'raise' or 'nan', got {errors!r}.")
    with np.errstate(divide='ignore', invalid='ignore'):
        out = np.stack([rx / rw, ry / rw, rz / rw], axis=-1)
    if errors == 'nan':
        out[~valid] = np.nan
    return out


def rodrigues_from_quaternion_floats(q, home=IDENTITY,
                                     tolerance=REPRESENTATION_TOLERANCE):
    """Return :func:`rodrigues_from_quaternion` of one quaternion, in floats.

    Parameters
    ----------
    q, home : sequences of 4 floats
        Unit quaternions ``(x, y, z, w)``.
    tolerance : float

    Returns
    -------
    tuple of 3 floats

    Raises
    ------
    RepresentationSingularityError
        As :func:`rodrigues_from_quaternion`.
    """
    x, y, z, w = q
    hx, hy, hz, hw = home
    hx, hy, hz = -hx, -hy, -hz
    rw = hw * w - hx * x - hy * y - hz * z
    rx = hw * x + w * hx + hy * z - hz * y
    ry = hw * y + w * hy + hz * x - hx * z
    rz = hw * z + w * hz + hx * y - hy * x
    if rw < 0.0:
        rx, ry, rz, rw = -rx, -ry, -rz, -rw
    if not rw >= tolerance:
        raise RepresentationSingularityError(_HALF_TURN)
    return rx / rw, ry / rw, rz / rw


#: The relative rotation ``conj(home) * q`` of
#: :func:`rodrigues_from_quaternion_floats`, for code generators
#: (:func:`fpm_guard.core.jacobian.sum_lines`, which
#: :mod:`fpm_guard.core.evaluation` gives the home's literals): ``(name,
#: terms)`` with ``terms`` ``(op, (factor, factor))`` over ``hx, hy, hz``
#: (the home's vector part, negated), ``hw`` and ``x, y, z, w``; the same
#: operations in the same order as the two functions above (tested).
RELATIVE_QUATERNION_TERMS = (
    ('rw', (('+', ('hw', 'w')), ('-', ('hx', 'x')), ('-', ('hy', 'y')),
            ('-', ('hz', 'z')))),
    ('rx', (('+', ('hw', 'x')), ('+', ('w', 'hx')), ('+', ('hy', 'z')),
            ('-', ('hz', 'y')))),
    ('ry', (('+', ('hw', 'y')), ('+', ('w', 'hy')), ('+', ('hz', 'x')),
            ('-', ('hx', 'z')))),
    ('rz', (('+', ('hw', 'z')), ('+', ('w', 'hz')), ('+', ('hx', 'y')),
            ('-', ('hy', 'x')))),
)


def quaternion_from_rodrigues(x, home=IDENTITY):
    """Return unit quaternions of Rodrigues parameters measured from home.

    The inverse of :func:`rodrigues_from_quaternion`: ``q = home * (x,
    1) / sqrt(1 + x.x)``, with ``q_rel,w > 0``.

    Parameters
    ----------
    x : array-like, shape (..., 3)
    home : array-like, shape (4,)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    x = np.asarray(x, dtype=float)
    rel = np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)
    rel = rel / np.sqrt(1.0 + np.sum(x * x, axis=-1, keepdims=True))
    return quaternion_multiply(home, rel)


def matrix_from_quaternion_floats(q):
    """Return :func:`matrix_from_quaternion` of one quaternion, in floats.

    The same expressions entry by entry, so the same bits.

    Parameters
    ----------
    q : sequence of 4 floats
        A unit quaternion ``(x, y, z, w)``.

    Returns
    -------
    tuple of 3 tuples of 3 floats
        The rows of ``R``.
    """
    x, y, z, w = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))


def unit_quaternion_floats(quaternion):
    """Return one quaternion, checked and normalized, as 4 floats.

    The single-pose counterpart of :func:`normalize_quaternions` (same
    errors; the norm is taken directly, and only a quaternion too large
    to square is scaled by its largest component first, so the bits can
    differ from it in the last place).

    Raises
    ------
    InvalidPoseError
        ``shape``, ``too_large``, ``non_finite`` or ``zero_quaternion``.
    """
    try:
        x, y, z, w = map(float, quaternion)
    except (TypeError, ValueError):
        raise InvalidPoseError('shape', 'Expected `orientation` to have '
                               f'shape (4,), got {np.shape(quaternion)}.') \
            from None
    except OverflowError:
        raise InvalidPoseError('too_large', 'orientation: a number too '
                               'large for a float') \
            from None
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not norm < 1e150:
        # Overflow, or not finite: rescale by the largest component first
        # (a quaternion of any finite size is a rotation).
        if not all(map(math.isfinite, (x, y, z, w))):
            raise InvalidPoseError('non_finite', 'Expected a finite '
                                   'orientation quaternion, got a NaN '
                                   'or infinite component.')
        big = max(abs(x), abs(y), abs(z), abs(w))
        x, y, z, w = x / big, y / big, z / big, w / big
        norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 1e-12:
        raise InvalidPoseError('zero_quaternion', 'Expected a non-zero '
                               'orientation quaternion, got a '
                               'zero one.')
    return x / norm, y / norm, z / norm, w / norm


def pose_floats(quaternion, home=IDENTITY,
                tolerance=REPRESENTATION_TOLERANCE):
    """Single-pose fast path: unit quaternion, Rodrigues parameters, matrix.

    :func:`unit_quaternion_floats`, :func:`rodrigues_from_quaternion_floats`
    and :func:`matrix_from_quaternion_floats` of one quaternion (the
    guard's per-message path); same errors as the array functions.

    Returns
    -------
    (tuple of 4 floats, tuple of 3 floats, tuple of 3 tuples of 3 floats)
        ``q``, ``x`` and the rows of ``R``.
    """
    q = unit_quaternion_floats(quaternion)
    return (q, rodrigues_from_quaternion_floats(q, home, tolerance),
            matrix_from_quaternion_floats(q))
