"""Soundness of the guard with limits and ``on_reject: clamp`` (issue 9).

The soundness property test of ``test_soundness.py`` extended to the
admissible motion: seeded hostile command streams drive a real
:class:`Guard` (core only) on geometries WITH limits, built the way a
geometry file builds them (``mechanism_from_dict`` with a ``limits:``
mapping), in each of ``on_reject`` drop / hold / clamp, mostly in filter
mode with ``check_segment`` true, settings changed mid-stream.

Every forwarded pose is judged here, independently of the core: the judge
reads only the geometry (joint centres, home pose, characteristic length)
and the limit numbers of the mapping given to the loader.  The previous
forwarded pose is tracked here (clamped poses become it, held poses do
not move it).  For every step from it to a forwarded pose (filter mode,
the pose not held):

1. ``det J`` keeps one strict sign along the straight segment (linear in
   ``t`` and in the Rodrigues parameters from home; the det J judge of
   ``test_soundness.py``, in ``soundness_common.py``), and the band rule
   holds at the end pose;
2. every limit holds along it: leg lengths within their strokes, the
   joint angles within their cones (base: between ``u_i = P_i - B_i`` and
   the base axis; platform: between ``-u_i`` and ``R n_p``), the position
   in the box, the rotation from home within its bound, and the step from
   the segment's start within the step limits; judged by dense sampling
   with refinement near the bounds (``LimitJudge``); with ``check_segment``
   false at the end pose only;
3. a ``clamp`` forwards the pose at ``s = executable_fraction`` of the
   commanded step (``0 < s < 1``), not held, whose own step passes 1-2; a
   fraction of 0 is a hold (the previous forwarded pose, ``held``); and a
   fresh guard in the same state with ``on_reject: drop`` accepts the
   clamped pose (``assess``): clamping never forwards what the unclamped
   check would reject;
4. ``step()`` never raises, gives one verdict of a known kind per command,
   and never forwards a non-finite pose (or, in filter mode, an invalid
   one);
5. no gross false rejections: a ``reject_limits`` (or a clamp of one)
   whose pose, step and segment the judge finds inside every limit by at
   least ``1e-3`` relative everywhere is a failure.

Margins are relative: ``(bound - value) / scale`` with the scale the bound
itself (the box width for the position); a limit is violated where the
margin is below ``-LIMIT_TOL`` (1e-12: the judge's own round-off is near
1e-15).  Failures are reported with counts and pasteable reproducers.
"""

from collections import Counter
import copy
import functools
import math
import os
import time

from fpm_guard.core import default_geometry_path
from fpm_guard.core import Guard
from fpm_guard.core import GuardConfig
from fpm_guard.core import Mechanism
from fpm_guard.core.loading import mechanism_from_dict
from helpers import soak
import numpy as np
import pytest
from soundness_common import BAND_ABS
from soundness_common import BAND_REL
from soundness_common import conj
from soundness_common import curvature
from soundness_common import fmt_config
from soundness_common import fmt_pose
from soundness_common import GEOMETRIES
from soundness_common import HostileStream
from soundness_common import Judge
from soundness_common import qmul
from soundness_common import quaternion_matrix
from soundness_common import random_rotation_x
from soundness_common import rodrigues_matrix
from soundness_common import same_pose
from soundness_common import validity
from soundness_common import Violations
import yaml

#: A limit is violated where its relative margin is below this.
LIMIT_TOL = 1e-12
#: A rejection is false when every margin is at least this, all along.
FALSE_REJECTION_FLOOR = 1e-3
#: Tolerance of the clamped pose against the interpolation at ``s``.
ON_STEP_TOL = 1e-11
#: Commands per stream (two streams per geometry): 1,000, or 5,000 times
#: ``FPM_GUARD_SOAK`` for a longer soak (helpers.soak).  The guard's own
#: time dominates (hostile commands take its exact path);
#: FPM_GUARD_SEED=<n> draws other streams.
COMMANDS = soak(1000, 5000)

VERDICTS = ('pass', 'flag', 'escape', 'reject_band', 'reject_crossing',
            'reject_invalid', 'reject_limits', 'clamp')
ACCEPTED = ('pass', 'flag', 'escape')
LIMIT_FAMILIES = ('leg_length_max', 'leg_length_min', 'base_joint_angle',
                  'platform_joint_angle', 'position_max', 'position_min',
                  'rotation', 'step_translation', 'step_rotation')

#: The limits (``limits:`` of a geometry file, units m, angles in degrees).
#: ``demo``: six stroke rows, both joint cones with six non-default axes
#: (tilted towards the legs at home), a position box and a rotation bound.
#: ``irregular`` (tilted home): one stroke row, base cones of exactly 90
#: deg (a half space) about six tilted axes, wide platform cones (> 90
#: deg: an "or" of conditions, six angles) about one near-horizontal axis,
#: both within reach of the workspace, only a position maximum, and step
#: limits.
LIMITS = {
    'demo': {
        'leg_length': [[0.290, 0.392], [0.294, 0.388], [0.298, 0.396],
                       [0.292, 0.384], [0.296, 0.390], [0.300, 0.386]],
        'base_joint_angle': [12, 14, 11, 9, 12, 13],
        'base_joint_axes': [[-0.394, -0.11, 0.912], [-0.517, 0.277, 0.81],
                            [0.335, -0.205, 0.92], [0.069, -0.453, 0.889],
                            [-0.054, 0.492, 0.869], [0.47, 0.278, 0.838]],
        'platform_joint_angle': 32,
        'platform_joint_axes': [[0.359, 0.186, -0.915], [0.471, -0.062, -0.88],
                                [-0.628, 0.041, -0.777],
                                [-0.089, 0.512, -0.855],
                                [0.192, -0.546, -0.816],
                                [-0.185, -0.236, -0.954]],
        'position': {'min': [-0.05, -0.06, 0.26], 'max': [0.06, 0.05, 0.36]},
        'rotation': 25,
    },
    'irregular': {
        'leg_length': [0.30, 0.47],
        'base_joint_angle': 90,
        'base_joint_axes': [[0.004, -0.973, 0.23], [-0.508, -0.841, 0.188],
                            [0.848, 0.452, 0.278], [0.904, 0.408, 0.129],
                            [-0.836, 0.498, 0.229], [-0.673, 0.704, 0.227]],
        'platform_joint_angle': [100, 105, 115, 112, 120, 135],
        'platform_joint_axes': [[1.0, 0.2, 0.1]],
        'position': {'max': [0.12, 0.12, 0.45]},
        'step': {'translation': 0.02, 'rotation': 6},
    },
}


def mechanism(name):
    """Build the mechanism as a geometry file with ``LIMITS[name]`` would."""
    path = GEOMETRIES[name] or default_geometry_path()
    with open(path) as f:
        data = yaml.safe_load(f)
    data['limits'] = copy.deepcopy(LIMITS[name])
    return mechanism_from_dict(Mechanism, data)


# -- the independent judge of the limits ------------------------------------

