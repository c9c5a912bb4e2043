"""The Jacobian of a fully-parallel mechanism and its determinant three ways.

Conventions (Di Gregorio, Eqs. 6.4-6.8): ``u_i = P_i - B_i`` (6.6),
``v_i = (P_i - P) x u_i`` (6.8) and ``J = [U; V]`` (6.4) with column ``i``
equal to ``(u_i; v_i)``; ``J^T`` maps the platform twist to ``D`` times the
leg rates (Eq. 5), so ``det J = 0`` (Eq. 7) is the singularity.  ``det J``
by LU, by the 20-term Laplace expansion of Eq. (8) with the third-order
minors of Eq. (9), and by the 10 terms of Eq. (10) (moments about
``P_1``).  The normalized determinant ``det J_n = det J / (prod d_i L^3)``
is :func:`det_normalized`.  The array functions broadcast over leading
axes; :func:`columns_floats`, :func:`det_floats` and
:func:`det_normalized_floats` are the plain-float path for one pose.
"""

from itertools import combinations
import math

import numpy as np

#: The 20 splits of the legs {0..5} into {i, j, k} and {l, m, n} with the
#: sign of the Laplace expansion on the three U rows, (-1)^(6 + i + j + k)
#: with one-based indices (= the sign of the
#: permutation (i j k l m n)).
SPLITS = tuple(
    (s, tuple(c for c in range(6) if c not in s),
     1.0 if sum(s) % 2 == 1 else -1.0)
    for s in combinations(range(6), 3))


def platform_points_in_base(position, rotation, platform_points):
    """``P_i = t + R a_i``.

    Parameters
    ----------
    position : array-like, shape (..., 3)
    rotation : array-like, shape (..., 3, 3)
    platform_points : array-like, shape (6, 3)

    Returns
    -------
    ndarray, shape (..., 6, 3)
    """
    t = np.asarray(position, dtype=float)
    r = np.asarray(rotation, dtype=float)
    return t[..., None, :] + np.einsum('...pq,iq->...ip', r, platform_points)


def jacobian(points, base_points, reference):
    """Build the 6x6 matrix ``J = [U; V]`` of Eq. (6.4).

    ``u_i = P_i - B_i`` (Eq. 6.6), ``v_i = (P_i - P) x u_i`` (Eq. 6.8).

    Parameters
    ----------
    points : array-like, shape (..., 6, 3)
        Platform joint centres ``P_i`` in the base frame.
    base_points : array-like, shape (6, 3)
        ``B_i``.
    reference : array-like, shape (..., 3)
        The platform point ``P`` about which the moments ``v_i`` are taken.

    Returns
    -------
    ndarray, shape (..., 6, 6)
        Column ``i`` is ``(u_i; v_i)``.

    References
    ----------
    Di Gregorio, Eqs. (6.4)-(6.8).
    """
    p = np.asarray(points, dtype=float)
    u = p - base_points
    v = np.cross(p - np.asarray(reference, dtype=float)[..., None, :], u)
    return np.concatenate([u, v], axis=-1).swapaxes(-1, -2)


def triple_minors(vectors):
    """All third-order minors ``w_ijk = w_i . (w_j x w_k)``, i < j < k.

    Parameters
    ----------
    vectors : array-like, shape (..., 6, 3)

    Returns
    -------
    dict
        ``{(i, j, k): ndarray of shape (...)}`` for the 20 triples
        (zero-based leg indices).
    """
    w = np.asarray(vectors, dtype=float)
    return {s: np.linalg.det(w[..., list(s), :]) for s, _, _ in SPLITS}


def minors(j):
    """Third-order minors ``u_ijk`` and ``v_lmn`` of a Jacobian (Eq. 9).

    Parameters
    ----------
    j : array-like, shape (..., 6, 6)

    Returns
    -------
    (dict, dict)
        ``u`` and ``v`` minors keyed by zero-based triples ``(i, j, k)``.
    """
    j = np.asarray(j, dtype=float)
    cols = j.swapaxes(-1, -2)
    return triple_minors(cols[..., :3]), triple_minors(cols[..., 3:])


