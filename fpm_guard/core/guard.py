"""The guard's decision logic: one verdict per pose command (no ROS).

Verdicts, checked in this order (the guarantee: docs/safety.md):

``reject_invalid``
    NaN or infinite values, a zero quaternion, a pose at the representation
    singularity (a half turn from home), a leg of zero length, a position
    out of range, figures that overflow, a wrong frame, or an internal
    error (the last-resort catch of :meth:`Guard.step`); ``reason`` says
    which.
``reject_limits``
    the pose violates a limit of the mechanism's admissible motion (leg
    stroke, joint angle, position box, rotation from home, step from the
    last forwarded pose), or the straight segment from the last forwarded
    pose leaves the admissible set somewhere (exact check with rounding
    bounds, fail closed: :mod:`fpm_guard.core.limits`); the codes name the
    limits (``leg_length_max:3``, ``step_translation``, ...).
``escape``
    inside the reject band but the metric grows from the last forwarded
    pose and the segment from it is proved free of the locus: accepted when
    ``allow_escape``, so a platform caught inside a band tightened at run
    time can back out.
``reject_band``
    the metric is inside the reject band (``metric <= reject_band``), or
    ``det J`` at the pose cannot be told from 0 in floating point.
``reject_crossing``
    the straight segment (linear in position and Rodrigues parameters) from
    the last forwarded pose cannot be proved free of ``det J = 0``: it
    crosses or touches the locus, or comes within rounding error of it
    (the exact degree-9 sign test, fail closed).
``flag`` / ``pass``
    accepted, inside / outside the warning band.  Once flagged, a pose stays
    flagged until the metric exceeds ``warn_band * leave_factor``
    (hysteresis, so the flag does not chatter).
``clamp``
    with ``on_reject: clamp`` (filter mode), a rejected command whose step
    from the last forwarded pose is admissible over a first part: the
    farthest pose of that part, less a margin, goes out instead, after
    passing the whole check itself (:meth:`Guard.step`).
"""

from dataclasses import dataclass
from dataclasses import field
from dataclasses import replace
import math

from fpm_guard.core.certificate import StepCertificate
from fpm_guard.core.limits import clamp_fraction
from fpm_guard.core.limits import interpolate

METRICS = ('det_normalized', 'det_raw', 'distance')
MODES = ('filter', 'flag_only')
ON_REJECT = ('drop', 'hold', 'clamp')
VERDICTS = ('pass', 'flag', 'escape', 'reject_band', 'reject_crossing',
            'reject_invalid', 'reject_limits', 'clamp')
ACCEPTED = ('pass', 'flag', 'escape')

#: Families of :attr:`Verdict.codes`: ``invalid:<kind>`` (the kind of
#: :class:`InvalidPoseError`, or ``frame``, ``shape``, ``internal``),
#: ``band``, ``uncertain`` (det J cannot be told from 0 at the pose),
#: ``crossing:<status>`` (the segment check's status), ``escape``, and
#: the limits' codes (:data:`fpm_guard.core.limits.CODES`, with the leg or
#: axis after the colon: ``leg_length_max:3``, ``position_min:z``).
CODES = ('invalid', 'band', 'uncertain', 'crossing', 'escape',
         'leg_length_max', 'leg_length_min', 'base_joint_angle',
         'platform_joint_angle', 'position_max', 'position_min', 'rotation',
         'step_translation', 'step_rotation', 'limits_overflow')

#: Bisection steps of a clamp when the first candidate fails the check.
CLAMP_TRIES = 12

#: Reasons of ``reject_crossing`` by the segment check's status.
_STEP_REASONS = {
    'crossing': 'segment from the last forwarded pose crosses det J = 0 at '
                's = {:.6g}',
    'touch': 'segment from the last forwarded pose touches det J = 0, or '
             'comes within rounding error of it, at s = {:.6g}',
    'start': 'the last forwarded pose cannot be told from det J = 0 in '
             'floating point: no step from it can be proved safe',
    'end': 'the commanded pose cannot be told from det J = 0 in floating '
           'point (s = {:.6g})',
    'on_locus': 'segment from the last forwarded pose lies on det J = 0 as '
                'far as floating point can tell',
    'overflow': 'the segment check overflows floating point: the step '
                'cannot be proved free of det J = 0',
}


