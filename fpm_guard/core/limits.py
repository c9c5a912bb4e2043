r"""Admissible motion: leg strokes, joint angles, workspace and step limits.

The optional ``limits:`` mapping of a geometry file (see ``docs/limits.md``)
becomes a :class:`Limits`.  Every limit is a set of polynomial sign
conditions in the pose, and along the guard's straight segment

.. math::

    t(s) = t_a (1 - s) + t_b s, \qquad x(s) = x_a (1 - s) + x_b s,
    \qquad s \in [0, 1]

(Rodrigues parameters ``x`` measured from home, ``R = R_home R(x)``,
``R(x) = ((1 - x.x) I + 2 x x^T + 2 [x]_x) / (1 + x.x)``) each becomes a
univariate polynomial in ``s`` of degree at most 6, once multiplied by a
positive power of ``sigma = 1 + x.x``:

* leg ``i``: ``w_i = sigma (t - B_i) + R_home Rn(x) a_i = sigma u_i``
  (degree 3), ``l_max^2 sigma^2 - |w_i|^2 >= 0`` and
  ``|w_i|^2 - l_min^2 sigma^2 >= 0``;
* base joint angle: ``w_i . n >= 0`` and ``(w_i . n)^2 >= cos^2(alpha)
  |n|^2 |w_i|^2`` (for ``alpha > 90`` deg: one or the other reversed,
  either suffices);
* platform joint angle, in the platform frame (``R^T`` maps ``R n_p`` to
  ``n_p``): ``w'_i = Rn(x)^T R_home^T (t - B_i) + sigma a_i = sigma R^T
  u_i`` (degree 3), ``-w'_i . n_p >= 0`` and the same cone condition;
* rotation from home: ``cos theta = (1 - x.x) / (1 + x.x)``, so
  ``(1 - c) - (1 + c) x.x >= 0`` with ``c = cos theta_max``;
* position: ``t_k(s) - min_k >= 0``, ``max_k - t_k(s) >= 0`` (linear);
* steps from the segment's start: ``d^2 - |t(s) - t_a|^2 >= 0`` and
  ``(1 + x_a . x(s))^2 - cos^2(phi / 2) (1 + x_a.x_a) (1 + x(s).x(s)) >=
  0`` (the angle ``phi`` of the relative rotation: the scalar part of the
  relative unit quaternion is ``cos(phi / 2)``).

The coefficients are computed in the scaled Bernstein basis ``s^k (1 -
s)^(n - k)`` (products are convolutions, the first and last coefficients
are the values at the ends) with a running bound on the rounding error of
every coefficient (every operation's error bounded in the standard model,
``u = 2^-53``, with a margin; underflow covered by an absolute allowance).
A condition holds on a piece of [0, 1] when every Bernstein coefficient
exceeds its error bound (convex hull property), fails on it when every
coefficient is below minus its bound, and pieces that are neither are
halved by de Casteljau's algorithm with the bounds carried along, down to
``2^-MAX_DEPTH`` of the segment.  What cannot be decided counts as a
violation: :attr:`SegmentLimits.executable_fraction` is a certified lower
bound of the largest ``s`` with ``[0, s]`` admissible.

References
----------
R. T. Farouki, V. T. Rajan, On the numerical condition of polynomials in
Bernstein form, CAGD 4 (1987).  N. J. Higham, Accuracy and Stability of
Numerical Algorithms, 2nd ed., ch. 3 (the rounding of sums and products).
"""

from dataclasses import dataclass
from dataclasses import field
from functools import lru_cache
import math
from math import comb
from typing import NamedTuple

import numpy as np

#: Halvings of [0, 1] before an undecided piece ends the search: pieces of
#: 2**-40 ~ 1e-12 of the segment.
MAX_DEPTH = 40

#: Pieces examined per limit before the rest of the segment is undecided.
MAX_PIECES = 600

#: Part of the executable fraction that a clamp leaves unused
#: (:func:`clamp_fraction`).
CLAMP_MARGIN = 0.01

#: A clamped fraction below this is a hold (0).
CLAMP_MINIMUM = 1e-9

#: Extra room, radians, that :meth:`Limits.clear_many` asks of every angle
#: over :meth:`Limits._clear`: numpy's arc tangents may differ from
#: :mod:`math`'s by a few units in the last place (about 1e-15 rad).
ANGLE_SLACK = 1e-9

#: Bound on ``|cos(radians(a)) - cos(a deg)|`` for the computed cosine of
#: an angle in degrees (radians: <= 2u relative, <= 7e-16 absolute below
#: 180 deg; the cosine itself within one ulp), with a margin of 2.
_COS_ERROR = 2e-15

#: Bound on the entries of ``R_home`` as a float matrix against the
#: rotation of the home quaternion (a few units in the last place).
_HOME_ERROR = 4e-15

_U = 2.0 ** -53
#: ``u / (1 - u)`` with a margin: the relative error of one rounding,
#: measured against the computed result.
_ROUND = 1.2e-16
#: Absolute allowance per operation for underflow (gradual underflow
#: loses at most 2^-1074 per operation).
_TINY = 1e-300
#: Factor on every computed error bound: the rounding of the bound's own
#: (non-negative) sums, with a margin.
_GROW = 1.0 + 1e-12

#: The reason codes of the limits, with the leg or axis after the colon.
CODES = ('leg_length_max', 'leg_length_min', 'base_joint_angle',
         'platform_joint_angle', 'position_max', 'position_min', 'rotation',
         'step_translation', 'step_rotation')

_AXES = 'xyz'
_KEYS = ('leg_length', 'base_joint_angle', 'platform_joint_angle',
         'base_joint_axes', 'platform_joint_axes', 'position', 'rotation',
         'step')


class Violation(NamedTuple):
    """A limit not proved at a pose: the code, the value and the bound.

    Lengths are in metres, angles in degrees.  A value within rounding of
    its bound is a violation too (it could not be proved inside).
    """

    code: str
    value: float
    bound: float


class LimitCrossing(NamedTuple):
    """A place along a segment where a limit's status changes.

    ``kind`` is ``exit`` (admissible before, violated after), ``entry``
    (violated before, admissible after) or ``touch`` (undecided between
    two admissible stretches: the limit may be reached there).  ``s`` is
    within ``2**-MAX_DEPTH`` of the place, or inside the undecided stretch.
    """

    code: str
    s: float
    kind: str


@dataclass
class SegmentLimits:
    """The limits along a segment (:meth:`Limits.check_segment`)."""

    #: Certified lower bound of the largest ``s`` with ``[0, s]``
    #: admissible: 1.0 when the whole segment is, 0.0 when the start is
    #: not admissible or cannot be decided.
    executable_fraction: float
    #: The code of the limit that ends the admissible part (None when the
    #: whole segment is admissible).
    stopped_by: str = None
    #: Every crossing found (only the first one when the check stopped
    #: early), sorted by ``s``.
    crossings: list = field(default_factory=list)
    #: ``overflow`` when the arithmetic left floating point, else None.
    reason: str = None

    @property
    def admissible(self):
        """Tell whether the whole segment is proved admissible."""
        return self.executable_fraction == 1.0

    def as_dict(self):
        """Plain-Python summary (for JSON)."""
        return {'executable_fraction': self.executable_fraction,
                'stopped_by': self.stopped_by,
                'limit_crossings': [{'code': c.code, 's': c.s,
                                     'kind': c.kind}
                                    for c in self.crossings],
                'reason': self.reason}


# -- parsing -----------------------------------------------------------------

def _brief(value, limit=40):
    if isinstance(value, (list, tuple, dict, set)):
        return f'a {type(value).__name__} of {len(value)} items'
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + '...'