def _rows(value, width):
    """One row (or number) for every leg, or six: shape (6, width)."""
    a = np.array(value, dtype=float).reshape(-1, width)
    return np.repeat(a, 6, axis=0) if len(a) == 1 else a


def _norm(v):
    return np.sqrt(np.sum(v * v, axis=-1))


def _angle3(a, b):
    """Angle between vectors given by components, radians (atan2).

    ``a`` and ``b``: three arrays each (x, y, z), broadcast; accurate near
    0 and 180 degrees, unlike the arc cosine of a dot product.
    """
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    return np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz),
                      a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


class LimitJudge:
    """Relative margins of every limit, from the geometry and the numbers.

    Columns: the pose limits (``codes``), then the step limits
    (``step_codes``) measured from a segment's start.
    """

    chunk = 40000

    def __init__(self, j, spec):
        self.j = j
        self.codes, scale = [], []
        self.legs = None
        if spec.get('leg_length') is not None:
            self.legs = _rows(spec['leg_length'], 2)
            self.codes += [f'leg_length_max:{i + 1}' for i in range(6)]
            scale += list(self.legs[:, 1])
            self.has_min = self.legs[:, 0] > 0.0
            self.codes += [f'leg_length_min:{i + 1}' for i in range(6)
                           if self.has_min[i]]
            scale += list(self.legs[self.has_min, 0])
        self.cones = []
        for side, default in (('base', [0.0, 0.0, 1.0]),
                              ('platform', [0.0, 0.0, -1.0])):
            angle = spec.get(f'{side}_joint_angle')
            if angle is None:
                continue
            axes = _rows(spec.get(f'{side}_joint_axes', [default]), 3)
            axes = axes / _norm(axes)[:, None]
            alpha = np.radians(_rows(angle, 1)[:, 0])
            self.cones.append((side, axes, alpha))
            self.codes += [f'{side}_joint_angle:{i + 1}' for i in range(6)]
            scale += list(alpha)
        box = spec.get('position') or {}
        self.pmin = None if box.get('min') is None else np.array(box['min'])
        self.pmax = None if box.get('max') is None else np.array(box['max'])
        width = (self.pmax - self.pmin if self.pmin is not None
                 and self.pmax is not None else np.full(3, j.L))
        for key, bound in (('max', self.pmax), ('min', self.pmin)):
            if bound is not None:
                self.codes += [f'position_{key}:{a}' for a in 'xyz']
                scale += list(width)
        self.rot = spec.get('rotation')
        if self.rot is not None:
            self.rot = math.radians(self.rot)
            self.codes.append('rotation')
            scale.append(self.rot)
        step = spec.get('step') or {}
        self.step_t = step.get('translation')
        self.step_r = step.get('rotation')
        self.step_codes, step_scale = [], []
        if self.step_t is not None:
            self.step_codes.append('step_translation')
            step_scale.append(self.step_t)
        if self.step_r is not None:
            self.step_r = math.radians(self.step_r)
            self.step_codes.append('step_rotation')
            step_scale.append(self.step_r)
        self.scale = np.array(scale)
        self.step_scale = np.array(step_scale)

    def all_codes(self, steps=True):
        """Return the codes of the columns of :meth:`margins`."""
        return self.codes + (self.step_codes if steps else [])

    def margins(self, t, x, t0=None, x0=None):
        """Return the relative margin of every limit, shape (..., K).

        ``t0, x0``: the start of the step, for the step limits.
        """
        shape = t.shape[:-1]
        t = t.reshape(-1, 3)
        x = x.reshape(-1, 3)
        if t0 is not None:
            t0 = np.broadcast_to(t0, shape + (3,)).reshape(-1, 3)
            x0 = np.broadcast_to(x0, shape + (3,)).reshape(-1, 3)
        k = len(self.codes) + (len(self.step_codes) if t0 is not None else 0)
        out = np.empty((len(t), k))
        for i in range(0, len(t), self.chunk):
            sl = slice(i, i + self.chunk)
            with np.errstate(all='ignore'):
                cols = self._pose(t[sl], x[sl])
                if t0 is not None:
                    cols += self._step(t0[sl], x0[sl], t[sl], x[sl])
            out[sl] = np.concatenate(cols, axis=1) if cols else 0.0
        out[np.isnan(out)] = -np.inf         # unevaluable: not admissible
        return out.reshape(shape + (k,))

    def _pose(self, t, x):
        j = self.j
        cols = []
        r = j.Rh @ rodrigues_matrix(x)                         # R (m, 3, 3)
        ra = r @ j.A.T                                         # R a_i (m, 3, 6)
        u = [t[:, k, None] + ra[:, k] - j.B[:, k] for k in range(3)]
        if self.legs is not None:
            d = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
            cols.append((self.legs[:, 1] - d) / self.legs[:, 1])
            low = self.legs[self.has_min, 0]
            cols.append((d[:, self.has_min] - low) / low)
        for side, axes, alpha in self.cones:
            if side == 'base':
                ang = _angle3(u, axes.T)
            else:
                m = r @ axes.T                                 # R n_p,i
                ang = _angle3([-c for c in u], [m[:, 0], m[:, 1], m[:, 2]])
            cols.append((alpha - ang) / alpha)
        if self.pmax is not None:
            cols.append((self.pmax - t) / self.scale[self._first('position_max')])
        if self.pmin is not None:
            cols.append((t - self.pmin) / self.scale[self._first('position_min')])
        if self.rot is not None:
            cols.append(((self.rot - 2.0 * np.arctan(_norm(x))) / self.rot)[
                :, None])
        return cols

    def _first(self, family):
        k = next(i for i, c in enumerate(self.codes)
                 if c.startswith(family))
        return slice(k, k + 3)

    def _step(self, t0, x0, t, x):
        cols = []
        if self.step_t is not None:
            cols.append(((self.step_t - _norm(t - t0)) / self.step_t)[:, None])
        if self.step_r is not None:
            one = np.ones((len(x), 1))
            rel = qmul(conj(np.concatenate([x0, one], axis=1)),
                       np.concatenate([x, one], axis=1))
            ang = 2.0 * np.arctan2(_norm(rel[:, :3]), np.abs(rel[:, 3]))
            cols.append(((self.step_r - ang) / self.step_r)[:, None])
        return cols

    def least(self, t, x, t0=None, x0=None):
        """Return ``(smallest margin, its column)`` over the limits."""
        m = self.margins(t, x, t0, x0)
        k = np.argmin(m, axis=-1)
        return np.take_along_axis(m, k[..., None], axis=-1)[..., 0], k

    # -- along segments -------------------------------------------------
    def _line(self, seg, s, ta, xa, tb, xb, steps):
        t = ta[seg][:, None, :] + s[..., None] * (tb - ta)[seg][:, None, :]
        x = xa[seg][:, None, :] + s[..., None] * (xb - xa)[seg][:, None, :]
        if steps:
            return self.least(t, x, ta[seg][:, None, :], xa[seg][:, None, :])
        return self.least(t, x)

    def segments(self, ta, xa, tb, xb, steps=True, n=16, depth=10, sub=8,
                 cap=60000):
        """Sample every limit along segments ``(ta, xa) -> (tb, xb)``.

        Uniform samples in ``s`` and in the rotation angle, then intervals
        are cut in ``sub`` where the smallest margin could dip below 0
        between two samples (a dip below the chord is at most ``h^2 |f''|
        / 8``; refined at 8 times that) and around each sampled minimum,
        ``depth`` times.

        Returns
        -------
        dict of ndarray (m,)
            ``min`` (smallest margin seen, ends included), ``code`` (its
            column), ``s`` (where), ``capped`` (refinement truncated).
        """
        m = len(ta)
        out = {'min': np.full(m, np.inf), 'code': np.zeros(m, int),
               's': np.full(m, np.nan), 'capped': 0}
        if m == 0:
            return out
        grid = np.linspace(0.0, 1.0, n + 1)
        phi = Judge._phi_samples(xa, xb, n)
        # where s and the rotation angle are far from proportional (near a
        # half turn), the angle-uniform samples are added
        skew = np.max(np.abs(phi - grid[1:-1]), axis=1) > 2.0 / n
        cand = []
        for seg, extra in ((np.flatnonzero(~skew), None),
                           (np.flatnonzero(skew), phi[skew])):
            if len(seg) == 0:
                continue
            s = np.broadcast_to(grid, (len(seg), n + 1))
            if extra is not None:
                s = np.sort(np.concatenate([s, extra], axis=1), axis=1)
            v, k = self._line(seg, s, ta, xa, tb, xb, steps)
            self._record(out, seg, s, v, k)
            cand.append(self._refine(out, seg, s, v))
        cand = tuple(np.concatenate(c) for c in zip(*cand))
        frac = np.arange(1, sub) / sub
        for _ in range(depth):
            seg, lo, hi, vlo, vhi = cand
            keep = out['min'][seg] >= -LIMIT_TOL     # not yet violated
            seg, lo, hi, vlo, vhi = (a[keep] for a in cand)
            if len(seg) == 0:
                break
            if len(seg) > cap:
                order = np.argsort(np.minimum(vlo, vhi))
                seg, lo, hi, vlo, vhi = (a[order[:cap]]
                                         for a in (seg, lo, hi, vlo, vhi))
                out['capped'] += 1
            s_new = lo[:, None] + (hi - lo)[:, None] * frac[None, :]
            v_new, k_new = self._line(seg, s_new, ta, xa, tb, xb, steps)
            s2 = np.concatenate([lo[:, None], s_new, hi[:, None]], axis=1)
            v2 = np.concatenate([vlo[:, None], v_new, vhi[:, None]], axis=1)
            self._record(out, seg, s_new, v_new, k_new)
            cand = self._refine(out, seg, s2, v2)
        return out

    @staticmethod
    def _record(out, seg, s, v, k):
        rows = np.arange(len(seg))
        c = np.argmin(v, axis=1)
        best = v[rows, c]
        order = np.argsort(-best)               # the smallest assigned last
        order = order[best[order] < out['min'][seg[order]]]
        np.minimum.at(out['min'], seg, best)
        out['s'][seg[order]] = s[rows[order], c[order]]
        out['code'][seg[order]] = k[rows[order], c[order]]

    @staticmethod
    def _refine(out, seg, s, v):
        """Return the intervals to cut: (seg, lo, hi, vlo, vhi)."""
        h, c = curvature(s, v)
        low = np.minimum(v[:, :-1], v[:, 1:])
        refine = (low < h * h * c) & (h > 1e-15)
        # and the two intervals about each row's smallest sample, while it
        # is within reach of a bound: the minimum itself, located
        k = np.argmin(v, axis=1)
        near = v[np.arange(len(v)), k] < 0.05
        r = np.flatnonzero(near)
        for kk in (k[r] - 1, k[r]):
            ok = (kk >= 0) & (kk < h.shape[1])
            refine[r[ok], kk[ok]] |= h[r[ok], kk[ok]] > 1e-15
        r, kk = np.nonzero(refine)
        return seg[r], s[r, kk], s[r, kk + 1], v[r, kk], v[r, kk + 1]


