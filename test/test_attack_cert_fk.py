"""Attack on two small changes of the per-step path (fresh eyes).

``StepCertificate`` (6b56d1f): ``max(|a_k|, |b_k|)`` and the slope's
``|b_k - a_k|`` written as comparisons.  Claim: the same decisions and
the same cached boxes as the code before, for every input.  Judged here
against that code itself (``git show 6b56d1f^:...``, loaded as a module)
on hostile calls sharing one instance, decisions, exceptions and the
cached box bit for bit; and every True answer on segments about the
Fichter twist judged by the test's own exact ``det J`` (rationals, the
Rodrigues matrix ``(2 (x x^T + [x]_x) + (1 - x.x) I) / (1 + x.x)``,
MATH.md Eq. 20) at points of the segment.

``forward`` (ab1c681, 8fde888): the tracking test written out, ``small``
of the default tolerance computed once, ``|t_i|`` as comparisons, the
generated evaluate called with ``floats=True``, ``check_step``'s
certificate positional.  Claim: the same results as before, a stale or
foreign ``near`` never reused.  Judged against ``forward.py`` of 68dccad
(loaded as a module on today's package) and against ``_reference``, bit
for bit, on tracking chains towards the twist with modified, copied,
pickled and foreign ``near`` results, copied and pickled mechanisms,
tolerances other than the default and ``-0.0`` positions.

One defect, fixed: a certificate built with a characteristic length of
``-0.0`` cached a box whose corner held ``-0.0`` where the old code cached
``0.0`` (the decisions agreed).  Skipped where git or the old
commits are not at hand.
"""

import copy
import dataclasses
from fractions import Fraction
import importlib.util
import math
from pathlib import Path
import pickle
import random
import struct
import subprocess
import sys

from fpm_guard.core import forward as fk
from fpm_guard.core import Mechanism
from fpm_guard.core.certificate import StepCertificate
from helpers import fraction_det
from helpers import twist
from helpers import unit_quaternion_matrix
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _old_module(commit, path, name, tmp):
    """Load ``path`` as of ``commit`` as module ``name`` (skip without git)."""
    try:
        text = subprocess.run(['git', 'show', f'{commit}:{path}'], cwd=ROOT,
                              capture_output=True, check=True,
                              text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip(f'git show {commit}:{path} is not available')
    file = tmp / f'{name}.py'
    file.write_text(text)
    spec = importlib.util.spec_from_file_location(name, file)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module          # so that its classes pickle
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope='module')
def old_cert(tmp_path_factory):
    return _old_module('6b56d1f^', 'fpm_guard/core/certificate.py',
                       'old_certificate_6b56d1f', tmp_path_factory.mktemp('c'))


@pytest.fixture(scope='module')
def old_fk(tmp_path_factory):
    module = _old_module('68dccad', 'fpm_guard/core/forward.py',
                         'old_forward_68dccad', tmp_path_factory.mktemp('f'))
    yield module
    sys.modules.pop('old_forward_68dccad', None)


@pytest.fixture(scope='module')
def demo():
    return Mechanism.from_file()


def bits(v):
    """Return every float as its IEEE-754 hex, nested (signed zeros too)."""
    if isinstance(v, float):
        return struct.pack('<d', v).hex()
    if isinstance(v, (tuple, list)):
        return tuple(bits(x) for x in v)
    if isinstance(v, np.ndarray):
        return bits(v.tolist())
    return (type(v).__name__, repr(v))


# -- the certificate against its previous code ------------------------------

POOL = [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 5e-324,
        -5e-324, 2.2e-308, -1e-300, 1e300, -1.7976931348623157e308]


def _value(rng, k, previous):
    r = rng.random()
    if r < 0.25:
        return rng.choice(POOL)
    if r < 0.6 and previous is not None:        # a small step: box reused
        v = previous[k]
        if not math.isfinite(v):
            v = 0.0
        return v + rng.choice([0.0, -0.0, 1e-9, -1e-6, 1e-4, -v - v])
    base = 0.3 if k == 2 else 0.0
    return base + rng.uniform(-1.0, 1.0) * rng.choice([1e-6, 1e-3, 0.05, 1])


def _call(cert, args):
    try:
        return cert(*args), None
    except Exception as e:          # noqa: B902 - compared, not hidden
        return None, repr(e)


def _box(cert):
    box = cert._box
    return None if box is None else (bits(box[0]), bits(box[1]),
                                     bits(box[2]))


