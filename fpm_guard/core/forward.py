r"""Forward kinematics: the pose from measured leg lengths (numpy only).

Newton iteration on the leg-length equations

.. math::

    f_i(t, R) = |t + R a_i - B_i| - l_i = 0, \qquad i = 1 \dots 6,

from a start pose.  A small motion ``(dt, w)`` (``w`` the rotation vector
in the base frame, ``R' = rot(w) R``) changes leg ``i`` by
``n_i . dt + (r_i x n_i) . w`` with ``n_i = u_i / d_i`` and ``r_i = R a_i``:
the rows of ``D^-1 J^T``, the transpose of the core's Jacobian with its
columns divided by the leg lengths (Di Gregorio, Eq. 5).  Each step solves
``D^-1 J^T (dt; w) = l - d`` and composes the rotation (a unit quaternion
times the increment's, never a sum of components).

Staying on the start's branch.  A 6-6 platform has up to 40 assembly modes
for one set of lengths, separated by ``det J = 0``.  The iteration:

* keeps every accepted iterate on the start's side of ``det J = 0`` (the
  sign of the pivots' product of each step's factorization; an iterate of
  the other sign is rejected and the step halved);
* caps each step (:data:`MAX_TRANSLATION` mechanism sizes,
  :data:`MAX_ROTATION` rad) and halves a step that does not reduce the
  residual (damped Newton);
* and, at the end, proves with the guard's rigorous test
  (:meth:`Mechanism.check_step`: rounding bounds included) that ``det J``
  keeps one strict sign along the straight segment, in position and
  Rodrigues parameters, from the start pose to the answer.

Only then is the answer ``converged``: it is joined to the start by a path
free of singularities.  Otherwise, or when the iteration does not reach
the tolerance within ``max_iterations`` steps, the result says why
(``reason``) and gives no pose.

References
----------
R. Di Gregorio, Singularity-locus expression of a class of parallel
mechanisms, Eqs. (5)-(6).
"""

from dataclasses import dataclass
from dataclasses import field
from functools import cached_property
import math
from operator import sub
import weakref

from fpm_guard.core.batch import step_slopes
from fpm_guard.core.certificate import StepCertificate
from fpm_guard.core.classify import normalized_jacobian
from fpm_guard.core.evaluation import PoseEvaluation
from fpm_guard.core.jacobian import compile_source
from fpm_guard.core.jacobian import det_normalized
from fpm_guard.core.jacobian import elimination_lines
from fpm_guard.core.jacobian import FACTORS
from fpm_guard.core.jacobian import leg_lines
from fpm_guard.core.jacobian import resolve_lines
from fpm_guard.core.jacobian import rotation_lines as _rotation_lines
from fpm_guard.core.mechanism import Mechanism
from fpm_guard.core.polynomial import SingularityPolynomial
from fpm_guard.core.rotations import matrix_from_quaternion
from fpm_guard.core.rotations import normalize_quaternions
from fpm_guard.core.rotations import rodrigues_from_quaternion
import numpy as np

#: Default residual tolerance: this fraction of the mechanism's size
#: (``max(size, characteristic_length)``), metres.
TOLERANCE = 1e-10

#: A bound on the rounding of a computed leg length ``|t + R a - B|``
#: against the exact length at the same pose: this fraction of ``|t|_1 +
#: max |a_i|_1 + max |B_i|_1`` (16 unit roundoffs, for the rotation's
#: entries, the three products and sums, the difference and the root).
#: An answer converges only when its computed residual plus this bound
#: is within the tolerance, so that the exact residual is too.
LEG_ROUNDING = 2.0 ** -49

#: Default bound on the Newton steps (accepted and rejected) of one pose.
MAX_ITERATIONS = 60

#: Largest translation of one step, in mechanism sizes.
MAX_TRANSLATION = 0.5

#: Largest rotation of one step, radians.
MAX_ROTATION = 0.5

#: Halvings of one step before the iteration gives up.
MAX_HALVINGS = 30

#: Distance (mechanism sizes, position plus size times rotation angle)
#: within which a step is solved with a neighbouring iterate's Newton
#: matrix (a chord step); the step's relative error is about the
#: condition number times this over the legs' length.
CHORD_LIMIT = 1e-4

#: Relative slack of the reachability tests (rounding of lengths computed
#: from a valid pose).
REACH_SLACK = 1e-12

#: Relative rounding bound of ``SingularityPolynomial.__call__`` (batched
#: path): monomials of at most 9 factors, a sum of 84 then of 20 products,
#: ``gamma_115 ~ 1.3e-14`` of the same evaluation in absolute values; a
#: margin of about 8.
EVALUATION_ROUNDING = 1e-13

#: Margin of the batched box certificates over the slope bound: the
#: rounding of the six-term sums and of the partials' evaluation (sums of
#: non-negative terms, relative error below ``gamma_115 ~ 1.3e-14``).
SLOPE_MARGIN = 1.001

#: Poses per chunk of :func:`forward_batch` for a recording.
CHUNK = 2048

#: Poses of a recording whose answers are checked together (the proofs'
#: polynomial evaluations amortized over one numpy call each).
BLOCK = 8192

#: Chord iterations of a recording's first pass (a predictor, see
#: :func:`_predict`).
PREDICTOR_ITERATIONS = 12

#: The predictor stops at this many times the tolerance: its answers are
#: only starting points, which must agree with pass 2's answers to
#: :data:`AGREEMENT` times the tolerance.
PREDICTOR_SLACK = 10.0

#: How close (times the tolerance, position plus size times rotation) a
#: pass-1 answer must be to pass 2's answer for the chain to go on.
AGREEMENT = 1e4

_CACHE = weakref.WeakKeyDictionary()

#: :meth:`Mechanism.evaluate` itself: the fused loop evaluates by
#: its generated function (``Mechanism._fused_evaluate``), so it runs only
#: where ``evaluate`` is this one (not overridden by a subclass or on the
#: instance).
_PLAIN_EVALUATE = Mechanism.evaluate

#: The last mechanism's entry of :data:`_CACHE` (a stream calls with one
#: mechanism): ``(weakref.ref(mechanism), _Geometry)``, replaced whole.
_LAST = [None]


class _Geometry:
    """Per-mechanism constants of the forward kinematics, computed once."""

    def __init__(self, mech):
        base = mech.base_points
        plat = mech.platform_points
        self.legs = tuple(zip(map(tuple, plat.tolist()),
                              map(tuple, base.tolist())))
        self.scale = max(mech.size, mech.characteristic_length)
        #: The default tolerance and the iteration's squared bounds (the
        #: expressions of :func:`_iterate`, computed once).
        self.tolerance = TOLERANCE * self.scale
        self.scale2 = self.scale * self.scale
        self.near2 = CHORD_LIMIT * CHORD_LIMIT * self.scale2
        self.move2 = MAX_TRANSLATION ** 2 * self.scale2
        self.turn2 = MAX_ROTATION ** 2
        #: ``max |a_i|_1 + max |B_i|_1``, for :data:`LEG_ROUNDING`.
        self.joint_reach = float(np.max(np.sum(np.abs(plat), axis=1))
                                 + np.max(np.sum(np.abs(base), axis=1)))
        pairs = []
        for i in range(6):
            for j in range(i + 1, 6):
                b = float(np.linalg.norm(base[i] - base[j]))
                c = float(np.linalg.norm(plat[i] - plat[j]))
                pairs.append((i, j, b + c, abs(b - c)))
        self.pairs = tuple(pairs)
        #: Bounds over the pairs for the quick test in :func:`_check`.
        self.least_total = min(p[2] for p in pairs)
        self.largest_gap = max(p[3] for p in pairs)
        self.short = mech.coincidence_tolerance
        home = mech.evaluate(mech.home_position, mech.home_orientation)
        #: Shortest leg at home (the scale of the legs' curvature).
        self.shortest = min(home.lengths)
        #: ``small`` of :func:`_iterate` for the default tolerance (its
        #: expression, computed once).
        self.small = 0.01 * self.tolerance * self.shortest
        self.limit = mech.position_limit
        c = mech.polynomial.coefficients
        e = mech.polynomial.error
        # |N_computed - N| <= bound(|t|, |x|) (see EVALUATION_ROUNDING).
        self.bound = SingularityPolynomial(
            EVALUATION_ROUNDING * np.abs(c) + 1.01 * e)
        #: ``|C| + error``: its partials at ``|v|`` bound ``|dN/dv|``.
        self.absolute = SingularityPolynomial(np.abs(c) + e)
        #: The Newton step of one pose, compiled for these joint centres.
        self.step = _compile(_step_source(self.legs), 'step')
        #: A chord step (an earlier step's factorization).
        self.chord = _compile(_chord_source(self.legs), 'chord')
        #: :func:`_iterate`'s loop on these two kernels' lines, while each
        #: step is taken whole (:func:`_track_source`), compiled on the
        #: first single pose (:meth:`fused`).  Used only with the kernels
        #: it was written with: where ``step`` or ``chord`` is replaced
        #: (instrumented), :func:`_iterate` calls them.
        self.track = None
        self.kernels = (self.step, self.chord)
        #: ``a_i``'s components as three (6, 1) columns.
        self.platform_columns = tuple(
            np.ascontiguousarray(plat[:, j])[:, None] for j in range(3))
        #: ``B_i`` as (3, 6, 1): component, leg, pose.
        self.base_columns = np.ascontiguousarray(base.T)[:, :, None]
        #: The box certificate of :meth:`Mechanism.check_step` with its
        #: own cache of box bounds (the forward kinematics' own, shared by
        #: no guard): a box is kept while the next segments fit in it.
        #: Its cache is one tuple, replaced whole, so concurrent callers
        #: see an old or a new box, never half of one.
        self.certificate = StepCertificate(mech.polynomial,
                                           mech.characteristic_length)

    def fused(self):
        """Return :attr:`track`, compiled on the first call (5 ms)."""
        if self.track is None:
            self.track = _compile(_track_source(
                self.legs, self.scale2, self.near2, self.move2, self.turn2),
                'track')
        return self.track