def det_laplace(j):
    """``det J`` by Eq. (8): the 20-term Laplace expansion on the U rows.

    One term ``sign u_ijk v_lmn`` per split of :data:`SPLITS` (minors of
    Eq. 9).

    Parameters
    ----------
    j : array-like, shape (..., 6, 6)

    Returns
    -------
    ndarray, shape (...)

    References
    ----------
    Di Gregorio, Eq. (8).
    """
    u, v = minors(j)
    return sum(sign * u[s] * v[c] for s, c, sign in SPLITS)


def det_laplace_first_leg(j):
    """``det J`` by Eq. (10): the 10 terms with leg 1 among the U minors.

    Valid when the moments are taken about ``P = P_1`` (then ``v_1 = 0``).

    Parameters
    ----------
    j : array-like, shape (..., 6, 6)

    Returns
    -------
    ndarray, shape (...)

    References
    ----------
    Di Gregorio, Eq. (10).
    """
    u, v = minors(j)
    return sum(sign * u[s] * v[c] for s, c, sign in SPLITS if s[0] == 0)


# -- one pose in plain floats (the guard's per-message path) ---------------

def columns_floats(position, rotation, legs):
    """Columns ``(u_i; v_i)`` of ``J`` for one pose, as plain floats.

    The plain-float twin of :func:`jacobian` with the moments about the
    platform-frame origin ``P = t``.  Python arithmetic on 36 numbers is
    cheaper here than numpy's per-call overhead.

    Parameters
    ----------
    position : sequence of 3 floats
        ``t``.
    rotation : 3 sequences of 3 floats
        The rows of ``R``.
    legs : sequence of 6 pairs of 3 floats
        ``(a_i, B_i)``: platform point in the platform frame, base point.

    Returns
    -------
    (list of 6 lists of 6 floats, list of 6 floats)
        The columns of ``J`` and the leg lengths ``|u_i|``.
    """
    t1, t2, t3 = position
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rotation
    columns = []
    lengths = []
    for (ax, ay, az), (bx, by, bz) in legs:
        px = r00 * ax + r01 * ay + r02 * az          # P_i - P = R a_i
        py = r10 * ax + r11 * ay + r12 * az
        pz = r20 * ax + r21 * ay + r22 * az
        ux = t1 + px - bx                            # u_i = P_i - B_i
        uy = t2 + py - by
        uz = t3 + pz - bz
        columns.append([ux, uy, uz, py * uz - pz * uy, pz * ux - px * uz,
                        px * uy - py * ux])
        lengths.append(math.sqrt(ux * ux + uy * uy + uz * uz))
    return columns, lengths


def _literal(value):
    """Return a float's literal (``repr``), in parentheses when negative."""
    text = repr(float(value))
    return f'({text})' if text.startswith('-') else text


