r"""Sign of ``N(s)`` along a straight segment, decided with rounding bounds.

Along ``t(s) = t_a + s (t_b - t_a)``, ``x(s) = x_a + s (x_b - x_a)`` the
singularity polynomial is a univariate polynomial of degree <= 9 in ``s``;
:meth:`SingularityPolynomial.along` gives its coefficients by substituting
the segment into the exact polynomial, together with a bound on the
rounding error of every coefficient.  This module decides the sign of such
a polynomial on [0, 1] rigorously:

* the coefficients become Bernstein coefficients on [0, 1], each an
  interval ``b_k +- e_k`` that holds the exact one;
* if every interval is strictly positive (or strictly negative), so is the
  polynomial on the whole interval (convex hull property);
* otherwise the interval is halved (de Casteljau, the error bounds carried
  along) until each piece is decided, a certified sign change proves a
  crossing, or a piece stays undecided at the depth limit: then the
  answer is ``touch``, a rejection, never a pass.

Statuses (:class:`SignCheck`): ``clear`` (one strict sign on [0, 1]),
``crossing`` (a sign change is proved), ``touch`` (the polynomial comes
within its rounding bound of zero inside, e.g. a tangency), ``start`` /
``end`` (``N`` at ``s = 0`` / ``s = 1`` cannot be told from zero),
``on_locus`` (no coefficient can be told from zero: the segment lies on the
locus as far as floating point can tell) and ``overflow`` (non-finite
coefficients or bounds).  Only ``clear`` is safe.

References
----------
R. T. Farouki, V. T. Rajan, On the numerical condition of polynomials in
Bernstein form, CAGD 4 (1987) (conversion and subdivision).
"""

from dataclasses import dataclass
from dataclasses import field
from functools import lru_cache
from math import comb
from math import isfinite

from fpm_guard.core.polynomial import TOTAL_DEGREE
import numpy as np

#: Degree of ``N(s)`` along a segment: the total degree of ``N``.
DEGREE = TOTAL_DEGREE

#: Halvings of [0, 1] before an undecided piece is called a touch: pieces
#: of 2**-40 ~ 1e-12 of the segment.
MAX_DEPTH = 40

#: Pieces examined before the whole check is called undecided (``touch``).
MAX_PIECES = 600

#: Relative rounding of one de Casteljau average, with a margin: the
#: computed ``(a + b) * 0.5`` is within ``u |result|`` of the exact one.
_AVERAGE = 2.3e-16

#: Relative rounding of the monomial -> Bernstein conversion (10-term sums
#: of products with rounded binomial ratios), with a margin.
_CONVERSION = 1e-14


@dataclass
class SignCheck:
    """The sign of ``N(s)`` on [0, 1] (see the module docstring)."""

    status: str
    #: Sign of ``N`` along the segment when ``clear`` (+1 or -1), else the
    #: sign at ``s = 0`` where known, else 0.
    sign: int = 0
    #: Proved sign changes (``crossing``), and undecided places (``touch``),
    #: as parameters ``s`` in [0, 1]; the first one is where the step
    #: stops being provably safe.
    crossings: list = field(default_factory=list)
    touches: list = field(default_factory=list)

    @property
    def clear(self):
        """Tell whether ``N`` provably keeps one strict sign on [0, 1]."""
        return self.status == 'clear'

    @property
    def first(self):
        """Return the first place where the step stops being provably safe."""
        places = self.crossings + self.touches
        if self.status == 'end':
            places.append(1.0)
        if self.status in ('start', 'on_locus', 'overflow'):
            places.append(0.0)
        return min(places) if places else None


#: The answers of a proved step (shared: never modified).
CLEAR_POSITIVE = SignCheck('clear', 1)
CLEAR_NEGATIVE = SignCheck('clear', -1)


@lru_cache(maxsize=None)
def _bernstein():
    """Monomial -> Bernstein matrix on [0, 1]: ``b_k = sum C(k,j)/C(n,j) c_j``."""
    n = DEGREE
    return np.array([[comb(k, j) / comb(n, j) if j <= k else 0.0
                      for j in range(n + 1)] for k in range(n + 1)])


def bernstein(coefficients, bounds):
    """Bernstein coefficients on [0, 1] of a polynomial given by monomials.

    For polynomials known by their monomial coefficients (the tests' and
    users' constructions); :meth:`SingularityPolynomial.along` gives
    Bernstein coefficients directly.

    Parameters
    ----------
    coefficients : array-like, shape (10,)
        Monomial coefficients, low to high.
    bounds : array-like, shape (10,)
        ``|c_k - exact c_k| <= bounds[k]``.

    Returns
    -------
    (ndarray (10,), ndarray (10,))
        Coefficients and bounds on their errors (conversion included).
    """
    m = _bernstein()
    c = np.asarray(coefficients, dtype=float)
    e = np.asarray(bounds, dtype=float)
    with np.errstate(all='ignore'):         # overflow: refused by callers
        b = m @ c
        eb = (m @ e + _CONVERSION * (m @ np.abs(c))) * (1.0 + 1e-12)
    return b, eb


def monomial(coefficients):
    """Monomial coefficients (low to high) of Bernstein coefficients."""
    return _monomial() @ np.asarray(coefficients, dtype=float)


