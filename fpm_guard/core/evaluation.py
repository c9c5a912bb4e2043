"""Evaluation of one pose or many, and the results of the mechanism's checks.

:meth:`fpm_guard.core.mechanism.Mechanism.evaluate` runs a function
generated for the mechanism (:func:`_evaluate_source`), whose definition is
:func:`evaluate_reference`, with its rounding bound (:class:`RoundingModel`,
docs/safety.md); :func:`evaluate_batch` is the vectorized evaluation of
many poses.  :class:`PoseEvaluation` and :class:`SegmentCheck` are the
results, with their JSON output.
"""

from dataclasses import dataclass
from dataclasses import field
from functools import cached_property
import math
from typing import NamedTuple

from fpm_guard.core import rotations as _rot
from fpm_guard.core.classify import classify as _classify_pose
from fpm_guard.core.jacobian import column_lines as _column_lines
from fpm_guard.core.jacobian import columns_det as _columns_det
from fpm_guard.core.jacobian import compile_source as _compile_source
from fpm_guard.core.jacobian import det_normalized as _det_normalized
from fpm_guard.core.jacobian import det_normalized_expression as \
    _det_normalized_expression
from fpm_guard.core.jacobian import det_normalized_floats as \
    _det_normalized_floats
from fpm_guard.core.jacobian import elimination_lines as _elimination_lines
from fpm_guard.core.jacobian import jacobian as _jacobian
from fpm_guard.core.jacobian import rotation_lines as _rotation_lines
from fpm_guard.core.jacobian import sum_lines as _sum_lines
from fpm_guard.core.polynomial import distance as _distance_batch
from fpm_guard.core.polynomial import distance_floats as _distance
from fpm_guard.core.rotations import InvalidPoseError
import numpy as np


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


def rounding_model(platform_points, base_points, length):
    """Return the :class:`RoundingModel` of a geometry (docs/safety.md).

    ``platform_points`` and ``base_points`` (6, 3) arrays, ``length`` the
    characteristic length ``L``; per leg, as the comment on
    :data:`_GE_COLUMN` says.
    """
    a_norm = np.linalg.norm(platform_points, axis=1)
    a_one = np.abs(platform_points).sum(axis=1)
    b_one = np.abs(base_points).sum(axis=1)
    error_base = float(np.sum(_POINT_ROUNDING * a_one / length))
    # The elimination runs on J^T (legs as rows): its error in a leg's
    # row scales with the largest entries of every column, so with the
    # longest leg over the leg's own length.
    error_elimination = 6.0 * _GE_COLUMN * float(np.max(np.sqrt(
        1.0 + (a_norm / length) ** 2)))
    k = _LEG_ROUNDING * (1.0 + a_norm / length)
    # prod_i ||(u_i; v_i / L)|| <= prod_i d_i * column_factor
    column_factor = float(np.prod(np.sqrt(
        1.0 + (a_norm / length) ** 2)) * (1.0 + 1e-12))
    # the bound's constant factor: L^3 and the rounding of s^3
    return RoundingModel(error_base, error_elimination, float(np.sum(k)),
                         float(np.sum(k * (a_one + b_one))),
                         column_factor * length ** 3 * (1 + 1e-13),
                         length ** 3)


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


def _reference(mech, position, orientation):
    """Return :meth:`Mechanism.evaluate` by its definition (no generated code).

    Where the generated evaluation hands a pose over: the position's copy
    and checks (:func:`_floats`), then :meth:`Mechanism._evaluate_reference`
    (:func:`evaluate_reference`, or a subclass's own).
    """
    return mech._evaluate_reference(tuple(_floats(position, 3, 'position')),
                                    orientation)


def _absolute(v):
    """``|v|`` as an expression without a call (see :func:`_evaluate_source`)."""
    return f'({v} if {v} >= 0.0 else -{v})'


