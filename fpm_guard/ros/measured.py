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

    By the names ``leg_1`` ... ``leg_6`` when any of them is present (then
    all six must be, once each; other joints may be there too), else the
    positions in order when there are exactly six and no leg name.

    Raises
    ------
    ValueError
        Any other count, a leg name missing or repeated, or names and
        positions of different counts.
    """
    names = list(msg.name)
    position = list(msg.position)
    if len(names) != len(position) and names:
        raise ValueError(f'{len(names)} names for {len(position)} '
                         'positions')
    legs = [n for n in names if n in LEG_NAMES]
    if legs:
        repeated = sorted({n for n in legs if legs.count(n) > 1})
        missing = [n for n in LEG_NAMES if n not in legs]
        if repeated or missing:
            raise ValueError(
                'leg names must be leg_1 ... leg_6, once each: '
                + ', '.join(filter(None, (
                    repeated and 'repeated ' + ' '.join(repeated),
                    missing and 'missing ' + ' '.join(missing)))))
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
    max_translation, max_rotation : float
        The farthest (m, deg) a measured pose may be from the previous one:
        farther is refused as a failure (forward kinematics started from
        the previous pose can converge to another assembly mode with the
        same leg lengths when the platform moved far between two
        measurements, e.g. across the locus).  After a failure the next
        measurement is still compared with the last converged one, so a
        platform that really moved that far is refused until
        :meth:`forget`.
    """

    def __init__(self, mechanism, max_translation=0.05, max_rotation=10.0):
        self.mechanism = mechanism
        self.max_translation = max_translation
        self.max_rotation = max_rotation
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
        if self.last is not None:
            moved, turned = self.following_error((result.position,
                                                  result.orientation))
            if not (moved <= self.max_translation
                    and turned <= self.max_rotation):
                self.failures += 1
                self.stale = True
                bound = (f'{self.max_translation:g} m or '
                         f'{self.max_rotation:g} deg')
                return None, (
                    f'the measured pose moved {moved:.3g} m and {turned:.3g}'
                    f' deg from the last one (more than {bound}): another '
                    'assembly mode? refused until a nearer measurement or '
                    '~/reset')
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self.last = Measurement(result, now_ns, stamp, msg.header.frame_id)
        self.stale = False
        return result, ''

    def forget(self):
        """Forget the last measured pose: the next is solved from home."""
        self.last = None
        self.stale = False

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
