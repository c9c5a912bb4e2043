"""The mechanism: its geometry's invariants, and evaluation of one pose or many.

Geometry files are read and validated in :mod:`fpm_guard.core.loading`;
the results are the types of :mod:`fpm_guard.core.evaluation`; the
guard's cheap step certificate is :mod:`fpm_guard.core.certificate`.
"""

import math
from typing import NamedTuple

from fpm_guard.core import _probes
from fpm_guard.core import loading as _loading
from fpm_guard.core import rotations as _rot
from fpm_guard.core import segment as _seg
from fpm_guard.core.certificate import StepCertificate
from fpm_guard.core.classify import classify as _classify_pose
from fpm_guard.core.classify import DEFAULT_TOLERANCE
from fpm_guard.core.evaluation import PoseEvaluation
from fpm_guard.core.evaluation import SegmentCheck
from fpm_guard.core.jacobian import column_lines as _column_lines
from fpm_guard.core.jacobian import columns_det as _columns_det
from fpm_guard.core.jacobian import compile_source as _compile_source
from fpm_guard.core.jacobian import det_laplace
from fpm_guard.core.jacobian import det_laplace_first_leg
from fpm_guard.core.jacobian import det_normalized as _det_normalized
from fpm_guard.core.jacobian import det_normalized_floats as \
    _det_normalized_floats
from fpm_guard.core.jacobian import elimination_lines as _elimination_lines
from fpm_guard.core.jacobian import jacobian as _jacobian
from fpm_guard.core.jacobian import minors as _minors
from fpm_guard.core.jacobian import platform_points_in_base
from fpm_guard.core.jacobian import rotation_lines as _rotation_lines
from fpm_guard.core.jacobian import sum_lines as _sum_lines
from fpm_guard.core.loading import COORDINATE_LIMIT  # noqa: F401 - API
from fpm_guard.core.loading import default_geometry_path  # noqa: F401
from fpm_guard.core.loading import geometry_dir  # noqa: F401 - API
from fpm_guard.core.loading import GEOMETRY_FILE_LIMIT  # noqa: F401 - API
from fpm_guard.core.loading import GeometryError
from fpm_guard.core.loading import LENGTH_FACTORS
from fpm_guard.core.loading import SIZE_LIMIT
from fpm_guard.core.polynomial import build_coefficients
from fpm_guard.core.polynomial import coefficient_bounds
from fpm_guard.core.polynomial import distance as _distance
from fpm_guard.core.polynomial import POSITION_DEGREE
from fpm_guard.core.polynomial import ROTATION_DEGREE
from fpm_guard.core.polynomial import SingularityPolynomial
from fpm_guard.core.polynomial import TOTAL_DEGREE
from fpm_guard.core.rotations import InvalidPoseError
import numpy as np

_points = _loading._points
_vector = _loading._vector

#: Joint centres closer than this fraction of the mechanism's size coincide.
COINCIDENCE_TOLERANCE = 1e-6

#: A geometry whose ``|det J_n|`` (with the default characteristic length,
#: the platform's radius) stays below this at every one of the seeded probe
#: poses is refused as architecture-singular.
ARCHITECTURE_TOLERANCE = 1e-10

#: Positions farther than this many mechanism sizes from the base frame's
#: origin are refused: every figure of such a pose (the polynomial, its
#: gradient, det J) then provably stays finite.
POSITION_RANGE = 1e6

# Rounding model of det J from plain-float columns (moments divided by L)
# and pivoted elimination (see docs/safety.md): per leg, the column's error
# relative to its norm is at most _GE_COLUMN K d_max / d_i + _POINT_ROUNDING
# |a_i|_1 / L + _LEG_ROUNDING (|t|_1 + |a_i|_1 + |B_i|_1) (1 + |a_i| / L) /
# d_i, with K = max_i sqrt(1 + |a_i|^2 / L^2).
_GE_COLUMN = 1.1e-13
_POINT_ROUNDING = 4e-15
_LEG_ROUNDING = 1e-14


class RoundingModel(NamedTuple):
    r"""The constants of :meth:`Mechanism.evaluate`'s rounding bound.

    Per geometry, computed once (derivation: docs/safety.md, "det J at one
    pose").  With the leg lengths ``d_i`` of a pose, ``reach = |t_1| +
    |t_2| + |t_3|`` and ``s = 1 + x.x``:

    .. math::

        \rho = e_{base} + \frac{e_{elim} \max_i d_i + e_{metre} \,
                reach + e_{leg}}{\min_i d_i}

        |N_{computed} - N| \le \left(e_{scale} \prod_i d_i \,
            \mathrm{expm1}(2.02 \rho) + 1.1 \cdot 10^{-15}
            |\det J|\right) s^3

    (infinite where ``rho > 0.01``).  ``rho`` bounds the sum over the legs
    of each column's relative error, in the frame where the moments are
    divided by ``L``.
    """

    #: ``sum_i 4e-15 |a_i|_1 / L`` (unit-free): the rounding of the
    #: columns from the rounded rotation matrix, the part independent of
    #: the pose.
    error_base: float
    #: ``6 * 1.1e-13 * max_i sqrt(1 + |a_i|^2 / L^2)`` (unit-free): the
    #: pivoted elimination's error in a leg's row, per unit of
    #: ``d_max / d_i``.
    error_elimination: float
    #: ``sum_i 1e-14 (1 + |a_i| / L)`` (unit-free): the rounding of ``u_i =
    #: t + R a_i - B_i`` per metre of ``reach``, per metre of ``d_min``.
    error_per_metre: float
    #: ``sum_i 1e-14 (1 + |a_i| / L) (|a_i|_1 + |B_i|_1)`` (metres): the
    #: same from the geometry's own coordinates.
    error_per_leg: float
    #: ``prod_i sqrt(1 + |a_i|^2 / L^2) L^3 (1 + 1e-12) (1 + 1e-13)``
    #: (metres^3): Hadamard's bound, ``prod_i ||(u_i; v_i / L)|| L^3 <=
    #: error_scale prod_i d_i``, with the rounding of ``s^3``.
    error_scale: float
    #: ``L ** 3`` (metres^3), the denominator of ``det J_n`` with the legs'
    #: product.
    length_cubed: float