def _geometry(mech):
    last = _LAST[0]             # (weak reference, geometry): one lookup
    if last is not None and last[0]() is mech:
        return last[1]
    geo = _CACHE.get(mech)
    if geo is None:
        geo = _CACHE[mech] = _Geometry(mech)
    _LAST[0] = (weakref.ref(mech), geo)
    return geo


# -- input ------------------------------------------------------------------

def _limits(limits, name='limits'):
    """``(lower, upper)`` stroke limits as two lists of 6 floats, or None."""
    if limits is None:
        return None
    try:
        lower, upper = limits
        lo = np.broadcast_to(np.asarray(lower, dtype=float), (6,))
        hi = np.broadcast_to(np.asarray(upper, dtype=float), (6,))
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f'{name}: expected (lower, upper), each one number '
                         'or 6 numbers') from None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
            and np.all(lo <= hi)):
        raise ValueError(f'{name}: expected finite lower <= upper')
    return lo.tolist(), hi.tolist()


def check_lengths(mechanism, lengths, limits=None):
    r"""Check six leg lengths; return them as a list of floats.

    Necessary conditions for a pose to exist: for every pair of legs
    ``i, j`` the closed chain ``B_i P_i P_j B_j`` has sides ``l_i``,
    ``c = |a_i - a_j|`` (fixed on the platform), ``l_j`` and
    ``b = |B_i - B_j|``, and no side of a closed polygon is longer than
    the sum of the others:

    .. math::

        |l_i - l_j| \le b + c, \qquad l_i + l_j \ge |b - c|

    (the two other inequalities, ``b <= c + l_i + l_j`` and
    ``c <= b + l_i + l_j``, are the second one).  With coincident joints
    (``c = 0`` or ``b = 0``) these are the triangle inequalities.  They are
    necessary, not sufficient.

    Parameters
    ----------
    mechanism : Mechanism
    lengths : array-like, shape (6,)
        Leg lengths ``|P_i - B_i|``, metres.
    limits : (array-like, array-like), optional
        Stroke limits ``(lower, upper)``, each one number or six.

    Returns
    -------
    list of 6 floats

    Raises
    ------
    ValueError
        Wrong count, a non-finite or non-positive length, a length outside
        the strokes, or lengths that no pose can reach; the message names
        the legs.
    """
    geo = _geometry(mechanism)
    return _check(geo, lengths, _limits(limits))


def _check(geo, lengths, limits):
    try:
        out = list(map(float, lengths))
    except TypeError:
        raise ValueError('lengths: expected 6 numbers, got '
                         f'{type(lengths).__name__}') from None
    except ValueError:
        raise ValueError('lengths: expected 6 numbers') from None
    except OverflowError:
        raise ValueError('lengths: a number too large for a float') from None
    if len(out) != 6:
        raise ValueError(f'lengths: expected 6 leg lengths, got {len(out)}')
    l0, l1, l2, l3, l4, l5 = out
    short, limit = geo.short, geo.limit
    # Each leg finite, above the coincidence tolerance and in range (NaN
    # fails every comparison): the legs one at a time only when one is
    # not, for the message.
    if not (short < l0 <= limit and short < l1 <= limit
            and short < l2 <= limit and short < l3 <= limit
            and short < l4 <= limit and short < l5 <= limit):
        _check_each(geo, out)
    if limits is not None:
        for i, (v, lo, hi) in enumerate(zip(out, *limits)):
            if not lo <= v <= hi:
                raise ValueError(f'lengths: leg {i + 1} is {v:.6g} m, '
                                 f'outside its stroke [{lo:.6g}, {hi:.6g}] m')
    # Quick test, sufficient for every pair (rounding is monotonic and the
    # slack is not negative): |l_i - l_j| <= max - min <= the least b + c,
    # and l_i + l_j >= 2 min >= the largest |b - c|.
    low, high = min(out), max(out)
    if high - low <= geo.least_total and low + low >= geo.largest_gap:
        return out
    _check_pairs(geo, out)
    return out


def _check_each(geo, out):
    """Raise the error of the first leg not finite, too short or too long."""
    for i, v in enumerate(out):
        if not math.isfinite(v):
            raise ValueError(f'lengths: leg {i + 1} is {v}: expected a finite '
                             'number')
        if not v > geo.short:
            raise ValueError(f'lengths: leg {i + 1} is {v:.6g} m: expected a '
                             f'positive length (> {geo.short:.3g} m)')
        if v > geo.limit:
            raise ValueError(f'lengths: leg {i + 1} is {v:.6g} m, beyond '
                             f'{geo.limit:.3g} m (out of range)')


def _check_pairs(geo, out):
    """Raise the error of the first pair of legs that no pose reaches."""
    for i, j, total, gap in geo.pairs:
        li, lj = out[i], out[j]
        slack = REACH_SLACK * (total + li + lj)
        if abs(li - lj) > total + slack:
            raise ValueError(
                f'lengths: legs {i + 1} and {j + 1} differ by '
                f'{abs(li - lj):.6g} m, more than |B_{i + 1} - B_{j + 1}| + '
                f'|a_{i + 1} - a_{j + 1}| = {total:.6g} m: no pose reaches '
                'them')
        if li + lj < gap - slack:
            raise ValueError(
                f'lengths: legs {i + 1} and {j + 1} sum to {li + lj:.6g} m, '
                f'less than ||B_{i + 1} - B_{j + 1}| - |a_{i + 1} - '
                f'a_{j + 1}|| = {gap:.6g} m: no pose reaches them')


# -- results ----------------------------------------------------------------

def _condition(mech, position, orientation):
    """``(cond_2(J_n), sigma_min(J_n))`` at a pose (numpy SVD)."""
    t = np.asarray(position, dtype=float)
    p = mech.points(t, orientation)
    jn = normalized_jacobian(p, mech.base_points, t,
                             mech.characteristic_length)
    s = np.linalg.svd(jn, compute_uv=False)
    low = s[..., -1]
    with np.errstate(divide='ignore'):
        return s[..., 0] / low, low


@dataclass
class ForwardResult:
    """The answer of :func:`forward` for one pose.

    ``position`` and ``orientation`` (``(qx, qy, qz, qw)``) are None unless
    ``converged``.  ``residual`` (metres, the largest ``|d_i - l_i|``) and
    ``det_normalized`` are those of the answer, or of the last iterate when
    it failed (NaN when there is none).  ``condition`` (the condition number
    of ``J_n``, which grows without bound as the pose nears ``det J = 0``)
    and ``min_singular_value`` (of ``J_n``) are computed on first access.
    """

    mechanism: object = field(repr=False)
    position: tuple
    orientation: tuple
    converged: bool
    iterations: int
    residual: float
    det_normalized: float
    reason: str = None
    #: The solution's :class:`PoseEvaluation` (converged only): pass the
    #: result as the next call's ``near`` to skip evaluating the start.
    evaluation: object = field(default=None, repr=False)
    #: ``(position, orientation)`` of the last iterate, for diagnosis.
    last: tuple = field(default=None, repr=False)
    #: The last Newton matrix's factorization and its pose (converged
    #: only): the next call's first step reuses it while near.
    factors: tuple = field(default=None, repr=False)

    @cached_property
    def _svd(self):
        pose = (self.position, self.orientation) if self.converged \
            else self.last
        if pose is None:
            return math.nan, math.nan
        cond, low = _condition(self.mechanism, *pose)
        return float(cond), float(low)

    @property
    def condition(self):
        """Condition number ``sigma_max / sigma_min`` of ``J_n``."""
        return self._svd[0]

    @property
    def min_singular_value(self):
        """Smallest singular value of ``J_n``."""
        return self._svd[1]

    def as_dict(self):
        """Plain types for JSON (non-finite figures as None)."""
        def num(v):
            return v if math.isfinite(v) else None
        return {
            'position': None if self.position is None
            else list(self.position),
            'orientation': None if self.orientation is None
            else list(self.orientation),
            'converged': bool(self.converged),
            'iterations': int(self.iterations),
            'residual': num(self.residual),
            'det_normalized': num(self.det_normalized),
            'condition': num(self.condition),
            'reason': self.reason,
        }


# -- one pose, plain floats ---------------------------------------------------
#
# The Newton step of one pose is Python arithmetic on plain floats (numpy's
# per-call overhead is larger than the work on 42 numbers), written out by
# a code generator: every loop unrolled, every matrix entry a local
# variable, the joint centres as literals (``repr`` of a float reads back
# exactly).  Compiled once per mechanism, on first use.

def _solve_source():
    """Source of ``solve(m)``: a 6x7 augmented system, ``(x, det)``."""
    lines = ['def solve(m):']

    def add(line):
        lines.append('    ' + line)
    add('(' + ', '.join(f'a{i}{j}' for i in range(6) for j in range(7))
        + ',) = [v for row in m for v in row]')
    elimination_lines(add, 'return None, 0.0')
    add('return [x0, x1, x2, x3, x4, x5], det')
    return '\n'.join(lines) + '\n'


