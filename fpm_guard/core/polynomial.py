r"""The explicit singularity polynomial ``N(t, x) = (1 + x.x)^3 det J``.

Construction (exact polynomial arithmetic, no fit, no computer algebra at
run time).  Take the moments about the platform-frame origin ``P = t`` and
write ``w_i = t - B_i`` and ``r_i = R a_i``, so that ``u_i = w_i + r_i`` and
``v_i = r_i x w_i``.  Using only ``R a . R b = a . b`` and
``R a x R b = R (a x b)`` (Section 3 of the paper), every minor reduces to

* ``u_ijk``: a scalar that is affine in ``t`` and affine in the entries of
  ``R`` (eight terms; Eq. 14 with a general origin), and
* ``v_kmn = (v_m . w_n)(v_k . r_n) - (v_m . r_n)(v_k . w_n)`` (Eqs. 16-17;
  ``a x (b x c) = (a . c) b - (a . b) c`` applied to ``v_m x v_n``), a
  difference of two products of such scalars.

Each such scalar is ``tau^T K rho`` with ``tau = (1, t1, t2, t3)`` and
``rho = (1, R_11, R_12, ..., R_33)``, a 4x10 matrix ``K``.  Then ``det J``
(Eq. 8) is a signed sum of 40 triple products ``K1 (x) K2 (x) K3``.  With the
Rodrigues form ``R = Rn(x) / s(x)``, ``s = 1 + x.x`` (Eq. 20), a scalar is
``tau^T K rho~ / s`` with ``rho~ = (s, Rn_11, ..., Rn_33)``, all quadratic in
``x``, so ``N = s^3 det J`` is the same signed sum of triple products of
``tau^T K rho~``: cubic in ``t``, of degree six in ``x``, exactly.

Words.  A *monomial* is a product ``t1^a t2^b t3^c`` or ``x1^d x2^e x3^f``
(or their product), without a coefficient; monomials are listed in graded
order (:func:`monomial_exponents`).  A *term* is a summand: a coefficient
times its monomial in ``N`` (what :meth:`SingularityPolynomial.terms`
lists), or one product of an expansion (the 20 terms ``u_ijk v_lmn`` of
Eq. 8, the eight of Eq. 14).

References
----------
R. Di Gregorio, Singularity-locus expression of a class of parallel
mechanisms, Eqs. (8), (14), (16)-(20).
"""

from functools import lru_cache
from itertools import product
import math
from math import comb

from fpm_guard.core.jacobian import SPLITS
import numpy as np

#: Degree of ``N`` in the position ``t``: each of the three factors of a
#: triple product (``u_ijk`` and the two of ``v_kmn``) is affine in ``t``.
POSITION_DEGREE = 3

#: Degree of ``N`` in the Rodrigues parameters ``x``: each of the three
#: factors is quadratic in ``x`` once multiplied by ``s = 1 + x.x``.
ROTATION_DEGREE = 6

#: Total degree of ``N`` (the paper's ninth-degree polynomial).
TOTAL_DEGREE = POSITION_DEGREE + ROTATION_DEGREE


def monomial_count(degree):
    """Return the number of monomials of degree <= ``degree`` in 3 variables.

    ``comb(degree + 3, 3)``: 20 for the position (degree 3), 84 for the
    rotation (degree 6), 10 and 56 one degree lower (the partials).
    """
    return comb(degree + 3, 3)


#: Position monomials (degree <= 3): 20.
POSITION_MONOMIALS = monomial_count(POSITION_DEGREE)

#: Rotation monomials (degree <= 6): 84.
ROTATION_MONOMIALS = monomial_count(ROTATION_DEGREE)

#: Monomials of a position partial ``dN/dt_k`` (degree <= 2): 10.
POSITION_PARTIAL_MONOMIALS = monomial_count(POSITION_DEGREE - 1)

#: Monomials of a rotation partial ``dN/dx_k`` (degree <= 5): 56.
ROTATION_PARTIAL_MONOMIALS = monomial_count(ROTATION_DEGREE - 1)