def _number(value, name):
    """One number of the file as a finite float (strings parsed)."""
    if isinstance(value, bool) or not isinstance(
            value, (int, float, str, np.integer, np.floating)):
        raise ValueError(f'{name}: expected a number, got {_brief(value)}')
    try:
        out = float(value)
    except (ValueError, OverflowError):
        raise ValueError(f'{name}: expected a number, got '
                         f'{_brief(value)}') from None
    if not math.isfinite(out):
        raise ValueError(f'{name}: expected a finite number, got '
                         f'{_brief(value)}')
    return out


def _list(value, name):
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise ValueError(f'{name}: expected a list, got {_brief(value)}')
    return list(value)


def _angle(value, name):
    a = _number(value, name)
    if not 0.0 < a < 180.0:
        raise ValueError(f'{name}: expected an angle in (0, 180) degrees, '
                         f'got {a:g}')
    return a


def _angles(value, name):
    """One angle for every joint, or six."""
    if isinstance(value, (list, tuple)):
        if len(value) != 6:
            raise ValueError(f'{name}: expected one angle or six, got '
                             f'{len(value)}')
        return tuple(_angle(v, f'{name}[{i}]') for i, v in enumerate(value))
    return (_angle(value, name),) * 6


def _axes(value, name, default):
    """One row of three numbers for every joint, or six rows; unit rows."""
    if value is None:
        rows = [default]
    else:
        rows = _list(value, name)
        if rows and not isinstance(rows[0], (list, tuple, np.ndarray)):
            rows = [rows]                       # a single [x, y, z]
        if len(rows) not in (1, 6):
            raise ValueError(f'{name}: expected one row [x, y, z] or six '
                             f'rows, got {len(rows)} rows')
    out = []
    for i, row in enumerate(rows):
        row = _list(row, f'{name}[{i}]')
        if len(row) != 3:
            raise ValueError(f'{name}[{i}]: expected [x, y, z], got '
                             f'{len(row)} numbers')
        v = np.array([_number(c, f'{name}[{i}][{j}]')
                      for j, c in enumerate(row)])
        norm = float(np.linalg.norm(v))
        if not 1e-12 < norm < 1e300:
            raise ValueError(f'{name}[{i}]: expected a non-zero axis, got '
                             f'length {norm:g}')
        out.append(v / norm)
    arr = np.array(out)
    return np.repeat(arr, 6, axis=0) if len(arr) == 1 else arr


def _leg_lengths(value, scale):
    name = 'limits.leg_length'
    rows = _list(value, name)
    if len(rows) == 2 and not any(isinstance(r, (list, tuple)) for r in rows):
        rows = [rows] * 6
    elif len(rows) != 6:
        raise ValueError(f'{name}: expected [min, max] or six [min, max] '
                         f'rows, got {len(rows)} items')
    out = []
    for i, row in enumerate(rows):
        where = name if len(set(map(id, rows))) == 1 else f'{name}[{i}]'
        row = _list(row, where)
        if len(row) != 2:
            raise ValueError(f'{where}: expected [min, max], got '
                             f'{len(row)} numbers')
        low = _number(row[0], f'{where} min') * scale
        high = _number(row[1], f'{where} max') * scale
        if low < 0.0:
            raise ValueError(f'{where}: expected min >= 0, got {low:g}')
        if not low < high:
            raise ValueError(f'{where}: expected min < max, got min {low:g} '
                             f'and max {high:g}')
        out.append((low, high))
    return np.array(out)


def _position(value, scale):
    name = 'limits.position'
    if not isinstance(value, dict):
        raise ValueError(f'{name}: expected a mapping with min and/or max, '
                         f'got {_brief(value)}')
    extra = [k for k in value if k not in ('min', 'max')]
    if extra:
        raise ValueError(f'{name}: unknown key {_brief(extra[0])} (expected '
                         'max, min)')
    if not value:
        raise ValueError(f'{name}: expected min and/or max')
    out = []
    for key in ('min', 'max'):
        v = value.get(key)
        if v is None:
            out.append(None)
            continue
        v = _list(v, f'{name}.{key}')
        if len(v) != 3:
            raise ValueError(f'{name}.{key}: expected [x, y, z], got '
                             f'{len(v)} numbers')
        out.append(np.array([_number(c, f'{name}.{key}[{j}]')
                             for j, c in enumerate(v)]) * scale)
    low, high = out
    if low is not None and high is not None:
        for k in range(3):
            if not low[k] < high[k]:
                raise ValueError(f'{name}: expected min < max, got min '
                                 f'{low[k]:g} and max {high[k]:g} in '
                                 f'{_AXES[k]}')
    return low, high


def _step(value, scale):
    name = 'limits.step'
    if not isinstance(value, dict):
        raise ValueError(f'{name}: expected a mapping with translation '
                         f'and/or rotation, got {_brief(value)}')
    extra = [k for k in value if k not in ('translation', 'rotation')]
    if extra:
        raise ValueError(f'{name}: unknown key {_brief(extra[0])} (expected '
                         'rotation, translation)')
    translation = value.get('translation')
    if translation is not None:
        translation = _number(translation, f'{name}.translation') * scale
        if not translation > 0.0:
            raise ValueError(f'{name}.translation: expected a positive '
                             f'length, got {translation:g}')
    rotation = value.get('rotation')
    if rotation is not None:
        rotation = _angle(rotation, f'{name}.rotation')
    return translation, rotation


def _points(value, name):
    arr = np.asarray(value, dtype=float)
    if arr.shape != (6, 3) or not np.all(np.isfinite(arr)):
        raise ValueError(f'Expected `{name}` to have shape (6, 3) and '
                         f'finite entries, got {arr.shape}.')
    return arr


# -- polynomials in s with error bounds ------------------------------------

@lru_cache(maxsize=None)
def _conv_matrix(m, n):
    """0/1 matrix of the product of scaled-Bernstein coefficients."""
    out = np.zeros(((m + 1) * (n + 1), m + n + 1))
    for i in range(m + 1):
        for j in range(n + 1):
            out[i * (n + 1) + j, i + j] = 1.0
    return out


def _gamma(n):
    return n * _U / (1.0 - n * _U) * 1.01


def _conv(a, b):
    """Coefficients of the product: ``sum_{i + j = k} a_i b_j``.

    With one factor a constant every coefficient is a single product
    (computed as such, plus ``0.0`` as the matrix product adds it).
    """
    m, n = a.shape[-1] - 1, b.shape[-1] - 1
    if m == 0:
        return a * b + 0.0
    if n == 0:
        return a * b + 0.0
    prod = a[..., :, None] * b[..., None, :]
    return prod.reshape(prod.shape[:-2] + ((m + 1) * (n + 1),)) @ \
        _conv_matrix(m, n)


@lru_cache(maxsize=None)
def _elevation(k):
    """Coefficients of ``(s + (1 - s))^k``: the binomials (exact)."""
    return _P(np.array([float(comb(k, j)) for j in range(k + 1)]))


@lru_cache(maxsize=None)
def _grid(degree, points=33):
    """Bernstein basis at ``points`` values of ``s`` (for estimates)."""
    s = np.linspace(0.0, 1.0, points)
    return np.array([comb(degree, k) * s ** k * (1.0 - s) ** (degree - k)
                     for k in range(degree + 1)])


@lru_cache(maxsize=None)
def _binomials(degree):
    return np.array([float(comb(degree, k)) for k in range(degree + 1)])


