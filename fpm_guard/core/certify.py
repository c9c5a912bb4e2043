r"""Certified singularity-free regions: prove ``det J != 0`` over a box.

The region is a box of positions ``t`` and a cube of Rodrigues parameters
``x`` measured from home, every component in ``[-tan(DEG/2), tan(DEG/2)]``
(the cube holds every rotation of at most ``DEG`` from home).  The answer
is one of

* ``certified``: ``N(t, x) = (1 + x.x)^3 det J`` keeps one strict sign over
  the whole region, proved with every rounding error bounded; with the sign
  and a certified lower bound of ``|det J_n|`` over the region;
* ``singular``: a pose of the region where ``|det J_n| <= 1e-9``
  (``witness``), with two poses of the region of proved opposite signs of
  ``det J`` (``witness_pair``) when the locus crosses the region;
* ``undecided``: the box budget (or the time budget) ran out; the
  unresolved boxes and the smallest sampled ``|det J_n|`` are reported.

Method (tensor-product Bernstein expansion with subdivision):

* the exact polynomial's coefficients (degree <= 3 in each position
  component, <= 6 in each Rodrigues component) become a dense tensor of
  shape (4, 4, 4, 7, 7, 7) and, by an affine change of each variable to
  [0, 1] and the monomial to Bernstein conversion, the Bernstein
  coefficients of ``N`` over the region; the same computation in absolute
  values bounds their rounding (:data:`ROOT_ROUNDING`), the polynomial's
  own coefficient bounds included;
* ``N`` lies between the smallest and the largest Bernstein coefficient
  over the box (convex hull property), and the corner coefficients are the
  values of ``N`` at the corners, so a box whose coefficients all exceed
  the error bound is certified, and two corners of proved opposite signs
  prove a crossing;
* an undecided box is halved along the variable with the largest bound on
  the variation of ``N`` (de Casteljau at 1/2, exact dyadic weights, the
  rounding of every halving added to the bound), depth first, so memory
  stays bounded by the depth.

References
----------
J. Garloff, The Bernstein algorithm, Interval Computations 2 (1993);
J.-P. Merlet, ALIAS (interval analysis for parallel robots);
R. Di Gregorio, Singularity-locus expression of a class of parallel
mechanisms, section 3.3 (the polynomial).
"""

from dataclasses import dataclass
from dataclasses import field
from functools import lru_cache
import heapq
from math import comb
import time

from fpm_guard.core import rotations as rot
import numpy as np

#: Boxes examined before the answer is ``undecided``.
DEFAULT_MAX_BOXES = 20000

#: A witness pose has a computed ``|det J_n|`` at most this.
WITNESS_TOLERANCE = 1e-9

#: Relative bound on the rounding of the root conversion, applied to the
#: same computation in absolute values.  Each entry of a variable's
#: conversion matrix ``A = M T`` goes through at most 20 rounded operations
#: (powers of the box's low end and width, a binomial, the ratio of
#: binomials, a sum of 7 products): ``gamma_20``; each of the six mode
#: products is a sum of at most 7 products: ``gamma_7``.  In all at most
#: ``6 (20 + 7) = 162`` roundings deep, ``gamma_162 ~ 1.8e-14``; the bound
#: is 1e-13, a margin of about 5.5.
ROOT_ROUNDING = 1e-13

#: Relative rounding of one halving (a sum of at most 7 products of
#: dyadic weights, rows summing to 1: ``gamma_7 ~ 7.8e-16``), with a margin.
_HALVING = 1e-15

#: Absolute slack per halving for subnormal values (never reached in
#: practice; keeps the bound sound if it were).
_TINY = 1e-300

#: Halvings of one variable before a box is left unresolved: pieces of
#: ``2**-MAX_SPLITS`` of the region's width.
MAX_SPLITS = 40

#: Total halvings of one box before it is left unresolved (bounds the
#: depth of the stack, hence the memory: one 176 kB tensor per level).
MAX_DEPTH = 120

#: Extra boxes spent on raising the bound of a certified region.
DEFAULT_REFINE = 200

#: Unresolved boxes listed in a result (all are counted).
LISTED_BOXES = 20

_U = 2.0 ** -53

#: ``|d (R(x) a) / dx| <= 2 (1 + |x|) / (1 + x.x) |a| <= 2.4143 |a|``.
_ROTATION_LIPSCHITZ = 2.0 * 1.20711


@lru_cache(maxsize=None)
def _halving_matrices():
    """De Casteljau at 1/2 as matrices, both halves stacked (exact weights).

    Returns ``{n + 1: S}`` with ``S`` of shape ``(2 (n + 1), n + 1)``: rows
    ``0..n`` the left half, ``n + 1..2n + 1`` the right half.
    """
    out = {}
    for n in (3, 6):
        left = np.zeros((n + 1, n + 1))
        right = np.zeros((n + 1, n + 1))
        for i in range(n + 1):
            for j in range(i + 1):
                left[i, j] = comb(i, j) / 2.0 ** i
            for j in range(i, n + 1):
                right[i, j] = comb(n - i, j - i) / 2.0 ** (n - i)
        out[n + 1] = np.vstack([left, right])
    return out