#: ``tau = (1, t1, t2, t3)`` and ``rho~`` (``s`` and the nine entries of
#: ``Rn``): the lengths of the factors' two sides.
_TAU = 4
_RHO = 10


def monomial_exponents(degree):
    """Exponent triples of total degree <= ``degree``, graded order.

    The one list of monomials that every table of this module (and
    :attr:`SingularityPolynomial.t_exponents`, ``.x_exponents``) uses:
    degree by degree, and within a degree in lexicographic order.

    Returns
    -------
    ndarray of int, shape (monomial_count(degree), 3)
    """
    return np.array([e for d in range(degree + 1)
                     for e in product(range(d + 1), repeat=3) if sum(e) == d],
                    dtype=np.int64).reshape(-1, 3)


_exponents = monomial_exponents         # the former private name


def _power_rule(degree):
    """``(i, j)`` per power ``k``: ``v^k = v^i v^j`` (``k`` = 2 .. degree).

    Squares of lower powers where ``k`` is a power of two, otherwise the
    largest power of two times the rest (``v^3 = v^2 v``, ``v^5 = v^4 v``,
    ``v^6 = v^4 v^2``).
    """
    rule = []
    for k in range(2, degree + 1):
        top = 1 << (k.bit_length() - 1)
        rule.append((k // 2, k // 2) if top == k else (top, k - top))
    return tuple(rule)


def _powers_floats(value, degree):
    """``[1, v, v^2, ..., v^degree]`` of one float (:func:`_power_rule`).

    Products, not ``**``: a float power raises OverflowError where a
    product gives inf (which the callers then refuse).
    """
    out = [1.0, value]
    for i, j in _power_rule(degree):
        out.append(out[i] * out[j])
    return out


def monomials(values, degree):
    """Monomials of three variables in graded order, one column per point.

    Every monomial of :func:`monomial_exponents` (``v1^a v2^b v3^c``),
    grown degree by degree: each is a monomial one degree lower times one
    variable (the first that it contains).

    Parameters
    ----------
    values : array-like, shape (3, n)
        The variables, one row each (``t`` or ``x`` transposed).
    degree : int
        :data:`POSITION_DEGREE` or :data:`ROTATION_DEGREE`.

    Returns
    -------
    ndarray, shape (monomial_count(degree), n)

    Notes
    -----
    :func:`monomials_floats` is the one-point twin (the guard's
    per-message path).  The two multiply the same factors in different
    orders (``v1^2 v2`` is ``(v2 v1) v1`` here, ``((v1 v1) v2) 1`` there;
    powers by squaring there), each with at most ``d - 1`` roundings for a
    monomial of degree ``d``: they agree to a relative ``2 (d - 1) 2^-53``
    (away from underflow and overflow), and bit for bit up to degree 2.
    """
    v = np.ascontiguousarray(values, dtype=float)
    out = np.empty((monomial_count(degree), v.shape[1]))
    out[0] = 1.0
    for cols, parents, var in _monomial_plan(degree):
        out[cols] = out[parents] * v[var]
    return out


def monomials_floats(v1, v2, v3, degree):
    """Monomials of one point in graded order, shape (monomial_count(degree),).

    The plain-float twin of :func:`monomials`: powers of each variable
    (by squaring), then ``(v1^a v2^b) v3^c`` as outer products.
    """
    return np.multiply.outer(np.multiply.outer(
        _powers_floats(v1, degree), _powers_floats(v2, degree)),
        _powers_floats(v3, degree)).ravel().take(_flat_index(degree))


@lru_cache(maxsize=None)
def _monomial_plan(degree):
    """Per degree: (columns, parent columns, variable) that grow monomials."""
    exps = _exponent_table(degree)
    index = {tuple(e): i for i, e in enumerate(exps.tolist())}
    plan = []
    for d in range(1, degree + 1):
        cols, parents, var = [], [], []
        for i, e in enumerate(exps.tolist()):
            if sum(e) != d:
                continue
            k = next(k for k in range(3) if e[k])
            low = list(e)
            low[k] -= 1
            cols.append(i)
            parents.append(index[tuple(low)])
            var.append(k)
        plan.append((np.array(cols), np.array(parents), np.array(var)))
    return tuple(plan)


def distance(value, gradient, characteristic_length):
    r"""First-order distance ``|N| / |grad N|_W`` to the locus, a length.

    .. math::

        \delta = \frac{|N|}{\sqrt{|\partial N / \partial t|^2
                  + |\partial N / \partial x|^2 / L^2}}

    The rotational part of the gradient is weighted by the characteristic
    length ``L`` so that the result is in metres.  Where the gradient
    vanishes (or is NaN): 0 on the locus (``N = 0``), infinity elsewhere.

    Parameters
    ----------
    value : array-like, shape (...)
        ``N`` at the poses.
    gradient : array-like, shape (..., 6)
        ``(dN/dt, dN/dx)``.
    characteristic_length : float
        ``L``, metres.

    Returns
    -------
    ndarray, shape (...)

    Notes
    -----
    :func:`distance_floats` is the one-pose twin (the same operations in
    the same order, so the same bits).
    """
    n = np.asarray(value, dtype=float)
    g = np.asarray(gradient, dtype=float)
    length = float(characteristic_length)
    g0, g1, g2, g3, g4, g5 = np.moveaxis(g, -1, 0)
    norm = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2
                   + (g3 * g3 + g4 * g4 + g5 * g5) / (length * length))
    with np.errstate(divide='ignore', invalid='ignore'):
        out = np.abs(n) / norm
    # As the twin: where norm > 0 fails (0 or NaN), 0 on the locus, else
    # infinity.
    return np.where(norm > 0.0, out, np.where(n == 0.0, 0.0, np.inf))


def distance_floats(value, gradient, characteristic_length):
    """Return :func:`distance` of one pose, in plain floats.

    ``gradient`` is six floats (or a (6,) array).
    """
    g0, g1, g2, g3, g4, g5 = gradient
    norm = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2
                     + (g3 * g3 + g4 * g4 + g5 * g5)
                     / (characteristic_length * characteristic_length))
    if norm > 0.0:
        return abs(value) / norm
    return 0.0 if value == 0.0 else math.inf


