"""Soundness of the guard: no forwarded step crosses or touches det J = 0.

The guarantee under test (``mode: filter`` with ``check_segment: true``):
for every step whose forwarded pose is the command itself (not a held
pose) and that has a previous forwarded pose,

1. the new pose is outside the reject band (``metric > reject_band``), or
   the verdict is ``escape`` and its metric is larger than the previous
   forwarded pose's metric;
2. the straight segment from the previous forwarded pose to the new one,
   linear in the position ``t`` and in the Rodrigues parameters ``x``
   measured from home, neither crosses nor touches ``det J = 0``: ``det J``
   keeps one strict sign along it;
3. no forwarded pose is ever non-finite (or otherwise unevaluable) in
   filter mode, and ``step()`` never raises;
4. no false crossings: a ``reject_crossing`` whose segment keeps ``|det
   J_n| > 1e-3`` with one sign all along is a failure.

(1) is checked on every forwarded command in filter mode (the first pose
has no previous pose, so it cannot be an escape), (2) where the guarantee
applies.  The judge (:class:`soundness_common.Judge`, shared with
``test_soundness_limits.py``) is independent of the core: ``det J`` is
built from its definition (Rodrigues rotation, legs, moments, ``np.linalg.det``)
and sampled densely along every judged segment, with adaptive refinement
where ``|det J_n|`` gets small compared with its local curvature, so that
narrow double crossings and grazing touches are found.  Only the geometry
(``base_points``, ``platform_points``, ``home_orientation``,
``characteristic_length``, ``home_position``) is read from the mechanism.

Round-off: ``det J_n`` is computed there to ~5e-15 (measured at bisected
locus points), so a crossing is counted only where the samples show both
signs beyond ``NOISE`` = 1e-13 (then ``det J`` vanishes in between, by
continuity); a touch where an inner ``|det J_n|`` falls below ``TOUCH`` =
1e-12 and below 1e-3 of both ends; a false crossing only where a second
judge with 64 times the samples agrees that ``|det J_n|`` stays above
1e-3.  The band is compared with a slack of 1e-8 relative.

The "previous forwarded pose" is tracked here: the last forwarded command
(not held) that is finite and evaluable (and, in ``flag_only`` mode, not
``reject_invalid``).

The walks are hostile seeded streams (big jumps, single and double
crossings between safe ends, grazing segments, near-locus starts, band
edges, near half turns, ``q`` and ``-q``, non-unit quaternions, invalid
commands, settings changed mid-stream); 10,000 commands for each of
three geometries (30,000 with ``FPM_GUARD_SOAK=1``).  Failures are
reported with counts and reproducers.  The judge of the walks is itself
driven against guards with planted defects (:class:`MutantGuard`): each
kind of violation above is reported.
"""

from collections import defaultdict
import functools
import math

from fpm_guard.core import Guard
from fpm_guard.core import GuardConfig
from fpm_guard.core import Mechanism
from fpm_guard.core.loading import read_geometry
from helpers import soak
from helpers import twist
from hypothesis import assume
from hypothesis import given
from hypothesis import HealthCheck
from hypothesis import Phase
from hypothesis import settings
from hypothesis import strategies as st
import numpy as np
import pytest
from soundness_common import BAND_ABS
from soundness_common import BAND_REL
from soundness_common import bisection
from soundness_common import cumulative
from soundness_common import FALSE_CROSSING_FLOOR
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

#: Commands per geometry: 10,000 (tens of thousands of hostile commands
#: in the default run, the brief's size), 30,000 with ``FPM_GUARD_SOAK=1``
#: (helpers.soak).
COMMANDS_PER_GEOMETRY = soak(10000, 30000)
#: Commands of the walk the planted defects are driven on.
MUTANT_COMMANDS = 500


@functools.lru_cache(maxsize=None)
def geometry(name):
    """Return the mechanism and its judge, by name (cached)."""
    # the walks are about the locus: the geometry without its limits
    # (the demo's stroke and cones would reject most of the twists before
    # the singularity check; test_soundness_limits walks the limits)
    data, _ = read_geometry(GEOMETRIES[name])
    data = {k: v for k, v in data.items() if k != 'limits'}
    mech = Mechanism.from_dict(data)
    return mech, Judge(mech)


# -- the walks ------------------------------------------------------------

METRIC_NAMES = ('det_normalized', 'det_raw', 'distance')
VERDICTS = ('pass', 'flag', 'escape', 'reject_band', 'reject_crossing',
            'reject_invalid')
BAND_LEVELS = (0.0, 1e-4, 0.005, 0.02, 0.05, 0.1)
#: How often each metric is drawn for an episode (60/20/20 %).
METRIC_CDF = cumulative([0.6, 0.2, 0.2])


#: The episodes of :class:`Walk` and their weights.
KINDS = [('jumps', 4), ('walk', 8), ('single', 10), ('double', 10),
         ('graze', 12), ('near', 10), ('approach', 5), ('edge', 8),
         ('escape', 8), ('twist', 6), ('half', 4), ('invalid', 5),
         ('sign', 4), ('flag_only', 3)]


