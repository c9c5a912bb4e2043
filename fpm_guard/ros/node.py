"""The guard node: a singularity and limits safety filter for pose commands.

Subscribes ``pose_cmd`` (``geometry_msgs/PoseStamped``) and republishes
what :meth:`fpm_guard.core.guard.Guard.step` lets out on ``pose_safe``: an
accepted command unchanged (the same bytes), a held pose with the
command's stamp, a clamped pose with the command's header.  Per input: one
``~/status`` (``diagnostic_msgs/DiagnosticArray``) and one ``~/margin``
(``std_msgs/Float64``); per forwarded pose: ``~/leg_lengths``
(``sensor_msgs/JointState``, ``leg_1`` ... ``leg_6``) and, while
subscribed and at most 30 Hz, ``~/markers``
(``visualization_msgs/MarkerArray``).  The measured leg lengths
(``leg_lengths_measured``, JointState) give ``~/pose_measured`` and
``~/margin_measured`` by forward kinematics, and with ``reference:
measured`` the start of each command's segment check.  ``~/reset``
(``std_srvs/Trigger``) forgets the last forwarded pose.  A summary goes
to ``/diagnostics`` about once a second, with the workspace certificate
computed at start.  The mathematics is in :mod:`fpm_guard.core`; this
module only converts messages and parameters.

Run: ``ros2 run fpm_guard guard --ros-args --params-file guard.yaml`` or
``python -m fpm_guard.ros --ros-args ...``.
"""

from collections import Counter
import math
import sys

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from fpm_guard.core import Mechanism
from fpm_guard.core.certify import certify
from fpm_guard.core.guard import default_bands
from fpm_guard.core.guard import Guard
from fpm_guard.core.guard import Verdict
from fpm_guard.core.guard import VERDICTS
from fpm_guard.ros import parameters
from fpm_guard.ros import transport
from fpm_guard.ros.markers import MarkerBuilder
from fpm_guard.ros.measured import LEG_NAMES
from fpm_guard.ros.measured import MeasuredPose
from fpm_guard.ros.wire import ENCAPSULATIONS
from fpm_guard.ros.wire import restamp
from fpm_guard.ros.wire import write_pose_stamped
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

LEVEL = {'pass': DiagnosticStatus.OK, 'flag': DiagnosticStatus.WARN,
         'escape': DiagnosticStatus.WARN, 'clamp': DiagnosticStatus.WARN}
BIG = 1e12
#: Throttled warnings remembered at most (see GuardNode._warn).
WARNED = 256
STATUS_KEYS = ('verdict', 'metric', 'det_j', 'det_normalized', 'distance',
               'polynomial', 'gradient', 'crossing_s', 'executable_fraction',
               'codes', 'reason')
#: ``reference`` values: where the segment check of a command starts.
REFERENCES = ('commanded', 'measured')
#: ~/markers at most this often (Hz).
MARKER_RATE = 30.0


def _kv(key, value):
    return KeyValue(key=key, value=value)


def _num(v):
    return f'{v:.9g}'


