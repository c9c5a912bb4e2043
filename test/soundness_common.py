"""The shared part of the soundness tests (not collected: no test_ prefix).

``test_soundness.py`` (the singularity locus) and
``test_soundness_limits.py`` (limits and clamps) drive a real
:class:`~fpm_guard.core.Guard` with seeded hostile command streams and
judge what it forwards with arithmetic of their own.  What both use lives
here:

* the independent ``det J`` of a geometry and the segment judge
  (:class:`Judge`), written from MATH.md with numpy: only the geometry
  (``base_points``, ``platform_points``, ``home_orientation``,
  ``characteristic_length``, ``home_position``) is read from the
  mechanism, never its formulas;
* the base of the hostile streams (:class:`HostileStream`: commands,
  settings, teleports, the invalid and sign episodes);
* the reproducers (:func:`fmt_pose`, :class:`Violations`) and the
  validity of commands.

Round-off: ``det J_n`` is computed here to ~5e-15 (measured at bisected
locus points), so a crossing is counted only where the samples show both
signs beyond ``NOISE`` = 1e-13 (then ``det J`` vanishes in between, by
continuity); a touch where an inner ``|det J_n|`` falls below ``TOUCH`` =
1e-12 and below 1e-3 of both ends.
"""

import bisect
from collections import defaultdict
import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GEOMETRIES = {
    'demo': None,
    '6-4': str(ROOT / 'config' / 'geometry' / 'hexapod_6_4.yaml'),
    'irregular': str(Path(__file__).resolve().parent / 'data'
                     / 'irregular_hexapod.yaml'),
}
#: Relative and absolute slack (in units of the metric's scale) when the
#: independent metric is compared with the band: only round-off.
BAND_REL = 1e-8
BAND_ABS = 1e-14
#: An interior ``|det J_n|`` below this, and far below both ends, is a
#: touch of the locus (round-off of ``det J_n`` is ~1e-15).
TOUCH = 1e-12
#: A sign of ``det J_n`` is certain where ``|det J_n|`` exceeds this: a
#: crossing is counted where both signs are seen beyond it.
NOISE = 1e-13
#: ``|det J_n|`` above this all along, with one sign: no crossing at all.
FALSE_CROSSING_FLOOR = 1e-3
#: Smallest ``w`` of the relative quaternion the guard accepts.
W_MIN = 1e-6
EXAMPLES = 3


# -- the independent math ---------------------------------------------------

def qmul(p, q):
    """Return the Hamilton product ``p * q`` of ``(x, y, z, w)`` quaternions."""
    p0, p1, p2, pw = (p[..., k:k + 1] for k in range(4))
    q0, q1, q2, qw = (q[..., k:k + 1] for k in range(4))
    pv, qv = p[..., :3], q[..., :3]
    # the cross product pv x qv by its components (as np.cross computes it)
    cross = np.concatenate([p1 * q2 - p2 * q1, p2 * q0 - p0 * q2,
                            p0 * q1 - p1 * q0], axis=-1)
    v = pw * qv + qw * pv + cross
    w = pw * qw - (p0 * q0 + p1 * q1 + p2 * q2)
    return np.concatenate([v, w], axis=-1)


def conj(q):
    """Return the conjugate quaternion."""
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def rodrigues_matrix(x):
    """Return ``[2 (x x^T + [x]_x) + (1 - x.x) I] / (1 + x.x)`` (Eq. 20).

    Entry by entry, on the columns of ``x`` (a few operations on long
    vectors rather than many on (..., 3, 3) arrays): the same floating
    point operations in the same order as the matrix expression, so the
    same bits.
    """
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    xx = x0 * x0 + x1 * x1 + x2 * x2
    diag = 1.0 - xx                       # (1 - x.x) I on the diagonal
    off = diag * 0.0                      # ... and off it
    r = np.empty(x.shape[:-1] + (3, 3), dtype=x.dtype)
    r[..., 0, 0] = 2.0 * (x0 * x0 + 0.0) + diag
    r[..., 0, 1] = 2.0 * (x0 * x1 - x2) + off
    r[..., 0, 2] = 2.0 * (x0 * x2 + x1) + off
    r[..., 1, 0] = 2.0 * (x1 * x0 + x2) + off
    r[..., 1, 1] = 2.0 * (x1 * x1 + 0.0) + diag
    r[..., 1, 2] = 2.0 * (x1 * x2 - x0) + off
    r[..., 2, 0] = 2.0 * (x2 * x0 - x1) + off
    r[..., 2, 1] = 2.0 * (x2 * x1 + x0) + off
    r[..., 2, 2] = 2.0 * (x2 * x2 + 0.0) + diag
    r /= (1.0 + xx)[..., None, None]
    return r


