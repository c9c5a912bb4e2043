"""Many poses at once: the per-pose answers, computed in batches (numpy only).

:func:`evaluate` gives, for an array of poses, exactly what
:meth:`Mechanism.evaluate` gives pose by pose: the same floating-point
operations in the same order, elementwise (numpy's ``+ - * / sqrt`` round
as Python's do), so ``polynomial``, ``det_j``, ``det_normalized``,
``polynomial_error`` and ``certain`` are bit for bit the per-pose ones.  A
row that the per-pose path would refuse (or where the batched elimination
meets a zero or NaN pivot) is handed to :meth:`Mechanism.evaluate` itself.

:func:`step_certified` proves many steps at once with the box certificate
of :meth:`Mechanism.step_certified`, over a box at least as large as any
the per-pose check can be using: whatever it proves, the per-pose check
proves too.  What it cannot prove goes to the exact sign test
(:meth:`Mechanism.crossings`); nothing is accepted that the per-pose path
rejects.

:func:`replay` is :meth:`Guard.step` over a stream: runs of commands that
every per-pose check accepts are decided in bulk (the flag hysteresis
included), every other command goes through a real :class:`Guard`.
"""

from dataclasses import dataclass
from dataclasses import field
import math

from fpm_guard.core import certificate as _cert
from fpm_guard.core import rotations as _rot
from fpm_guard.core.classify import DEFAULT_TOLERANCE
from fpm_guard.core.evaluation import PoseEvaluation
from fpm_guard.core.guard import Guard
from fpm_guard.core.jacobian import det_normalized_floats as \
    _det_normalized_floats
from fpm_guard.core.rotations import REPRESENTATION_TOLERANCE
from fpm_guard.core.segment import CLEAR_NEGATIVE
from fpm_guard.core.segment import CLEAR_POSITIVE
import numpy as np

#: Steps that share one box of :func:`step_certified`.
WINDOW = 256

#: Poses evaluated together by :func:`evaluate` (larger inputs in blocks).
BLOCK = 8192


def _model(mech):
    """Return the per-pose rounding model of :meth:`Mechanism.evaluate`.

    :attr:`Mechanism.rounding_model` (the bound's constants,
    docs/safety.md), so that the batched bound is the per-pose one bit for
    bit; ``test_cli_batch`` compares the two on every field.
    """
    return tuple(mech.rounding_model)


@dataclass
class Evaluated:
    """The per-pose figures of ``n`` poses, as arrays (see :func:`evaluate`).

    ``ok`` is False where :meth:`Mechanism.evaluate` refuses the pose;
    ``errors`` maps those rows to its message, and their other fields are
    NaN.
    """

    mechanism: object = field(repr=False)
    raw_t: np.ndarray
    raw_q: np.ndarray
    t: np.ndarray
    q: np.ndarray
    x: np.ndarray
    rotation: np.ndarray
    polynomial: np.ndarray
    det_j: np.ndarray
    det_normalized: np.ndarray
    lengths: np.ndarray
    polynomial_error: np.ndarray
    certain: np.ndarray
    ok: np.ndarray
    errors: dict
    fallback: int = 0

    def __len__(self):
        """Return the number of poses."""
        return len(self.ok)

    def pose_evaluation(self, i):
        """Return the :class:`PoseEvaluation` of row ``i`` (None: refused)."""
        if not self.ok[i]:
            return None
        return PoseEvaluation(
            self.mechanism, tuple(self.t[i].tolist()),
            tuple(self.q[i].tolist()), tuple(self.x[i].tolist()),
            float(self.polynomial[i]), float(self.det_j[i]),
            float(self.det_normalized[i]), tuple(self.lengths[i].tolist()),
            float(self.polynomial_error[i]), bool(self.certain[i]))