class GuardNode(Node):
    """Parameters, topics and diagnostics around :class:`Guard`."""

    def __init__(self, **kwargs):
        services = kwargs.pop('start_parameter_services', True)
        super().__init__('fpm_guard', start_parameter_services=False,
                         **kwargs)
        geometry = self.declare_parameter(
            'geometry_file', '', ParameterDescriptor(
                description='geometry YAML; empty: the bundled demo hexapod',
                read_only=True)).value
        depth = self.declare_parameter(
            'qos_depth', 100, ParameterDescriptor(
                description='depth of the pose_cmd and pose_safe queues',
                read_only=True,
                integer_range=[IntegerRange(from_value=1, to_value=10000,
                                            step=1)])).value
        self.mechanism = Mechanism.from_file(geometry or None)
        self._params = {}
        for name, (default, text) in parameters.defaults(
                default_bands(self.mechanism)).items():
            desc = ParameterDescriptor(description=text)
            if name == 'leave_factor':
                desc.floating_point_range = [FloatingPointRange(
                    from_value=1.0, to_value=BIG, step=0.0)]
            elif isinstance(default, float):
                desc.floating_point_range = [FloatingPointRange(
                    from_value=0.0, to_value=BIG, step=0.0)]
            self._params[name] = self.declare_parameter(
                name, default, desc).value
        self.guard = Guard(self.mechanism, parameters.config(self._params))
        self.reference = self.declare_parameter(
            'reference', 'commanded', ParameterDescriptor(
                description='commanded: the segment check of a command '
                            'starts at the last forwarded pose; measured: '
                            'at the pose measured from leg_lengths_measured '
                            '(forward kinematics), if fresher than '
                            'measured_timeout, else the command is rejected'
            )).value
        self.measured_timeout = self.declare_parameter(
            'measured_timeout', 0.5, ParameterDescriptor(
                description='seconds a measured pose stays fresh for '
                            'reference: measured',
                floating_point_range=[FloatingPointRange(
                    from_value=0.0, to_value=BIG, step=0.0)])).value
        jump = [
            self.declare_parameter(name, default, ParameterDescriptor(
                description=text, floating_point_range=[FloatingPointRange(
                    from_value=0.0, to_value=BIG, step=0.0)])).value
            for name, default, text in (
                ('measured_max_translation', 0.05,
                 'farthest (m) a measured pose may be from the last one; '
                 'farther is refused (another assembly mode?) until ~/reset'),
                ('measured_max_rotation', 10.0,
                 'farthest (deg) a measured pose may turn from the last one; '
                 'farther is refused until ~/reset'))]
        budget = self.declare_parameter(
            'certify_time_budget', 2.0, ParameterDescriptor(
                description='seconds spent at start certifying the '
                            "geometry's limited workspace (position box and "
                            'rotation limit) singularity-free; 0: skip',
                read_only=True,
                floating_point_range=[FloatingPointRange(
                    from_value=0.0, to_value=BIG, step=0.0)])).value
        _check_reference(self.reference, self.measured_timeout)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._on_parameters_set)
        if services:
            self._parameter_service = parameters.OrderFreeParameterService(self)

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=ReliabilityPolicy.RELIABLE)
        overrides = QoSOverridingOptions.with_default_policies()
        self.safe_pub = self.create_publisher(
            PoseStamped, 'pose_safe', qos,
            qos_overriding_options=overrides)
        self.status_pub = self.create_publisher(DiagnosticArray, '~/status',
                                                QoSProfile(depth=100))
        self.margin_pub = self.create_publisher(Float64, '~/margin',
                                                QoSProfile(depth=100))
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                              QoSProfile(depth=10))
        self.legs_pub = self.create_publisher(JointState, '~/leg_lengths',
                                              qos)
        self.measured_pub = self.create_publisher(
            PoseStamped, '~/pose_measured', QoSProfile(depth=10))
        self.margin_measured_pub = self.create_publisher(
            Float64, '~/margin_measured', QoSProfile(depth=10))
        self.markers_pub = self.create_publisher(MarkerArray, '~/markers',
                                                 QoSProfile(depth=10))
        self.markers = MarkerBuilder(
            self.mechanism, near=self._params['det_normalized.warn_band'])
        self._markers_ns = None
        self.measured = MeasuredPose(self.mechanism, *jump)
        self._measured_msg = PoseStamped()
        self.measured_sub = self.create_subscription(
            JointState, 'leg_lengths_measured', self._on_lengths,
            qos_profile_sensor_data)
        self.sub = self.create_subscription(
            PoseStamped, 'pose_cmd', self._on_pose, qos,
            qos_overriding_options=overrides, raw=True)
        self.totals = Counter()
        self.code_totals = Counter()
        self.window = Counter()
        self.window_min = math.inf
        self.last_metric = math.nan
        self.last_safe = None
        self._warned = {}
        self._kv = {k: KeyValue(key=k) for k in STATUS_KEYS}
        self._status = DiagnosticArray(status=[DiagnosticStatus(
            name=f'{self.get_name()}: verdict',
            hardware_id=self.mechanism.name)])
        self._margin = Float64()
        self._legs = JointState(name=list(LEG_NAMES))
        self._forwarded_lengths = None
        self.workspace = _certify_workspace(self.mechanism, budget)
        self.create_timer(1.0, self._publish_diagnostics)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.get_logger().info(
            f'guarding {self.mechanism.name} ({self.mechanism.mechanism_type})'
            f': metric {self.guard.config.metric}, reject <= '
            f'{self.guard.config.reject_band:g}, warn <= '
            f'{self.guard.config.warn_band:g}; workspace {self.workspace}')

    # -- parameters -------------------------------------------------------
    def _on_set_parameters(self, params):
        """Validate a change against the current values (no state change)."""
        changes = {p.name: p.value for p in params if p.name in self._params}
        own = {p.name: p.value for p in params
               if p.name in ('reference', 'measured_timeout')}
        try:
            parameters.config(self._merged(changes))
            _check_reference(own.get('reference', self.reference),
                             own.get('measured_timeout',
                                     self.measured_timeout))
        except (TypeError, ValueError) as e:
            return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params):
        """Apply a validated change (rclpy's post-set callback)."""
        changes = {p.name: p.value for p in params if p.name in self._params}
        if changes:
            self._params = self._merged(changes)
            self.guard.config = parameters.config(self._params)
            self.markers.near = self._params['det_normalized.warn_band']
        for p in params:
            if p.name == 'reference':
                self.reference = p.value
            elif p.name == 'measured_timeout':
                self.measured_timeout = float(p.value)
            elif p.name == 'measured_max_translation':
                self.measured.max_translation = float(p.value)
            elif p.name == 'measured_max_rotation':
                self.measured.max_rotation = float(p.value)

    def _merged(self, changes):
        values = dict(self._params)
        for name, value in changes.items():
            if isinstance(values[name], float) and isinstance(value, int):
                value = float(value)
            values[name] = value
        return values

    def _on_reset(self, request, response):
        """Forget the last forwarded pose (``~/reset``, std_srvs/Trigger).

        For a platform moved by other means (by hand, another controller):
        the next command is then checked at its own pose only, as the first
        after start-up, and the next measurement is solved from home.
        Parameters and totals are kept.
        """
        self.guard.reset()
        self.measured.forget()
        self.last_safe = None
        response.success = True
        response.message = 'last forwarded and measured poses forgotten'
        self.get_logger().info('reset: last forwarded and measured poses '
                               'forgotten')
        return response

    # -- the per-message path ---------------------------------------------
    # ``pose_cmd`` is taken serialized (raw=True): an accepted command goes
    # out as the bytes that came in, and no message object is built.
    def _on_pose(self, data):
        """Handle one command, then any that queued up meanwhile.

        Each executor wake-up costs far more than a verdict, so the
        commands already waiting are taken here, in order, up to
        :data:`fpm_guard.ros.transport.DRAIN` of them: timers and
        parameter services still get their turn between bursts.
        """
        self._handle(data)
        for queued in transport.waiting(self.sub):
            if not self.context.ok():
                return      # SIGINT or SIGTERM: no verdict can go out now
            self._handle(queued)

    def _handle(self, data):
        """One input, one verdict on ``~/status``; never raises."""
        stamp, frame_id = (0, 0), ''
        try:
            fields = transport.decode(data)
            if fields is None:
                verdict = Verdict('reject_invalid', reason=(
                    f'undecodable message: {len(data)} bytes that are not '
                    'a serialized geometry_msgs/PoseStamped'),
                    codes=('invalid:undecodable',))
            else:
                sec, nanosec, frame_id, v = fields
                stamp = (sec, nanosec)
                verdict = self._step(v, frame_id)
                self._forward(verdict, data, stamp, frame_id)
        except Exception as e:  # noqa: BLE001 - last resort: keep serving
            verdict = Verdict('reject_invalid', reason=(
                f'internal error ({type(e).__name__}): {e}'),
                codes=('invalid:internal',))
        try:
            self._report(stamp, frame_id, verdict)
        except Exception as e:  # noqa: BLE001 - last resort: keep serving
            self._warn('report', f'report: cannot report a verdict '
                       f'({type(e).__name__}): {e}')
        try:
            self._publish_lengths(verdict, frame_id, stamp)
        except Exception as e:  # noqa: BLE001 - the verdict went out
            self._warn('lengths', f'leg lengths ({type(e).__name__}): {e}')
        try:
            self._publish_markers(verdict, frame_id, stamp)
        except Exception as e:  # noqa: BLE001 - the verdict went out
            self._warn('markers', f'markers ({type(e).__name__}): {e}')

    def _step(self, v, frame_id):
        """Return :meth:`Guard.step` of a command from the chosen reference.

        With ``reference: measured`` the segment check starts at the fresh
        measured pose (the guard's last pose is set to it first); without
        one the command is rejected and nothing goes out (fail closed).
        """
        if self.reference == 'measured':
            now = self.get_clock().now().nanoseconds
            fresh = self.measured.fresh(now, self.measured_timeout)
            if fresh is None:
                why = ('the last measurement failed' if self.measured.stale
                       else 'none received' if self.measured.last is None
                       else f'none in the last {self.measured_timeout:g} s')
                return Verdict('reject_invalid', reason=(
                    f'no fresh measured pose ({why}); reference: measured'),
                    codes=('invalid:no_measured',))
            # the step starts at the measured pose; the guard's own last
            # forwarded pose comes back unless this command replaced it
            before, self.guard.last = self.guard.last, fresh
            try:
                verdict = self.guard.step(v[:3], v[3:], frame_id)
                if verdict.held:
                    # the held pose is the last forwarded one: the step to
                    # it from where the platform is must pass as well
                    again = self.guard.assess(*verdict.forwarded)
                    if not again.accepted:
                        verdict.forwarded, verdict.held = None, False
                        verdict.reason += (
                            '; not held: the step from the measured pose '
                            f'to the held pose is refused ({again.verdict}'
                            f': {again.reason})')
                return verdict
            finally:
                if self.guard.last is fresh:
                    self.guard.last = before
        return self.guard.step(v[:3], v[3:], frame_id)

    def _forward(self, verdict, data, stamp, frame_id):
        """Publish what :meth:`Guard.step` sends out.

        An accepted command goes out as the same bytes; a held pose as the
        last forwarded bytes with the command's stamp; a clamped pose as a
        new message with the command's header.  Undecodable bytes are
        never forwarded, whatever the mode: a reader could not use them,
        and an empty sample stalls the writer that sends it (Fast DDS).
        """
        if verdict.forwarded is None:
            return
        if verdict.held:
            out = (restamp(self.last_safe, data)
                   or transport.held_message(self.last_safe, stamp))
        elif verdict.clamped:
            encapsulation = data[:2] if data[:2] in ENCAPSULATIONS \
                else b'\x00\x01'
            p, q = verdict.forwarded
            out = write_pose_stamped(stamp[0], stamp[1], frame_id,
                                     (*p, *q), encapsulation)
            self.last_safe = out
        else:
            out = data
            if verdict.evaluation is not None:
                self.last_safe = data       # the bytes of Guard.last
        self.safe_pub.publish(out)

    def _publish_lengths(self, verdict, frame_id, stamp):
        """Publish ~/leg_lengths of a forwarded pose (held: the held one's)."""
        if verdict.forwarded is None:
            return
        if verdict.evaluation is not None and not verdict.held:
            self._forwarded_lengths = None      # unknown if the next fails
            self._forwarded_lengths = [
                float(d) for d in verdict.evaluation.lengths]
        if self._forwarded_lengths is not None and \
                self.legs_pub.get_subscription_count():
            legs = self._legs
            legs.header.stamp.sec, legs.header.stamp.nanosec = stamp
            legs.header.frame_id = frame_id
            legs.position = self._forwarded_lengths
            self.legs_pub.publish(legs)

    def _publish_markers(self, verdict, frame_id, stamp):
        """Publish ~/markers of a forwarded pose, while subscribed (<= 30 Hz)."""
        if verdict.forwarded is None or \
                not self.markers_pub.get_subscription_count():
            return
        now = self.get_clock().now().nanoseconds
        if self._markers_ns is not None and \
                0 <= now - self._markers_ns < 1e9 / MARKER_RATE:
            return
        array = self.markers.build(verdict, frame_id, stamp)
        if array is not None:
            self._markers_ns = now
            self.markers_pub.publish(array)

    # -- the measured pose ------------------------------------------------
    def _on_lengths(self, msg):
        """Solve a measurement of the leg lengths; never raises."""
        try:
            now = self.get_clock().now().nanoseconds
            result, reason = self.measured.update(msg, now)
            if result is None:
                self._warn('measured', f'measured pose: {reason}')
                return
            out = self._measured_msg
            out.header = msg.header
            if not out.header.frame_id:
                out.header.frame_id = self.guard.config.expected_frame_id
            p, q = out.pose.position, out.pose.orientation
            p.x, p.y, p.z = result.position
            q.x, q.y, q.z, q.w = result.orientation
            self.measured_pub.publish(out)
            self._margin.data = float(self.guard.metric_of(result.evaluation))
            self.margin_measured_pub.publish(self._margin)
        except Exception as e:  # noqa: BLE001 - last resort: keep serving
            self.measured.failures += 1
            self.measured.stale = True
            self._warn('measured', f'measured pose: internal error '
                       f'({type(e).__name__}): {e}')

    def _report(self, stamp, frame_id, verdict):
        v = verdict.verdict
        self.totals[v] += 1
        self.window[v] += 1
        for code in verdict.codes:
            self.code_totals[code] += 1
        metric = verdict.metric
        self.last_metric = metric
        if metric < self.window_min:
            self.window_min = metric
        if verdict.reason:
            self._warn(verdict.codes[0] if verdict.codes else v,
                       f'{v}: {verdict.reason}')
        if self.margin_pub.get_subscription_count():
            self._margin.data = float(metric)
            self.margin_pub.publish(self._margin)
        if not self.status_pub.get_subscription_count():
            return          # nobody listens: skip formatting (~25 us)
        level = LEVEL.get(v, DiagnosticStatus.ERROR)
        try:
            values = self._values(verdict)
        except Exception as exc:  # noqa: BLE001 - the verdict goes out
            # figures that cannot be formatted: the verdict (and so the
            # count of one ~/status per input) still goes out, as an error
            reason = (f'cannot report the figures ({type(exc).__name__}): '
                      f'{exc}')
            self._warn('report', f'report: {reason}')
            level = DiagnosticStatus.ERROR
            values = [KeyValue(key='verdict', value=v),
                      KeyValue(key='metric', value=repr(metric)),
                      KeyValue(key='reason', value='; '.join(
                          filter(None, (verdict.reason, reason))))]
        array = self._status
        status = array.status[0]
        status.level = level
        status.message = v
        status.values = values
        header = array.header
        header.stamp.sec, header.stamp.nanosec = stamp
        header.frame_id = frame_id
        self.status_pub.publish(array)

    def _values(self, verdict):
        """Return the key/values of a verdict's ``~/status``."""
        # One preallocated message each: publish() serializes at once.
        kv = self._kv
        kv['verdict'].value = verdict.verdict
        kv['metric'].value = _num(verdict.metric)
        values = [kv['verdict'], kv['metric']]
        e = verdict.evaluation
        if e is not None:
            kv['det_j'].value = _num(e.det_j)
            kv['det_normalized'].value = _num(e.det_normalized)
            kv['distance'].value = _num(e.distance)
            kv['polynomial'].value = _num(e.polynomial)
            g = e.gradient.tolist()
            kv['gradient'].value = ','.join(_num(c) for c in g)
            values += [kv['det_j'], kv['det_normalized'], kv['distance'],
                       kv['polynomial'], kv['gradient']]
        if verdict.crossing_s:
            kv['crossing_s'].value = ','.join(
                _num(s) for s in verdict.crossing_s)
            values.append(kv['crossing_s'])
        if verdict.executable_fraction is not None:
            kv['executable_fraction'].value = _num(
                verdict.executable_fraction)
            values.append(kv['executable_fraction'])
        if verdict.codes:
            kv['codes'].value = ','.join(verdict.codes)
            values.append(kv['codes'])
        if verdict.reason:
            kv['reason'].value = verdict.reason
            values.append(kv['reason'])
        return values

    def _warn(self, key, message):
        """Log ``message`` at most once a second per ``key``.

        The key is a verdict's first code (``invalid:non_finite``,
        ``crossing:touch``, ...) or the kind of a failure, never text
        from the input, so that a stream of distinct bad inputs is still
        throttled; the table is bounded (:data:`WARNED`) all the same.
        """
        if not self.context.ok():
            return          # shutting down: rosout is gone
        now = self.get_clock().now().nanoseconds
        if now - self._warned.get(key, -10**19) >= 1_000_000_000:
            if len(self._warned) >= WARNED:
                self._warned = {k: t for k, t in self._warned.items()
                                if now - t < 1_000_000_000}
            self._warned[key] = now
            self.get_logger().warn(message)

    # -- /diagnostics -----------------------------------------------------
    def _publish_diagnostics(self):
        cfg = self.guard.config
        w = self.window
        rejected = sum(w[v] for v in VERDICTS if v.startswith('reject'))
        level = (DiagnosticStatus.ERROR if rejected else
                 DiagnosticStatus.WARN if w['flag'] + w['escape'] + w['clamp']
                 else DiagnosticStatus.OK)
        total = sum(w.values())
        message = (f'{total} poses: {rejected} rejected, {w["clamp"]} '
                   f'clamped, {w["flag"]} flagged'
                   if total else 'no pose commands in the last period')
        values = [_kv(f'count_{v}', str(w[v])) for v in VERDICTS]
        values += [_kv(f'total_{v}', str(self.totals[v])) for v in VERDICTS]
        values += [_kv(f'code_{c}', str(n)) for c, n in
                   sorted(self.code_totals.items())]
        if self.window_min < math.inf:      # none in an idle period
            values.append(_kv('min_metric', _num(self.window_min)))
        if not math.isnan(self.last_metric):
            values.append(_kv('metric', _num(self.last_metric)))
        values += self._measured_values()
        values += [
            _kv('workspace', self.workspace),
            _kv('reference', self.reference),
            _kv('metric_name', cfg.metric),
            _kv('reject_band', _num(cfg.reject_band)),
            _kv('warn_band', _num(cfg.warn_band)),
            _kv('leave_factor', _num(cfg.leave_factor)),
            _kv('mode', cfg.mode),
            _kv('mechanism', self.mechanism.name),
            _kv('mechanism_type', self.mechanism.mechanism_type)]
        array = DiagnosticArray(status=[DiagnosticStatus(
            level=level, name=f'{self.get_name()}: singularity guard',
            message=message, hardware_id=self.mechanism.name,
            values=values)])
        array.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(array)
        self.window = Counter()
        self.window_min = math.inf

    def _measured_values(self):
        """Key/values of the measured pose for /diagnostics."""
        m = self.measured
        values = [_kv('fk_failures', str(m.failures))]
        if m.last is None:
            return values
        values.append(_kv('measured_margin', _num(
            self.guard.metric_of(m.last.result.evaluation))))
        values.append(_kv('measured_stale', str(m.stale).lower()))
        last = self.guard.last_pose
        translation, rotation = m.following_error(last)
        if not math.isnan(translation):
            values.append(_kv('following_error_translation',
                              _num(translation)))
            values.append(_kv('following_error_rotation_deg',
                              _num(rotation)))
        return values