@lru_cache(maxsize=None)
def _to_bernstein(n):
    """Monomial (on [0, 1]) to Bernstein matrix: ``C(i, j) / C(n, j)``."""
    return np.array([[comb(i, j) / comb(n, j) if j <= i else 0.0
                      for j in range(n + 1)] for i in range(n + 1)])


def _conversion(n, low, width, absolute=False):
    """Matrix taking the monomials of ``v`` to Bernstein in ``w`` on [0, 1].

    ``v = low + width w``; ``v^m = sum_j C(m, j) low^(m - j) width^j w^j``.
    With ``absolute``, ``|low|`` (the absolute construction).
    """
    low = abs(low) if absolute else low
    lp = [1.0]
    wp = [1.0]
    for _ in range(n):
        lp.append(lp[-1] * low)
        wp.append(wp[-1] * width)
    t = np.zeros((n + 1, n + 1))
    for m in range(n + 1):
        for j in range(m + 1):
            t[j, m] = comb(m, j) * lp[m - j] * wp[j]
    return _to_bernstein(n) @ t


def _mode_product(matrix, tensor, axis):
    """Apply ``matrix`` along one axis of ``tensor`` (contiguous result)."""
    shape = tensor.shape
    pre = int(np.prod(shape[:axis], dtype=np.int64))
    x = tensor.reshape(pre, shape[axis], -1)
    out = np.matmul(matrix, x)
    new = shape[:axis] + (matrix.shape[0],) + shape[axis + 1:]
    return out.reshape(new)


def _dense(polynomial, values):
    """Spread the (20, 84) coefficients as a (4, 4, 4, 7, 7, 7) tensor."""
    te, xe = polynomial.t_exponents, polynomial.x_exponents
    out = np.zeros((4, 4, 4, 7, 7, 7))
    out[te[:, 0][:, None], te[:, 1][:, None], te[:, 2][:, None],
        xe[:, 0][None], xe[:, 1][None], xe[:, 2][None]] = values
    return out


def _root(polynomial, low, width):
    """Bernstein coefficients of ``N`` over the region and their error bound.

    Returns
    -------
    (ndarray (4, 4, 4, 7, 7, 7), float)
        Coefficients and a bound on ``|b - b_exact|`` for every one of
        them, where ``b_exact`` are the exact Bernstein coefficients of the
        exact polynomial of the geometry over the box ``[low, low +
        width]`` (``width`` rounded up, so the box holds the region).
    """
    b = _dense(polynomial, polynomial.coefficients)
    a = _dense(polynomial, ROOT_ROUNDING * np.abs(polynomial.coefficients)
               + polynomial.error * (1.0 + 1e-12))
    with np.errstate(all='ignore'):       # overflow: refused by the caller
        for k in range(6):
            n = 3 if k < 3 else 6
            b = _mode_product(_conversion(n, low[k], width[k]), b, k)
            a = _mode_product(_conversion(n, low[k], width[k], True), a, k)
        # The absolute construction: non-negative terms, relative rounding
        # under gamma_200; 1e-13 covers it.
        error = float(np.max(a)) * (1.0 + 1e-13)
    return b, error


def _split(b, axis):
    """Halve a box's coefficients along one axis: (left, right)."""
    n = b.shape[axis]
    both = _mode_product(_halving_matrices()[n], b, axis)
    index = [slice(None)] * 6
    index[axis] = slice(0, n)
    left = np.ascontiguousarray(both[tuple(index)])
    index[axis] = slice(n, 2 * n)
    right = np.ascontiguousarray(both[tuple(index)])
    return left, right


_CORNERS = np.ix_([0, 3], [0, 3], [0, 3], [0, 6], [0, 6], [0, 6])


def _axis(b, splits, width):
    """Choose the variable to halve: where ``N`` seems to vary most.

    A heuristic (the proof does not depend on it): the largest difference
    between the coefficients at the two ends of each variable, among the
    variables not yet at their finest width.
    """
    best, axis = -1.0, 0
    for k in range(6):
        if splits[k] >= MAX_SPLITS or width[k] == 0.0:
            continue
        index = [slice(None)] * 6
        index[k] = 0
        first = b[tuple(index)]
        index[k] = -1
        change = float(np.max(np.abs(b[tuple(index)] - first)))
        if change > best:
            best, axis = change, k
    return axis


def _corner_points(wlo, whi):
    """List the 64 corners (in [0, 1]^6) in ``_CORNERS`` order, (64, 6)."""
    grid = np.stack(np.meshgrid(*[[lo, hi] for lo, hi in zip(wlo, whi)],
                                indexing='ij'), axis=-1)
    return grid.reshape(64, 6)


