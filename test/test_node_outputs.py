"""The node's outputs beyond pose_safe, over real rclpy and Fast DDS.

``on_reject: clamp`` (the clamped pose on the wire with the command's
header), ``~/leg_lengths``, ``~/markers``, the start-up workspace
certificate in ``/diagnostics``, the measured pose from
``leg_lengths_measured`` (``~/pose_measured``, ``~/margin_measured``, FK
failures) and ``reference: measured``.  Leg lengths are computed here from
the geometry (rotation matrix from the quaternion, ``|t + R a_i - B_i|``),
not with the core.
"""

import math
import threading
import time

from forkserver import start_node
from fpm_guard.ros.client import status_values
from fpm_guard.ros.client import stop_node
from geometry_msgs.msg import PoseStamped
from helpers import twist
import numpy as np
import pytest
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rosclient import SyncClient
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray
import yaml

DEMO = 'config/geometry/demo_hexapod.yaml'
#: The limits of the test geometry: at z = 0.34 the legs (0.378 m) are past
#: the 0.37 m stroke; home (0.343 m) is inside; the region certifies.
LIMITS = {'leg_length': [0.26, 0.37],
          'position': {'min': [-0.05, -0.05, 0.25],
                       'max': [0.05, 0.05, 0.35]},
          'rotation': 20}
HOME = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))


def _geometry():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    data = yaml.safe_load((root / DEMO).read_text())
    data.pop('limits', None)
    return data


def rotation(q):
    """Rotation matrix of a quaternion (x, y, z, w), normalized here."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def leg_lengths(data, position, orientation):
    """Return the six leg lengths of a pose, from the geometry's points."""
    base = np.array(data['base_points'], dtype=float)
    plat = np.array(data['platform_points'], dtype=float)
    p = np.asarray(position, dtype=float) + plat @ rotation(orientation).T
    return np.linalg.norm(p - base, axis=1)