class Walk(HostileStream):
    """A seeded hostile command stream for one geometry (the locus)."""

    def __init__(self, name, judge, seed, target):
        super().__init__(name, judge, seed)
        self._edge = []           # band-edge commands, bisected at the end
        self._lines()
        self._safe()
        self.run(KINDS, target)

    # banks
    def _lines(self):
        """Lines in (t, x) and their roots of det J (bisection)."""
        j, rng, L = self.j, self.rng, self.j.L
        n = 500
        t0 = j.home_t + rng.normal(scale=0.35 * L, size=(n, 3))
        x0 = random_rotation_x(rng, n, 1.1)
        dt = rng.normal(scale=0.6 * L, size=(n, 3))
        dx = rng.normal(scale=0.5, size=(n, 3))
        s = np.linspace(0.0, 2.0, 257)
        t = t0[:, None] + s[None, :, None] * dt[:, None]
        x = x0[:, None] + s[None, :, None] * dx[:, None]
        v = j.det_n(t, x)
        ok = np.all(np.isfinite(v), axis=1)
        sg = np.sign(v)
        r, k = np.nonzero((sg[:, :-1] * sg[:, 1:] < 0.0) & ok[:, None])
        sign = np.sign(v[r, k])[:, None]

        def same(mid):
            return np.sign(j.det_n(
                t0[r][:, None] + mid[..., None] * dt[r][:, None],
                x0[r][:, None] + mid[..., None] * dx[r][:, None])) == sign

        lo, hi = bisection(s[k], s[k + 1], 60, same)
        roots = 0.5 * (lo + hi)
        self.line = (t0, x0, dt, dx)
        self.roots = defaultdict(list)
        for li, sr in zip(r, roots):
            self.roots[int(li)].append(float(sr))
        self.root_list = []
        for li, rs in self.roots.items():
            rs = [0.0] + sorted(rs) + [2.0]
            for i in range(1, len(rs) - 1):
                self.root_list.append((li, rs[i - 1], rs[i], rs[i + 1]))
        li = np.array([r[0] for r in self.root_list])
        sr = np.array([r[2] for r in self.root_list])[:, None]
        t, x = t0[li] + sr * dt[li], x0[li] + sr * dx[li]
        self.root_pose = np.concatenate([t, x], axis=1)
        self.root_grad = j.gradient(t, x)[1]
        self.double_list = []
        for li, rs in self.roots.items():
            rs = [0.0] + sorted(rs) + [2.0]
            for i in range(1, len(rs) - 2):
                self.double_list.append((li, rs[i - 1], rs[i], rs[i + 1],
                                         rs[i + 2]))
        assert len(self.root_list) > 50, 'too few locus points found'
        assert len(self.double_list) > 5, 'too few double crossings found'

    def _safe(self):
        j, rng, L = self.j, self.rng, self.j.L
        n = 3000
        t = j.home_t + rng.normal(scale=0.3 * L, size=(n, 3))
        x = random_rotation_x(rng, n, 1.0)
        v = j.det_n(t, x)
        ok = np.abs(v) > 0.12
        self.safe_t, self.safe_x = t[ok], x[ok]

    def at(self, line, s):
        """Return the pose ``(t, x)`` at ``s`` on a line (or lines)."""
        t0, x0, dt, dx = self.line
        return t0[line] + s * dt[line], x0[line] + s * dx[line]

    def safe(self):
        i = self.rng.integers(len(self.safe_t))
        return self.safe_t[i], self.safe_x[i]

    # commands and settings
    def edge_cmd(self, line, s_lo, s_hi, metric, target, tag):
        """Queue a command where the metric is ``target`` on a line."""
        i = self.cmd(*self.at(line, s_lo), tag=tag)
        self._edge.append((i, line, s_lo, s_hi, metric, target))

    def _finish(self):
        """Bisect the band-edge commands, then make the quaternions."""
        j = self.j
        for metric in METRIC_NAMES:
            rows = [e for e in self._edge if e[4] == metric]
            if not rows:
                continue
            idx, line, lo, hi, _, target = (np.array(c) for c in zip(*rows))
            lo = lo.astype(float)
            hi = hi.astype(float)
            f_lo = j.metric(metric, *self.at(line, lo[:, None]))
            f_hi = j.metric(metric, *self.at(line, hi[:, None]))
            ok = (f_lo > target) & (target > f_hi)

            def above(mid):
                return j.metric(metric, *self.at(
                    line[:, None], mid[..., None])) > target[:, None]

            lo, hi = bisection(lo, hi, 52, above)
            pick = self.rng.random(len(idx)) < 0.5
            s = np.where(pick, lo, hi)
            t, x = self.at(line, s[:, None])
            for k in np.flatnonzero(ok):
                self.p[idx[k]] = [float(a) for a in t[k]]
                self._x[idx[k]] = (x[k], self._x[idx[k]][1])
            for k in np.flatnonzero(~ok):
                self.tags[idx[k]] += ' (no edge found: base pose)'
        super()._finish()

    def _band(self, metric, level=None):
        if level is None:
            level = BAND_LEVELS[self.rng.integers(len(BAND_LEVELS))]
        return level * self.j.scale[metric] * (
            1.0 if metric == 'det_normalized' else 0.5)

    def _episode_config(self, metric=None, band=None):
        rng = self.rng
        if metric is None:
            metric = self.draw(METRIC_NAMES, METRIC_CDF)
        if band is None:
            band = self._band(metric)
        warn = band * self.draw([1.0, 2.0, 5.0, 12.5])
        if warn == 0.0:
            warn = self.draw([0.0, 0.01, 0.25]) * self.j.scale[metric]
        self.setting(metric=metric, reject_band=float(band),
                     warn_band=float(max(warn, band)),
                     leave_factor=self.draw([1.0, 1.2, 2.0]),
                     mode='filter' if rng.random() < 0.93 else 'flag_only',
                     on_reject='drop' if rng.random() < 0.6 else 'hold',
                     check_segment=bool(rng.random() < 0.92),
                     allow_escape=bool(rng.random() < 0.85))

    # episodes
    def ep_jumps(self):
        rng, j = self.rng, self.j
        for _ in range(rng.integers(5, 20)):
            t = j.home_t + rng.normal(scale=0.6 * j.L, size=3) * [1, 1, 0.7]
            x = random_rotation_x(rng, 1, 2.7)[0]
            self.cmd(t, x, 'jump')

    def ep_walk(self):
        rng, j = self.rng, self.j
        t, x = self.safe()
        self.teleport(t, x)
        step = 10.0 ** rng.uniform(-3.0, -1.3)
        for _ in range(rng.integers(20, 60)):
            t = t + rng.normal(scale=step * j.L, size=3)
            x = x + rng.normal(scale=step, size=3)
            self.cmd(t, x, 'walk')

    def ep_single(self):
        rng = self.rng
        li, r0, r, r1 = self.root_list[rng.integers(len(self.root_list))]
        a = self.at(li, r - rng.uniform(0.05, 0.95) * (r - r0))
        b = self.at(li, r + rng.uniform(0.05, 0.95) * (r1 - r))
        if rng.random() < 0.5:
            a, b = b, a
        self.teleport(*a)
        self.strict()
        self.cmd(*b, tag='single')
        self.cmd(*a, tag='single_back')

    def ep_double(self):
        rng = self.rng
        li, r0, ra, rb, r1 = self.double_list[
            rng.integers(len(self.double_list))]
        a = self.at(li, ra - rng.uniform(0.02, 0.95) * (ra - r0))
        b = self.at(li, rb + rng.uniform(0.02, 0.95) * (r1 - rb))
        if rng.random() < 0.5:
            a, b = b, a
        self.teleport(*a)
        self.strict()
        self.cmd(*b, tag='double')

    def ep_graze(self):
        """Step along a tangent of the locus, shifted off it by +-eps."""
        rng, j = self.rng, self.j
        k = rng.integers(len(self.root_list))
        g = self.root_grad[k]
        scale = np.r_[np.full(3, j.L), np.ones(3)]
        d = rng.normal(size=6) * scale
        gn = g / np.linalg.norm(g)
        d -= (d @ gn) * gn
        d *= self.draw([0.05, 0.15, 0.4]) / np.linalg.norm(d / scale)
        eps = self.draw([0.0, 1e-13, 1e-10, 1e-7, 1e-5, 1e-3])
        eps *= self.draw([-1.0, 1.0])
        c = self.root_pose[k] + eps * gn * scale
        off = float(rng.uniform(-0.5, 0.5))
        a, b = c - (1.0 + off) * d, c + (1.0 - off) * d
        if rng.random() < 0.5:
            self.setting(reject_band=0.0, warn_band=0.0, metric='det_normalized')
        self.teleport(a[:3], a[3:])
        self.strict()
        self.cmd(b[:3], b[3:], tag=f'graze eps={eps:g}')

    def ep_near(self):
        """Start next to the locus, then step across or away."""
        rng = self.rng
        li, r0, r, r1 = self.root_list[rng.integers(len(self.root_list))]
        delta = 10.0 ** rng.uniform(-12.0, -2.0) * (r - r0)
        if rng.random() < 0.5:
            self.setting(reject_band=0.0, warn_band=0.0)
        self.teleport(*self.at(li, r - delta), tag='near_start')
        self.strict()
        across = self.at(li, r + rng.uniform(0.02, 0.9) * (r1 - r))
        away = self.at(li, r - rng.uniform(0.1, 0.9) * (r - r0))
        if rng.random() < 0.5:
            self.cmd(*away, tag='near_away')
            self.teleport(*self.at(li, r - delta), tag='near_start')
        self.cmd(*across, tag='near_across')
        # a pose just outside the band, committed in filter mode
        self.teleport(*away, tag='near_base')
        band = self.cfg['reject_band']
        metric = self.cfg['metric']
        if band > 0.0:
            self.edge_cmd(li, r - 0.5 * (r - r0), r, metric,
                          band * (1.0 + 10.0 ** rng.uniform(-7, -1)),
                          'near_band')
            self.cmd(*across, tag='near_band_across')

    def ep_approach(self):
        """Band 0: creep up to the locus in steps, then jump across."""
        rng = self.rng
        li, r0, r, r1 = self.root_list[rng.integers(len(self.root_list))]
        self.setting(reject_band=0.0, warn_band=0.0, mode='filter',
                     check_segment=True, metric='det_normalized')
        self.teleport(*self.at(li, r - 0.5 * (r - r0)))
        for k in range(1, 12):
            self.cmd(*self.at(li, r - 10.0 ** -k * (r - r0)), tag='approach',
                     mangle=False)
        across = self.at(li, r + rng.uniform(0.05, 0.9) * (r1 - r))
        if rng.random() < 0.5:
            # a band tightened at run time: the pose is inside it now
            self.setting(reject_band=0.02, warn_band=0.25)
        self.cmd(*across, tag='approach_across')

    def ep_edge(self):
        """Commands at the band edge (just in, just out)."""
        rng = self.rng
        metric = self.cfg['metric']
        band = self._band(metric, self.draw([1e-4, 0.005, 0.02, 0.05]))
        self.setting(reject_band=band, warn_band=band * 2.0)
        li, r0, r, r1 = self.root_list[rng.integers(len(self.root_list))]
        base = r - 0.6 * (r - r0)
        self.teleport(*self.at(li, base))
        self.strict()
        for _ in range(3):
            delta = self.draw([-1.0, 1.0]) * 10.0 ** rng.uniform(-7, -1)
            self.edge_cmd(li, base, r, metric, band * (1.0 + delta),
                          f'edge {delta:+.1e}')

    def ep_escape(self):
        """Inside a band tightened at run time: back out, or cross."""
        rng = self.rng
        if rng.random() < 0.5 and self.double_list:
            li, r0, ra, rb, r1 = self.double_list[
                rng.integers(len(self.double_list))]
            start = ra - 10.0 ** rng.uniform(-9, -2) * (ra - r0)
            end = rb + rng.uniform(0.01, 0.5) * (r1 - rb)
            tag = 'escape_double'
        else:
            li, r0, ra, r1 = self.root_list[rng.integers(len(self.root_list))]
            start = ra - 10.0 ** rng.uniform(-9, -2) * (ra - r0)
            end = ra + rng.uniform(0.01, 0.5) * (r1 - ra)
            tag = 'escape_single'
        self.setting(metric='det_normalized', reject_band=0.0, warn_band=0.0,
                     allow_escape=True)
        self.teleport(*self.at(li, start))
        self.setting(reject_band=0.12, warn_band=0.25, mode='filter',
                     check_segment=True)
        self.cmd(*self.at(li, end), tag=tag)
        back = start - rng.uniform(0.01, 0.3) * (start - r0)
        self.cmd(*self.at(li, back), tag='escape_back')
        self.cmd(*self.at(li, end), tag=tag + '_again')

    def ep_twist(self):
        """Twists about the home z axis (Fichter's +-90 deg on the demo)."""
        rng, j = self.rng, self.j
        h = j.home_t + rng.normal(scale=0.1 * j.L, size=3) * [0.3, 0.3, 1.0]
        pairs = [(80, 100), (-100, 100), (85, 95), (89.9, 90.1), (-95, 95),
                 (60, 120), (0, 120), (100, -100), (89.999999999, 120),
                 (-89.9999, -90.0001), (170, -170), (91, 179)]
        a, b = pairs[rng.integers(len(pairs))]
        if rng.random() < 0.3:
            a, b = rng.uniform(-175.0, 175.0, size=2)
        if rng.random() < 0.5:
            self.setting(reject_band=0.0, warn_band=0.0)
        self.teleport(h, twist_x(a))
        self.strict()
        for c in np.linspace(a, b, int(rng.integers(1, 4)) + 1)[1:]:
            self.cmd(h, twist_x(c), tag=f'twist {a:.9g}->{c:.9g}')

    def ep_half(self):
        """Near half turns: w_rel 1e-5..1e-2 (valid) and below 1e-6."""
        rng, j = self.rng, self.j
        for _ in range(rng.integers(2, 6)):
            t = j.home_t + rng.normal(scale=0.2 * j.L, size=3)
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            invalid = rng.random() < 0.25
            w = 10.0 ** rng.uniform(-9.0, -6.5) if invalid else \
                10.0 ** rng.uniform(-5.0, -2.0)
            rel = np.r_[axis * math.sqrt(1.0 - w * w), w]
            if rng.random() < 0.5:
                rel = -rel
            q = qmul(j.qh, rel) * 10.0 ** rng.uniform(-3.0, 3.0)
            self.cmd(t, q=q, tag=f'half_turn w={w:.1e}', invalid=invalid)

    def ep_flag_only(self):
        """Run a stretch in flag_only mode, then go back to filter."""
        rng = self.rng
        self.setting(mode='flag_only')
        for _ in range(rng.integers(3, 10)):
            if rng.random() < 0.5:
                li, r0, r, r1 = self.root_list[
                    rng.integers(len(self.root_list))]
                s = r + self.draw([-1.0, 1.0]) * 10.0 ** rng.uniform(
                    -10, -1) * (r1 - r0)
                self.cmd(*self.at(li, s), tag='flag_only near')
            else:
                self.cmd(*self.safe(), tag='flag_only safe')
        self.setting(mode='filter', check_segment=True)
        for _ in range(rng.integers(1, 4)):
            t = self.j.home_t + rng.normal(scale=0.4 * self.j.L, size=3)
            self.cmd(t, random_rotation_x(rng, 1, 1.5)[0], tag='after_flag')


