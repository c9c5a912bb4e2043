"""The guard node: a singularity safety filter for pose commands.

Subscribes ``pose_cmd`` (``geometry_msgs/PoseStamped``), republishes every
accepted command unchanged on ``pose_safe``, one ``~/status``
(``diagnostic_msgs/DiagnosticArray``) and one ``~/margin``
(``std_msgs/Float64``) per input, and a summary on ``/diagnostics`` about
once a second.  The mathematics is in :mod:`fpm_guard.core`; this module
only converts messages and parameters.

Run: ``ros2 run fpm_guard guard --ros-args --params-file guard.yaml`` or
``python -m fpm_guard.ros.node --ros-args ...``.
"""

from collections import Counter
import math
import sys

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
from fpm_guard.core import Mechanism
from fpm_guard.core.guard import default_bands
from fpm_guard.core.guard import Guard
from fpm_guard.core.guard import Verdict
from fpm_guard.core.guard import VERDICTS
from fpm_guard.ros import parameters
from fpm_guard.ros import transport
from fpm_guard.ros.wire import restamp
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

LEVEL = {'pass': DiagnosticStatus.OK, 'flag': DiagnosticStatus.WARN,
         'escape': DiagnosticStatus.WARN}
BIG = 1e12
#: Throttled warnings remembered at most (see GuardNode._warn).
WARNED = 256
STATUS_KEYS = ('verdict', 'metric', 'det_j', 'det_normalized', 'distance',
               'polynomial', 'gradient', 'crossing_s', 'codes', 'reason')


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
        self.create_timer(1.0, self._publish_diagnostics)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.get_logger().info(
            f'guarding {self.mechanism.name} ({self.mechanism.mechanism_type})'
            f': metric {self.guard.config.metric}, reject <= '
            f'{self.guard.config.reject_band:g}, warn <= '
            f'{self.guard.config.warn_band:g}')

    # -- parameters -------------------------------------------------------
    def _on_set_parameters(self, params):
        """Validate a change against the current values (no state change)."""
        changes = {p.name: p.value for p in params if p.name in self._params}
        try:
            parameters.config(self._merged(changes))
        except (TypeError, ValueError) as e:
            return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params):
        """Apply a validated change (rclpy's post-set callback)."""
        changes = {p.name: p.value for p in params if p.name in self._params}
        if changes:
            self._params = self._merged(changes)
            self.guard.config = parameters.config(self._params)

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
        after start-up.  Parameters and totals are kept.
        """
        self.guard.reset()
        self.last_safe = None
        response.success = True
        response.message = 'last forwarded pose forgotten'
        self.get_logger().info('reset: last forwarded pose forgotten')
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
                verdict = self.guard.step(v[:3], v[3:], frame_id)
                self._forward(verdict, data, stamp)
        except Exception as e:  # noqa: BLE001 - last resort: keep serving
            verdict = Verdict('reject_invalid', reason=(
                f'internal error ({type(e).__name__}): {e}'),
                codes=('invalid:internal',))
        try:
            self._report(stamp, frame_id, verdict)
        except Exception as e:  # noqa: BLE001 - last resort: keep serving
            self._warn('report', f'report: cannot report a verdict '
                       f'({type(e).__name__}): {e}')

    def _forward(self, verdict, data, stamp):
        """Publish what :meth:`Guard.step` sends out (the same bytes).

        Undecodable bytes are never forwarded, whatever the mode: a reader
        could not use them, and an empty sample stalls the writer that
        sends it (Fast DDS).
        """
        if verdict.forwarded is None:
            return
        if verdict.held:
            self.safe_pub.publish(restamp(self.last_safe, data)
                                  or transport.held_message(self.last_safe, stamp))
            return
        if verdict.evaluation is not None:
            self.last_safe = data       # the bytes of Guard.last
        self.safe_pub.publish(data)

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
                 DiagnosticStatus.WARN if w['flag'] + w['escape'] else
                 DiagnosticStatus.OK)
        total = sum(w.values())
        message = (f'{total} poses: {rejected} rejected, {w["flag"]} flagged'
                   if total else 'no pose commands in the last period')
        values = [_kv(f'count_{v}', str(w[v])) for v in VERDICTS]
        values += [_kv(f'total_{v}', str(self.totals[v])) for v in VERDICTS]
        values += [_kv(f'code_{c}', str(n)) for c, n in
                   sorted(self.code_totals.items())]
        if self.window_min < math.inf:      # none in an idle period
            values.append(_kv('min_metric', _num(self.window_min)))
        if not math.isnan(self.last_metric):
            values.append(_kv('metric', _num(self.last_metric)))
        values += [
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