class Listener:
    """Keep every message of a few topics (on the client's node)."""

    def __init__(self, node, topics):
        self.lock = threading.Lock()
        self.got = {name: [] for name, _, _ in topics}
        self.subs = [node.create_subscription(
            kind, name, self._keep(name), qos) for name, kind, qos in topics]

    def _keep(self, name):
        def callback(msg):
            with self.lock:
                self.got[name].append(msg)
        return callback

    def matched(self):
        return all(s.get_publisher_count() >= 1 for s in self.subs)

    def wait(self, name, count=1, timeout=15.0, where=None):
        """Return the messages of ``name`` once ``count`` (matching) came."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                msgs = [m for m in self.got[name]
                        if where is None or where(m)]
            if len(msgs) >= count:
                return msgs
            time.sleep(0.01)
        raise AssertionError(f'{count} messages on {name} did not arrive '
                             f'(got {len(msgs)})')

    def clear(self):
        with self.lock:
            for v in self.got.values():
                v.clear()


def _stamped(msg, sec, nanosec):
    return msg.header.stamp.sec == sec and msg.header.stamp.nanosec == nanosec


def _reset(client):
    cl = client.node.create_client(Trigger, '/fpm_guard/reset')
    assert cl.wait_for_service(timeout_sec=10.0)
    future = cl.call_async(Trigger.Request())
    deadline = time.monotonic() + 10.0
    while not future.done():
        assert time.monotonic() < deadline
        time.sleep(0.01)
    client.node.destroy_client(cl)
    assert future.result().success


def _start(tmp_path_factory, data, *params):
    path = tmp_path_factory.mktemp('geometry') / 'limited.yaml'
    path.write_text(yaml.safe_dump(data))
    args = ['-p', f'geometry_file:={path}']
    for p in params:
        args += ['-p', p]
    proc = start_node(args)
    client = SyncClient()
    listen = Listener(client.node, [
        ('/fpm_guard/leg_lengths', JointState, QoSProfile(depth=100)),
        ('/fpm_guard/markers', MarkerArray, QoSProfile(depth=100)),
        ('/fpm_guard/pose_measured', PoseStamped, QoSProfile(depth=100)),
        ('/fpm_guard/margin_measured', Float64, QoSProfile(depth=100))])
    lengths_pub = client.node.create_publisher(
        JointState, 'leg_lengths_measured', qos_profile_sensor_data)
    client.wait_ready(proc=proc)
    deadline = time.monotonic() + 20.0
    while not (listen.matched() and lengths_pub.get_subscription_count()):
        assert time.monotonic() < deadline, 'outputs did not match'
        time.sleep(0.01)
    # the node publishes markers and leg lengths only once it sees a
    # subscriber, which can be later than the subscriber sees the node:
    # probe until both come back
    deadline = time.monotonic() + 20.0
    k = 0
    while not (listen.got['/fpm_guard/markers']
               and listen.got['/fpm_guard/leg_lengths']):
        assert time.monotonic() < deadline, 'outputs never arrived'
        k += 1
        client.send(*HOME, stamp_ns=k - 2_000_000_000)
        time.sleep(0.1)
    # a sentinel marks the end of the probes' answers (no settle time);
    # ~/reset forgets the probes and the sentinel
    _reset(client)
    client.sync()
    _reset(client)
    client.clear()
    listen.clear()
    return proc, client, listen, lengths_pub


# One node at a time (both are /fpm_guard on pose_cmd): class-scoped.
@pytest.fixture(scope='class')
def limited(ros, tmp_path_factory):
    """Start a node on the demo geometry with LIMITS, ``on_reject: clamp``."""
    data = _geometry()
    data['limits'] = LIMITS
    proc, client, listen, lengths_pub = _start(
        tmp_path_factory, data, 'on_reject:=clamp')
    yield data, proc, client, listen, lengths_pub
    client.close()
    rc, _, err = stop_node(proc)
    assert rc == 0, err


@pytest.fixture(scope='class')
def free(ros, tmp_path_factory):
    """Start a node on the demo geometry without limits (measured pose)."""
    data = _geometry()
    proc, client, listen, lengths_pub = _start(tmp_path_factory, data)
    yield data, proc, client, listen, lengths_pub
    client.close()
    rc, _, err = stop_node(proc)
    assert rc == 0, err


def _exchange(client, pose, sec, nanosec=0, clear=True):
    """Send one command; return its ~/status values.

    The client's queues are emptied first unless ``clear`` is false (then
    only the statuses are).
    """
    if clear:
        client.clear()
    else:
        with client.lock:
            client.status.clear()
    client.send(*pose, stamp_ns=sec * 1_000_000_000 + nanosec)
    status = client.wait_status(1)
    assert len(status) == 1, [(m.header.stamp.sec, m.status[0].message) for m in status]
    assert _stamped(status[0], sec, nanosec)
    return status_values(status[0])


@pytest.mark.xdist_group('test_node_outputs_limited')
class TestLimited:
    """A node with limits, on_reject: clamp."""

    def test_clamp_forwards_the_farthest_admissible_pose(self, limited):
        data, proc, client, listen, _ = limited
        _reset(client)
        _exchange(client, HOME, 10)
        listen.clear()
        values = _exchange(client, ((0.0, 0.0, 0.34), HOME[1]), 11, 7)
        assert values['verdict'] == 'clamp', values
        assert values['codes'].startswith('leg_length_max:'), values
        s = float(values['executable_fraction'])
        # the stroke ends where |legs| = 0.37: z = sqrt(0.37^2 - r^2) with r
        # the legs' horizontal reach at home
        reach = leg_lengths(data, *HOME)[0] ** 2 - 0.3 ** 2
        s_max = (math.sqrt(0.37 ** 2 - reach) - 0.3) / 0.04
        assert 0.9 * s_max < s < s_max
        safe = [m for _, m in client.safe if _stamped(m, 11, 7)]
        assert len(safe) == 1
        m = safe[0]
        assert m.header.frame_id == 'base'
        z = m.pose.position.z
        assert z == pytest.approx(0.3 + 0.04 * s, abs=1e-10)   # s: 9 digits
        lengths = leg_lengths(data, (m.pose.position.x, m.pose.position.y, z),
                              (m.pose.orientation.x, m.pose.orientation.y,
                               m.pose.orientation.z, m.pose.orientation.w))
        assert np.all(lengths < 0.37) and np.all(lengths > 0.26)
        # ~/leg_lengths: the clamped pose's lengths, the command's stamp
        joint = listen.wait('/fpm_guard/leg_lengths',
                            where=lambda j: _stamped(j, 11, 7))[0]
        assert list(joint.name) == [f'leg_{i}' for i in range(1, 7)]
        assert np.allclose(joint.position, lengths, atol=1e-12)
        assert joint.header.frame_id == 'base'
        # the next step starts from the clamped pose: the same command again
        # clamps again, a little farther is not possible (the margin)
        values = _exchange(client, ((0.0, 0.0, 0.34), HOME[1]), 12)
        assert values['verdict'] in ('clamp', 'reject_limits'), values

    def test_leg_lengths_of_every_forwarded_pose(self, limited):
        data, proc, client, listen, _ = limited
        _reset(client)
        listen.clear()
        poses = [twist(k, position=(0.01 * k, -0.005 * k, 0.3 + 0.002 * k))
                 for k in range(5)]
        for k, pose in enumerate(poses):
            assert _exchange(client, pose, 20 + k)['verdict'] == 'pass'
        got = listen.wait('/fpm_guard/leg_lengths', count=5,
                          where=lambda j: 20 <= j.header.stamp.sec < 25)
        assert len(got) == 5
        for k, (pose, joint) in enumerate(zip(poses, got)):
            assert _stamped(joint, 20 + k, 0)
            assert np.allclose(joint.position, leg_lengths(data, *pose),
                               atol=1e-12)
        # an invalid command under clamp is a hold: the held pose's lengths
        # go out with the command's stamp
        listen.clear()
        values = _exchange(client, ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 0.0)), 30)
        assert values['verdict'] == 'reject_invalid'
        assert values['executable_fraction'] == '0'
        _exchange(client, poses[0], 31)
        got = listen.wait('/fpm_guard/leg_lengths', count=2,
                          where=lambda j: j.header.stamp.sec in (30, 31))
        assert [(j.header.stamp.sec) for j in got] == [30, 31]
        assert np.allclose(got[0].position, leg_lengths(data, *poses[-1]),
                           atol=1e-12)
        # under drop, a rejected command sends nothing
        assert client.set_parameters(on_reject='drop') == [(True, '')]
        try:
            listen.clear()
            _exchange(client, ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 0.0)), 32)
            _exchange(client, poses[1], 33)
            got = listen.wait('/fpm_guard/leg_lengths',
                              where=lambda j: j.header.stamp.sec in (32, 33))
            assert [(j.header.stamp.sec) for j in got] == [33]
        finally:
            client.set_parameters(on_reject='clamp')

    def test_markers_while_subscribed(self, limited):
        data, proc, client, listen, _ = limited
        _reset(client)
        listen.clear()
        # at most 30 Hz: the previous test's markers may hold this one
        # back, so the command that shows is the first one 1/30 s later
        time.sleep(1.0 / 30.0 + 0.02)
        _exchange(client, HOME, 40)
        array = listen.wait('/fpm_guard/markers', where=lambda a: a.markers and
                            _stamped(a.markers[0], 40, 0))[0]
        assert array.markers, 'empty MarkerArray'
        for marker in array.markers:
            assert marker.header.frame_id == 'base'
            assert _stamped(marker, 40, 0)
        legs = [m for m in array.markers if m.type == m.LINE_LIST][0]
        ends = np.array([[p.x, p.y, p.z] for p in legs.points]).reshape(6, 2, 3)
        assert np.allclose(np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1),
                           leg_lengths(data, *HOME), atol=1e-9)

    def test_workspace_certified_at_start(self, limited):
        data, proc, client, listen, _ = limited
        client.clear()
        deadline = time.monotonic() + 5.0
        while not client.diagnostics:
            assert time.monotonic() < deadline, 'no /diagnostics'
            time.sleep(0.05)
        values = status_values(client.diagnostics[-1][1])
        assert values['workspace'].startswith('certified (sign -1'), values
        assert values['reference'] == 'commanded'


def _joint_state(data, pose, sec, order=range(6), extra=True):
    msg = JointState()
    msg.header.stamp.sec = sec
    msg.header.frame_id = 'base'
    lengths = leg_lengths(data, *pose)
    msg.name = [f'leg_{i + 1}' for i in order]
    msg.position = [float(lengths[i]) for i in order]
    if extra:                   # another joint in the message is ignored
        msg.name.append('gripper')
        msg.position.append(0.5)
    return msg


@pytest.mark.xdist_group('test_node_outputs_measured')
class TestMeasured:
    """A node without limits: the measured pose."""

    def test_measured_pose_from_leg_lengths(self, free):
        data, proc, client, listen, lengths_pub = free
        listen.clear()
        pose = twist(7.0, position=(0.004, -0.003, 0.31))
        lengths_pub.publish(_joint_state(data, pose, 50, order=[3, 0, 5, 1, 4, 2]))
        got = listen.wait('/fpm_guard/pose_measured',
                          where=lambda m: m.header.stamp.sec == 50)[0]
        p, o = got.pose.position, got.pose.orientation
        assert np.allclose([p.x, p.y, p.z], pose[0], atol=1e-9)
        q = np.array([o.x, o.y, o.z, o.w])
        assert abs(abs(q @ np.array(pose[1])) - 1.0) < 1e-12
        assert got.header.frame_id == 'base'
        margin = listen.wait('/fpm_guard/margin_measured')[-1].data
        assert margin > 0.25
        # lengths in order without names; then a bad count: FK failures
        msg = _joint_state(data, pose, 51, extra=False)
        msg.name = []
        lengths_pub.publish(msg)
        listen.wait('/fpm_guard/pose_measured',
                    where=lambda m: m.header.stamp.sec == 51)
        bad = JointState(position=[0.3] * 5)
        lengths_pub.publish(bad)
        _, diags = client.wait_diagnostics(
            lambda d: int(d['fk_failures']) >= 1)
        assert 'measured_margin' in diags
        assert _exchange(client, HOME, 52)['verdict'] == 'pass'   # still serving

    def test_reference_measured(self, free):
        data, proc, client, listen, lengths_pub = free
        _reset(client)
        assert client.set_parameters(reference='measured',
                                     measured_timeout=60.0) == [(True, '')] * 2
        try:
            # the last measurement failed (a bad count), or none since the
            # reset (whichever the node reads first): fail closed
            lengths_pub.publish(JointState(position=[0.3] * 4))
            values = _exchange(client, HOME, 60)
            assert values['verdict'] == 'reject_invalid', values
            assert 'no fresh measured pose' in values['reason']
            assert values['codes'] == 'invalid:no_measured'
            assert not [m for _, m in client.safe]
            # under the commanded reference, 110 deg is accepted (the first
            # command after a reset has no step to check)
            assert client.set_parameters(reference='commanded') == [(True, '')]
            assert _exchange(client, twist(110.0), 61)['verdict'] == 'pass'
            # the platform is measured at 60 deg, on the other side of the
            # Fichter locus (90 deg).  From a measurement at 7 deg that
            # is too far to be trusted (another assembly mode?): refused, then
            # solved from home after a reset
            lengths_pub.publish(_joint_state(data, twist(7.0), 68))
            listen.wait('/fpm_guard/pose_measured',
                        where=lambda m: m.header.stamp.sec == 68)
            listen.clear()
            lengths_pub.publish(_joint_state(data, twist(60.0), 67))
            # 7 deg again is solved: once it is back, so would 60 deg be
            # (one writer, one reader, in order; best effort: sent again
            # until it is back)
            for sec in range(70, 80):
                lengths_pub.publish(_joint_state(data, twist(7.0), sec))
                try:
                    listen.wait('/fpm_guard/pose_measured', timeout=1.0,
                                where=lambda m: m.header.stamp.sec >= 70)
                    break
                except AssertionError:
                    continue
            got = [m.header.stamp.sec for m in listen.got[
                '/fpm_guard/pose_measured']]
            assert got and 67 not in got and min(got) >= 70, got
            _reset(client)
            lengths_pub.publish(_joint_state(data, twist(60.0), 62))
            listen.wait('/fpm_guard/pose_measured',
                        where=lambda m: m.header.stamp.sec == 62)
            # the reset forgot the last forwarded pose too: 110 deg again
            assert _exchange(client, twist(110.0), 69)['verdict'] == 'pass'
            assert client.set_parameters(reference='measured') == [(True, '')]
            values = _exchange(client, twist(120.0), 63)
            assert values['verdict'] == 'reject_crossing', values
            assert not [m for _, m in client.safe]
            # hold would send the last forwarded pose (110 deg) again: the
            # step to it from the measured pose crosses too, so nothing
            assert client.set_parameters(on_reject='hold') == [(True, '')]
            values = _exchange(client, twist(120.0), 66, clear=False)
            assert values['verdict'] == 'reject_crossing', values
            assert 'not held' in values['reason']
            assert client.set_parameters(on_reject='drop') == [(True, '')]
            # from the last command (110 deg) the same step is clear; once
            # its pose_safe is here, those of 63 and 66 would be (one writer)
            assert client.set_parameters(reference='commanded') == [(True, '')]
            assert _exchange(client, twist(120.0), 64,
                             clear=False)['verdict'] == 'pass'
            wait_safe = time.monotonic() + 10.0
            while not any(_stamped(m, 64, 0) for _, m in client.safe):
                assert time.monotonic() < wait_safe, 'no pose_safe for 64'
                time.sleep(0.005)
            assert [m.header.stamp.sec for _, m in client.safe] == [64]
            # a stale measurement: a short timeout
            assert client.set_parameters(reference='measured',
                                         measured_timeout=0.2) == [(True, '')] * 2
            time.sleep(0.4)
            values = _exchange(client, twist(60.0), 65)
            assert values['verdict'] == 'reject_invalid', values
            assert 'none in the last 0.2 s' in values['reason']
        finally:
            client.set_parameters(reference='commanded',
                                  measured_timeout=0.5, on_reject='drop')
        assert client.set_parameters(reference='nowhere') == [
            (False, 'reference must be one of commanded, measured, got '
                    "'nowhere'")]