def twist_x(deg):
    """Return the Rodrigues parameters of a twist about z (from home)."""
    return np.array([0.0, 0.0, math.tan(math.radians(deg) / 2.0)])


# -- driving the guard and judging ------------------------------------------

def same_rotation_pose(a, p, q):
    """Tell whether a (held) pose is the pose ``(p, q)`` (q up to scale)."""
    try:
        ta = np.array(a[0], dtype=float)
        qa = np.array(a[1], dtype=float)
    except (TypeError, ValueError, IndexError):
        return False
    qb = np.array(q, dtype=float)
    if ta.shape != (3,) or qa.shape != (4,):
        return False
    qa = qa / np.linalg.norm(qa)
    qb = qb / np.linalg.norm(qb)
    return bool(np.allclose(ta, p, rtol=1e-12, atol=1e-15)
                and abs(abs(qa @ qb) - 1.0) < 1e-12)


def drive(mech, walk, guard_type=Guard):
    """Run the walk through a Guard; return per-step records."""
    guard = guard_type(mech, GuardConfig())
    j = walk.j
    valid, x, dn = validity(j, walk.p, walk.q)
    recs = []
    prev = -1
    cfg = guard.config
    raised = []
    changes = {}
    for ev in walk.events:
        if ev[0] == 'cfg':
            changes.update(ev[1])     # all of them before the next command
            continue
        if changes:
            guard.config = cfg = guard.config.updated(**changes)
            changes = {}
        i = ev[1]
        p, q = walk.p[i], walk.q[i]
        try:
            v = guard.step(p, q)
        except Exception as exc:  # noqa: BLE001 - a violation, reported
            raised.append((i, prev, cfg, f'{type(exc).__name__}: {exc}'))
            continue
        fwd = 0
        if v.forwarded is not None:
            fwd = 2 if v.held else 1
        recs.append((i, prev, cfg, v.verdict, v.metric, fwd, v.forwarded,
                     v.reason))
        if fwd == 1 and valid[i] and (cfg.mode == 'filter'
                                      or v.verdict != 'reject_invalid'):
            prev = i
    return recs, raised, valid, x, dn


