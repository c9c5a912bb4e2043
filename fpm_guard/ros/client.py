"""A small rclpy client of the guard node, for the demo and the tests.

:func:`start_node` runs the real node in its own process (with this
interpreter and a copy of the environment); :class:`GuardClient` publishes
``pose_cmd``, collects ``pose_safe``, ``~/status``, ``~/margin`` and
``/diagnostics`` in a background executor thread, and sets the node's
parameters.

This module ships in the package because ``python -m fpm_guard.ros.demo``
(:mod:`fpm_guard.ros.demo`) uses it.  What only the tests need (a
readiness handshake and sentinels that prove the node has answered, the
other parameter services, ``~/reset``) is ``test/rosclient.py``, not
installed.
"""

import math
import os
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.msg import ParameterValue
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from std_msgs.msg import Float64


def ros_environment(domain_id=None):
    """Loopback discovery and a domain id, for this process and its child.

    Sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and (unless set) a
    ``ROS_DOMAIN_ID`` in 1..101 from the pid in ``os.environ`` (call before
    ``rclpy.init``), and returns a copy for the node process.
    """
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 101))
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return dict(os.environ)


def start_node(ros_args=(), env=None, module='fpm_guard.ros', **kwargs):
    """Start the guard node in a child process; returns the Popen.

    Its stdout and stderr are pipes unless ``kwargs`` say otherwise (a
    node that runs long and logs much needs a file or a reader: a full
    pipe blocks it).
    """
    cmd = [sys.executable, '-m', module]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    kwargs.setdefault('stdout', subprocess.PIPE)
    kwargs.setdefault('stderr', subprocess.PIPE)
    return subprocess.Popen(cmd, env=env or ros_environment(), text=True,
                            **kwargs)