# -- the hostile streams ------------------------------------------------------

#: The episodes of :class:`LimitWalk` and their weights.
KINDS = [('walk', 14), ('push', 5), ('graze', 14), ('bound', 6),
         ('stroke', 5), ('jump', 3), ('step_edge', 6), ('band', 5),
         ('invalid', 3), ('sign', 3), ('half', 2), ('outside', 3),
         ('locus', 3)]


class LimitWalk(HostileStream):
    """A seeded hostile command stream for one limited geometry."""

    invalid_kinds = ('nan_p', 'nan_q', 'inf_p', 'ninf_q', 'zero_q',
                     'half_turn', 'big_p')
    sign_move = 0.01

    def __init__(self, name, j, lj, seed, target):
        super().__init__(name, j, seed)
        self.lj = lj
        self._bank()
        self.run(KINDS, target)

    # banks ---------------------------------------------------------------
    def _bank(self):
        """Poses inside, near and past the bounds; points on the bounds."""
        j, lj, rng = self.j, self.lj, self.rng
        n = 6000
        spread = rng.choice([0.1, 0.2, 0.35], size=(n, 1))
        t = j.home_t + rng.normal(size=(n, 3)) * spread * j.L
        x = random_rotation_x(rng, n, 1.0) * spread / 0.35
        m, _ = lj.least(t, x)
        self.inner = (t[m > 0.03], x[m > 0.03])
        self.outer = (t[m < -0.02], x[m < -0.02])
        assert len(self.inner[0]) > 100 and len(self.outer[0]) > 100
        # points on the bounds: bisect between inner and outer poses
        k = 1500
        a = rng.integers(len(self.inner[0]), size=k)
        b = rng.integers(len(self.outer[0]), size=k)
        ta, xa = self.inner[0][a], self.inner[1][a]
        tb, xb = self.outer[0][b], self.outer[1][b]
        lo, hi = np.zeros(k), np.ones(k)
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            mm, _ = lj.least(ta + mid[:, None] * (tb - ta),
                             xa + mid[:, None] * (xb - xa))
            inside = mm > 0.0
            lo = np.where(inside, mid, lo)
            hi = np.where(inside, hi, mid)
        self.edge = (ta, xa, tb, xb, lo, hi)
        t_on = ta + lo[:, None] * (tb - ta)
        x_on = xa + lo[:, None] * (xb - xa)
        _, code = lj.least(t_on, x_on)
        self.on = (t_on, x_on, code)
        # the gradient of the active margin at each point (central
        # differences over t / L and x), for tangent segments
        h = 1e-6
        g = np.zeros((k, 6))
        rows = np.arange(k)
        for c in range(6):
            dt = np.zeros(3)
            dx = np.zeros(3)
            if c < 3:
                dt[c] = h * j.L
            else:
                dx[c - 3] = h
            up = lj.margins(t_on + dt, x_on + dx)[rows, code]
            down = lj.margins(t_on - dt, x_on - dx)[rows, code]
            g[:, c] = (up - down) / (2.0 * h)
        ok = np.all(np.isfinite(g), axis=1) & (_norm(g) > 1e-3)
        self.grad = g
        self.on_ok = np.flatnonzero(ok)
        # locus points inside the limits, on lines through inner poses
        self._locus()

    def _locus(self):
        j, lj, rng = self.j, self.lj, self.rng
        n = 800
        i = rng.integers(len(self.inner[0]), size=n)
        t0, x0 = self.inner[0][i], self.inner[1][i]
        dt = rng.normal(scale=0.3 * j.L, size=(n, 3))
        dx = rng.normal(scale=0.4, size=(n, 3))
        s = np.linspace(0.0, 1.0, 33)
        t = t0[:, None] + s[None, :, None] * dt[:, None]
        x = x0[:, None] + s[None, :, None] * dx[:, None]
        v = j.det_n(t, x)
        mm, _ = lj.least(t, x)
        sg = np.sign(v)
        change = (sg[:, :-1] * sg[:, 1:] < 0) & (mm[:, :-1] > 0.0) & (
            mm[:, 1:] > 0.0)
        r, k = np.nonzero(change)
        self.locus = []
        seen = set()
        for li, kk in zip(r, k):
            if li in seen:
                continue
            seen.add(li)
            # the admissible stretch about the change
            lo = kk
            while lo > 0 and mm[li, lo - 1] > 0.0:
                lo -= 1
            hi = kk + 1
            while hi < len(s) - 1 and mm[li, hi + 1] > 0.0:
                hi += 1
            self.locus.append((t0[li], dt[li], x0[li], dx[li], s[lo],
                               0.5 * (s[kk] + s[kk + 1]), s[hi]))

    # commands and settings ------------------------------------------------
    def _episode_config(self):
        rng, j = self.rng, self.j
        metric = ('det_normalized', 'det_raw', 'distance')[
            rng.choice(3, p=[0.7, 0.15, 0.15])]
        scale = j.scale[metric] * (1.0 if metric == 'det_normalized'
                                   else 0.5)
        band = float(rng.choice([0.0, 1e-4, 0.02, 0.05])) * scale
        self.setting(metric=metric, reject_band=band,
                     warn_band=band * float(rng.choice([1.0, 2.0, 12.5])),
                     leave_factor=float(rng.choice([1.0, 1.2])),
                     mode='filter' if rng.random() < 0.95 else 'flag_only',
                     on_reject=str(rng.choice(['drop', 'hold', 'clamp'],
                                              p=[0.25, 0.2, 0.55])),
                     check_segment=bool(rng.random() < 0.93),
                     allow_escape=bool(rng.random() < 0.85))

    def pick(self, bank):
        i = self.rng.integers(len(bank[0]))
        return bank[0][i], bank[1][i]

    def safe(self):
        return self.pick(self.inner)

    # episodes ---------------------------------------------------------------
    def ep_walk(self):
        """Small steps from an inner pose, stopped a few past a bound."""
        rng, j, lj = self.rng, self.j, self.lj
        t, x = self.pick(self.inner)
        self.teleport(t, x)
        self.strict()
        size = 10.0 ** rng.uniform(-3.3, -1.7)
        drift = rng.normal(size=6) * size * 0.7
        n = int(rng.integers(20, 60))
        steps = rng.normal(scale=size, size=(n, 6)) + drift
        path = np.cumsum(steps, axis=0)
        tt = t + path[:, :3] * j.L
        xx = x + path[:, 3:]
        mm, _ = lj.least(tt, xx)
        out = np.flatnonzero(mm < 0.0)
        stop = n if len(out) == 0 else min(n, out[0] + int(rng.integers(1, 5)))
        for k in range(stop):
            self.cmd(tt[k], xx[k], 'walk')

    def ep_push(self):
        """Command a pose past a bound again and again: clamp slides."""
        rng = self.rng
        ta, xa, tb, xb, lo, _ = self.edge
        k = rng.integers(len(lo))
        s0 = lo[k] * rng.uniform(0.3, 0.95)
        s1 = lo[k] + rng.uniform(0.05, 1.0) * (1.0 - lo[k])
        self.teleport(ta[k] + s0 * (tb[k] - ta[k]), xa[k] + s0 * (xb[k] - xa[k]))
        self.strict()
        if rng.random() < 0.7:
            self.setting(on_reject='clamp')
        target = ta[k] + s1 * (tb[k] - ta[k]), xa[k] + s1 * (xb[k] - xa[k])
        for _ in range(int(rng.integers(3, 9))):
            self.cmd(*target, tag='push', mangle=False)

    def _tangent(self, k, eps, half):
        """Return a segment tangent to a bound at point ``k``, shifted by eps."""
        j, rng = self.j, self.rng
        t_on, x_on, _ = self.on
        g = self.grad[k]
        scale = np.r_[np.full(3, j.L), np.ones(3)]
        gn = g / np.linalg.norm(g)
        d = rng.normal(size=6)
        if rng.random() < 0.4:
            d[3:] = 0.0                         # a pure translation
        d -= (d @ gn) * gn
        d *= half / np.linalg.norm(d)
        c = np.r_[t_on[k] / j.L, x_on[k]] + eps * gn / np.linalg.norm(g)
        off = float(rng.uniform(-0.4, 0.4))
        a, b = c - (1.0 + off) * d, c + (1.0 - off) * d
        return a * scale, b * scale

    def ep_graze(self):
        """Segments tangent to a bound, inside or outside by eps."""
        rng = self.rng
        k = self.on_ok[rng.integers(len(self.on_ok))]
        eps = float(rng.choice([0.0, 1e-13, 1e-10, 1e-7, 1e-5, 1e-3]))
        eps *= float(rng.choice([-1.0, 1.0]))
        half = float(rng.choice([0.01, 0.03, 0.1]))
        if self.lj.step_codes:
            half = min(half, 0.04)
        a, b = self._tangent(k, eps, half)
        self.teleport(a[:3], a[3:])
        self.strict()
        self.cmd(b[:3], b[3:], tag=f'graze {self.lj.all_codes()[self.on[2][k]]}'
                 f' eps={eps:g}')
        if rng.random() < 0.3:
            self.cmd(a[:3], a[3:], tag='graze_back')

    def ep_stroke(self):
        """Leave and re-enter a stroke between two admissible ends."""
        rng, lj = self.rng, self.lj
        legs = [i for i in self.on_ok
                if lj.all_codes()[self.on[2][i]].startswith('leg_length')]
        if not legs:
            return self.ep_graze()
        k = legs[rng.integers(len(legs))]
        eps = -float(rng.choice([1e-9, 1e-6, 1e-4, 1e-3, 1e-2]))
        a, b = self._tangent(k, eps, float(rng.choice([0.02, 0.05, 0.1])))
        self.teleport(a[:3], a[3:])
        self.strict()
        self.setting(on_reject=str(rng.choice(['drop', 'clamp'])))
        self.cmd(b[:3], b[3:], tag=f'stroke {lj.all_codes()[self.on[2][k]]} '
                 f'eps={eps:g}')

    def ep_bound(self):
        """Poses exactly on a bound (the last float in or the first out)."""
        rng = self.rng
        ta, xa, tb, xb, lo, hi = self.edge
        for _ in range(int(rng.integers(1, 4))):
            k = rng.integers(len(lo))
            s0 = lo[k] * rng.uniform(0.5, 0.99)
            self.teleport(ta[k] + s0 * (tb[k] - ta[k]),
                          xa[k] + s0 * (xb[k] - xa[k]))
            self.strict()
            s = lo[k] if rng.random() < 0.5 else hi[k]
            self.cmd(ta[k] + s * (tb[k] - ta[k]), xa[k] + s * (xb[k] - xa[k]),
                     tag='on_bound', mangle=rng.random() < 0.3)

    def ep_jump(self):
        rng, j = self.rng, self.j
        for _ in range(int(rng.integers(2, 6))):
            t = j.home_t + rng.normal(scale=0.5 * j.L, size=3)
            x = random_rotation_x(rng, 1, 2.0)[0]
            self.cmd(t, x, 'jump')

    def ep_step_edge(self):
        """Step just above and just below the step limits."""
        rng, lj = self.rng, self.lj
        t, x = self.pick(self.inner)
        self.teleport(t, x)
        self.strict()
        if not lj.step_codes:
            return self.ep_walk()
        delta = float(rng.choice([-1.0, 1.0])) * 10.0 ** rng.uniform(-13, -2)
        kind = rng.choice(['translation', 'rotation', 'both'])
        t1, x1 = t.copy(), x.copy()
        if kind in ('translation', 'both') and lj.step_t is not None:
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            f = 1.0 if kind == 'translation' else rng.uniform(0.3, 0.9)
            t1 = t + d * lj.step_t * f * (1.0 + delta)
        if kind in ('rotation', 'both') and lj.step_r is not None:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            f = 1.0 if kind == 'rotation' else rng.uniform(0.3, 0.9)
            half = 0.5 * lj.step_r * f * (1.0 + delta)
            q0 = np.r_[x, 1.0] / np.linalg.norm(np.r_[x, 1.0])
            q1 = qmul(q0, np.r_[axis * math.sin(half), math.cos(half)])
            x1 = q1[:3] / q1[3]
        self.cmd(t1, x1, tag=f'step_edge {kind} {delta:+.1e}')

    def ep_band(self):
        """Put a reject band inside the admissible set: clamps on the band."""
        rng, j = self.rng, self.j
        t, x = self.pick(self.inner)
        home = float(j.metric('det_normalized', t[None], x[None])[0])
        self.setting(metric='det_normalized',
                     reject_band=home * rng.uniform(0.6, 0.98),
                     warn_band=home * 0.99, on_reject='clamp',
                     allow_escape=bool(rng.random() < 0.5))
        self.teleport(t, x)
        self.strict()
        t2, x2 = self.pick(self.inner)
        for s in np.linspace(0.0, 1.0, int(rng.integers(2, 6)))[1:]:
            self.cmd(t + s * (t2 - t), x + s * (x2 - x), tag='band')

    def ep_half(self):
        """Commands near a half turn from home (valid: w >= 1e-5)."""
        rng, j = self.rng, self.j
        t, x = self.pick(self.inner)
        self.teleport(t, x)
        self.strict()
        for _ in range(int(rng.integers(1, 4))):
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            w = 10.0 ** rng.uniform(-5.0, -1.0)
            rel = np.r_[axis * math.sqrt(1.0 - w * w), w]
            q = qmul(j.qh, rel) * float(rng.choice([1.0, -1.0, 7.0]))
            self.cmd(t, q=q, tag=f'half_turn w={w:.1e}')

    def ep_outside(self):
        """flag_only takes the platform outside; back in filter mode."""
        rng = self.rng
        self.setting(mode='flag_only')
        for _ in range(int(rng.integers(1, 4))):
            self.cmd(*self.pick(self.outer), tag='flag_only outside')
        self.setting(mode='filter', check_segment=True)
        for _ in range(int(rng.integers(1, 4))):
            self.cmd(*self.pick(self.inner), tag='after_outside')

    def ep_locus(self):
        """Across det J = 0 inside the limits (where there is a locus)."""
        rng = self.rng
        if not self.locus:
            return self.ep_graze()
        t0, dt, x0, dx, lo, root, hi = self.locus[
            rng.integers(len(self.locus))]
        sa = root - rng.uniform(0.05, 0.95) * (root - lo)
        sb = root + rng.uniform(0.05, 0.95) * (hi - root)
        if rng.random() < 0.5:
            sa, sb = sb, sa
        if rng.random() < 0.5:
            self.setting(reject_band=0.0, warn_band=0.0)
        self.teleport(t0 + sa * dt, x0 + sa * dx)
        self.strict()
        self.cmd(t0 + sb * dt, x0 + sb * dx, tag='locus')