class _P:
    """A polynomial in the scaled Bernstein basis with error bounds.

    ``c[..., k]`` multiplies ``s^k (1 - s)^(n - k)``; the exact polynomial's
    coefficients are within ``e`` of ``c``.  Leading dimensions broadcast.
    """

    __slots__ = ('c', 'e', 'exact')

    def __init__(self, c, e=None):
        if type(c) is not np.ndarray or c.dtype != np.float64:
            c = np.asarray(c, dtype=float)
        self.c = c
        #: True when ``e`` is zero by construction (exact coefficients):
        #: the products' error terms with this factor's error vanish.
        self.exact = e is None
        if e is None:
            self.e = np.zeros(c.shape)
        else:
            if type(e) is not np.ndarray or e.dtype != np.float64:
                e = np.asarray(e, dtype=float)
            self.e = e if e.shape == c.shape else np.broadcast_to(
                e, c.shape)

    @property
    def degree(self):
        return self.c.shape[-1] - 1

    @classmethod
    def const(cls, value, error=0.0):
        v = np.asarray(value, dtype=float)[..., None]
        if type(error) is float and error == 0.0:
            return cls(v)
        return cls(v, np.asarray(error, dtype=float)[..., None])

    def elevate(self, degree):
        k = degree - self.degree
        if k <= 0:
            return self
        return self * _elevation(k)

    def __add__(self, other):
        return self._combine(other, 1.0)

    def __sub__(self, other):
        return self._combine(other, -1.0)

    def _combine(self, other, sign):
        d = max(self.degree, other.degree)
        p, q = self.elevate(d), other.elevate(d)
        c = p.c + sign * q.c
        e = (p.e + q.e + _ROUND * np.abs(c) + _TINY) * _GROW
        return _P(c, e)

    def _like(self, c, e):
        """Return a polynomial with this one's exactness (``e``: its error)."""
        p = _P(c, e)
        p.exact = self.exact
        return p

    def __neg__(self):
        return self._like(-self.c, self.e)

    def __mul__(self, other):
        """Product with its error bound.

        The bound is ``conv(e_a, |b| + e_b) + conv(|a|, e_b) + gamma
        conv(|a|, |b|)`` (then the allowances).  Where a factor is exact
        (``e = 0``), the terms with its error are sums of zeros: they are
        left out, which gives the same floats as long as the coefficients
        are finite (else the full formula runs, so that the infinities
        and NaNs are the same too).
        """
        if not isinstance(other, _P):
            other = _P.const(other)
        m, n = self.degree, other.degree
        ac, bc = np.abs(self.c), np.abs(other.c)
        c = _conv(self.c, other.c)
        rounding = _gamma((m + 1) * (n + 1) + 1)
        if (self.exact or other.exact) and np.isfinite(c).all():
            e = rounding * _conv(ac, bc)
            if not other.exact:
                e = _conv(ac, other.e) + e
            elif not self.exact:
                e = _conv(self.e, bc) + e
            e = (e + _TINY) * _GROW
        else:
            e = (_conv(self.e, bc + other.e) + _conv(ac, other.e)
                 + rounding * _conv(ac, bc) + _TINY) * _GROW
        return _P(c, e)

    def total(self, axis):
        """Sum over leading axis ``axis`` (non-negative)."""
        n = self.c.shape[axis]
        c = self.c.sum(axis=axis)
        e = (self.e.sum(axis=axis) + _gamma(n) * np.abs(self.c).sum(
            axis=axis) + _TINY) * _GROW
        return _P(c, e)

    def __getitem__(self, index):
        if not isinstance(index, tuple):
            index = (index,)
        index = index + (Ellipsis, slice(None))
        return self._like(self.c[index], self.e[index])

    def expand(self, axis):
        """Insert a leading axis at ``axis`` (non-negative)."""
        index = (slice(None),) * axis + (None,)
        return self._like(self.c[index], self.e[index])


def _dot(p, q, axis):
    return (p * q).total(axis)


def _line(v0, v1=None):
    """``v0 (1 - s) + v1 s`` with exact float ends (a constant if no v1)."""
    v0 = np.asarray(v0, dtype=float)
    if v1 is None:
        return _P(v0[..., None])
    return _P(np.stack([v0, np.asarray(v1, dtype=float)], axis=-1))


def _rounded_line(v0, v1=None):
    """Return a line whose ends were computed by one rounding each."""
    p = _line(v0, v1)
    return _P(p.c, _ROUND * np.abs(p.c) + _TINY)


def _rn(x, xx):
    """``Rn(x) = (1 - x.x) I + 2 x x^T + 2 [x]_x`` as (3, 3) polynomials."""
    outer = x.expand(1) * x.expand(0)                # (3, 3)
    diag = _P.const(1.0) - xx
    d = outer.degree
    c = 2.0 * outer.c
    e = 2.0 * outer.e
    dc = diag.elevate(d)
    idx = np.arange(3)
    c = c.copy()
    e = e.copy()
    c[idx, idx] += dc.c
    e[idx, idx] = (e[idx, idx] + dc.e + _ROUND * np.abs(c[idx, idx])
                   + _TINY) * _GROW
    xe = x.elevate(d)
    # the skew part 2 [x]_x: entry (p, q) gets sign * 2 x_k
    p, q, k = _SKEW
    c[p, q] += _SKEW_SIGN * xe.c[k]
    e[p, q] = (e[p, q] + 2.0 * xe.e[k] + _ROUND * np.abs(c[p, q])
               + _TINY) * _GROW
    return _P(c, e)


#: Rows, columns and components of ``2 [x]_x`` (off the diagonal), and
#: the signs times 2.
_SKEW = (np.array([0, 0, 1, 1, 2, 2]), np.array([1, 2, 0, 2, 0, 1]),
         np.array([2, 1, 2, 0, 1, 0]))
_SKEW_SIGN = np.array([-2.0, 2.0, 2.0, -2.0, -2.0, 2.0])[:, None]


def _matvec(matrix, vector):
    """``M v`` for a (3, 3) matrix of constants and (..., 3) polynomials."""
    # matrix: _P (3, 3, 1) constants; vector: _P (..., 3, n)
    return (matrix * vector.expand(vector.c.ndim - 2)).total(
        vector.c.ndim - 1)