def _pose_lines(add):
    """Emit the pose's locals: ``t1 .. t3``, ``R``'s ``r00 .. r22``, ``l0 .. l5``."""
    add('t1, t2, t3 = t')
    add('x, y, z, w = q')
    _rotation_lines(add)
    add('l0, l1, l2, l3, l4, l5 = target')


def _row_lines(add, legs, fail, summary=True):
    """Emit the Newton system's rows ``a{i}0 .. a{i}6`` and its residual.

    The rows ``(n_i, r_i x n_i)`` of ``D^-1 J^T`` with ``e_i = l_i - d_i``
    as column 6, then (``summary``) ``norm = sum e_i^2`` and ``worst =
    max |e_i|``; ``fail`` is run at a leg of zero length.
    """
    for i, leg in enumerate(legs):
        leg_lines(add, leg)
        add('d = sqrt(ux * ux + uy * uy + uz * uz)')
        add('if d == 0.0:')
        add(f'    {fail}')
        ux, uy, uz = f'a{i}0', f'a{i}1', f'a{i}2'       # n_i = u_i / d_i
        add(f'{ux} = ux / d')
        add(f'{uy} = uy / d')
        add(f'{uz} = uz / d')
        add(f'a{i}3 = py * {uz} - pz * {uy}')
        add(f'a{i}4 = pz * {ux} - px * {uz}')
        add(f'a{i}5 = px * {uy} - py * {ux}')
        add(f'a{i}6 = l{i} - d')
    if summary:
        add('norm = ' + ' + '.join(f'a{i}6 * a{i}6' for i in range(6)))
        add('worst = max(' + ', '.join(f'abs(a{i}6)' for i in range(6))
            + ')')


def _residual_lines(add, legs, summary=True):
    """Emit a chord step's residual ``b0 .. b5``, ``norm`` and ``worst``.

    The bits of :func:`_row_lines`' ``e_i``, ``norm`` and ``worst`` (those
    two only with ``summary``).
    """
    for i, leg in enumerate(legs):
        leg_lines(add, leg)
        add(f'b{i} = l{i} - sqrt(ux * ux + uy * uy + uz * uz)')
    if summary:
        add('norm = ' + ' + '.join(f'b{i} * b{i}' for i in range(6)))
        add('worst = max(' + ', '.join(f'abs(b{i})' for i in range(6))
            + ')')


def _step_source(legs):
    """Source of ``step(t, q, target, tol)``: one Newton step of one pose.

    At the pose ``(t, q)`` (``q`` a unit quaternion): the rows
    ``(n_i, r_i x n_i)`` of ``D^-1 J^T`` with the right-hand side
    ``e_i = l_i - d_i``, ``norm = sum e_i^2`` and ``worst = max |e_i|``;
    when ``worst > tol``, the solution of the system and the determinant
    of its matrix.  Returns ``(norm, worst, step, det, factors)``:
    ``step``, ``det`` and ``factors`` None at a leg of zero length
    (``norm = worst = inf``) or when ``worst <= tol`` (not solved);
    ``step`` and ``factors`` None and ``det`` 0.0 at a zero pivot column;
    else ``factors`` the factorization (:data:`FACTORS`).
    """
    lines = ['def step(t, q, target, tol):']

    def add(line):
        lines.append('    ' + line)
    _pose_lines(add)
    _row_lines(add, legs, 'return inf, inf, None, None, None')
    add('if worst <= tol:')
    add('    return norm, worst, None, None, None')
    elimination_lines(add, 'return norm, worst, None, 0.0, None',
                      record=True)
    add('return norm, worst, (x0, x1, x2, x3, x4, x5), det, ('
        + ', '.join(FACTORS) + ')')
    return '\n'.join(lines) + '\n'


def _chord_source(legs):
    """Source of ``chord(t, q, target, tol, factors)``: a chord step.

    The residual of the pose as :func:`_step_source` computes it (the same
    bits), then, when ``worst > tol``, the step solved with a factorization
    recorded by an earlier step (``factors``, :data:`FACTORS`) instead of
    a new one: ``(norm, worst, step, det)``, ``det`` the factorization's.
    """
    lines = ['def chord(t, q, target, tol, factors):']

    def add(line):
        lines.append('    ' + line)
    _pose_lines(add)
    _residual_lines(add, legs)
    add('if worst <= tol:')
    add('    return norm, worst, None, None')
    add('(' + ', '.join(FACTORS) + ',) = factors')
    resolve_lines(add)
    add('return norm, worst, (x0, x1, x2, x3, x4, x5), det')
    return '\n'.join(lines) + '\n'


def _worst_lines(add, names, out='worst'):
    """Emit ``out = max(abs(e) for e in names)`` without calls.

    The comparisons of ``max`` in its order (the first of equal values,
    a NaN kept only in first place), and ``|e|`` as ``e if e >= 0.0 else
    -e``: the bits of ``abs`` for every ``e`` but -0.0 (a residual ``l -
    d`` or ``d - l`` with ``l > 0`` and ``d >= 0`` is +0.0 where it is
    zero) and the sign of a NaN (which every comparison ignores).
    """
    first, *rest = names
    add(f'{out} = {first} if {first} >= 0.0 else -{first}')
    for e in rest:
        add(f'v = {e} if {e} >= 0.0 else -{e}')
        add(f'if v > {out}:')
        add(f'    {out} = v')


def _track_source(legs, scale2, near2, move2, turn2):
    """Source of ``track(...)``: :func:`_iterate`'s loop in one function.

    ``track(start, target, tol, lu, positive, small, limit, evaluate,
    mech)``
    runs the iteration of :func:`_iterate` (chord steps allowed) from the
    start (a :class:`PoseEvaluation`, ``start.t``, ``start.q``) with the
    last factorization ``lu`` (``(factors, t, q)`` or None), on the lines
    of :func:`_step_source` and :func:`_chord_source` (so their bits), as
    long as every step is taken whole: each accepted at once (the start's
    sign of ``det``, a falling residual), none capped, the first iterate
    within ``tol`` within it by its evaluation (``evaluate(mech, t, q,
    True)``: the mechanism's generated function, which
    :meth:`Mechanism.evaluate` runs, given tuples of floats; any error it
    raises hands the pose back to :func:`_iterate` and so to
    :meth:`Mechanism.evaluate`'s own message), at most ``limit`` steps.
    It returns ``(end, iterations, residual, t, q, lu, chorded)``
    (``chorded``: a chord step was taken) as :func:`_iterate` hands them
    to :func:`_conclude`; or None wherever :func:`_iterate` would do
    anything else (halve a step, cap it, redo a chord step as a Newton
    step, give up, ...): then :func:`_iterate` runs from the start.

    At the start, a chord step takes the leg lengths ``start.lengths``:
    :meth:`Mechanism.evaluate` computes them from ``start.t`` and
    ``R(start.q)`` with the same lines
    (:func:`fpm_guard.core.jacobian.leg_lines`, tested), so they are the
    bits the chord step would compute.  ``scale2 ..
    turn2``: the :class:`_Geometry` bounds, as literals.
    """
    lines = ['def track(start, target, tol, lu, positive, small, limit, '
             'evaluate, mech):']

    def emit(indent):
        return lambda line: lines.append(' ' * indent + line)
    add, body, inner = emit(4), emit(8), emit(12)
    add('t1, t2, t3 = start.t')
    add('x, y, z, w = start.q')
    add('l0, l1, l2, l3, l4, l5 = target')
    add('have = lu is not None      # a factorization: lu[0] and its pose')
    add('loaded = False             # lu[0] in the locals of FACTORS')
    add('if have:')
    add('    (lx, ly, lz), (la, lb, lc, ld) = lu[1], lu[2]')
    add('chorded = False')
    add("last = None                # the last accepted iterate's norm")
    add('it = 0')
    add('while True:')
    # the chord test of _iterate, its expression (8 scale2 a literal;
    # abs and min written out: the same comparisons, and 1.0 - m is the
    # same for m = -0.0 as for 0.0)
    body('near = False')
    body('if have:')
    body('    dx, dy, dz = t1 - lx, t2 - ly, t3 - lz')
    body('    dot = x * la + y * lb + z * lc + w * ld')
    body('    if not dot >= 0.0:')
    body('        dot = -dot')
    body('    if 1.0 < dot:')
    body('        dot = 1.0')
    body('    near = dx * dx + dy * dy + dz * dz + '
         f'{8.0 * scale2!r} * (1.0 - dot) <= {near2!r}')
    body('if near:')
    inner('chorded = True')
    inner('if it:')
    for line in _lines_of(_rotation_lines):
        inner('    ' + line)
    for line in _lines_of(lambda a: _residual_lines(a, legs, False)):
        inner('    ' + line)
    inner('else:                    # at the start: its own leg lengths')
    inner('    d0, d1, d2, d3, d4, d5 = start.lengths')
    for i in range(6):
        inner(f'    b{i} = l{i} - d{i}')
    inner('norm = ' + ' + '.join(f'b{i} * b{i}' for i in range(6)))
    for line in _lines_of(lambda a: _worst_lines(
            a, [f'b{i}' for i in range(6)])):
        inner(line)
    body('else:')
    for line in _lines_of(_rotation_lines):
        inner(line)
    for line in _lines_of(lambda a: _row_lines(a, legs, 'return None',
                                               False)):
        inner(line)
    inner('norm = ' + ' + '.join(f'a{i}6 * a{i}6' for i in range(6)))
    for line in _lines_of(lambda a: _worst_lines(
            a, [f'a{i}6' for i in range(6)])):
        inner(line)
    body('if worst <= tol:')
    _answer_lines(body, 'return None        # the step is needed after all')
    body('if it >= limit:')
    body('    return None')
    body('if near:')
    inner('if not loaded:')
    inner('    (' + ', '.join(FACTORS) + ',) = lu[0]')
    inner('    loaded = True')
    for line in _lines_of(resolve_lines):
        inner(line)
    body('else:')
    for line in _lines_of(lambda a: elimination_lines(
            a, 'return None', record=True)):
        inner(line)
    # The factorization is now in the locals, for the chord steps (a
    # Newton branch overwrites its rows only to solve anew, or to stop).
    inner('have = loaded = True')
    inner('lx, ly, lz, la, lb, lc, ld = t1, t2, t3, x, y, z, w')
    inner('lu = ((' + ', '.join(FACTORS) + '), (lx, ly, lz), '
          '(la, lb, lc, ld))')
    body('if (det > 0.0) != positive or not (last is None or norm < last):')
    body('    return None')
    body('last = norm')
    body('move = x0 * x0 + x1 * x1 + x2 * x2')
    body('turn = x3 * x3 + x4 * x4 + x5 * x5')
    body(f'if move > {move2!r} or turn > {turn2!r}:')
    body('    return None')
    body(f'tiny = move + turn * {scale2!r} <= small')
    # _iterate's step with lam = 1.0, its expressions (1.0 * s is s, and
    # 0.5 * 1.0 * s is 0.5 * s, bit for bit)
    body('t1, t2, t3 = t1 + x0, t2 + x1, t3 + x2')
    body('hx, hy, hz = 0.5 * x3, 0.5 * x4, 0.5 * x5')
    body('nx = x + hx * w + hy * z - hz * y')
    body('ny = y + hy * w + hz * x - hx * z')
    body('nz = z + hz * w + hx * y - hy * x')
    body('nw = w - hx * x - hy * y - hz * z')
    body('n = sqrt(nx * nx + ny * ny + nz * nz + nw * nw)')
    body('x, y, z, w = nx / n, ny / n, nz / n, nw / n')
    body('it += 1')
    body('if tiny:')
    _answer_lines(body, 'continue')
    add('return end, it, residual, (t1, t2, t3), (x, y, z, w), lu, chorded')
    return '\n'.join(lines) + '\n'