def quaternion_matrix(q):
    """Return the rotation matrix of a unit quaternion ``(x, y, z, w)``.

    The usual formula as it is (``1 - 2 (y^2 + z^2)`` and so on, not
    normalized here), which is a rotation only for a unit quaternion: what
    a reader that assumes one (Eigen's ``toRotationMatrix``, many
    controllers) makes of a pose.
    """
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def bisection(lo, hi, steps, right, points=64):
    """Bisect the intervals ``[lo, hi]`` (arrays (m,)) ``steps`` times.

    A step halves each interval at ``mid = 0.5 * (lo + hi)``: ``lo = mid``
    where ``right(mid)`` holds, else ``hi = mid``.  ``right`` takes mids of
    shape (m, k) (row i for interval i) and returns booleans of that shape.

    Up to ``points`` mids (and at least one an interval) go to each call of
    ``right``: with few intervals, every mid the next ``L`` steps could
    visit (``2^L - 1`` an interval, in Python floats), and the path
    through them is followed afterwards.  Those are the floats one step at
    a time computes, so the same ``lo``, ``hi``: a lone interval costs 10
    calls of ``right`` instead of 60.

    Returns
    -------
    lo, hi : ndarray (m,)
    """
    lo = np.array(lo, dtype=float)
    hi = np.array(hi, dtype=float)
    m = len(lo)
    if m == 0:
        return lo, hi
    levels = (points // m + 1).bit_length() - 1
    if levels <= 1:
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            go = np.asarray(right(mid[:, None]), dtype=bool)[:, 0]
            lo = np.where(go, mid, lo)
            hi = np.where(go, hi, mid)
        return lo, hi
    lo, hi = lo.tolist(), hi.tolist()
    done = 0
    while done < steps:
        depth = min(levels, steps - done)
        # per interval, the ends of its 2^depth parts and the mids found on
        # the way, level by level: 2^l at level l from 2^l - 1 on (part j
        # of a level is parts 2j and 2j + 1 of the next)
        ends, mids = [], []
        for a, b in zip(lo, hi):
            e, row = [a, b], []
            for _ in range(depth):
                half = [0.5 * (u + v) for u, v in zip(e[:-1], e[1:])]
                row += half
                e = [c for pair in zip(e, half) for c in pair] + e[-1:]
            ends.append(e)
            mids.append(row)
        go = np.asarray(right(np.array(mids)), dtype=bool).tolist()
        for i, (e, g) in enumerate(zip(ends, go)):
            node = 0
            for level in range(depth):
                node = 2 * node + g[2 ** level - 1 + node]
            lo[i], hi[i] = e[node], e[node + 1]
        done += depth
    return np.array(lo), np.array(hi)


def curvature(s, v):
    """Return the widths ``h`` of the sample intervals and ``|f''|`` there.

    ``s``, ``v``: samples ``v = f(s)`` along rows, shape (m, n).  The
    second difference of each three neighbouring samples estimates
    ``|f''|``; each interval gets the larger of its two estimates
    (infinite where it is not finite), shape (m, n - 1) like ``h``.
    """
    h = np.diff(s, axis=1)
    with np.errstate(all='ignore'):
        slope = np.where(h > 0.0, np.diff(v, axis=1) / h, 0.0)
        curv = np.abs(2.0 * np.diff(slope, axis=1)
                      / (h[:, :-1] + h[:, 1:]))
    curv = np.where(np.isfinite(curv), curv, np.inf)
    pad = np.zeros((len(v), 1))
    return h, np.maximum(np.concatenate([pad, curv], axis=1),
                         np.concatenate([curv, pad], axis=1))


class Judge:
    """Independent ``det J`` of one geometry, and the segment judge."""

    #: Poses per block of ``det`` (its temporaries stay in the heap).
    chunk = 2048

    def __init__(self, mech):
        self.B = np.array(mech.base_points, dtype=float)
        self.A = np.array(mech.platform_points, dtype=float)
        qh = np.array(mech.home_orientation, dtype=float)
        self.qh = qh / np.linalg.norm(qh)
        self.Rh = quaternion_matrix(self.qh)
        # R_h R with R_h = I exactly is R (its products by 1 and sums with
        # 0 are exact): not computed then
        self.rotated = not np.array_equal(self.Rh, np.eye(3))
        self.L = float(mech.characteristic_length)
        self.home_t = np.array(mech.home_position, dtype=float)
        t0 = self.home_t[None]
        x0 = np.zeros((1, 3))
        #: Scales of the three metrics at home (to pick bands).
        self.scale = {'det_normalized': 1.0,
                      'det_raw': float(abs(self.det(t0, x0)[0][0])),
                      'distance': float(self.distance(t0, x0)[0])}

    # poses
    def rodrigues(self, q):
        """Return ``(x, w_rel)`` of raw quaternions (..., 4) from home."""
        q = np.asarray(q, dtype=float)
        with np.errstate(all='ignore'):
            q = q / np.linalg.norm(q, axis=-1, keepdims=True)
            rel = qmul(conj(self.qh), q)
            rel = rel * np.where(rel[..., 3:] < 0.0, -1.0, 1.0)
            w = rel[..., 3]
            return rel[..., :3] / w[..., None], w

    def quaternion(self, x):
        """Return the unit quaternion ``q_home * (x, 1) / |(x, 1)|``."""
        x = np.asarray(x, dtype=float)
        rel = np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)
        rel /= np.linalg.norm(rel, axis=-1, keepdims=True)
        return qmul(np.broadcast_to(self.qh, rel.shape), rel)

    # det J from its definition
    def det(self, t, x):
        """Return ``(det J, leg lengths)`` at poses ``t``, ``x`` (..., 3)."""
        shape = t.shape[:-1]
        t = t.reshape(-1, 3)
        x = x.reshape(-1, 3)
        out = np.empty(len(t), dtype=np.result_type(t, x))
        legs = np.empty((len(t), 6))
        complex_ = np.iscomplexobj(out)
        with np.errstate(all='ignore'):
            for i in range(0, len(t), self.chunk):
                ti, xi = t[i:i + self.chunk], x[i:i + self.chunk]
                r = rodrigues_matrix(xi)
                if self.rotated:
                    r = self.Rh @ r
                ra = np.matmul(self.A, r.transpose(0, 2, 1))     # R a_i
                u = np.add(ti[:, None, :], ra)
                u -= self.B                                 # u_i = P_i - B_i
                # v_i = (P_i - t) x u_i; the rows of jt are the columns of J
                jt = np.empty(ra.shape[:2] + (6,), dtype=ra.dtype)
                jt[..., :3] = u
                a0, a1, a2 = ra[..., 0], ra[..., 1], ra[..., 2]
                u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
                jt[..., 3] = a1 * u2 - a2 * u1
                jt[..., 4] = a2 * u0 - a0 * u2
                jt[..., 5] = a0 * u1 - a1 * u0
                out[i:i + self.chunk] = np.linalg.det(jt)
                if complex_:
                    uu = u.real * u.real + u.imag * u.imag
                    uu = uu[..., 0] + uu[..., 1] + uu[..., 2]
                else:
                    uu = u0 * u0 + u1 * u1 + u2 * u2
                legs[i:i + self.chunk] = np.sqrt(uu)
        return out.reshape(shape), legs.reshape(shape + (6,))

    def det_n(self, t, x):
        """Return ``det J / (prod d_i L^3)``; NaN where unevaluable."""
        d, legs = self.det(t, x)
        with np.errstate(all='ignore'):
            return d / (np.prod(legs, axis=-1) * self.L ** 3)

    def polynomial(self, t, x):
        """Return ``N = (1 + x.x)^3 det J`` (real or complex)."""
        d, _ = self.det(t, x)
        s = 1.0 + np.sum(x * x, axis=-1)
        return s * s * s * d

    def gradient(self, t, x):
        """Return ``(N, grad N)`` over ``(t, x)`` by complex steps."""
        h = 1e-20
        n = self.polynomial(t, x).real
        # the six steps at once: row k of the stack steps coordinate k
        tc = np.repeat(t.astype(complex)[None], 6, axis=0)
        xc = np.repeat(x.astype(complex)[None], 6, axis=0)
        for k in range(3):
            tc[k, ..., k] += 1j * h
            xc[3 + k, ..., k] += 1j * h
        g = self.polynomial(tc, xc).imag / h
        return n, np.ascontiguousarray(np.moveaxis(g, 0, -1))

    def distance(self, t, x):
        """Return ``|N| / sqrt(|dN/dt|^2 + |dN/dx|^2 / L^2)``."""
        n, g = self.gradient(t, x)
        norm = np.sqrt(np.sum(g[..., :3] ** 2, axis=-1)
                       + np.sum(g[..., 3:] ** 2, axis=-1) / self.L ** 2)
        with np.errstate(all='ignore'):
            return np.abs(n) / norm

    def metric(self, name, t, x):
        """Return the named metric at poses ``t``, ``x``."""
        if name == 'det_normalized':
            return np.abs(self.det_n(t, x))
        if name == 'det_raw':
            return np.abs(self.det(t, x)[0])
        return self.distance(t, x)

    # the segment judge
    @staticmethod
    def _phi_samples(xa, xb, n):
        """Return (m, n - 1) parameters uniform in the rotation angle.

        ``x`` linear in ``s`` is a great-circle arc of unit quaternions
        (``(x, 1)`` normalized): near a half turn almost all of the
        rotation happens in a sliver of ``s``, so the segment is sampled
        uniformly in the arc angle as well as in ``s``.
        """
        m = len(xa)
        a = np.concatenate([xa, np.ones((m, 1))], axis=1)
        b = np.concatenate([xb, np.ones((m, 1))], axis=1)
        ah = a / np.linalg.norm(a, axis=1, keepdims=True)
        bh = b / np.linalg.norm(b, axis=1, keepdims=True)
        cos = np.clip(np.sum(ah * bh, axis=1), -1.0, 1.0)
        phi = np.arccos(cos)
        e = bh - cos[:, None] * ah
        en = np.linalg.norm(e, axis=1)
        ok = (en > 1e-14) & (phi > 1e-14)
        e = e / np.where(ok, en, 1.0)[:, None]
        k = np.arange(1, n) / n
        ang = phi[:, None] * k[None, :]
        c = (np.cos(ang)[:, :, None] * ah[:, None, :]
             + np.sin(ang)[:, :, None] * e[:, None, :])
        alpha = c[:, :, 3]
        ba = b - a
        bb = np.sum(ba * ba, axis=1)
        with np.errstate(all='ignore'):
            beta = np.einsum('mkj,mj->mk', c - alpha[:, :, None]
                             * a[:, None, :], ba) / bb[:, None]
            s = beta / alpha
        s = np.where(ok[:, None] & np.isfinite(s), s,
                     (np.arange(n - 1) + 0.5)[None, :] / (n - 1))
        return np.clip(s, 0.0, 1.0)

    def _line(self, seg, s, ta, xa, tb, xb):
        t = ta[seg][:, None, :] + s[..., None] * (tb - ta)[seg][:, None, :]
        x = xa[seg][:, None, :] + s[..., None] * (xb - xa)[seg][:, None, :]
        v = self.det_n(t, x)
        # 0/0 (a leg of zero length on the segment) is det J = 0 there.
        return np.where(np.isnan(v), 0.0, v)

    @staticmethod
    def _scan(s, v, level):
        """Return (change, refine) masks over the intervals of each row."""
        sg = np.sign(v)
        change = sg[:, :-1] * sg[:, 1:] <= 0.0
        h, c = curvature(s, v)
        m = np.minimum(np.abs(v[:, :-1]), np.abs(v[:, 1:]))
        # A dip below the chord of an interval is at most h^2 |f''| / 8.
        refine = (m < 8.0 * h * h / 8.0 * c) & (h > 0.0)
        if level < 2:
            big = np.full((len(v), 1), np.inf)
            lo = np.concatenate([big, m[:, :-1]], axis=1)
            hi = np.concatenate([m[:, 1:], big], axis=1)
            refine |= (m < FALSE_CROSSING_FLOOR) & (m <= lo) & (m <= hi) & (
                h > 0.0)
        return change, refine & ~change

    def judge(self, ta, xa, tb, xb, n=64, depth=11, cap=60000, sub=8,
              floor=None):
        """Judge segments ``(ta, xa) -> (tb, xb)``, arrays (m, 3).

        With ``floor``, the question is only whether a segment keeps one
        sign with ``|det J_n| > floor`` all along (``~sign_change & (min_abs
        > floor)``, the false-crossing check): a segment is refined no
        further once its samples change sign or come down to ``floor``
        (neither can be undone by more samples), and no sign change is
        bisected (``s_cross`` stays NaN).  The answer to that question is
        the one the full judge gives.

        Returns
        -------
        dict of ndarray (m,)
            ``cross`` (``det J_n`` takes both signs beyond ``NOISE``),
            ``sign_change`` (any change of sign, or a zero, at the samples),
            ``s_cross`` (the first change, bisected), ``min_abs`` (smallest
            ``|det J_n|`` seen, ends included), ``min_inner`` (the same
            inside), ``s_min``, ``d0``, ``d1`` (``det J_n`` at the ends),
            ``touch`` (an inner ``|det J_n|`` below ``TOUCH`` and far below
            both ends) and ``ambiguous`` (a change of sign lost in
            round-off); with ``floor``, only ``sign_change`` and
            ``min_abs`` where it is above ``floor`` are the full judge's.
        """
        m = len(ta)
        out = {'sign_change': np.zeros(m, bool),
               's_cross': np.full(m, np.nan),
               'max_pos': np.full(m, -np.inf), 'min_neg': np.full(m, np.inf),
               'c_lo': np.zeros(m), 'c_hi': np.zeros(m), 'c_v': np.zeros(m),
               'min_abs': np.full(m, np.inf),
               'min_inner': np.full(m, np.inf), 's_min': np.full(m, np.nan),
               'd0': np.zeros(m), 'd1': np.zeros(m), 'capped': 0}
        if m == 0:
            out['touch'] = out['cross'] = np.zeros(0, bool)
            return out
        ta, xa, tb, xb = (np.asarray(a, dtype=float) for a in (ta, xa, tb, xb))
        block = max(1, 100000 // n)
        cand = []
        grid = np.linspace(0.0, 1.0, n + 1)
        for i0 in range(0, m, block):
            seg = np.arange(i0, min(m, i0 + block))
            phi = self._phi_samples(xa[seg], xb[seg], n)
            # where s and the rotation angle are far from proportional, the
            # angle-uniform samples are added to the uniform ones
            skew = np.max(np.abs(phi - grid[1:-1]), axis=1) > 2.0 / n
            for group, extra in ((seg[~skew], None), (seg[skew], phi[skew])):
                if len(group) == 0:
                    continue
                s = np.broadcast_to(grid, (len(group), n + 1))
                if extra is not None:
                    s = np.sort(np.concatenate([s, extra], axis=1), axis=1)
                v = self._line(group, s, ta, xa, tb, xb)
                out['d0'][group] = v[:, 0]
                out['d1'][group] = v[:, -1]
                self._record(out, group, s, v, inner_from=1, inner_to=-1)
                change, refine = self._scan(s, v, 0)
                self._crossings(out, group, s, v, change)
                r, k = np.nonzero(refine & ~self._settled(out, floor)[group][
                    :, None])
                cand.append((group[r], s[r, k], s[r, k + 1], v[r, k],
                             v[r, k + 1]))
        seg, lo, hi, vlo, vhi = (np.concatenate(c) for c in zip(*cand))
        frac = np.arange(1, sub) / sub
        for level in range(1, depth + 1):
            keep = ~self._settled(out, floor)[seg]
            seg, lo, hi, vlo, vhi = (a[keep] for a in (seg, lo, hi, vlo, vhi))
            if len(seg) == 0:
                break
            if len(seg) > cap:
                # Keep the most suspicious (smallest |det| at the ends).
                order = np.argsort(np.minimum(np.abs(vlo), np.abs(vhi)))
                seg, lo, hi, vlo, vhi = (a[order[:cap]]
                                         for a in (seg, lo, hi, vlo, vhi))
                out['capped'] += 1
            s_new = lo[:, None] + (hi - lo)[:, None] * frac[None, :]
            v_new = self._line(seg, s_new, ta, xa, tb, xb)
            s = np.concatenate([lo[:, None], s_new, hi[:, None]], axis=1)
            v = np.concatenate([vlo[:, None], v_new, vhi[:, None]], axis=1)
            self._record(out, seg, s, v, inner_from=1, inner_to=-1)
            change, refine = self._scan(s, v, level)
            self._crossings(out, seg, s, v, change)
            r, k = np.nonzero(refine)
            seg, lo, hi, vlo, vhi = (seg[r], s[r, k], s[r, k + 1], v[r, k],
                                     v[r, k + 1])
        ends = np.minimum(np.abs(out['d0']), np.abs(out['d1']))
        out['cross'] = self._certain(out)
        out['touch'] = ~out['cross'] & (out['min_inner'] < TOUCH) & (
            out['min_inner'] < 1e-3 * ends)
        out['ambiguous'] = out['sign_change'] & ~out['cross'] & ~out['touch']
        if floor is None:
            self._locate(out, ta, xa, tb, xb)
        return out

    @classmethod
    def _settled(cls, out, floor):
        """Tell which segments more samples cannot change (see judge)."""
        done = cls._certain(out)
        if floor is not None:
            done |= out['sign_change'] | (out['min_abs'] <= floor)
        return done

    @staticmethod
    def _certain(out):
        """Tell where det J has taken both signs, clear of round-off."""
        return (out['max_pos'] > NOISE) & (out['min_neg'] < -NOISE)

    @staticmethod
    def _record(out, seg, s, v, inner_from, inner_to):
        a = np.abs(v)
        k = np.argmin(a, axis=1)
        rows = np.arange(len(seg))
        best = a[rows, k]
        better = best < out['min_abs'][seg]
        np.minimum.at(out['min_abs'], seg, best)
        # rows of one segment may repeat: the smallest is assigned last
        order = np.argsort(-best)
        order = order[better[order]]
        out['s_min'][seg[order]] = s[rows[order], k[order]]
        inner = a[:, inner_from:inner_to]
        np.minimum.at(out['min_inner'], seg, np.min(inner, axis=1))
        np.maximum.at(out['max_pos'], seg, np.max(v, axis=1))
        np.minimum.at(out['min_neg'], seg, np.min(v, axis=1))

    @staticmethod
    def _crossings(out, seg, s, v, change):
        r, k = np.nonzero(change)
        if len(r) == 0:
            return
        hit = seg[r]
        # keep the bracket of the first sign change (assigned last wins)
        order = np.argsort(-s[r, k])
        r, k, hit = r[order], k[order], hit[order]
        better = ~out['sign_change'][hit] | (s[r, k] < out['c_lo'][hit])
        r, k, hit = r[better], k[better], hit[better]
        out['c_lo'][hit] = s[r, k]
        out['c_hi'][hit] = s[r, k + 1]
        out['c_v'][hit] = v[r, k]
        out['sign_change'][hit] = True

    def _locate(self, out, ta, xa, tb, xb):
        """Bisect the first sign change of each crossing segment."""
        seg = np.flatnonzero(out['sign_change'])
        sign = np.sign(out['c_v'][seg])[:, None]

        def same(mid):
            return np.sign(self._line(seg, mid, ta, xa, tb, xb)) * sign > 0.0

        lo, hi = bisection(out['c_lo'][seg], out['c_hi'][seg], 60, same)
        out['s_cross'][seg] = 0.5 * (lo + hi)


# -- reproducers --------------------------------------------------------------

def fmt_pose(p, q):
    """Format a pose with every digit (pasteable)."""
    return '(%s), (%s)' % (', '.join(repr(float(a)) for a in p),
                           ', '.join(repr(float(a)) for a in q))


class Violations:
    """Counts and a few examples of each kind of violation."""

    def __init__(self, title):
        self.title = title
        self.count = defaultdict(int)
        self.by_tag = defaultdict(lambda: defaultdict(int))
        self.examples = defaultdict(list)

    def add(self, kind, text, tag=''):
        self.count[kind] += 1
        self.by_tag[kind][tag.split(' ')[0]] += 1
        if len(self.examples[kind]) < EXAMPLES:
            self.examples[kind].append(text)

    def report(self):
        lines = [f'{self.title}: {sum(self.count.values())} violations']
        for kind in sorted(self.count):
            tags = ', '.join(f'{t or "-"} {n}' for t, n in sorted(
                self.by_tag[kind].items(), key=lambda a: -a[1]))
            lines.append(f'  {kind}: {self.count[kind]} (by stream: {tags})')
            lines.extend(f'    - {e}' for e in self.examples[kind])
        return '\n'.join(lines)

    def __bool__(self):
        return bool(self.count)


def random_rotation_x(rng, n, max_angle):
    """Return Rodrigues parameters of random rotations up to max_angle."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = rng.uniform(0.0, max_angle, size=(n, 1))
    return axis * np.tan(ang / 2.0)


def same_pose(a, b):
    """Tell whether two poses are equal (NaN equal to NaN)."""
    if a is None or b is None:
        return a is b
    if type(a) is tuple and len(a) == 2 and type(a[0]) is tuple and type(
            a[1]) is tuple and a == (tuple(b[0]), tuple(b[1])):
        return True       # the guard's tuples, equal element by element
    fa = [float(v) for v in (*a[0], *a[1])]
    fb = [float(v) for v in (*b[0], *b[1])]
    return len(fa) == len(fb) and all(
        u == v or (u != u and v != v) for u, v in zip(fa, fb))


def validity(judge, p, q):
    """Return (valid, x, det_n) of commands: finite and evaluable here."""
    p = np.array(p, dtype=float)
    q = np.array(q, dtype=float)
    with np.errstate(all='ignore'):
        finite = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(q),
                                                         axis=1)
        qn = np.linalg.norm(q, axis=1)
        x, w = judge.rodrigues(np.where(finite[:, None], q, 1.0))
        ok = finite & (qn > 1e-12) & (w >= W_MIN)
        x = np.where(ok[:, None], x, 0.0)
        pp = np.where(ok[:, None], p, 0.0)
        d, legs = judge.det(pp, x)
        dn = d / (np.prod(legs, axis=1) * judge.L ** 3)
        ok &= np.isfinite(d) & np.isfinite(dn) & np.all(
            legs > 1e-9 * judge.L, axis=1)
    return ok, x, np.where(ok, dn, np.nan)


def cumulative(p):
    """Return the cumulative sum of ``p`` that ``Generator.choice`` draws by.

    As numpy makes it: ``cumsum``, divided by its last element.
    """
    cdf = np.cumsum(np.asarray(p, dtype=float))
    cdf /= cdf[-1]
    return cdf.tolist()


def fmt_config(cfg):
    """Format the settings of a :class:`GuardConfig` a step ran under."""
    return (f'metric={cfg.metric} reject_band={cfg.reject_band:.6g} '
            f'warn_band={cfg.warn_band:.6g} mode={cfg.mode} '
            f'on_reject={cfg.on_reject} check_segment={cfg.check_segment} '
            f'allow_escape={cfg.allow_escape}')


# -- the hostile streams ------------------------------------------------------

class HostileStream:
    """The base of a seeded hostile command stream for one geometry.

    ``events`` holds ``('cfg', changes)`` and ``('cmd', index)``; the
    commands are rows of ``p`` (n, 3) and ``q`` (n, 4), with ``tags`` and
    ``expect_invalid``.  A subclass banks its poses, then calls
    :meth:`run` with its episodes (methods ``ep_<kind>``, drawn with the
    given weights) and defines :meth:`safe` (a pose well inside, for the
    invalid and sign episodes) and ``_episode_config`` (the settings
    drawn before each episode).
    """

    #: The kinds of :meth:`ep_invalid`.
    invalid_kinds = ('nan_p', 'nan_q', 'inf_p', 'ninf_q', 'big_p', 'big_px',
                     'huge_p', 'zero_q', 'half_turn', 'zero_leg')
    #: How far (in units of L) :meth:`ep_sign` moves with ``-q``.
    sign_move = 0.05

    def __init__(self, name, judge, seed):
        self.name = name
        self.j = judge
        self.rng = np.random.default_rng(seed)
        self.p, self.q, self.tags, self.events = [], [], [], []
        self.expect_invalid = []
        self.cfg = {}
        self._x = {}              # command -> (x, factor): q made at the end

    def run(self, kinds, target):
        """Draw episodes ``[(kind, weight), ...]`` until ``target`` commands."""
        names = [k for k, _ in kinds]
        w = np.array([v for _, v in kinds], dtype=float)
        w /= w.sum()
        cdf = cumulative(w)
        while len(self.p) < target:
            kind = self.draw(names, cdf)
            self._episode_config()
            getattr(self, 'ep_' + kind)()
        self._finish()

    def draw(self, options, cdf=None):
        """Return ``rng.choice(options, p=p)``, given ``cdf = cumulative(p)``.

        The draw ``Generator.choice`` makes, from the same generator (an
        index by ``integers(0, n)``; with ``p``, a ``random()`` looked up in
        the cumulative sum), so the same streams, without its checks of the
        arguments (10 us a call, thousands of calls a walk).  The option
        itself is returned, not a numpy scalar.
        """
        if cdf is None:
            return options[int(self.rng.integers(0, len(options)))]
        return options[bisect.bisect_right(cdf, self.rng.random())]

    # commands and settings
    def cmd(self, t, x=None, tag='', q=None, invalid=False, mangle=True):
        """Queue a command from ``(t, x)`` (or a raw ``q``).

        From ``x`` the quaternion is made at the end (:meth:`_finish`),
        negated or scaled by ``10^[-3, 3]`` one time in eight each unless
        ``mangle`` is false (the same rotation).
        """
        i = len(self.p)
        if q is None:
            factor = 1.0
            if mangle:
                r = self.rng.random()
                if r < 0.12:
                    factor = -1.0
                elif r < 0.24:
                    factor = 10.0 ** self.rng.uniform(-3.0, 3.0)
            self._x[i] = (np.asarray(x, dtype=float), factor)
            self.q.append([math.nan] * 4)
        else:
            self.q.append(np.asarray(q, dtype=float).tolist())
        self.p.append(np.asarray(t, dtype=float).tolist())
        self.tags.append(tag)
        self.expect_invalid.append(invalid)
        self.events.append(('cmd', i))
        return i

    def _finish(self):
        """Make the quaternions of the commands given by ``x``."""
        if self._x:
            idx = np.array(list(self._x))
            x = np.array([self._x[i][0] for i in idx])
            f = np.array([self._x[i][1] for i in idx])
            q = self.j.quaternion(x) * f[:, None]
            for i, qi in zip(idx.tolist(), q.tolist()):
                self.q[i] = qi

    def setting(self, **changes):
        """Queue a change of the guard's settings."""
        self.cfg.update(changes)
        self.events.append(('cfg', dict(changes)))

    def teleport(self, t, x, tag='teleport'):
        """Make ``(t, x)`` the last forwarded pose (through flag_only)."""
        mode = self.cfg.get('mode', 'filter')
        check = self.cfg.get('check_segment', True)
        self.setting(mode='flag_only', check_segment=False)
        self.cmd(t, x, tag)
        self.setting(mode=mode, check_segment=check)

    def strict(self):
        """Filter mode with the segment check, for the judged step."""
        if self.rng.random() < 0.9:
            self.setting(mode='filter', check_segment=True)

    def safe(self):
        """Return a pose ``(t, x)`` well inside (a subclass's bank)."""
        raise NotImplementedError

    # episodes shared by the streams
    def ep_invalid(self):
        """Commands no guard may forward in filter mode, of each kind."""
        rng, j = self.rng, self.j
        for _ in range(rng.integers(1, 4)):
            kind = self.invalid_kinds[rng.integers(len(self.invalid_kinds))]
            t, x = self.safe()
            t = t.copy()
            q = j.quaternion(x)
            if kind == 'nan_p':
                t[rng.integers(3)] = math.nan
            elif kind == 'nan_q':
                q[rng.integers(4)] = math.nan
            elif kind == 'inf_p':
                t[rng.integers(3)] = math.inf * self.draw([-1, 1])
            elif kind == 'ninf_q':
                q[rng.integers(4)] = -math.inf
            elif kind == 'big_p':
                t[2] = 1e155
            elif kind == 'big_px':
                t[rng.integers(3)] = -1e155
            elif kind == 'huge_p':
                t = np.array([1e100, -1e100, 1e100])
            elif kind == 'zero_q':
                q = np.zeros(4)
            elif kind == 'half_turn':
                axis = rng.normal(size=3)
                axis /= np.linalg.norm(axis)
                q = qmul(j.qh, np.r_[axis, 0.0])
            elif kind == 'zero_leg':
                i = rng.integers(6)
                r = j.Rh @ rodrigues_matrix(x)
                t = j.B[i] - r @ j.A[i]
            # 1e100 is finite but det J overflows: never forwarded in filter
            # mode (checked by validity), whatever the verdict
            self.cmd(t, q=q, tag=f'invalid {kind}', invalid=kind != 'huge_p')
        if rng.random() < 0.5:
            self.cmd(*self.safe(), tag='after_invalid')

    def ep_sign(self):
        """Command one rotation as q, -q and scaled q; then move with -q."""
        rng = self.rng
        t, x = self.safe()
        q = self.j.quaternion(x)
        self.cmd(t, q=q, tag='sign q')
        for f in (-1.0, 1e-3, -1e3, 10.0 ** rng.uniform(-3, 3)):
            self.cmd(t, q=q * f, tag=f'sign q*{f:.3g}')
        t2 = t + rng.normal(scale=self.sign_move * self.j.L, size=3)
        self.cmd(t2, q=-q, tag='sign move -q')