# -- the limits --------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Limits:
    """The admissible set of a mechanism: every limit optional.

    Lengths in metres, angles in degrees.  Build it from a geometry file's
    ``limits:`` mapping with :meth:`from_dict`; a :class:`Limits` with no
    limit (``empty``) admits everything.

    >>> import numpy as np
    >>> from fpm_guard.core import Mechanism
    >>> m = Mechanism.from_file()
    >>> lim = Limits.from_mechanism({'leg_length': [0.28, 0.42]}, m)
    >>> lim.violations([0.0, 0.0, 0.45], [0.0, 0.0, 0.0])[0].code
    'leg_length_max:1'
    """

    base_points: np.ndarray
    platform_points: np.ndarray
    home_rotation: np.ndarray = None
    #: (6, 2) [min, max] per leg, metres; None: no stroke limit.
    leg_length: np.ndarray = None
    #: Six angles (deg) or None; axes (6, 3), unit, base / platform frame.
    base_joint_angle: tuple = None
    platform_joint_angle: tuple = None
    base_joint_axes: np.ndarray = None
    platform_joint_axes: np.ndarray = None
    #: (3,) arrays or None.
    position_min: np.ndarray = None
    position_max: np.ndarray = None
    #: Degrees from home, or None.
    rotation: float = None
    #: Metres and degrees between consecutive poses, or None.
    step_translation: float = None
    step_rotation: float = None

    def __post_init__(self):
        base = _points(self.base_points, 'base_points')
        plat = _points(self.platform_points, 'platform_points')
        home = (np.eye(3) if self.home_rotation is None
                else np.asarray(self.home_rotation, dtype=float))
        if home.shape != (3, 3) or not np.all(np.isfinite(home)):
            raise ValueError('Expected `home_rotation` to have shape (3, 3) '
                             f'and finite entries, got {home.shape}.')
        object.__setattr__(self, 'base_points', base)
        object.__setattr__(self, 'platform_points', plat)
        object.__setattr__(self, 'home_rotation', home)
        for side, default in (('base', [0, 0, 1]), ('platform', [0, 0, -1])):
            name = f'{side}_joint_axes'
            value = getattr(self, name)
            object.__setattr__(self, name, _axes(
                None if value is None else np.asarray(value).tolist(), name,
                default))
            angle = getattr(self, f'{side}_joint_angle')
            if angle is not None:
                object.__setattr__(self, f'{side}_joint_angle', _angles(
                    list(np.ravel(angle)) if np.size(angle) > 1
                    else float(np.ravel(angle)[0]), f'{side}_joint_angle'))
        self._set_leg_length()
        object.__setattr__(self, '_constants', self._fast_constants())

    def _fast_constants(self):
        """Plain floats for :meth:`_clear` (radian limits less 1e-12)."""
        def rad(angle):
            return None if angle is None else math.radians(angle) - 1e-12
        legs = []
        if self.leg_length is not None or self.base_joint_angle is not None \
                or self.platform_joint_angle is not None:
            for i in range(6):
                a = tuple(map(float, self.platform_points[i]))
                b = tuple(map(float, self.base_points[i]))
                legs.append((
                    a, b, math.sqrt(sum(v * v for v in a)),
                    sum(map(abs, a)) + sum(map(abs, b)),
                    None if self.base_joint_angle is None else (
                        tuple(map(float, self.base_joint_axes[i])),
                        rad(self.base_joint_angle[i])),
                    None if self.platform_joint_angle is None else (
                        tuple(map(float, self.platform_joint_axes[i])),
                        rad(self.platform_joint_angle[i])),
                    None if self.leg_length is None else
                    tuple(map(float, self.leg_length[i]))))
        bounds = [(sign, tuple(map(float, bound)),
                   tuple(abs(float(b)) for b in bound))
                  for bound, sign in ((self.position_max, 1.0),
                                      (self.position_min, -1.0))
                  if bound is not None]
        return {'rotation': rad(self.rotation),
                'step_rotation': rad(self.step_rotation),
                'home': tuple(tuple(map(float, row))
                              for row in self.home_rotation),
                'bounds': bounds, 'legs': legs}

    def _set_leg_length(self):
        if self.leg_length is not None:
            legs = np.asarray(self.leg_length, dtype=float)
            if legs.shape != (6, 2) or not np.all(np.isfinite(legs)) or \
                    not np.all((0.0 <= legs[:, 0]) & (legs[:, 0] < legs[:, 1])):
                raise ValueError('leg_length: expected six rows [min, max] '
                                 'with 0 <= min < max')
            object.__setattr__(self, 'leg_length', legs)

    # -- construction -----------------------------------------------------
    @classmethod
    def from_dict(cls, data, base_points, platform_points, scale=1.0,
                  home_rotation=None):
        """Parse and check the ``limits:`` mapping of a geometry file.

        Parameters
        ----------
        data : dict or None
            The mapping (None or empty: no limits).
        base_points, platform_points : array-like, shape (6, 3)
            The mechanism's joint centres, metres (after ``units``).
        scale : float
            The file's ``units`` factor (metres per file unit): multiplies
            ``leg_length``, ``position`` and ``step.translation``.
        home_rotation : array-like, shape (3, 3), optional
            ``R = R_home R(x)``; identity by default.

        Raises
        ------
        ValueError
            One line naming the field: not a mapping, an unknown key, a
            non-finite number, a wrong shape, min >= max, an angle outside
            (0, 180) degrees, an axis of zero length.
        """
        kwargs = {}
        if data is not None:
            if not isinstance(data, dict):
                raise ValueError('limits: expected a mapping, got '
                                 f'{_brief(data)}')
            unknown = [k for k in data if k not in _KEYS]
            if unknown:
                raise ValueError(f'limits: unknown key {_brief(unknown[0])} '
                                 f'(expected {", ".join(sorted(_KEYS))})')
            scale = float(scale)
            if not 0.0 < scale < math.inf:
                raise ValueError(f'units: expected a positive scale, got '
                                 f'{scale:g}')
            if data.get('leg_length') is not None:
                kwargs['leg_length'] = _leg_lengths(data['leg_length'],
                                                    scale)
            for side, default in (('base', [0, 0, 1]),
                                  ('platform', [0, 0, -1])):
                angle = data.get(f'{side}_joint_angle')
                axes = data.get(f'{side}_joint_axes')
                if angle is not None:
                    kwargs[f'{side}_joint_angle'] = _angles(
                        angle, f'limits.{side}_joint_angle')
                elif axes is not None:
                    raise ValueError(f'limits.{side}_joint_axes: given '
                                     f'without {side}_joint_angle')
                kwargs[f'{side}_joint_axes'] = _axes(
                    axes, f'limits.{side}_joint_axes', default)
            if data.get('position') is not None:
                kwargs['position_min'], kwargs['position_max'] = _position(
                    data['position'], scale)
            if data.get('rotation') is not None:
                kwargs['rotation'] = _angle(data['rotation'],
                                            'limits.rotation')
            if data.get('step') is not None:
                kwargs['step_translation'], kwargs['step_rotation'] = _step(
                    data['step'], scale)
        return cls(base_points, platform_points, home_rotation, **kwargs)

    @classmethod
    def from_mechanism(cls, data, mechanism, scale=1.0):
        """Parse the limits for a :class:`Mechanism` and check its home.

        The same as :meth:`from_dict` with the mechanism's joint centres
        and home rotation, then :meth:`check_home` at its home position.
        """
        limits = cls.from_dict(data, mechanism.base_points,
                               mechanism.platform_points, scale,
                               mechanism.home_rotation)
        limits.check_home(mechanism.home_position)
        return limits

    def check_home(self, home_position):
        """Raise ``ValueError`` unless the home pose is inside the limits.

        The home pose is ``home_position`` at the home orientation
        (``x = 0``); it must be proved inside every limit (not on one).
        """
        found = self.violations(home_position, (0.0, 0.0, 0.0))
        if found:
            v = found[0]
            raise ValueError(f'limits: the home pose is outside the limits '
                             f'({v.code}: {v.value:.6g} against the bound '
                             f'{v.bound:.6g})')

    @property
    def empty(self):
        """Tell whether no limit is set (everything is admissible)."""
        return (self.leg_length is None and self.base_joint_angle is None
                and self.platform_joint_angle is None
                and self.position_min is None and self.position_max is None
                and self.rotation is None and self.step_translation is None
                and self.step_rotation is None)

    @property
    def has_step(self):
        """Tell whether a step limit is set."""
        return self.step_translation is not None or \
            self.step_rotation is not None

    def as_dict(self):
        """Plain-Python form (metres and degrees), for reports."""
        def rows(a):
            return None if a is None else np.asarray(a).tolist()
        return {'leg_length': rows(self.leg_length),
                'base_joint_angle': None if self.base_joint_angle is None
                else list(self.base_joint_angle),
                'platform_joint_angle': None
                if self.platform_joint_angle is None
                else list(self.platform_joint_angle),
                'base_joint_axes': rows(self.base_joint_axes),
                'platform_joint_axes': rows(self.platform_joint_axes),
                'position': {'min': rows(self.position_min),
                             'max': rows(self.position_max)},
                'rotation': self.rotation,
                'step': {'translation': self.step_translation,
                         'rotation': self.step_rotation}}

    # -- the conditions ---------------------------------------------------
    def _conditions(self, ta, xa, tb=None, xb=None, steps=True,
                    limits=True):
        """Polynomials of every limit and the codes' clauses.

        ``steps=False`` leaves the step limits out, ``limits=False`` all
        the others: the rows that remain are the same floats as in the
        whole set (every row is elevated to the whole set's degree,
        :meth:`_degree`).

        Returns
        -------
        (list of (str, list of list of int)), (ndarray (n, d + 1), ndarray)
            For each code its clauses (a clause holds when one of its
            polynomials is non-negative; a code holds when all its clauses
            do), and the Bernstein coefficients of the polynomials on
            [0, 1] with bounds on their errors (row ``i`` of both is
            polynomial ``i`` of the clauses).
        """
        ta = np.asarray(ta, dtype=float)
        xa = np.asarray(xa, dtype=float)
        seg = tb is not None
        if seg:
            tb = np.asarray(tb, dtype=float)
            xb = np.asarray(xb, dtype=float)
        batches, codes = [], []
        rows = [0]

        def batch(p):
            """Append a batch of polynomials (leading shape (k,)); rows."""
            p = _P(p.c.reshape(-1, p.c.shape[-1]),
                   p.e.reshape(-1, p.c.shape[-1]))
            first = rows[0]
            rows[0] += p.c.shape[0]
            batches.append(p)
            return list(range(first, rows[0]))

        with np.errstate(all='ignore'):
            x = _line(xa, xb if seg else None)               # (3,)
            xx = _dot(x, x, 0)
            sigma = _P.const(1.0) + xx
            legs = limits and self.leg_length is not None
            base = limits and self.base_joint_angle is not None
            plat = limits and self.platform_joint_angle is not None
            if legs or base or plat:
                rn = _rn(x, xx)                              # (3, 3)
                tmb = _rounded_line(ta - self.base_points,
                                    tb - self.base_points if seg else None)
                a = _P.const(self.platform_points)           # (6, 3)
            if legs or base:
                home = _P.const(self.home_rotation, _HOME_ERROR)
                w = sigma * tmb + _matvec(home, _matvec(rn, a))  # sigma u
                ww = _dot(w, w, 1)                           # (6,)
            if legs:
                s2 = sigma * sigma
                high = self.leg_length[:, 1] ** 2
                low = self.leg_length[:, 0] ** 2
                r = batch(_P.const(high, _ROUND * high) * s2 - ww)
                for i in range(6):
                    codes.append((f'leg_length_max:{i + 1}', [[r[i]]]))
                r = batch(ww - _P.const(low, _ROUND * low) * s2)
                for i in range(6):
                    if low[i] > 0.0:
                        codes.append((f'leg_length_min:{i + 1}', [[r[i]]]))
            if base:
                wn = _dot(w, _P.const(self.base_joint_axes), 1)
                self._cone('base_joint_angle', self.base_joint_angle,
                           self.base_joint_axes, wn, ww, batch, codes)
            if plat:
                ht = _P.const(self.home_rotation.T, _HOME_ERROR)
                rt = _P(np.swapaxes(rn.c, 0, 1), np.swapaxes(rn.e, 0, 1))
                wp = _matvec(rt, _matvec(ht, tmb)) + sigma * a  # sigma R^T u
                wn = -_dot(wp, _P.const(self.platform_joint_axes), 1)
                self._cone('platform_joint_angle', self.platform_joint_angle,
                           self.platform_joint_axes, wn, _dot(wp, wp, 1),
                           batch, codes)
            for bound, key, sign in ((self.position_max, 'max', 1.0),
                                     (self.position_min, 'min', -1.0)):
                if bound is None or not limits:
                    continue
                r = batch(_rounded_line(sign * (bound - ta),
                                        sign * (bound - tb) if seg else None))
                for k in range(3):
                    codes.append((f'position_{key}:{_AXES[k]}', [[r[k]]]))
            if limits and self.rotation is not None:
                c = math.cos(math.radians(self.rotation))
                one_minus = _P.const(1.0 - c, _COS_ERROR + 2.5 * _ROUND)
                one_plus = _P.const(1.0 + c, _COS_ERROR + 2.5 * _ROUND)
                r = batch((one_minus - one_plus * xx).expand(0))
                codes.append(('rotation', [r]))
            if steps and seg and self.step_translation is not None:
                d = _rounded_line(np.zeros(3), tb - ta)
                m = self.step_translation
                r = batch((_P.const(m * m, _ROUND * m * m)
                           - _dot(d, d, 0)).expand(0))
                codes.append(('step_translation', [r]))
            if steps and seg and self.step_rotation is not None:
                ch = math.cos(math.radians(0.5 * self.step_rotation))
                ch2 = _P.const(ch * ch, 2.0 * _COS_ERROR + _ROUND)
                xa_c = _P.const(xa)
                sig_a = _P.const(1.0) + _dot(xa_c, xa_c, 0)
                cross = _P.const(1.0) + _dot(xa_c, x, 0)
                r = batch((cross * cross - ch2 * sig_a * sigma).expand(0))
                codes.append(('step_rotation', [r]))
            if not batches:
                return codes, np.zeros((0, 1)), np.zeros((0, 1))
            degree = max(p.degree for p in batches)
            if not limits:
                degree = self._degree(seg)     # the whole set's
            stack = [p.elevate(degree) for p in batches]
            c = np.concatenate([p.c for p in stack])
            e = np.concatenate([p.e for p in stack])
            binomials = _binomials(degree)
            b = c / binomials                        # one rounding each
            eb = (e / binomials * (1.0 + 2.0 * _ROUND) + _ROUND * np.abs(b)
                  + _TINY) * _GROW
        return codes, b, eb

    def _degree(self, segment):
        """Return the degree in ``s`` of :meth:`_conditions`' rows.

        The largest of every limit's polynomials (along a segment): 6 for
        the legs and joint angles (``|w|^2``, ``(w . n)^2``), 2 for the
        rotation and the steps (``x.x``, ``|t - t_a|^2``), 1 for the
        position; 0 at a pose.
        """
        if not segment:
            return 0
        if self.leg_length is not None or self.base_joint_angle is not None \
                or self.platform_joint_angle is not None:
            return 6
        if self.rotation is not None or self.has_step:
            return 2
        return 1

    @staticmethod
    def _cone(name, angles, axes, wn, ww, batch, codes):
        """Clauses of ``angle(w_i, n_i) <= alpha_i`` for the six joints."""
        alpha = np.radians(np.array(angles, dtype=float))
        nn = np.einsum('ij,ij->i', axes, axes)
        c = np.cos(alpha)
        c2 = c * c * nn
        # cos within _COS_ERROR; c * c * nn three roundings, and nn (a sum
        # of three squares) within 4 u of the exact |n|^2.
        err = (2.0 * np.abs(c) * _COS_ERROR + _COS_ERROR ** 2) * nn * 1.01 \
            + 8.0 * _ROUND * c2
        first = batch(wn)
        cone = wn * wn - _P.const(c2, err) * ww
        second = batch(cone)
        third = batch(-cone)
        for i in range(6):
            code = f'{name}:{i + 1}'
            if angles[i] == 90.0:
                codes.append((code, [[first[i]]]))
            elif angles[i] < 90.0:
                codes.append((code, [[first[i]], [second[i]]]))
            else:
                codes.append((code, [[first[i], third[i]]]))

    # -- the fast sufficient test -----------------------------------------
    def _clear(self, ta, xa, tb=None, xb=None):
        """Tell whether every limit provably holds with room to spare.

        A cheap sufficient test, tried before the exact one: ``True`` only
        when every limit holds along the whole segment (at the pose when
        no end ``b`` is given) by more than a margin that covers the
        rounding of this float computation; otherwise the exact test
        decides.  Every ``s`` lies within half the segment of an end, and
        over half the segment

        * the position moves by at most ``|t_b - t_a| / 2``,
        * the rotation turns by at most ``|x_b - x_a|`` (the angular
          velocity of ``R(x(s))`` is ``2 (x' + x x x') / (1 + x.x)``,
          of norm at most ``2 |x'|``: ``x'`` and ``x x x'`` are
          orthogonal),

        so ``u_i`` moves by at most ``D_i = |dt| / 2 + |a_i| |dx|`` and
        turns by at most ``asin(D_i / |u_i|) <= pi D_i / (2 |u_i|)``, and
        the platform axis turns by at most ``|dx|``.  The rotation from
        home (``|x(s)|^2`` is convex), the position (linear) and the step
        translation (monotone) are decided by the ends.  Margins: ``1e-12``
        of the magnitudes that enter each figure (the rounding of these
        few operations is below ``50 u ~ 5.6e-15`` of them) and ``1e-12``
        rad.
        """
        ends = ((ta, xa), (tb, xb)) if tb is not None else ((ta, xa),)
        try:
            ends = [(tuple(map(float, t)), tuple(map(float, x)))
                    for t, x in ends]
        except (TypeError, ValueError, OverflowError):
            return False
        if any(len(t) != 3 or len(x) != 3 for t, x in ends):
            return False
        # The figures below are the ones of the plain formulas, unrolled
        # (the same operations in the same order, so the same floats; the
        # ``0 +`` of Python's sum kept): ``clear_many`` repeats them.
        (t0, x0), (t1, x1) = ends[0], ends[-1]
        d0, d1, d2 = t1[0] - t0[0], t1[1] - t0[1], t1[2] - t0[2]
        dt = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        d0, d1, d2 = x1[0] - x0[0], x1[1] - x0[1], x1[2] - x0[2]
        dx = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if not dt + dx < 1e300:
            return False
        k = self._constants
        rotation, step_rotation = k['rotation'], k['step_rotation']
        step_translation = self.step_translation if len(ends) > 1 else None
        step_rotation = step_rotation if len(ends) > 1 else None
        bounds, legs = k['bounds'], k['legs']
        (h00, h01, h02), (h10, h11, h12), (h20, h21, h22) = k['home']
        atan2, sqrt = math.atan2, math.sqrt
        for t, x in ends:
            tx, ty, tz = t
            big = abs(tx) + abs(ty) + abs(tz)
            if not big < 1e300:
                return False
            a, b, c = x
            xx = a * a + b * b + c * c
            if rotation is not None and not (
                    2.0 * math.atan(sqrt(xx)) * (1.0 + 1e-12) < rotation):
                return False
            for sign, bound, size in bounds:
                for j in range(3):
                    if not sign * (bound[j] - t[j]) > 1e-12 * (size[j] + big):
                        return False
            if step_translation is not None and not \
                    dt * (1.0 + 1e-12) + 1e-12 * big < step_translation:
                return False
            if step_rotation is not None and not \
                    2.0 * dx * (1.0 + 1e-12) < step_rotation:
                return False
            if not legs:
                continue
            if not xx < 1e12:
                return False
            # R_home R(x) as _rodrigues_rows computes it
            d = 1.0 + xx
            e = 1.0 - xx
            q00, q01, q02 = e + 2 * a * a, 2 * (a * b - c), 2 * (a * c + b)
            q10, q11, q12 = 2 * (a * b + c), e + 2 * b * b, 2 * (b * c - a)
            q20, q21, q22 = 2 * (a * c - b), 2 * (b * c + a), e + 2 * c * c
            r00 = (0 + h00 * q00 + h01 * q10 + h02 * q20) / d
            r01 = (0 + h00 * q01 + h01 * q11 + h02 * q21) / d
            r02 = (0 + h00 * q02 + h01 * q12 + h02 * q22) / d
            r10 = (0 + h10 * q00 + h11 * q10 + h12 * q20) / d
            r11 = (0 + h10 * q01 + h11 * q11 + h12 * q21) / d
            r12 = (0 + h10 * q02 + h11 * q12 + h12 * q22) / d
            r20 = (0 + h20 * q00 + h21 * q10 + h22 * q20) / d
            r21 = (0 + h20 * q01 + h21 * q11 + h22 * q21) / d
            r22 = (0 + h20 * q02 + h21 * q12 + h22 * q22) / d
            axes = {}
            for (a0, a1, a2), (b0, b1, b2), a_norm, ab_one, base, plat, \
                    lim in legs:
                u0 = tx + r00 * a0 + r01 * a1 + r02 * a2 - b0
                u1 = ty + r10 * a0 + r11 * a1 + r12 * a2 - b1
                u2 = tz + r20 * a0 + r21 * a1 + r22 * a2 - b2
                length = sqrt(u0 * u0 + u1 * u1 + u2 * u2)
                move = 0.5 * dt + a_norm * dx                     # D_i
                slack = 1e-12 * (big + ab_one + move)
                if not length > 2.0 * (move + slack):
                    return False
                if lim is not None and not (
                        lim[0] < length - move - slack
                        and length + move + slack < lim[1]):
                    return False
                turn = 0.5 * math.pi * (move + slack) / length + 1e-12
                if base is not None:
                    (n0, n1, n2), alpha = base
                    cx = u1 * n2 - u2 * n1
                    cy = u2 * n0 - u0 * n2
                    cz = u0 * n1 - u1 * n0
                    if not atan2(sqrt(cx * cx + cy * cy + cz * cz),
                                 u0 * n0 + u1 * n1 + u2 * n2) + turn < alpha:
                        return False
                if plat is not None:
                    n, alpha = plat
                    m = axes.get(n)
                    if m is None:                   # -R n, once per axis
                        n0, n1, n2 = n
                        m = axes[n] = (-(r00 * n0 + r01 * n1 + r02 * n2),
                                       -(r10 * n0 + r11 * n1 + r12 * n2),
                                       -(r20 * n0 + r21 * n1 + r22 * n2))
                    n0, n1, n2 = m
                    cx = u1 * n2 - u2 * n1
                    cy = u2 * n0 - u0 * n2
                    cz = u0 * n1 - u1 * n0
                    if not atan2(sqrt(cx * cx + cy * cy + cz * cz),
                                 u0 * n0 + u1 * n1 + u2 * n2) + turn \
                            + dx * (1.0 + 1e-12) + 1e-12 < alpha:
                        return False
        return True

    def clear_many(self, ta, xa, tb=None, xb=None):
        """Tell, for many poses or segments at once, where :meth:`_clear` holds.

        The same figures as :meth:`_clear`, elementwise and in the same
        order of operations (numpy's ``+ - * / sqrt`` round as Python's
        do, so they are the same floats), except the arc tangents:
        numpy's ``arctan`` and ``arctan2`` may differ from :mod:`math`'s
        by a few units in the last place, so every angle must clear its
        bound by :data:`ANGLE_SLACK` (1e-9 rad) more.  So a row that is
        True here is True for :meth:`_clear`, and then
        :meth:`violations` (at a pose, no step limit) finds nothing and
        :meth:`check_segment` returns 1.0; a False row may still be clear
        (ask the per-pose calls).

        Parameters
        ----------
        ta, xa : array-like, shape (n, 3)
            Positions and Rodrigues parameters (from home) of the poses,
            or of the segments' starts.
        tb, xb : array-like, shape (n, 3), optional
            The segments' ends.

        Returns
        -------
        ndarray of bool, shape (n,)
        """
        ta = np.asarray(ta, dtype=float).reshape(-1, 3)
        xa = np.asarray(xa, dtype=float).reshape(-1, 3)
        n = ta.shape[0]
        if self.empty:
            return np.ones(n, dtype=bool)
        ends = [(ta, xa)]
        if tb is not None:
            ends.append((np.asarray(tb, dtype=float).reshape(-1, 3),
                         np.asarray(xb, dtype=float).reshape(-1, 3)))
        k = self._constants
        slack_angle = ANGLE_SLACK
        with np.errstate(all='ignore'):
            (t0, x0), (t1, x1) = ends[0], ends[-1]
            d = t1 - t0
            dt = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
                         + d[:, 2] * d[:, 2])
            d = x1 - x0
            dx = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
                         + d[:, 2] * d[:, 2])
            ok = dt + dx < 1e300
            for t, x in ends:
                big = np.abs(t[:, 0]) + np.abs(t[:, 1]) + np.abs(t[:, 2])
                ok &= big < 1e300
                xx = x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1] + x[:, 2] * x[:, 2]
                if k['rotation'] is not None:
                    ok &= 2.0 * np.arctan(np.sqrt(xx)) * (1.0 + 1e-12) + \
                        slack_angle < k['rotation']
                for bound, sign in ((self.position_max, 1.0),
                                    (self.position_min, -1.0)):
                    if bound is None:
                        continue
                    for j in range(3):
                        b = float(bound[j])
                        ok &= sign * (b - t[:, j]) > 1e-12 * (abs(b) + big)
                if len(ends) > 1 and self.step_translation is not None:
                    ok &= dt * (1.0 + 1e-12) + 1e-12 * big < \
                        self.step_translation
                if len(ends) > 1 and k['step_rotation'] is not None:
                    ok &= 2.0 * dx * (1.0 + 1e-12) < k['step_rotation']
                if not k['legs']:
                    continue
                ok &= xx < 1e12
                r = _rodrigues_rows(x.T, xx, k['home'])
                for a, b, a_norm, ab_one, base, plat, lim in k['legs']:
                    u = [t[:, p] + r[p][0] * a[0] + r[p][1] * a[1]
                         + r[p][2] * a[2] - b[p] for p in range(3)]
                    length = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
                    move = 0.5 * dt + a_norm * dx
                    slack = 1e-12 * (big + ab_one + move)
                    ok &= length > 2.0 * (move + slack)
                    if lim is not None:
                        ok &= (lim[0] < length - move - slack) & (
                            length + move + slack < lim[1])
                    turn = 0.5 * math.pi * (move + slack) / length + 1e-12
                    if base is not None:
                        axis, alpha = base
                        ok &= _angles_of(u, axis) + turn + slack_angle < alpha
                    if plat is not None:
                        axis, alpha = plat
                        m = [-(r[p][0] * axis[0] + r[p][1] * axis[1]
                               + r[p][2] * axis[2]) for p in range(3)]
                        ok &= _angles_of(u, m) + turn + dx * (1.0 + 1e-12) \
                            + 1e-12 + slack_angle < alpha
        return ok & np.all(np.isfinite(ta), axis=1) & \
            np.all(np.isfinite(xa), axis=1) & np.all(
                np.isfinite(ends[-1][0]), axis=1) & np.all(
                np.isfinite(ends[-1][1]), axis=1)

    # -- at a pose --------------------------------------------------------
    def violations(self, t, x, previous=None):
        """Limits not proved at a pose (and on the step from ``previous``).

        Parameters
        ----------
        t : array-like, shape (3,)
            Position, base frame, metres.
        x : array-like, shape (3,)
            Rodrigues parameters from home (``R = R_home R(x)``).
        previous : (array-like (3,), array-like (3,)), optional
            ``(t, x)`` of the previous forwarded pose: adds the step limits.

        Returns
        -------
        list of Violation
            Empty when every limit is proved to hold; a limit within
            rounding of its bound is listed too.  Codes as in
            :data:`CODES`, legs numbered from 1.
        """
        if self.empty:
            return []
        steps = previous is not None and self.has_step
        clear = self._clear(t, x)
        if clear and not steps:
            return []
        t = np.asarray(t, dtype=float)
        x = np.asarray(x, dtype=float)
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
            raise ValueError('violations: expected a finite pose')
        if clear:
            found = []
        else:
            codes, b, e = self._conditions(t, x, steps=False)
            b, e = b[:, :1].tolist(), e[:, :1].tolist()
            found = [code for code, clauses in codes
                     if _state(b, e, clauses) != 1]
        with np.errstate(all='ignore'):
            out = [Violation(code, *self._figures(code, t, x))
                   for code in found]
        if steps:
            t0 = np.asarray(previous[0], dtype=float)
            x0 = np.asarray(previous[1], dtype=float)
            # only the step conditions, at the segment's end
            codes, b, e = self._conditions(t0, x0, t, x, limits=False)
            b, e = b[:, -1:].tolist(), e[:, -1:].tolist()
            for code, clauses in codes:
                if _state(b, e, clauses) != 1:
                    out.append(Violation(code, *self._step_figures(
                        code, t0, x0, t, x)))
        return out

    def _figures(self, code, t, x):
        """Value and bound of a code, for the report (metres, degrees)."""
        kind, _, which = code.partition(':')
        r = self.home_rotation @ _rodrigues_matrix(x)
        u = t + self.platform_points @ r.T - self.base_points
        if kind.startswith('leg_length'):
            i = int(which) - 1
            col = 1 if kind.endswith('max') else 0
            return float(np.linalg.norm(u[i])), float(self.leg_length[i, col])
        if kind == 'base_joint_angle':
            i = int(which) - 1
            return _angle_between(u[i], self.base_joint_axes[i]), \
                float(self.base_joint_angle[i])
        if kind == 'platform_joint_angle':
            i = int(which) - 1
            return _angle_between(-u[i], r @ self.platform_joint_axes[i]), \
                float(self.platform_joint_angle[i])
        if kind.startswith('position'):
            k = _AXES.index(which)
            bound = self.position_max if kind.endswith('max') \
                else self.position_min
            return float(t[k]), float(bound[k])
        return math.degrees(2.0 * math.atan(float(np.linalg.norm(x)))), \
            float(self.rotation)

    def _step_figures(self, code, t0, x0, t, x):
        if code == 'step_translation':
            return float(np.linalg.norm(t - t0)), float(self.step_translation)
        dot = abs(1.0 + float(x0 @ x)) / math.sqrt(
            (1.0 + float(x0 @ x0)) * (1.0 + float(x @ x)))
        return math.degrees(2.0 * math.acos(min(1.0, dot))), \
            float(self.step_rotation)

    # -- along a segment --------------------------------------------------
    def check_segment(self, ta, xa, tb, xb, first_only=True):
        """Every limit along the straight segment ``(ta, xa) -> (tb, xb)``.

        Parameters
        ----------
        ta, xa, tb, xb : array-like, shape (3,)
            Positions and Rodrigues parameters (from home) of the ends; the
            step limits are measured from ``(ta, xa)``.
        first_only : bool
            Stop once the executable fraction is known (the guard's use);
            otherwise every crossing of every limit is listed.

        Returns
        -------
        SegmentLimits
        """
        if self.empty or self._clear(ta, xa, tb, xb):
            return SegmentLimits(1.0)
        ends = [np.asarray(v, dtype=float) for v in (ta, xa, tb, xb)]
        if not all(np.all(np.isfinite(v)) for v in ends):
            return SegmentLimits(0.0, reason='overflow')
        codes, b, e = self._conditions(*ends)
        if not codes:
            return SegmentLimits(1.0)
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(e))):
            return SegmentLimits(0.0, codes[0][0], reason='overflow')
        proved = np.all(b > e, axis=1)
        open_codes = [(code, clauses) for code, clauses in codes
                      if not all(any(proved[i] for i in clause)
                                 for clause in clauses)]
        if first_only and len(open_codes) > 1:
            # The limit that stops the step first, first (an estimate from
            # values on a grid): the others then only need [0, fraction].
            values = b @ _grid(b.shape[1] - 1)
            order = []
            for code, clauses in open_codes:
                ok = np.ones(values.shape[1], dtype=bool)
                for clause in clauses:
                    ok &= np.any(values[clause] > 0.0, axis=0)
                bad = np.flatnonzero(~ok)
                order.append(bad[0] if bad.size else values.shape[1])
            rank = np.argsort(order, kind='stable')
            open_codes = [open_codes[k] for k in rank]
        fraction, stopped, crossings = 1.0, None, []
        for code, clauses in open_codes:
            rows = sorted({i for clause in clauses for i in clause})
            local = [[rows.index(i) for i in clause] for clause in clauses]
            cb, ce = b[rows], e[rows]
            if first_only:
                f = _prefix(cb, ce, local, fraction)
                if f < fraction:
                    fraction, stopped = f, code
                    crossings = [LimitCrossing(code, f, 'exit')]
                if fraction == 0.0:
                    break
            else:
                f, found = _walk(cb, ce, local)
                crossings += [LimitCrossing(code, s, kind)
                              for s, kind in found]
                if f < fraction:
                    fraction, stopped = f, code
        crossings.sort(key=lambda c: c.s)
        return SegmentLimits(fraction, stopped, crossings)