def sum_lines(add, name, terms):
    """Emit ``name = t_0 op_1 t_1 op_2 t_2 ...``, evaluated left to right.

    ``terms``: ``(op, factors)`` pairs, ``op`` ``'+'`` or ``'-'`` (ignored
    for the first term) and ``factors`` one or two of a local's name (a
    ``str``) or a float (written as its literal).  The value is that of
    the whole expression, bit for bit, with fewer operations where
    literals allow: a factor 1.0 is left out (``1.0 * v`` is ``v``); a
    ``- 0.0`` or a ``+ -0.0`` is left out (``v - 0.0`` and ``v + -0.0``
    are ``v``, -0.0 and NaN included); any other term with a factor
    ``+-0.0`` (a signed zero, the other factor being finite) is left out,
    and where the sum of the others is zero (either sign), the whole
    expression is evaluated instead.  A sum without such a term is left
    out of nothing.  (Adding a signed zero to a non-zero value gives that
    value; so, term by term, the partial sums with and without the zero
    terms are equal or both zero, and where the shorter sum is not zero
    it is the whole one's.)
    """
    def text(factors, negate=False):
        out = []
        for f in factors:
            if not isinstance(f, str) and negate:
                f, negate = -f, False   # (-c) * v is -(c * v)
            out.append(f if isinstance(f, str) else _literal(f))
        product = ' * '.join(out)
        if negate:
            return f'-{product}' if len(out) == 1 else f'-({product})'
        return product
    full = text(terms[0][1]) + ''.join(
        f' {op} {text(factors)}' for op, factors in terms[1:])
    kept = []
    zeros = False
    for k, (op, factors) in enumerate(terms):
        literals = [f for f in factors if not isinstance(f, str)]
        if k and factors == tuple(literals) and len(literals) == 1 and \
                literals[0] == 0.0 and \
                (op == '-') == (math.copysign(1.0, literals[0]) > 0.0):
            continue                    # - 0.0 or + -0.0: exact
        if any(f == 0.0 for f in literals):
            zeros = True                # a signed zero: left out, checked
            continue
        factors = tuple(f for f in factors
                        if isinstance(f, str) or f != 1.0) or (1.0,)
        kept.append(('+' if k == 0 else op, factors))
    if not kept:
        add(f'{name} = {full}')
        return
    (op, factors), rest = kept[0], kept[1:]
    add(f'{name} = ' + text(factors, negate=op == '-') + ''.join(
        f' {o} {text(f)}' for o, f in rest))
    if zeros:
        add(f'if {name} == 0.0:')
        add(f'    {name} = {full}')


def leg_lines(add, leg, u=('ux', 'uy', 'uz')):
    """Emit ``p = R a`` (``px, py, pz``) and ``u = t + p - B`` of one leg.

    ``leg`` is ``(a_i, B_i)``, the joint centres written as literals
    (``repr`` of a float reads back exactly); the locals ``t1 .. t3`` and
    ``r00 .. r22`` hold the position and the rotation.  The one source of
    these lines for :func:`columns_det`, the mechanism's generated
    evaluation and the forward kinematics' kernels, so that all compute
    the same leg vectors bit for bit.  Each sum by :func:`sum_lines`: the
    bits of ``r00 * ax + r01 * ay + r02 * az`` and ``t1 + px - bx``, with
    the terms of zero coordinates left out (a planar platform or base).
    ``u``: the names of ``u``'s three locals.
    """
    a, b = ((float(v) for v in point) for point in leg)
    a, b = tuple(a), tuple(b)
    for c, row in zip('xyz', range(3)):
        sum_lines(add, f'p{c}', [('+', (f'r{row}{j}', a[j]))
                                 for j in range(3)])
    for name, c, j in zip(u, 'xyz', range(3)):
        sum_lines(add, name, [('+', (f't{j + 1}',)), ('+', (f'p{c}',)),
                              ('-', (b[j],))])


def column_lines(add, legs):
    """Emit the columns ``a{i}0 .. a{i}5`` of ``J`` and the leg lengths ``d{i}``.

    Column ``i`` is ``(u_i; p_i x u_i)`` with ``p_i = R a_i`` (moments
    about ``t``), from :func:`leg_lines`, and ``d{i} = |u_i|``: the
    expressions of :func:`columns_floats`, so its bits.  The one source of
    these lines for :func:`columns_det` and the mechanism's generated
    evaluation (:meth:`fpm_guard.core.mechanism.Mechanism.evaluate`).
    """
    for i, leg in enumerate(legs):
        ux, uy, uz = f'a{i}0', f'a{i}1', f'a{i}2'       # u_i in place
        leg_lines(add, leg, (ux, uy, uz))
        add(f'a{i}3 = py * {uz} - pz * {uy}')
        add(f'a{i}4 = pz * {ux} - px * {uz}')
        add(f'a{i}5 = px * {uy} - py * {ux}')
        add(f'd{i} = sqrt({ux} * {ux} + {uy} * {uy} + {uz} * {uz})')