def _compare_walks(old_class, poly, length, seed, walks=60, steps=12):
    rng = random.Random(seed)
    for _ in range(walks):
        old, new = old_class(poly, length), StepCertificate(poly, length)
        previous = None
        for _ in range(steps):
            v = [_value(rng, k % 6, previous) for k in range(12)]
            previous = v[6:] + v[6:]
            anchor = rng.choice([0.0, -0.0, math.nan, math.inf, 1e-9, 1e-5,
                                 1e-3, 1.0, -1.0])
            args = (v[0:3], v[3:6], v[6:9], v[9:12], anchor)
            if rng.random() < 0.2:                  # numpy scalars
                args = tuple(np.array(a, dtype=float) if isinstance(a, list)
                             else a for a in args)
            got, want = _call(new, args), _call(old, args)
            assert got == want, (length, args)
            assert _box(new) == _box(old), (length, args)


@pytest.mark.filterwarnings('ignore::RuntimeWarning')
@pytest.mark.parametrize('length', ['own', 0.0, 1.0, -1.0, math.inf,
                                    math.nan, 5e-324])
def test_certificate_is_the_previous_code(old_cert, demo, length):
    """Decisions, exceptions and cached boxes bit for bit, shared instances."""
    if length == 'own':
        length = demo.characteristic_length
    _compare_walks(old_cert.StepCertificate, demo.polynomial, length, 7)


# fixed (was a strict xfail): the pad of a length -0.0 is 0.0 again
def test_certificate_box_with_negative_zero_length(old_cert, demo):
    """``StepCertificate(poly, -0.0)``, a step from ``t_1 = -0.0`` to ``0.0``.

    Expected (the claim): the previous code's box, ``outer[0] = 0.0``
    (``abs(-0.0)`` is 0.0, and ``1.05 * 0.0 + (-0.0)`` is 0.0).  Got:
    ``outer[0] = -0.0`` (``|v|`` written ``v if v >= 0.0 else -v`` keeps
    -0.0, ``1.05 * -0.0 + (-0.0)`` is -0.0).  The decision is the same.
    """
    args = ((-0.0, 0.0, 0.3), (0.0, 0.0, 0.0), (0.0, 0.0, 0.3),
            (0.0, 0.0, 0.01), 1.0)
    old = old_cert.StepCertificate(demo.polynomial, -0.0)
    new = StepCertificate(demo.polynomial, -0.0)
    assert new(*args) == old(*args)
    assert _box(new) == _box(old)


# -- the certificate's True answers, judged exactly --------------------------

def _rodrigues_exact(x):
    x = [Fraction(c) for c in x]
    xx = sum(c * c for c in x)
    cross = [[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]]
    return [[(2 * (x[i] * x[j] + cross[i][j]) + (1 - xx) * (i == j))
             / (1 + xx) for j in range(3)] for i in range(3)]


def _det_exact(mech, t, x):
    """Exact ``det J`` (rows ``(u_i, (R a_i) x u_i)``), ``R = R(x)``."""
    r = _rodrigues_exact(x)
    rows = []
    for a, b in zip(mech.platform_points.tolist(), mech.base_points.tolist()):
        p = [sum(r[i][k] * Fraction(a[k]) for k in range(3))
             for i in range(3)]
        u = [Fraction(t[i]) + p[i] - Fraction(b[i]) for i in range(3)]
        rows.append(u + [p[1] * u[2] - p[2] * u[1], p[2] * u[0] - p[0] * u[2],
                         p[0] * u[1] - p[1] * u[0]])
    return fraction_det(rows)


def _signs_along(mech, a, b, samples=9):
    """Signs of the exact ``det J`` at ``s = k / (samples - 1)``."""
    va = [Fraction(c) for c in (*a.t, *a.x)]
    vb = [Fraction(c) for c in (*b.t, *b.x)]
    out = set()
    for k in range(samples):
        s = Fraction(k, samples - 1)
        v = [p + s * (q - p) for p, q in zip(va, vb)]
        d = _det_exact(mech, v[:3], v[3:])
        out.add((d > 0) - (d < 0))
    return out