@dataclass
class Region:
    """Positions in a box and Rodrigues parameters (from home) in a cube."""

    position_min: tuple
    position_max: tuple
    rotation_max_deg: float
    #: ``tan(DEG / 2)`` rounded up: the cube's half-width.
    rodrigues_max: float

    @property
    def low(self):
        """Lower corner ``(t, x)``, (6,)."""
        r = self.rodrigues_max
        return np.array([*self.position_min, -r, -r, -r])

    @property
    def high(self):
        """Upper corner ``(t, x)``, (6,)."""
        r = self.rodrigues_max
        return np.array([*self.position_max, r, r, r])

    def as_dict(self):
        """Return the region as plain lists and floats."""
        return {'position_min': list(self.position_min),
                'position_max': list(self.position_max),
                'rotation_max_deg': self.rotation_max_deg,
                'rodrigues_max': self.rodrigues_max}


def _vector3(value, name):
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name}: expected 3 numbers, got '
                         f'{str(value)[:40]}') from None
    if arr.shape != (3,):
        raise ValueError(f'{name}: expected 3 numbers, got shape '
                         f'{arr.shape}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name}: expected finite numbers, got '
                         f'{arr.tolist()}')
    return tuple(float(v) for v in arr)


def _positive(value, name, integer=False):
    if isinstance(value, bool):
        raise ValueError(f'{name}: expected a positive number, got {value}')
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f'{name}: expected a positive number, got '
                         f'{str(value)[:40]}') from None
    if not np.isfinite(number) or number <= 0.0:
        raise ValueError(f'{name}: expected a positive number, got {value}')
    if integer:
        if number != int(number):
            raise ValueError(f'{name}: expected a positive integer, got '
                             f'{value}')
        return int(number)
    return number


def make_region(mechanism, position_min, position_max, rotation_max_deg):
    """Check and build a :class:`Region` (ValueError naming the field).

    Parameters
    ----------
    mechanism : Mechanism
    position_min, position_max : array-like, shape (3,)
        Corners of the position box, metres; ``min <= max`` componentwise
        (equal is a plane, a line or a point of positions).
    rotation_max_deg : float
        In (0, 180): the Rodrigues cube's half-width is ``tan(DEG / 2)``.

    Returns
    -------
    Region
    """
    low = _vector3(position_min, 'position_min')
    high = _vector3(position_max, 'position_max')
    for k, (a, b) in enumerate(zip(low, high)):
        if a > b:
            raise ValueError(f'position_min: component {"xyz"[k]} ({a:g}) '
                             f'exceeds position_max ({b:g})')
    if isinstance(rotation_max_deg, bool):
        raise ValueError('rotation_max_deg: expected a number of degrees in '
                         f'(0, 180), got {rotation_max_deg}')
    try:
        deg = float(rotation_max_deg)
    except (TypeError, ValueError, OverflowError):
        raise ValueError('rotation_max_deg: expected a number of degrees in '
                         f'(0, 180), got {str(rotation_max_deg)[:40]}') \
            from None
    if not 0.0 < deg < 180.0:
        raise ValueError('rotation_max_deg: expected a number of degrees in '
                         f'(0, 180), got {rotation_max_deg}')
    r = float(np.tan(np.radians(deg) / 2.0))
    # Rounded up by a few units in the last place (tan and radians are
    # each within an ulp or two): the cube holds every rotation <= DEG.
    r = float(np.nextafter(np.nextafter(r * (1.0 + 4.0 * _U), np.inf),
                           np.inf))
    if not np.isfinite(r) or r > 1e6:
        raise ValueError('rotation_max_deg: too close to 180 degrees (the '
                         'Rodrigues parameters exceed 1e6)')
    limit = mechanism.position_limit
    for corner in np.array(np.meshgrid(*zip(low, high))).T.reshape(-1, 3):
        if not np.sum(np.abs(corner)) <= limit:
            raise ValueError('position_min, position_max: the box reaches '
                             "beyond the mechanism's position range "
                             f'(|t_1| + |t_2| + |t_3| <= {limit:.3g} m)')
    return Region(low, high, deg, r)