# -- driving the guard --------------------------------------------------------

class Record:
    """One command: the verdict and what went out."""

    __slots__ = ('i', 'prev', 'cfg', 'verdict', 'metric', 'forwarded',
                 'held', 'clamped', 'fraction', 'codes', 'reason',
                 'unclamped', 'out')

    def __init__(self, i, prev, cfg, v):
        self.i, self.prev, self.cfg = i, prev, cfg
        self.verdict, self.metric = v.verdict, v.metric
        self.forwarded, self.held, self.clamped = v.forwarded, v.held, \
            v.clamped
        self.fraction, self.codes, self.reason = v.executable_fraction, \
            v.codes, v.reason
        self.unclamped = None
        self.out = -1                 # index of the forwarded pose, if new


def drive(mech, walk):
    """Run the walk through a Guard; return records and forwarded poses."""
    guard = Guard(mech, GuardConfig())
    checker = Guard(mech, GuardConfig())
    sent = []                          # forwarded poses, not held
    recs, raised = [], []
    prev = -1
    for ev in walk.events:
        if ev[0] == 'cfg':
            guard.config = guard.config.updated(**ev[1])
            continue
        i = ev[1]
        cfg = guard.config
        state = guard.last, guard.last_pose, guard.flagged
        try:
            v = guard.step(walk.p[i], walk.q[i])
        except Exception as exc:  # noqa: BLE001 - a violation, reported
            raised.append((i, prev, cfg, f'{type(exc).__name__}: {exc}'))
            continue
        rec = Record(i, prev, cfg, v)
        if v.verdict == 'clamp' and v.forwarded is not None:
            # the unclamped check: a fresh guard in the same state
            checker.config = cfg.updated(on_reject='drop')
            checker.last, checker.last_pose, checker.flagged = state
            try:
                rec.unclamped = checker.assess(*v.forwarded).verdict
            except Exception as exc:  # noqa: BLE001 - reported
                rec.unclamped = f'raised {type(exc).__name__}'
            checker = Guard(mech, GuardConfig())        # a fresh cache
        if v.forwarded is not None and not v.held:
            rec.out = len(sent)
            sent.append(v.forwarded)
            prev = rec.out
        recs.append(rec)
    return recs, raised, sent