@lru_cache(maxsize=None)
def _exponent_table(degree):
    return monomial_exponents(degree)


@lru_cache(maxsize=None)
def _flat_index(degree):
    """Index of each monomial in the raveled outer product of the powers."""
    e = _exponent_table(degree)
    n = degree + 1
    return e[:, 0] * n * n + e[:, 1] * n + e[:, 2]


def _products(first, second, into):
    """Return the one-hot table of products of monomials (exponent triples).

    Shape ``(len(first), len(second), len(into))``: which monomial of
    ``into`` is the product of a monomial of ``first`` and one of
    ``second``.
    """
    total = first[:, None, None, :] + second[None, :, None, :]
    return np.all(total == into[None, None, :, :], axis=-1).astype(float)


@lru_cache(maxsize=None)
def _tables():
    """Geometry-independent tables: monomials and the ``rho~`` products.

    ``mt`` (64, 20): the ``t`` monomial of each product ``tau_a tau_b
    tau_c`` (``tau = 1, t1, t2, t3``); ``mx`` (1000, 84): the coefficients
    of each product ``rho~_p rho~_q rho~_r`` over the ``x`` monomials.  All
    entries are small integers, so the products and sums (one-hot tables
    and ``einsum``) are exact.
    """
    t_exp = monomial_exponents(POSITION_DEGREE)            # (20, 3)
    x_exp = monomial_exponents(ROTATION_DEGREE)            # (84, 3)
    # tau_a tau_b tau_c -> t monomial (tau_k raises t_k's exponent by 1);
    # (a, b, c) in the order of product(range(4), repeat=3).
    tau = np.vstack([np.zeros((1, 3), np.int64), np.eye(3, dtype=np.int64)])
    e = (tau[:, None, None] + tau[None, :, None]
         + tau[None, None, :]).reshape(-1, 3)
    mt = np.all(e[:, None, :] == t_exp[None, :, :], axis=-1).astype(float)
    # rho~ = (s, Rn_11, ..., Rn_33) as polynomials in x, {exponent:
    # coefficient}: Eq. (20) times s = 1 + x.x, i.e.
    # Rn = 2 (x x^T + [x]_x) + (1 - x.x) I.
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
    # Dense over the monomials of degree <= 2, then the products of two
    # (degree <= 4) and of three (degree <= 6, the x monomials), with
    # (p, q, r) in the order of product(range(10), repeat=3).
    two = monomial_exponents(2)
    four = monomial_exponents(4)
    index = {tuple(e): i for i, e in enumerate(two.tolist())}
    dense = np.zeros((_RHO, len(two)))
    for p, poly in enumerate(rho):
        for e, c in poly.items():
            dense[p, index[e]] = c
    n2, n4, n6 = len(two), len(four), len(x_exp)
    pair = np.kron(dense, dense) @ _products(two, two, four).reshape(
        n2 * n2, n4)                                        # (pq, 35)
    by_factor = (pair @ _products(four, two, x_exp).reshape(
        n4, n2 * n6)).reshape(_RHO * _RHO, n2, n6)          # (pq, c, 84)
    mx = (dense @ by_factor).reshape(_RHO ** 3, n6)         # (pq r, 84)
    return t_exp, x_exp, mt, mx