def _rodrigues_matrix(x):
    x = np.asarray(x, dtype=float)
    xx = float(x @ x)
    skew = np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]],
                     [-x[1], x[0], 0.0]])
    return (2.0 * (np.outer(x, x) + skew) + (1.0 - xx) * np.eye(3)) / \
        (1.0 + xx)


def _rodrigues_rows(x, xx, home):
    """Rows of ``R_home R(x)`` in plain floats."""
    a, b, c = x
    d = 1.0 + xx
    e = 1.0 - xx
    rx = ((e + 2 * a * a, 2 * (a * b - c), 2 * (a * c + b)),
          (2 * (a * b + c), e + 2 * b * b, 2 * (b * c - a)),
          (2 * (a * c - b), 2 * (b * c + a), e + 2 * c * c))
    return [[sum(home[p][q] * rx[q][j] for q in range(3)) / d
             for j in range(3)] for p in range(3)]


def _angle_of(u, n):
    """Angle between two 3-vectors of plain floats, radians (atan2)."""
    cx = u[1] * n[2] - u[2] * n[1]
    cy = u[2] * n[0] - u[0] * n[2]
    cz = u[0] * n[1] - u[1] * n[0]
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz),
                      u[0] * n[0] + u[1] * n[1] + u[2] * n[2])