def judge_walk(name, mech, walk, guard_type=Guard):
    """Drive a walk and return (Violations, statistics)."""
    j = walk.j
    recs, raised, valid, xs, dn = drive(mech, walk, guard_type)
    P = np.array(walk.p, dtype=float)
    out = Violations(f'{name} ({len(walk.p)} commands)')
    stats = defaultdict(int)

    def where(i, prev, cfg, verdict, extra=''):
        pv = 'none' if prev < 0 else fmt_pose(walk.p[prev], walk.q[prev])
        return (f'[{walk.tags[i]}] {fmt_config(cfg)}; prev={pv}; '
                f'cmd={fmt_pose(walk.p[i], walk.q[i])}; verdict={verdict}'
                f'{extra}')

    def add(kind, i, prev, cfg, verdict, extra=''):
        out.add(kind, where(i, prev, cfg, verdict, extra), walk.tags[i])

    for i, prev, cfg, msg in raised:
        add('step_raised', i, prev, cfg, 'raised', f'; {msg}')
    judged, false_cand, band_cand = [], [], []
    valid_list = valid.tolist()
    for rec in recs:
        i, prev, cfg, verdict, metric, fwd, fwded, reason = rec
        stats['verdict ' + verdict] += 1
        if verdict not in VERDICTS:
            add('unknown_verdict', i, prev, cfg, verdict)
        if fwd == 1 and not same_pose(fwded, (walk.p[i], walk.q[i])):
            add('forwarded_not_the_command', i, prev, cfg, verdict, f'; forwarded={fwded!r}')
        if fwd == 2:
            # hold: the last forwarded pose again; in flag_only only an
            # invalid command is held (every other one goes out)
            # (the previous pose is valid: the very pose is the pose)
            if prev < 0 or not (same_pose(fwded, (walk.p[prev], walk.q[prev]))
                                or same_rotation_pose(
                                    fwded, walk.p[prev], walk.q[prev])) or (
                    cfg.mode == 'flag_only' and verdict != 'reject_invalid'):
                add('held_pose_wrong', i, prev, cfg, verdict, f'; forwarded={fwded!r}')
        if fwd == 1 and verdict == 'reject_invalid':
            add('invalid_forwarded', i, prev, cfg, verdict)   # any mode
        if walk.expect_invalid[i] and verdict != 'reject_invalid':
            add('invalid_not_rejected', i, prev, cfg, verdict)
        if cfg.mode != 'filter' or fwd != 1:
            if verdict == 'reject_crossing' and cfg.check_segment and \
                    prev >= 0 and valid_list[i]:
                false_cand.append(rec)
            continue
        if not valid_list[i]:
            add('invalid_forwarded', i, prev, cfg, verdict)
            continue
        band_cand.append(rec)
        if cfg.check_segment and prev >= 0:
            judged.append(rec)
    stats['judged'] = len(judged)

    # (1) the band, with the metric computed here
    if band_cand:
        idx = np.array([r[0] for r in band_cand])
        prv = np.array([r[1] for r in band_cand])
        mine = np.empty(len(band_cand))
        mprev = np.full(len(band_cand), np.nan)
        for name_m in METRIC_NAMES:
            sel = np.array([r[2].metric == name_m for r in band_cand])
            if sel.any():
                mine[sel] = j.metric(name_m, P[idx[sel]], xs[idx[sel]])
                has = sel & (prv >= 0)
                if has.any():
                    mprev[has] = j.metric(name_m, P[prv[has]], xs[prv[has]])
        for rec, m_i, m_prev in zip(band_cand, mine.tolist(), mprev.tolist()):
            i, prev, cfg, verdict, metric = rec[:5]
            tol = BAND_REL * cfg.reject_band + BAND_ABS * j.scale[cfg.metric]
            if verdict == 'escape':
                if prev < 0 or not (m_i > m_prev * (1.0 - BAND_REL)
                                    - BAND_ABS * j.scale[cfg.metric]):
                    add('escape_not_increasing', i, prev, cfg, verdict,
                        f'; guard metric={metric!r}, independent '
                        f'{cfg.metric}={m_i!r}, previous pose {m_prev!r}')
            elif not m_i > cfg.reject_band - tol:
                add('inside_band_forwarded', i, prev, cfg, verdict,
                    f'; guard metric={metric!r}, independent '
                    f'{cfg.metric}={m_i!r}')

    # (2) the segment keeps one strict sign of det J
    if judged:
        a = np.array([r[1] for r in judged])
        b = np.array([r[0] for r in judged])
        res = j.judge(P[a], xs[a], P[b], xs[b])
        stats['refinement_capped'] += res['capped']
        for k in np.flatnonzero(res['cross'] | res['touch']):
            i, prev, cfg, verdict, metric = judged[k][:5]
            if res['cross'][k]:
                add('crossing_forwarded', i, prev, cfg, verdict,
                    f'; det J changes sign near s={res["s_cross"][k]:.6g} '
                    f'(det_n {res["d0"][k]:.3g} at s=0, '
                    f'{res["d1"][k]:.3g} at s=1)')
            elif res['touch'][k]:
                add('touch_forwarded', i, prev, cfg, verdict,
                    f'; |det_n| = {res["min_inner"][k]:.3g} at '
                    f's={res["s_min"][k]:.6g} (ends {res["d0"][k]:.3g}, '
                    f'{res["d1"][k]:.3g})')
        stats['judged_min_below_1e-6'] = int(np.sum(res['min_abs'] < 1e-6))
        stats['judged_ambiguous'] = int(np.sum(res['ambiguous']))

    # (4) no false crossings (any mode)
    # ends of opposite signs: a crossing for sure, nothing to check
    false_cand = [r for r in false_cand if dn[r[0]] * dn[r[1]] > 0.0]
    stats['reject_crossing_checked'] = len(false_cand)
    if false_cand:
        a = np.array([r[1] for r in false_cand])
        b = np.array([r[0] for r in false_cand])
        res = j.judge(P[a], xs[a], P[b], xs[b], floor=FALSE_CROSSING_FLOOR)
        clear = ~res['sign_change'] & (res['min_abs'] > FALSE_CROSSING_FLOOR)
        if clear.any():
            # confirm with 64 times the samples before calling it false
            dense = j.judge(P[a[clear]], xs[a[clear]], P[b[clear]],
                            xs[b[clear]], n=4096, depth=4,
                            floor=FALSE_CROSSING_FLOOR)
            clear[clear] = ~dense['sign_change'] & (
                dense['min_abs'] > FALSE_CROSSING_FLOOR)
        for k, rec in enumerate(false_cand):
            if clear[k]:
                i, prev, cfg, verdict = rec[:4]
                add('false_crossing', i, prev, cfg, verdict,
                    f'; {rec[7]}; independent |det_n| >= '
                    f'{res["min_abs"][k]:.3g} with one sign all along')
    return out, stats