def _answer_lines(add, otherwise):
    """Emit the evaluation of the iterate and its residual (indented once).

    ``break`` where the residual is within ``tol``, ``otherwise`` where it
    is not, ``return None`` where :meth:`Mechanism.evaluate` refuses the
    pose.  The residual ``max |d_i - l_i|`` written out
    (:func:`_worst_lines`).
    """
    add('    try:')
    add('        end = evaluate(mech, (t1, t2, t3), (x, y, z, w), True)')
    add('    except ValueError:')
    add('        return None')
    add('    d0, d1, d2, d3, d4, d5 = end.lengths')
    for i in range(6):
        add(f'    e{i} = d{i} - l{i}')
    for line in _lines_of(lambda a: _worst_lines(
            a, [f'e{i}' for i in range(6)], 'residual')):
        add('    ' + line)
    add('    if not residual <= tol:')
    add(f'        {otherwise}')
    add('    break')


def _lines_of(emit):
    """Return the lines that ``emit(add)`` emits, as a list."""
    out = []
    emit(out.append)
    return out


def _compile(source, name):
    return compile_source(source, name, {'sqrt': math.sqrt, 'inf': math.inf,
                                         'sub': sub})


_SOLVE = []


def solve6(matrix):
    """Solve a 6x7 augmented system ``[A | b]`` in plain floats.

    Gaussian elimination with partial pivoting, unrolled (the single-pose
    Newton step's own elimination,
    :func:`fpm_guard.core.jacobian.elimination_lines`).

    Parameters
    ----------
    matrix : 6 sequences of 7 floats
        The rows of ``A`` with ``b`` appended.

    Returns
    -------
    (list of 6 floats or None, float)
        ``x`` with ``A x = b`` (None at a zero pivot column) and ``det A``
        as the product of the pivots with the permutation's sign (0.0 at
        a zero pivot column).
    """
    if not _SOLVE:
        _SOLVE.append(_compile(_solve_source(), 'solve'))
    return _SOLVE[0](matrix)


def _apply(t, q, step, lam):
    """Pose moved by ``lam * step``: position added, rotation composed."""
    t = (t[0] + lam * step[0], t[1] + lam * step[1], t[2] + lam * step[2])
    # Increment quaternion (w / 2, 1), normalized (a Cayley rotation, the
    # rotation vector to first order), times q on the left (base frame).
    hx, hy, hz = 0.5 * lam * step[3], 0.5 * lam * step[4], 0.5 * lam * step[5]
    x, y, z, w = q
    nx = x + hx * w + hy * z - hz * y
    ny = y + hy * w + hz * x - hx * z
    nz = z + hz * w + hx * y - hy * x
    nw = w - hx * x - hy * y - hz * z
    norm = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    return t, (nx / norm, ny / norm, nz / norm, nw / norm)


def _start(mechanism, near):
    """Evaluate the start pose (default: home) as a PoseEvaluation."""
    if near is None:
        return mechanism.evaluate(mechanism.home_position,
                                  mechanism.home_orientation)
    if isinstance(near, ForwardResult):
        if not near.converged:
            raise ValueError('near: a ForwardResult that did not converge '
                             'has no pose')
        if _own_evaluation(mechanism, near):
            return near.evaluation
        return mechanism.evaluate(near.position, near.orientation)
    if isinstance(near, PoseEvaluation):
        if near.mechanism is mechanism:
            return near                 # a PoseEvaluation of this mechanism
        return mechanism.evaluate(near.t, near.q)
    try:
        position, orientation = near
    except (TypeError, ValueError):
        raise ValueError('near: expected (position, orientation)') from None
    return mechanism.evaluate(position, orientation)


def _own_evaluation(mechanism, near):
    """Tell whether ``near.evaluation`` is the pose ``near`` reports.

    A :class:`ForwardResult` made by :func:`_conclude` holds its answer's
    evaluation, of this mechanism, with ``position`` and ``orientation``
    its very ``t`` and ``q``; one whose pose was replaced since
    (``dataclasses.replace``, an assignment), or that holds another
    mechanism's evaluation, is evaluated again.
    """
    ev = near.evaluation
    return ev is not None and near.mechanism is mechanism and \
        ev.mechanism is mechanism and ev.t is near.position and \
        ev.q is near.orientation


def _evaluate(mech, t, q):
    """``mech.evaluate(t, q)``, or why the pose cannot be evaluated."""
    try:
        return mech.evaluate(t, q)
    except ValueError as e:        # a half turn from home, a zero leg, ...
        return f'the solution cannot be evaluated: {e}'


def _failure(mech, iterations, reason, residual=math.nan, det_n=math.nan,
             last=None):
    return ForwardResult(mech, None, None, False, iterations, residual,
                         det_n, reason, None, last)


def forward(mechanism, lengths, near=None, tolerance=None,
            max_iterations=MAX_ITERATIONS, limits=None):
    """Pose of the platform from its six leg lengths, on the start's branch.

    Parameters
    ----------
    mechanism : Mechanism
    lengths : array-like, shape (6,)
        Measured leg lengths ``|P_i - B_i|``, metres.
    near : (array-like (3,), array-like (4,)) or ForwardResult, optional
        Start pose ``(position, orientation)`` (``(qx, qy, qz, qw)``), the
        last known one; default home.  A converged :class:`ForwardResult`
        (or a :class:`PoseEvaluation`) is used as it is, without
        re-evaluating it: the fast way to track a stream.
    tolerance : float, optional
        Largest accepted ``|d_i - l_i|``, metres; default
        :data:`TOLERANCE` times the mechanism's size.
    max_iterations : int
        Newton steps (accepted or halved) before giving up.
    limits : (lower, upper), optional
        Stroke limits, each one number or six (metres).

    Returns
    -------
    ForwardResult
        ``converged`` only when the residual is within ``tolerance`` and
        ``det J`` is proved to keep the start's strict sign along the
        straight segment (in position and Rodrigues parameters) from the
        start to the answer; otherwise ``reason`` says why.

    Raises
    ------
    ValueError
        Bad lengths (see :func:`check_lengths`), a bad start pose, a bad
        tolerance.

    >>> from fpm_guard.core import Mechanism
    >>> m = Mechanism.from_file()
    >>> r = forward(m, m.evaluate([0.01, 0.0, 0.31], [0, 0, 0.05, 1]).lengths)
    >>> r.converged, [round(v, 9) for v in r.position]
    (True, [0.01, 0.0, 0.31])
    """
    geo = _geometry(mechanism)
    target = _check(geo, lengths,
                    None if limits is None else _limits(limits))
    tol = geo.tolerance if tolerance is None else _tolerance(geo, tolerance)
    # tracking: _own_evaluation written out (one call fewer a pose)
    if type(near) is ForwardResult and near.converged and \
            near.mechanism is mechanism and \
            (start := near.evaluation) is not None and \
            start.mechanism is mechanism and start.t is near.position and \
            start.q is near.orientation:
        factors = near.factors
    else:
        start = _start(mechanism, near)
        factors = near.factors if isinstance(near, ForwardResult) and \
            near.mechanism is mechanism else None
    limit = max_iterations if type(max_iterations) is int and \
        max_iterations >= 0 else _iterations(max_iterations)
    if start.certain and geo.kernels[0] is geo.step and \
            geo.kernels[1] is geo.chord and \
            type(mechanism).evaluate is _PLAIN_EVALUATE and \
            'evaluate' not in mechanism.__dict__:
        # The common case in one generated function (the same bits as
        # _iterate, which it leaves to wherever it would branch off).
        positive = start.polynomial > 0.0
        track = geo.track or geo.fused()
        out = track(start, target, tol, factors, positive,
                    geo.small if tol == geo.tolerance
                    else 0.01 * tol * geo.shortest, limit,
                    mechanism._fused_evaluate
                    or mechanism._compile_evaluate(), mechanism)
        if out is not None:
            end, it, residual, t, q, lu, chorded = out
            result = _conclude(mechanism, geo, target, start, positive, end,
                               it, residual, (t, q), lu, tol)
            if result.converged or not chorded:
                return result
            return _iterate(mechanism, geo, target, start, tol, limit, None,
                            None)
    return _reference(mechanism, geo, target, start, tol, limit, factors)


