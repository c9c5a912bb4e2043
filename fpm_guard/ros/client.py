"""A small rclpy client of the guard node, for the demo, tests and bench.

:func:`start_node` runs the real node in its own process (with this
interpreter and a copy of the environment); :class:`GuardClient` publishes
``pose_cmd``, collects ``pose_safe``, ``~/status``, ``~/margin`` and
``/diagnostics`` in a background executor thread, and calls the node's
parameter and ``~/reset`` services.

It knows when the node has answered, without sleeping:
:meth:`GuardClient.wait_ready` (every leg matched both ways and the node
serving) and :meth:`GuardClient.sync` (a sentinel command whose answers
mark the end of everything the node sent before it).

This module ships in the package because ``python -m fpm_guard.ros.demo``
(:mod:`fpm_guard.ros.demo`) uses it; the tests and ``bench/`` use it too.
Code that only tests need lives in ``test/`` and is not installed.
"""

from collections import namedtuple
import math
import os
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from fpm_guard.core.guard import ACCEPTED
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import Parameter
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.msg import ParameterValue
from rcl_interfaces.srv import GetParameters
from rcl_interfaces.srv import ListParameters
from rcl_interfaces.srv import SetParameters
from rcl_interfaces.srv import SetParametersAtomically
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

#: The demo hexapod's home pose: the readiness probes of
#: :meth:`GuardClient.wait_ready`.
HOME = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
#: The sentinel of :meth:`GuardClient.sync`: near the demo hexapod's home
#: (``|det J_n|`` ~3.68, far above any band), 1 degree about z and a few
#: millimetres off, so that its metric is none of the usual test poses'.
#: Sentinel ``k`` is raised by ``k % 1000`` micrometres, so that its metric
#: (on ``~/status``, ``~/margin`` and ``/diagnostics``) is its own.
PROBE = ((0.004, -0.003, 0.302), (0.0, 0.0, 0.00872654, 0.99996192))
#: ``header.stamp.sec`` of the readiness probes and of the sentinels (the
#: ``nanosec`` counts them); no real command is stamped before 1970.
READY_SEC, SYNC_SEC = -1, -2

#: What :meth:`GuardClient.sync` hands back: the messages that came before
#: its sentinel on each topic (``~/status`` and ``pose_safe`` messages,
#: ``~/margin`` values), and the sentinel's own ``{key: value}`` status.
Received = namedtuple('Received', 'status safe margin probe')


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


