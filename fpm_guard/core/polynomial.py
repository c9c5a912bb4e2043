r"""The explicit singularity polynomial ``N(t, x) = (1 + x.x)^3 det J``.

Construction (exact polynomial arithmetic, no fit, no computer algebra at
run time).  Take the moments about the platform-frame origin ``P = t`` and
write ``w_i = t - B_i`` and ``r_i = R a_i``, so that ``u_i = w_i + r_i`` and
``v_i = r_i x w_i``.  Using only ``R a . R b = a . b`` and
``R a x R b = R (a x b)`` (Section 3 of the paper), every minor reduces to

* ``u_ijk``: a scalar that is affine in ``t`` and affine in the entries of
  ``R`` (eight terms; Eq. 14 with a general origin), and
* ``v_kmn = (v_m . w_n)(v_k . r_n) - (v_m . r_n)(v_k . w_n)`` (Eqs. 16-17),
  a difference of two products of such scalars.

Each such scalar is ``tau^T K rho`` with ``tau = (1, t1, t2, t3)`` and
``rho = (1, R_11, R_12, ..., R_33)``, a 4x10 matrix ``K``.  Then ``det J``
(Eq. 8) is a signed sum of 40 triple products ``K1 (x) K2 (x) K3``.  With the
Rodrigues form ``R = Rn(x) / s(x)``, ``s = 1 + x.x`` (Eq. 20), a scalar is
``tau^T K rho~ / s`` with ``rho~ = (s, Rn_11, ..., Rn_33)``, all quadratic in
``x``, so ``N = s^3 det J`` is the same signed sum of triple products of
``tau^T K rho~``: cubic in ``t``, of degree six in ``x``, exactly.

References
----------
R. Di Gregorio, Singularity-locus expression of a class of parallel
mechanisms, Eqs. (8), (14), (16)-(20).
"""

from functools import lru_cache
from itertools import product
from math import comb

from fpm_guard.core.jacobian import SPLITS
import numpy as np


def _exponents(degree):
    """Exponent triples of total degree <= ``degree``, graded order."""
    return np.array([e for d in range(degree + 1)
                     for e in product(range(d + 1), repeat=3) if sum(e) == d],
                    dtype=np.int64)


@lru_cache(maxsize=None)
def _tables():
    """Geometry-independent tables: monomials and the ``rho~`` products."""
    t_exp = _exponents(3)                                  # (20, 3)
    x_exp = _exponents(6)                                  # (84, 3)
    t_index = {tuple(e): i for i, e in enumerate(t_exp)}
    x_index = {tuple(e): i for i, e in enumerate(x_exp)}
    # tau_a tau_b tau_c -> t monomial (tau = 1, t1, t2, t3).
    mt = np.zeros((64, len(t_exp)))
    for n, (a, b, c) in enumerate(product(range(4), repeat=3)):
        e = [0, 0, 0]
        for k in (a, b, c):
            if k:
                e[k - 1] += 1
        mt[n, t_index[tuple(e)]] = 1.0
    # rho~ as polynomials in x: {exponent: coefficient}.
    unit = [(1, 0, 0), (0, 1, 0), (0, 0, 1)]

    def mono(*idx):
        e = [0, 0, 0]
        for k in idx:
            e[k] += 1
        return tuple(e)

    rho = [{(0, 0, 0): 1.0, (2, 0, 0): 1.0, (0, 2, 0): 1.0, (0, 0, 2): 1.0}]
    skew = {(0, 1): (2, -1.0), (0, 2): (1, 1.0), (1, 0): (2, 1.0),
            (1, 2): (0, -1.0), (2, 0): (1, -1.0), (2, 1): (0, 1.0)}
    for p in range(3):
        for q in range(3):
            poly = {}

            def add(e, c, poly=poly):
                poly[e] = poly.get(e, 0.0) + c
            add(mono(p, q), 2.0)
            if (p, q) in skew:
                k, c = skew[(p, q)]
                add(unit[k], 2.0 * c)
            if p == q:
                add((0, 0, 0), 1.0)
                for k in range(3):
                    add(mono(k, k), -1.0)
            rho.append({e: c for e, c in poly.items() if c != 0.0})
    pair = {}
    for p in range(10):
        for q in range(10):
            acc = {}
            for e1, c1 in rho[p].items():
                for e2, c2 in rho[q].items():
                    e = (e1[0] + e2[0], e1[1] + e2[1], e1[2] + e2[2])
                    acc[e] = acc.get(e, 0.0) + c1 * c2
            pair[p, q] = acc
    mx = np.zeros((1000, len(x_exp)))
    for n, (p, q, r) in enumerate(product(range(10), repeat=3)):
        for e1, c1 in pair[p, q].items():
            for e2, c2 in rho[r].items():
                e = (e1[0] + e2[0], e1[1] + e2[1], e1[2] + e2[2])
                mx[n, x_index[e]] += c1 * c2
    return t_exp, x_exp, mt, mx