def _angles_of(u, n):
    """:func:`_angle_of` elementwise (``u``, ``n``: 3 arrays or floats)."""
    cx = u[1] * n[2] - u[2] * n[1]
    cy = u[2] * n[0] - u[0] * n[2]
    cz = u[0] * n[1] - u[1] * n[0]
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz),
                      u[0] * n[0] + u[1] * n[1] + u[2] * n[2])


def _angle_between(a, b):
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))),
                                   float(a @ b)))


# -- the sign decisions ------------------------------------------------------

def _state(b, e, clauses):
    """+1 if every clause holds on the piece, -1 if one fails, else 0.

    ``b``, ``e``: the rows' coefficients and error bounds, as lists of
    floats (pieces are small: plain Python beats numpy's per-call cost).
    """
    inside = {}
    result = 1
    for clause in clauses:
        for i in clause:
            held = inside.get(i)
            if held is None:
                held = inside[i] = all(
                    x > y for x, y in zip(b[i], e[i]))
            if held:
                break
        else:
            if all(all(x < -y for x, y in zip(b[i], e[i])) for i in clause):
                return -1
            result = 0
    return result


def _halves(b, e):
    """Split every row at 1/2 (de Casteljau), carrying the error bounds.

    Rows are lists of floats; the arithmetic is elementwise (the same
    floats as the array form ``(b[:-1] + b[1:]) * 0.5``, ...).
    """
    left_b, left_e, right_b, right_e = [], [], [], []
    tiny = _TINY
    for rb, re in zip(b, e):
        lb, le, hb, he = [rb[0]], [re[0]], [rb[-1]], [re[-1]]
        for _ in range(len(rb) - 1):
            nb = [(p + q) * 0.5 for p, q in zip(rb, rb[1:])]
            re = [(p + q) * 0.5000000000000003 + 2.3e-16 * abs(v) + tiny
                  for p, q, v in zip(re, re[1:], nb)]
            rb = nb
            lb.append(rb[0])
            le.append(re[0])
            hb.append(rb[-1])
            he.append(re[-1])
        left_b.append(lb)
        left_e.append(le)
        right_b.append(hb[::-1])
        right_e.append(he[::-1])
    return (left_b, left_e), (right_b, right_e)