# -- the property tests -----------------------------------------------------

@pytest.mark.parametrize('name', list(GEOMETRIES))
def test_walks_never_forward_a_crossing(name):
    """Drive thousands of hostile commands; judge every forwarded step."""
    mech, judge = geometry(name)
    seed = {'demo': 20240611, '6-4': 7, 'irregular': 99}[name]
    walk = Walk(name, judge, seed, COMMANDS_PER_GEOMETRY)
    assert len(walk.p) >= COMMANDS_PER_GEOMETRY
    violations, stats = judge_walk(name, mech, walk)
    summary = ', '.join(f'{k}={v}' for k, v in sorted(stats.items()))
    assert stats['judged'] > 0.3 * COMMANDS_PER_GEOMETRY, (
        f'too few judged steps: {summary}')
    assert not violations, violations.report() + '\nstats: ' + summary


class MutantGuard(Guard):
    """A Guard with planted defects (see the test below).

    ``defect`` maps a verdict of the real guard in filter mode to the one
    this guard gives instead (``Guard.step`` then forwards or drops by it,
    and keeps its own state consistent with what it forwarded), at most
    ``times`` times; a ``pass`` becomes a rejection only for a step with
    the segment check and a previous pose.  With ``nudge`` every pose that
    goes out (forwarded or held) is moved by 1 um from the one decided; the
    step numbered ``raises`` raises.
    """

    defect = {}
    times = math.inf
    nudge = False
    raises = 0

    def assess(self, *args, **kwargs):
        v = super().assess(*args, **kwargs)
        if self.config.mode == 'filter' and v.verdict in self.defect and (
                v.verdict != 'pass' or (self.config.check_segment
                                        and self.last is not None)) and (
                self.times > 0):
            v.verdict = self.defect[v.verdict]
            self.times -= 1
        return v

    def step(self, *args, **kwargs):
        self.raises -= 1
        if self.raises == 0:
            raise RuntimeError('planted')
        v = super().step(*args, **kwargs)
        if self.nudge and v.forwarded is not None:
            t, q = v.forwarded
            v.forwarded = ((t[0] + 1e-6,) + tuple(t[1:]), q)
        return v