def rotation_lines(add):
    """Emit ``R``'s ``r00 .. r22`` from a unit quaternion's ``x, y, z, w``.

    The expressions of
    :func:`fpm_guard.core.rotations.matrix_from_quaternion_floats`, so its
    bits, with each of the nine products computed once (``qxy = x * y``
    for ``r01`` and ``r10``, ...) and the constants as floats (``2 * v``
    is ``2.0 * v``, ``1 - v`` is ``1.0 - v``: float arithmetic, without
    converting the int first): the one source of these lines for the
    generated code (the mechanism's evaluation, the forward kinematics'
    kernels).
    """
    add('qxx, qyy, qzz = x * x, y * y, z * z')
    add('qxy, qzw, qxz, qyw, qyz, qxw = x * y, z * w, x * z, y * w, y * z, '
        'x * w')
    add('r00 = 1.0 - 2.0 * (qyy + qzz)')
    add('r01 = 2.0 * (qxy - qzw)')
    add('r02 = 2.0 * (qxz + qyw)')
    add('r10 = 2.0 * (qxy + qzw)')
    add('r11 = 1.0 - 2.0 * (qxx + qzz)')
    add('r12 = 2.0 * (qyz - qxw)')
    add('r20 = 2.0 * (qxz - qyw)')
    add('r21 = 2.0 * (qyz + qxw)')
    add('r22 = 1.0 - 2.0 * (qxx + qyy)')


def columns_det_source(legs):
    """Source of ``columns_det(t, r)`` for fixed joint centres ``legs``.

    :func:`columns_floats` then :func:`det_floats` of its columns, fused
    and unrolled with the joint centres as literals (``repr`` of a float
    reads back exactly): the same operations in the same order, so the
    same bits, without building lists.  ``columns_det(t, r)`` returns
    ``(det, lengths)``: ``det J`` (0.0 at a zero pivot column) and the leg
    lengths as a list.

    Parameters
    ----------
    legs : sequence of 6 pairs of 3 floats
        ``(a_i, B_i)`` as for :func:`columns_floats`.
    """
    lines = ['def columns_det(t, r):']

    def add(line):
        lines.append('    ' + line)
    add('t1, t2, t3 = t')
    add('(r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r')
    column_lines(add, legs)
    add('lengths = [' + ', '.join(f'd{i}' for i in range(6)) + ']')
    elimination_lines(add, 'return 0.0, lengths', width=6)
    add('return det, lengths')
    return '\n'.join(lines) + '\n'


def columns_det(legs):
    """Compile :func:`columns_det_source` for ``legs``; return the function."""
    return compile_source(columns_det_source(legs), 'columns_det',
                          {'sqrt': math.sqrt, 'inf': math.inf,
                           'nan': math.nan})


def det_normalized(det, leg_lengths, characteristic_length):
    r"""Return the normalized determinant ``det J / (prod_i d_i L^3)``.

    .. math::

        \det J_n = \frac{\det J}{L^3 \prod_{i=1}^{6} d_i}

    The determinant of ``J`` with its columns scaled to unit leg lines,
    ``(u_i / d_i; v_i / (d_i L))``: unit-free, the same in metres or
    millimetres (``det J`` scales as L^9).

    Parameters
    ----------
    det : array-like, shape (...)
        ``det J``.
    leg_lengths : array-like, shape (..., 6)
        ``d_i = |P_i - B_i|``.
    characteristic_length : float
        ``L``.

    Returns
    -------
    ndarray, shape (...)

    Notes
    -----
    :func:`det_normalized_floats` is the one-pose twin; with
    ``leg_product = math.prod(d)`` and ``length_cubed = L ** 3`` both
    compute the same operations, so the same bits (the product of the legs
    in order, then ``det / (prod * L^3)``).

    >>> float(det_normalized(2.0, [1.0] * 6, 0.5))
    16.0
    """
    d = np.asarray(leg_lengths, dtype=float)
    length = float(characteristic_length)
    return np.asarray(det, dtype=float) / (np.prod(d, axis=-1) * length ** 3)