def _pose_arrays(poses):
    """Return (n, 3), (n, 4) float arrays of poses (NaN where malformed)."""
    p = np.full((len(poses), 3), np.nan)
    q = np.full((len(poses), 4), np.nan)
    for k, pose in enumerate(poses):
        try:
            a = np.array(pose[0], dtype=float)
            b = np.array(pose[1], dtype=float)
        except (TypeError, ValueError, IndexError):
            continue
        if a.shape == (3,) and b.shape == (4,):
            p[k], q[k] = a, b
    return p, q


def judge_walk(name, mech, walk):
    """Drive a walk and return (Violations, statistics)."""
    start = time.perf_counter()
    recs, raised, sent = drive(mech, walk)
    middle = time.perf_counter()
    out, stats = judge_records(name, walk, recs, raised, sent)
    stats['seconds guard'] = round(middle - start, 2)
    stats['seconds judge'] = round(time.perf_counter() - middle, 2)
    return out, stats


def judge_records(name, walk, recs, raised, sent):
    """Judge what :func:`drive` recorded; return (Violations, statistics)."""
    j, lj = walk.j, walk.lj
    P = np.array(walk.p, dtype=float)
    Q = np.array(walk.q, dtype=float)
    FP, FQ = _pose_arrays(sent)
    fvalid, FX, _ = validity(j, FP, FQ) if sent else (
        np.zeros(0, bool), np.zeros((0, 3)), None)
    cvalid, CX, _ = validity(j, P, Q)
    out = Violations(f'{name} ({len(walk.p)} commands)')
    stats = Counter()
    codes = lj.all_codes()

    def where(rec, extra=''):
        cfg = fmt_config(rec.cfg)
        pv = 'none' if rec.prev < 0 else fmt_pose(*sent[rec.prev])
        fw = '' if rec.forwarded is None else (
            f'; forwarded={fmt_pose(*rec.forwarded)}')
        return (f'[{walk.tags[rec.i]}] {cfg}; prev={pv}; '
                f'cmd={fmt_pose(walk.p[rec.i], walk.q[rec.i])}; '
                f'verdict={rec.verdict} codes={",".join(rec.codes)} '
                f's={rec.fraction!r}{fw}{extra}')

    def add(kind, rec, extra=''):
        out.add(kind, where(rec, extra), walk.tags[rec.i])

    for i, prev, cfg, msg in raised:
        out.add('step_raised', f'[{walk.tags[i]}] {cfg}; cmd='
                f'{fmt_pose(walk.p[i], walk.q[i])}; {msg}', walk.tags[i])
    stats['commands'] = len(walk.p)
    if len(recs) + len(raised) != sum(1 for e in walk.events if e[0] == 'cmd'):
        out.add('verdict_count', f'{len(recs)} verdicts and {len(raised)} '
                f'exceptions for {len(walk.p)} commands')
    judged, ends, clamps, rejections = [], [], [], []
    for rec in recs:
        stats['verdict ' + rec.verdict] += 1
        cfg = rec.cfg
        filt = cfg.mode == 'filter'
        if rec.verdict not in VERDICTS:
            add('unknown_verdict', rec)
        if rec.forwarded is not None:
            f = rec.forwarded
            try:
                finite = len(f[0]) == 3 and len(f[1]) == 4 and all(
                    math.isfinite(float(c)) for c in (*f[0], *f[1]))
            except (TypeError, ValueError):
                finite = False
            if not finite:
                add('non_finite_forwarded', rec)
                continue
        if walk.expect_invalid[rec.i] and rec.verdict != 'reject_invalid':
            add('invalid_not_rejected', rec)
        if rec.held:
            stats['held'] += 1
            if rec.prev < 0 or rec.forwarded is None or not same_pose(
                    rec.forwarded, sent[rec.prev]):
                add('held_pose_wrong', rec)
            if filt and cfg.on_reject == 'drop':
                add('held_with_drop', rec)
            if rec.verdict in ACCEPTED + ('clamp',):
                add('held_but_accepted', rec)
        if rec.verdict == 'clamp':
            stats['clamps'] += 1
            families = {c.split(':')[0] for c in rec.codes}
            stats['clamps of ' + ('limits' if families <= set(LIMIT_FAMILIES)
                                  else '+'.join(sorted(families)))] += 1
            clamps.append(rec)
            if not (filt and cfg.on_reject == 'clamp'):
                add('clamp_not_asked_for', rec)
            if rec.held or not rec.clamped or rec.forwarded is None:
                add('clamp_not_forwarded', rec)
            if rec.fraction is None or not 0.0 < rec.fraction < 1.0:
                add('clamp_fraction_out_of_range', rec)
            if rec.unclamped not in ACCEPTED:
                add('clamp_rejected_by_unclamped_check', rec,
                    f'; unclamped verdict {rec.unclamped}')
        rejected = rec.verdict not in ACCEPTED
        if filt and rejected and rec.verdict != 'clamp':
            if rec.forwarded is not None and not rec.held:
                add('rejected_forwarded', rec)
            if cfg.on_reject == 'drop' and rec.forwarded is not None:
                add('dropped_but_forwarded', rec)
            if cfg.on_reject in ('hold', 'clamp') and rec.prev >= 0 and \
                    not rec.held:
                add('not_held', rec)
            if cfg.on_reject == 'clamp' and rec.prev >= 0 and (
                    rec.fraction != 0.0):
                add('clamp_hold_fraction_not_zero', rec)
            if cfg.on_reject == 'clamp' and rec.held:
                stats['clamp holds'] += 1
        if not rejected and rec.out < 0:
            add('accepted_not_forwarded', rec)
        if rec.verdict == 'reject_limits' or (rec.verdict == 'clamp' and all(
                c.split(':')[0] in LIMIT_FAMILIES for c in rec.codes)):
            if cvalid[rec.i]:
                rejections.append(rec)
        if rec.out < 0 or not filt:
            continue
        if not fvalid[rec.out]:
            add('invalid_forwarded', rec)
            continue
        ends.append(rec)
        if cfg.check_segment and rec.prev >= 0:
            judged.append(rec)
    stats['judged steps'] = len(judged)
    stats['judged end poses'] = len(ends)

    # (1) the band at the end pose, the metric computed here
    if ends:
        a = np.array([r.out for r in ends])
        pv = np.array([r.prev for r in ends])
        for metric in ('det_normalized', 'det_raw', 'distance'):
            sel = [k for k, r in enumerate(ends) if r.cfg.metric == metric]
            if not sel:
                continue
            sel = np.array(sel)
            mine = j.metric(metric, FP[a[sel]], FX[a[sel]])
            has = pv[sel] >= 0
            before = np.full(len(sel), np.nan)
            if has.any():
                before[has] = j.metric(metric, FP[pv[sel][has]],
                                       FX[pv[sel][has]])
            for k, m, b in zip(sel, mine, before):
                rec = ends[k]
                tol = BAND_REL * rec.cfg.reject_band + BAND_ABS * j.scale[
                    metric]
                escape = rec.verdict in ('escape', 'clamp') and \
                    rec.cfg.allow_escape and b == b and m > b - tol
                if not m > rec.cfg.reject_band - tol and not escape:
                    add('inside_band_forwarded', rec,
                        f'; independent metric {m!r}, previous {b!r}')
        # (2) the limits at the end pose, and the step from the previous
        a_has = pv >= 0
        steps = bool(lj.step_codes)
        m_end = np.full(len(ends), np.inf)
        k_end = np.zeros(len(ends), int)
        if steps and a_has.any():
            v, k = lj.least(FP[a[a_has]], FX[a[a_has]], FP[pv[a_has]],
                            FX[pv[a_has]])
            m_end[a_has], k_end[a_has] = v, k
        if (~a_has).any() or not steps:
            sel = ~a_has if steps else np.ones(len(ends), bool)
            v, k = lj.least(FP[a[sel]], FX[a[sel]])
            m_end[sel], k_end[sel] = v, k
        for k in np.flatnonzero(m_end < -LIMIT_TOL):
            add('limit_violated_at_forwarded_pose', ends[k],
                f'; {codes[k_end[k]]} margin {m_end[k]:.3g}')

    # (1, 2) along every judged segment: det J and the limits
    if judged:
        a = np.array([r.prev for r in judged])
        b = np.array([r.out for r in judged])
        res = j.judge(FP[a], FX[a], FP[b], FX[b], n=32)
        stats['det refinement capped'] += res['capped']
        lim = lj.segments(FP[a], FX[a], FP[b], FX[b])
        stats['limit refinement capped'] += lim['capped']
        stats['judged segments within 1e-6 of a bound'] = int(np.sum(
            lim['min'] < 1e-6))
        for k, rec in enumerate(judged):
            if res['cross'][k]:
                add('crossing_forwarded', rec,
                    f'; det J changes sign near s={res["s_cross"][k]:.6g}')
            elif res['touch'][k]:
                add('touch_forwarded', rec,
                    f'; |det_n| = {res["min_inner"][k]:.3g} at '
                    f's={res["s_min"][k]:.6g}')
            if lim['min'][k] < -LIMIT_TOL:
                add('limit_crossed_along_forwarded_step', rec,
                    f'; {codes[lim["code"][k]]} margin '
                    f'{lim["min"][k]:.3g} at s={lim["s"][k]:.9g}')

    # (3) a clamp forwards the pose at s of the commanded step
    clamps = [r for r in clamps if r.prev >= 0 and r.out >= 0
              and cvalid[r.i] and fvalid[r.out] and r.fraction is not None]
    if clamps:
        a = np.array([r.prev for r in clamps])
        b = np.array([r.out for r in clamps])
        c = np.array([r.i for r in clamps])
        s = np.array([r.fraction for r in clamps])[:, None]
        t_want = FP[a] * (1.0 - s) + P[c] * s
        x_want = FX[a] * (1.0 - s) + CX[c] * s
        err_t = _norm(FP[b] - t_want) / (j.L + _norm(P[c] - FP[a]))
        err_x = _norm(FX[b] - x_want) / (1.0 + _norm(CX[c]) + _norm(FX[a]))
        for k in np.flatnonzero((err_t > ON_STEP_TOL) | (err_x > ON_STEP_TOL)
                                | ~np.isfinite(err_t + err_x)):
            add('clamp_off_the_step', clamps[k],
                f'; off by {err_t[k]:.3g} (t), {err_x[k]:.3g} (x)')
        stats['clamp s min'] = float(f'{np.min(s):.3g}')
        stats['clamp s median'] = float(f'{np.median(s):.3g}')
        # the guard makes this quaternion: a unit one (readers apply the
        # unit-quaternion formula to it)
        unit = np.abs(_norm(FQ[b]) - 1.0)
        for k in np.flatnonzero(~(unit < 1e-14)):
            add('clamp_quaternion_not_unit', clamps[k],
                f'; |q| - 1 = {unit[k]:.3g}')

    # (5) no gross false rejections of the limits
    stats['reject_limits checked'] = len(rejections)
    if rejections:
        c = np.array([r.i for r in rejections])
        pv = np.array([r.prev for r in rejections])
        has = pv >= 0
        low = np.full(len(rejections), np.inf)
        if lj.step_codes and has.any():
            low[has] = lj.least(P[c[has]], CX[c[has]], FP[pv[has]],
                                FX[pv[has]])[0]
        sel = ~has if lj.step_codes else np.ones(len(rejections), bool)
        if sel.any():
            low[sel] = lj.least(P[c[sel]], CX[c[sel]])[0]
        seg = np.array([r.cfg.check_segment for r in rejections]) & has
        cand = np.flatnonzero(seg & (low >= FALSE_REJECTION_FLOOR))
        if len(cand):
            lim = lj.segments(FP[pv[cand]], FX[pv[cand]], P[c[cand]],
                              CX[c[cand]], n=256, depth=2)
            low[cand] = np.minimum(low[cand], lim['min'])
        for k in np.flatnonzero(low >= FALSE_REJECTION_FLOOR):
            add('false_rejection', rejections[k],
                f'; every relative margin >= {low[k]:.3g} all along; '
                f'reason: {rejections[k].reason}')
    return out, stats


