"""Classification of (near-)singular configurations.

The geometric conditions of Di Gregorio, Section 2.1, each sufficient for
``det J = 0``, tested on the leg lines of one configuration.  Every test is
dimensionless: lengths are divided by the characteristic length ``L`` and
leg directions are unit vectors, so one tolerance serves them all.

Tests and what ``tolerance`` bounds in each:

``zero_leg`` (b)
    ``min d_i / L``.
``parallel_to_plane`` (a)
    the third singular value of the 3x6 matrix of unit leg directions.
``through_point`` (d)
    the RMS distance (over ``L``) of the six leg lines from the point
    closest to all of them.
``meet_one_line`` (e)
    the normalized pitch ``|v . w| / |w|^2 / L`` of a null twist of ``J^T``
    with a non-zero rotation ``w`` (a zero-pitch twist is a rotation about a
    line that meets every leg line).
``perpendicular_to_normals`` (c)
    every normalized minor ``u_ijk / (d_i d_j d_k)`` with ``j, k != i``.
``four_coplanar`` and ``four_coplanar_two_meeting`` (f)
    the smallest singular value (over ``L``) of the eight centred joint
    centres of four legs; for (f) also the distance (over ``L``) between
    the other two leg lines and of their meeting point from the plane.
``rank``
    singular values of the normalized Jacobian ``J_n`` below
    ``tolerance * sigma_max`` are counted as zero.
"""

from itertools import combinations

import numpy as np

#: Default tolerance of every test above.
DEFAULT_TOLERANCE = 1e-6


def normalized_jacobian(points, base_points, reference, length):
    """``J_n``: columns ``(u_i / d_i ; v_i / (d_i L))``; shape (..., 6, 6)."""
    u = np.asarray(points) - base_points
    d = np.linalg.norm(u, axis=-1)
    unit = u / d[..., None]
    moment = np.cross(np.asarray(points) - reference[..., None, :], unit)
    return np.concatenate([unit, moment / length], axis=-1).swapaxes(-1, -2)


def _line_distance(p1, d1, p2, d2):
    n = np.cross(d1, d2)
    nn = np.linalg.norm(n)
    if nn < 1e-12:
        return np.linalg.norm(np.cross(p2 - p1, d1)), None
    gap = abs((p2 - p1) @ n) / nn
    # closest points
    a = np.array([[d1 @ d1, -d1 @ d2], [d1 @ d2, -d2 @ d2]])
    rhs = np.array([(p2 - p1) @ d1, (p2 - p1) @ d2])
    s, r = np.linalg.solve(a, rhs)
    return gap, 0.5 * (p1 + s * d1 + p2 + r * d2)


def classify(points, base_points, reference, length,
             tolerance=DEFAULT_TOLERANCE):
    """Which geometric singularity conditions hold, the rank and the twist.

    Parameters
    ----------
    points : array-like, shape (6, 3)
        Platform joint centres in the base frame.
    base_points : array-like, shape (6, 3)
    reference : array-like, shape (3,)
        Point about which the twist's linear velocity is given.
    length : float
        Characteristic length ``L``.
    tolerance : float
        See the module notes.

    Returns
    -------
    dict
        ``rank`` (int), ``singular_values`` (6,), ``conditions`` (list of
        names), ``details`` (name -> legs involved, zero-based) and
        ``twist`` (6,) = ``(v, w)``, the platform twist (velocity of
        ``reference``, angular velocity) left uncontrolled, scaled so that
        ``|(v, L w)| = 1``; None when the rank is 6.
    """
    p = np.asarray(points, dtype=float)
    b = np.asarray(base_points, dtype=float)
    ref = np.asarray(reference, dtype=float)
    conditions, details = [], {}
    u = p - b
    d = np.linalg.norm(u, axis=-1)
    if np.min(d) <= tolerance * length:
        conditions.append('zero_leg')
        details['zero_leg'] = [int(i) for i in np.flatnonzero(
            d <= tolerance * length)]
        rank = int(np.linalg.matrix_rank(
            np.concatenate([u, np.cross(p - ref, u)], axis=1).T))
        return {'rank': min(rank, 5), 'singular_values': None,
                'conditions': conditions, 'details': details, 'twist': None}
    unit = u / d[:, None]
    jn = normalized_jacobian(p, b, ref, length)
    left, sigma, _ = np.linalg.svd(jn)
    rank = int(np.sum(sigma > tolerance * sigma[0]))
    twist = None
    null = left[:, rank:]
    if rank < 6:
        z = left[:, -1]
        twist = np.concatenate([z[:3], z[3:] / length])
    # (a) all leg axes parallel to one plane
    if np.linalg.svd(unit, compute_uv=False)[2] <= tolerance:
        conditions.append('parallel_to_plane')
    # (d) all leg axes through one point
    proj = np.eye(3) - unit[:, :, None] * unit[:, None, :]
    a = proj.sum(axis=0)
    if np.linalg.cond(a) < 1e12:
        x = np.linalg.solve(a, np.einsum('ipq,iq->p', proj, p))
        res = np.einsum('ipq,iq->ip', proj, x - p)
        if np.sqrt(np.mean(np.sum(res ** 2, axis=1))) <= tolerance * length:
            conditions.append('through_point')
            details['through_point'] = [float(c) for c in x]
    # (e) all leg axes meet one line: a zero-pitch null twist with w != 0
    if null.shape[1]:
        lin, ang = null[:3], null[3:]
        q = 0.5 * (lin.T @ ang + ang.T @ lin)
        g = ang.T @ ang
        if null.shape[1] == 1:
            ok = g[0, 0] > tolerance and abs(q[0, 0]) <= tolerance * g[0, 0]
        else:
            ev = np.linalg.eigvalsh(q)
            ok = ev[0] <= tolerance and ev[-1] >= -tolerance and \
                np.max(np.linalg.eigvalsh(g)) > tolerance
        if ok:
            conditions.append('meet_one_line')
    # (c) one leg perpendicular to all common normals of pairs of the others
    for i in range(6):
        others = [j for j in range(6) if j != i]
        if all(abs(np.linalg.det(unit[[i, j, k]])) <= tolerance
               for j, k in combinations(others, 2)):
            conditions.append('perpendicular_to_normals')
            details.setdefault('perpendicular_to_normals', []).append(i)
    # (f) four coplanar leg axes (and the other two meeting in that plane)
    for four in combinations(range(6), 4):
        pts = np.concatenate([p[list(four)], b[list(four)]])
        centred = pts - pts.mean(axis=0)
        _, sv, vt = np.linalg.svd(centred)
        if sv[2] / np.sqrt(8) > tolerance * length:
            continue
        conditions.append('four_coplanar')
        details.setdefault('four_coplanar', []).append(list(four))
        i, j = [k for k in range(6) if k not in four]
        gap, meet = _line_distance(p[i], unit[i], p[j], unit[j])
        if meet is not None and gap <= tolerance * length:
            normal = vt[2]
            if abs((meet - pts.mean(axis=0)) @ normal) <= tolerance * length:
                conditions.append('four_coplanar_two_meeting')
                details.setdefault('four_coplanar_two_meeting', []).append(
                    list(four))
    seen = []
    conditions = [c for c in conditions if not (c in seen or seen.append(c))]
    return {'rank': rank, 'singular_values': sigma, 'conditions': conditions,
            'details': details, 'twist': twist}