def _eliminate(m):
    """``det`` of each 6 x 6 matrix as :func:`jacobian.det_floats` does.

    ``m[i][j]`` is the (n,) array of entry ``(i, j)`` of every matrix
    (pose last, so that every step is a contiguous array operation).
    Partial pivoting, the first largest pivot (``>``, as the per-pose
    loop: a NaN candidate is never chosen), the same updates, skipped
    where the multiplier is zero; rows whose pivot is zero or NaN are
    marked (the per-pose code decides those).  ``m`` is overwritten.
    """
    n = m[0][0].shape[0]
    det = np.ones(n)
    bad = np.zeros(n, dtype=bool)
    for k in range(6):
        best = np.abs(m[k][k])
        idx = None
        for i in range(k + 1, 6):
            c = np.abs(m[i][k])
            up = c > best
            if up.any():
                best = np.where(up, c, best)
                if idx is None:
                    idx = np.full(n, k, dtype=np.int8)
                idx[up] = i
        bad |= ~(best > 0.0)
        if idx is not None:
            # the pivot row to the top, the top row to the pivot's place
            det = np.where(idx != k, -det, det)
            sel = idx - k
            top = [np.choose(sel, [m[i][j] for i in range(k, 6)])
                   for j in range(k, 6)]
            for i in range(k + 1, 6):
                s = idx == i
                if s.any():
                    m[i] = [None] * k + [np.where(s, m[k][j], m[i][j])
                                         for j in range(k, 6)]
            m[k] = [None] * k + top
        p = m[k][k]
        det = det * p
        if k < 5:
            top = m[k]
            for i in range(k + 1, 6):
                row = m[i]
                f = row[k] / p
                zero = f == 0.0
                if zero.any():          # the per-pose loop skips the row
                    for j in range(k + 1, 6):
                        row[j] = np.where(zero, row[j], row[j] - f * top[j])
                else:
                    for j in range(k + 1, 6):
                        row[j] = row[j] - f * top[j]
    return det, bad


def evaluate(mech, positions, orientations):
    """Evaluate many poses, bit for bit as :meth:`Mechanism.evaluate`.

    Parameters
    ----------
    mech : Mechanism
    positions : array-like, shape (n, 3)
    orientations : array-like, shape (n, 4)
        As given (any finite size; normalized here as the per-pose path
        does).

    Returns
    -------
    Evaluated
    """
    raw_t = np.ascontiguousarray(positions, dtype=float).reshape(-1, 3)
    raw_q = np.ascontiguousarray(orientations, dtype=float).reshape(-1, 4)
    n = raw_t.shape[0]
    if n > BLOCK:
        # blocks whose 36 columns stay in the cache (a third faster)
        parts = [evaluate(mech, raw_t[lo:lo + BLOCK], raw_q[lo:lo + BLOCK])
                 for lo in range(0, n, BLOCK)]
        out = Evaluated(mech, raw_t, raw_q, *(
            np.concatenate([getattr(e, name) for e in parts])
            for name in ('t', 'q', 'x', 'rotation', 'polynomial', 'det_j',
                         'det_normalized', 'lengths', 'polynomial_error',
                         'certain', 'ok')), {})
        for lo, e in zip(range(0, n, BLOCK), parts):
            out.errors.update({lo + i: m for i, m in e.errors.items()})
            out.fallback += e.fallback
        return out
    with np.errstate(all='ignore'):
        t1, t2, t3 = raw_t.T
        reach = np.abs(t1) + np.abs(t2) + np.abs(t3)
        refer = ~(reach <= mech.position_limit)
        x, y, z, w = raw_q.T
        norm = np.sqrt(x * x + y * y + z * z + w * w)
        refer |= ~(norm < 1e150) | (norm < 1e-12)
        x, y, z, w = x / norm, y / norm, z / norm, w / norm
        q = np.stack([x, y, z, w], axis=1)
        # The core's single definitions (their float twins make the same
        # operations: the per-pose path's bits); NaN rows a half turn from
        # home go to the per-pose path.
        rod = _rot.rodrigues_from_quaternion(q, mech.home_orientation,
                                             REPRESENTATION_TOLERANCE,
                                             errors='nan')
        refer |= np.isnan(rod[:, 0])
        r = _rot.matrix_from_quaternion(q)
        m = []
        lengths = np.empty((n, 6))
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = (
            (r[:, i, 0], r[:, i, 1], r[:, i, 2]) for i in range(3))
        for i, ((ax, ay, az), (bx, by, bz)) in enumerate(zip(
                mech.platform_points.tolist(), mech.base_points.tolist())):
            px = r00 * ax + r01 * ay + r02 * az
            py = r10 * ax + r11 * ay + r12 * az
            pz = r20 * ax + r21 * ay + r22 * az
            ux = t1 + px - bx
            uy = t2 + py - by
            uz = t3 + pz - bz
            m.append([ux, uy, uz, py * uz - pz * uy, pz * ux - px * uz,
                      px * uy - py * ux])
            lengths[:, i] = np.sqrt(ux * ux + uy * uy + uz * uz)
        short = lengths.min(axis=1)
        refer |= ~(short > mech.coincidence_tolerance)
        det, bad = _eliminate(m)
        refer |= bad
        x0, x1, x2 = rod.T
        s = 1.0 + x0 * x0 + x1 * x1 + x2 * x2
        s3 = s * s * s
        prod = lengths[:, 0] * lengths[:, 1] * lengths[:, 2] * \
            lengths[:, 3] * lengths[:, 4] * lengths[:, 5]
        base, elim, per_metre, per_leg, scale, cubed = _model(mech)
        det_n = _det_normalized_floats(det, prod, cubed)     # elementwise
        rho = base + (elim * lengths.max(axis=1) + per_metre * reach
                      + per_leg) / short
        rho2 = 2.02 * rho
        good = rho2 <= 1.0          # beyond: error = inf (the pose decides)
        refer |= ~good
        grown = np.full(n, np.nan)
        grown[good] = list(map(math.expm1, rho2[good].tolist()))
        error = (scale * prod * grown + 1.1e-15 * np.abs(det)) * s3
        polynomial = det * s3
        refer |= ~(np.abs(det_n) + np.abs(polynomial) + error < math.inf)
        error = np.where(rho > 0.01, math.inf, error)
    out = Evaluated(mech, raw_t, raw_q, raw_t.copy(), q, rod, r, polynomial,
                    det, det_n, lengths, error, np.abs(polynomial) > error,
                    ~refer, {})
    for i in np.flatnonzero(refer).tolist():
        out.fallback += 1
        _evaluate_row(out, i)
    return out