def det_normalized_floats(det, leg_product, length_cubed):
    """Return :func:`det_normalized` of one pose, in plain floats.

    Parameters
    ----------
    det : float
        ``det J``.
    leg_product : float
        ``math.prod(d_i)`` (the caller reuses it for its rounding bound).
    length_cubed : float
        ``L ** 3``, computed once per mechanism.
    """
    return det / (leg_product * length_cubed)


def det_normalized_expression(det, leg_product, length_cubed):
    """Return :func:`det_normalized_floats` as source, for code generators.

    Each argument is a local's name or a literal; the expression computes
    the same operations, so the same bits (tested).
    """
    return f'{det} / ({leg_product} * {length_cubed})'


def elimination_lines(add, fail, width=7, record=False):
    """Emit the pivoted elimination of locals ``a{i}{j}`` (6 rows), unrolled.

    The one definition of the plain-float elimination that code generators
    here write out (every matrix entry a local variable, no lists): for
    each column ``k`` the first largest ``|a_ik|`` (``i >= k``) is the
    pivot, the rows are swapped as tuples of locals, and ``a_ij -= f *
    a_kj`` with ``f = a_ik / a_kk`` for ``j > k`` (skipped when ``f`` is
    zero): the operations of :func:`det_floats`, in its order, so the same
    bits.  Leaves ``det`` (the pivots' product with the permutation's
    sign); with ``width = 7`` (an augmented ``[A | b]``) back substitution
    then leaves ``x0 .. x5``.

    Parameters
    ----------
    add : callable
        Called with each line of source (no indentation of its own).
    fail : str
        The statement run on a zero pivot column.
    width : int
        6 (the determinant alone) or 7 (an augmented system, solved).
    record : bool
        Keep each column's pivot row in ``p0 .. p4`` and the multipliers
        in ``f{i}{k}`` (the factorization, for :func:`resolve_lines`).
    """
    add('det = 1.0')
    for k in range(6):
        p = f'p{k}' if record else 'p'
        add(f'{p} = {k}')
        # |a| as a conditional expression (the same value as abs(a), NaN
        # aside, whose sign no comparison sees; no call)
        add(f's = a{k}{k} if a{k}{k} > 0.0 else -a{k}{k}')
        for i in range(k + 1, 6):
            add(f'v = a{i}{k} if a{i}{k} > 0.0 else -a{i}{k}')
            add('if v > s:')
            add(f'    {p} = {i}')
            add('    s = v')
        add('if s == 0.0:')
        add(f'    {fail}')
        if k < 5:
            add(f'if {p} != {k}:')
            add('    det = -det')
            for n, i in enumerate(range(k + 1, 6)):
                add(f'    {"if" if n == 0 else "elif"} {p} == {i}:')
                mine = ', '.join(f'a{k}{j}' for j in range(k, width))
                other = ', '.join(f'a{i}{j}' for j in range(k, width))
                add(f'        {mine}, {other} = {other}, {mine}')
        add(f'det *= a{k}{k}')
        for i in range(k + 1, 6):
            f = f'f{i}{k}' if record else 'f'
            add(f'{f} = a{i}{k} / a{k}{k}')
            add(f'if {f} != 0.0:')
            for j in range(k + 1, width):
                add(f'    a{i}{j} -= {f} * a{k}{j}')
    if width == 7:
        for k in range(5, -1, -1):
            add(f's = a{k}6')
            for j in range(k + 1, 6):
                add(f's -= a{k}{j} * x{j}')
            add(f'x{k} = s / a{k}{k}')


#: The names of a recorded factorization (``elimination_lines(...,
#: record=True)``) in the order of its tuple: pivot rows, multipliers,
#: the upper triangle, then ``det``.
FACTORS = tuple(
    [f'p{k}' for k in range(5)]
    + [f'f{i}{k}' for k in range(6) for i in range(k + 1, 6)]
    + [f'a{k}{j}' for k in range(6) for j in range(k, 6)] + ['det'])