def _tolerance(geo, tolerance):
    if tolerance is None:
        return geo.tolerance
    try:
        tol = float(tolerance)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f'tolerance: expected a positive number, got '
                         f'{tolerance!r}') from None
    if not tol > 0.0 or not math.isfinite(tol):
        raise ValueError(f'tolerance: expected a positive number, got '
                         f'{tolerance!r}')
    return tol


def _iterations(max_iterations):
    """``max_iterations`` as an int >= 0, or a ValueError that names it."""
    try:
        limit = int(max_iterations)
        whole = limit == max_iterations
    except (TypeError, ValueError, OverflowError):
        whole = False
    if not whole or limit < 0:
        raise ValueError('max_iterations: expected a whole number >= 0, got '
                         f'{max_iterations!r}')
    return limit


def _reference(mech, geo, target, start, tol, max_iterations, factors):
    """Run :func:`forward`'s iteration without the fused loop (``geo.track``).

    :func:`_iterate` with chord steps, and where it took one and did not
    converge, again with Newton steps only.
    """
    trace = []
    result = _iterate(mech, geo, target, start, tol, max_iterations, factors,
                      trace)
    if trace and not result.converged:
        # A chord step's matrix is a neighbour's, and so is its sign of
        # det J: next to the locus it can step across, where the proof
        # then refuses the answer.  Newton steps only, then, as if no
        # factorization had been kept.
        result = _iterate(mech, geo, target, start, tol, max_iterations,
                          None, None)
    return result


def _iterate(mech, geo, target, start, tol, max_iterations, factors,
             trace):
    """Run :func:`_forward`'s iteration.

    ``trace``: a list that records each chord step taken, or None for
    Newton steps only.

    One place solves at the iterate ``(t, q)`` (a chord step or a Newton
    step, see below), with the bound ``bound``: ``tol`` (the kernels return
    before solving at an iterate within it), or -1.0 (solved whatever the
    residual, after the answer's own evaluation found it not within tol
    after all).
    """
    if not start.certain:
        return _failure(mech, 0, 'the start pose cannot be told from '
                        'det J = 0: its branch is unknown')
    positive = start.polynomial > 0.0
    kernel, chord = geo.step, geo.chord
    # A step this small (squared, position plus L times rotation) leaves a
    # residual far below tol (the legs' curvature is about 1 / d): its end
    # is evaluated at once, and its residual checked there.
    small = 0.01 * tol * geo.shortest
    scale2 = geo.scale2
    near2 = geo.near2
    move2, turn2 = geo.move2, geo.turn2
    # The last factorization: (factors, t, q).  At an iterate within
    # CHORD_LIMIT sizes of its pose, the step is solved with it (a chord
    # step: the residual is the iterate's own, only the matrix is a
    # neighbour's); a chord step that is not accepted is solved again
    # with the iterate's own factorization (a Newton step).
    lu = factors
    t, q = start.t, start.q
    bound = tol
    base = None             # last accepted iterate: (t, q, step, norm)
    lam = 1.0
    halvings = 0
    it = 0
    while True:
        chorded = False
        if lu is not None and trace is not None:
            (x, y, z), (a, b, c, d) = lu[1], lu[2]
            dx, dy, dz = t[0] - x, t[1] - y, t[2] - z
            dot = abs(q[0] * a + q[1] * b + q[2] * c + q[3] * d)
            # 8 (1 - |cos(angle / 2)|) ~ angle^2
            if dx * dx + dy * dy + dz * dz + 8.0 * scale2 * (
                    1.0 - min(dot, 1.0)) <= near2:
                trace.append(True)
                norm, worst, step, det = chord(t, q, target, bound, lu[0])
                chorded = True
        if not chorded:
            norm, worst, step, det, f = kernel(t, q, target, bound)
            if f is not None:
                lu = (f, t, q)
        if bound > 0.0 and worst <= tol:
            try:
                end = mech.evaluate(t, q)
            except ValueError as e:     # a half turn from home, a zero leg
                return _failure(mech, it, 'the solution cannot be '
                                f'evaluated: {e}', worst, math.nan, (t, q))
            residual = max(map(abs, map(sub, end.lengths, target)))
            if residual <= tol:
                break
            # Not within tol after all: the step is needed.
            bound = -1.0
            continue
        if it >= max_iterations:
            return _failure(mech, it, f'no convergence in {it} iterations '
                            f'(residual {worst:.3g} m)', worst, math.nan,
                            (t, q))
        ok = step is not None and (det > 0.0) == positive and (
            base is None or norm < base[3])
        if not ok and chorded:
            norm, worst, step, det, f = kernel(t, q, target, -1.0)
            if f is not None:
                lu = (f, t, q)
            ok = step is not None and (det > 0.0) == positive and (
                base is None or norm < base[3])
        tiny = False
        if ok:
            # Cap the step (a trust region): translation and rotation.
            s0, s1, s2, s3, s4, s5 = step
            move = s0 * s0 + s1 * s1 + s2 * s2
            turn = s3 * s3 + s4 * s4 + s5 * s5
            lam = 1.0
            if move > move2 or turn > turn2:
                # (a bound not exceeded may be 0: no cap from it)
                lam = min(MAX_TRANSLATION * geo.scale / math.sqrt(move)
                          if move > move2 else 1.0,
                          MAX_ROTATION / math.sqrt(turn)
                          if turn > turn2 else 1.0)
            tiny = lam == 1.0 and move + turn * scale2 <= small
            base = (t, q, step, norm)
            halvings = 0
        else:
            if base is None:
                reason = ('a leg of zero length at the start pose'
                          if det is None else 'the Jacobian is singular at '
                          'the start pose')
                return _failure(mech, it, reason, worst, math.nan, (t, q))
            halvings += 1
            lam *= 0.5
            if halvings > MAX_HALVINGS:
                return _failure(
                    mech, it, "no step keeps the iteration on the start's "
                    'side of det J = 0 and reduces the residual (residual '
                    f'{math.sqrt(base[3]):.3g} m)', math.sqrt(base[3]),
                    math.nan, (base[0], base[1]))
            s0, s1, s2, s3, s4, s5 = base[2]
        # The pose moved by lam * step (_apply, written out): position
        # added, rotation composed with the increment quaternion (w / 2,
        # 1), normalized (a Cayley rotation, the rotation vector to first
        # order), on the left (base frame).
        bt, (qx, qy, qz, qw) = base[0], base[1]
        t = (bt[0] + lam * s0, bt[1] + lam * s1, bt[2] + lam * s2)
        hx, hy, hz = 0.5 * lam * s3, 0.5 * lam * s4, 0.5 * lam * s5
        nx = qx + hx * qw + hy * qz - hz * qy
        ny = qy + hy * qw + hz * qx - hx * qz
        nz = qz + hz * qw + hx * qy - hy * qx
        nw = qw - hx * qx - hy * qy - hz * qz
        n = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
        q = (nx / n, ny / n, nz / n, nw / n)
        it += 1
        bound = tol
        if tiny:
            try:
                end = mech.evaluate(t, q)
            except ValueError as e:
                return _failure(mech, it, 'the solution cannot be '
                                f'evaluated: {e}', math.nan, math.nan,
                                (t, q))
            residual = max(map(abs, map(sub, end.lengths, target)))
            if residual <= tol:
                break
    return _conclude(mech, geo, target, start, positive, end, it, residual,
                     (t, q), lu, tol)