def _evaluate_row(out, i):
    """Row ``i`` by :meth:`Mechanism.evaluate` itself (refused: ``errors``)."""
    try:
        e = out.mechanism.evaluate(tuple(out.raw_t[i].tolist()),
                                   tuple(out.raw_q[i].tolist()))
    except (ValueError, ArithmeticError) as exc:
        out.ok[i] = False
        out.errors[i] = str(exc)
        for a in (out.t, out.q, out.x, out.polynomial, out.det_j,
                  out.det_normalized, out.lengths, out.polynomial_error,
                  out.rotation):
            a[i] = np.nan
        out.certain[i] = False
        return
    out.ok[i] = True
    out.t[i], out.q[i], out.x[i] = e.t, e.q, e.x
    out.polynomial[i], out.det_j[i] = e.polynomial, e.det_j
    out.det_normalized[i] = e.det_normalized
    out.lengths[i] = e.lengths
    out.polynomial_error[i] = e.polynomial_error
    out.certain[i] = e.certain
    out.rotation[i] = out.mechanism.rotation(e.x)


# -- step certificates ------------------------------------------------------

def _pad(mech):
    """Box pad of :class:`StepCertificate` (metres, Rodrigues units)."""
    length = mech.characteristic_length
    return np.array([_cert.PAD * length] * 3 + [_cert.PAD] * 3)


#: How far the box of a :class:`StepCertificate` may exceed a step's
#: corner ``c``: ``o <= LOOSE * c + LOOSE_PADS * pad`` (it is rebuilt past
#: that, as ``GROWTH * c + pad``, which is smaller).
LOOSE = max(_cert.REUSE_FACTOR, _cert.GROWTH)
LOOSE_PADS = max(_cert.PAD_REUSE, 1.0)

#: The certificate's margin, with the batched rounding on top.
_SLOPE = _cert.SLOPE_MARGIN * (1.0 + 1e-9)


def step_slopes(mech, v0, v1, window=WINDOW):
    """Bounds of ``|N(b) - N(a)|`` for many steps, over shared boxes.

    Each window of steps shares the box ``1.2 c + 4 pad`` about the origin,
    ``c`` the largest ``|coordinate|`` of its ends (NaN ends, of rows that
    did not evaluate, left out: their own slopes are NaN, never certified;
    an infinite end gives the window no bounds): at least the box that
    :meth:`Mechanism.step_certified` can be holding for any of its steps
    (it keeps a box ``o`` only while ``c <= o <= 1.2 c + 4 pad``).

    Parameters
    ----------
    v0, v1 : ndarray, shape (n, 6)
        Ends ``(t, x)`` of each step.

    Returns
    -------
    ndarray, shape (n,)
        ``sum_k |v1_k - v0_k| G_k``, inf where the box's bounds overflow.
    """
    n = v0.shape[0]
    out = np.full(n, math.inf)
    if not n:
        return out
    pad = LOOSE_PADS * _pad(mech)
    with np.errstate(all='ignore'):
        corner = np.maximum(np.abs(v0), np.abs(v1))
        delta = np.abs(v1 - v0)
        for lo in range(0, n, window):
            hi = min(n, lo + window)
            # rows that did not evaluate (NaN) have NaN slopes: they do
            # not widen the box, and are never certified
            c = np.fmax.reduce(corner[lo:hi], axis=0)
            if not np.all(np.isfinite(c)):
                continue
            outer = LOOSE * c + pad
            _, partials = mech.polynomial.box_bounds(outer[:3].tolist(),
                                                     outer[3:].tolist())
            if not np.all(np.isfinite(partials)):
                continue
            out[lo:hi] = delta[lo:hi] @ partials
    return out