def _skew(d, absolute=False):
    if absolute:
        return np.array([[0.0, d[2], d[1]], [d[2], 0.0, d[0]],
                         [d[1], d[0], 0.0]])
    return np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]],
                     [-d[1], d[0], 0.0]])


def _cross(a, b, absolute=False):
    """Return ``a x b`` of two 3-vectors (``np.cross``'s operations).

    ``np.cross`` computes ``a1 b2 - a2 b1`` (and so on) as two rounded
    products and a rounded difference: the same numbers, without its
    axis handling (half the time of building a mechanism went there).
    With ``absolute``, the differences are sums (the absolute values'
    computation of :func:`_factors`).
    """
    if absolute:
        return np.array([a[1] * b[2] + a[2] * b[1], a[2] * b[0] + a[0] * b[2],
                         a[0] * b[1] + a[1] * b[0]])
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def _w(b, absolute=False):
    """``t - b`` as an affine vector: 3x4 matrix ``A`` with ``v = A tau``."""
    return np.hstack([(b if absolute else -b)[:, None], np.eye(3)])


def _cross_ww(bj, bk, absolute=False):
    """``(t - bj) x (t - bk) = t x (bj - bk) + bj x bk`` as 3x4."""
    if absolute:
        return np.hstack([_cross(bj, bk, True)[:, None],
                          _skew(bj + bk, True)])
    return np.hstack([_cross(bj, bk)[:, None], -_skew(bj - bk)])


def _dot_w(bi, a, absolute=False):
    """Scalar ``(t - bi) . (A tau)`` when ``A``'s linear part is skew."""
    if absolute:
        return np.concatenate([[bi @ a[:, 0]], a[:, 0] + a[:, 1:].T @ bi])
    return np.concatenate([[-bi @ a[:, 0]], a[:, 0] - a[:, 1:].T @ bi])


def _dot_rot(k, a, b, home):
    """Add ``(A tau) . (R_home R(x) b)`` to the scalar ``k`` (4x10)."""
    g = home.T @ a                                          # (3, 4)
    # the outer product g[p, a] b[q], one rounded product each
    k[:, 1:] += (g.T[:, :, None] * b).reshape(_TAU, _RHO - 1)