def _prefix(b, e, clauses, stop=1.0):
    """Certified ``f`` with every clause holding on [0, f] (0: none).

    Depth first, left first: every piece left of the one examined is
    proved, so the first piece that is not ends the admissible prefix.
    The search ends at ``stop`` (a smaller fraction is already known).
    """
    b, e = np.asarray(b).tolist(), np.asarray(e).tolist()
    if _state([r[:1] for r in b], [r[:1] for r in e], clauses) != 1:
        return 0.0
    stack = [(0.0, 1.0, b, e, 0)]
    pieces = 0
    while stack:
        lo, hi, b, e, depth = stack.pop()
        if lo >= stop:
            return stop
        pieces += 1
        state = _state(b, e, clauses)
        if state == 1:
            continue
        if state == -1 or depth >= MAX_DEPTH or pieces >= MAX_PIECES:
            return lo
        left, right = _halves(b, e)
        mid = 0.5 * (lo + hi)
        stack.append((mid, hi) + right + (depth + 1,))
        stack.append((lo, mid) + left + (depth + 1,))
    return 1.0


def _walk(b, e, clauses):
    """Classify all of [0, 1]: the certified prefix and the crossings.

    Returns
    -------
    (float, list of (float, str))
    """
    pieces = []                                  # (lo, hi, state)
    stack = [(0.0, 1.0, np.asarray(b).tolist(), np.asarray(e).tolist(), 0)]
    count = 0
    while stack:
        lo, hi, b, e, depth = stack.pop()
        count += 1
        state = _state(b, e, clauses)
        if state or depth >= MAX_DEPTH or count >= MAX_PIECES:
            if count >= MAX_PIECES:
                pieces.append((lo, 1.0, 0))
                break
            pieces.append((lo, hi, state))
            continue
        left, right = _halves(b, e)
        mid = 0.5 * (lo + hi)
        stack.append((mid, hi) + right + (depth + 1,))
        stack.append((lo, mid) + left + (depth + 1,))
    runs = []                                    # merged (lo, hi, state)
    for lo, hi, state in pieces:
        if runs and runs[-1][2] == state:
            runs[-1] = (runs[-1][0], hi, state)
        else:
            runs.append((lo, hi, state))
    fraction = runs[0][1] if runs[0][2] == 1 else 0.0
    found = []
    for k, (lo, hi, state) in enumerate(runs):
        before = runs[k - 1][2] if k else None
        after = runs[k + 1][2] if k + 1 < len(runs) else None
        if state == -1 and before is None:
            found.append((0.0, 'exit'))          # violated at the start
        elif state != 0:
            continue                             # decided pieces are
        elif before in (1, None) and after == -1:  # next to an undecided
            found.append((0.5 * (lo + hi), 'exit'))  # one (never adjacent)
        elif before == -1 and after == 1:
            found.append((0.5 * (lo + hi), 'entry'))
        elif before == 1 or after == 1:
            found.append((0.5 * (lo + hi), 'touch'))
        elif before is None and after is None:
            found.append((0.0, 'touch'))         # undecided all along
    return fraction, found


