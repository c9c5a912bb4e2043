"""The mechanism: its geometry's invariants and its architecture check.

:class:`Mechanism` checks a geometry and keeps what every evaluation needs
(the joint centres, home, the characteristic length, the singularity
polynomial, the rounding model); its methods are the core's entry points.
Each concern lives in its own module, which the methods call:

- reading and validating geometry files: :mod:`fpm_guard.core.loading`;
- evaluating one pose or many, and the result types:
  :mod:`fpm_guard.core.evaluation`;
- the straight step between two poses (the guard's check, the designer's
  segment report): :mod:`fpm_guard.core.steps`, with the step certificate
  of :mod:`fpm_guard.core.certificate`;
- the forward kinematics: :mod:`fpm_guard.core.forward`.
"""


from fpm_guard.core import _probes
from fpm_guard.core import evaluation as _ev
from fpm_guard.core import loading as _loading
from fpm_guard.core import rotations as _rot
from fpm_guard.core import steps as _steps
from fpm_guard.core.classify import classify as _classify_pose
from fpm_guard.core.classify import DEFAULT_TOLERANCE
from fpm_guard.core.evaluation import POSITION_RANGE
from fpm_guard.core.jacobian import det_laplace
from fpm_guard.core.jacobian import det_laplace_first_leg
from fpm_guard.core.jacobian import jacobian as _jacobian
from fpm_guard.core.jacobian import minors as _minors
from fpm_guard.core.jacobian import platform_points_in_base
from fpm_guard.core.loading import COORDINATE_LIMIT  # noqa: F401 - API
from fpm_guard.core.loading import default_geometry_path  # noqa: F401
from fpm_guard.core.loading import geometry_dir  # noqa: F401 - API
from fpm_guard.core.loading import GEOMETRY_FILE_LIMIT  # noqa: F401 - API
from fpm_guard.core.loading import GeometryError
from fpm_guard.core.loading import LENGTH_FACTORS
from fpm_guard.core.loading import SIZE_LIMIT
from fpm_guard.core.polynomial import build_coefficients
from fpm_guard.core.polynomial import coefficient_bounds
from fpm_guard.core.polynomial import POSITION_DEGREE
from fpm_guard.core.polynomial import ROTATION_DEGREE
from fpm_guard.core.polynomial import SingularityPolynomial
from fpm_guard.core.polynomial import TOTAL_DEGREE
import numpy as np

_points = _loading._points
_vector = _loading._vector

#: Joint centres closer than this fraction of the mechanism's size coincide.
COINCIDENCE_TOLERANCE = 1e-6

#: A geometry whose ``|det J_n|`` (with the default characteristic length,
#: the platform's radius) stays below this at every one of the seeded probe
#: poses is refused as architecture-singular.
ARCHITECTURE_TOLERANCE = 1e-10


def _clusters(points, tol):
    labels = []
    for i, p in enumerate(points):
        for j in range(i):
            if np.linalg.norm(p - points[j]) <= tol:
                labels.append(labels[j])
                break
        else:
            labels.append(i)
    return labels