def certified(ev, a, b, slopes):
    """Tell which steps ``a[k] -> b[k]`` every per-pose certificate proves.

    ``a``, ``b``: row indices of ``ev``; ``slopes`` from
    :func:`step_slopes`.
    """
    na, nb = ev.polynomial[a], ev.polynomial[b]
    with np.errstate(invalid='ignore'):
        anchor = np.maximum(np.abs(na) - ev.polynomial_error[a],
                            np.abs(nb) - ev.polynomial_error[b])
        return (ev.certain[a] & ev.certain[b] & ((na > 0.0) == (nb > 0.0))
                & (anchor > _SLOPE * slopes))


def ends(ev):
    """``(t, x)`` of every row as (n, 6)."""
    return np.concatenate([ev.t, ev.x], axis=1)


class StepChecker:
    """:meth:`Mechanism.check_step` without its cache's history.

    The per-pose check proves a step with a box certificate over a box it
    keeps from earlier steps, else runs the exact sign test.  Here: the
    certificate over the largest box the per-pose check can hold (what it
    proves, the per-pose check proves too), else the exact sign test.  A
    step that the exact test cannot clear but that the certificate over the
    tightest box proves is counted in :attr:`history_dependent`: there the
    per-pose answer depends on the boxes of the steps before; this checker
    rejects it (the safe side).

    Also stands in for the mechanism of a :class:`Guard` (``evaluate``,
    ``check_step``), so that the guard's own logic runs on it.
    """

    def __init__(self, mech):
        self.mechanism = mech
        self.history_dependent = 0
        self._pad = _pad(mech).tolist()

    def __getattr__(self, name):
        """Everything but :meth:`check_step` is the mechanism's."""
        return getattr(self.mechanism, name)

    def _slope(self, a, b, outer):
        _, partials = self.mechanism.polynomial.box_bounds(outer[:3],
                                                           outer[3:])
        if not all(map(math.isfinite, partials.tolist())):
            return math.inf
        return sum(abs(v - u) * g for u, v, g in zip(a, b, partials))

    def check_step(self, start, end, first_only=True, certificate=None):
        """Prove the step safe, or not (see the class; no cache used)."""
        na, nb = start.polynomial, end.polynomial
        attempt = start.certain and end.certain and (na > 0.0) == (nb > 0.0)
        if attempt:
            anchor = max(abs(na) - start.polynomial_error,
                         abs(nb) - end.polynomial_error)
            a = [*start.t, *start.x]
            b = [*end.t, *end.x]
            corner = [max(abs(u), abs(v)) for u, v in zip(a, b)]
            outer = [LOOSE * c + LOOSE_PADS * p
                     for c, p in zip(corner, self._pad)]
            if anchor > _SLOPE * self._slope(a, b, outer):
                return CLEAR_POSITIVE if nb > 0.0 else CLEAR_NEGATIVE
        check = self.mechanism.crossings(start.t, start.x, end.t, end.x,
                                         first_only)[1]
        if attempt and not check.clear and anchor > _cert.SLOPE_MARGIN * (
                1.0 - 1e-9) * self._slope(a, b, corner):
            self.history_dependent += 1
        return check


# -- classification of many poses -------------------------------------------

def _triples():
    from itertools import combinations
    return list(combinations(range(6), 3))