def _conclude(mech, geo, target, start, positive, end, it, residual, last,
              lu, tol):
    """Prove an answer within the tolerance; the result of :func:`_iterate`.

    ``end`` the answer's evaluation, ``last`` the iterate it was
    evaluated at, ``lu`` the last factorization (None: one is made at the
    answer, for the next call), ``residual`` its computed residual
    (within ``tol``).
    """
    t1, t2, t3 = end.t
    # |t_i| written out: -0.0 for -0.0, the same sum with joint_reach > 0
    rounding = LEG_ROUNDING * ((t1 if t1 >= 0.0 else -t1)
                               + (t2 if t2 >= 0.0 else -t2)
                               + (t3 if t3 >= 0.0 else -t3)
                               + geo.joint_reach)
    if not residual + rounding <= tol:
        return _failure(mech, it, f'the residual ({residual:.3g} m) is within '
                        f'the tolerance ({tol:.3g} m) only to the rounding of '
                        f'the leg lengths ({rounding:.3g} m)', residual,
                        end.det_normalized, last)
    if not end.certain:
        return _failure(mech, it, 'the solution cannot be told from '
                        'det J = 0', residual, end.det_normalized, last)
    if (end.polynomial > 0.0) != positive:
        return _failure(mech, it, 'the solution lies across det J = 0 from '
                        'the start (another assembly mode)', residual,
                        end.det_normalized, last)
    check = mech.check_step(start, end, True, geo.certificate)
    if not check.clear:
        return _failure(mech, it, 'the segment from the start to the '
                        f'solution is not proved clear of det J = 0 '
                        f'({check.status})', residual, end.det_normalized,
                        last)
    if lu is None:          # for the next call's first step (tracking)
        f = geo.step(end.t, end.q, target, -1.0)[4]
        if f is not None:
            lu = (f, end.t, end.q)
    return ForwardResult(mech, end.t, end.q, True, it, residual,
                         end.det_normalized, None, end, last, lu)


# -- many poses, vectorized ---------------------------------------------------

@dataclass
class ForwardBatch:
    """The answers of :func:`forward_batch`, one row per pose.

    ``position`` (n, 3) and ``orientation`` (n, 4) are NaN where not
    ``converged``; ``reason`` lists None or why.  ``condition`` (n,) is
    computed on first access, at the answers (NaN where none).
    """

    mechanism: object = field(repr=False)
    position: np.ndarray
    orientation: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    det_normalized: np.ndarray
    reason: list

    def __len__(self):
        return len(self.converged)

    @cached_property
    def condition(self):
        """Condition numbers of ``J_n`` at the answers, (n,)."""
        out = np.full(len(self), math.nan)
        ok = self.converged
        if np.any(ok):
            out[ok] = _condition(self.mechanism, self.position[ok],
                                 self.orientation[ok])[0]
        return out

    def as_dict(self, i):
        """Pose ``i`` as plain types for JSON (see ForwardResult.as_dict)."""
        def num(v):
            v = float(v)
            return v if math.isfinite(v) else None
        ok = bool(self.converged[i])
        return {
            'position': self.position[i].tolist() if ok else None,
            'orientation': self.orientation[i].tolist() if ok else None,
            'converged': ok,
            'iterations': int(self.iterations[i]),
            'residual': num(self.residual[i]),
            'det_normalized': num(self.det_normalized[i]),
            'condition': num(self.condition[i]),
            'reason': self.reason[i],
        }


#: Failure codes of the vectorized iteration and their reasons.
_REASONS = {
    1: 'no convergence within max_iterations',
    2: 'the Jacobian is singular at the start pose',
    3: "no step keeps the iteration on the start's side of det J = 0 and "
       'reduces the residual',
    4: 'the solution cannot be told from det J = 0',
    5: 'the solution lies across det J = 0 from the start (another '
       'assembly mode)',
    6: 'the solution is a half turn from home (representation singularity)',
    7: 'the start pose cannot be told from det J = 0: its branch is unknown',
    8: 'the segment from the start to the solution is not proved clear of '
       'det J = 0',
    9: 'no converged previous pose to start from',
    10: 'the residual is within the tolerance only to the rounding of the '
        'leg lengths',
}


def solve_batch(a):
    """Solve many 6x7 augmented systems at once, vectorized across them.

    Gaussian elimination with partial pivoting (the first largest pivot of
    each column, as :func:`solve6`), every operation one numpy call over
    all systems: the system axis is the last, so that each matrix entry
    is one contiguous vector.  One call replaces ``np.linalg.det`` and
    ``np.linalg.solve`` on stacked (n, 6, 6) arrays (two LAPACK
    factorizations per system, one at a time).

    Parameters
    ----------
    a : ndarray, shape (6, 7, n)
        ``a[i, j, k]``: row ``i``, column ``j`` of system ``k``, the
        right-hand side as column 6; overwritten.

    Returns
    -------
    (ndarray (n, 6), ndarray (n,))
        The solutions and ``det`` of each matrix (the pivots' product with
        the permutation's sign); 0.0 where a pivot column is zero, and
        then the solution is not finite.
    """
    n = a.shape[2]
    det = np.ones(n)
    zero = np.zeros(n, dtype=bool)
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        for k in range(6):
            column = np.abs(a[k:, k])
            pivot = np.argmax(column, axis=0)
            zero |= ~(np.take_along_axis(column, pivot[None], 0)[0] > 0.0)
            if k < 5:
                swap = np.flatnonzero(pivot)
                if swap.size:
                    other = pivot[swap] + k
                    top = a[k, k:, swap]
                    a[k, k:, swap] = a[other, k:, swap]
                    a[other, k:, swap] = top
                    det[swap] = -det[swap]
            p = a[k, k]
            det *= p
            if k < 5:
                f = a[k + 1:, k] / p
                a[k + 1:, k + 1:] -= f[:, None] * a[k, None, k + 1:]
        x = np.empty((6, n))
        for k in range(5, -1, -1):
            s = a[k, 6].copy()
            for j in range(k + 1, 6):
                s -= a[k, j] * x[j]
            x[k] = s / a[k, k]
    det[zero] = 0.0
    return x.T, det


def _legs_batch(geo, t, q):
    """``u``, ``r = R a`` (3, 6, n) and ``d`` (6, n) at poses (3, n), (4, n).

    Pose-last layout: every entry is one contiguous vector over the poses,
    the legs' components as (6, n) products of ``R``'s entries (n,) by the
    joint coordinates (6, 1).  No BLAS call: multi-threaded BLAS threads
    spinning between small products slowed the whole batch 2-4x here.
    """
    rot = matrix_from_quaternion(q.T)
    ax, ay, az = geo.platform_columns
    r = np.empty((3,) + ax.shape[:1] + t.shape[1:])
    for c in range(3):
        np.multiply(rot[:, c, 0], ax, out=r[c])
        r[c] += rot[:, c, 1] * ay
        r[c] += rot[:, c, 2] * az
    u = (r + t[:, None, :]) - geo.base_columns          # t + R a_i - B_i
    d = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    return u, r, d


def _apply_batch(t, q, step, lam):
    """:func:`_apply` of poses ``t`` (3, n), ``q`` (4, n), ``step`` (6, n)."""
    t = t + lam * step[:3]
    hx, hy, hz = (0.5 * lam) * step[3:]
    x, y, z, w = q
    out = np.empty_like(q)
    out[0] = x + hx * w + hy * z - hz * y
    out[1] = y + hy * w + hz * x - hx * z
    out[2] = z + hz * w + hx * y - hy * x
    out[3] = w - hx * x - hy * y - hz * z
    out /= np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2]
                   + out[3] * out[3])
    return t, out


def _rows(u, r, d, e):
    """Return the systems ``[D^-1 J^T | l - d]``, (6, 7, n), of poses."""
    unit = u / d
    a = np.empty((6, 7, d.shape[1]))
    a[:, 0], a[:, 1], a[:, 2] = unit
    np.subtract(r[1] * unit[2], r[2] * unit[1], out=a[:, 3])   # r_i x n_i
    np.subtract(r[2] * unit[0], r[0] * unit[2], out=a[:, 4])
    np.subtract(r[0] * unit[1], r[1] * unit[0], out=a[:, 5])
    a[:, 6] = e
    return a


def _newton_batch(mech, geo, t, q, positive, target, tol, max_iterations):
    """Vectorized :func:`forward` iteration; returns the final iterates.

    ``t`` (n, 3), ``q`` (n, 4), ``target`` (n, 6).  Returns ``(t, q,
    iterations, code)``: ``code`` 0 where the residual reached ``tol``
    (the answer is still to be checked), else a key of :data:`_REASONS`.
    """
    n = len(t)
    t = np.array(np.asarray(t, dtype=float).T)          # (3, n)
    q = np.array(np.asarray(q, dtype=float).T)          # (4, n)
    target = np.ascontiguousarray(target.T)              # (6, n)
    iterations = np.zeros(n, dtype=np.int64)
    code = np.full(n, -1)
    base_t = np.empty_like(t)
    base_q = np.empty_like(q)
    base_step = np.zeros((6, n))
    base_norm = np.full(n, math.inf)
    has_base = np.zeros(n, dtype=bool)
    lam = np.ones(n)
    halvings = np.zeros(n, dtype=np.int64)
    active = np.arange(n)
    scale = geo.scale
    while active.size:
        every = active.size == n
        ta = t if every else t[:, active]
        qa = q if every else q[:, active]
        u, r, d = _legs_batch(geo, ta, qa)
        e = (target if every else target[:, active]) - d
        worst = np.max(np.abs(e), axis=0)
        done = worst <= tol
        code[active[done]] = 0
        out = (~done) & (iterations[active] >= max_iterations)
        code[active[out]] = 1
        keep = ~(done | out)
        if not keep.all():
            active, ta, qa = active[keep], ta[:, keep], qa[:, keep]
            u, r, d, e = u[:, :, keep], r[:, :, keep], d[:, keep], e[:, keep]
        if not active.size:
            break
        norm = np.einsum('in,in->n', e, e)
        step, det = solve_batch(_rows(u, r, d, e))
        step = step.T                                    # (6, m)
        ok = np.isfinite(det) & (det != 0.0)
        accept = ok & ((det > 0.0) == positive[active]) & (
            norm < base_norm[active]) & np.all(np.isfinite(step), axis=0)
        # Accepted: the new base of the iteration, the step capped.
        idx = active[accept]
        s = step[:, accept]
        move = np.sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2])
        turn = np.sqrt(s[3] * s[3] + s[4] * s[4] + s[5] * s[5])
        with np.errstate(divide='ignore'):
            lam[idx] = np.minimum(1.0, np.minimum(
                MAX_TRANSLATION * scale / move, MAX_ROTATION / turn))
        base_t[:, idx] = ta[:, accept]
        base_q[:, idx] = qa[:, accept]
        base_step[:, idx] = s
        base_norm[idx] = norm[accept]
        has_base[idx] = True
        halvings[idx] = 0
        # Rejected: halve the last accepted step, or give up.
        rej = active[~accept]
        first = rej[~has_base[rej]]
        code[first] = 2
        rej = rej[has_base[rej]]
        halvings[rej] += 1
        lam[rej] *= 0.5
        code[rej[halvings[rej] > MAX_HALVINGS]] = 3
        active = active[code[active] < 0]
        if not active.size:
            break
        t[:, active], q[:, active] = _apply_batch(
            base_t[:, active], base_q[:, active], base_step[:, active],
            lam[active])
        iterations[active] += 1
    return np.ascontiguousarray(t.T), np.ascontiguousarray(q.T), \
        iterations, code