def _evaluate_source(mech):
    """Source of ``evaluate(mech, position, orientation, floats=False)``.

    :func:`evaluate_reference` after :func:`_floats` of the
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
    literals = {'hx': hx, 'hy': hy, 'hz': hz, 'hw': hw}
    for name, terms in _rot.RELATIVE_QUATERNION_TERMS:
        _sum_lines(add, name, [(op, tuple(literals.get(f, f) for f in pair))
                               for op, pair in terms])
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
    add('det_n = ' + _det_normalized_expression(
        'det', 'prod', repr(float(model.length_cubed))))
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


def compile_evaluate(mech):
    """Compile :func:`_evaluate_source` for this mechanism; return it."""
    fused = mech._fused_evaluate = _compile_source(
        _evaluate_source(mech), 'evaluate',
        {'sqrt': math.sqrt, 'expm1': math.expm1, 'inf': math.inf,
         'tuple': tuple, 'list': list, 'ndarray': np.ndarray,
         'PoseEvaluation': PoseEvaluation, 'reference': _reference})
    return fused


def evaluate_reference(mech, t, orientation):
    """Return :meth:`Mechanism.evaluate` of 3 finite floats ``t``: the definition.

    The computation that the generated function of
    :func:`_evaluate_source` (what :meth:`Mechanism.evaluate` runs) writes out,
    bit for bit (tested); that function hands every pose it does not
    finish itself (a quaternion to rescale, zero or not finite, a
    half turn, a position out of range, a zero leg, a zero pivot
    column, an overflow, ``rho > 0.01``) to this one, so that every
    message comes from here.
    """
    t1, t2, t3 = t
    reach = abs(t1) + abs(t2) + abs(t3)
    if not reach <= mech.position_limit:
        raise InvalidPoseError(
            'position_range',
            f'position ({t1:.6g}, {t2:.6g}, {t3:.6g}) is out '
            f'of range (|t_1| + |t_2| + |t_3| <= '
            f'{mech.position_limit:.3g} m, '
            f'{POSITION_RANGE:g} mechanism sizes)')
    q, x, r = _rot.pose_floats(orientation, mech._home)
    # N = (1 + x.x)^3 det J (Di Gregorio, section 3.3), det J by
    # pivoted elimination in plain floats: the polynomial's own value to
    # round-off (tested), at a fraction of numpy's per-call cost.  The
    # polynomial gives the gradient, on demand.
    fused = mech._columns_det
    if fused is None:
        fused = mech._columns_det = _columns_det(mech._legs)
    det, lengths = fused(t, r)      # columns_floats, det_floats: fused
    short = min(lengths)
    if not short > mech._short_leg:
        leg = lengths.index(short) + 1
        raise InvalidPoseError(
            'zero_leg', f'leg {leg} has zero length at the commanded '
            f'pose (|P_{leg} - B_{leg}| = {short:.3g} m): the leg forces '
            'are undefined there')
    s = 1.0 + x[0] * x[0] + x[1] * x[1] + x[2] * x[2]
    s3 = s * s * s
    prod = math.prod(lengths)
    det_n = _det_normalized_floats(det, prod, mech._length_cubed)
    # Rounding bound (docs/safety.md), derived with the moments divided
    # by L (the elimination runs on J^T, legs as rows, and makes the
    # same choices whatever the scale of its moment columns): the rows'
    # relative errors sum to at most rho (the shortest leg for every
    # leg's 1/d_i), and |det(A + E) - det A| <= prod ||a_i|| (prod (1 +
    # rho_i) - 1), times L^3.
    rho = mech._error_base + (mech._error_elimination * max(lengths)
                              + mech._error_per_metre * reach
                              + mech._error_per_leg) / short
    polynomial = det * s3
    if rho > 0.01:
        # Rounding could be anything here: no bound (and expm1 would
        # overflow once rho exceeds about 351).
        error, bounded = math.inf, 0.0
    else:
        error = bounded = (mech._error_scale * prod
                           * math.expm1(2.02 * rho)
                           + 1.1e-15 * abs(det)) * s3
    if not abs(det_n) + abs(polynomial) + bounded < math.inf:  # NaN too
        raise InvalidPoseError(
            'overflow', 'the pose overflows floating point (det J = '
            f'{det:.3g}, N = {polynomial:.3g})')
    return PoseEvaluation(mech, t, q, x, polynomial, det, det_n,
                          tuple(lengths), error, abs(polynomial) > error)


def evaluate_batch(mech, positions, orientations):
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
    x = _rot.rodrigues_from_quaternion(q, mech.home_orientation,
                                       errors='nan')
    valid = ~np.isnan(x[:, 0])
    n = t.shape[0]
    r = _rot.matrix_from_quaternion(q)
    # legs u_i = t + R a_i - B_i as (n, 3, 6): one BLAS product for R a_i
    u = (r.reshape(-1, 3) @ mech.platform_points.T).reshape(n, 3, 6)
    u += (t[:, :, None] - mech.base_points.T)
    d = np.sqrt(np.einsum('npi,npi->ni', u, u))
    value, grad = mech.polynomial.value_and_gradient(t, x)
    s = 1.0 + np.einsum('ni,ni->n', x, x)
    det = value / (s * s * s)
    length = mech.characteristic_length
    det_n = _det_normalized(det, d, length)
    distance = _distance_batch(value, grad, length)
    distance[~valid] = np.nan
    return {'det_j': det, 'det_normalized': det_n, 'distance': distance,
            'polynomial': value, 'gradient': grad, 'rodrigues': x,
            'leg_lengths': d, 'valid': valid}


@dataclass
class PoseEvaluation:
    """Everything known about one pose (see :meth:`Mechanism.evaluate`).

    ``t``, ``q`` and ``x`` are the position, the unit quaternion and the
    Rodrigues parameters as plain floats.  The arrays (``position``,
    ``orientation``, ``rodrigues``, ``points``, ``leg_lengths``), the
    ``gradient``, ``distance``, ``rank``, ``conditions``,
    ``condition_details``, ``twist`` and ``min_singular_value`` are
    computed on first access: the guard needs only ``det_normalized`` or
    ``det_j`` before it forwards a command.
    """

    mechanism: object = field(repr=False)   #: the Mechanism
    t: tuple
    q: tuple
    x: tuple
    polynomial: float
    det_j: float
    det_normalized: float
    lengths: tuple = field(repr=False)
    #: Bound on ``|polynomial - N|`` from rounding (docs/safety.md): the
    #: sign of ``N`` (and of ``det J``) is proved when ``|polynomial|``
    #: exceeds it.
    polynomial_error: float = 0.0
    #: ``|polynomial| > polynomial_error``: ``det J != 0`` here is proved
    #: despite rounding.
    certain: bool = True

    @cached_property
    def position(self):
        """Platform-frame origin in the base frame, (3,)."""
        return np.array(self.t)

    @cached_property
    def orientation(self):
        """Orientation as a unit quaternion ``(qx, qy, qz, qw)``, (4,)."""
        return np.array(self.q)

    @cached_property
    def rodrigues(self):
        """Rodrigues parameters measured from home, (3,)."""
        return np.array(self.x)

    @cached_property
    def leg_lengths(self):
        """``|P_i - B_i|``, (6,)."""
        return np.array(self.lengths)

    @cached_property
    def points(self):
        """Platform joint centres ``P_i`` in the base frame, (6, 3)."""
        return self.mechanism.points(self.position, self.orientation)

    @cached_property
    def monomials(self):
        """Monomial vectors of the polynomial at this pose, (20,), (84,).

        The values of the position and rotation monomials (graded order,
        :func:`fpm_guard.core.polynomial.monomials_floats`), no
        coefficients.
        """
        return self.mechanism.polynomial._single_monomials(self.t, self.x)

    @cached_property
    def gradient(self):
        """``(dN/dt, dN/dx)``, shape (6,)."""
        gt, gx = self.mechanism.polynomial._single_gradient(*self.monomials)
        return np.concatenate([gt, gx])

    @cached_property
    def distance(self):
        """First-order distance ``|N| / |grad N|_W`` to the locus, metres.

        :func:`fpm_guard.core.polynomial.distance_floats`: with ``L`` the
        characteristic length, ``|N| / sqrt(|dN/dt|^2 + |dN/dx|^2 /
        L^2)``; 0 on the locus where the gradient vanishes too.
        """
        return _distance(self.polynomial, self.gradient.tolist(),
                         self.mechanism.characteristic_length)

    @property
    def mechanism_type(self):
        """Return the m-n type, e.g. ``6-6``."""
        return self.mechanism.mechanism_type

    @cached_property
    def jacobian(self):
        """``J`` with moments about the platform-frame origin, (6, 6)."""
        return _jacobian(self.points, self.mechanism.base_points,
                         self.position)

    @cached_property
    def _classification(self):
        return _classify_pose(self.points, self.mechanism.base_points,
                              self.position,
                              self.mechanism.characteristic_length)

    @property
    def rank(self):
        """Numerical rank of the normalized Jacobian."""
        return self._classification['rank']

    @property
    def conditions(self):
        """Names of the paper's geometric conditions that hold."""
        return self._classification['conditions']

    @property
    def condition_details(self):
        """Legs (zero-based) or points involved in each condition."""
        return self._classification['details']

    @property
    def twist(self):
        """Uncontrolled twist ``(v, w)`` when singular, else None."""
        return self._classification['twist']

    @property
    def min_singular_value(self):
        """Smallest singular value of the normalized Jacobian."""
        sv = self._classification['singular_values']
        return 0.0 if sv is None else float(sv[-1])

    def as_dict(self):
        """Plain JSON-ready dict of the ``check`` fields."""
        twist = self.twist
        return {
            'position': self.position.tolist(),
            'orientation': self.orientation.tolist(),
            'det_j': float(self.det_j),
            'det_normalized': float(self.det_normalized),
            'distance': float(self.distance),
            'polynomial': float(self.polynomial),
            'gradient': self.gradient.tolist(),
            'rodrigues': self.rodrigues.tolist(),
            'leg_lengths': self.leg_lengths.tolist(),
            'mechanism_type': self.mechanism_type,
            'rank': self.rank,
            'min_singular_value': self.min_singular_value,
            'conditions': list(self.conditions),
            'twist': None if twist is None else twist.tolist(),
        }


@dataclass
class SegmentCheck:
    """The exact check of a straight segment between two poses."""

    coefficients: np.ndarray
    crossings: np.ndarray
    on_locus: bool
    min_abs_det_normalized: float
    #: :class:`fpm_guard.core.segment.SignCheck` status: ``clear`` is the
    #: only safe answer.
    status: str = 'clear'
    touches: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def crosses(self):
        """Tell whether the segment crosses or touches ``det J = 0``.

        True for every status but ``clear``: a segment that cannot be
        proved free of the locus counts as crossing it (fail closed).
        """
        return self.status != 'clear'

    def as_dict(self):
        """Plain JSON-ready dict."""
        return {'status': self.status,
                'crossings': self.crossings.tolist(),
                'touches': self.touches.tolist(),
                'coefficients': self.coefficients.tolist(),
                'on_locus': self.on_locus,
                'min_abs_det_normalized': float(self.min_abs_det_normalized)}