def _factors(base, plat, home, absolute=False):
    """Return the 40 signed triple products (4x10 factors) summing to det J.

    Per split ``{i, j, k} | {l, m, n}`` of Eq. (8) (``l`` is written
    ``kk`` below): the factor ``u_ijk`` (Eq. 14) and the four scalars of
    ``v_lmn`` (Eqs. 16-17), as ``sign u_ijk (x0 x1 - x2 x3)``, i.e. two
    triple products.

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
        # Eq. (14) with the origin at t (the paper's has it at P_1):
        # u_ijk = u_i . (u_j x u_k), u = w + r, expands into eight terms,
        #   w_i.(w_j x w_k) + a_i.(a_j x a_k)                 (no R, R R R)
        #   + r_i.(w_j x w_k) + r_j.(w_k x w_i) + r_k.(w_i x w_j)
        #   + w_i.R(a_j x a_k) + w_j.R(a_k x a_i) + w_k.R(a_i x a_j),
        # affine in t and in the entries of R.
        u = np.zeros((_TAU, _RHO))
        u[:, 0] = _dot_w(base[i], cjk, absolute)
        u[0, 0] += plat[i] @ _cross(plat[j], plat[k], absolute)
        _dot_rot(u, cjk, plat[i], home)
        _dot_rot(u, cki, plat[j], home)
        _dot_rot(u, cij, plat[k], home)
        _dot_rot(u, w[i], _cross(plat[j], plat[k], absolute), home)
        _dot_rot(u, w[j], _cross(plat[k], plat[i], absolute), home)
        _dot_rot(u, w[k], _cross(plat[i], plat[j], absolute), home)
        # Eqs. (16)-(17): v_lmn = v_l . (v_m x v_n) with v = r x w is
        #   (v_m . w_n)(v_l . r_n) - (v_m . r_n)(v_l . w_n) = x0 x1 - x2 x3,
        # x0 = r_m.(w_m x w_n), x1 = w_l.R(a_n x a_l),
        # x2 = w_m.R(a_n x a_m), x3 = r_l.(w_l x w_n).  In the paper's
        # s, t of Eqs. (18)-(19): x0 = s_mn + t_mn, x1 = -t_ln,
        # x2 = -t_mn, x3 = s_ln + t_ln, and Eq. (17) -s_mn t_ln + t_mn s_ln
        # is the same number (the t_mn t_ln products cancel).
        kk, m, n = c
        x = np.zeros((4, _TAU, _RHO))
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
    return mt.T @ (tensor.reshape(_TAU ** 3, _RHO ** 3) @ mx)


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
    return COEFFICIENT_ROUNDING * (mt.T @ (tensor.reshape(_TAU ** 3,
                                                          _RHO ** 3)
                                           @ np.abs(mx)))


@lru_cache(maxsize=None)
def _substitution():
    """Tables of :func:`_substitute` (the polynomial's monomials, graded).

    Rows 0..19 are the position monomials (variables 0..2, homogenized to
    degree :data:`POSITION_DEGREE`), rows 20..103 the rotation ones
    (variables 3..5, degree :data:`ROTATION_DEGREE`), both from
    :func:`monomial_exponents`.  Variable 6 is the homogenizing
    ``w = (1 - s) + s``.
    """
    n = ROTATION_DEGREE + 1         # powers 0 .. 6 of each variable
    p, j = np.meshgrid(np.arange(n), np.arange(n), indexing='ij')
    binomial = np.where(j <= p, np.vectorize(comb)(p, np.minimum(j, p)),
                        0.0)
    shift = np.clip(p - j, 0, n - 1)
    # (i, j) -> i + j, the product of two polynomials in the scaled basis,
    # kept up to degree 6 (every product here is of degree <= 6: a
    # monomial is homogenized to its block's degree).
    conv = np.zeros((n * n, n))
    keep = (p + j).ravel() <= n - 1
    conv[np.flatnonzero(keep), (p + j).ravel()[keep]] = 1.0
    rows = []                       # (variable, exponent) of four factors
    for first, degree in ((0, POSITION_DEGREE), (3, ROTATION_DEGREE)):
        exps = monomial_exponents(degree)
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
    n = ROTATION_DEGREE + 1
    exponents = np.arange(n)
    with np.errstate(all='ignore'):       # overflow: refused by callers
        ends0 = np.concatenate([v0, np.ones((k, 1))], axis=1)
        ends1 = np.concatenate([v1, np.ones((k, 1))], axis=1)
        # Powers by ``**`` (one rounding each, within ALONG_ROUNDING's
        # count), not by repeated products: unchanged, so that the guard's
        # step decisions stay bit for bit what they were.
        p0 = ends0[:, :, None] ** exponents             # (k, 7, n)
        p1 = ends1[:, :, None] ** exponents
        # (v0 (1-s) + v1 s)^p = sum_j C(p, j) v0^(p-j) v1^j s^j (1-s)^(p-j)
        one = (binomial * p0[:, :, shift] * p1[:, :, None, :]).reshape(
            k, ends0.shape[1] * n, n)
        a = _convolve(one[:, first[:, 0]].reshape(-1, n),
                      one[:, first[:, 1]].reshape(-1, n), conv)
        b = _convolve(one[:, second[:, 0]].reshape(-1, n),
                      one[:, second[:, 1]].reshape(-1, n), conv)
        a = a.reshape(k, -1, n)[:, pick1].reshape(-1, n)
        b = b.reshape(k, -1, n)[:, pick2].reshape(-1, n)
        out = _convolve(a, b, conv).reshape(k, -1, n)
    return (out[:, :POSITION_MONOMIALS, :POSITION_DEGREE + 1],
            out[:, POSITION_MONOMIALS:])


@lru_cache(maxsize=None)
def _bernstein_weights():
    return np.array([1.0 / comb(TOTAL_DEGREE, k)
                     for k in range(TOTAL_DEGREE + 1)])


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
    Degree <= :data:`POSITION_DEGREE` (3) in the position ``t``, <=
    :data:`ROTATION_DEGREE` (6) in the Rodrigues parameters ``x``, <=
    :data:`TOTAL_DEGREE` (9) in total; at most 20 x 84 = 1680 terms
    (coefficient times monomial).  The partials are polynomials too: their
    coefficients are derived once, exactly, so that value and gradient
    cost two small matrix products.

    >>> import numpy as np
    >>> p = SingularityPolynomial(np.eye(20, 84))  # 1 + t1 x1 + ...
    >>> float(p([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    1.0
    """

    _CHUNK = 2048

    def __init__(self, coefficients, error=None):
        self.t_exponents, self.x_exponents, _, _ = _tables()
        c = np.asarray(coefficients, dtype=float)
        shape = (POSITION_MONOMIALS, ROTATION_MONOMIALS)
        if c.shape != shape:
            raise ValueError(f'Expected `coefficients` to have shape {shape}, '
                             f'got {c.shape}.')
        self.coefficients = c
        self.error = (np.zeros_like(c) if error is None
                      else np.asarray(error, dtype=float).reshape(c.shape))
        #: What :meth:`along` bounds its rounding with.
        self._along_bound = ALONG_ROUNDING * np.abs(c) + 1.01 * self.error
        t_index = {tuple(e): i for i, e in enumerate(self.t_exponents)}
        x_index = {tuple(e): i for i, e in enumerate(self.x_exponents)}
        nt, nx = shape
        nt_low, nx_low = POSITION_PARTIAL_MONOMIALS, ROTATION_PARTIAL_MONOMIALS
        # d/dt_k: rows move to the degree <= 2 t-monomials (first 10; the
        # graded order puts lower degrees first).
        # dt_k monomial i -> e_ik * monomial t_low[k, i] (batched path too).
        dt = np.zeros((nt_low, 3, nx))
        dx = np.zeros((nt, 3, nx_low))
        t_low = np.zeros((3, nt), dtype=np.int64)
        t_fac = np.zeros((3, nt))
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
            dx.transpose(1, 0, 2).reshape(3 * nt, nx_low))  # (3*20, 56)
        self._t_low, self._t_fac = t_low, t_fac
        #: ``[C | dC/dx1 | dC/dx2 | dC/dx3]``, shape (20, 84 + 3 * 56).
        self._cx = np.concatenate([c, dx.reshape(nt, 3 * nx_low)], axis=1)
        #: ``[dC/dt1 | dC/dt2 | dC/dt3]``, shape (10, 3 * 84).
        self._ct = dt.reshape(nt_low, 3 * nx)
        self._abs = None

    def terms(self, tolerance=0.0):
        """List the non-zero terms of ``N``: coefficient times monomial.

        Returns
        -------
        list of (ndarray (6,), float)
            ``(exponents, coefficient)`` pairs; exponents are ``(t1, t2,
            t3, x1, x2, x3)``.  ``tolerance`` is relative to the largest
            coefficient (1e-12 drops round-off).
        """
        c = self.coefficients
        limit = tolerance * np.max(np.abs(c))
        out = []
        for i, te in enumerate(self.t_exponents):
            for j, xe in enumerate(self.x_exponents):
                if c[i, j] != 0.0 and abs(c[i, j]) > limit:
                    out.append((np.concatenate([te, xe]), c[i, j]))
        return out

    @staticmethod
    def _single_monomials(t, x):
        """Monomial vectors (20,) and (84,) of one pose (plain floats in).

        :func:`monomials_floats` of the position and of the rotation.
        """
        t1, t2, t3 = t
        x1, x2, x3 = x
        return (monomials_floats(t1, t2, t3, POSITION_DEGREE),
                monomials_floats(x1, x2, x3, ROTATION_DEGREE))

    def _single_value(self, tp, xp):
        return float((tp @ self.coefficients) @ xp)

    def _single_gradient(self, tp, xp, cx=None, ct=None):
        """``(dN/dt (3,), dN/dx (3,))`` from :meth:`_single_monomials`."""
        cx = self._cx if cx is None else cx
        ct = self._ct if ct is None else ct
        nx, nx_low = ROTATION_MONOMIALS, ROTATION_PARTIAL_MONOMIALS
        gt = (tp[:POSITION_PARTIAL_MONOMIALS] @ ct).reshape(3, nx) @ xp
        gx = (tp @ cx[:, nx:]).reshape(3, nx_low) @ xp[:nx_low]
        return gt, gx

    def _single(self, t, x, cx=None, ct=None):
        tp, xp = self._single_monomials(t, x)
        cx = self._cx if cx is None else cx
        value = (tp @ cx[:, :ROTATION_MONOMIALS]) @ xp
        return (value,) + self._single_gradient(tp, xp, cx, ct)

    @staticmethod
    def _batch_monomials(t, x):
        """Monomials of many poses as rows: (20, n) and (84, n).

        :func:`monomials` of ``t.T`` and ``x.T``; rows are monomials,
        columns poses, so that every gather is contiguous.
        """
        return (monomials(np.ascontiguousarray(t.T), POSITION_DEGREE),
                monomials(np.ascontiguousarray(x.T), ROTATION_DEGREE))

    def _batch(self, t, x, value, grad):
        mt, mx = self._batch_monomials(t, x)
        # N = sum_i mt_i q_i with q = C mx; dN/dt_k = sum_i dmt_i/dt_k q_i;
        # dN/dx_k = sum_i mt_i (dC/dx_k mx)_i: BLAS products with 20
        # outputs per pose, then 20-term sums.
        q = self.coefficients @ mx                          # (20, n)
        value[:] = np.einsum('in,in->n', mt, q)
        dmt = mt[self._t_low] * self._t_fac[:, :, None]     # (3, 20, n)
        grad[:, :3] = np.einsum('kin,in->nk', dmt, q)
        r = (self._cx_r @ mx[:ROTATION_PARTIAL_MONOMIALS]).reshape(
            3, POSITION_MONOMIALS, -1)                      # (3, 20, n)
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
        b = np.zeros(TOTAL_DEGREE + 1)
        e = np.zeros(TOTAL_DEGREE + 1)
        width = ROTATION_DEGREE + 1
        for i in range(POSITION_DEGREE + 1):    # products: convolutions
            b[i:i + width] += g[i]
            e[i:i + width] += g_abs[i]
        w = _bernstein_weights()
        return b * w, e * w * 1.01

    def __call__(self, position, rodrigues):
        """Evaluate ``N``; broadcasts ``(..., 3)`` inputs to ``(...)``."""
        t = np.asarray(position, dtype=float)
        x = np.asarray(rodrigues, dtype=float)
        shape = np.broadcast_shapes(t.shape, x.shape)[:-1]
        t = np.broadcast_to(t, shape + (3,)).reshape(-1, 3)
        x = np.broadcast_to(x, shape + (3,)).reshape(-1, 3)
        mt, mx = self._batch_monomials(t, x)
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
