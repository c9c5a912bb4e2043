"""RViz markers of the pose that went out (``~/markers``).

Only message building here: the rotation, the legs ``u_i``, their moments
and ``det J_n`` come from the core's single-pose path
(:func:`fpm_guard.core.rotations.pose_floats`,
:func:`fpm_guard.core.jacobian.columns_floats`,
:func:`~fpm_guard.core.jacobian.det_floats` and
:func:`~fpm_guard.core.jacobian.det_normalized_floats`, what
:meth:`fpm_guard.core.Mechanism.evaluate` uses, so ``det J_n`` here is
its ``det_normalized`` bit for bit); the SVD of ``J_n`` is taken only
near the locus.  One
``visualization_msgs/MarkerArray`` per forwarded pose, namespace
``fpm_guard``, fixed ids (so RViz replaces the markers in place), in the
frame of the input:

``LEGS`` (id 0, ``LINE_LIST``)
    the six legs from ``B_i`` to ``P_i = t + R a_i``, two points per leg,
    coloured per point by the verdict (green ``pass``; yellow ``flag``,
    ``escape``, ``clamp``; red a rejected verdict, whose pose went out in
    ``flag_only`` mode or is the held one) and magenta for a leg whose
    limit is violated or binding (its code, ``leg_length_max:3``,
    ``base_joint_angle:5``, ..., in :attr:`Verdict.codes` or
    :attr:`Verdict.limits`; legs numbered from 1).
``BASE``, ``PLATFORM`` (ids 1, 2, ``LINE_STRIP``)
    the outlines through ``B_1 ... B_6, B_1`` and ``P_1 ... P_6, P_1``.
``TWIST`` (id 3, ``ARROW``)
    while ``|det J_n| < near`` at the forwarded pose: the axis of the
    uncontrolled twist, the twist of the smallest singular value of
    ``J_n`` (:func:`screw_axis`, :func:`arrow_of`), an arrow of length ``2 L`` centred on the
    axis point nearest the platform centre and pointing along ``omega``;
    for a pure translation (``L |omega|`` below :data:`ROTATION_TOLERANCE`
    of ``|(v, L omega)| = 1``), or an axis farther than :data:`AXIS_RANGE`
    ``L`` from the platform centre (out of view; near the platform the
    motion is then almost a translation), an arrow of length ``L`` from
    the platform centre along the centre's velocity.  Otherwise a
    ``DELETE`` of that id, so a stale arrow disappears.

The messages are built once and refilled by :meth:`MarkerBuilder.build`
(about 40 us, 0.1 ms near the locus): publish the array before the next
call.
"""

import math

from fpm_guard.core.jacobian import columns_floats
from fpm_guard.core.jacobian import det_floats
from fpm_guard.core.jacobian import det_normalized_floats
from fpm_guard.core.rotations import pose_floats
from geometry_msgs.msg import Point
import numpy as np
from std_msgs.msg import ColorRGBA
from std_msgs.msg import Header
from visualization_msgs.msg import Marker
from visualization_msgs.msg import MarkerArray

#: Namespace of every marker.
NAMESPACE = 'fpm_guard'

#: Marker ids.
LEGS, BASE, PLATFORM, TWIST = 0, 1, 2, 3

#: Colours ``(r, g, b, a)``.
GREEN = (0.1, 0.8, 0.1, 1.0)
YELLOW = (1.0, 0.85, 0.0, 1.0)
RED = (0.9, 0.1, 0.1, 1.0)
MAGENTA = (1.0, 0.0, 1.0, 1.0)
BASE_COLOUR = (0.6, 0.6, 0.6, 1.0)
PLATFORM_COLOUR = (0.3, 0.5, 1.0, 1.0)
TWIST_COLOUR = (1.0, 0.5, 0.0, 1.0)

#: Leg colour of each verdict; any other verdict (the rejections) is red.
VERDICT_COLOURS = {'pass': GREEN, 'flag': YELLOW, 'escape': YELLOW,
                   'clamp': YELLOW}

#: The limit codes that name a leg (``family:leg``, legs from 1).
LEG_CODES = ('leg_length_max', 'leg_length_min', 'base_joint_angle',
             'platform_joint_angle')