def classify_screen(ev, rows, tolerance=DEFAULT_TOLERANCE):
    """Rows whose classification is surely the plain one, and their sigma.

    For rows ``rows`` of ``ev``: True where :func:`classify` surely finds
    rank 6 and no condition, each test's quantity at least 4 times (16 for
    squared ones) past its tolerance, and the smallest singular value of
    ``J_n`` (the per-pose figure to rounding: from the eigenvalues of
    ``J_n J_n^T`` where ``sigma_1 / sigma_6 < 100``, which loses at most
    ``1e4`` ulps; else a batched SVD).  The rows left are for
    :func:`classify` itself.  See docs/cli.md for the bounds.  Computed
    pose last (one array per coordinate).

    Returns
    -------
    (ndarray of bool, ndarray of float)
    """
    from itertools import combinations
    mech = ev.mechanism
    length = mech.characteristic_length
    k = len(rows)
    if not k:
        return np.zeros(0, dtype=bool), np.zeros(0)
    t = ev.t[rows].T
    r = ev.rotation[rows].reshape(k, 9).T
    legs = list(zip(mech.platform_points.tolist(), mech.base_points.tolist()))
    with np.errstate(all='ignore'):
        pts, units, moments = [], [], []
        shortest = None
        for (ax, ay, az), (bx, by, bz) in legs:
            q = [r[3 * c] * ax + r[3 * c + 1] * ay + r[3 * c + 2] * az
                 for c in range(3)]
            p = [t[c] + q[c] for c in range(3)]
            u = [p[0] - bx, p[1] - by, p[2] - bz]
            d = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
            shortest = d if shortest is None else np.minimum(shortest, d)
            n = [u[0] / d, u[1] / d, u[2] / d]
            pts.append(p)
            units.append(n)
            moments.append([(q[1] * n[2] - q[2] * n[1]) / length,
                            (q[2] * n[0] - q[0] * n[2]) / length,
                            (q[0] * n[1] - q[1] * n[0]) / length])
        rows6 = [n + m for n, m in zip(units, moments)]
        gram = np.empty((k, 6, 6))
        for i in range(6):
            for j in range(i, 6):
                a, b = rows6[i], rows6[j]
                v = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
                     + a[4] * b[4] + a[5] * b[5])
                gram[:, i, j] = v
                gram[:, j, i] = v
        good = np.all(np.isfinite(gram.reshape(k, -1)), axis=1)
        gram[~good] = np.eye(6)
        lam = np.linalg.eigvalsh(gram)
        low, high = lam[:, 0], lam[:, -1]
        sigma = np.sqrt(np.maximum(lam, 0.0))[:, ::-1]
        hard = ~(low * 1e4 > high)
        hard &= good
        if hard.any():
            jn = np.empty((int(hard.sum()), 6, 6))
            for i in range(6):
                for j in range(6):
                    jn[:, i, j] = rows6[i][j][hard]
            sigma[hard] = np.linalg.svd(jn, compute_uv=False)
        plain = good & (shortest > 2.0 * tolerance * length)
        plain &= sigma[:, -1] > 2.0 * tolerance * sigma[:, 0]
        # parallel_to_plane: sigma_3(unit)^2 >= det G / 9 (trace G = 6)
        g = {}
        for c1 in range(3):
            for c2 in range(c1, 3):
                g[c1, c2] = sum(n[c1] * n[c2] for n in units)
        plain &= _det3s(g) / 9.0 > 16.0 * tolerance * tolerance
        # through_point: |det J_n| <= 20 (sqrt(6) tolerance)^3 there
        plain &= np.abs(ev.det_normalized[rows]) > 1e3 * 20.0 * (
            math.sqrt(6.0) * tolerance) ** 3
        plain &= np.abs(ev.polynomial[rows]) > 2.0 * ev.polynomial_error[rows]
        # perpendicular_to_normals: some leg's triple products all small
        cross = {}
        for j, m in combinations(range(6), 2):
            a, b = units[j], units[m]
            cross[j, m] = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                           a[0] * b[1] - a[1] * b[0])
        best = [None] * 6
        for i, j, m in _triples():
            c, n = cross[j, m], units[i]
            tp = np.abs(n[0] * c[0] + n[1] * c[1] + n[2] * c[2])
            for leg in (i, j, m):
                best[leg] = tp if best[leg] is None else np.maximum(
                    best[leg], tp)
        for leg in range(6):
            plain &= best[leg] > 4.0 * tolerance
        # four_coplanar: lambda_min(S) >= 4 det S / trace(S)^2; S from
        # sums of products about a point inside the cloud (the pose's
        # centre and the base's, halfway), the 15 sets as all six legs
        # less two
        base = mech.base_points
        centre = [0.5 * (t[c] + float(base[:, c].mean())) for c in range(3)]
        xs = [[p[c] - centre[c] for c in range(3)] for p in pts] + [
            [float(b[c]) - centre[c] for c in range(3)] for b in base]
        pairs = [(c1, c2) for c1 in range(3) for c2 in range(c1, 3)]
        first = [[xs[i][c] + xs[6 + i][c] for c in range(3)] for i in range(6)]
        second = [{(c1, c2): xs[i][c1] * xs[i][c2]
                   + xs[6 + i][c1] * xs[6 + i][c2] for c1, c2 in pairs}
                  for i in range(6)]
        total1 = [sum(f[c] for f in first) for c in range(3)]
        total2 = {key: sum(s2[key] for s2 in second) for key in pairs}
        limit = 8.0 * 16.0 * (tolerance * length) ** 2
        for i, j in combinations(range(6), 2):
            m1 = [total1[c] - first[i][c] - first[j][c] for c in range(3)]
            sc = {(c1, c2): total2[c1, c2] - second[i][c1, c2]
                  - second[j][c1, c2] - m1[c1] * m1[c2] / 8.0
                  for c1, c2 in pairs}
            tr = sc[0, 0] + sc[1, 1] + sc[2, 2]
            plain &= 4.0 * _det3s(sc) / (tr * tr) > limit
    return plain, sigma[:, -1]


