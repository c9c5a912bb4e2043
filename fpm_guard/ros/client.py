"""A small rclpy client of the guard node, for the demo, tests and bench.

:func:`start_node` runs the real node in its own process (with this
interpreter and a copy of the environment); :class:`GuardClient` publishes
``pose_cmd``, collects ``pose_safe`` and ``~/status`` in a background
executor thread, and calls the node's parameter services.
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
from rcl_interfaces.srv import SetParametersAtomically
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
    """Start the guard node in a child process; returns the Popen."""
    cmd = [sys.executable, '-m', module]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    return subprocess.Popen(cmd, env=env or ros_environment(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, **kwargs)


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
    """Pose of the demo platform twisted about the vertical axis."""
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


class GuardClient:
    """Talks to one guard node (``node_name``) over real rclpy topics."""

    def __init__(self, node_name='fpm_guard', pose_cmd='pose_cmd',
                 pose_safe='pose_safe', depth=1000, context=None,
                 watch_status=True):
        self.node = Node('fpm_guard_client', context=context)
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
                Float64, f'/{node_name}/margin', self._keep(self.margin),
                QoSProfile(depth=depth))
            self.status_sub = self.node.create_subscription(
                DiagnosticArray, f'/{node_name}/status',
                self._keep(self.status), QoSProfile(depth=depth))
            self.diag_sub = self.node.create_subscription(
                DiagnosticArray, '/diagnostics', self._keep(self.diagnostics),
                QoSProfile(depth=100))
        self.set_client = self.node.create_client(
            SetParameters, f'/{node_name}/set_parameters')
        self.atomic_client = self.node.create_client(
            SetParametersAtomically, f'/{node_name}/set_parameters_atomically')
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self.thread.start()

    def _spin(self):
        while self._running:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context shut down
                return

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
        ``settle`` time follows.  After a node was killed, use
        :meth:`wait_serving`.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc is not None and proc.poll() is not None:
                raise RuntimeError('guard node exited: '
                                   + proc.stderr.read())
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

    def wait_serving(self, timeout=30.0, proc=None, period=0.25):
        """Wait until the node answers; raises RuntimeError on timeout.

        A node killed with SIGKILL stays matched until its lease runs out
        (20 s with Fast DDS's defaults), so after a restart
        :meth:`wait_matched` cannot tell the new node from the dead one.
        This publishes a probe (the demo's home pose, stamp ``(-1, k)``)
        every ``period`` until the ``~/status`` of the latest one comes
        back: by then every earlier probe that reached the node has been
        answered (one writer, in order), and :meth:`clear` forgets them.
        The probes are commands like any other: the last one is the
        guard's last accepted pose.
        """
        deadline = time.monotonic() + timeout
        k = 0
        while time.monotonic() < deadline:
            if proc is not None and proc.poll() is not None:
                raise RuntimeError('guard node exited: '
                                   + proc.stderr.read())
            k += 1
            self.send((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0),
                      stamp_ns=k - 1_000_000_000)
            until = min(deadline, time.monotonic() + period)
            while time.monotonic() < until:
                with self.lock:
                    done = any(m.header.stamp.sec == -1
                               and m.header.stamp.nanosec == k
                               for _, m in self.status)
                if done:
                    self.clear()
                    return
                time.sleep(0.01)
        raise RuntimeError('guard node did not answer within '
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
        """All ``pose_safe`` messages so far, after a short settle time."""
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

    def _call(self, client, request, timeout):
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        if not future.done():
            raise RuntimeError('parameter service did not answer')
        return future.result()

    def set_parameters(self, timeout=10.0, **values):
        """``set_parameters``: one result ``(successful, reason)`` each."""
        req = SetParameters.Request(parameters=[
            Parameter(name=k, value=_param_value(v))
            for k, v in values.items()])
        res = self._call(self.set_client, req, timeout)
        return [(r.successful, r.reason) for r in res.results]

    def set_parameters_atomically(self, timeout=10.0, **values):
        """``set_parameters_atomically``: one ``(successful, reason)``."""
        req = SetParametersAtomically.Request(parameters=[
            Parameter(name=k, value=_param_value(v))
            for k, v in values.items()])
        r = self._call(self.atomic_client, req, timeout).result
        return r.successful, r.reason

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