#: Default ``near`` threshold on ``|det J_n|``: the default warn band of
#: ``det_normalized`` (:data:`fpm_guard.core.guard.NORMALIZED_BANDS`).
NEAR = 0.25

#: ``L |omega|`` (of a twist with ``|(v, L omega)| = 1``) at or below which
#: the twist is drawn as a pure translation.
ROTATION_TOLERANCE = 1e-9

#: A screw axis farther than this many ``L`` from the platform centre is
#: drawn as the centre's velocity instead.
AXIS_RANGE = 10.0


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0])


def screw_axis(twist, reference, length=1.0):
    r"""Return the screw axis of a twist.

    The velocity of a point ``r`` of the body is ``v + omega x (r -
    reference)``; it is parallel to ``omega`` on the axis, whose point
    nearest ``reference`` is

    .. math::

        r = \mathrm{reference} + \frac{\omega \times v}{|\omega|^2}.

    Parameters
    ----------
    twist : sequence of 6 floats
        ``(v, omega)``: the velocity of ``reference`` and the angular
        velocity.
    reference : sequence of 3 floats
    length : float
        ``L``: ``omega`` counts as zero when ``L |omega| <=``
        :data:`ROTATION_TOLERANCE` ``|(v, L omega)|``.

    Returns
    -------
    (tuple of 3 floats, tuple of 3 floats, float or None)
        The point nearest ``reference``, the unit direction of ``omega``
        and the pitch ``omega . v / |omega|^2``; for a pure translation
        ``reference``, the unit direction of ``v`` and None.

    Raises
    ------
    ValueError
        A zero or non-finite twist, or wrong lengths.

    >>> screw_axis([0, 0, 0.5, 0, 0, 2], [1, 0, 0])
    ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.25)
    """
    s = tuple(map(float, twist))
    ref = tuple(map(float, reference))
    if len(s) != 6 or len(ref) != 3:
        raise ValueError(f'Expected `twist` of 6 and `reference` of 3 '
                         f'numbers, got {len(s)} and {len(ref)}.')
    v, w = s[:3], s[3:]
    vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    ww = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    size = math.sqrt(vv + length * length * ww)
    if not 0.0 < size < math.inf:
        raise ValueError(f'screw_axis: expected a finite non-zero twist, '
                         f'got {list(s)}')
    if length * math.sqrt(ww) <= ROTATION_TOLERANCE * size:
        n = math.sqrt(vv)
        return ref, (v[0] / n, v[1] / n, v[2] / n), None
    m = _cross(w, v)
    n = math.sqrt(ww)
    return ((ref[0] + m[0] / ww, ref[1] + m[1] / ww, ref[2] + m[2] / ww),
            (w[0] / n, w[1] / n, w[2] / n),
            (w[0] * v[0] + w[1] * v[1] + w[2] * v[2]) / ww)


def arrow_of(twist, centre, length, previous=(0.0, 0.0, 1.0)):
    """Return the ends of the arrow that draws a twist.

    Parameters
    ----------
    twist : sequence of 6 floats
        ``(v, omega)``, ``v`` the velocity of ``centre``.
    centre : sequence of 3 floats
        The platform centre.
    length : float
        ``L``.
    previous : sequence of 3 floats
        The arrow points within 90 degrees of this direction (the twist's
        sign is arbitrary).

    Returns
    -------
    (tuple of 3 floats, tuple of 3 floats)
        ``start`` and ``end``: on the screw axis (:func:`screw_axis`),
        ``2 L`` long, centred on its point nearest ``centre``, along
        ``omega``; from ``centre``, ``L`` long, along ``v`` for a pure
        translation or an axis farther than :data:`AXIS_RANGE` ``L`` from
        ``centre``.

    >>> arrow_of([0, 0, 0, 0, 0, -1], [0, 0, 1], 0.5)
    ((0.0, 0.0, 0.5), (0.0, 0.0, 1.5))
    """
    point, d, pitch = screw_axis(twist, centre, length)
    c = tuple(map(float, centre))
    if pitch is not None and math.dist(point, c) > AXIS_RANGE * length:
        point, pitch = c, None
        v = tuple(map(float, twist[:3]))
        n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        d = (v[0] / n, v[1] / n, v[2] / n)
    if d[0] * previous[0] + d[1] * previous[1] + d[2] * previous[2] < 0.0:
        d = (-d[0], -d[1], -d[2])
    back = 0.0 if pitch is None else length     # translation: from it
    return (tuple(point[k] - back * d[k] for k in range(3)),
            tuple(point[k] + length * d[k] for k in range(3)))