#: Planted defects (MutantGuard's settings) and the violations the judge
#: must report for each.  (A false crossing is confirmed by 4096 samples:
#: a few of them.)
MUTANTS = {
    'forwards_crossings': ({'defect': {'reject_crossing': 'pass'}},
                           ('crossing_forwarded', 'touch_forwarded')),
    'forwards_the_band': ({'defect': {'reject_band': 'pass'}},
                          ('inside_band_forwarded',)),
    'escapes_into_the_band': ({'defect': {'reject_band': 'escape'}},
                              ('escape_not_increasing',)),
    'rejects_clear_steps': ({'defect': {'pass': 'reject_crossing'},
                             'times': 5}, ('false_crossing',)),
    'misreports': ({'defect': {'reject_invalid': 'pass', 'flag': 'maybe'},
                    'nudge': True, 'raises': 100},
                   ('forwarded_not_the_command', 'held_pose_wrong',
                    'invalid_forwarded', 'invalid_not_rejected',
                    'unknown_verdict', 'step_raised')),
}


@functools.lru_cache(maxsize=None)
def mutant_walk():
    """Return the short walk the planted defects are driven on."""
    return Walk('demo', geometry('demo')[1], 9, MUTANT_COMMANDS)


@pytest.mark.parametrize('mutant', list(MUTANTS))
def test_judge_catches_a_planted_defect(mutant):
    """A guard with planted defects: the walk's judge reports each."""
    settings_, kinds = MUTANTS[mutant]
    mech, _ = geometry('demo')
    guard_type = type(mutant, (MutantGuard,), settings_)
    violations, stats = judge_walk('demo', mech, mutant_walk(), guard_type)
    for kind in kinds:
        assert violations.count[kind] > 0, (kind, violations.report())


coord = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)


# No shrinking (it takes half a minute here): the first failing example is
# reported as found, with its poses in full.
@settings(max_examples=soak(60, 200), deadline=None, derandomize=True, database=None,
          phases=(Phase.explicit, Phase.generate),
          suppress_health_check=[HealthCheck.filter_too_much,
                                 HealthCheck.too_slow])
@given(name=st.sampled_from(list(GEOMETRIES)),
       start=st.tuples(*[coord] * 6), direction=st.tuples(*[coord] * 6),
       near=st.floats(0.0, 12.0), fb=st.floats(0.02, 0.98),
       double=st.booleans(), band=st.sampled_from([0.0, 1e-4, 0.02]),
       hold=st.booleans())