def _skew(d, absolute=False):
    if absolute:
        return np.array([[0.0, d[2], d[1]], [d[2], 0.0, d[0]],
                         [d[1], d[0], 0.0]])
    return np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]],
                     [-d[1], d[0], 0.0]])


def _cross(a, b, absolute=False):
    if absolute:
        return np.array([a[1] * b[2] + a[2] * b[1], a[2] * b[0] + a[0] * b[2],
                         a[0] * b[1] + a[1] * b[0]])
    return np.cross(a, b)


def _w(b, absolute=False):
    """``t - b`` as an affine vector: 3x4 matrix ``A`` with ``v = A tau``."""
    return np.hstack([(b if absolute else -b)[:, None], np.eye(3)])


def _cross_ww(bj, bk, absolute=False):
    """``(t - bj) x (t - bk) = t x (bj - bk) + bj x bk`` as 3x4."""
    if absolute:
        return np.hstack([_cross(bj, bk, True)[:, None],
                          _skew(bj + bk, True)])
    return np.hstack([np.cross(bj, bk)[:, None], -_skew(bj - bk)])


def _dot_w(bi, a, absolute=False):
    """Scalar ``(t - bi) . (A tau)`` when ``A``'s linear part is skew."""
    if absolute:
        return np.concatenate([[bi @ a[:, 0]], a[:, 0] + a[:, 1:].T @ bi])
    return np.concatenate([[-bi @ a[:, 0]], a[:, 0] - a[:, 1:].T @ bi])


def _dot_rot(k, a, b, home):
    """Add ``(A tau) . (R_home R(x) b)`` to the scalar ``k`` (4x10)."""
    g = home.T @ a                                          # (3, 4)
    k[:, 1:] += np.einsum('pa,q->apq', g, b).reshape(4, 9)


def _factors(base, plat, home, absolute=False):
    """Return the 40 signed triple products (4x10 factors) summing to det J.

    With ``absolute``, the same computation in absolute values: every input
    is taken as ``|input|``, every subtraction becomes an addition and
    every sign is dropped, so each entry bounds what the entry's terms add
    up to in magnitude (the scale of its rounding error).
    """
    if absolute:
        base, plat, home = np.abs(base), np.abs(plat), np.abs(home)
    w = [_w(b, absolute) for b in base]
    first, second, third = [], [], []
    for s, c, sign in SPLITS:
        i, j, k = s
        cjk, cki, cij = (_cross_ww(base[j], base[k], absolute),
                         _cross_ww(base[k], base[i], absolute),
                         _cross_ww(base[i], base[j], absolute))
        u = np.zeros((4, 10))
        u[:, 0] = _dot_w(base[i], cjk, absolute)
        u[0, 0] += plat[i] @ _cross(plat[j], plat[k], absolute)
        _dot_rot(u, cjk, plat[i], home)
        _dot_rot(u, cki, plat[j], home)
        _dot_rot(u, cij, plat[k], home)
        _dot_rot(u, w[i], _cross(plat[j], plat[k], absolute), home)
        _dot_rot(u, w[j], _cross(plat[k], plat[i], absolute), home)
        _dot_rot(u, w[k], _cross(plat[i], plat[j], absolute), home)
        kk, m, n = c
        x = np.zeros((4, 4, 10))
        _dot_rot(x[0], _cross_ww(base[m], base[n], absolute), plat[m], home)
        _dot_rot(x[1], w[kk], _cross(plat[n], plat[kk], absolute), home)
        _dot_rot(x[2], w[m], _cross(plat[n], plat[m], absolute), home)
        _dot_rot(x[3], _cross_ww(base[kk], base[n], absolute), plat[kk],
                 home)
        if absolute:
            first += [u, u]
        else:
            first += [sign * u, -sign * u]
        second += [x[0], x[2]]
        third += [x[1], x[3]]
    return np.array(first), np.array(second), np.array(third)