@dataclass
class CertifyResult:
    """The answer of :func:`certify` (see the module docstring)."""

    result: str
    region: Region
    #: Sign of ``det J`` over the region when certified, else the sign of
    #: the first pose whose sign was proved (0 if none).
    sign: int = 0
    #: Certified lower bound of ``|det J_n|`` over the region (certified
    #: only), else None.
    min_abs_det_normalized_bound: float = None
    #: Smallest ``|det J_n|`` computed at sampled poses of the region (a
    #: grid, and the unresolved boxes): an upper bound of the true minimum
    #: as far as rounding goes, never a proof.
    min_abs_det_normalized_sampled: float = None
    #: A pose with ``|det J_n| <= WITNESS_TOLERANCE`` (singular), a dict.
    witness: dict = None
    #: Two poses of proved opposite signs of ``det J`` (a crossing).
    witness_pair: list = None
    #: Boxes examined.
    boxes: int = 0
    #: Boxes left undecided (undecided only).
    unresolved: int = 0
    #: The first :data:`LISTED_BOXES` unresolved boxes, as regions.
    unresolved_boxes: list = field(default_factory=list)
    #: Deepest subdivision reached (halvings of the region).
    depth: int = 0
    seconds: float = 0.0
    reason: str = ''

    @property
    def certified(self):
        """Tell whether the region is proved free of singularities."""
        return self.result == 'certified'

    def as_dict(self):
        """Return a JSON-ready dict (the CLI's ``--json`` object)."""
        return {'result': self.result, 'region': self.region.as_dict(),
                'sign': self.sign,
                'min_abs_det_normalized_bound':
                    self.min_abs_det_normalized_bound,
                'min_abs_det_normalized_sampled':
                    self.min_abs_det_normalized_sampled,
                'witness': self.witness, 'witness_pair': self.witness_pair,
                'boxes': self.boxes, 'unresolved': self.unresolved,
                'unresolved_boxes': self.unresolved_boxes,
                'depth': self.depth, 'seconds': self.seconds,
                'reason': self.reason}


class _Search:
    """One certification run: the region's map and what was found."""

    def __init__(self, mechanism, region):
        self.mechanism = mechanism
        self.region = region
        self.low = region.low
        high = region.high
        width = high - self.low
        # Rounded up: [low, low + width] holds [low, high].
        self.width = np.where(width > 0.0, np.nextafter(width, np.inf), 0.0)
        self.reference = None          # (sign, pose (6,)) proved by a box
        self.pair = None
        self.witness = None
        lengths = mechanism.characteristic_length
        self.length_cubed = lengths ** 3 * (1.0 + 1e-15)
        plat = mechanism.platform_points
        self.a_norm = np.linalg.norm(plat, axis=1) * (1.0 + 1e-15)
        self.a_one = np.abs(plat).sum(axis=1)
        self.b_one = np.abs(mechanism.base_points).sum(axis=1)

    def pose(self, w):
        """``(t, x)`` of a point of [0, 1]^6 (rounded), clipped to the box."""
        v = self.low + self.width * np.asarray(w, dtype=float)
        return np.clip(v, self.low, self.region.high)

    def outer(self, wlo, whi):
        """Return a box of ``(t, x)`` holding the sub-box (rounded outward)."""
        lo = self.low + self.width * wlo
        hi = self.low + self.width * whi
        pad = 4.0 * _U * (np.abs(self.low) + self.width) + 1e-300
        return lo - pad, hi + pad

    def det_bound(self, magnitude, wlo, whi):
        """Lower bound of ``|det J_n|`` over a box where ``|N| >= magnitude``.

        ``|det J_n| = |N| / ((1 + x.x)^3 prod d_i L^3)``: upper bounds of
        ``1 + x.x`` (the box's largest ``|x_k|``) and of every leg length
        (its value at the box's centre plus the position half-diagonal
        plus ``2.42 |a_i|`` times the Rodrigues half-diagonal: the
        Lipschitz bound of ``x -> R(x) a_i``), rounded up.
        """
        lo, hi = self.outer(wlo, whi)
        big = np.maximum(np.abs(lo), np.abs(hi))
        s = (1.0 + float(np.sum(big[3:] ** 2))) * (1.0 + 1e-15)
        centre = 0.5 * (lo + hi)
        half = np.maximum(hi - centre, centre - lo) * (1.0 + 1e-15)
        tc, xc = centre[:3], centre[3:]
        m = self.mechanism
        legs = tc + m.platform_points @ m.rotation(xc).T - m.base_points
        d = np.sqrt(np.sum(legs * legs, axis=1))
        # Rounding of the centre's legs: 1e-13 of the terms' sizes (about
        # 30 units in the last place, a margin of 15).
        d = d + 1e-13 * (np.sum(np.abs(tc)) + self.a_one + self.b_one)
        d = d + float(np.linalg.norm(half[:3])) + _ROTATION_LIPSCHITZ * \
            self.a_norm * float(np.linalg.norm(half[3:]))
        denominator = s * s * s * float(np.prod(d * (1.0 + 1e-15))) * \
            self.length_cubed * (1.0 + 1e-14)
        return magnitude / denominator * (1.0 - 1e-14)

    def observe(self, sign, w):
        """Note a point of proved sign; True when it opposes the reference."""
        if self.reference is None:
            self.reference = (sign, self.pose(w))
            return False
        if sign != self.reference[0]:
            a = self.reference[1]
            self.pair = (a, self.pose(w)) if self.reference[0] > 0 else \
                (self.pose(w), a)
            return True
        return False