# -- the property tests -----------------------------------------------------

SEEDS = {'demo': 20250109, 'irregular': 4242}
STREAMS = [(name, part) for name in LIMITS for part in range(2)]


@functools.lru_cache(maxsize=None)
def setup(name):
    """Return the limited mechanism, its det J judge and its limit judge."""
    mech = mechanism(name)
    j = Judge(mech)
    return mech, j, LimitJudge(j, LIMITS[name])


@pytest.mark.parametrize('name,part', STREAMS)
def test_limited_walks_never_forward_an_inadmissible_step(name, part):
    """Drive hostile commands (COMMANDS) with limits; judge every step."""
    mech, j, lj = setup(name)
    offset = int(os.environ.get('FPM_GUARD_SEED', '0'))
    seed = SEEDS[name] + part + 1000 * offset
    walk = LimitWalk(name, j, lj, seed, COMMANDS)
    violations, stats = judge_walk(name, mech, walk)
    summary = ', '.join(f'{k}={v}' for k, v in sorted(stats.items()))
    print(f'\n{name}/{part}: {summary}')
    assert stats['judged steps'] > 0.6 * COMMANDS, summary
    for verdict in ('pass', 'reject_limits', 'clamp', 'reject_invalid'):
        assert stats['verdict ' + verdict] > COMMANDS / 500, summary
    assert stats['clamp holds'] > COMMANDS / 1000, summary
    assert stats['judged segments within 1e-6 of a bound'] > COMMANDS / 200, \
        summary
    assert not violations, violations.report() + '\nstats: ' + summary


