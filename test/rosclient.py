"""The tests' rclpy client of the guard node: the package's, plus a handshake.

:class:`SyncClient` is :class:`fpm_guard.ros.client.GuardClient` (what the
demo uses: publish commands, collect the answers, set parameters) plus
what only the tests need, so that it is not installed with the package:

- :meth:`SyncClient.wait_ready`: every leg matched both ways and the node
  serving, proved with commands, not sleeps;
- :meth:`SyncClient.sync`: a sentinel command whose answers mark the end
  of everything the node sent before it;
- the summaries on ``/diagnostics``, the other parameter services and
  ``~/reset``.
"""

from collections import namedtuple
import math
import time

from fpm_guard.core.guard import ACCEPTED
from fpm_guard.ros.client import _exited
from fpm_guard.ros.client import _param_value
from fpm_guard.ros.client import GuardClient
from fpm_guard.ros.client import status_values
from rcl_interfaces.msg import Parameter
from rcl_interfaces.srv import GetParameters
from rcl_interfaces.srv import ListParameters
from rcl_interfaces.srv import SetParameters
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import parameter_value_to_python
from std_srvs.srv import Trigger

#: The demo hexapod's home pose: the readiness probes of
#: :meth:`SyncClient.wait_ready`.
HOME = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
#: The sentinel of :meth:`SyncClient.sync`: near the demo hexapod's home
#: (``|det J_n|`` ~3.68, far above any band), 1 degree about z and a few
#: millimetres off, so that its metric is none of the usual test poses'.
#: Sentinel ``k`` is raised by ``k % 1000`` micrometres, so that its metric
#: (on ``~/status``, ``~/margin`` and ``/diagnostics``) is its own.
PROBE = ((0.004, -0.003, 0.302), (0.0, 0.0, 0.00872654, 0.99996192))
#: ``header.stamp.sec`` of the readiness probes and of the sentinels (the
#: ``nanosec`` counts them); no real command is stamped before 1970.
READY_SEC, SYNC_SEC = -1, -2

#: What :meth:`SyncClient.sync` hands back: the messages that came before
#: its sentinel on each topic (``~/status`` and ``pose_safe`` messages,
#: ``~/margin`` values), and the sentinel's own ``{key: value}`` status.
Received = namedtuple('Received', 'status safe margin probe')


def _stamped(sec, nanosec):
    """Return a test of a message's ``header.stamp``."""
    def test(msg):
        return msg.header.stamp.sec == sec and msg.header.stamp.nanosec == nanosec
    return test


class SyncClient(GuardClient):
    """A :class:`GuardClient` that knows when the node has answered.

    The same arguments; it adds the clients of ``get_parameters``,
    ``list_parameters``, ``set_parameters_atomically`` and ``~/reset``
    (before the spin thread starts).
    """

    def _create_more(self, base):
        create = self.node.create_client
        self.atomic_client = create(SetParametersAtomically,
                                    f'{base}/set_parameters_atomically')
        self.get_client = create(GetParameters, f'{base}/get_parameters')
        self.list_client = create(ListParameters, f'{base}/list_parameters')
        self.reset_client = create(Trigger, f'{base}/reset')
        self._probes = 0                # probes and sentinels sent
        #: ``{key: value}`` status of the last :meth:`sync` sentinel.
        self.last_probe = None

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