class _Kept:
    """The certified boxes of lowest bound, for :func:`_refine` (bounded)."""

    def __init__(self, size):
        self.size = size
        self.heap = []
        self.floor = np.inf           # bound of the boxes not kept
        self.count = 0

    def add(self, bound, box):
        self.count += 1
        if self.size == 0:
            self.floor = min(self.floor, bound)
            return
        heapq.heappush(self.heap, (bound, self.count, box))
        if len(self.heap) > 2 * self.size:
            self.heap = heapq.nsmallest(self.size, self.heap)
            dropped = self.heap[-1][0]      # at most the dropped ones'
            self.floor = min(self.floor, dropped)
            self.heap.pop()
            heapq.heapify(self.heap)

    def bound(self):
        return min([self.floor] + [entry[0] for entry in self.heap])


def _refine(search, kept, sign, budget):
    """Halve the certified boxes of lowest bound again: (boxes, depth).

    A sub-box's bound is the larger of its own and its parent's (both are
    lower bounds over it).  A child that is not certified again (possible
    only by rounding) keeps its parent's bound, final.
    """
    spent = 0
    depth = 0
    while kept.heap and spent < budget:
        bound, _, (b, e, wlo, whi, splits) = heapq.heappop(kept.heap)
        if bound >= kept.floor or splits.sum() >= MAX_DEPTH or np.all(
                (splits >= MAX_SPLITS) | (search.width == 0.0)):
            kept.floor = min(kept.floor, bound)
            continue
        axis = _axis(b, splits, search.width)
        halves = _split(b, axis)
        e_child = _child_error(b, e)
        mid = 0.5 * (wlo[axis] + whi[axis])
        child = splits.copy()
        child[axis] += 1
        depth = max(depth, int(child.sum()))
        for c, (lo, hi) in zip(halves, _halve(wlo, whi, axis, mid)):
            spent += 1
            low, high = float(c.min()), float(c.max())
            if sign > 0 and low > e_child:
                magnitude = low - e_child
            elif sign < 0 and high < -e_child:
                magnitude = -high - e_child
            else:
                kept.floor = min(kept.floor, bound)
                continue
            own = search.det_bound(magnitude * (1.0 - 4 * _U), lo, hi)
            kept.count += 1
            heapq.heappush(kept.heap, (max(bound, own), kept.count,
                                       (c, e_child, lo, hi, child)))
    return spent, depth


def _child_error(b, e):
    """Bound the error of a halving's coefficients.

    Sums of at most 7 products of dyadic weights, rows summing to 1: the
    parent's bound plus :data:`_HALVING` times the largest coefficient.
    """
    bigger = max(abs(float(b.min())), abs(float(b.max()))) + e
    return (e + _HALVING * bigger + _TINY) * (1.0 + 4 * _U)


def _halve(wlo, whi, axis, mid):
    """Return the two halves' corners in [0, 1]^6."""
    left_hi, right_lo = whi.copy(), wlo.copy()
    left_hi[axis] = mid
    right_lo[axis] = mid
    return (wlo, left_hi), (right_lo, whi)


def _pose_dict(mechanism, v):
    """Evaluate ``(t, x)`` as a pose: a dict for reports, or None."""
    t, x = v[:3], v[3:]
    q = rot.quaternion_from_rodrigues(x, mechanism.home_orientation)
    out = {'position': [float(c) for c in t],
           'orientation': [float(c) for c in q],
           'rodrigues': [float(c) for c in x]}
    try:
        e = mechanism.evaluate(t, q)
    except ValueError as error:       # a zero leg: singular as well
        out.update(det_normalized=0.0, certain=False, reason=str(error))
        return out
    out.update(det_normalized=float(e.det_normalized),
               polynomial=float(e.polynomial),
               polynomial_error=float(e.polynomial_error),
               certain=bool(e.certain))
    return out


def _sign_of(entry):
    if entry['certain']:
        return 1 if entry['det_normalized'] > 0.0 else -1
    return 0


def _bisect(mechanism, positive, negative, iterations=200):
    """Find a pose with ``|det J_n| <= tol`` between two of opposite signs.

    Returns ``(witness or None, [positive, negative] dicts)``: the pair is
    the last bracket whose signs ``Mechanism.evaluate`` proved (its own
    rounding bound), so the pair is verified independently of the boxes.
    """
    a, b = np.array(positive, dtype=float), np.array(negative, dtype=float)
    ea, eb = _pose_dict(mechanism, a), _pose_dict(mechanism, b)
    for e in (ea, eb):
        if abs(e['det_normalized']) <= WITNESS_TOLERANCE:
            return e, None
    if _sign_of(ea) != 1 or _sign_of(eb) != -1:
        return None, None
    pair = [ea, eb]
    for _ in range(iterations):
        mid = 0.5 * (a + b)
        if np.array_equal(mid, a) or np.array_equal(mid, b):
            break
        em = _pose_dict(mechanism, mid)
        if abs(em['det_normalized']) <= WITNESS_TOLERANCE:
            return em, pair
        sign = _sign_of(em)
        if sign == 1:
            a, pair = mid, [em, pair[1]]
        elif sign == -1:
            b, pair = mid, [pair[0], em]
        else:
            break
    return None, pair