def _floats(value, size, name):
    """``value`` as a list of ``size`` finite floats (the fast path)."""
    try:
        out = list(map(float, value))
    except (TypeError, ValueError):
        raise InvalidPoseError('shape', f'{name}: expected {size} numbers') \
            from None
    except OverflowError:
        raise InvalidPoseError('too_large', f'{name}: a number too large '
                               'for a float') from None
    if len(out) != size:
        raise InvalidPoseError('shape', f'Expected `{name}` to have shape '
                               f'({size},), got ({len(out)},).')
    if not all(map(math.isfinite, out)):
        raise InvalidPoseError('non_finite', f'{name}: expected finite '
                               'numbers, got NaN or infinity')
    return out


def _clusters(points, tol):
    labels = []
    for i, p in enumerate(points):
        for j in range(i):
            if np.linalg.norm(p - points[j]) <= tol:
                labels.append(labels[j])
                break
        else:
            labels.append(i)
    return labels


def _reference(mech, position, orientation):
    """Return :meth:`Mechanism.evaluate` by its definition (no generated code).

    Where the generated evaluation hands a pose over: the position's copy
    and checks (:func:`_floats`), then
    :meth:`Mechanism._evaluate_reference`.
    """
    return mech._evaluate_reference(tuple(_floats(position, 3, 'position')),
                                    orientation)


def _absolute(v):
    """``|v|`` as an expression without a call (see :func:`_evaluate_source`)."""
    return f'({v} if {v} >= 0.0 else -{v})'