@pytest.mark.parametrize('name', list(LIMITS))
def test_clamped_pose_is_a_unit_quaternion(name):
    """A clamped pose goes out as a unit quaternion (the guard makes it).

    A command's own quaternion goes out as given, but a clamped pose is
    the guard's.  Pushed into the stroke five times, each clamped pose,
    read with the unit-quaternion formula, must have its legs within
    their strokes (with ``|q| = sqrt(1 + x.x)`` they were 0.09 mm and
    0.27 mm past them).
    """
    mech, j, lj = setup(name)
    guard = Guard(mech, GuardConfig(on_reject='clamp'))
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    axis *= {'demo': 1.0, 'irregular': -1.0}[name]
    turn = {'demo': 8.0, 'irregular': 20.0}[name]      # degrees from home
    x = axis * math.tan(math.radians(turn) / 2)
    t = j.home_t + [0.002, -0.003, 0.0]
    assert lj.least(t[None], x[None])[0][0] > 0.0
    q = [float(c) for c in j.quaternion(x)]
    assert guard.step([float(c) for c in t], q).accepted
    for _ in range(5):
        v = guard.step([float(c) for c in t + [0.0, 0.0, 0.1]], q)
        assert v.verdict == 'clamp', (v.verdict, v.reason)
        p, qc = (np.array(a, dtype=float) for a in v.forwarded)
        assert abs(np.linalg.norm(qc) - 1.0) < 1e-14, (
            f'clamped pose sent with |q| = {np.linalg.norm(qc)!r}')
        legs = _norm(p + j.A @ quaternion_matrix(qc).T - j.B)
        assert np.all(legs <= lj.legs[:, 1]), legs - lj.legs[:, 1]