def _grid(region, per_axis=3):
    """Sample poses ``(t, x)`` on a grid of the region, (per_axis^6, 6)."""
    axes = [np.linspace(lo, hi, per_axis)
            for lo, hi in zip(region.low, region.high)]
    return np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 6)


def _sample(mechanism, poses):
    """Smallest computed ``|det J_n|`` at poses ``(t, x)`` and where."""
    if len(poses) == 0:
        return None, None
    q = rot.quaternion_from_rodrigues(poses[:, 3:],
                                      mechanism.home_orientation)
    out = mechanism.evaluate_batch(poses[:, :3], q)
    det = np.abs(out['det_normalized'])
    det = np.where(np.isfinite(det), det, np.inf)
    k = int(np.argmin(det))
    return float(det[k]), poses[k]


def certify(mechanism, position_min, position_max, rotation_max_deg,
            max_boxes=DEFAULT_MAX_BOXES, time_budget=None,
            refine=DEFAULT_REFINE):
    """Prove a region free of singularities, or find a singular pose in it.

    Parameters
    ----------
    mechanism : Mechanism
    position_min, position_max : array-like, shape (3,)
        Corners of the box of positions of the platform-frame origin in the
        base frame, metres.
    rotation_max_deg : float
        In (0, 180): Rodrigues parameters from home with every component in
        ``[-tan(DEG/2), tan(DEG/2)]`` (every rotation of at most ``DEG``
        from home, and more).
    max_boxes : int
        Boxes examined before the answer is ``undecided``.
    time_budget : float, optional
        Seconds before the answer is ``undecided``.
    refine : int
        Extra boxes spent, once the region is certified, on raising the
        lower bound of ``|det J_n|`` (the certified boxes of lowest bound
        are halved again); 0 keeps the first bound.

    Returns
    -------
    CertifyResult

    Raises
    ------
    ValueError
        Bad input (the message names the field).

    >>> from fpm_guard.core import Mechanism
    >>> m = Mechanism.from_file()
    >>> r = certify(m, [-0.03, -0.03, 0.27], [0.03, 0.03, 0.33], 10.0)
    >>> r.result, r.sign
    ('certified', -1)
    """
    start = time.perf_counter()
    region = make_region(mechanism, position_min, position_max,
                         rotation_max_deg)
    max_boxes = _positive(max_boxes, 'max_boxes', integer=True)
    if isinstance(refine, bool) or not isinstance(refine, (int, np.integer)) \
            or refine < 0:
        raise ValueError(f'refine: expected a non-negative integer, got '
                         f'{str(refine)[:40]}')
    if time_budget is not None:
        time_budget = _positive(time_budget, 'time_budget')
    search = _Search(mechanism, region)
    result = CertifyResult('undecided', region)
    b, e = _root(mechanism.polynomial, search.low, search.width)
    if not (np.all(np.isfinite(b)) and np.isfinite(e)):
        result.reason = ('the Bernstein coefficients overflow floating '
                         'point (region too large)')
        result.seconds = time.perf_counter() - start
        return result
    stack = [(b, e, np.zeros(6), np.ones(6), np.zeros(6, dtype=int))]
    kept = _Kept(refine)
    unresolved = []
    boxes = 0
    depth = 0
    stop = ''
    while stack:
        if boxes >= max_boxes:
            stop = f'the box budget ran out ({max_boxes} boxes)'
            break
        if time_budget is not None and \
                time.perf_counter() - start > time_budget:
            stop = f'the time budget ran out ({time_budget:g} s)'
            break
        b, e, wlo, whi, splits = stack.pop()
        boxes += 1
        depth = max(depth, int(splits.sum()))
        low, high = float(b.min()), float(b.max())
        sign = 1 if low > e else -1 if high < -e else 0
        if sign:
            magnitude = (low - e if sign > 0 else -high - e) * (1.0 - 4 * _U)
            bound = search.det_bound(magnitude, wlo, whi)
            kept.add(bound, (b, e, wlo, whi, splits))
            if search.observe(sign, wlo):
                break
            continue
        corners = b[_CORNERS].reshape(64)
        signs = np.where(corners > e, 1, np.where(corners < -e, -1, 0))
        if np.any(signs):
            points = _corner_points(wlo, whi)
            if search.reference is None:
                k = int(np.flatnonzero(signs)[0])
                search.observe(int(signs[k]), points[k])
            other = np.flatnonzero(signs == -search.reference[0])
            if other.size:
                search.observe(-search.reference[0], points[other[0]])
                break
        close = np.flatnonzero(signs == 0)
        for k in close[:4]:           # a corner on the locus: a witness?
            entry = _pose_dict(mechanism, search.pose(
                _corner_points(wlo, whi)[k]))
            if abs(entry['det_normalized']) <= WITNESS_TOLERANCE:
                search.witness = entry
                break
        if search.witness is not None:
            break
        if splits.sum() >= MAX_DEPTH or np.all(
                (splits >= MAX_SPLITS) | (search.width == 0.0)):
            unresolved.append((wlo, whi))
            continue
        axis = _axis(b, splits, search.width)
        left, right = _split(b, axis)
        e_child = _child_error(b, e)
        (_, whi_left), (wlo_right, _) = _halve(
            wlo, whi, axis, 0.5 * (wlo[axis] + whi[axis]))
        child = splits.copy()
        child[axis] += 1
        stack.append((right, e_child, wlo_right, whi, child))
        stack.append((left, e_child, wlo, whi_left, child))
    result.boxes = boxes
    result.depth = depth
    if search.pair is not None or search.witness is not None:
        result.result = 'singular'
        if search.witness is not None:
            result.witness = search.witness
            result.reason = 'a pose of the region lies on the locus'
        else:
            witness, pair = _bisect(mechanism, *search.pair)
            result.witness, result.witness_pair = witness, pair
            result.reason = 'det J changes sign in the region'
            if witness is None and pair is None:
                # Cannot happen for proved signs; fail closed regardless.
                result.result = 'undecided'
                result.reason = ('a sign change was found but not '
                                 'confirmed pose by pose')
    elif not stack and not unresolved:
        result.result = 'certified'
        result.sign = search.reference[0]
        extra, deeper = _refine(search, kept, result.sign, refine)
        result.boxes += extra
        result.depth = max(result.depth, deeper)
        result.min_abs_det_normalized_bound = float(kept.bound())
        result.reason = 'det J keeps one strict sign over the region'
    else:
        pending = [(w0, w1) for _, _, w0, w1, _ in stack] + unresolved
        result.unresolved = len(pending)
        result.unresolved_boxes = []
        for w0, w1 in pending[:LISTED_BOXES]:
            lo, hi = search.pose(w0), search.pose(w1)
            result.unresolved_boxes.append(
                {'position_min': lo[:3].tolist(),
                 'position_max': hi[:3].tolist(),
                 'rodrigues_min': lo[3:].tolist(),
                 'rodrigues_max': hi[3:].tolist()})
        result.reason = stop or ('boxes stayed undecided at the finest '
                                 'subdivision (the locus touches them '
                                 'within rounding error)')
    if search.reference is not None and result.sign == 0:
        result.sign = search.reference[0]
    # Samples: a grid of the region, and the unresolved boxes' centres and
    # corners (a touch of the locus shows there).
    samples = [_grid(region)]
    if result.result == 'undecided':
        pending = [(w0, w1) for _, _, w0, w1, _ in stack] + unresolved
        for w0, w1 in pending[:200]:
            samples.append(np.array([search.pose(0.5 * (w0 + w1))]))
            samples.append(np.array([search.pose(p)
                                     for p in _corner_points(w0, w1)]))
    least, where = _sample(mechanism, np.concatenate(samples))
    result.min_abs_det_normalized_sampled = least
    if result.result == 'undecided' and least is not None and \
            least <= WITNESS_TOLERANCE:
        entry = _pose_dict(mechanism, where)
        if abs(entry['det_normalized']) <= WITNESS_TOLERANCE:
            result.result = 'singular'
            result.witness = entry
            result.reason = 'a sampled pose of the region lies on the locus'
    result.seconds = time.perf_counter() - start
    return result