#: Default ``(reject_band, warn_band)`` of ``det_normalized`` (unit-free).
NORMALIZED_BANDS = (0.02, 0.25)


def default_bands(mechanism):
    """Return default ``(reject_band, warn_band)`` of every metric.

    ``det_normalized`` gets :data:`NORMALIZED_BANDS`; ``det_raw`` and
    ``distance``, whose units depend on the geometry, the same fraction of
    their own value at the geometry's home pose (rounded to the nearest 3
    significant digits, which moves a band by at most 0.5 %), so the home
    pose gets the same verdict whichever metric is chosen.

    Returns
    -------
    dict
        ``metric -> (reject_band, warn_band)``.
    """
    e = mechanism.evaluate(mechanism.home_position,
                           mechanism.home_orientation)
    normalized = abs(e.det_normalized)
    out = {'det_normalized': NORMALIZED_BANDS}
    for metric, value in (('det_raw', abs(e.det_j)),
                          ('distance', e.distance)):
        scale = value / normalized if normalized > 0.0 else 0.0
        out[metric] = tuple(float(f'{band * scale:.3g}')
                            for band in NORMALIZED_BANDS)
    return out


@dataclass(frozen=True)
class GuardConfig:
    """The tunable settings; :meth:`validated` checks them together."""

    metric: str = 'det_normalized'
    reject_band: float = 0.02
    warn_band: float = 0.25
    leave_factor: float = 1.2
    mode: str = 'filter'
    on_reject: str = 'drop'
    check_segment: bool = True
    allow_escape: bool = True
    expected_frame_id: str = ''

    def validated(self):
        """Return self, or raise ValueError naming the bad setting."""
        if self.metric not in METRICS:
            raise ValueError(f'metric must be one of {", ".join(METRICS)}, '
                             f'got {self.metric!r}')
        if self.mode not in MODES:
            raise ValueError(f'mode must be one of {", ".join(MODES)}, got '
                             f'{self.mode!r}')
        if self.on_reject not in ON_REJECT:
            raise ValueError(f'on_reject must be one of '
                             f'{", ".join(ON_REJECT)}, got '
                             f'{self.on_reject!r}')
        for name in ('reject_band', 'warn_band', 'leave_factor'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(
                    value):
                raise ValueError(f'{name} must be a finite number, got '
                                 f'{value!r}')
        if self.reject_band < 0.0:
            raise ValueError(f'reject_band must be >= 0, got '
                             f'{self.reject_band}')
        if self.warn_band < self.reject_band:
            raise ValueError(f'warn_band ({self.warn_band}) must be >= '
                             f'reject_band ({self.reject_band})')
        if self.leave_factor < 1.0:
            raise ValueError(f'leave_factor must be >= 1, got '
                             f'{self.leave_factor}')
        return self

    def updated(self, **changes):
        """Return a validated copy with ``changes`` applied (all or nothing)."""
        unknown = set(changes) - set(self.__dataclass_fields__)
        if unknown:
            raise ValueError(f'unknown setting {sorted(unknown)[0]!r}')
        return replace(self, **changes).validated()


@dataclass
class Verdict:
    """The outcome for one pose."""

    verdict: str
    metric: float = math.nan
    reason: str = ''
    evaluation: object = None
    crossing_s: list = field(default_factory=list)
    #: The pose that goes out, ``(position, orientation)`` as tuples of
    #: floats (the command as given, or the held pose), or None; set by
    #: :meth:`Guard.step`.
    forwarded: object = None
    #: True when :attr:`forwarded` is the held pose (``on_reject: hold``).
    held: bool = False
    #: Machine-readable reasons (:data:`CODES`): empty for ``pass`` and
    #: ``flag``, one or more for the rest.  A code is ``family`` or
    #: ``family:detail`` (``invalid:non_finite``); the family is the part
    #: before the colon.
    codes: tuple = ()
    #: Certified lower bound of the admissible part of the step from the
    #: last forwarded pose (limits), where it was computed; for ``clamp``
    #: the fraction of the step that went out.  None otherwise.
    executable_fraction: float = None
    #: True for ``clamp``: :attr:`forwarded` is a pose part way along the
    #: step, not the command.
    clamped: bool = False
    #: The limits not proved at the pose: ``(code, value, bound)`` tuples
    #: (metres, degrees); for ``reject_limits``.
    limits: tuple = ()

    @property
    def accepted(self):
        """Tell whether the verdict accepts the pose (pass, flag, escape)."""
        return self.verdict in ACCEPTED


class Guard:
    """Verdicts for a stream of poses, with the state the stream needs.

    Parameters
    ----------
    mechanism : Mechanism
    config : GuardConfig

    The state is the last accepted pose (position, Rodrigues parameters,
    metric) and the flag state.  Replacing :attr:`config` keeps it: the
    platform is still where it was.
    """

    def __init__(self, mechanism, config=None):
        self.mechanism = mechanism
        self.config = (config or GuardConfig()).validated()
        #: The step certificate, with this guard's own cache.
        self.certificate = StepCertificate(mechanism.polynomial,
                                           mechanism.characteristic_length)
        self.last = None          # PoseEvaluation of the last forwarded pose
        #: The last forwarded command as it was given (what ``hold``
        #: sends again), or None.
        self.last_pose = None
        self.flagged = False

    def step(self, position, orientation, frame_id=None):
        """Judge one command, decide what goes out, and record it.

        The one forwarding policy of the node and ``bag``:

        * an accepted command (``pass``, ``flag``, ``escape``) goes out and
          becomes the last forwarded pose;
        * in ``flag_only`` mode a rejected command that could be evaluated
          goes out too and becomes the last forwarded pose (the platform is
          there now);
        * an invalid command (``reject_invalid``) never goes out, in either
          mode: the guard could not tell where it would send the platform;
        * a command that does not go out goes nowhere with ``on_reject:
          drop``, and the last forwarded pose goes out again
          (:attr:`Verdict.held`) with ``on_reject: hold``;
        * with ``on_reject: clamp`` (filter mode) a rejected command whose
          step has an admissible first part sends the farthest checked pose
          of it instead (verdict ``clamp``, :meth:`_clamp`); with none, or
          an invalid command, the last forwarded pose goes out again (a
          hold, ``executable_fraction`` 0).

        Never raises: the inputs are read as floats first, and any
        exception becomes ``reject_invalid`` with its type in the reason.

        Returns
        -------
        Verdict
            With :attr:`Verdict.forwarded` set.
        """
        try:
            if type(position) is tuple and type(orientation) is tuple:
                pose = position, orientation        # the node's: read once
            else:
                pose = _as_pose(position, orientation)
            if pose is None:
                verdict = Verdict('reject_invalid', reason=(
                    'expected a position of 3 numbers and an orientation of '
                    '4 numbers'), codes=('invalid:shape',))
            else:
                verdict = self.assess(*pose, frame_id)
        except Exception as exc:  # noqa: BLE001 - last resort: one verdict
            verdict = Verdict('reject_invalid', reason=(
                f'internal error ({type(exc).__name__}): {exc}'),
                codes=('invalid:internal',))
        if verdict.accepted or (self.config.mode == 'flag_only'
                                and verdict.evaluation is not None):
            verdict.forwarded = pose
            self.commit(verdict)
            self.last_pose = pose
        elif self.config.on_reject == 'clamp' and self.last is not None:
            clamped = None
            if verdict.evaluation is not None:
                try:
                    clamped = self._clamp(verdict)
                except Exception as exc:  # noqa: BLE001 - a hold instead
                    verdict.reason += (f'; clamp failed ({type(exc).__name__}'
                                       f': {exc}): held')
            if clamped is not None:
                verdict = clamped
            elif self.last_pose is not None:    # a fraction of 0: a hold
                verdict.forwarded = self.last_pose
                verdict.held = True
                verdict.executable_fraction = 0.0
        elif self.config.on_reject == 'hold' and self.last is not None and \
                self.last_pose is not None:
            verdict.forwarded = self.last_pose
            verdict.held = True
        return verdict

    def metric_of(self, evaluation):
        """Return the configured metric of a :class:`PoseEvaluation`."""
        m = self.config.metric
        if m == 'det_normalized':
            return abs(evaluation.det_normalized)
        if m == 'det_raw':
            return abs(evaluation.det_j)
        return evaluation.distance

    def assess(self, position, orientation, frame_id=None):
        """Return the verdict for one pose; the state is not changed.

        ``frame_id`` is checked against ``expected_frame_id`` when both are
        given.  Call :meth:`commit` with the verdict when the pose is
        forwarded.
        """
        expected = self.config.expected_frame_id
        if expected and frame_id is not None and frame_id != expected:
            return Verdict('reject_invalid', reason=(
                f'frame {frame_id!r} is not the expected {expected!r}'),
                codes=('invalid:frame',))
        try:
            e = self.mechanism.evaluate(position, orientation)
        except ValueError as exc:       # RepresentationSingularityError too
            return Verdict('reject_invalid', reason=str(exc), codes=(
                'invalid:' + getattr(exc, 'code', 'value'),))
        cfg = self.config
        metric = self.metric_of(e)
        if not -math.inf < metric < math.inf:          # NaN too
            return Verdict('reject_invalid', metric, (
                f'{cfg.metric} is not finite ({metric}) at the commanded '
                'pose'), codes=('invalid:non_finite_metric',))
        last = self.last
        limits = getattr(self.mechanism, 'limits', None)
        if limits is not None and not limits.empty:
            verdict = self._limits(limits, e, metric, last)
            if verdict is not None:
                return verdict
        unsafe = False
        crossing = []
        codes = ()
        if cfg.check_segment and last is not None:
            check = self.mechanism.check_step(last, e,
                                              certificate=self.certificate)
            if check.status != 'clear':
                unsafe = True
                crossing = [float(check.first)]
                codes = ('crossing:' + check.status,)
        if not e.certain:
            return Verdict('reject_band', metric, (
                f'det J cannot be told from 0 at this pose in floating '
                f'point (|N| = {abs(e.polynomial):.3g} <= rounding bound '
                f'{e.polynomial_error:.3g})'), e, crossing,
                codes=('uncertain',) + codes)
        if metric <= cfg.reject_band:
            if cfg.allow_escape and last is not None and not unsafe and \
                    metric > self.metric_of(last):
                return Verdict('escape', metric, evaluation=e,
                               codes=('escape',))
            return Verdict('reject_band', metric,
                           f'{cfg.metric} {metric:.6g} <= reject_band '
                           f'{cfg.reject_band:.6g}', e, crossing,
                           codes=('band',) + codes)
        if unsafe:
            return Verdict('reject_crossing', metric,
                           _STEP_REASONS[check.status].format(crossing[0]),
                           e, crossing, codes=codes)
        limit = cfg.warn_band * (cfg.leave_factor if self.flagged else 1.0)
        if metric <= limit:
            return Verdict('flag', metric, evaluation=e)
        return Verdict('pass', metric, evaluation=e)

    def _limits(self, limits, e, metric, last):
        """Return ``reject_limits`` when a limit is not proved, else None.

        At the pose (and the step limits from the last forwarded pose),
        then along the segment from it when ``check_segment``.
        """
        previous = None if last is None else (last.t, last.x)
        found = limits.violations(e.t, e.x, previous=previous)
        segment = self.config.check_segment and last is not None
        if found:
            fraction = None
            if segment:
                fraction = limits.check_segment(
                    last.t, last.x, e.t, e.x).executable_fraction
            v = found[0]
            more = f' (and {len(found) - 1} more)' if len(found) > 1 else ''
            return Verdict('reject_limits', metric, (
                f'limit {v.code}: {v.value:.6g} against the bound '
                f'{v.bound:.6g}{more}'), e, codes=tuple(
                    x.code for x in found), executable_fraction=fraction,
                limits=tuple(tuple(x) for x in found))
        if segment:
            check = limits.check_segment(last.t, last.x, e.t, e.x)
            if not check.admissible:
                f = check.executable_fraction
                why = ('the arithmetic overflows' if check.reason
                       else f'{check.stopped_by} is not proved beyond '
                            f's = {f:.6g}')
                return Verdict('reject_limits', metric, (
                    'segment from the last forwarded pose leaves the '
                    f'limits: {why}'), e, [f], codes=(
                        check.stopped_by or 'limits_overflow',),
                    executable_fraction=f)
        return None

    def _clamp(self, verdict):
        """Forward the farthest checked pose along a rejected step, or None.

        The candidate is :func:`fpm_guard.core.limits.clamp_fraction` of
        the step's admissible part (the limits' certified fraction, the
        first unsafe place of the singularity check); a band rejection
        starts one margin short of the command.  Each candidate pose is
        judged by :meth:`assess` from the last forwarded pose like any
        command, and only an accepted one goes out; if the first is not,
        a bisection between the last forwarded pose and it
        (:data:`CLAMP_TRIES` steps) keeps the farthest accepted one.  So
        a clamp never forwards what the unclamped check would reject.
        """
        from fpm_guard.core.rotations import quaternion_from_rodrigues
        last, e = self.last, verdict.evaluation
        f = 1.0
        if verdict.executable_fraction is not None:
            f = min(f, verdict.executable_fraction)
        if verdict.crossing_s:
            f = min(f, min(verdict.crossing_s))
        hi = clamp_fraction(f) if f < 1.0 else clamp_fraction(0.999)
        home = self.mechanism.home_orientation

        def judge(s):
            t, x = interpolate(last.t, last.x, e.t, e.x, s)
            # A unit quaternion (not q_home (x, 1), of norm sqrt(1 + x.x)),
            # so that a reader who takes it as a rotation (the usual matrix
            # formula, Eigen's toRotationMatrix) gets the pose that was
            # judged, not a scaled and sheared one; the verdict is of the
            # quaternion that goes out.
            q = quaternion_from_rodrigues(x, home)
            pose = tuple(map(float, t)), tuple(map(float, q))
            return pose, self.assess(*pose)

        best = None
        if hi > 0.0:
            pose, inner = judge(hi)
            if inner.accepted:
                best = hi, pose, inner
            else:
                lo = 0.0
                for _ in range(CLAMP_TRIES):
                    mid = 0.5 * (lo + hi)
                    pose, inner = judge(mid)
                    if inner.accepted:
                        lo, best = mid, (mid, pose, inner)
                    else:
                        hi = mid
        if best is None:
            return None
        s, pose, inner = best
        self.commit(inner)
        self.last_pose = pose
        return Verdict('clamp', inner.metric, (
            f'{verdict.reason}; clamped to s = {s:.6g} of the step'),
            inner.evaluation, list(verdict.crossing_s), forwarded=pose,
            codes=verdict.codes, executable_fraction=s, clamped=True,
            limits=verdict.limits)

    def reset(self):
        """Forget the last forwarded pose and the flag (a fresh start)."""
        self.last = None
        self.last_pose = None
        self.flagged = False

    def commit(self, verdict):
        """Record a forwarded pose as the platform's last forwarded pose."""
        e = verdict.evaluation
        if e is None:
            return
        self.last = e
        self.last_pose = (e.t, e.q)     # step() keeps the command as given
        self.flagged = verdict.verdict in ('flag', 'escape') or (
            verdict.verdict.startswith('reject'))


def _as_pose(position, orientation):
    """Return the command as tuples of floats, or None if it is not one.

    Read once (an iterator is consumed here, not twice); the lengths are
    :meth:`Mechanism.evaluate`'s to check.
    """
    try:
        return tuple(map(float, position)), tuple(map(float, orientation))
    except (TypeError, ValueError, OverflowError):
        return None