def _det3s(g):
    """Return det of symmetric 3 x 3 matrices given as ``g[i, j]``, i <= j."""
    return (g[0, 0] * (g[1, 1] * g[2, 2] - g[1, 2] * g[1, 2])
            - g[0, 1] * (g[0, 1] * g[2, 2] - g[1, 2] * g[0, 2])
            + g[0, 2] * (g[0, 1] * g[1, 2] - g[1, 1] * g[0, 2]))


def rank_six(ev, rows, tolerance=DEFAULT_TOLERANCE):
    """Rows whose per-pose rank is surely 6, else False (ask the pose).

    ``|det J_n| = prod sigma_i`` and ``sigma_1 <= F = sqrt(sum_i (1 +
    |a_i|^2 / L^2))``, so ``sigma_6 / sigma_1 >= |det J_n| / F^6``; where
    that is not enough, the batched SVD decides with a factor 2 margin.
    """
    mech = ev.mechanism
    a = mech.platform_points
    f6 = float(np.sum(1.0 + np.sum(a * a, axis=1)
                      / mech.characteristic_length ** 2)) ** 3
    with np.errstate(invalid='ignore'):
        sure = (np.abs(ev.det_normalized[rows]) > 8.0 * tolerance * f6) & (
            np.abs(ev.polynomial[rows]) > 2.0 * ev.polynomial_error[rows])
        sure &= ev.lengths[rows].min(axis=1) > 2.0 * tolerance * \
            mech.characteristic_length
    rest = np.flatnonzero(~sure)
    if rest.size:
        plain, _ = _rank_svd(ev, rows[rest], tolerance)
        sure[rest] = plain
    return sure


def _rank_svd(ev, rows, tolerance):
    mech = ev.mechanism
    length = mech.characteristic_length
    t = ev.t[rows]
    with np.errstate(all='ignore'):
        p = t[:, None, :] + np.einsum('npq,iq->nip', ev.rotation[rows],
                                      mech.platform_points)
        u = p - mech.base_points
        d = np.sqrt(np.einsum('nij,nij->ni', u, u))
        unit = u / d[:, :, None]
        jn = np.concatenate([unit, np.cross(p - t[:, None, :], unit)
                             / length], axis=2)
        good = np.all(np.isfinite(jn.reshape(len(rows), -1)), axis=1)
        jn[~good] = np.eye(6)
        sigma = np.linalg.svd(jn, compute_uv=False)
        plain = good & (sigma[:, -1] > 2.0 * tolerance * sigma[:, 0]) & (
            d.min(axis=1) > 2.0 * tolerance * length)
    return plain, sigma


# -- the guard over a stream --------------------------------------------------

#: Verdict codes of :class:`Replay` (index into ``VERDICTS``).
VERDICTS = ('pass', 'flag', 'escape', 'reject_band', 'reject_crossing',
            'reject_invalid', 'reject_limits', 'clamp')

#: :attr:`Replay.last` after a clamp: the last forwarded pose is no
#: command of the stream (never ``index - 1`` of one).
CLAMPED = -2