def _check_reference(reference, timeout):
    """Raise ValueError for a bad ``reference`` or ``measured_timeout``."""
    if reference not in REFERENCES:
        raise ValueError(f'reference must be one of {", ".join(REFERENCES)}'
                         f', got {reference!r}')
    if not isinstance(timeout, (int, float)) or not 0.0 < timeout < math.inf:
        raise ValueError(f'measured_timeout must be a positive number of '
                         f'seconds, got {timeout!r}')


def _certify_workspace(mechanism, budget):
    """Certify the geometry's limited workspace; return a line for it.

    The region is the limits' position box and rotation bound (both
    needed); the answer is ``certified (sign, bound)``, ``singular
    (witness)``, ``undecided`` or why it was not asked.
    """
    limits = mechanism.limits
    if limits is None or limits.position_min is None or \
            limits.position_max is None or limits.rotation is None:
        return 'not certified (no position box and rotation limit)'
    if budget <= 0.0:
        return 'not certified (certify_time_budget 0)'
    try:
        r = certify(mechanism, limits.position_min, limits.position_max,
                    limits.rotation, time_budget=budget, refine=0)
    except ValueError as e:
        return f'not certified ({e})'
    if r.result == 'certified':
        return (f'certified (sign {r.sign:+d}, |det J_n| >= '
                f'{r.min_abs_det_normalized_bound:.3g}, {r.boxes} boxes)')
    if r.result == 'singular':
        w = r.witness or (r.witness_pair or [{}])[0]
        where = ', '.join(f'{k} {_brief(v)}' for k, v in w.items()
                          if k in ('position', 'orientation'))
        return f'singular (witness {where})'
    return (f'undecided ({r.unresolved} boxes unresolved after '
            f'{r.seconds:.3g} s)')


def _brief(values):
    try:
        return '[' + ', '.join(f'{float(v):.4g}' for v in values) + ']'
    except TypeError:
        return str(values)


def main(args=None):
    """Entry point of ``ros2 run fpm_guard guard``; returns the exit code."""
    try:
        rclpy.init(args=args)
    except KeyboardInterrupt:
        return 0
    except RuntimeError as e:   # rclpy's RCLError: a params file, ROS args
        unknown = type(e).__name__ == 'UnknownROSArgsError'
        sys.stderr.write('fpm_guard: error: '
                         + ('unknown ROS arguments: ' if unknown else '')
                         + f'{e}\n')
        return 1
    executor = SingleThreadedExecutor()
    try:
        node = GuardNode()
    except KeyboardInterrupt:
        rclpy.try_shutdown()
        return 0
    except Exception as e:  # noqa: BLE001 - one clear line, then exit 1
        if not rclpy.ok():      # a signal shut the context during start-up
            return 0
        sys.stderr.write(f'fpm_guard: error: {e}\n')
        rclpy.try_shutdown()
        return 1
    transport.spin(node, executor)
    return 0


if __name__ == '__main__':
    sys.exit(main())
