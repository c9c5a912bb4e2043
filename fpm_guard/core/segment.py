"""Exact checks between two poses: ``N(s)`` along a straight segment.

Along ``t(s) = t_a + s (t_b - t_a)``, ``x(s) = x_a + s (x_b - x_a)`` the
singularity polynomial is a univariate polynomial of degree <= 9 in ``s``.
Ten samples determine it exactly: we sample at ten fixed Chebyshev nodes on
[0, 1] and apply the precomputed inverse of their Vandermonde matrix.
"""

from functools import lru_cache

import numpy as np

DEGREE = 9

#: Relative tolerance for a touch: ``|N(s*)| <= TOUCH_TOLERANCE * sum |c_k|``
#: at a critical point ``s*`` of ``N(s)`` (``sum |c_k|`` bounds ``|N|`` on
#: [0, 1]).
TOUCH_TOLERANCE = 1e-9


@lru_cache(maxsize=None)
def _nodes():
    k = np.arange(DEGREE + 1)
    nodes = 0.5 - 0.5 * np.cos((2 * k + 1) * np.pi / (2 * (DEGREE + 1)))
    inverse = np.linalg.inv(np.vander(nodes, DEGREE + 1, increasing=True))
    # monomial -> Bernstein coefficients on [0, 1]:
    # b_k = sum_{j <= k} C(k, j) / C(n, j) c_j
    from math import comb
    n = DEGREE
    bern = np.array([[comb(k, j) / comb(n, j) if j <= k else 0.0
                      for j in range(n + 1)] for k in range(n + 1)])
    return nodes, inverse, bern


def sign_certified(coefficients, margin=1e-12):
    """Tell whether ``N(s)`` provably keeps one sign on [0, 1].

    The Bernstein coefficients of a polynomial on [0, 1] bound it (convex
    hull property): if they all share one strict sign, there is no root.
    This is the fast exact path for short steps far from the locus.
    """
    b = _nodes()[2] @ np.asarray(coefficients, dtype=float)
    big = np.max(np.abs(b))
    return bool(big > 0.0 and (np.all(b > margin * big)
                               or np.all(b < -margin * big)))


def segment_nodes():
    """Return the ten sample points in [0, 1], shape (10,)."""
    return _nodes()[0]


def coefficients_from_samples(values):
    """Coefficients (low to high) of the degree-9 polynomial through samples.

    Parameters
    ----------
    values : array-like, shape (10,)
        ``N`` at :func:`segment_nodes`.
    """
    return _nodes()[1] @ np.asarray(values, dtype=float)


def _horner(c, s):
    out = np.zeros_like(np.asarray(s, dtype=float))
    for ck in c[::-1]:
        out = out * s + ck
    return out


def _real_candidates(c, lo=0.0, hi=1.0):
    """Real parts of all roots of ``c`` (low to high) that fall in [lo, hi]."""
    c = np.trim_zeros(np.asarray(c, dtype=float), 'b')
    if c.size < 2:
        return np.empty(0)
    roots = np.roots(c[::-1])
    re = roots.real
    return re[(re >= lo) & (re <= hi)]


def _bisect(c, a, b, fa, iterations=60):
    for _ in range(iterations):
        m = 0.5 * (a + b)
        fm = _horner(c, m)
        if fm == 0.0:
            return m
        if (fm < 0.0) == (fa < 0.0):
            a, fa = m, fm
        else:
            b = m
    return 0.5 * (a + b)


def roots_in_unit_interval(coefficients, tolerance=TOUCH_TOLERANCE,
                           reference=0.0):
    """Real roots in [0, 1] of a polynomial: crossings and touches.

    Between consecutive critical points a polynomial is monotone, so each
    sign change on the partition {0, critical points, 1} holds exactly one
    root, found by bisection; a critical point where ``|N|`` is within
    ``tolerance`` of zero is a touch (a double root).  The real parts of
    every eigenvalue of the derivative's companion matrix in [0, 1] are used
    as partition points (extra points are harmless, so near-real pairs are
    never missed).

    Parameters
    ----------
    coefficients : array-like, shape (k,)
        Low to high.
    tolerance : float
        Relative to ``sum |c_k|`` for touches; relative to ``reference``
        for a polynomial that vanishes identically (its largest value at
        the Chebyshev nodes is compared).
    reference : float
        A typical magnitude of the polynomial (for ``N``, its value where
        ``|det J_n| = 1``), so that round-off-sized coefficients on a
        segment lying on the locus are recognised.

    Returns
    -------
    (ndarray, bool)
        The sorted roots, and True when the polynomial vanishes identically
        (the whole segment lies on the locus).
    """
    c = np.asarray(coefficients, dtype=float)
    scale = np.sum(np.abs(c))
    if not np.isfinite(scale) or scale == 0.0:
        return np.array([0.0]), True
    if c.size == DEGREE + 1 and sign_certified(c) and \
            abs(c[0]) > tolerance * scale and abs(c.sum()) > tolerance * scale:
        return np.empty(0), False
    # Values at the Chebyshev nodes bound |N| on [0, 1] (Lebesgue constant
    # ~2.5) and, unlike the coefficients, carry no amplified round-off.
    magnitude = np.max(np.abs(_horner(c, segment_nodes())))
    if magnitude <= tolerance * reference:
        return np.array([0.0]), True
    c = c / scale
    derivative = c[1:] * np.arange(1, c.size)
    critical = np.unique(np.clip(_real_candidates(derivative), 0.0, 1.0))
    points = np.unique(np.concatenate([[0.0], critical, [1.0]]))
    values = _horner(c, points)
    roots = [p for p, v in zip(points, values) if abs(v) <= tolerance]
    for a, b, fa, fb in zip(points[:-1], points[1:], values[:-1], values[1:]):
        if abs(fa) > tolerance and abs(fb) > tolerance and (fa < 0) != (fb < 0):
            roots.append(_bisect(c, a, b, fa))
    roots = np.sort(np.array(roots, dtype=float))
    if roots.size > 1:
        keep = np.concatenate([[True], np.diff(roots) > 1e-12])
        roots = roots[keep]
    return roots, False


def evaluate_polynomial(coefficients, s):
    """``N(s)`` from coefficients (low to high); broadcasts over ``s``."""
    return _horner(np.asarray(coefficients, dtype=float), s)