def clear_many(limits, *ends):
    """Return :meth:`Limits.clear_many` of many rows, in blocks of 16384.

    The same answers; blocks whose arrays stay in the cache are about a
    fifth faster than one call on 65536 rows.
    """
    n = len(ends[0])
    if n <= 16384:
        return limits.clear_many(*ends)
    parts = []
    for lo in range(0, n, 16384):
        parts.append(limits.clear_many(*[e[lo:lo + 16384] for e in ends]))
    return np.concatenate(parts)


def _limits_clear(limits, v0, v1, segment):
    """Rows whose limits every check of :meth:`Guard.assess` proves.

    The guard asks :meth:`Limits.violations` at the command (with the
    step from the last forwarded pose ``v0``) and, when ``segment``,
    :meth:`Limits.check_segment` along the step.  The segment's bulk test
    is the pose's at both ends with more slack (the step's half-length and
    turn added), so where it holds the pose's holds too: one call.  Without step limits
    both answer "admissible" wherever :meth:`Limits._clear` holds (at the
    command, and along the step), and :meth:`Limits.clear_many` is True
    only where that holds.  With step limits the guard's exact step
    conditions decide: no row is decided in bulk.
    """
    if limits.has_step:
        return np.zeros(len(v1), dtype=bool)
    if segment:
        # a segment's test holds at its ends with more slack: it implies
        # the pose's (test_cli_batch checks the implication)
        return clear_many(limits, v0[:, :3], v0[:, 3:], v1[:, :3],
                          v1[:, 3:])
    return clear_many(limits, v1[:, :3], v1[:, 3:])


@dataclass
class ReplayChunk:
    """Verdicts of one chunk of a stream (see :class:`Replay`).

    ``verdict`` codes index :data:`VERDICTS`; ``action`` 0 forward, 1 hold,
    2 drop; ``source`` the row of the chunk whose command went out (held:
    -1, and ``held_pose`` says which); ``details`` maps the rows decided by
    the guard itself to their :class:`Verdict`.
    """

    verdict: np.ndarray
    metric: np.ndarray
    action: np.ndarray
    details: dict