def build_coefficients(base_points, platform_points, home_rotation=None):
    """Exact coefficients of ``N(t, x)`` for a geometry.

    Parameters
    ----------
    base_points : array-like, shape (6, 3)
    platform_points : array-like, shape (6, 3)
        In the platform frame.
    home_rotation : array-like, shape (3, 3), optional
        ``R = R_home R(x)``; identity by default.

    Returns
    -------
    ndarray, shape (20, 84)
        ``C[i, j]`` multiplies ``t**t_exp[i] * x**x_exp[j]``.
    """
    base = np.asarray(base_points, dtype=float)
    plat = np.asarray(platform_points, dtype=float)
    home = np.eye(3) if home_rotation is None else np.asarray(home_rotation)
    _, _, mt, mx = _tables()
    f1, f2, f3 = _factors(base, plat, home)
    tensor = np.einsum('nap,nbq,ncr->abcpqr', f1, f2, f3, optimize=True)
    return mt.T @ (tensor.reshape(64, 1000) @ mx)


#: Relative bound on the rounding of :func:`build_coefficients`, applied to
#: the same construction in absolute values (:func:`coefficient_bounds`).
COEFFICIENT_ROUNDING = 1e-12

#: Relative bound on the rounding of :meth:`SingularityPolynomial.along`
#: (each Bernstein coefficient of ``N(s)`` is a sum of products through at
#: most ~150 rounded operations, no subtraction until the sums:
#: ``gamma_150 ~ 1.7e-14``, with a margin).
ALONG_ROUNDING = 1e-13


def coefficient_bounds(base_points, platform_points, home_rotation=None):
    """Bounds on the rounding errors of :func:`build_coefficients`.

    Every entry of the 4x10 factors is computed through at most ~16
    rounded operations (cross and dot products, the home rotation), so its
    error is at most ``gamma_16 ~ 1.8e-15`` times the same computation in
    absolute values (``_factors(..., absolute=True)``; the rounding of
    ``R_home`` itself, a few units in the last place, is inside the same
    margin).  The tensor contraction then adds, per coefficient, at most
    ``3 eta + gamma_1100`` times the contraction of the absolute factors
    (``eta`` the factors' relative bound): under ``1.7e-13``.  The bound is
    :data:`COEFFICIENT_ROUNDING` (1e-12) times that contraction, a margin
    of about 6 (checked against extended precision in the tests).

    Returns
    -------
    ndarray, shape (20, 84)
        ``|C_computed - C_exact| <= bounds`` entrywise, where ``C_exact`` is
        the polynomial of the geometry as given in floats.
    """
    base = np.asarray(base_points, dtype=float)
    plat = np.asarray(platform_points, dtype=float)
    home = np.eye(3) if home_rotation is None else np.asarray(home_rotation)
    _, _, mt, mx = _tables()
    factors = _factors(base, plat, home, absolute=True)
    tensor = np.einsum('nap,nbq,ncr->abcpqr', *factors, optimize=True)
    return COEFFICIENT_ROUNDING * (mt.T @ (tensor.reshape(64, 1000)
                                           @ np.abs(mx)))