@dataclass
class WorkspaceResult:
    """The answer of :func:`workspace`."""

    center: tuple
    rotation_max_deg: float
    #: Largest half-width found with a certified cube (0 when none was;
    #: then ``certificate`` is None or the rotation-only certificate).
    half_width: float
    #: :func:`certify`'s result for the cube of ``half_width``.
    certificate: CertifyResult = None
    #: Smallest half-width found not certified, and its result (a witness
    #: when singular); None when the search stopped at ``max_half_width``.
    limit_half_width: float = None
    limit: CertifyResult = None
    #: Calls of :func:`certify`.
    steps: int = 0
    seconds: float = 0.0
    reason: str = ''

    @property
    def certified(self):
        """Tell whether some cube (``half_width``, possibly 0) is certified."""
        return self.certificate is not None and self.certificate.certified

    def as_dict(self):
        """Return a JSON-ready dict (the CLI's ``--json`` object)."""
        return {'result': 'certified' if self.certified else (
                    self.certificate.result if self.certificate is not None
                    else 'undecided'),
                'center': list(self.center),
                'rotation_max_deg': self.rotation_max_deg,
                'half_width': self.half_width,
                'certificate': None if self.certificate is None
                else self.certificate.as_dict(),
                'limit_half_width': self.limit_half_width,
                'limit': None if self.limit is None else self.limit.as_dict(),
                'steps': self.steps, 'seconds': self.seconds,
                'reason': self.reason}