#: Poses per call of a polynomial evaluation (its monomial tables stay
#: in the cache).
POLYNOMIAL_CHUNK = 2048


def _terms_batch(mech, geo, t, q, lengths=True):
    """``x``, ``N``, its rounding bound, ``d`` and ``det_n`` per pose.

    Without ``lengths``, ``d`` and ``det_n`` are None (not computed).

    ``x`` is NaN (and ``N`` with it) at the representation singularity.
    The bound's monomials are those of ``N`` in absolute value (products
    only: the same bits as the monomials of ``|t|``, ``|x|``).
    """
    x = rodrigues_from_quaternion(q, mech.home_orientation, errors='nan')
    n = len(t)
    value = np.empty(n)
    bound = np.empty(n)
    d = np.empty((n, 6))
    monomials = mech.polynomial._batch_monomials
    coefficients = mech.polynomial.coefficients
    for lo in range(0, n, POLYNOMIAL_CHUNK):
        hi = lo + POLYNOMIAL_CHUNK
        mt, mx = monomials(t[lo:hi], x[lo:hi])
        value[lo:hi] = np.einsum('in,in->n', mt, coefficients @ mx)
        np.abs(mt, out=mt)
        np.abs(mx, out=mx)
        bound[lo:hi] = np.einsum('in,in->n', mt, geo.bound.coefficients @ mx)
        if lengths:
            d[lo:hi] = _legs_batch(geo, np.ascontiguousarray(t[lo:hi].T),
                                   np.ascontiguousarray(q[lo:hi].T))[2].T
    bound *= 1.0 + 1e-12
    if not lengths:
        return x, value, bound, None, None
    s = 1.0 + np.einsum('ni,ni->n', x, x)
    det_n = det_normalized(value / (s * s * s), d, mech.characteristic_length)
    return x, value, bound, d, det_n


def _certify(mech, geo, ta, xa, na, ea, tb, xb, nb, eb):
    """Prove ``det J`` of one strict sign on each segment ``a -> b``.

    Both ends proved non-zero and of one sign, then the box certificate of
    :meth:`Mechanism.step_certified`: first over one box per window of
    consecutive segments (:func:`fpm_guard.core.batch.step_slopes`), then
    over each remaining segment's own box (partials of the polynomial
    with absolute coefficients at the box's corner); where both fail, the
    exact test (:meth:`Mechanism.crossings`).  Returns a boolean array.
    """
    va = np.concatenate([ta, xa], axis=1)
    vb = np.concatenate([tb, xb], axis=1)
    same = (np.abs(na) > ea) & (np.abs(nb) > eb) & ((na > 0) == (nb > 0))
    corner = np.maximum(np.abs(va), np.abs(vb))
    anchor = np.maximum(np.abs(na) - ea, np.abs(nb) - eb)
    # First over one box per window of consecutive segments (one
    # box_bounds call per window: consecutive answers of a recording are
    # close), then over each remaining segment's own box.
    with np.errstate(invalid='ignore'):
        ok = same & (anchor > SLOPE_MARGIN * step_slopes(mech, va, vb))
    same_left = same & ~ok
    if np.any(same_left):
        c = corner[same_left]
        _, grad = geo.absolute.value_and_gradient(c[:, :3], c[:, 3:])
        slope = np.einsum('ni,ni->n', np.abs(vb[same_left]
                                             - va[same_left]), grad)
        ok[same_left] = anchor[same_left] > SLOPE_MARGIN * slope
    for i in np.flatnonzero(same & ~ok):
        ok[i] = mech.crossings(ta[i].tolist(), xa[i].tolist(),
                               tb[i].tolist(), xb[i].tolist(),
                               True)[1].clear
    return ok


def _finish(mech, geo, t, q, code, target, tol, positive):
    """Check the answers of :func:`_newton_batch`; codes updated."""
    x, value, bound, d, det_n = _terms_batch(mech, geo, t, q)
    residual = np.max(np.abs(d - target), axis=1)
    code = code.copy()
    good = code == 0
    code[good & ~np.all(np.isfinite(x), axis=1)] = 6
    good = code == 0
    code[good & (residual > tol)] = 1
    # within tol, but perhaps not exactly: see LEG_ROUNDING
    rounding = LEG_ROUNDING * (np.sum(np.abs(t), axis=1) + geo.joint_reach)
    code[(code == 0) & ~(residual + rounding <= tol)] = 10
    code[(code == 0) & ~(np.abs(value) > bound)] = 4
    code[(code == 0) & ((value > 0.0) != positive)] = 5
    return x, value, bound, residual, det_n, code