def test_certificate_true_answers_hold_near_the_twist(demo):
    """Short steps about the Fichter twist (90 degrees): True only if clear.

    The anchor as ``check_step`` gives it; the exact sign of ``det J`` at
    9 points of every certified segment is one strict sign, that of the
    ends' ``N``.  The judge's control: segments across 90 degrees show
    both signs.
    """
    assert list(demo.home_orientation) == [0.0, 0.0, 0.0, 1.0]
    rng = np.random.default_rng(3)
    cert = StepCertificate(demo.polynomial, demo.characteristic_length)
    proved = judged_across = 0
    for k in range(160):
        deg = 90.0 + rng.choice([-1, 1]) * 10 ** rng.uniform(-4, 0.5)
        tilt = tuple(rng.normal(0.0, 1e-3, 2)) if k % 3 else (0.0, 0.0)
        pos = (0.0, 0.0, 0.3) + rng.normal(0.0, 1e-3, 3) * (k % 2)
        step = 10 ** rng.uniform(-5, 0.3)
        a = demo.evaluate(*twist(deg, position=pos, tilt=tilt))
        b = demo.evaluate(*twist(deg + rng.choice([-1, 1]) * step,
                                 position=pos, tilt=tilt))
        if not (a.certain and b.certain):
            continue
        if (a.polynomial > 0.0) != (b.polynomial > 0.0):
            if judged_across < 4:
                assert _signs_along(demo, a, b) >= {-1, 1}
                judged_across += 1
            continue
        anchor = max(abs(a.polynomial) - a.polynomial_error,
                     abs(b.polynomial) - b.polynomial_error)
        if cert(a.t, a.x, b.t, b.x, anchor):
            proved += 1
            want = 1 if b.polynomial > 0.0 else -1
            assert _signs_along(demo, a, b) == {want}, (deg, step)
    assert proved >= 20 and judged_across >= 2, (proved, judged_across)