def leg_of(code):
    """Return the zero-based leg a limit code names, or None.

    >>> leg_of('leg_length_max:3'), leg_of('position_max:z'), leg_of('band')
    (2, None, None)
    """
    family, _, detail = str(code).partition(':')
    if family not in LEG_CODES or not detail.isdigit():
        return None
    leg = int(detail) - 1
    return leg if 0 <= leg < 6 else None


def _colour(rgba):
    return ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _set_colour(colour, rgba):
    colour.r, colour.g, colour.b, colour.a = rgba


def _set_point(point, xyz):
    point.x, point.y, point.z = xyz


class MarkerBuilder:
    """Build the ``~/markers`` array of each forwarded pose.

    Parameters
    ----------
    mechanism : fpm_guard.core.Mechanism
    near : float
        The arrow of the uncontrolled twist is drawn while ``|det J_n|``
        at the forwarded pose is below this (unit-free; the node passes
        its ``det_normalized.warn_band``).
    line_width : float, optional
        Width of the lines, metres; default ``L / 40``.

    Examples
    --------
    >>> from fpm_guard.core import Guard, Mechanism
    >>> m = Mechanism.from_file()
    >>> verdict = Guard(m).step((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
    >>> array = MarkerBuilder(m).build(verdict, 'base', (12, 0))
    >>> [k.id for k in array.markers], array.markers[0].header.frame_id
    ([0, 1, 2, 3], 'base')
    """

    def __init__(self, mechanism, near=NEAR, line_width=None):
        self.mechanism = mechanism
        self.near = float(near)
        length = float(mechanism.characteristic_length)
        self.length = length
        width = length / 40.0 if line_width is None else float(line_width)
        if not (0.0 < width < math.inf and self.near >= 0.0):
            raise ValueError(f'MarkerBuilder: expected line_width > 0 and '
                             f'near >= 0, got {width} and {near}')
        self._base_list = [tuple(map(float, b))
                           for b in np.asarray(mechanism.base_points)]
        self._legs = tuple(zip(
            (tuple(map(float, a)) for a in np.asarray(
                mechanism.platform_points)), self._base_list))
        self._home = tuple(map(float, mechanism.home_orientation))
        # evaluate's L^3 (det J_n's denominator with the legs' product)
        self._length_cubed = mechanism.rounding_model.length_cubed
        self.header = Header()          # shared by the markers
        self.legs = self._marker(LEGS, Marker.LINE_LIST, width, GREEN, 12)
        self.legs.colors = [_colour(GREEN) for _ in range(12)]
        self.base = self._marker(BASE, Marker.LINE_STRIP, width, BASE_COLOUR,
                                 7)
        self.platform = self._marker(PLATFORM, Marker.LINE_STRIP, width,
                                     PLATFORM_COLOUR, 7)
        self.twist = self._marker(TWIST, Marker.ARROW, 0.05 * length,
                                  TWIST_COLOUR, 2)
        self.twist.scale.y = 0.1 * length        # head diameter
        self.twist.scale.z = 0.2 * length        # head length
        base = self._base_list
        for k in range(6):
            _set_point(self.legs.points[2 * k], base[k])
            _set_point(self.base.points[k], base[k])
        _set_point(self.base.points[6], base[0])
        self.array = MarkerArray(markers=[self.legs, self.base,
                                          self.platform, self.twist])
        self._leg_colours = [None] * 6
        #: Unit direction of the last arrow: the sign of the next one is
        #: chosen to keep within 90 degrees of it, so that the arrow does
        #: not flip; the first points up (+z) where it can.
        self.direction = (0.0, 0.0, 1.0)

    def _marker(self, marker_id, kind, width, rgba, points):
        m = Marker(header=self.header, ns=NAMESPACE, id=marker_id, type=kind,
                   action=Marker.ADD, color=_colour(rgba))
        m.pose.orientation.w = 1.0
        m.scale.x = width
        m.points = [Point() for _ in range(points)]
        return m

    def build(self, verdict, frame_id, stamp):
        """Fill the markers of the pose that went out.

        Parameters
        ----------
        verdict : fpm_guard.core.guard.Verdict
            From :meth:`fpm_guard.core.Guard.step`: the pose drawn is
            :attr:`Verdict.forwarded` (the command, the clamped pose or the
            held pose).
        frame_id : str
            The input's frame.
        stamp : builtin_interfaces.msg.Time or (int, int)
            The input's stamp, ``(sec, nanosec)``.

        Returns
        -------
        visualization_msgs.msg.MarkerArray or None
            This builder's array, refilled (publish it before the next
            call); None when nothing went out.
        """
        pose = verdict.forwarded
        if pose is None:
            return None
        position, orientation = pose
        t = tuple(map(float, position))
        _, _, rotation = pose_floats(orientation, self._home)
        columns, lengths = columns_floats(t, rotation, self._legs)
        header = self.header
        header.frame_id = str(frame_id)
        if hasattr(stamp, 'nanosec'):
            sec, nanosec = stamp.sec, stamp.nanosec
        else:
            sec, nanosec = stamp
        header.stamp.sec, header.stamp.nanosec = int(sec), int(nanosec)
        points = [(bx + c[0], by + c[1], bz + c[2])
                  for (bx, by, bz), c in zip(self._base_list, columns)]
        self._fill_poses(points)
        self._fill_colours(verdict)
        det = det_floats([c[:] for c in columns])
        det_n = det_normalized_floats(det, math.prod(lengths),
                                      self._length_cubed)
        if abs(det_n) < self.near:
            self._fill_twist(columns, lengths, points, t)
        else:                           # also NaN
            self.twist.action = Marker.DELETE
        return self.array

    def _fill_poses(self, points):
        legs, outline = self.legs.points, self.platform.points
        for k in range(6):
            _set_point(legs[2 * k + 1], points[k])
            _set_point(outline[k], points[k])
        _set_point(outline[6], points[0])

    def _fill_colours(self, verdict):
        rgba = VERDICT_COLOURS.get(verdict.verdict, RED)
        limited = set()
        for code in verdict.codes:
            limited.add(leg_of(code))
        for limit in verdict.limits:
            limited.add(leg_of(limit[0]))
        colours, last = self.legs.colors, self._leg_colours
        for k in range(6):
            c = MAGENTA if k in limited else rgba
            if last[k] is not c:
                last[k] = c
                _set_colour(colours[2 * k], c)
                _set_colour(colours[2 * k + 1], c)
        _set_colour(self.legs.color, rgba)

    def _fill_twist(self, columns, lengths, points, t):
        marker = self.twist
        # J_n^T: a row per leg, its unit line (u_i / d_i ; (P_i - t) x u_i /
        # (d_i L)); J_n^T (v, L w) = 0 for the uncontrolled twist (v the
        # velocity of t): the right singular vector of the smallest value.
        rows = np.array(columns) / np.array(lengths)[:, None]
        rows[:, 3:] /= self.length
        try:
            z = np.linalg.svd(rows)[2][-1].tolist()
        except np.linalg.LinAlgError:   # NaN, or no convergence: no arrow
            marker.action = Marker.DELETE
            return
        length = self.length
        w = (z[3] / length, z[4] / length, z[5] / length)
        centre = tuple(sum(p[k] for p in points) / 6.0 for k in range(3))
        # the velocity of the platform centre: v + w x (centre - t)
        m = _cross(w, (centre[0] - t[0], centre[1] - t[1], centre[2] - t[2]))
        start, end = arrow_of((z[0] + m[0], z[1] + m[1], z[2] + m[2]) + w,
                              centre, length, self.direction)
        d = (end[0] - start[0], end[1] - start[1], end[2] - start[2])
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        self.direction = (d[0] / n, d[1] / n, d[2] / n)
        _set_point(marker.points[0], start)
        _set_point(marker.points[1], end)
        marker.action = Marker.ADD