def _evaluate_source(mech):
    """Source of ``evaluate(mech, position, orientation, floats=False)``.

    :meth:`Mechanism._evaluate_reference` after :func:`_floats` of the
    position, written out for this mechanism's constants: the joint
    centres, the home quaternion, the shortest leg, ``L^3`` and the
    rounding model as literals (``repr`` of a float reads back exactly);
    the quaternion's normalization, its Rodrigues parameters from home and
    its matrix (the expressions of :mod:`fpm_guard.core.rotations`), the
    columns and the leg lengths (:func:`fpm_guard.core.jacobian.
    column_lines`), the pivoted elimination
    (:func:`fpm_guard.core.jacobian.elimination_lines`), the zero leg
    test, ``det J_n``, the rounding bound and the
    :class:`PoseEvaluation`: the same operations in the same order, so the
    same bits (tested, ``test/test_evaluate_fused.py``).  Every pose it
    does not finish (a position or an orientation that is not a tuple, a
    list or an array of numbers, a quaternion to rescale, zero or not
    finite, a half turn, a position out of range or not finite, a zero
    pivot column, a zero leg, an overflow, ``rho > 0.01``) goes to
    :func:`_reference`, which starts again and so gives its result or its
    exception: with the position and the orientation as they came where
    they were not read yet, else as the floats read (for which
    :func:`_reference` reads the same floats, with the same checks and
    messages), so that no number is converted twice, except the numbers
    of a sequence whose conversion fails (read again by
    :func:`_reference`, for its message); a sequence of the wrong length
    and any other iterable go to :func:`_reference` unread.  With
    ``floats`` (the forward kinematics' iterates) the position and the
    orientation must be tuples of 3 and 4 floats, the position finite:
    they are taken without a copy (for such tuples the copy is the same
    floats).

    ``|v|`` is written as ``v if v >= 0.0 else -v`` (no call): it differs
    from ``abs(v)`` only for ``v = -0.0``, where no comparison and no sum
    here sees the difference (``reach`` is only compared and added,
    times a constant, to ``e_elim d_max > 0``; ``1.1e-15 |det|`` is added
    to a product of non-negative factors, which is not -0.0), and for the
    sign of a NaN, which no comparison sees.  ``min`` and ``max`` of the
    leg lengths are written as comparisons in their order.
    """
    home = mech._home
    hx, hy, hz = (-float(v) for v in home[:3])
    hw = float(home[3])
    model = mech._rounding_model
    lines = ['def evaluate(mech, position, orientation, floats=False):']

    def add(line):
        lines.append('    ' + line)
    # A pose handed over before the position is read is handed as it came;
    # after, as the floats read (their _floats is the same floats, checks
    # and messages), so no number is read twice; so is the orientation
    # once read (unit_quaternion_floats of them: the same floats).
    unread = 'return reference(mech, position, orientation)'
    read = 'return reference(mech, t, orientation)'
    hand = 'return reference(mech, t, (ox, oy, oz, ow))'
    add('if floats:           # tuples of 3 and 4 floats: taken as they are')
    add('    t = position')
    add('    t1, t2, t3 = t')
    add('    ox, oy, oz, ow = orientation')
    add('else:                # the position as _floats copies it')
    add('    kind = type(position)')
    add('    if kind is not tuple and kind is not list and '
        'kind is not ndarray:')
    add(f'        {unread}')
    add('    if (kind is ndarray and position.shape != (3,)) or (')
    add('            kind is not ndarray and len(position) != 3):')
    add(f'        {unread}')                # a wrong shape: unread
    add('    try:')
    add('        t1, t2, t3 = map(float, position)')
    add('    except (TypeError, ValueError, OverflowError):')
    add(f'        {unread}')
    add('    t = (t1, t2, t3)')
    add('reach = ' + ' + '.join(_absolute(v) for v in ('t1', 't2', 't3')))
    add('if not reach <= mech.position_limit:      # NaN and inf too')
    add(f'    {read}')
    # rotations.unit_quaternion_floats without its rare paths
    add('if not floats:')
    add('    kind = type(orientation)')
    add('    if kind is not tuple and kind is not list and '
        'kind is not ndarray:')
    add(f'        {read}')
    add('    if (kind is ndarray and orientation.shape != (4,)) or (')
    add('            kind is not ndarray and len(orientation) != 4):')
    add(f'        {read}')                # a wrong shape: unread
    add('    try:')
    add('        ox, oy, oz, ow = map(float, orientation)')
    add('    except (TypeError, ValueError, OverflowError):')
    add(f'        {read}')
    add('norm = sqrt(ox * ox + oy * oy + oz * oz + ow * ow)')
    add('if not 1e-12 <= norm < 1e150:')
    add(f'    {hand}')
    add('x, y, z, w = ox / norm, oy / norm, oz / norm, ow / norm')
    # rotations.rodrigues_from_quaternion_floats, home's literals
    # (identity home: rw = w and rx = x ... where not zero, sum_lines)
    _sum_lines(add, 'rw', [('+', (hw, 'w')), ('-', (hx, 'x')),
                           ('-', (hy, 'y')), ('-', (hz, 'z'))])
    _sum_lines(add, 'rx', [('+', (hw, 'x')), ('+', ('w', hx)),
                           ('+', (hy, 'z')), ('-', (hz, 'y'))])
    _sum_lines(add, 'ry', [('+', (hw, 'y')), ('+', ('w', hy)),
                           ('+', (hz, 'x')), ('-', (hx, 'z'))])
    _sum_lines(add, 'rz', [('+', (hw, 'z')), ('+', ('w', hz)),
                           ('+', (hx, 'y')), ('-', (hy, 'x'))])
    add('if rw < 0.0:')
    add('    rx, ry, rz, rw = -rx, -ry, -rz, -rw')
    add(f'if not rw >= {float(_rot.REPRESENTATION_TOLERANCE)!r}:')
    add(f'    {hand}')
    add('g0, g1, g2 = rx / rw, ry / rw, rz / rw')
    _rotation_lines(add)
    _column_lines(add, mech._legs)
    _elimination_lines(add, hand, width=6)
    add('short = d0')
    for i in range(1, 6):
        add(f'if d{i} < short:')
        add(f'    short = d{i}')
    add(f'if not short > {float(mech._short_leg)!r}:')
    add(f'    {hand}')
    add('big = d0')
    for i in range(1, 6):
        add(f'if d{i} > big:')
        add(f'    big = d{i}')
    add('sq = 1.0 + g0 * g0 + g1 * g1 + g2 * g2')
    add('s3 = sq * sq * sq')
    add('prod = d0 * d1 * d2 * d3 * d4 * d5')
    add(f'det_n = det / (prod * {float(model.length_cubed)!r})')
    add(f'rho = {float(model.error_base)!r} + ('
        f'{float(model.error_elimination)!r} * big + '
        f'{float(model.error_per_metre)!r} * reach + '
        f'{float(model.error_per_leg)!r}) / short')
    add('if rho > 0.01:')
    add(f'    {hand}')
    add(f'error = ({float(model.error_scale)!r} * prod * expm1(2.02 * rho) '
        f'+ 1.1e-15 * {_absolute("det")}) * s3')
    add('polynomial = det * s3')
    add(f'size = {_absolute("polynomial")}')
    add(f'if not {_absolute("det_n")} + size + error < inf:   # NaN too')
    add(f'    {hand}')
    add('return PoseEvaluation(mech, t, (x, y, z, w), (g0, g1, g2), '
        'polynomial, det, det_n, (d0, d1, d2, d3, d4, d5), error, '
        'size > error)')
    return '\n'.join(lines) + '\n'