def test_step_across_a_locus_point_is_never_forwarded(
        name, start, direction, near, fb, double, band, hold):
    """Commit a pose up to 1e-12 from the locus; a step across never goes."""
    mech, j = geometry(name)
    t0 = j.home_t + 0.3 * j.L * np.array(start[:3])
    x0 = 0.5 * np.array(start[3:])
    dt = 0.6 * j.L * np.array(direction[:3])
    dx = 0.6 * np.array(direction[3:])
    s = np.linspace(0.0, 2.0, 513)
    v = j.det_n(t0 + s[:, None] * dt, x0 + s[:, None] * dx)
    assume(np.all(np.isfinite(v)))
    ks = np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0)
    assume(len(ks) > (1 if double else 0))

    def root(k):
        def same(mid):
            return j.det_n(t0 + mid[..., None] * dt,
                           x0 + mid[..., None] * dx) * v[k] > 0

        return bisection([s[k]], [s[k + 1]], 60, same)[0][0]  # s[k]'s side

    r1 = root(ks[0])
    s_a = r1 - 10.0 ** -near * r1
    last = 1 if double else 0
    r2 = root(ks[last]) if double else r1
    end = s[ks[last + 1]] if len(ks) > last + 1 else 2.0
    s_b = r2 + fb * (end - r2)
    ta, xa = t0 + s_a * dt, x0 + s_a * dx
    tb, xb = t0 + s_b * dt, x0 + s_b * dx
    res = j.judge(ta[None], xa[None], tb[None], xb[None])
    assume(res['cross'][0])
    guard = Guard(mech, GuardConfig(mode='flag_only', reject_band=band,
                                    warn_band=max(band, 0.25),
                                    on_reject='hold' if hold else 'drop'))
    qa = [float(c) for c in j.quaternion(xa)]
    qb = [float(c) for c in j.quaternion(xb)]
    guard.step([float(c) for c in ta], qa)
    guard.config = guard.config.updated(mode='filter')
    out = guard.step([float(c) for c in tb], qb)
    assert out.held or out.forwarded is None, (
        f'{name}: forwarded a step across det J = 0 (first sign change at '
        f's={res["s_cross"][0]:.6g}, det_n {res["d0"][0]:.3g} at s=0, '
        f'{res["d1"][0]:.3g} at s=1): prev={fmt_pose(ta, qa)} '
        f'cmd={fmt_pose(tb, qb)} verdict={out.verdict} '
        f'metric={out.metric!r}')


# -- the independent det J itself -----------------------------------------

def test_independent_det_is_the_definition():
    """The judge's det J: the Fichter twist, 6-4 identity, a fitted N."""
    mech, j = geometry('demo')
    h = np.array([0.0, 0.0, 0.3])
    for deg in (90.0, -90.0):
        assert abs(j.det_n(h[None], twist_x(deg)[None])[0]) < 1e-12
    assert abs(j.det_n(h[None], twist_x(0.0)[None])[0]) > 0.1
    # J from the quaternion matrix directly (no Rodrigues formula)
    rng = np.random.default_rng(3)
    t = j.home_t + rng.normal(scale=0.03, size=(20, 3))
    x = random_rotation_x(rng, 20, 1.5)
    for ti, xi, d in zip(t, x, j.det(t, x)[0]):
        r = quaternion_matrix(j.quaternion(xi))
        cols = []
        for a, b in zip(j.A, j.B):
            u = ti + r @ a - b
            cols.append(np.r_[u, np.cross(r @ a, u)])
        assert np.linalg.det(np.array(cols).T) == pytest.approx(d, rel=1e-9)
    # (1 + x.x)^3 det J is a degree-9 polynomial along a line
    s = np.cos(np.pi * (np.arange(40) + 0.5) / 40) * 0.5 + 0.5
    n = j.polynomial(t[0] + s[:, None] * (t[1] - t[0]),
                     x[0] + s[:, None] * (x[1] - x[0]))
    fit = np.polynomial.chebyshev.Chebyshev.fit(s, n, 12)
    assert np.max(np.abs(fit.coef[10:])) < 1e-9 * np.max(np.abs(n))
    # the 6-4 (P_1 = P_2 = P_3): det J = det[u_1 u_2 u_3] det[v_4 v_5 v_6]
    # with moments about P_1 (Wohlhart); det J does not depend on the point
    _, j64 = geometry('6-4')
    t = j64.home_t + rng.normal(scale=0.03, size=(10, 3))
    x = random_rotation_x(rng, 10, 1.0)
    for ti, xi, d in zip(t, x, j64.det(t, x)[0]):
        r = j64.Rh @ rodrigues_matrix(xi)
        p = ti + j64.A @ r.T
        u = p - j64.B
        v = np.cross(p - p[0], u)
        assert np.linalg.det(u[:3]) * np.linalg.det(v[3:]) == pytest.approx(
            d, rel=1e-9)
        assert abs(d) > 0.0


def test_walk_helpers_are_their_plain_forms():
    """bisection, draw and rodrigues_matrix: the plain forms' very floats."""
    rng = np.random.default_rng(11)
    for m in (1, 2, 5, 30, 200):
        lo0, hi0 = rng.uniform(-1.0, 0.0, m), rng.uniform(0.0, 1.0, m)
        root = rng.uniform(lo0, hi0)
        lo, hi = lo0.copy(), hi0.copy()
        for _ in range(57):                     # one step at a time
            mid = 0.5 * (lo + hi)
            right = np.sin(mid - root) < 0.0
            lo, hi = np.where(right, mid, lo), np.where(right, hi, mid)
        got = bisection(lo0, hi0, 57,
                        lambda mid: np.sin(mid - root[:, None]) < 0.0)
        assert np.array_equal(got[0], lo) and np.array_equal(got[1], hi)
    assert bisection([], [], 60, None)[0].shape == (0,)
    # draw: Generator.choice's draws, from the same stream
    walk, choice = HostileStream('', None, 5), np.random.default_rng(5)
    options, p = [0.5, 1.0, 2.0, 4.0], [0.1, 0.6, 0.2, 0.1]
    cdf = cumulative(p)
    for k in range(300):
        if k % 2:
            assert walk.draw(options, cdf) == choice.choice(options, p=p)
        else:
            assert walk.draw(options) == choice.choice(options)
    # the matrix expression of Eq. 20, as it reads
    x = rng.normal(size=(500, 3)) * 10.0 ** rng.uniform(-8, 3, (500, 1))
    x[:2] = 0.0
    xx = np.sum(x * x, axis=-1)[:, None, None]
    skew = np.zeros((500, 3, 3))
    skew[:, [0, 0, 1, 1, 2, 2], [1, 2, 0, 2, 0, 1]] = x[:, [2, 1, 2, 0, 1, 0]] * [
        -1.0, 1.0, 1.0, -1.0, -1.0, 1.0]
    plain = (2.0 * (x[:, :, None] * x[:, None, :] + skew)
             + (1.0 - xx) * np.eye(3)) / (1.0 + xx)
    assert np.array_equal(rodrigues_matrix(x), plain)