def stop_node(proc, sig=signal.SIGINT, timeout=10.0):
    """Send ``sig`` and wait; returns ``(returncode, stdout, stderr)``."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err


def pose_msg(position, orientation, frame_id='base', stamp_ns=0):
    """Build a PoseStamped from plain numbers."""
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec = int(stamp_ns // 1_000_000_000)
    msg.header.stamp.nanosec = int(stamp_ns % 1_000_000_000)
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(v) for v in position)
    o.x, o.y, o.z, o.w = (float(v) for v in orientation)
    return msg


def z_twist(degrees, height=0.3):
    """Pose of the demo platform twisted about the vertical axis.

    ``(position, quaternion)`` as tuples: centred at ``height``, turned by
    ``degrees`` about z from the home orientation (the Fichter twist is
    singular at +-90 degrees).  For the demo (the tests have their own,
    ``test/helpers.twist``).
    """
    h = math.radians(degrees) / 2
    return (0.0, 0.0, height), (0.0, 0.0, math.sin(h), math.cos(h))


def status_values(array):
    """``{key: value}`` of a ``~/status`` DiagnosticArray."""
    return {kv.key: kv.value for kv in array.status[0].values}


def _param_value(value):
    v = ParameterValue()
    if isinstance(value, bool):
        v.type, v.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        v.type, v.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        v.type, v.double_value = ParameterType.PARAMETER_DOUBLE, value
    else:
        v.type, v.string_value = ParameterType.PARAMETER_STRING, str(value)
    return v


def _exited(proc):
    err = proc.stderr.read() if proc.stderr is not None else ''
    return RuntimeError(f'guard node exited ({proc.returncode}): {err}')


class GuardClient:
    """Talks to one guard node over real rclpy topics.

    The node is ``<namespace>/<node_name>``; its topics ``pose_cmd`` and
    ``pose_safe`` are taken in ``namespace`` (absolute names are kept), its
    summary from ``diagnostics``.
    """

    def __init__(self, node_name='fpm_guard', pose_cmd='pose_cmd',
                 pose_safe='pose_safe', depth=1000, context=None,
                 watch_status=True, namespace='', diagnostics='/diagnostics'):
        namespace = namespace.rstrip('/')
        self.node = Node('fpm_guard_client', namespace=namespace or '/',
                         context=context)
        base = f'{namespace}/{node_name}'
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.safe, self.status, self.diagnostics = [], [], []
        self.margin = []
        self.pub = self.node.create_publisher(PoseStamped, pose_cmd, qos)
        self.safe_sub = self.node.create_subscription(
            PoseStamped, pose_safe, self._keep(self.safe), qos)
        self.status_sub = self.diag_sub = self.margin_sub = None
        if watch_status:
            self.margin_sub = self.node.create_subscription(
                Float64, f'{base}/margin', self._keep(self.margin),
                QoSProfile(depth=depth))
            self.status_sub = self.node.create_subscription(
                DiagnosticArray, f'{base}/status',
                self._keep(self.status), QoSProfile(depth=depth))
            self.diag_sub = self.node.create_subscription(
                DiagnosticArray, diagnostics, self._keep(self.diagnostics),
                QoSProfile(depth=100))
        self.set_client = self.node.create_client(
            SetParameters, f'{base}/set_parameters')
        #: Exceptions of the spin thread (it goes on spinning).
        self.spin_errors = []
        self._create_more(base)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self.thread.start()

    def _create_more(self, base):
        """Create a subclass's own entities of the node ``base``.

        Called before the spin thread starts (entities created while it
        spins race with its wait set); here nothing.
        """

    def _spin(self):
        while self._running:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception as e:  # noqa: BLE001 - see spin_errors
                if not self._running or not self.executor.context.ok():
                    return          # closing, or the context shut down
                # anything else: keep spinning (a dead thread would only
                # show as answers that never come), and keep the error
                self.spin_errors.append(e)
                time.sleep(0.01)

    def _keep(self, store):
        def callback(msg):
            stamp = time.perf_counter()
            with self.lock:
                store.append((stamp, msg))
        return callback

    def wait_matched(self, timeout=20.0, proc=None, settle=0.5):
        """Wait until both legs match; raises RuntimeError on timeout.

        A reader that sees the node's writer does not prove that the writer
        has matched the reader yet (discovery runs on both sides, and the
        guard skips ``~/status`` while it has no subscriber), so a short
        ``settle`` time follows.  The tests' ``SyncClient.wait_ready``
        (``test/rosclient.py``) proves it instead, with commands; after a
        node was killed, use that.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc is not None and proc.poll() is not None:
                raise _exited(proc)
            if (self.pub.get_subscription_count() >= 1
                    and self.safe_sub.get_publisher_count() >= 1
                    and (self.status_sub is None
                         or self.status_sub.get_publisher_count() >= 1)
                    and (self.margin_sub is None
                         or self.margin_sub.get_publisher_count() >= 1)
                    and self.set_client.service_is_ready()):
                time.sleep(settle)
                return
            time.sleep(0.05)
        raise RuntimeError('guard node did not match within '
                           f'{timeout:.0f} s')

    def send(self, position, orientation, frame_id='base', stamp_ns=None):
        """Publish one command; returns the message."""
        if stamp_ns is None:
            stamp_ns = time.time_ns()
        msg = pose_msg(position, orientation, frame_id, stamp_ns)
        self.pub.publish(msg)
        return msg

    def wait_status(self, count, timeout=10.0):
        """Wait until ``count`` statuses arrived; returns them (messages)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.status) >= count:
                    break
            time.sleep(0.005)
        with self.lock:
            return [m for _, m in self.status]

    def drain_safe(self, settle=0.3):
        """All ``pose_safe`` messages so far, after a short settle time.

        The tests' ``SyncClient.sync`` knows when they have all come,
        without the wait.
        """
        time.sleep(settle)
        with self.lock:
            return [m for _, m in self.safe]

    def clear(self):
        """Forget what has been received."""
        with self.lock:
            self.safe.clear()
            self.status.clear()
            self.margin.clear()
            self.diagnostics.clear()

    def _call(self, client, request, timeout, retry=None):
        """Call a service; with ``retry``, send again every ``retry`` s."""
        deadline = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            until = deadline if retry is None else min(
                deadline, time.monotonic() + retry)
            while not future.done() and time.monotonic() < until:
                time.sleep(0.005)
            if future.done():
                return future.result()
            if time.monotonic() >= deadline:
                raise RuntimeError(
                    f'service {client.srv_name} did not answer within '
                    f'{timeout:.0f} s (server matched: '
                    f'{client.service_is_ready()})')

    def set_parameters(self, timeout=10.0, **values):
        """``set_parameters``: one result ``(successful, reason)`` each."""
        req = SetParameters.Request(parameters=[
            Parameter(name=k, value=_param_value(v))
            for k, v in values.items()])
        res = self._call(self.set_client, req, timeout)
        return [(r.successful, r.reason) for r in res.results]

    def close(self):
        """Stop the spin thread and destroy the node."""
        self._running = False
        self.thread.join(timeout=2.0)
        self.executor.shutdown()
        self.node.destroy_node()


def init(args=None):
    """``rclpy.init`` unless already initialized."""
    if not rclpy.ok():
        rclpy.init(args=args)
