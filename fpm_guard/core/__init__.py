"""fpm_guard core: the mathematics of the guard, numpy only.

No ROS 2 code in here, so it can be used and tested with plain numpy and
pytest.  Conventions: position ``t`` of the platform-frame origin in the
base frame, orientation quaternion ``(qx, qy, qz, qw)``, ``P_i = t + R a_i``,
``u_i = P_i - B_i``, ``v_i = (P_i - P) x u_i``, ``J = [U; V]``
(Di Gregorio, Eqs. 6.4-6.8); docs/math.md states the mathematics.

The functions ``forward`` and ``certify`` are reached as
``Mechanism.forward`` / :func:`fpm_guard.core.forward.forward` and
:func:`fpm_guard.core.certify.certify`: their names are those of their
modules, which ``from fpm_guard.core import forward`` gives.
"""

from fpm_guard.core.certificate import StepCertificate
from fpm_guard.core.certify import CertifyResult
from fpm_guard.core.classify import classify
from fpm_guard.core.classify import DEFAULT_TOLERANCE
from fpm_guard.core.classify import normalized_jacobian
from fpm_guard.core.evaluation import PoseEvaluation
from fpm_guard.core.evaluation import RoundingModel
from fpm_guard.core.evaluation import SegmentCheck
from fpm_guard.core.forward import forward_batch
from fpm_guard.core.forward import ForwardBatch
from fpm_guard.core.forward import ForwardResult
from fpm_guard.core.guard import Guard
from fpm_guard.core.guard import GuardConfig
from fpm_guard.core.guard import Verdict
from fpm_guard.core.jacobian import det_laplace
from fpm_guard.core.jacobian import det_laplace_first_leg
from fpm_guard.core.jacobian import det_normalized
from fpm_guard.core.jacobian import jacobian
from fpm_guard.core.jacobian import minors
from fpm_guard.core.jacobian import platform_points_in_base
from fpm_guard.core.loading import default_geometry_path
from fpm_guard.core.loading import geometry_dir
from fpm_guard.core.loading import GeometryError
from fpm_guard.core.mechanism import Mechanism
from fpm_guard.core.polynomial import build_coefficients
from fpm_guard.core.polynomial import distance
from fpm_guard.core.polynomial import POSITION_DEGREE
from fpm_guard.core.polynomial import ROTATION_DEGREE
from fpm_guard.core.polynomial import SingularityPolynomial
from fpm_guard.core.polynomial import TOTAL_DEGREE
from fpm_guard.core.rotations import InvalidPoseError
from fpm_guard.core.rotations import matrix_from_quaternion
from fpm_guard.core.rotations import matrix_from_rodrigues
from fpm_guard.core.rotations import normalize_quaternions
from fpm_guard.core.rotations import quaternion_from_rodrigues
from fpm_guard.core.rotations import RepresentationSingularityError
from fpm_guard.core.rotations import rodrigues_from_quaternion
from fpm_guard.core.segment import sign_on_unit_interval
from fpm_guard.core.segment import SignCheck

__all__ = [
    'CertifyResult', 'DEFAULT_TOLERANCE', 'ForwardBatch', 'ForwardResult',
    'GeometryError', 'Guard', 'GuardConfig', 'InvalidPoseError', 'Mechanism',
    'POSITION_DEGREE', 'PoseEvaluation', 'ROTATION_DEGREE',
    'RepresentationSingularityError', 'RoundingModel', 'SegmentCheck',
    'SignCheck', 'SingularityPolynomial', 'StepCertificate', 'TOTAL_DEGREE',
    'Verdict', 'build_coefficients', 'classify', 'default_geometry_path',
    'det_laplace', 'det_laplace_first_leg', 'det_normalized', 'distance',
    'forward_batch', 'geometry_dir', 'jacobian', 'matrix_from_quaternion',
    'matrix_from_rodrigues', 'minors', 'normalize_quaternions',
    'normalized_jacobian', 'platform_points_in_base',
    'quaternion_from_rodrigues', 'rodrigues_from_quaternion',
    'sign_on_unit_interval',
]
