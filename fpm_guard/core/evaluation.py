"""Results of the mechanism's checks, with their JSON output."""

from dataclasses import dataclass
from dataclasses import field
from functools import cached_property

from fpm_guard.core.classify import classify as _classify_pose
from fpm_guard.core.jacobian import jacobian as _jacobian
from fpm_guard.core.polynomial import distance_floats as _distance
import numpy as np


@dataclass
class PoseEvaluation:
    """Everything known about one pose (see :meth:`Mechanism.evaluate`).

    ``t``, ``q`` and ``x`` are the position, the unit quaternion and the
    Rodrigues parameters as plain floats.  The arrays (``position``,
    ``orientation``, ``rodrigues``, ``points``, ``leg_lengths``), the
    ``gradient``, ``distance``, ``rank``, ``conditions``,
    ``condition_details``, ``twist`` and ``min_singular_value`` are
    computed on first access: the guard needs only ``det_normalized`` or
    ``det_j`` before it forwards a command.
    """

    mechanism: object = field(repr=False)   #: the Mechanism
    t: tuple
    q: tuple
    x: tuple
    polynomial: float
    det_j: float
    det_normalized: float
    lengths: tuple = field(repr=False)
    #: Bound on ``|polynomial - N|`` from rounding (docs/safety.md): the
    #: sign of ``N`` (and of ``det J``) is proved when ``|polynomial|``
    #: exceeds it.
    polynomial_error: float = 0.0
    #: ``|polynomial| > polynomial_error``: ``det J != 0`` here is proved
    #: despite rounding.
    certain: bool = True

    @cached_property
    def position(self):
        """Platform-frame origin in the base frame, (3,)."""
        return np.array(self.t)

    @cached_property
    def orientation(self):
        """Orientation as a unit quaternion ``(qx, qy, qz, qw)``, (4,)."""
        return np.array(self.q)

    @cached_property
    def rodrigues(self):
        """Rodrigues parameters measured from home, (3,)."""
        return np.array(self.x)

    @cached_property
    def leg_lengths(self):
        """``|P_i - B_i|``, (6,)."""
        return np.array(self.lengths)

    @cached_property
    def points(self):
        """Platform joint centres ``P_i`` in the base frame, (6, 3)."""
        return self.mechanism.points(self.position, self.orientation)

    @cached_property
    def monomials(self):
        """Monomial vectors of the polynomial at this pose, (20,), (84,).

        The values of the position and rotation monomials (graded order,
        :func:`fpm_guard.core.polynomial.monomials_floats`), no
        coefficients.
        """
        return self.mechanism.polynomial._single_monomials(self.t, self.x)

    @property
    def terms(self):
        """Return :attr:`monomials` (the former name, kept working).

        "Terms" elsewhere means coefficient times monomial
        (:meth:`SingularityPolynomial.terms`); these are monomials.
        """
        return self.monomials

    @cached_property
    def gradient(self):
        """``(dN/dt, dN/dx)``, shape (6,)."""
        gt, gx = self.mechanism.polynomial._single_gradient(*self.monomials)
        return np.concatenate([gt, gx])

    @cached_property
    def distance(self):
        """First-order distance ``|N| / |grad N|_W`` to the locus, metres.

        :func:`fpm_guard.core.polynomial.distance_floats`: with ``L`` the
        characteristic length, ``|N| / sqrt(|dN/dt|^2 + |dN/dx|^2 /
        L^2)``; 0 on the locus where the gradient vanishes too.
        """
        return _distance(self.polynomial, self.gradient.tolist(),
                         self.mechanism.characteristic_length)

    @property
    def mechanism_type(self):
        """Return the m-n type, e.g. ``6-6``."""
        return self.mechanism.mechanism_type

    @cached_property
    def jacobian(self):
        """``J`` with moments about the platform-frame origin, (6, 6)."""
        return _jacobian(self.points, self.mechanism.base_points,
                         self.position)

    @cached_property
    def _classification(self):
        return _classify_pose(self.points, self.mechanism.base_points,
                              self.position,
                              self.mechanism.characteristic_length)

    @property
    def rank(self):
        """Numerical rank of the normalized Jacobian."""
        return self._classification['rank']

    @property
    def conditions(self):
        """Names of the paper's geometric conditions that hold."""
        return self._classification['conditions']

    @property
    def condition_details(self):
        """Legs (zero-based) or points involved in each condition."""
        return self._classification['details']

    @property
    def twist(self):
        """Uncontrolled twist ``(v, w)`` when singular, else None."""
        return self._classification['twist']

    @property
    def min_singular_value(self):
        """Smallest singular value of the normalized Jacobian."""
        sv = self._classification['singular_values']
        return 0.0 if sv is None else float(sv[-1])

    def as_dict(self):
        """Plain JSON-ready dict of the ``check`` fields."""
        twist = self.twist
        return {
            'position': self.position.tolist(),
            'orientation': self.orientation.tolist(),
            'det_j': float(self.det_j),
            'det_normalized': float(self.det_normalized),
            'distance': float(self.distance),
            'polynomial': float(self.polynomial),
            'gradient': self.gradient.tolist(),
            'rodrigues': self.rodrigues.tolist(),
            'leg_lengths': self.leg_lengths.tolist(),
            'mechanism_type': self.mechanism_type,
            'rank': self.rank,
            'min_singular_value': self.min_singular_value,
            'conditions': list(self.conditions),
            'twist': None if twist is None else twist.tolist(),
        }


@dataclass
class SegmentCheck:
    """The exact check of a straight segment between two poses."""

    coefficients: np.ndarray
    crossings: np.ndarray
    on_locus: bool
    min_abs_det_normalized: float
    #: :class:`fpm_guard.core.segment.SignCheck` status: ``clear`` is the
    #: only safe answer.
    status: str = 'clear'
    touches: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def crosses(self):
        """Tell whether the segment crosses or touches ``det J = 0``.

        True for every status but ``clear``: a segment that cannot be
        proved free of the locus counts as crossing it (fail closed).
        """
        return self.status != 'clear'

    def as_dict(self):
        """Plain JSON-ready dict."""
        return {'status': self.status,
                'crossings': self.crossings.tolist(),
                'touches': self.touches.tolist(),
                'coefficients': self.coefficients.tolist(),
                'on_locus': self.on_locus,
                'min_abs_det_normalized': float(self.min_abs_det_normalized)}