# -- the judge itself -----------------------------------------------------------

def test_limit_judge_by_hand_and_against_the_core():
    """Margins at home by hand; agrees with Limits.violations off bounds."""
    mech, j, lj = setup('demo')
    m = dict(zip(lj.codes, lj.margins(j.home_t[None], np.zeros((1, 3)))[0]))
    d = float(np.linalg.norm(j.home_t + j.A[3] - j.B[3]))   # at home
    assert m['leg_length_max:4'] == pytest.approx((0.384 - d) / 0.384,
                                                  abs=1e-12)
    d6 = float(np.linalg.norm(j.home_t + j.A[5] - j.B[5]))
    assert m['leg_length_min:6'] == pytest.approx((d6 - 0.300) / 0.300,
                                                  abs=1e-12)
    u = j.home_t + j.A[3] - j.B[3]
    n = np.array(LIMITS['demo']['base_joint_axes'][3])
    angle = math.degrees(math.acos(u @ n / np.linalg.norm(u)
                                   / np.linalg.norm(n)))
    assert m['base_joint_angle:4'] == pytest.approx((9.0 - angle) / 9.0,
                                                    abs=1e-9)
    assert m['position_min:z'] == pytest.approx(0.04 / 0.10, abs=1e-12)
    assert m['rotation'] == 1.0
    for name in LIMITS:
        mech, j, lj = setup(name)
        rng = np.random.default_rng(11)
        t = j.home_t + rng.normal(scale=0.15 * j.L, size=(150, 3))
        x = random_rotation_x(rng, 150, 0.3)
        t0 = t + rng.normal(scale=0.006, size=(150, 3))
        x0 = x + rng.normal(scale=0.02, size=(150, 3))
        low, _ = lj.least(t, x, t0, x0)
        assert np.sum(low > 0.0) > 15 and np.sum(low < 0.0) > 15
        for k in np.flatnonzero(np.abs(low) > 1e-9):
            found = mech.limits.violations(t[k], x[k], previous=(t0[k], x0[k]))
            assert bool(found) == (low[k] < 0.0), (name, k, low[k], found)


@pytest.mark.parametrize('eps', [1e-3, 1e-6, 1e-9])
def test_limit_judge_finds_a_stroke_excursion(eps):
    """A translation past leg 1's shortest length between admissible ends.

    The chord of the sphere ``|u_1| = l_min`` (forbidden inside) at depth
    ``eps`` relative: the judge finds it; shifted out by ``eps`` it finds
    nothing.
    """
    _, j, _ = setup('demo')
    low = LIMITS['demo']['leg_length'][0][0]
    lj = LimitJudge(j, {'leg_length': [[low, 1.0]] + [[0.0, 1.0]] * 5})
    centre = j.B[0] - j.A[0]          # P_1 = t + a_1 at x = 0: |t - c| = d
    v = j.home_t - centre
    v /= np.linalg.norm(v)
    w = np.cross(v, [0.0, 0.0, 1.0])
    w /= np.linalg.norm(w)
    half = 0.03
    for sign in (1.0, -1.0):
        r = low * (1.0 - sign * eps)  # chord at this distance from B_1
        mid = centre + v * r
        ta = (mid - half * w)[None]
        tb = (mid + half * w)[None]
        x = np.zeros((1, 3))
        ends = lj.margins(np.r_[ta, tb], np.r_[x, x])[:, lj.codes.index(
            'leg_length_min:1')]
        assert np.all(ends > 0.0)
        res = lj.segments(ta, x, tb, x, steps=False)
        col = lj.codes[res['code'][0]]
        if sign > 0:
            assert res['min'][0] < -0.5 * eps and col == 'leg_length_min:1'
            assert abs(res['s'][0] - 0.5) < 1e-3
        else:
            assert res['min'][0] > 0.0


def _short_walk(name, mech, seed=3, n=300):
    _, j, lj = setup(name)
    return judge_walk(name, mech, LimitWalk(name, j, lj, seed, n))


def test_judge_catches_a_guard_that_ignores_the_limits():
    """The same geometry without limits: the judge reports what it sends."""
    path = GEOMETRIES['demo'] or default_geometry_path()
    with open(path) as f:
        loose = mechanism_from_dict(Mechanism, yaml.safe_load(f))
    violations, stats = _short_walk('demo', loose)
    assert violations.count['limit_violated_at_forwarded_pose'] > 10, stats
    assert violations.count['limit_crossed_along_forwarded_step'] > 0, (
        violations.report())


def test_judge_catches_false_rejections():
    """A guard with strokes 10 mm shorter: rejections the judge calls false."""
    path = GEOMETRIES['demo'] or default_geometry_path()
    with open(path) as f:
        data = yaml.safe_load(f)
    data['limits'] = copy.deepcopy(LIMITS['demo'])
    data['limits']['leg_length'] = [[a, b - 0.01] for a, b in
                                    LIMITS['demo']['leg_length']]
    violations, stats = _short_walk('demo', mechanism_from_dict(
        Mechanism, data))
    assert violations.count['false_rejection'] > 5, violations.report()