class Mechanism:
    """A 6-6 fully-parallel mechanism or one of its m-n variants.

    Parameters
    ----------
    base_points : array-like, shape (6, 3)
        Base joint centres ``B_i`` in the base frame, metres.
    platform_points : array-like, shape (6, 3)
        Platform joint centres ``a_i`` in the platform frame, metres.
    home_position : array-like, shape (3,), optional
        A typical working pose, default ``(0, 0, 0)``: legs must not vanish
        there, and the architecture-singularity probe poses lie around it.
    home_orientation : array-like, shape (4,), optional
        ``(qx, qy, qz, qw)``; Rodrigues parameters are measured from it.
    characteristic_length : float, optional
        ``L`` of the normalized margins; default: the platform radius (the
        largest distance of a platform joint centre from their centroid),
        or the base radius for a platform of one point.
    name : str, optional
    limits : fpm_guard.core.limits.Limits, optional
        Leg strokes, joint angles, workspace and step limits; None: only
        singularities are guarded.

    Raises
    ------
    GeometryError
        Bad shapes or values, two legs joining the same pair of points, a
        leg of zero length at home, or an architecture singularity.

    >>> m = Mechanism.from_file(default_geometry_path())
    >>> m.mechanism_type
    '6-6'
    """

    def __init__(self, base_points, platform_points, home_position=None,
                 home_orientation=None, characteristic_length=None,
                 name='mechanism', limits=None):
        self.name = str(name)
        #: The admissible motion (:mod:`fpm_guard.core.limits`), or None.
        self.limits = limits
        self.base_points = _points(base_points, 'base_points')
        self.platform_points = _points(platform_points, 'platform_points')
        size = max(np.max(np.linalg.norm(
            self.base_points - self.base_points.mean(0), axis=1)),
            np.max(np.linalg.norm(
                self.platform_points - self.platform_points.mean(0), axis=1)))
        if size <= 0.0:
            raise GeometryError('base_points, platform_points: all joint '
                                'centres coincide')
        if not size >= SIZE_LIMIT:
            raise GeometryError(f'base_points, platform_points: the joint '
                                f'centres lie within {size:g} m of their '
                                f'centroids, less than {SIZE_LIMIT:g} m')
        tol = COINCIDENCE_TOLERANCE * size
        self.coincidence_tolerance = tol
        base_labels = _clusters(self.base_points, tol)
        plat_labels = _clusters(self.platform_points, tol)
        for i in range(6):
            for j in range(i):
                if base_labels[i] == base_labels[j] and \
                        plat_labels[i] == plat_labels[j]:
                    raise GeometryError(
                        f'legs {j + 1} and {i + 1} join the same pair of '
                        'points (base_points and platform_points rows '
                        'coincide)')
        self.mechanism_type = f'{len(set(base_labels))}-{len(set(plat_labels))}'
        try:
            self.home_position = (np.zeros(3) if home_position is None else
                                  _vector(home_position, 3, 'home.position'))
            self.home_orientation = _rot.normalize_quaternions(
                [0.0, 0.0, 0.0, 1.0] if home_orientation is None
                else _vector(home_orientation, 4, 'home.orientation'))
        except ValueError as e:
            raise GeometryError(str(e)) from None
        self.home_rotation = _rot.matrix_from_quaternion(self.home_orientation)
        # Read-only: the caches built from them (the polynomial, the leg
        # kernels, the forward kinematics' constants) would otherwise go
        # on answering for the old joint centres after an in-place change.
        for name in self._FROZEN:
            getattr(self, name).setflags(write=False)
        self._home = tuple(float(v) for v in self.home_orientation)
        radius = np.max(np.linalg.norm(
            self.platform_points - self.platform_points.mean(0), axis=1))
        #: The default characteristic length (the platform's radius, or the
        #: size where the platform joints coincide): the architecture
        #: check's scale, whatever ``characteristic_length`` is given.
        self._default_length = float(radius if radius > tol else size)
        if characteristic_length is None:
            characteristic_length = self._default_length
        try:
            length = float(characteristic_length)
        except (TypeError, ValueError):
            raise GeometryError('characteristic_length: expected a positive '
                                'number') from None
        if not np.isfinite(length) or length <= 0.0:
            raise GeometryError('characteristic_length: expected a positive '
                                f'number, got {characteristic_length}')
        low, high = LENGTH_FACTORS
        if not low * size <= length <= high * size:
            raise GeometryError(f'characteristic_length: expected {low:g} to '
                                f'{high:g} times the size of the mechanism '
                                f'({size:g} m), got {length:g} m')
        self.characteristic_length = length
        home_legs = np.linalg.norm(
            platform_points_in_base(self.home_position,
                                    self.home_rotation,
                                    self.platform_points)
            - self.base_points, axis=1)
        short = np.flatnonzero(home_legs <= tol)
        if short.size:
            raise GeometryError(f'leg {short[0] + 1} has zero length at the '
                                'home pose')
        # Plain-float geometry of the per-pose path (evaluate).
        self._legs = tuple(zip(map(tuple, self.platform_points.tolist()),
                               map(tuple, self.base_points.tolist())))
        self._columns_det = None        # compiled for _legs on first use
        self._fused_evaluate = None     # evaluate's, on its first call
        self.size = float(size)
        self.position_limit = POSITION_RANGE * max(size, length)
        self._short_leg = tol
        # The rounding model of evaluate() (docs/safety.md), per leg; the
        # public view is rounding_model, the fields read as attributes by
        # the reference evaluation.
        self._rounding_model = _ev.rounding_model(
            self.platform_points, self.base_points, length)
        (self._error_base, self._error_elimination, self._error_per_metre,
         self._error_per_leg, self._error_scale,
         self._length_cubed) = self._rounding_model
        #: ``|N|`` of a pose with ``|det J_n| = 1`` and home leg lengths.
        self.polynomial_scale = float(np.prod(home_legs) * length ** 3)
        self.polynomial = SingularityPolynomial(
            build_coefficients(self.base_points, self.platform_points,
                               self.home_rotation),
            coefficient_bounds(self.base_points, self.platform_points,
                               self.home_rotation))
        if not np.all(np.isfinite(self.polynomial.coefficients)) or \
                not np.all(np.isfinite(self.polynomial.error)):
            raise GeometryError('base_points, platform_points: the '
                                'singularity polynomial overflows floating '
                                'point (coordinates too large)')
        self._check_architecture()

    #: What :meth:`__getstate__` leaves out: compiled code, rebuilt on
    #: first use (functions cannot be pickled).
    _COMPILED = ('_columns_det', '_fused_evaluate')

    #: The arrays kept read-only (see :meth:`__init__`).
    _FROZEN = ('base_points', 'platform_points', 'home_position',
               'home_orientation', 'home_rotation')

    def __getstate__(self):
        """Return the state to pickle or copy: without compiled code."""
        state = self.__dict__.copy()
        for name in self._COMPILED:
            state[name] = None
        return state

    def __setstate__(self, state):
        """Restore a pickled or copied mechanism; its arrays read-only."""
        self.__dict__.update(state)
        for name in self._FROZEN:
            getattr(self, name).setflags(write=False)

    @property
    def rounding_model(self):
        """Return the constants of :meth:`evaluate`'s rounding bound.

        A read-only :class:`RoundingModel`; what each field bounds is
        documented there.  Batched code that must reproduce :meth:`evaluate` bit for
        bit reads them here.
        """
        return self._rounding_model

    # -- construction -----------------------------------------------------
    @classmethod
    def from_dict(cls, data, source='geometry'):
        """Build from a parsed geometry mapping (see :meth:`from_file`).

        Every value is checked before the mechanism is built
        (:func:`fpm_guard.core.loading.mechanism_from_dict`).
        """
        return _loading.mechanism_from_dict(cls, data, source)

    @classmethod
    def from_file(cls, path=None):
        """Load a YAML geometry file; None loads the bundled demo hexapod.

        Keys: ``name``, ``base_points`` (6 rows), ``platform_points`` (6
        rows), optional ``home`` (``position``, ``orientation``),
        ``characteristic_length`` and ``units`` (``m``, ``cm`` or ``mm``;
        converted to metres); the limits of a file are in
        :mod:`fpm_guard.core.loading`.
        """
        return cls.from_dict(*_loading.read_geometry(path))

    def _check_architecture(self):
        # 32 poses near home, drawn once from default_rng(12345), within
        # 0.3 default lengths of it (not L: an L far from the geometry's
        # scale put them at home, or where every leg is long)
        length = self.characteristic_length
        scale = self._default_length
        pos = self.home_position + np.array(_probes.OFFSETS) * scale
        axis = np.array(_probes.AXES)
        n = len(axis)
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        half = np.array(_probes.HALF_ANGLES)
        rel = np.concatenate([axis * np.sin(half), np.cos(half)], axis=1)
        quat = _rot.quaternion_multiply(self.home_orientation, rel)
        batch = self.evaluate_batch(pos, quat)
        # det J_n with the default length for L (det J / (prod d_i
        # scale^3)), the same for any L given: det J_n over L^3 itself
        # passed the rounding noise of a singular geometry for an L far
        # below the default and refused a sound one far above it.  With
        # the default L, (L / scale)^3 is 1.0 and this is det J_n.
        measure = np.abs(batch['det_normalized']) * (length / scale) ** 3
        if np.all(~(measure > ARCHITECTURE_TOLERANCE)):
            raise GeometryError(
                'architecture singularity: det J vanishes at every pose of '
                f'this {self.mechanism_type} geometry (|det J_n| < '
                f'{ARCHITECTURE_TOLERANCE:g} at {n} probe poses, L the '
                "platform's radius)")

    # -- evaluation -------------------------------------------------------
    def rodrigues(self, orientation):
        """Rodrigues parameters of a quaternion, measured from home."""
        q = _rot.normalize_quaternions(orientation)
        return _rot.rodrigues_from_quaternion(q, self.home_orientation)

    def rotation(self, rodrigues):
        """``R = R_home R(x)`` for Rodrigues parameters, (..., 3, 3)."""
        return self.home_rotation @ _rot.matrix_from_rodrigues(rodrigues)

    def points(self, position, orientation):
        """Platform joint centres in the base frame, (..., 6, 3)."""
        q = _rot.normalize_quaternions(orientation)
        return platform_points_in_base(
            position, _rot.matrix_from_quaternion(q), self.platform_points)

    def jacobian(self, position, orientation, reference=None):
        """``J`` (6x6) with moments about ``reference`` (default: ``t``)."""
        t = _vector(position, 3, 'position')
        p = self.points(t, orientation)
        return _jacobian(p, self.base_points,
                         t if reference is None else reference)

    def det(self, position, orientation, method='lu'):
        """``det J`` by ``'lu'``, ``'eq8'`` or ``'eq10'`` (about P_1)."""
        t = _vector(position, 3, 'position')
        p = self.points(t, orientation)
        if method == 'lu':
            return float(np.linalg.det(_jacobian(p, self.base_points, t)))
        if method == 'eq8':
            return float(det_laplace(_jacobian(p, self.base_points, t)))
        if method == 'eq10':
            return float(det_laplace_first_leg(
                _jacobian(p, self.base_points, p[0])))
        raise ValueError(f"Expected method 'lu', 'eq8' or 'eq10', got "
                         f'{method!r}.')

    def minors(self, position, orientation, reference=None):
        """Third-order minors ``(u_ijk, v_lmn)`` (Eq. 9); see :meth:`det`."""
        return _minors(self.jacobian(position, orientation, reference))

    def evaluate(self, position, orientation):
        """Evaluate one pose.

        Parameters
        ----------
        position : array-like, shape (3,)
            Platform-frame origin in the base frame, metres.
        orientation : array-like, shape (4,)
            ``(qx, qy, qz, qw)``; normalized here.

        Returns
        -------
        PoseEvaluation

        Raises
        ------
        ValueError
            Bad shape, non-finite values, a zero quaternion.
        RepresentationSingularityError
            The orientation is a half turn from home.
        """
        fused = self._fused_evaluate
        if fused is None:
            fused = self._compile_evaluate()
        return fused(self, position, orientation)

    def _evaluate(self, t, orientation):
        """Return :meth:`evaluate` of a position given as 3 finite floats.

        ``t`` a tuple of 3 finite floats (the forward kinematics' iterates):
        the same function, the same bits.
        """
        fused = self._fused_evaluate
        if fused is None:
            fused = self._compile_evaluate()
        return fused(self, t, orientation)

    def _compile_evaluate(self):
        """Compile this mechanism's evaluation; return it.

        :func:`fpm_guard.core.evaluation.compile_evaluate`.
        """
        return _ev.compile_evaluate(self)

    def _evaluate_reference(self, t, orientation):
        """Return :meth:`evaluate` of 3 finite floats ``t``: the definition.

        :func:`fpm_guard.core.evaluation.evaluate_reference`, which the
        generated function of :meth:`evaluate` writes out bit for bit.
        """
        return _ev.evaluate_reference(self, t, orientation)

    def evaluate_batch(self, positions, orientations):
        """Evaluate many poses: ``det_j``, ``det_normalized``, ... arrays.

        :func:`fpm_guard.core.evaluation.evaluate_batch`, with this mechanism.
        """
        return _ev.evaluate_batch(self, positions, orientations)

    def classify(self, position, orientation,
                 tolerance=DEFAULT_TOLERANCE):
        """Geometric conditions, rank and twist at a pose.

        See :mod:`fpm_guard.core.classify` for what ``tolerance`` bounds.
        """
        t = _vector(position, 3, 'position')
        return _classify_pose(self.points(t, orientation),
                              self.base_points, t,
                              self.characteristic_length, tolerance)

    def segment(self, start, end, samples=65):
        """Exact check of the straight segment between two poses.

        :func:`fpm_guard.core.steps.segment`, with this mechanism.
        """
        return _steps.segment(self, start, end, samples)

    def check_step(self, start, end, first_only=True, certificate=None):
        """Prove the straight step between two evaluated poses safe, or not.

        :func:`fpm_guard.core.steps.check_step`, with this mechanism.
        """
        return _steps.check_step(self, start, end, first_only, certificate)

    def crossings(self, ta, xa, tb, xb, first_only=False):
        """Exact sign test of ``N`` along the segment ``(ta, xa) -> (tb, xb)``.

        :func:`fpm_guard.core.steps.crossings`, with this mechanism.
        """
        return _steps.crossings(self, ta, xa, tb, xb, first_only)

    def step_certified(self, ta, xa, tb, xb, anchor):
        """Prove cheaply that ``N`` has no zero on a short segment.

        :func:`fpm_guard.core.steps.step_certified`, with this mechanism.
        """
        return _steps.step_certified(self, ta, xa, tb, xb, anchor)

    def info(self):
        """Summarize: name, type, L, home pose, the number of terms of ``N``.

        ``polynomial_terms`` counts the non-zero terms (coefficient times
        monomial, :meth:`SingularityPolynomial.terms`).
        """
        return {'name': self.name, 'mechanism_type': self.mechanism_type,
                'characteristic_length': self.characteristic_length,
                'home': {'position': self.home_position.tolist(),
                         'orientation': self.home_orientation.tolist()},
                'polynomial_terms': len(self.polynomial.terms(1e-12)),
                'degrees': {'position': POSITION_DEGREE,
                            'rodrigues': ROTATION_DEGREE,
                            'total': TOTAL_DEGREE}}

    # -- forward kinematics -----------------------------------------------
    def forward(self, lengths, near=None, **kw):
        """Pose from six leg lengths: :func:`fpm_guard.core.forward.forward`.

        ``mechanism.forward(lengths, near, ...)`` is ``forward(mechanism,
        lengths, near, ...)``; the keywords (``tolerance``,
        ``max_iterations``, ``limits``) are passed on.

        Returns
        -------
        fpm_guard.core.forward.ForwardResult
        """
        from fpm_guard.core.forward import forward   # forward imports us
        return forward(self, lengths, near, **kw)

    def forward_batch(self, lengths, near=None, **kw):
        """Poses of many length sets: :func:`fpm_guard.core.forward.forward_batch`.

        Returns
        -------
        fpm_guard.core.forward.ForwardBatch
        """
        from fpm_guard.core.forward import forward_batch
        return forward_batch(self, lengths, near, **kw)