def _rodrigues_pose(mech, x):
    n = math.sqrt(1.0 + x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    return mech.evaluate((0.0, 0.0, 0.3), (x[0] / n, x[1] / n, x[2] / n,
                                           1.0 / n))


@pytest.mark.parametrize('tilt, above', [(0.05, 3e-4), (0.1, 1e-3),
                                         (0.1, 2.5e-3), (0.03, 1e-4)])
def test_certificate_refuses_chords_through_the_locus(demo, tilt, above):
    """Both ends on one side of ``det J = 0``, the middle on the other.

    About the twist the locus bends (``x_3`` of the crossing falls with
    the tilt ``x_1``): the chord between ``(+-tilt, 0, x_3)`` just above
    the crossing at that tilt passes ``x_1 = 0`` below 1.  The judge
    sees both signs there; the certificate must not say True.
    """
    a = _rodrigues_pose(demo, (-tilt, 0.0, 1.0))
    assert a.polynomial > 0.0                   # the side above the locus
    lo, hi = 0.9, 1.0                           # the crossing at this tilt
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if _rodrigues_pose(demo, (tilt, 0.0, mid)).polynomial > 0.0:
            hi = mid
        else:
            lo = mid
    x3 = hi + above
    assert x3 < 1.0
    a = _rodrigues_pose(demo, (-tilt, 0.0, x3))
    b = _rodrigues_pose(demo, (tilt, 0.0, x3))
    assert a.certain and b.certain and a.polynomial > 0.0 < b.polynomial
    assert _signs_along(demo, a, b, 5) == {-1, 1}
    cert = StepCertificate(demo.polynomial, demo.characteristic_length)
    anchor = max(abs(a.polynomial) - a.polynomial_error,
                 abs(b.polynomial) - b.polynomial_error)
    assert cert(a.t, a.x, b.t, b.x, anchor) is False
    assert not demo.check_step(a, b, True, cert).clear


# -- forward against its previous code and _reference ------------------------

def _record(r):
    e = r.evaluation
    ev = None if e is None else bits((e.t, e.q, e.x, e.polynomial,
                                      e.det_normalized, e.lengths,
                                      e.polynomial_error, e.certain))
    factors = None if r.factors is None else bits(r.factors[1:])
    return (bits(r.position), bits(r.orientation), r.converged,
            r.iterations, bits(r.residual), bits(r.det_normalized), r.reason,
            bits(r.last), ev, factors)


def _ik(mech, t, q):
    x, y, z, w = q
    r = unit_quaternion_matrix((x, y, z, w))
    return np.linalg.norm(np.asarray(t) + mech.platform_points @ r.T
                          - mech.base_points, axis=1)


def _variants(r, other):
    """Return a converged result as copies, modified and foreign results."""
    assigned = dataclasses.replace(r)
    assigned.position = tuple(r.position)           # equal, another tuple
    moved = dataclasses.replace(r)
    moved.orientation = (r.orientation[0], -0.0, *r.orientation[2:])
    return {
        'same': r, 'replace': dataclasses.replace(r), 'copy': copy.copy(r),
        'deepcopy': copy.deepcopy(r), 'pickle': pickle.loads(pickle.dumps(r)),
        'assigned': assigned, 'moved': moved,
        'shifted': dataclasses.replace(r, position=(r.position[0] + 1e-3,
                                                    -0.0, r.position[2])),
        'mechanism': dataclasses.replace(r, mechanism=other),
        'evaluation': dataclasses.replace(
            r, evaluation=other.evaluate(r.position, r.orientation)),
        'no factors': dataclasses.replace(r, factors=None),
        'not converged': dataclasses.replace(r, converged=False),
    }


def _reference(mech, lengths, near, tol):
    """``fk._reference`` with the start as ``forward`` chooses it."""
    geo = fk._geometry(mech)
    target = fk._check(geo, lengths, None)
    tol = fk._tolerance(geo, tol)
    if type(near) is fk.ForwardResult and near.converged and \
            fk._own_evaluation(mech, near):
        start, factors = near.evaluation, near.factors
    else:
        start = fk._start(mech, near)
        factors = near.factors if isinstance(near, fk.ForwardResult) and \
            near.mechanism is mech else None
    return fk._reference(mech, geo, target, start, tol, fk.MAX_ITERATIONS,
                         factors)


def _outcome(function, *args, **kwargs):
    try:
        return _record(function(*args, **kwargs))
    except ValueError as e:
        return ('ValueError', str(e))


def _chains(old_fk, mech, other, tol):
    """Run a chain towards the twist with both codes; compare each result."""
    kw = {} if tol is None else {'tolerance': tol}
    near = {'new': None, 'old': None}
    count = 0
    for deg in (10.0, 60.0, 85.0, 89.0, 89.9, 90.2, 80.0, -0.0):
        pos = (-0.0, -0.0, 0.31) if deg == -0.0 else None
        lengths = _ik(mech, *twist(deg, position=pos))
        new = fk.forward(mech, lengths, near=near['new'], **kw)
        old = old_fk.forward(mech, lengths, near=near['old'], **kw)
        assert _record(new) == _record(old), deg
        if not new.converged:
            continue
        near = {'new': new, 'old': old}
        lengths2 = _ik(mech, *twist(deg + 0.3))
        variants = {'new': _variants(new, other),
                    'old': _variants(old, other)}
        for key, v in variants['new'].items():
            for m in (mech, other):
                got = _outcome(fk.forward, m, lengths2, near=v, **kw)
                want = _outcome(old_fk.forward, m, lengths2,
                                near=variants['old'][key], **kw)
                assert got == want, (deg, key, m is mech)
                ref = _outcome(_reference, m, lengths2, v, tol)
                assert got == ref, (deg, key, m is mech)
                count += 1
    return count


def test_forward_is_the_previous_code_and_reference(old_fk, demo):
    """Chains with hostile nears, copied mechanisms, other tolerances."""
    other = Mechanism(demo.base_points * 1.001, demo.platform_points * 1.001,
                      demo.home_position, demo.home_orientation,
                      demo.characteristic_length)
    default = fk.TOLERANCE * max(demo.size, demo.characteristic_length)
    count = 0
    for mech in (demo, copy.copy(demo), copy.deepcopy(demo),
                 pickle.loads(pickle.dumps(demo))):
        for tol in (None, default, math.nextafter(default, 1.0), 3e-5,
                    np.float64(2e-7)):
            count += _chains(old_fk, mech, other, tol)
    assert count > 500, count


def test_stale_and_foreign_nears_are_evaluated_again(demo):
    """A modified or foreign result: its own pose evaluated, never reused.

    Judged by ``forward`` from the same result with ``evaluation=None``
    (which only re-evaluation can start from); a copy or an untouched
    ``replace`` is the result itself.
    """
    other = Mechanism(demo.base_points * 1.001, demo.platform_points * 1.001,
                      demo.home_position, demo.home_orientation,
                      demo.characteristic_length)
    r = fk.forward(demo, _ik(demo, *twist(88.0)))
    assert r.converged
    lengths = _ik(demo, *twist(88.5))
    trusted = _record(fk.forward(demo, lengths, near=r))
    for key, v in _variants(r, other).items():
        got = _outcome(fk.forward, demo, lengths, near=v)
        if key in ('same', 'replace', 'copy'):
            assert got == trusted, key
        elif key != 'not converged':
            blank = dataclasses.replace(v, evaluation=None)
            assert got == _outcome(fk.forward, demo, lengths, near=blank), key
    # the stale pose is really another start: its answer differs
    shifted = _variants(r, other)['shifted']
    assert _outcome(fk.forward, demo, lengths, near=shifted) != trusted
