"""The straight step between two poses of a mechanism, checked exactly.

:func:`check_step` is the guard's check, the same for the node and the
command line's ``segment`` and ``trajectory``: the cheap box certificate
(:mod:`fpm_guard.core.certificate`) first, then the exact sign test of
``N(s)`` with rounding bounds (:func:`crossings`, whose arithmetic is
:mod:`fpm_guard.core.segment`).  :func:`segment` is the designer's report
of one segment, every crossing and touch listed.  Each is also a method
of :class:`fpm_guard.core.mechanism.Mechanism` (``mechanism.segment(a,
b)`` is ``segment(mechanism, a, b)``).
"""

from fpm_guard.core import segment as _seg
from fpm_guard.core.certificate import StepCertificate
from fpm_guard.core.evaluation import SegmentCheck
from fpm_guard.core.jacobian import det_normalized as _det_normalized
import numpy as np


def segment(mech, start, end, samples=65):
    """Exact check of the straight segment between two poses.

    The segment is linear in the position and in the Rodrigues
    parameters (measured from home); the answer is the guard's
    (:func:`check_step`), every crossing and touch listed.

    Parameters
    ----------
    start, end : tuple of (array-like (3,), array-like (4,))
        ``(position, orientation)`` of each end.
    samples : int
        Points at which ``|det J_n| = |N(s)| / ((1 + x.x)^3 prod d_i
        L^3)`` is sampled for ``min_abs_det_normalized`` (the crossings
        themselves are exact; the crossings are added to the samples).

    Returns
    -------
    SegmentCheck

    Raises
    ------
    ValueError
        An end that :meth:`Mechanism.evaluate` refuses.
    """
    a = mech.evaluate(*start)
    b = mech.evaluate(*end)
    check = mech.check_step(a, b, first_only=False)
    coeffs = _seg.monomial(mech.polynomial.along(a.t, a.x, b.t, b.x)[0])
    roots = np.array(check.crossings, dtype=float)
    touches = np.array(check.touches, dtype=float)
    s = np.unique(np.concatenate([np.linspace(0.0, 1.0, samples),
                                  roots, touches]))
    det_n = _det_normalized_line(mech, coeffs, a.position, b.position,
                                 a.rodrigues, b.rodrigues, s)
    return SegmentCheck(coeffs, roots, check.status == 'on_locus',
                        float(np.min(np.abs(det_n))), check.status,
                        touches)


def check_step(mech, start, end, first_only=True, certificate=None):
    """Prove the straight step between two evaluated poses safe, or not.

    The guard's check, the same for the node, ``segment`` and
    ``trajectory``: the cheap box certificate (:func:`step_certified`)
    first, then the exact sign test of ``N(s)`` with rounding bounds
    (:func:`crossings`).

    Parameters
    ----------
    start, end : PoseEvaluation
    first_only : bool
        Stop at the first unsafe place (the guard) or list them all.
    certificate : StepCertificate, optional
        The caller's (with its cache of box bounds); default: a
        one-off one.

    Returns
    -------
    fpm_guard.core.segment.SignCheck
        ``status == 'clear'`` exactly when ``det J`` provably keeps one
        strict sign along the whole segment.
    """
    a, b = start.polynomial, end.polynomial
    if certificate is None:
        certificate = StepCertificate(mech.polynomial,
                                      mech.characteristic_length)
    if start.certain and end.certain and (a > 0.0) == (b > 0.0) and \
            certificate(start.t, start.x, end.t, end.x,
                        max(abs(a) - start.polynomial_error,
                            abs(b) - end.polynomial_error)):
        return _seg.CLEAR_POSITIVE if b > 0.0 else _seg.CLEAR_NEGATIVE
    return mech.crossings(start.t, start.x, end.t, end.x, first_only)[1]


def crossings(mech, ta, xa, tb, xb, first_only=False):
    """Exact sign test of ``N`` along the segment ``(ta, xa) -> (tb, xb)``.

    The coefficients of ``N(s)`` come from substituting the segment
    into the polynomial (:meth:`SingularityPolynomial.along`), with
    bounds on their rounding; :func:`fpm_guard.core.segment.
    sign_on_unit_interval` decides the sign.

    Parameters
    ----------
    ta, xa, tb, xb : sequences of 3 floats
        Positions and Rodrigues parameters (from home) of the ends.

    Returns
    -------
    (ndarray (10,), SignCheck)
        Bernstein coefficients of ``N(s)`` on [0, 1] and the decision.
    """
    coeffs, bounds = mech.polynomial.along(ta, xa, tb, xb)
    return coeffs, _seg.sign_on_unit_interval(coeffs, bounds, first_only)


def step_certified(mech, ta, xa, tb, xb, anchor):
    """Prove cheaply that ``N`` has no zero on a short segment.

    A one-off :class:`fpm_guard.core.certificate.StepCertificate` (no
    cache); a stream of steps should keep one of its own (the guard
    does).  True only when no zero is possible.
    """
    return StepCertificate(mech.polynomial, mech.characteristic_length)(
        ta, xa, tb, xb, anchor)


def _det_normalized_line(mech, coeffs, ta, tb, xa, xb, s):
    """``det J_n`` along the segment from ``N(s)`` (no factorization)."""
    t = ta + s[:, None] * (tb - ta)
    x = xa + s[:, None] * (xb - xa)
    p = t[:, None, :] + np.einsum('npq,iq->nip', mech.rotation(x),
                                  mech.platform_points)
    legs = p - mech.base_points
    d = np.sqrt(np.einsum('nij,nij->ni', legs, legs))
    scale = (1.0 + np.einsum('ni,ni->n', x, x)) ** 3
    return _det_normalized(_seg.evaluate_polynomial(coeffs, s) / scale,
                           d, mech.characteristic_length)