@lru_cache(maxsize=None)
def _substitution():
    """Tables of :func:`_substitute` (the polynomial's monomials, graded).

    Rows 0..19 are the position monomials (variables 0..2, homogenized to
    degree 3), rows 20..103 the rotation ones (variables 3..5, degree 6).
    Variable 6 is the homogenizing ``w = (1 - s) + s``.
    """
    n = 7
    p, j = np.meshgrid(np.arange(n), np.arange(n), indexing='ij')
    binomial = np.where(j <= p, np.vectorize(comb)(p, np.minimum(j, p)),
                        0.0)
    shift = np.clip(p - j, 0, n - 1)
    # (i, j) -> i + j, the product of two polynomials in the scaled basis,
    # kept up to degree 6 (every product here is of degree <= 6).
    conv = np.zeros((n * n, n))
    keep = (p + j).ravel() <= n - 1
    conv[np.flatnonzero(keep), (p + j).ravel()[keep]] = 1.0
    rows = []                       # (variable, exponent) of four factors
    for first, exps, degree in ((0, _exponents(3), 3),
                                (3, _exponents(6), 6)):
        for e in exps.tolist():
            rows.append([(first, e[0]), (first + 1, e[1]),
                         (first + 2, e[2]), (6, degree - sum(e))])
    rows = np.array(rows)                               # (104, 4, 2)
    # Factor (variable v, power p) is row v * n + p of the power table.
    index = rows[:, :, 0] * n + rows[:, :, 1]
    first = sorted(set(map(tuple, index[:, :2].tolist())))
    second = sorted(set(map(tuple, index[:, 2:].tolist())))
    pick1 = np.array([first.index(tuple(r)) for r in index[:, :2].tolist()])
    pick2 = np.array([second.index(tuple(r)) for r in index[:, 2:].tolist()])
    return binomial, shift, conv, np.array(first), np.array(second), pick1, \
        pick2


def _convolve(x, y, conv):
    """Products of rows of scaled-Bernstein coefficients, (r, n) each."""
    r, n = x.shape
    return (x[:, :, None] * y[:, None, :]).reshape(r, n * n) @ conv


def _substitute(v0, v1):
    """Substitute a segment into the monomials (scaled Bernstein basis).

    Every variable ``v`` runs linearly, ``v(s) = v0 (1 - s) + v1 s``, and
    ``1 = w = (1 - s) + s``; a monomial homogenized to degree ``d`` (3 for
    the position's, 6 for the rotation's) is then a polynomial in the basis
    ``s^r (1 - s)^(d - r)`` whose coefficients are products of the ends'
    values and binomials (powers by the binomial theorem, products by
    convolution: two variables, the third with ``w``, then the two pairs).
    No subtraction: the same computation in absolute values bounds the
    rounding, and the first and last coefficients are the monomial at each
    end exactly.

    Parameters
    ----------
    v0, v1 : ndarray, shape (k, 6)
        The ends ``(t, x)``; ``k`` substitutions at once (the values and
        their absolute values).

    Returns
    -------
    (ndarray (k, 20, 4), ndarray (k, 84, 7))
        Coefficients of ``s^r (1 - s)^(d - r)`` of each position and
        rotation monomial (graded order), for each substitution.
    """
    binomial, shift, conv, first, second, pick1, pick2 = _substitution()
    k = v0.shape[0]
    n = 7
    powers = np.arange(n)
    with np.errstate(all='ignore'):       # overflow: refused by callers
        ends0 = np.concatenate([v0, np.ones((k, 1))], axis=1)
        ends1 = np.concatenate([v1, np.ones((k, 1))], axis=1)
        p0 = ends0[:, :, None] ** powers                # (k, 7, n)
        p1 = ends1[:, :, None] ** powers
        # (v0 (1-s) + v1 s)^p = sum_j C(p, j) v0^(p-j) v1^j s^j (1-s)^(p-j)
        one = (binomial * p0[:, :, shift] * p1[:, :, None, :]).reshape(
            k, 7 * n, n)
        a = _convolve(one[:, first[:, 0]].reshape(-1, n),
                      one[:, first[:, 1]].reshape(-1, n), conv)
        b = _convolve(one[:, second[:, 0]].reshape(-1, n),
                      one[:, second[:, 1]].reshape(-1, n), conv)
        a = a.reshape(k, -1, n)[:, pick1].reshape(-1, n)
        b = b.reshape(k, -1, n)[:, pick2].reshape(-1, n)
        out = _convolve(a, b, conv).reshape(k, -1, n)
    return out[:, :20, :4], out[:, 20:]


@lru_cache(maxsize=None)
def _bernstein_weights():
    return np.array([1.0 / comb(9, k) for k in range(10)])


