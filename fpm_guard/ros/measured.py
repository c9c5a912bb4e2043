"""The measured pose: forward kinematics of the leg lengths a platform reports.

Only ROS message handling here; the kinematics is
:func:`fpm_guard.core.forward.forward`, started from the last measured
pose (or home), so it stays on the platform's branch or reports failure.
"""

from dataclasses import dataclass
import math

from fpm_guard.core.forward import forward

#: JointState names of the legs, in order.
LEG_NAMES = tuple(f'leg_{i}' for i in range(1, 7))


@dataclass
class Measurement:
    """The last converged measured pose."""

    #: :class:`fpm_guard.core.forward.ForwardResult` (converged).
    result: object
    #: Node clock (ns) when it arrived, for freshness.
    received_ns: int
    #: The JointState's header stamp ``(sec, nanosec)`` and frame id.
    stamp: tuple
    frame_id: str


def lengths_of(msg):
    """Return the six leg lengths of a ``sensor_msgs/JointState``.

    By the names ``leg_1`` ... ``leg_6`` when all six are present (other
    joints may be there too), else the positions in order when there are
    exactly six.

    Raises
    ------
    ValueError
        Any other count, or names that do not give the six legs.
    """
    names = list(msg.name)
    position = list(msg.position)
    if len(names) != len(position) and names:
        raise ValueError(f'{len(names)} names for {len(position)} '
                         'positions')
    if names and all(n in names for n in LEG_NAMES):
        index = {n: k for k, n in enumerate(names)}
        return [float(position[index[n]]) for n in LEG_NAMES]
    if len(position) != 6:
        raise ValueError(f'expected six leg lengths (names leg_1 ... leg_6, '
                         f'or six positions in order), got {len(position)}')
    return [float(v) for v in position]


class MeasuredPose:
    """Track the platform's pose from its measured leg lengths.

    Parameters
    ----------
    mechanism : Mechanism
    """

    def __init__(self, mechanism):
        self.mechanism = mechanism
        limits = getattr(mechanism, 'limits', None)
        strokes = None if limits is None else limits.leg_length
        self._strokes = None if strokes is None else (strokes[:, 0],
                                                      strokes[:, 1])
        self.last = None            #: the last :class:`Measurement`
        self.failures = 0           #: FK failures, counted
        self.stale = False          #: the last measurement failed

    def update(self, msg, now_ns):
        """Solve one JointState; returns ``(result or None, reason)``.

        A failure (bad message, no convergence) keeps the previous measured
        pose but marks it stale, so a ``reference: measured`` guard fails
        closed until the next measurement converges.
        """
        try:
            lengths = lengths_of(msg)
            near = None if self.last is None else self.last.result
            result = forward(self.mechanism, lengths, near=near,
                             limits=self._strokes)
        except ValueError as e:
            self.failures += 1
            self.stale = True
            return None, str(e)
        if not result.converged:
            self.failures += 1
            self.stale = True
            return None, result.reason or 'forward kinematics did not converge'
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self.last = Measurement(result, now_ns, stamp, msg.header.frame_id)
        self.stale = False
        return result, ''

    def fresh(self, now_ns, timeout):
        """Return the last measured evaluation if fresher than ``timeout`` s."""
        last = self.last
        if last is None or self.stale or \
                not now_ns - last.received_ns <= timeout * 1e9:
            return None
        return last.result.evaluation

    def following_error(self, pose):
        """Return the translation (m) and rotation (deg) from ``pose`` to it.

        ``pose`` is ``(position, orientation)``; NaN when either is missing.
        """
        if self.last is None or pose is None:
            return math.nan, math.nan
        r = self.last.result
        t = math.dist(r.position, pose[0])
        q = pose[1]
        norm = math.sqrt(sum(v * v for v in q))
        dot = abs(sum(a * b for a, b in zip(r.orientation, q))) / norm
        return t, math.degrees(2.0 * math.acos(min(1.0, dot)))