def _batch_input(geo, lengths, limits):
    try:
        arr = np.asarray(lengths, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError('lengths: expected an array of shape (n, 6)') \
            from None
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise ValueError('lengths: expected shape (n, 6), got '
                         f'{arr.shape}')
    with np.errstate(invalid='ignore'):
        wrong = ~np.all(np.isfinite(arr), axis=1) \
            | ~np.all(arr > geo.short, axis=1) \
            | ~np.all(arr <= geo.limit, axis=1)
        if limits is not None:
            lo, hi = np.array(limits[0]), np.array(limits[1])
            wrong |= ~np.all((arr >= lo) & (arr <= hi), axis=1)
        # The quick test of _check for most rows, every pair for the rest.
        low, high = arr.min(axis=1), arr.max(axis=1)
        rest = np.flatnonzero(~((high - low <= geo.least_total)
                                & (low + low >= geo.largest_gap)))
        sub = arr[rest]
        for i, j, total, gap in geo.pairs:
            li, lj = sub[:, i], sub[:, j]
            slack = REACH_SLACK * (total + li + lj)
            wrong[rest] |= (np.abs(li - lj) > total + slack) \
                | (li + lj < gap - slack)
    bad = np.flatnonzero(wrong)
    if bad.size:
        row = int(bad[0])
        try:
            _check(geo, arr[row].tolist(), limits)
        except ValueError as e:
            raise ValueError(f'row {row}: {e}') from None
    return arr


def forward_batch(mechanism, lengths, near=None, tolerance=None,
                  max_iterations=MAX_ITERATIONS, limits=None, chunk=CHUNK):
    """Forward kinematics of many poses, vectorized across poses.

    Parameters
    ----------
    mechanism : Mechanism
    lengths : array-like, shape (n, 6)
        Leg lengths, metres, one pose a row.
    near : start pose(s), optional
        One ``(position (3,), orientation (4,))`` (or a converged
        :class:`ForwardResult`; default home): a **recording**, each pose
        starting from the previous converged answer (the first from
        ``near``), exactly as repeated :func:`forward` calls would, and
        each answer joined to the previous one by a segment proved clear
        of ``det J = 0``.  Or ``(positions (n, 3), orientations (n, 4))``:
        **independent** starts, pose ``i`` from start ``i``.
    tolerance, max_iterations, limits
        As in :func:`forward`.
    chunk : int
        Poses solved together in a recording (see the notes).

    Returns
    -------
    ForwardBatch

    Raises
    ------
    ValueError
        A bad row of ``lengths`` (the row is named) or a bad start.

    Notes
    -----
    A recording is solved a chunk at a time: every pose of the chunk first
    from the chunk's start (vectorized), then again from the previous
    pose's answer of that first pass (vectorized).  Where both passes agree
    the second pass is what repeated :func:`forward` calls give; at the
    first pose where they do not (or a pose fails), the next chunk starts
    after it, from its answer (or the last converged one), and chunks
    shrink until the passes agree again.
    """
    geo = _geometry(mechanism)
    lim = _limits(limits)
    target = _batch_input(geo, lengths, lim)
    tol = _tolerance(geo, tolerance)
    chunk = max(1, int(chunk))
    independent = False
    iterations = _iterations(max_iterations)
    if near is not None and not isinstance(near, ForwardResult) and \
            not isinstance(near, PoseEvaluation):
        try:
            position, orientation = near
            independent = np.ndim(position) == 2
        except (TypeError, ValueError):
            raise ValueError('near: expected (position, orientation)') \
                from None
    if independent:
        return _independent(mechanism, geo, target, position, orientation,
                            tol, iterations)
    start = _start(mechanism, near)
    return _recording(mechanism, geo, target, start, tol,
                      iterations, chunk)


def _pack(mech, n):
    return ForwardBatch(mech, np.full((n, 3), math.nan),
                        np.full((n, 4), math.nan), np.zeros(n, dtype=bool),
                        np.zeros(n, dtype=np.int64), np.full(n, math.nan),
                        np.full(n, math.nan), [None] * n)


def _independent(mech, geo, target, position, orientation, tol,
                 max_iterations):
    n = len(target)
    t0 = np.asarray(position, dtype=float)
    if t0.shape != (n, 3) or not np.all(np.isfinite(t0)):
        raise ValueError(f'near: expected finite positions of shape ({n}, '
                         f'3), got {t0.shape}')
    q0 = normalize_quaternions(orientation)
    if q0.shape != (n, 4):
        raise ValueError(f'near: expected orientations of shape ({n}, 4), '
                         f'got {q0.shape}')
    x0, n0, e0, _, _ = _terms_batch(mech, geo, t0, q0, lengths=False)
    positive = n0 > 0.0
    t = np.empty((n, 3))
    q = np.empty((n, 4))
    iterations = np.empty(n, dtype=np.int64)
    code = np.empty(n, dtype=np.int64)
    for lo in range(0, n, CHUNK):   # chunks whose arrays stay in the cache
        part = slice(lo, lo + CHUNK)
        t[part], q[part], iterations[part], code[part] = _newton_batch(
            mech, geo, t0[part], q0[part], positive[part], target[part], tol,
            max_iterations)
    code[~(np.abs(n0) > e0)] = 7
    x, value, bound, residual, det_n, code = _finish(
        mech, geo, t, q, code, target, tol, positive)
    good = np.flatnonzero(code == 0)
    ok = _certify(mech, geo, t0[good], x0[good], n0[good], e0[good],
                  t[good], x[good], value[good], bound[good])
    code[good[~ok]] = 8
    out = _pack(mech, n)
    _store(out, slice(0, n), t, q, iterations, residual, det_n, code)
    return out


def _store(out, where, t, q, iterations, residual, det_n, code):
    good = code == 0
    idx = np.arange(len(out))[where]
    out.converged[idx] = good
    out.position[idx[good]] = t[good]
    out.orientation[idx[good]] = q[good]
    out.iterations[idx] = iterations
    out.residual[idx] = residual
    out.det_normalized[idx] = det_n
    # Each row is stored once, and _pack's reasons are None.
    for k in np.flatnonzero(code != 0).tolist():
        out.reason[idx[k]] = _REASONS.get(int(code[k]), 'failed')


def _predict(mech, geo, seed_t, seed_q, target, tol):
    """Pass 1 of a recording: every pose of a chunk from the chunk's seed.

    Chord iterations: the Newton matrix of the seed, inverted once, for
    every pose and every iteration (linear convergence, at a rate of about
    the distance from the seed over the legs' length: fast within a
    chunk of a smooth recording, and cheap, no factorization per pose).
    Only a predictor: its answers are pass 2's starting points, compared
    with pass 2's answers, never reported.  Returns ``(t, q, code)``,
    ``code`` 0 where the residual reached :data:`PREDICTOR_SLACK` times
    ``tol``, else 1.
    """
    m = len(target)
    target = np.ascontiguousarray(target.T)
    t = np.repeat(np.asarray(seed_t, dtype=float)[:, None], m, 1)
    q = np.repeat(np.asarray(seed_q, dtype=float)[:, None], m, 1)
    code = np.ones(m, dtype=np.int64)
    u, r, d = _legs_batch(geo, t[:, :1], q[:, :1])
    a = _rows(u, r, d, np.zeros((6, 1)))[:, :6, 0]
    try:
        inverse = np.linalg.inv(a)
    except np.linalg.LinAlgError:
        return t.T, q.T, code
    if not np.all(np.isfinite(inverse)):
        return t.T, q.T, code
    with np.errstate(all='ignore'):
        for i in range(PREDICTOR_ITERATIONS + 1):
            _, _, d = _legs_batch(geo, t, q)
            e = target - d
            done = np.max(np.abs(e), axis=0) <= PREDICTOR_SLACK * tol
            if i == PREDICTOR_ITERATIONS or np.all(done):
                break
            t, q = _apply_batch(t, q, np.einsum('ij,jn->in', inverse, e),
                                np.where(done, 0.0, 1.0))
    code[done] = 0
    return t.T, q.T, code


def _chain(mech, geo, target, seed_t, seed_q, positive0, tol,
           max_iterations, chunk, size):
    """Run the Newton passes of a recording, a chunk at a time (no proofs).

    Returns ``(t, q, iterations, code, size)`` for every pose (``code`` of
    :func:`_newton_batch`) and the chunk size to go on with.  Pose ``j``
    starts from (a pass-1 answer that agrees with) the answer of the last
    pose before it whose iteration converged, or from the seed.
    """
    n = len(target)
    t_out = np.empty((n, 3))
    q_out = np.empty((n, 4))
    it_out = np.zeros(n, dtype=np.int64)
    code_out = np.zeros(n, dtype=np.int64)
    lo = 0
    while lo < n:
        hi = min(n, lo + size)
        m = hi - lo
        tgt = target[lo:hi]
        positive = np.full(m, positive0)
        t1, q1, c1 = _predict(mech, geo, seed_t, seed_q, tgt, tol)
        # Pass 2: pose j from pass 1's answer j - 1 (a failed one: the
        # pose counts as a break below).
        st = np.concatenate([seed_t[None], t1[:-1]])
        sq = np.concatenate([seed_q[None], q1[:-1]])
        t2, q2, it2, c2 = _newton_batch(mech, geo, st, sq, positive, tgt,
                                        tol, max_iterations)
        with np.errstate(invalid='ignore'):
            dq = np.minimum(np.linalg.norm(q2 - q1, axis=1),
                            np.linalg.norm(q2 + q1, axis=1))
            agree = (c1 == 0) & (np.linalg.norm(t2 - t1, axis=1)
                                 + geo.scale * dq <= max(AGREEMENT * tol,
                                                         1e-6 * geo.scale))
        # While every earlier pose agrees, pose j's pass-2 start (pass 1's
        # answer j - 1) agrees with the sequential answer j - 1.  Up to
        # the first pose that fails or disagrees, included: its pass 2
        # started from the sequential answer before it.
        bad = np.flatnonzero((c2 != 0) | ~agree)
        stop = m if not bad.size else int(bad[0]) + 1
        where = slice(lo, lo + stop)
        t_out[where], q_out[where] = t2[:stop], q2[:stop]
        it_out[where], code_out[where] = it2[:stop], c2[:stop]
        conv = np.flatnonzero(c2[:stop] == 0)
        if conv.size:
            seed_t, seed_q = t2[conv[-1]], q2[conv[-1]]
        lo += stop
        size = min(chunk, 2 * size) if not bad.size else max(1, stop // 2)
    return t_out, q_out, it_out, code_out, size


def _recording(mech, geo, target, start, tol, max_iterations, chunk):
    n = len(target)
    out = _pack(mech, n)
    if not start.certain:
        for i in range(n):
            out.reason[i] = _REASONS[7]
        return out
    positive0 = start.polynomial > 0.0
    seed = (np.array(start.t), np.array(start.q), np.array(start.x),
            start.polynomial, start.polynomial_error)
    lo = 0
    size = chunk
    block = max(BLOCK, chunk)
    while lo < n:
        hi = min(n, lo + block)
        m = hi - lo
        tgt = target[lo:hi]
        t, q, it, code, size = _chain(mech, geo, tgt, seed[0], seed[1],
                                      positive0, tol, max_iterations, chunk,
                                      size)
        newton = code == 0
        x, value, bound, residual, det_n, code = _finish(
            mech, geo, t, q, code, tgt, tol, np.full(m, positive0))
        # Each pose started from the last pose before it whose iteration
        # converged (or the seed): its segment starts there.
        last = np.maximum.accumulate(np.where(newton, np.arange(m), -1))
        prev = np.concatenate([[-1], last[:-1]])
        good = np.flatnonzero(code == 0)
        p = prev[good]
        first = p < 0
        p = np.where(first, 0, p)
        ta, xa = t[p], x[p]
        na, ea = value[p], bound[p]
        ta[first], xa[first] = seed[0], seed[2]
        na[first], ea[first] = seed[3], seed[4]
        cert = _certify(mech, geo, ta, xa, na, ea, t[good], x[good],
                        value[good], bound[good])
        code[good[~cert]] = 8
        # A pose whose iteration converged but whose answer was not proved
        # was the next pose's start: the poses after it are solved again,
        # from the last proved answer (the sequential result).
        late = np.flatnonzero(newton & (code != 0))
        stop = m if not late.size else int(late[0]) + 1
        _store(out, slice(lo, lo + stop), t[:stop], q[:stop], it[:stop],
               residual[:stop], det_n[:stop], code[:stop])
        conv = np.flatnonzero(code[:stop] == 0)
        if conv.size:
            j = int(conv[-1])
            seed = (t[j], q[j], x[j], value[j], bound[j])
        lo += stop
        block = min(max(BLOCK, chunk), 2 * block) if not late.size \
            else max(1, stop // 2)
    return out