class Replay:
    """:meth:`Guard.step` over a stream of commands, decided in bulk.

    Feed chunks in order (:meth:`feed`).  A command whose last forwarded
    pose is the command just before it, that evaluates, is certain, lies
    outside the reject band and whose step is certified in bulk
    (:func:`certified`) is ``pass`` or ``flag`` for every per-pose check;
    runs of those are decided at once (the hysteresis as a forward fill).
    Every other command goes through a real :class:`Guard` (whose state is
    set to the stream's) over a :class:`StepChecker`.

    With limits (``mechanism.limits``), a command is decided in bulk only
    where :meth:`Limits.clear_many` proves its limits at the pose and
    along the step (what the guard's own checks then accept; never with
    step limits); the rest, ``reject_limits`` and every ``clamp``
    included, is the guard's.  After a clamp the last forwarded pose is
    the clamped one, so the next command is the guard's too.
    """

    def __init__(self, mech, config):
        self.mechanism = mech
        self.checker = StepChecker(mech)
        self.guard = Guard(self.checker, config)
        self.config = self.guard.config
        self.flagged = False
        self.last = None              # global index of the last forwarded
        self._last_eval = None        # its PoseEvaluation, when known
        self._last_pose = None        # as given
        self._prev = None             # last row of the previous chunk
        self.count = 0
        self.bulk = 0

    def metric(self, ev):
        """Return the configured metric of every row (``metric_of``)."""
        m = self.config.metric
        if m == 'det_normalized':
            return np.abs(ev.det_normalized)
        if m == 'det_raw':
            return np.abs(ev.det_j)
        out = np.full(len(ev), np.nan)
        for i in np.flatnonzero(ev.ok).tolist():
            out[i] = ev.pose_evaluation(i).distance
        return out

    def feed(self, ev, frames=None):
        """Decide the commands of one chunk, in order.

        Parameters
        ----------
        ev : Evaluated
            The chunk's poses (:func:`evaluate` of the commands as given).
        frames : list of str or None, optional
            Frame of each command (None: no frame to check).

        Returns
        -------
        ReplayChunk
        """
        cfg = self.config
        n = len(ev)
        metric = self.metric(ev)
        valid = ev.ok.copy()
        if cfg.expected_frame_id and frames is not None:
            valid &= np.array([f is None or f == cfg.expected_frame_id
                               for f in frames], dtype=bool)
        with np.errstate(invalid='ignore'):
            valid &= np.isfinite(metric)
            fast = valid & ev.certain & (metric > cfg.reject_band)
        v = ends(ev)
        prev = self._prev if self._prev is not None else v[:1]
        v0 = np.concatenate([prev, v[:-1]])
        if cfg.check_segment:
            slopes = step_slopes(self.mechanism, v0, v)
            joined = _Joined(ev, self._prev_fields)
            a = np.arange(-1, n - 1)
            fast &= joined.certified(a, np.arange(n), slopes)
        limits = getattr(self.mechanism, 'limits', None)
        if limits is not None and not limits.empty:
            fast &= _limits_clear(limits, v0, v, cfg.check_segment)
        self._prev = ends(ev)[-1:] if n else self._prev
        verdict = np.zeros(n, dtype=np.int8)
        action = np.zeros(n, dtype=np.int8)
        details = {}
        base = self.count
        warn = cfg.warn_band * 1.0
        warn_flagged = cfg.warn_band * cfg.leave_factor
        pos = 0
        while pos < n:
            if self.last is not None and self.last == base + pos - 1 and \
                    fast[pos]:
                stop = pos + int(np.argmin(fast[pos:])) if not \
                    fast[pos:].all() else n
                m = metric[pos:stop]
                low = m <= warn
                known = low | ~(m <= warn_flagged)
                idx = np.where(known, np.arange(stop - pos), -1)
                np.maximum.accumulate(idx, out=idx)
                before = np.where(idx >= 0, low[np.maximum(idx, 0)],
                                  self.flagged)
                # flagged before row j: the state after row j - 1
                state = np.concatenate([[self.flagged], before[:-1]])
                flag = low | (state & (m <= warn_flagged))
                verdict[pos:stop] = flag
                self.flagged = bool(flag[-1])
                self.last = base + stop - 1
                self._last_eval = None
                self._last_index = (ev, stop - 1)
                self.bulk += stop - pos
                pos = stop
                continue
            self._sync(ev, base)
            frame = None if frames is None else frames[pos]
            vd = self.guard.step(tuple(ev.raw_t[pos].tolist()),
                                 tuple(ev.raw_q[pos].tolist()), frame)
            details[pos] = vd
            verdict[pos] = VERDICTS.index(vd.verdict)
            if vd.forwarded is None:
                action[pos] = 2
            elif vd.held:
                action[pos] = 1
            else:
                # A clamped pose is not the command: the next command's
                # step starts from it, so the guard decides that one too.
                self.last = CLAMPED if vd.clamped else base + pos
                self._last_eval = self.guard.last
                self._last_pose = self.guard.last_pose
                self._last_index = None
            self.flagged = self.guard.flagged
            pos += 1
        if self.last is not None and self.last >= base and \
                self._last_eval is None:
            self._sync(ev, base)
        self._prev_fields = _fields(ev, n - 1) if n else self._prev_fields
        self.count += n
        return ReplayChunk(verdict, metric, action, details)

    _prev_fields = None
    _last_index = None

    def _sync(self, ev, base):
        """Give the guard the stream's state (after a bulk run)."""
        if self._last_eval is None and self._last_index is not None:
            chunk, row = self._last_index
            self._last_eval = chunk.pose_evaluation(row)
            self._last_pose = (tuple(chunk.raw_t[row].tolist()),
                               tuple(chunk.raw_q[row].tolist()))
            self._last_index = None
        self.guard.last = self._last_eval
        self.guard.last_pose = self._last_pose
        self.guard.flagged = self.flagged

    @property
    def last_pose(self):
        """Return the last forwarded pose as given (what ``hold`` re-sends)."""
        return self._last_pose


def _fields(ev, i):
    return (ev.polynomial[i], ev.polynomial_error[i], bool(ev.certain[i]))


class _Joined:
    """Row ``-1`` (the previous chunk's last) and the rows of ``ev``."""

    def __init__(self, ev, prev):
        if prev is None:
            prev = (math.nan, math.nan, False)
        self.polynomial = np.concatenate([[prev[0]], ev.polynomial])
        self.polynomial_error = np.concatenate([[prev[1]],
                                                ev.polynomial_error])
        self.certain = np.concatenate([[prev[2]], ev.certain])

    def certified(self, a, b, slopes):
        return certified(self, a + 1, b + 1, slopes)