class SingularityPolynomial:
    """``N(t, x) = (1 + x.x)^3 det J`` with its exact coefficients.

    Parameters
    ----------
    coefficients : array-like, shape (20, 84)
        From :func:`build_coefficients`; ``C[i, j]`` multiplies
        ``t**t_exponents[i] * x**x_exponents[j]`` (graded order).
    error : array-like, shape (20, 84), optional
        Bounds on the coefficients' rounding errors
        (:func:`coefficient_bounds`); zero by default.  They enter every
        rigorous bound (:meth:`box_bounds`, :meth:`along`).

    Notes
    -----
    Degree <= 3 in the position ``t``, <= 6 in the Rodrigues parameters
    ``x``, <= 9 in total; at most 20 x 84 = 1680 terms.  The partials are
    polynomials too: their coefficients are derived once, exactly, so that
    value and gradient cost two small matrix products.

    >>> import numpy as np
    >>> p = SingularityPolynomial(np.eye(20, 84))  # 1 + t1 x1 + ...
    >>> float(p([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    1.0
    """

    _CHUNK = 2048

    def __init__(self, coefficients, error=None):
        self.t_exponents, self.x_exponents, _, _ = _tables()
        c = np.asarray(coefficients, dtype=float)
        if c.shape != (20, 84):
            raise ValueError('Expected `coefficients` to have shape (20, 84), '
                             f'got {c.shape}.')
        self.coefficients = c
        self.error = (np.zeros_like(c) if error is None
                      else np.asarray(error, dtype=float).reshape(c.shape))
        #: What :meth:`along` bounds its rounding with.
        self._along_bound = ALONG_ROUNDING * np.abs(c) + 1.01 * self.error
        t_index = {tuple(e): i for i, e in enumerate(self.t_exponents)}
        x_index = {tuple(e): i for i, e in enumerate(self.x_exponents)}
        # d/dt_k: rows move to the degree <= 2 t-monomials (first 10).
        # dt_k monomial i -> e_ik * monomial t_low[k, i] (batched path too).
        dt = np.zeros((10, 3, 84))
        dx = np.zeros((20, 3, 56))
        t_low = np.zeros((3, 20), dtype=np.int64)
        t_fac = np.zeros((3, 20))
        for i, e in enumerate(self.t_exponents):
            for k in range(3):
                if e[k]:
                    low = list(e)
                    low[k] -= 1
                    t_low[k, i] = t_index[tuple(low)]
                    t_fac[k, i] = e[k]
                    dt[t_low[k, i], k] += e[k] * c[i]
        for j, e in enumerate(self.x_exponents):
            for k in range(3):
                if e[k]:
                    low = list(e)
                    low[k] -= 1
                    dx[:, k, x_index[tuple(low)]] += e[k] * c[:, j]
        # Batched path (see _batch).
        self._cx_r = np.ascontiguousarray(
            dx.transpose(1, 0, 2).reshape(60, 56))          # (3*20, 56)
        self._t_low, self._t_fac = t_low, t_fac
        #: ``[C | dC/dx1 | dC/dx2 | dC/dx3]``, shape (20, 84 + 3 * 56).
        self._cx = np.concatenate([c, dx.reshape(20, 168)], axis=1)
        #: ``[dC/dt1 | dC/dt2 | dC/dt3]``, shape (10, 3 * 84).
        self._ct = dt.reshape(10, 252)
        self._t_plan = self._build_plan(self.t_exponents)
        self._x_plan = self._build_plan(self.x_exponents)
        self._abs = None
        e = self.t_exponents
        self._t_flat = e[:, 0] * 16 + e[:, 1] * 4 + e[:, 2]
        e = self.x_exponents
        self._x_flat = e[:, 0] * 49 + e[:, 1] * 7 + e[:, 2]

    def terms(self, tolerance=0.0):
        """Non-zero terms as ``(exponents (6,), coefficient)`` pairs.

        Exponents are ``(t1, t2, t3, x1, x2, x3)``; ``tolerance`` is
        relative to the largest coefficient (1e-12 drops round-off).
        """
        c = self.coefficients
        limit = tolerance * np.max(np.abs(c))
        out = []
        for i, te in enumerate(self.t_exponents):
            for j, xe in enumerate(self.x_exponents):
                if c[i, j] != 0.0 and abs(c[i, j]) > limit:
                    out.append((np.concatenate([te, xe]), c[i, j]))
        return out

    def _single_terms(self, t, x):
        """Monomial vectors (20,) and (84,) of one pose (plain floats in)."""
        t1, t2, t3 = t
        x1, x2, x3 = x
        # Products, not **: a float power raises OverflowError where a
        # product gives inf (which the callers then refuse).
        tp = np.multiply.outer(np.multiply.outer(
            [1.0, t1, t1 * t1, t1 * t1 * t1],
            [1.0, t2, t2 * t2, t2 * t2 * t2]),
            [1.0, t3, t3 * t3, t3 * t3 * t3]).ravel().take(self._t_flat)
        px = []
        for v in (x1, x2, x3):
            v2 = v * v
            v4 = v2 * v2
            px.append([1.0, v, v2, v2 * v, v4, v4 * v, v4 * v2])
        xp = np.multiply.outer(np.multiply.outer(px[0], px[1]),
                               px[2]).ravel().take(self._x_flat)
        return tp, xp

    def _single_value(self, tp, xp):
        return float((tp @ self.coefficients) @ xp)

    def _single_gradient(self, tp, xp, cx=None, ct=None):
        """``(dN/dt (3,), dN/dx (3,))`` from :meth:`_single_terms`."""
        cx = self._cx if cx is None else cx
        ct = self._ct if ct is None else ct
        gt = (tp[:10] @ ct).reshape(3, 84) @ xp
        gx = (tp @ cx[:, 84:]).reshape(3, 56) @ xp[:56]
        return gt, gx

    def _single(self, t, x, cx=None, ct=None):
        tp, xp = self._single_terms(t, x)
        cx = self._cx if cx is None else cx
        value = (tp @ cx[:, :84]) @ xp
        return (value,) + self._single_gradient(tp, xp, cx, ct)

    @staticmethod
    def _build_plan(exps):
        """Per degree: (columns, parent columns, variable) to grow monomials."""
        index = {tuple(e): i for i, e in enumerate(exps)}
        plan = []
        for d in range(1, int(exps.sum(axis=1).max()) + 1):
            cols, parents, var = [], [], []
            for i, e in enumerate(exps):
                if e.sum() != d:
                    continue
                k = int(np.flatnonzero(e)[0])
                low = list(e)
                low[k] -= 1
                cols.append(i)
                parents.append(index[tuple(low)])
                var.append(k)
            plan.append((np.array(cols), np.array(parents), np.array(var)))
        return plan

    @staticmethod
    def _grow(values, plan, size):
        """Monomials as rows, shape (size, n), of (3, n) ``values``."""
        out = np.empty((size, values.shape[1]))
        out[0] = 1.0
        for cols, parents, var in plan:
            out[cols] = out[parents] * values[var]
        return out

    def _batch(self, t, x, value, grad):
        # Rows are monomials, columns poses: every gather is contiguous.
        mt = self._grow(np.ascontiguousarray(t.T), self._t_plan, 20)
        mx = self._grow(np.ascontiguousarray(x.T), self._x_plan, 84)
        # N = sum_i mt_i q_i with q = C mx; dN/dt_k = sum_i dmt_i/dt_k q_i;
        # dN/dx_k = sum_i mt_i (dC/dx_k mx)_i: BLAS products with 20
        # outputs per pose, then 20-term sums.
        q = self.coefficients @ mx                          # (20, n)
        value[:] = np.einsum('in,in->n', mt, q)
        dmt = mt[self._t_low] * self._t_fac[:, :, None]     # (3, 20, n)
        grad[:, :3] = np.einsum('kin,in->nk', dmt, q)
        r = (self._cx_r @ mx[:56]).reshape(3, 20, -1)       # (3, 20, n)
        grad[:, 3:] = np.einsum('kin,in->nk', r, mt)

    def box_bounds(self, t_abs, x_abs):
        """Bounds of ``|N|`` and of its six partials over a box.

        Evaluates the polynomials with absolute coefficients at the box
        corner: for every ``|t_k| <= t_abs[k]`` and ``|x_k| <= x_abs[k]``,
        ``|N| <= value`` and ``|dN/dv_k| <= partials[k]``.

        Parameters
        ----------
        t_abs, x_abs : array-like, shape (3,)
            Non-negative half-widths of the box about the origin.

        Returns
        -------
        (float, ndarray (6,))
        """
        if self._abs is None:
            # Bounds for the exact polynomial: |C| plus the coefficients'
            # rounding bounds, through the same derivative tables.
            bound = SingularityPolynomial(np.abs(self.coefficients)
                                          + self.error)
            self._abs = (bound._cx, bound._ct)
        value, gt, gx = self._single(list(t_abs), list(x_abs), *self._abs)
        return float(value), np.concatenate([gt, gx])

    def along(self, ta, xa, tb, xb):
        """``N(s)`` along a straight segment, exactly, with rounding bounds.

        Substitutes ``t = t_a (1 - s) + t_b s``, ``x = x_a (1 - s) + x_b s``
        into the polynomial (no sampling, no fit), in the Bernstein basis
        of degree 9 on [0, 1], and repeats the computation in absolute
        values to bound its rounding.  The first and last coefficients are
        ``N`` at the two ends.

        Parameters
        ----------
        ta, xa, tb, xb : sequences of 3 floats
            Ends of the segment: positions and Rodrigues parameters.

        Returns
        -------
        (ndarray (10,), ndarray (10,))
            The Bernstein coefficients of ``N(s)`` on [0, 1] and bounds on
            their errors (against the exact polynomial of the geometry at
            the given ends: :data:`ALONG_ROUNDING` and :attr:`error`).
        """
        v0 = np.array([*ta, *xa], dtype=float)
        v1 = np.array([*tb, *xb], dtype=float)
        # The value and the same computation in absolute values, together.
        v0 = np.stack([v0, np.abs(v0)])
        v1 = np.stack([v1, np.abs(v1)])
        tm, xm = _substitute(v0, v1)
        g = tm[0].T @ (self.coefficients @ xm[0])            # (4, 7)
        g_abs = tm[1].T @ (self._along_bound @ xm[1])
        b = np.zeros(10)
        e = np.zeros(10)
        for i in range(4):          # products: convolutions, scaled basis
            b[i:i + 7] += g[i]
            e[i:i + 7] += g_abs[i]
        w = _bernstein_weights()
        return b * w, e * w * 1.01

    def __call__(self, position, rodrigues):
        """Evaluate ``N``; broadcasts ``(..., 3)`` inputs to ``(...)``."""
        t = np.asarray(position, dtype=float)
        x = np.asarray(rodrigues, dtype=float)
        shape = np.broadcast_shapes(t.shape, x.shape)[:-1]
        t = np.broadcast_to(t, shape + (3,)).reshape(-1, 3)
        x = np.broadcast_to(x, shape + (3,)).reshape(-1, 3)
        mt = self._grow(np.ascontiguousarray(t.T), self._t_plan, 20)
        mx = self._grow(np.ascontiguousarray(x.T), self._x_plan, 84)
        return np.einsum('in,in->n', mt, self.coefficients @ mx).reshape(
            shape)

    def value_and_gradient(self, position, rodrigues):
        """``N`` and its six partials ``(dN/dt, dN/dx)``.

        Parameters
        ----------
        position : array-like, shape (3,) or (n, 3)
        rodrigues : array-like, shape (3,) or (n, 3)

        Returns
        -------
        (float or ndarray (n,), ndarray (6,) or (n, 6))
        """
        t = np.asarray(position, dtype=float)
        x = np.asarray(rodrigues, dtype=float)
        if t.ndim == 1 and x.ndim == 1:
            value, gt, gx = self._single(t.tolist(), x.tolist())
            return float(value), np.concatenate([gt, gx])
        n = t.shape[0]
        value = np.empty(n)
        grad = np.empty((n, 6))
        for lo in range(0, n, self._CHUNK):
            hi = min(n, lo + self._CHUNK)
            self._batch(t[lo:hi], x[lo:hi], value[lo:hi], grad[lo:hi])
        return value, grad