@lru_cache(maxsize=None)
def _monomial():
    return np.linalg.inv(_bernstein())


def _sign(b, e):
    """+1 / -1 when every interval ``b_k +- e_k`` is of that strict sign."""
    if all(v > w for v, w in zip(b, e)):
        return 1
    if all(v < -w for v, w in zip(b, e)):
        return -1
    return 0


def _value_sign(v, w):
    return 1 if v > w else -1 if v < -w else 0


def _halves(b, e):
    """Split at 1/2 by de Casteljau, carrying the error bounds along."""
    left_b, left_e = [b[0]], [e[0]]
    right_b, right_e = [b[-1]], [e[-1]]
    while len(b) > 1:
        nb = [(p + q) * 0.5 for p, q in zip(b, b[1:])]
        e = [(p + q) * 0.5000000000000003 + _AVERAGE * abs(v)
             for p, q, v in zip(e, e[1:], nb)]
        b = nb
        left_b.append(b[0])
        left_e.append(e[0])
        right_b.append(b[-1])
        right_e.append(e[-1])
    return (left_b, left_e), (right_b[::-1], right_e[::-1])


def _variations(b):
    signs = [v > 0 for v in b]
    return sum(p != q for p, q in zip(signs, signs[1:]))


def _horner(c, s):
    out = 0.0
    for ck in reversed(c):
        out = out * s + ck
    return out


def _locate(c, lo, hi, iterations=40):
    """Return a point of [lo, hi] near a root of ``c`` (plain bisection).

    Where the sign change was proved lies in [lo, hi]; the point is for
    reports, not for the decision, so rounding noise near the root only
    moves it within the piece.
    """
    fa = _horner(c, lo)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        fm = _horner(c, mid)
        if (fm > 0.0) == (fa > 0.0) and fm != 0.0:
            lo, fa = mid, fm
        else:
            hi = mid
        if hi - lo < 1e-12:
            break
    return 0.5 * (lo + hi)


def sign_on_unit_interval(coefficients, bounds, first_only=False):
    """Decide the sign of a degree-9 polynomial on [0, 1] (see the module).

    Parameters
    ----------
    coefficients, bounds : array-like, shape (10,)
        Bernstein coefficients on [0, 1] (:meth:`SingularityPolynomial.
        along`, or :func:`bernstein` of monomial ones) and bounds on their
        errors.
    first_only : bool
        Stop at the first place that is not provably safe (the guard's
        use); otherwise every crossing and touch is listed.

    Returns
    -------
    SignCheck
    """
    b = [float(v) for v in coefficients]
    e = [float(v) for v in bounds]
    if not all(map(isfinite, b)) or not all(map(isfinite, e)):
        return SignCheck('overflow')
    top = b
    if all(abs(v) <= w for v, w in zip(b, e)):
        return SignCheck('on_locus')
    start = _value_sign(b[0], e[0])
    if start == 0:
        return SignCheck('start')
    end = _value_sign(b[-1], e[-1])
    if end == 0:
        return SignCheck('end', start)
    crossings, touches = [], []
    # Depth first, left piece first: every piece to the left of the one
    # examined is decided, so the first unsafe place is found first.
    stack = [(0.0, 1.0, b, e, 0, start)]
    pieces = 0
    while stack:
        lo, hi, b, e, depth, left = stack.pop()
        pieces += 1
        sign = _sign(b, e)
        if sign:
            continue
        right = _value_sign(b[-1], e[-1])
        if left and right and right != left and _variations(b) == 1 and \
                all(abs(v) > w for v, w in zip(b, e)):
            # Exactly one sign variation of certified coefficients: exactly
            # one simple root in the piece (Descartes' rule, Bernstein form).
            crossings.append(_locate(monomial(top).tolist(), lo, hi))
            if first_only:
                break
            continue
        if depth >= MAX_DEPTH or pieces >= MAX_PIECES:
            if left and right and right != left:
                crossings.append(_locate(monomial(top).tolist(), lo, hi))
            else:
                touches.append(0.5 * (lo + hi))
            if first_only or pieces >= MAX_PIECES:
                break
            continue
        (lb, le), (rb, re) = _halves(b, e)
        mid = 0.5 * (lo + hi)
        middle = _value_sign(lb[-1], le[-1])
        if first_only and left and middle and middle != left:
            # A proved sign change in [lo, mid]: locate it and stop.
            crossings.append(_locate(monomial(top).tolist(), lo, mid))
            break
        stack.append((mid, hi, rb, re, depth + 1, middle))
        stack.append((lo, mid, lb, le, depth + 1, left))
    if crossings or touches:
        status = 'crossing' if crossings else 'touch'
        return SignCheck(status, start, sorted(crossings), sorted(touches))
    if start != end:                      # cannot happen: decided pieces
        return SignCheck('crossing', start, [_locate(monomial(top).tolist(), 0.0, 1.0)])
    return SignCheck('clear', start)


def evaluate_polynomial(coefficients, s):
    """``N(s)`` from coefficients (low to high); broadcasts over ``s``."""
    c = np.asarray(coefficients, dtype=float)
    out = np.zeros_like(np.asarray(s, dtype=float))
    for ck in c[::-1]:
        out = out * s + ck
    return out