def test_judge_finds_double_and_narrow_crossings():
    """The sampler sees two crossings in one step, and grazing dips."""
    _, j = geometry('demo')
    h = np.array([[0.0, 0.0, 0.3]])
    res = j.judge(h, twist_x(-100)[None], h, twist_x(100)[None])
    assert res['cross'][0]
    res = j.judge(h, twist_x(80)[None], h, twist_x(85)[None])
    assert not res['cross'][0] and not res['touch'][0]
    # a segment tangent to the locus at the 90 deg twist, shifted by +-eps
    # along the gradient: on one side it dips through the locus for a
    # sliver of s ~ sqrt(eps) wide, on the other it misses
    p0 = np.r_[h[0], twist_x(90.0)]
    _, g = j.gradient(p0[None, :3], p0[None, 3:])
    g = g[0] / np.linalg.norm(g[0])
    rng = np.random.default_rng(5)
    for eps in (1e-4, 1e-7, 1e-10, 1e-13):
        for _ in range(3):
            d = rng.normal(size=6) * [0.15, 0.15, 0.15, 1.0, 1.0, 1.0]
            d -= (d @ g) * g
            d *= 0.2 / np.linalg.norm(d)
            hits = []
            for sign in (1.0, -1.0):
                c = p0 + sign * eps * g
                a, b = c - d, c + d
                r = j.judge(a[None, :3], a[None, 3:], b[None, :3],
                            b[None, 3:])
                hits.append(bool(r['cross'][0] or r['touch'][0]))
            assert any(hits), (eps, d)


# -- regression tests from the bug report -----------------------------------

def test_regression_sign_change_early_in_segment():
    """Flag then a pose whose segment changes sign at s = 0.0079."""
    mech, j = geometry('demo')
    guard = Guard(mech, GuardConfig())
    pa = (0.04699102446299196, 0.022777818424164487, 0.28075250828214676)
    qa = (0.47097126522871724, -0.13371491153970866, 0.4715700968805832,
          0.733435773254091)
    qb = (-0.20025441273853012, 0.025364945561869127, 0.979101989082484,
          0.024780732235210677)
    va = guard.step(pa, qa)
    assert va.verdict == 'flag' and va.forwarded is not None
    xa = j.rodrigues(np.array(qa))[0]
    xb = j.rodrigues(np.array(qb))[0]
    res = j.judge(np.array([pa]), xa[None], np.array([pa]), xb[None])
    assert res['cross'][0] and res['s_cross'][0] < 0.02
    vb = guard.step(pa, qb)
    assert vb.forwarded is None and vb.verdict not in ('pass', 'flag',
                                                       'escape'), (
        f'forwarded across det J = 0 (s ~ {res["s_cross"][0]:.4f}): '
        f'verdict {vb.verdict}, metric {vb.metric!r}')


def test_regression_band_zero_creep_to_fichter_then_jump():
    """Band 0: creep to 89.999999999 deg, then command 120 deg."""
    mech, _ = geometry('demo')
    guard = Guard(mech, GuardConfig(reject_band=0.0, warn_band=0.0))
    # the guard may refuse the last creeping steps (det J too close to 0 to
    # be told from it); whatever it forwarded last, 120 deg is across
    last = None
    for deg in (0, 45, 80, 89, 89.9, 89.99, 89.999, 89.9999, 89.99999,
                89.999999, 89.9999999, 89.99999999, 89.999999999):
        if guard.step(*twist(deg)).forwarded is not None:
            last = deg
    assert last is not None and last >= 89.0
    v = guard.step(*twist(120))
    assert v.verdict != 'pass' and v.forwarded is None, (
        f'{last} -> 120 deg crosses Fichter: {v.verdict}, {v.reason}')


def test_regression_flag_only_near_locus_then_filter_across():
    """flag_only forwards 89.9999 deg; back in filter, 100 deg must not go."""
    mech, _ = geometry('demo')
    guard = Guard(mech, GuardConfig(mode='flag_only'))
    guard.step(*twist(60))
    v = guard.step(*twist(89.9999))
    assert v.forwarded is not None
    guard.config = guard.config.updated(mode='filter')
    v = guard.step(*twist(100))
    assert v.forwarded is None, (v.verdict, v.reason)


def test_regression_huge_position():
    """Refuse z = 1e155 as the first pose, and after a valid pose."""
    mech, _ = geometry('demo')
    guard = Guard(mech, GuardConfig())
    v = guard.step((0.0, 0.0, 1e155), (0.0, 0.0, 0.0, 1.0))
    assert v.verdict == 'reject_invalid' and v.forwarded is None, (
        v.verdict, v.forwarded)
    guard = Guard(mech, GuardConfig())
    assert guard.step(*twist(10)).forwarded is not None
    v = guard.step((0.0, 0.0, 1e155), (0.0, 0.0, 0.0, 1.0))
    assert v.verdict == 'reject_invalid' and v.forwarded is None, (
        v.verdict, v.forwarded)


def test_regression_zero_length_leg():
    """A pose where leg 4 has zero length: reject_invalid, no exception."""
    mech, _ = geometry('demo')
    pose = ((-0.01297600000000002, 0.16546399999999997, 0.0),
            (0.0, 0.0, 0.0, 1.0))
    for first in (True, False):
        guard = Guard(mech, GuardConfig())
        if not first:
            guard.step(*twist(5))
        v = guard.step(*pose)
        assert v.verdict == 'reject_invalid' and v.forwarded is None, (
            v.verdict, v.reason)