class Mechanism:
    """A 6-6 fully-parallel mechanism or one of its m-n variants.

    Parameters
    ----------
    base_points : array-like, shape (6, 3)
        Base joint centres ``B_i`` in the base frame, metres.
    platform_points : array-like, shape (6, 3)
        Platform joint centres ``a_i`` in the platform frame, metres.
    home_position : array-like, shape (3,), optional
        A typical working pose, default ``(0, 0, 0)``: legs must not vanish
        there, and the architecture-singularity probe poses lie around it.
    home_orientation : array-like, shape (4,), optional
        ``(qx, qy, qz, qw)``; Rodrigues parameters are measured from it.
    characteristic_length : float, optional
        ``L`` of the normalized margins; default: the platform radius (the
        largest distance of a platform joint centre from their centroid),
        or the base radius for a platform of one point.
    name : str, optional
    limits : fpm_guard.core.limits.Limits, optional
        Leg strokes, joint angles, workspace and step limits; None: only
        singularities are guarded.

    Raises
    ------
    GeometryError
        Bad shapes or values, two legs joining the same pair of points, a
        leg of zero length at home, or an architecture singularity.

    >>> m = Mechanism.from_file(default_geometry_path())
    >>> m.mechanism_type
    '6-6'
    """

    def __init__(self, base_points, platform_points, home_position=None,
                 home_orientation=None, characteristic_length=None,
                 name='mechanism', limits=None):
        self.name = str(name)
        #: The admissible motion (:mod:`fpm_guard.core.limits`), or None.
        self.limits = limits
        self.base_points = _points(base_points, 'base_points')
        self.platform_points = _points(platform_points, 'platform_points')
        size = max(np.max(np.linalg.norm(
            self.base_points - self.base_points.mean(0), axis=1)),
            np.max(np.linalg.norm(
                self.platform_points - self.platform_points.mean(0), axis=1)))
        if size <= 0.0:
            raise GeometryError('base_points, platform_points: all joint '
                                'centres coincide')
        if not size >= SIZE_LIMIT:
            raise GeometryError(f'base_points, platform_points: the joint '
                                f'centres lie within {size:g} m of their '
                                f'centroids, less than {SIZE_LIMIT:g} m')
        tol = COINCIDENCE_TOLERANCE * size
        self.coincidence_tolerance = tol
        base_labels = _clusters(self.base_points, tol)
        plat_labels = _clusters(self.platform_points, tol)
        for i in range(6):
            for j in range(i):
                if base_labels[i] == base_labels[j] and \
                        plat_labels[i] == plat_labels[j]:
                    raise GeometryError(
                        f'legs {j + 1} and {i + 1} join the same pair of '
                        'points (base_points and platform_points rows '
                        'coincide)')
        self.mechanism_type = f'{len(set(base_labels))}-{len(set(plat_labels))}'
        try:
            self.home_position = (np.zeros(3) if home_position is None else
                                  _vector(home_position, 3, 'home.position'))
            self.home_orientation = _rot.normalize_quaternions(
                [0.0, 0.0, 0.0, 1.0] if home_orientation is None
                else _vector(home_orientation, 4, 'home.orientation'))
        except ValueError as e:
            raise GeometryError(str(e)) from None
        self.home_rotation = _rot.matrix_from_quaternion(self.home_orientation)
        # Read-only: the caches built from them (the polynomial, the leg
        # kernels, the forward kinematics' constants) would otherwise go
        # on answering for the old joint centres after an in-place change.
        for name in self._FROZEN:
            getattr(self, name).setflags(write=False)
        self._home = tuple(float(v) for v in self.home_orientation)
        radius = np.max(np.linalg.norm(
            self.platform_points - self.platform_points.mean(0), axis=1))
        #: The default characteristic length (the platform's radius, or the
        #: size where the platform joints coincide): the architecture
        #: check's scale, whatever ``characteristic_length`` is given.
        self._default_length = float(radius if radius > tol else size)
        if characteristic_length is None:
            characteristic_length = self._default_length
        try:
            length = float(characteristic_length)
        except (TypeError, ValueError):
            raise GeometryError('characteristic_length: expected a positive '
                                'number') from None
        if not np.isfinite(length) or length <= 0.0:
            raise GeometryError('characteristic_length: expected a positive '
                                f'number, got {characteristic_length}')
        low, high = LENGTH_FACTORS
        if not low * size <= length <= high * size:
            raise GeometryError(f'characteristic_length: expected {low:g} to '
                                f'{high:g} times the size of the mechanism '
                                f'({size:g} m), got {length:g} m')
        self.characteristic_length = length
        home_legs = np.linalg.norm(
            platform_points_in_base(self.home_position,
                                    self.home_rotation,
                                    self.platform_points)
            - self.base_points, axis=1)
        short = np.flatnonzero(home_legs <= tol)
        if short.size:
            raise GeometryError(f'leg {short[0] + 1} has zero length at the '
                                'home pose')
        # Plain-float geometry of the per-pose path (evaluate).
        self._legs = tuple(zip(map(tuple, self.platform_points.tolist()),
                               map(tuple, self.base_points.tolist())))
        self._length_cubed = length ** 3
        self._columns_det = None        # compiled for _legs on first use
        self._fused_evaluate = None     # evaluate's, on its first call
        self.size = float(size)
        self.position_limit = POSITION_RANGE * max(size, length)
        self._short_leg = tol
        # The rounding model of evaluate() (docs/safety.md), per leg; the
        # public view is rounding_model.
        a_norm = np.linalg.norm(self.platform_points, axis=1)
        a_one = np.abs(self.platform_points).sum(axis=1)
        b_one = np.abs(self.base_points).sum(axis=1)
        self._error_base = float(np.sum(_POINT_ROUNDING * a_one / length))
        # The elimination runs on J^T (legs as rows): its error in a leg's
        # row scales with the largest entries of every column, so with the
        # longest leg over the leg's own length.
        self._error_elimination = 6.0 * _GE_COLUMN * float(np.max(np.sqrt(
            1.0 + (a_norm / length) ** 2)))
        k = _LEG_ROUNDING * (1.0 + a_norm / length)
        self._error_per_metre = float(np.sum(k))
        self._error_per_leg = float(np.sum(k * (a_one + b_one)))
        #: ``prod_i ||(u_i; v_i / L)|| <= prod_i d_i * column_factor``.
        self._column_factor = float(np.prod(np.sqrt(
            1.0 + (a_norm / length) ** 2)) * (1.0 + 1e-12))
        #: The bound's constant factor: L^3 and the rounding of s^3.
        self._error_scale = self._column_factor * length ** 3 * (1 + 1e-13)
        self._rounding_model = RoundingModel(
            self._error_base, self._error_elimination, self._error_per_metre,
            self._error_per_leg, self._error_scale, self._length_cubed)
        #: ``|N|`` of a pose with ``|det J_n| = 1`` and home leg lengths.
        self.polynomial_scale = float(np.prod(home_legs) * length ** 3)
        self.polynomial = SingularityPolynomial(
            build_coefficients(self.base_points, self.platform_points,
                               self.home_rotation),
            coefficient_bounds(self.base_points, self.platform_points,
                               self.home_rotation))
        if not np.all(np.isfinite(self.polynomial.coefficients)) or \
                not np.all(np.isfinite(self.polynomial.error)):
            raise GeometryError('base_points, platform_points: the '
                                'singularity polynomial overflows floating '
                                'point (coordinates too large)')
        self._check_architecture()

    #: What :meth:`__getstate__` leaves out: compiled code, rebuilt on
    #: first use (functions cannot be pickled).
    _COMPILED = ('_columns_det', '_fused_evaluate')

    #: The arrays kept read-only (see :meth:`__init__`).
    _FROZEN = ('base_points', 'platform_points', 'home_position',
               'home_orientation', 'home_rotation')

    def __getstate__(self):
        """Return the state to pickle or copy: without compiled code."""
        state = self.__dict__.copy()
        for name in self._COMPILED:
            state[name] = None
        return state

    def __setstate__(self, state):
        """Restore a pickled or copied mechanism; its arrays read-only."""
        self.__dict__.update(state)
        for name in self._FROZEN:
            getattr(self, name).setflags(write=False)

    @property
    def rounding_model(self):
        """Return the constants of :meth:`evaluate`'s rounding bound.

        A read-only :class:`RoundingModel`; what each field bounds is
        documented there.  Batched code that must reproduce :meth:`evaluate` bit for
        bit reads them here.
        """
        return self._rounding_model

    # -- construction -----------------------------------------------------
    @classmethod
    def from_dict(cls, data, source='geometry'):
        """Build from a parsed geometry mapping (see :meth:`from_file`).

        Every value is checked before the mechanism is built
        (:func:`fpm_guard.core.loading.mechanism_from_dict`).
        """
        return _loading.mechanism_from_dict(cls, data, source)

    @classmethod
    def from_file(cls, path=None):
        """Load a YAML geometry file; None loads the bundled demo hexapod.

        Keys: ``name``, ``base_points`` (6 rows), ``platform_points`` (6
        rows), optional ``home`` (``position``, ``orientation``),
        ``characteristic_length`` and ``units`` (``m``, ``cm`` or ``mm``;
        converted to metres); the limits of a file are in
        :mod:`fpm_guard.core.loading`.
        """
        return cls.from_dict(*_loading.read_geometry(path))

    def _check_architecture(self):
        # 32 poses near home, drawn once from default_rng(12345), within
        # 0.3 default lengths of it (not L: an L far from the geometry's
        # scale put them at home, or where every leg is long)
        length = self.characteristic_length
        scale = self._default_length
        pos = self.home_position + np.array(_probes.OFFSETS) * scale
        axis = np.array(_probes.AXES)
        n = len(axis)
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        half = np.array(_probes.HALF_ANGLES)
        rel = np.concatenate([axis * np.sin(half), np.cos(half)], axis=1)
        quat = _rot.quaternion_multiply(self.home_orientation, rel)
        batch = self.evaluate_batch(pos, quat)
        # det J_n with the default length for L (det J / (prod d_i
        # scale^3)), the same for any L given: det J_n over L^3 itself
        # passed the rounding noise of a singular geometry for an L far
        # below the default and refused a sound one far above it.  With
        # the default L, (L / scale)^3 is 1.0 and this is det J_n.
        measure = np.abs(batch['det_normalized']) * (length / scale) ** 3
        if np.all(~(measure > ARCHITECTURE_TOLERANCE)):
            raise GeometryError(
                'architecture singularity: det J vanishes at every pose of '
                f'this {self.mechanism_type} geometry (|det J_n| < '
                f'{ARCHITECTURE_TOLERANCE:g} at {n} probe poses, L the '
                "platform's radius)")

    # -- evaluation -------------------------------------------------------
    def rodrigues(self, orientation):
        """Rodrigues parameters of a quaternion, measured from home."""
        q = _rot.normalize_quaternions(orientation)
        return _rot.rodrigues_from_quaternion(q, self.home_orientation)

    def rotation(self, rodrigues):
        """``R = R_home R(x)`` for Rodrigues parameters, (..., 3, 3)."""
        return self.home_rotation @ _rot.matrix_from_rodrigues(rodrigues)

    def points(self, position, orientation):
        """Platform joint centres in the base frame, (..., 6, 3)."""
        q = _rot.normalize_quaternions(orientation)
        return platform_points_in_base(
            position, _rot.matrix_from_quaternion(q), self.platform_points)

    def jacobian(self, position, orientation, reference=None):
        """``J`` (6x6) with moments about ``reference`` (default: ``t``)."""
        t = _vector(position, 3, 'position')
        p = self.points(t, orientation)
        return _jacobian(p, self.base_points,
                         t if reference is None else reference)

    def det(self, position, orientation, method='lu'):
        """``det J`` by ``'lu'``, ``'eq8'`` or ``'eq10'`` (about P_1)."""
        t = _vector(position, 3, 'position')
        p = self.points(t, orientation)
        if method == 'lu':
            return float(np.linalg.det(_jacobian(p, self.base_points, t)))
        if method == 'eq8':
            return float(det_laplace(_jacobian(p, self.base_points, t)))
        if method == 'eq10':
            return float(det_laplace_first_leg(
                _jacobian(p, self.base_points, p[0])))
        raise ValueError(f"Expected method 'lu', 'eq8' or 'eq10', got "
                         f'{method!r}.')

    def minors(self, position, orientation, reference=None):
        """Third-order minors ``(u_ijk, v_lmn)`` (Eq. 9); see :meth:`det`."""
        return _minors(self.jacobian(position, orientation, reference))

    def evaluate(self, position, orientation):
        """Evaluate one pose.

        Parameters
        ----------
        position : array-like, shape (3,)
            Platform-frame origin in the base frame, metres.
        orientation : array-like, shape (4,)
            ``(qx, qy, qz, qw)``; normalized here.

        Returns
        -------
        PoseEvaluation

        Raises
        ------
        ValueError
            Bad shape, non-finite values, a zero quaternion.
        RepresentationSingularityError
            The orientation is a half turn from home.
        """
        fused = self._fused_evaluate
        if fused is None:
            fused = self._compile_evaluate()
        return fused(self, position, orientation)

    def _evaluate(self, t, orientation):
        """Return :meth:`evaluate` of a position given as 3 finite floats.

        ``t`` a tuple of 3 finite floats (the forward kinematics' iterates):
        the same function, the same bits.
        """
        fused = self._fused_evaluate
        if fused is None:
            fused = self._compile_evaluate()
        return fused(self, t, orientation)

    def _compile_evaluate(self):
        """Compile :func:`_evaluate_source` for this mechanism; return it."""
        fused = self._fused_evaluate = _compile_source(
            _evaluate_source(self), 'evaluate',
            {'sqrt': math.sqrt, 'expm1': math.expm1, 'inf': math.inf,
             'tuple': tuple, 'list': list, 'ndarray': np.ndarray,
             'PoseEvaluation': PoseEvaluation, 'reference': _reference})
        return fused

    def _evaluate_reference(self, t, orientation):
        """Return :meth:`evaluate` of 3 finite floats ``t``: the definition.

        The computation that the generated function of
        :func:`_evaluate_source` (what :meth:`evaluate` runs) writes out,
        bit for bit (tested); that function hands every pose it does not
        finish itself (a quaternion to rescale, zero or not finite, a
        half turn, a position out of range, a zero leg, a zero pivot
        column, an overflow, ``rho > 0.01``) to this one, so that every
        message comes from here.
        """
        t1, t2, t3 = t
        reach = abs(t1) + abs(t2) + abs(t3)
        if not reach <= self.position_limit:
            raise InvalidPoseError(
                'position_range',
                f'position ({t1:.6g}, {t2:.6g}, {t3:.6g}) is out '
                f'of range (|t_1| + |t_2| + |t_3| <= '
                f'{self.position_limit:.3g} m, '
                f'{POSITION_RANGE:g} mechanism sizes)')
        q, x, r = _rot.pose_floats(orientation, self._home)
        # N = (1 + x.x)^3 det J (Di Gregorio, section 3.3), det J by
        # pivoted elimination in plain floats: the polynomial's own value to
        # round-off (tested), at a fraction of numpy's per-call cost.  The
        # polynomial gives the gradient, on demand.
        fused = self._columns_det
        if fused is None:
            fused = self._columns_det = _columns_det(self._legs)
        det, lengths = fused(t, r)      # columns_floats, det_floats: fused
        short = min(lengths)
        if not short > self._short_leg:
            leg = lengths.index(short) + 1
            raise InvalidPoseError(
                'zero_leg', f'leg {leg} has zero length at the commanded '
                f'pose (|P_{leg} - B_{leg}| = {short:.3g} m): the leg forces '
                'are undefined there')
        s = 1.0 + x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
        s3 = s * s * s
        prod = math.prod(lengths)
        det_n = _det_normalized_floats(det, prod, self._length_cubed)
        # Rounding bound (docs/safety.md), derived with the moments divided
        # by L (the elimination runs on J^T, legs as rows, and makes the
        # same choices whatever the scale of its moment columns): the rows'
        # relative errors sum to at most rho (the shortest leg for every
        # leg's 1/d_i), and |det(A + E) - det A| <= prod ||a_i|| (prod (1 +
        # rho_i) - 1), times L^3.
        rho = self._error_base + (self._error_elimination * max(lengths)
                                  + self._error_per_metre * reach
                                  + self._error_per_leg) / short
        polynomial = det * s3
        if rho > 0.01:
            # Rounding could be anything here: no bound (and expm1 would
            # overflow once rho exceeds about 351).
            error, bounded = math.inf, 0.0
        else:
            error = bounded = (self._error_scale * prod
                               * math.expm1(2.02 * rho)
                               + 1.1e-15 * abs(det)) * s3
        if not abs(det_n) + abs(polynomial) + bounded < math.inf:  # NaN too
            raise InvalidPoseError(
                'overflow', 'the pose overflows floating point (det J = '
                f'{det:.3g}, N = {polynomial:.3g})')
        return PoseEvaluation(self, t, q, x, polynomial, det, det_n,
                              tuple(lengths), error, abs(polynomial) > error)

    def evaluate_batch(self, positions, orientations):
        """Evaluate many poses.

        Parameters
        ----------
        positions : array-like, shape (n, 3)
        orientations : array-like, shape (n, 4)

        Returns
        -------
        dict of ndarray
            ``det_j``, ``det_normalized``, ``distance``, ``polynomial`` (n,),
            ``gradient`` (n, 6), ``rodrigues`` (n, 3), ``leg_lengths``
            (n, 6) and ``valid`` (n,): False at the representation
            singularity, where the other fields are NaN.
        """
        t = np.asarray(positions, dtype=float)
        if t.ndim != 2 or t.shape[1] != 3:
            raise ValueError('Expected `positions` to have shape (n, 3), got '
                             f'{t.shape}.')
        if not np.all(np.isfinite(t)):
            raise ValueError('positions: expected finite numbers, got NaN '
                             'or infinity')
        q = _rot.normalize_quaternions(orientations)
        if q.shape != (t.shape[0], 4):
            raise ValueError('Expected `orientations` to have shape '
                             f'({t.shape[0]}, 4), got {q.shape}.')
        x = _rot.rodrigues_from_quaternion(q, self.home_orientation,
                                           errors='nan')
        valid = ~np.isnan(x[:, 0])
        n = t.shape[0]
        r = _rot.matrix_from_quaternion(q)
        # legs u_i = t + R a_i - B_i as (n, 3, 6): one BLAS product for R a_i
        u = (r.reshape(-1, 3) @ self.platform_points.T).reshape(n, 3, 6)
        u += (t[:, :, None] - self.base_points.T)
        d = np.sqrt(np.einsum('npi,npi->ni', u, u))
        value, grad = self.polynomial.value_and_gradient(t, x)
        s = 1.0 + np.einsum('ni,ni->n', x, x)
        det = value / (s * s * s)
        length = self.characteristic_length
        det_n = _det_normalized(det, d, length)
        distance = _distance(value, grad, length)
        distance[~valid] = np.nan
        return {'det_j': det, 'det_normalized': det_n, 'distance': distance,
                'polynomial': value, 'gradient': grad, 'rodrigues': x,
                'leg_lengths': d, 'valid': valid}

    def classify(self, position, orientation,
                 tolerance=DEFAULT_TOLERANCE):
        """Geometric conditions, rank and twist at a pose.

        See :mod:`fpm_guard.core.classify` for what ``tolerance`` bounds.
        """
        t = _vector(position, 3, 'position')
        return _classify_pose(self.points(t, orientation),
                              self.base_points, t,
                              self.characteristic_length, tolerance)

    def segment(self, start, end, samples=65):
        """Exact check of the straight segment between two poses.

        The segment is linear in the position and in the Rodrigues
        parameters (measured from home); the answer is the guard's
        (:meth:`check_step`), every crossing and touch listed.

        Parameters
        ----------
        start, end : tuple of (array-like (3,), array-like (4,))
            ``(position, orientation)`` of each end.
        samples : int
            Points at which ``|det J_n| = |N(s)| / ((1 + x.x)^3 prod d_i
            L^3)`` is sampled for ``min_abs_det_normalized`` (the crossings
            themselves are exact; the crossings are added to the samples).

        Returns
        -------
        SegmentCheck

        Raises
        ------
        ValueError
            An end that :meth:`evaluate` refuses.
        """
        a = self.evaluate(*start)
        b = self.evaluate(*end)
        check = self.check_step(a, b, first_only=False)
        coeffs = _seg.monomial(self.polynomial.along(a.t, a.x, b.t, b.x)[0])
        roots = np.array(check.crossings, dtype=float)
        touches = np.array(check.touches, dtype=float)
        s = np.unique(np.concatenate([np.linspace(0.0, 1.0, samples),
                                      roots, touches]))
        det_n = self._det_normalized_line(coeffs, a.position, b.position,
                                          a.rodrigues, b.rodrigues, s)
        return SegmentCheck(coeffs, roots, check.status == 'on_locus',
                            float(np.min(np.abs(det_n))), check.status,
                            touches)

    def check_step(self, start, end, first_only=True, certificate=None):
        """Prove the straight step between two evaluated poses safe, or not.

        The guard's check, the same for the node, ``segment`` and
        ``trajectory``: the cheap box certificate (:meth:`step_certified`)
        first, then the exact sign test of ``N(s)`` with rounding bounds
        (:meth:`crossings`).

        Parameters
        ----------
        start, end : PoseEvaluation
        first_only : bool
            Stop at the first unsafe place (the guard) or list them all.
        certificate : StepCertificate, optional
            The caller's (with its cache of box bounds); default: a
            one-off one.

        Returns
        -------
        fpm_guard.core.segment.SignCheck
            ``status == 'clear'`` exactly when ``det J`` provably keeps one
            strict sign along the whole segment.
        """
        a, b = start.polynomial, end.polynomial
        if certificate is None:
            certificate = StepCertificate(self.polynomial,
                                          self.characteristic_length)
        if start.certain and end.certain and (a > 0.0) == (b > 0.0) and \
                certificate(start.t, start.x, end.t, end.x,
                            max(abs(a) - start.polynomial_error,
                                abs(b) - end.polynomial_error)):
            return _seg.CLEAR_POSITIVE if b > 0.0 else _seg.CLEAR_NEGATIVE
        return self.crossings(start.t, start.x, end.t, end.x, first_only)[1]

    def crossings(self, ta, xa, tb, xb, first_only=False):
        """Exact sign test of ``N`` along the segment ``(ta, xa) -> (tb, xb)``.

        The coefficients of ``N(s)`` come from substituting the segment
        into the polynomial (:meth:`SingularityPolynomial.along`), with
        bounds on their rounding; :func:`fpm_guard.core.segment.
        sign_on_unit_interval` decides the sign.

        Parameters
        ----------
        ta, xa, tb, xb : sequences of 3 floats
            Positions and Rodrigues parameters (from home) of the ends.

        Returns
        -------
        (ndarray (10,), SignCheck)
            Bernstein coefficients of ``N(s)`` on [0, 1] and the decision.
        """
        coeffs, bounds = self.polynomial.along(ta, xa, tb, xb)
        return coeffs, _seg.sign_on_unit_interval(coeffs, bounds, first_only)

    def step_certified(self, ta, xa, tb, xb, anchor):
        """Prove cheaply that ``N`` has no zero on a short segment.

        A one-off :class:`fpm_guard.core.certificate.StepCertificate` (no
        cache); a stream of steps should keep one of its own (the guard
        does).  True only when no zero is possible.
        """
        return StepCertificate(self.polynomial, self.characteristic_length)(
            ta, xa, tb, xb, anchor)

    def _det_normalized_line(self, coeffs, ta, tb, xa, xb, s):
        """``det J_n`` along the segment from ``N(s)`` (no factorization)."""
        t = ta + s[:, None] * (tb - ta)
        x = xa + s[:, None] * (xb - xa)
        p = t[:, None, :] + np.einsum('npq,iq->nip', self.rotation(x),
                                      self.platform_points)
        legs = p - self.base_points
        d = np.sqrt(np.einsum('nij,nij->ni', legs, legs))
        scale = (1.0 + np.einsum('ni,ni->n', x, x)) ** 3
        return _det_normalized(_seg.evaluate_polynomial(coeffs, s) / scale,
                               d, self.characteristic_length)

    def info(self):
        """Summarize: name, type, L, home pose, the number of terms of ``N``.

        ``polynomial_terms`` counts the non-zero terms (coefficient times
        monomial, :meth:`SingularityPolynomial.terms`).
        """
        return {'name': self.name, 'mechanism_type': self.mechanism_type,
                'characteristic_length': self.characteristic_length,
                'home': {'position': self.home_position.tolist(),
                         'orientation': self.home_orientation.tolist()},
                'polynomial_terms': len(self.polynomial.terms(1e-12)),
                'degrees': {'position': POSITION_DEGREE,
                            'rodrigues': ROTATION_DEGREE,
                            'total': TOTAL_DEGREE}}

    # -- forward kinematics -----------------------------------------------
    def forward(self, lengths, near=None, **kw):
        """Pose from six leg lengths: :func:`fpm_guard.core.forward.forward`.

        ``mechanism.forward(lengths, near, ...)`` is ``forward(mechanism,
        lengths, near, ...)``; the keywords (``tolerance``,
        ``max_iterations``, ``limits``) are passed on.

        Returns
        -------
        fpm_guard.core.forward.ForwardResult
        """
        from fpm_guard.core.forward import forward   # forward imports us
        return forward(self, lengths, near, **kw)

    def forward_batch(self, lengths, near=None, **kw):
        """Poses of many length sets: :func:`fpm_guard.core.forward.forward_batch`.

        Returns
        -------
        fpm_guard.core.forward.ForwardBatch
        """
        from fpm_guard.core.forward import forward_batch
        return forward_batch(self, lengths, near, **kw)