def workspace(mechanism, rotation_max_deg, center=None,
              max_boxes=DEFAULT_MAX_BOXES, tolerance=1e-3,
              max_half_width=None, time_budget=None, refine=DEFAULT_REFINE):
    """Find the largest certified cube of positions around a centre.

    Bisection on the half-width ``a`` of the cube ``center +- a`` (every
    position component), at the rotation range ``rotation_max_deg``: the
    first guess is an eighth of the characteristic length, doubled until
    the cube is not certified (or ``max_half_width``), then bisected until
    the bracket is within ``tolerance`` (relative) of its upper end.  The
    answer is always a certified cube (or none): a cube whose
    certification was undecided counts as not certified.

    Parameters
    ----------
    mechanism : Mechanism
    rotation_max_deg : float
        In (0, 180), as for :func:`certify`.
    center : array-like, shape (3,), optional
        Default: the home position.
    max_boxes : int
        Per call of :func:`certify`.
    tolerance : float
        Relative width of the final bracket, in (0, 1).
    max_half_width : float, optional
        Largest half-width tried; default: the characteristic length times
        100, within the mechanism's position range.
    time_budget : float, optional
        Seconds for the whole search (the last bracket is kept).
    refine : int
        :func:`certify`'s ``refine``, for the final certificate only.

    Returns
    -------
    WorkspaceResult
    """
    start = time.perf_counter()
    c = _vector3(mechanism.home_position if center is None else center,
                 'center')
    tolerance = _positive(tolerance, 'tolerance')
    if not tolerance < 1.0:
        raise ValueError(f'tolerance: expected a number in (0, 1), got '
                         f'{tolerance}')
    if time_budget is not None:
        time_budget = _positive(time_budget, 'time_budget')
    reach = float(np.sum(np.abs(c)))
    # a margin of 1e-12 of the range: centre +- cap rounds to at most a few
    # ulps past it, which make_region would refuse
    room = mechanism.position_limit * (1.0 - 1e-12) - reach
    cap = 100.0 * mechanism.characteristic_length
    if max_half_width is not None:
        cap = _positive(max_half_width, 'max_half_width')
    cap = min(cap, room / 3.0)
    if not cap > 0.0:
        raise ValueError("center: outside the mechanism's position range")
    # Validates the rotation (and the centre) once, at half-width 0.
    make_region(mechanism, c, c, rotation_max_deg)
    centre = np.array(c)
    out = WorkspaceResult(c, float(rotation_max_deg), 0.0)

    def left():
        if time_budget is None:
            return None
        return max(time_budget - (time.perf_counter() - start), 1e-3)

    def attempt(a):
        out.steps += 1
        return certify(mechanism, centre - a, centre + a, rotation_max_deg,
                       max_boxes=max_boxes, time_budget=left(), refine=0)

    def expired():
        return time_budget is not None and \
            time.perf_counter() - start > time_budget

    good, bad = 0.0, None
    good_result, bad_result = None, None
    a = min(0.125 * mechanism.characteristic_length, cap)
    first = attempt(a)
    if first.certified:
        good, good_result = a, first
        while good < cap and not expired():
            a = min(2.0 * good, cap)
            r = attempt(a)
            if not r.certified:
                bad, bad_result = a, r
                break
            good, good_result = a, r
    else:
        bad, bad_result = a, first
        zero = attempt(0.0)
        if not zero.certified:
            out.certificate, out.limit_half_width, out.limit = zero, 0.0, zero
            out.reason = ('the rotation range is not certified even at the '
                          'centre')
            out.seconds = time.perf_counter() - start
            return out
        good_result = zero
    while bad is not None and bad - good > tolerance * bad and \
            not expired():
        a = 0.5 * (good + bad)
        r = attempt(a)
        if r.certified:
            good, good_result = a, r
        else:
            bad, bad_result = a, r
    if refine and good_result is not None:
        good_result = certify(mechanism, centre - good, centre + good,
                              rotation_max_deg, max_boxes=max_boxes,
                              time_budget=left(), refine=refine)
        out.steps += 1
        if not good_result.certified:           # only by the time budget
            good_result = None
            good = 0.0
    out.half_width = good
    out.certificate = good_result
    out.limit_half_width, out.limit = bad, bad_result
    if bad is None:
        out.reason = f'certified up to the largest half-width tried ({cap:g})'
    elif expired():
        out.reason = 'the time budget ran out'
    else:
        out.reason = (f'certified at {good:.6g}, not at {bad:.6g} '
                      f'({bad_result.result})')
    out.seconds = time.perf_counter() - start
    return out