def resolve_lines(add):
    """Emit the solution of ``A x = b`` from a recorded factorization of A.

    Expects the locals of :data:`FACTORS` and ``b0 .. b5``; replays on
    ``b`` the row swaps and eliminations that
    ``elimination_lines(..., record=True)`` made on the right-hand side
    column, in its order, then back substitution; leaves ``x0 .. x5``.
    For the same ``b`` the same bits as the augmented elimination.
    """
    for k in range(5):
        add(f'if p{k} != {k}:')
        for n, i in enumerate(range(k + 1, 6)):
            add(f'    {"if" if n == 0 else "elif"} p{k} == {i}:')
            add(f'        b{k}, b{i} = b{i}, b{k}')
        for i in range(k + 1, 6):
            add(f'if f{i}{k} != 0.0:')
            add(f'    b{i} -= f{i}{k} * b{k}')
    for k in range(5, -1, -1):
        add(f's = b{k}')
        for j in range(k + 1, 6):
            add(f's -= a{k}{j} * x{j}')
        add(f'x{k} = s / a{k}{k}')


#: Functions compiled by :func:`compile_source`, by source, name and
#: namespace: mechanisms of one geometry (a file loaded again, a test's
#: many copies of the demo hexapod) share their generated code, compiled
#: once (3-10 ms a function).  Cleared whole when it holds
#: :data:`COMPILED_LIMIT` functions.
_COMPILED = {}

#: At most this many functions are kept in :data:`_COMPILED`.
COMPILED_LIMIT = 64


def compile_source(source, name, namespace=None):
    """Compile generated ``source`` and return its function ``name``.

    The same source, name and namespace give the same function, compiled
    once (:data:`_COMPILED`): generated functions keep no state (their
    literals are all they know of a geometry, and they assign no
    globals), so sharing one is calling the same code.
    """
    items = tuple((namespace or {}).items())
    try:
        key = (source, name, items)
        fn = _COMPILED.get(key)
    except TypeError:                   # an unhashable namespace value
        key = fn = None
    if fn is None:
        space = dict(items)
        exec(compile(source, f'<fpm_guard.generated.{name}>', 'exec'),
             space)
        fn = space[name]
        if key is not None:
            if len(_COMPILED) >= COMPILED_LIMIT:
                _COMPILED.clear()
            _COMPILED[key] = fn
    return fn


def _det6_source():
    lines = ['def det6(rows):']

    def add(line):
        lines.append('    ' + line)
    add('(' + ', '.join(f'a{i}{j}' for i in range(6) for j in range(6))
        + ',) = [v for row in rows for v in row]')
    elimination_lines(add, 'return 0.0', width=6)
    add('return det')
    return '\n'.join(lines) + '\n'


_det6 = compile_source(_det6_source(), 'det6')


def det_floats(rows):
    """Return the determinant of a small square matrix of plain floats.

    Gaussian elimination with partial pivoting (what LAPACK's ``getrf``
    does for ``np.linalg.det``), in Python arithmetic.  ``rows`` may be
    overwritten.  Returns exactly 0.0 when a pivot column is all zeros.
    A 6 x 6 matrix goes through the unrolled elimination
    (:func:`elimination_lines`): the same operations, so the same bits,
    at a third of the loop's cost.
    """
    n = len(rows)
    if n == 6:
        return _det6(rows)
    return det_floats_loop(rows)


def det_floats_loop(rows):
    """Return :func:`det_floats` by the plain loop (any size; overwrites)."""
    n = len(rows)
    det = 1.0
    for k in range(n):
        pivot, size = k, abs(rows[k][k])
        for i in range(k + 1, n):
            v = abs(rows[i][k])
            if v > size:
                pivot, size = i, v
        if size == 0.0:
            return 0.0
        if pivot != k:
            rows[k], rows[pivot] = rows[pivot], rows[k]
            det = -det
        top = rows[k]
        p = top[k]
        det *= p
        for i in range(k + 1, n):
            row = rows[i]
            f = row[k] / p
            if f != 0.0:
                for j in range(k + 1, n):
                    row[j] -= f * top[j]
    return det