def clamp_fraction(fraction, margin=CLAMP_MARGIN):
    """Return the fraction of a step to forward when not all is admissible.

    ``fraction * (1 - margin)``: the clamped pose stays ``margin`` of the
    executable part short of the limit that stops the step (1 % by
    default), so that the next step starts inside the limits, not on one.
    A whole step (1.0) is kept; a result below :data:`CLAMP_MINIMUM` is 0
    (hold).

    Parameters
    ----------
    fraction : float
        A certified executable fraction (``SegmentLimits.
        executable_fraction``, or the smaller of it and the singularity
        check's).
    margin : float
        In [0, 1).
    """
    f = float(fraction)
    if not 0.0 <= margin < 1.0:
        raise ValueError(f'margin: expected a number in [0, 1), got '
                         f'{margin!r}')
    if not f > 0.0:
        return 0.0
    if f >= 1.0:
        return 1.0
    out = f * (1.0 - margin)
    return out if out >= CLAMP_MINIMUM else 0.0


def interpolate(ta, xa, tb, xb, s):
    """Return the pose at ``s`` of the segment, ``(t(s), x(s))``."""
    ta, xa, tb, xb = (np.asarray(v, dtype=float) for v in (ta, xa, tb, xb))
    return ta * (1.0 - s) + tb * s, xa * (1.0 - s) + xb * s