def _stamped(sec, nanosec):
    """Return a test of a message's ``header.stamp``."""
    def test(msg):
        return msg.header.stamp.sec == sec and msg.header.stamp.nanosec == nanosec
    return test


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
        self.atomic_client = self.node.create_client(
            SetParametersAtomically, f'{base}/set_parameters_atomically')
        self.get_client = self.node.create_client(
            GetParameters, f'{base}/get_parameters')
        self.list_client = self.node.create_client(
            ListParameters, f'{base}/list_parameters')
        self.reset_client = self.node.create_client(Trigger, f'{base}/reset')
        #: Exceptions of the spin thread (it goes on spinning).
        self.spin_errors = []
        self._probes = 0                # probes and sentinels sent
        #: ``{key: value}`` status of the last :meth:`sync` sentinel.
        self.last_probe = None
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self.thread.start()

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
        ``settle`` time follows.  :meth:`wait_ready` proves it instead,
        with commands; after a node was killed, use that.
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

    def wait_ready(self, timeout=30.0, proc=None, period=0.25):
        """Wait until the node serves every leg; raises RuntimeError if not.

        Matching proves nothing about the other side (discovery runs on
        both), and a node killed with SIGKILL stays matched until its lease
        runs out (20 s with Fast DDS's defaults).  So this publishes a
        probe (:data:`HOME`, stamp ``(-1, k)``) every ``period`` until a
        probe's ``~/status``, a probe on ``pose_safe`` and a ``~/margin``
        have come back: each topic is then matched both ways and the node
        serves.  Then :meth:`sync` marks the end of the probes' answers,
        each service is called once (until it answers: a service can be
        ready before its reply can reach this client), ``~/reset`` makes
        the guard forget the probes, and the queues are cleared.  The node
        is then as after start-up, but for its ``/diagnostics`` totals.

        Returns
        -------
        dict
            ``{key: value}`` of the :meth:`sync` sentinel's ``~/status``
            (its ``metric`` also ends up as the ``metric`` of
            ``/diagnostics`` until another command comes).
        """
        if self.status_sub is None:
            raise ValueError('wait_ready needs watch_status=True')
        deadline = time.monotonic() + timeout
        first = self._probes + 1
        with self.lock:
            margins = len(self.margin)

        def probe(msg):
            return (msg.header.stamp.sec == READY_SEC
                    and msg.header.stamp.nanosec >= first)
        while True:
            if proc is not None and proc.poll() is not None:
                raise _exited(proc)
            self._probes += 1
            self.send(*HOME, stamp_ns=self._probes
                      + READY_SEC * 1_000_000_000)
            until = min(deadline, time.monotonic() + period)
            while True:
                with self.lock:
                    answers = [m for _, m in self.status if probe(m)]
                    served = (any(probe(m) for _, m in self.safe)
                              and len(self.margin) > margins)
                for m in answers:
                    v = status_values(m)
                    if v['verdict'] not in ACCEPTED:
                        raise RuntimeError(f'readiness probe refused: {v}')
                if answers and served:
                    break
                if time.monotonic() >= until:
                    break
                time.sleep(0.01)
            if answers and served:
                break
            if time.monotonic() >= deadline:
                raise RuntimeError('guard node did not answer within '
                                   f'{timeout:.0f} s')
        left = max(1.0, deadline - time.monotonic())
        probe_status = self.sync(timeout=left).probe
        for client, request in (
                (self.list_client, ListParameters.Request()),
                (self.get_client, GetParameters.Request(names=['mode'])),
                (self.set_client, SetParameters.Request()),
                (self.atomic_client, SetParametersAtomically.Request()),
                (self.reset_client, None)):
            while not client.service_is_ready():
                if time.monotonic() > deadline:
                    raise RuntimeError(f'service {client.srv_name} not '
                                       f'ready within {timeout:.0f} s')
                time.sleep(0.005)
            left = max(1.0, deadline - time.monotonic())
            if request is None:
                self.reset(timeout=left, retry=period * 4)
            else:
                self._call(client, request, left, retry=period * 4)
        self.clear()
        return probe_status

    def wait_serving(self, timeout=30.0, proc=None, period=0.25):
        """Wait until the node answers; raises RuntimeError on timeout.

        A node killed with SIGKILL stays matched until its lease runs out
        (20 s with Fast DDS's defaults), so after a restart
        :meth:`wait_matched` cannot tell the new node from the dead one.
        This publishes a probe (the demo's home pose, stamp ``(-1, k)``)
        every ``period`` until the ``~/status`` of the latest one comes
        back, whatever its verdict: by then every earlier probe that
        reached the node has been answered (one writer, in order), and
        :meth:`clear` forgets them.  The probes are commands like any
        other: the last one is the guard's last accepted pose.  It proves
        the ``~/status`` leg only; :meth:`wait_ready` proves every leg.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc is not None and proc.poll() is not None:
                raise _exited(proc)
            self._probes += 1
            k = self._probes
            self.send(*HOME, stamp_ns=k + READY_SEC * 1_000_000_000)
            mine = _stamped(READY_SEC, k)
            until = min(deadline, time.monotonic() + period)
            while time.monotonic() < until:
                with self.lock:
                    done = any(mine(m) for _, m in self.status)
                if done:
                    self.clear()
                    return
                time.sleep(0.01)
        raise RuntimeError('guard node did not answer within '
                           f'{timeout:.0f} s')

    def sync(self, timeout=30.0, frame_id='base'):
        """Mark the end of what the node has sent, with a sentinel command.

        Publishes :data:`PROBE` (stamp ``(-2, k)``) and waits for its
        ``~/status``, its ``pose_safe`` and its ``~/margin`` (told apart
        by its metric).  The node answers commands in order, one writer
        per topic, so everything it sent for the commands before the
        sentinel has arrived by then: what came before it on each topic is
        all there is, with no settle time.  The sentinel is a command
        like any other (the guard's last accepted pose afterwards), judged
        with the node's settings: it must be accepted, or this raises
        RuntimeError (a rejected sentinel would not mark ``pose_safe``).

        Returns
        -------
        Received
            The ``~/status`` and ``pose_safe`` messages and the ``~/margin``
            values that came before the sentinel, and the sentinel's
            ``{key: value}`` status; those and the sentinel are forgotten.
        """
        if self.status_sub is None:
            raise ValueError('sync needs watch_status=True')
        self._probes += 1
        k = self._probes
        (x, y, z), orientation = PROBE
        self.send((x, y, z + 1e-6 * (k % 1000)), orientation,
                  frame_id=frame_id, stamp_ns=k + SYNC_SEC * 1_000_000_000)
        deadline = time.monotonic() + timeout
        mine = _stamped(SYNC_SEC, k)
        at_status = self._wait_for(self.status, mine, deadline, 'its ~/status')
        with self.lock:
            values = status_values(self.status[at_status][1])
        if values['verdict'] not in ACCEPTED:
            raise RuntimeError(f'sync sentinel refused: {values}')
        metric = float(values['metric'])
        if not math.isfinite(metric):
            raise RuntimeError(f'sync sentinel without a finite metric '
                               f'(its ~/margin cannot be told): {values}')
        at_safe = self._wait_for(self.safe, mine, deadline, 'its pose_safe')

        def last_is_mine(margins):
            # the sentinel's margin is the last the node sends
            return bool(margins) and math.isclose(
                margins[-1][1].data, metric, rel_tol=1e-7)
        while True:
            with self.lock:
                if last_is_mine(self.margin):
                    at_margin = len(self.margin) - 1
                    break
            if time.monotonic() > deadline:
                raise RuntimeError('sync: no ~/margin of the sentinel')
            time.sleep(0.002)
        with self.lock:
            got = Received([m for _, m in self.status[:at_status]],
                           [m for _, m in self.safe[:at_safe]],
                           [m.data for _, m in self.margin[:at_margin]],
                           values)
            del self.status[:at_status + 1]
            del self.safe[:at_safe + 1]
            del self.margin[:at_margin + 1]
        self.last_probe = values
        return got

    def _wait_for(self, store, test, deadline, what):
        """Return the index in ``store`` of the first message that passes."""
        seen = 0
        while True:
            with self.lock:
                for i in range(seen, len(store)):
                    if test(store[i][1]):
                        return i
                seen = len(store)
            if time.monotonic() > deadline:
                raise RuntimeError(f'sync: {what} did not come')
            time.sleep(0.002)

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

    def wait_diagnostics(self, test, timeout=10.0):
        """Wait for a ``/diagnostics`` summary whose ``{key: value}`` passes.

        Returns the first such (in arrival order) as ``(DiagnosticStatus,
        {key: value})``; raises RuntimeError after ``timeout``.  The node
        sends its summary about once a second; its ``metric`` is that of
        the last command before it, so a summary that shows a
        :meth:`sync` sentinel's metric (each has its own) left after that
        sentinel was answered.
        """
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            with self.lock:
                arrived = [m for _, m in self.diagnostics[seen:]]
            seen += len(arrived)
            for m in arrived:
                values = {kv.key: kv.value for kv in m.status[0].values}
                if test(values):
                    return m.status[0], values
            if time.monotonic() > deadline:
                raise RuntimeError('no such /diagnostics within '
                                   f'{timeout:.0f} s')
            time.sleep(0.02)

    def drain_safe(self, settle=0.3):
        """All ``pose_safe`` messages so far, after a short settle time.

        :meth:`sync` knows when they have all come, without the wait.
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

    def set_parameters_atomically(self, timeout=10.0, **values):
        """``set_parameters_atomically``: one ``(successful, reason)``."""
        req = SetParametersAtomically.Request(parameters=[
            Parameter(name=k, value=_param_value(v))
            for k, v in values.items()])
        r = self._call(self.atomic_client, req, timeout).result
        return r.successful, r.reason

    def get_parameters(self, *names, timeout=10.0):
        """``get_parameters``: ``{name: value}`` (None if undeclared)."""
        res = self._call(self.get_client,
                         GetParameters.Request(names=list(names)), timeout)
        return {n: parameter_value_to_python(v)
                for n, v in zip(names, res.values)}

    def list_parameters(self, timeout=10.0):
        """``list_parameters``: the names of every declared parameter."""
        res = self._call(self.list_client, ListParameters.Request(), timeout)
        return list(res.result.names)

    def reset(self, timeout=10.0, retry=None):
        """Call ``~/reset``: the guard forgets its last forwarded pose.

        Returns ``(success, message)``.
        """
        res = self._call(self.reset_client, Trigger.Request(), timeout,
                         retry=retry)
        return res.success, res.message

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
