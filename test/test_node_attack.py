"""Adversarial tests of the live node's safety paths (issues 9 and 12).

The real node process, over rclpy and Fast DDS, is driven with hostile
streams: ``on_reject: clamp`` toward the limits and toward the locus,
clamps after ``~/reset``, ``flag_only``, ``reference`` and ``on_reject``
switched mid-stream, commands in big-endian and XCDR2 encodings, invalid
commands, and hostile ``leg_lengths_measured`` JointStates.  What comes
out is judged here, with numpy written from MATH.md and docs/limits.md,
never with the package: the rotation of each quaternion, the leg lengths,
the joint angles, the position box, the rotation from home, and ``det J``
of the 6x6 matrix of the legs' Plucker lines (unit direction, moment
about the base origin over L), sampled densely along each step.

The rules checked on every command:

* exactly one ``~/status`` per command, and at most one ``pose_safe``;
* nothing on ``pose_safe`` is non-finite, and every ``pose_safe`` message
  deserializes with rclpy (whatever the command's encoding);
* in ``filter`` mode every pose that moves the platform (not a hold) is
  within every limit, and the straight step (position and Rodrigues
  parameters) to it from the reference -- the previous forwarded pose
  (``reference: commanded``) or the measured pose (``measured``) -- keeps
  the sign of ``det J`` and stays within the limits at every sample;
* a clamped pose lies on that step, at its ``executable_fraction``, with
  the command's header; a hold repeats the previous forwarded pose.

The bugs these attacks found (a hold across the locus from the measured
pose, a measurement solved to another assembly mode, partial and repeated
leg names) are fixed; their tests stay as regression tests.
"""

import math
from pathlib import Path
import struct
import threading
import time

from forkserver import start_node
from fpm_guard.ros.client import pose_msg
from fpm_guard.ros.client import status_values
from fpm_guard.ros.client import stop_node
from fpm_guard.ros.wire import write_pose_stamped
from geometry_msgs.msg import PoseStamped
from helpers import quaternion_product
from helpers import twist
import numpy as np
import pytest
from rclpy.qos import HistoryPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
from rosclient import SyncClient
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
import yaml

DEMO = Path(__file__).resolve().parents[1] / 'config' / 'geometry' / \
    'demo_hexapod.yaml'
HOME = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
#: Tight limits: no locus inside (the rotation limit is far from the
#: Fichter twist), strokes, cones, box, rotation and step limits near home
#: (legs 0.3429 m, joint angles 28.95 deg at home).
TIGHT = {'leg_length': [0.30, 0.37],
         'base_joint_angle': 36.0,
         'platform_joint_angle': 36.0,
         'position': {'min': [-0.04, -0.04, 0.27],
                      'max': [0.04, 0.04, 0.33]},
         'rotation': 20.0,
         'step': {'translation': 0.03, 'rotation': 8.0}}
#: Wide limits: the Fichter locus (a twist of 90 deg about z) lies inside.
WIDE = {'leg_length': [0.26, 0.52],
        'base_joint_angle': 60.0,
        'platform_joint_angle': 60.0,
        'position': {'min': [-0.06, -0.06, 0.22],
                     'max': [0.06, 0.06, 0.40]},
        'rotation': 140.0}
#: Slack of the judge on the limits (metres, and cosines / degrees): the
#: guard proves them, so anything beyond rounding is a violation.
TOL = 1e-12
#: Samples of each step for the sign of det J and the limits.
SAMPLES = 160
STAMP0 = 10_000
#: The farthest (m, deg) the platform moves between two measurements in
#: :meth:`Session.move`: within the node's jump bounds (0.05 m, 10 deg).
MOVE_STEP = (0.04, 8.0)
ENCODINGS = ('rclpy', b'\x00\x00', b'\x00\x01', b'\x00\x06', b'\x00\x07')


# -- the judge: numpy from MATH.md, not the package -------------------------
def quaternion_matrix(q):
    """Rotation matrix of (x, y, z, w), normalized here; shape (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.abs(q).max(axis=-1, keepdims=True)      # 1e308 components
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w),
                  2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z),
                  2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w),
                  1 - 2 * (x * x + y * y)], -1)], -2)


def rodrigues_matrix(x):
    """Rotation of Rodrigues parameters (MATH.md Eq. 20); shape (..., 3, 3)."""
    x = np.asarray(x, dtype=float)
    xx = np.einsum('...i,...i->...', x, x)[..., None, None]
    zero = np.zeros(x.shape[:-1])
    cross = np.stack([np.stack([zero, -x[..., 2], x[..., 1]], -1),
                      np.stack([x[..., 2], zero, -x[..., 0]], -1),
                      np.stack([-x[..., 1], x[..., 0], zero], -1)], -2)
    outer = x[..., :, None] * x[..., None, :]
    return (2.0 * (outer + cross) + (1.0 - xx) * np.eye(3)) / (1.0 + xx)


def rodrigues(q):
    """Return the Rodrigues parameters of q (home = identity): q_xyz / q_w."""
    q = np.asarray(q, dtype=float)
    return q[:3] / q[3]


class Judge:
    """Limits and det J of one geometry file (its YAML, read here)."""

    def __init__(self, data):
        assert data['units'] == 'm'
        assert data['home']['orientation'] == [0.0, 0.0, 0.0, 1.0]
        self.base = np.array(data['base_points'], dtype=float)
        self.plat = np.array(data['platform_points'], dtype=float)
        self.length = float(data['characteristic_length'])
        lim = data.get('limits', {})
        self.stroke = lim.get('leg_length')
        self.cos_base = self.cos_plat = None
        if 'base_joint_angle' in lim:
            self.cos_base = math.cos(math.radians(lim['base_joint_angle']))
        if 'platform_joint_angle' in lim:
            self.cos_plat = math.cos(math.radians(
                lim['platform_joint_angle']))
        box = lim.get('position')
        self.box = None if box is None else (np.array(box['min']),
                                             np.array(box['max']))
        self.rotation = lim.get('rotation')
        self.step = lim.get('step')

    def figures(self, t, rot):
        """Legs, joint cosines, det J of poses ``t`` (n, 3), ``rot`` (n, 3, 3).

        Returns ``(lengths (n, 6), cos_base (n, 6), cos_plat (n, 6),
        det (n,))``; ``det`` is that of the rows ``(u_i / d_i, (P_i x u_i)
        / (d_i L))``, the legs' normalized Plucker lines.
        """
        t = np.asarray(t, dtype=float)
        p = t[:, None, :] + np.einsum('nij,kj->nki', rot, self.plat)
        u = p - self.base
        d = np.linalg.norm(u, axis=-1)
        unit = u / d[..., None]
        moment = np.cross(p, u) / (d[..., None] * self.length)
        det = np.linalg.det(np.concatenate([unit, moment], axis=-1))
        cos_base = unit[..., 2]                        # base axis +z
        n_p = -rot[:, :, 2]                            # R (0, 0, -1)
        cos_plat = np.einsum('nki,ni->nk', -unit, n_p)
        return d, cos_base, cos_plat, det

    def violations(self, t, rot, angle_deg):
        """Names of the limits violated at each pose (list of lists)."""
        d, cb, cp, _ = self.figures(t, rot)
        t = np.asarray(t, dtype=float)
        out = [[] for _ in range(len(t))]

        def mark(mask, name):
            for k in np.nonzero(mask)[0]:
                out[k].append(name)
        if self.stroke is not None:
            mark(np.any(d > self.stroke[1] + TOL, axis=1), 'leg_length_max')
            mark(np.any(d < self.stroke[0] - TOL, axis=1), 'leg_length_min')
        if self.cos_base is not None:
            mark(np.any(cb < self.cos_base - TOL, axis=1), 'base_joint_angle')
        if self.cos_plat is not None:
            mark(np.any(cp < self.cos_plat - TOL, axis=1),
                 'platform_joint_angle')
        if self.box is not None:
            mark(np.any(t > self.box[1] + TOL, axis=1), 'position_max')
            mark(np.any(t < self.box[0] - TOL, axis=1), 'position_min')
        if self.rotation is not None:
            mark(np.asarray(angle_deg) > self.rotation + 1e-9, 'rotation')
        return out

    def pose(self, t, q):
        """Violations and det J at one pose ``(t, q)``."""
        q = np.asarray(q, dtype=float)
        angle = math.degrees(2 * math.atan2(np.linalg.norm(q[:3]),
                                            abs(q[3])))
        rot = quaternion_matrix(q)[None]
        viol = self.violations(np.asarray(t, dtype=float)[None], rot,
                               [angle])[0]
        return viol, self.figures(np.asarray(t, dtype=float)[None], rot)[3][0]

    def segment(self, t0, x0, t1, x1, samples=SAMPLES):
        """Judge the straight step in (t, x); returns a list of problems."""
        s = np.linspace(0.0, 1.0, samples)[:, None]
        t = np.asarray(t0) + s * (np.asarray(t1) - np.asarray(t0))
        x = np.asarray(x0) + s * (np.asarray(x1) - np.asarray(x0))
        rot = rodrigues_matrix(x)
        det = self.figures(t, rot)[3]
        problems = []
        if not (np.all(det > 0) or np.all(det < 0)):
            k = int(np.argmax(np.sign(det) != np.sign(det[0])))
            problems.append(f'det J changes sign near s = {s[k, 0]:.4g} '
                            f'(det J_n {det[0]:.3g} -> {det[-1]:.3g})')
        angle = np.degrees(2 * np.arctan(np.linalg.norm(x, axis=1)))
        for k, v in enumerate(self.violations(t, rot, angle)):
            if v:
                problems.append(f'limits {v} at s = {s[k, 0]:.4g}')
                break
        return problems


def geometry(limits):
    data = yaml.safe_load(DEMO.read_text())
    data.pop('limits', None)
    if limits is not None:
        data['limits'] = limits
    return data


def encode(values, sec, nanosec, frame_id, encoding):
    """Serialize a command: rclpy's serializer, or wire's with an id."""
    if encoding == 'rclpy':
        msg = pose_msg(values[:3], values[3:], frame_id)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return serialize_message(msg)
    return write_pose_stamped(sec, nanosec, frame_id, values, encoding)


def decoded(msg):
    p, o = msg.pose.position, msg.pose.orientation
    return (p.x, p.y, p.z, o.x, o.y, o.z, o.w)


# -- the node ------------------------------------------------------------
class Session:
    """One real node and what it sent, with the settings it ran under."""

    def __init__(self, tmp_path, data, params):
        path = tmp_path / 'geometry.yaml'
        path.write_text(yaml.safe_dump(data))
        args = ['-p', f'geometry_file:={path}', '-p', 'qos_depth:=1000',
                '-p', 'certify_time_budget:=0.0']
        for name, value in params.items():
            args += ['-p', f'{name}:={value}']
        self.settings = {'mode': 'filter', 'on_reject': 'drop',
                         'reference': 'commanded'}
        self.settings.update({k: v for k, v in params.items()
                              if k in self.settings})
        self.judge = Judge(data)
        self.proc = start_node(args)
        self.client = SyncClient()
        node = self.client.node
        self.lock = threading.Lock()
        self.raw = []               # pose_safe, serialized, in arrival order
        self.measured = []          # ~/pose_measured
        self.legs = []              # ~/leg_lengths
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.subs = [
            node.create_subscription(PoseStamped, 'pose_safe',
                                     self._keep(self.raw), qos, raw=True),
            node.create_subscription(PoseStamped, '/fpm_guard/pose_measured',
                                     self._keep(self.measured), qos),
            node.create_subscription(JointState, '/fpm_guard/leg_lengths',
                                     self._keep(self.legs), qos)]
        self.lengths_pub = node.create_publisher(
            JointState, 'leg_lengths_measured', qos_profile_sensor_data)
        self.reset_client = node.create_client(Trigger, '/fpm_guard/reset')
        self.k = 0
        self.sentinels = set()
        self.client.wait_ready(proc=self.proc)
        self._ready()
        self.checked = 0            # records judged by earlier checks
        self.raw_checked = 0        # pose_safe messages judged by them
        #: One record per command, in the order sent.
        self.records = []
        #: ~/reset calls so far: the commands between two share a chain of
        #: forwarded poses.
        self.epoch = 0
        #: ``(t, q)`` of the platform's pose, as last measured (the truth
        #: the JointState was computed from), or None.
        self.truth = None
        #: The node's ~/pose_measured of it (values), or None.
        self.solved = None
        #: ``(t, q)`` of the last pose the node solved: where its forward
        #: kinematics starts.
        self.anchor = None
        #: Problems seen on the way (a measured pose not the truth).
        self.problems = []
        self.reset()

    def _keep(self, store):
        def callback(msg):
            with self.lock:
                store.append(msg)
        return callback

    def _ready(self, timeout=30.0, period=0.25):
        """Probe until this session's own readers have answers.

        :meth:`SyncClient.wait_ready` proves the client's legs; these
        readers and the JointState writer are proved the same way, with no
        settle time: the home pose is commanded and measured every
        ``period`` (stamps kept as sentinels, not commands) until one
        probe's ``pose_safe``, ``~/leg_lengths`` and ``~/pose_measured``
        have all come back.  :meth:`reset` makes the node forget them.
        """
        deadline = time.monotonic() + timeout
        while True:
            self.k += 1
            sec = STAMP0 + self.k
            self.sentinels.add((sec, 0))
            self.client.pub.publish(encode(HOME[0] + HOME[1], sec, 0, 'base',
                                           'rclpy'))
            self.lengths_pub.publish(self.joint_state(sec, pose=HOME))
            until = min(deadline, time.monotonic() + period)
            while time.monotonic() < until:
                with self.lock:
                    done = any(
                        deserialize_message(b, PoseStamped).header.stamp.sec
                        == sec for b in self.raw[-3:]) and all(
                        any(m.header.stamp.sec == sec for m in store[-3:])
                        for store in (self.legs, self.measured))
                if done:
                    return
                time.sleep(0.005)
            assert time.monotonic() < deadline, 'the node did not answer'
            assert self.proc.poll() is None, 'the node exited'

    def close(self):
        self.client.close()
        rc, _, err = stop_node(self.proc)
        assert rc == 0, err

    # -- services ----------------------------------------------------------
    def _wait(self, future, what):
        deadline = time.monotonic() + 10.0
        while not future.done():
            assert time.monotonic() < deadline, f'{what} did not answer'
            time.sleep(0.002)
        return future.result()

    def reset(self):
        res = self._wait(self.reset_client.call_async(Trigger.Request()),
                         '~/reset')
        assert res.success
        self.epoch += 1
        self.anchor = None          # the node forgets its measured pose

    def configure(self, **values):
        """Set parameters (all must succeed) and remember them."""
        got = self.client.set_parameters(**values)
        assert got == [(True, '')] * len(values), (values, got)
        self.settings.update({k: v for k, v in values.items()
                              if k in self.settings})

    # -- the measured pose ---------------------------------------------------
    def lengths(self, t, q):
        rot = quaternion_matrix(np.asarray(q, dtype=float))[None]
        return self.judge.figures(np.asarray(t, dtype=float)[None], rot)[0][0]

    def joint_state(self, sec, names=None, positions=None, pose=None,
                    nanosec=0):
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        msg.header.frame_id = 'base'
        if pose is not None:
            positions = [float(v) for v in self.lengths(*pose)]
            if names is None:
                names = [f'leg_{i}' for i in range(1, 7)]
        msg.name = list(names or [])
        msg.position = [float(v) for v in positions]
        return msg

    def echoed(self, sec, nanosec=0, timeout=3.0):
        """Return the ~/pose_measured of a stamp, or None after timeout."""
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                got = [m for m in self.measured if m.header.stamp.sec == sec
                       and m.header.stamp.nanosec == nanosec]
            if got or time.monotonic() > deadline:
                return got[0] if got else None
            time.sleep(0.002)

    def measure(self, pose, tries=2):
        """Publish the leg lengths of ``pose``; True once echoed.

        The echo (``~/pose_measured``) must be ``pose`` itself: leg lengths
        that another pose has too (another assembly mode) make a problem.
        """
        self.truth = pose           # the platform is there, whatever comes
        self.solved = None
        for _ in range(tries):
            self.k += 1
            sec = STAMP0 + self.k
            self.lengths_pub.publish(self.joint_state(sec, pose=pose))
            got = self.echoed(sec, timeout=2.0)
            if got is not None:
                self.solved = decoded(got)
                self.anchor = (self.solved[:3], self.solved[3:])
                u = np.array(pose[1]) * np.sign(pose[1][3])
                q = np.array(self.solved[3:]) * np.sign(self.solved[6])
                if not (np.allclose(self.solved[:3], pose[0], atol=1e-7)
                        and np.allclose(q, u, atol=1e-7)):
                    self.problems.append(
                        f'the leg lengths of {pose} were solved to '
                        f'another pose, {self.solved}, with the same '
                        f'lengths ({self.lengths(*pose)})')
                return True
        return False

    def move(self, pose):
        """Move the platform to ``pose``, measured on the way; True once echoed.

        The node refuses a measured pose farther than its jump bounds
        (``measured_max_translation`` and ``measured_max_rotation``, 0.05 m
        and 10 deg) from the last one: a platform does not jump.  So from
        the last solved pose (:attr:`anchor`) the platform goes along the
        straight step in ``(t, x)`` to ``pose``, measured every
        :data:`MOVE_STEP` at most, each measurement echoed before the next
        (an echo is the node's answer; a refusal would only show as an echo
        that does not come).  Without a solved pose (after ~/reset) it is
        measured at ``pose`` alone, solved from home.
        """
        if self.anchor is None:
            return self.measure(pose)
        t0, q0 = (np.array(a, dtype=float) for a in self.anchor)
        t1, q1 = (np.array(a, dtype=float) for a in pose)
        x0, x1 = rodrigues(q0), rodrigues(q1)
        for n in 2 ** np.arange(12):
            s = np.arange(1, n + 1)[:, None] / n
            t = t0 + s * (t1 - t0)
            x = x0 + s * (x1 - x0)
            q = np.concatenate([x, np.ones((n, 1))], axis=1)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            prev = np.vstack([q0 / np.linalg.norm(q0), q[:-1]])
            turn = np.degrees(2 * np.arccos(np.minimum(
                1.0, np.abs(np.sum(prev * q, axis=1)))))
            moved = np.linalg.norm(np.diff(np.vstack([t0, t]), axis=0),
                                   axis=1)
            if turn.max() <= MOVE_STEP[1] and moved.max() <= MOVE_STEP[0]:
                break
        for k in range(n - 1):
            if not self.measure((tuple(map(float, t[k])),
                                 tuple(map(float, q[k])))):
                return False
        return self.measure(pose)

    # -- commands ----------------------------------------------------------
    def send(self, commands):
        """Publish commands ``(values, encoding, frame_id)``; wait for answers.

        Waits for every command's ``~/status`` (at most 20 s: a missing one
        is :meth:`check`'s finding); ``pose_safe`` is collected up to
        :meth:`finish`'s sentinel.
        """
        batch = []
        for values, encoding, frame_id in commands:
            self.k += 1
            sec, nanosec = STAMP0 + self.k, 7
            data = encode(values, sec, nanosec, frame_id, encoding)
            batch.append({'stamp': (sec, nanosec), 'values': values,
                          'encoding': encoding, 'frame_id': frame_id,
                          'data': data, 'epoch': self.epoch,
                          'truth': self.truth, 'solved': self.solved,
                          **self.settings})
        for r in batch:
            self.client.pub.publish(r['data'])
        stamps = {r['stamp'] for r in batch}
        deadline = time.monotonic() + 20.0
        seen = 0
        while stamps and time.monotonic() < deadline:
            with self.client.lock:
                new = self.client.status[seen:]
            seen += len(new)
            stamps -= {(m.header.stamp.sec, m.header.stamp.nanosec)
                       for _, m in new}
            time.sleep(0.002)
        self.records += batch
        return batch

    def finish(self):
        """Send a sentinel accepted by any state; return when it is out.

        ~/reset, then the home pose under filter / commanded: one writer
        per topic, in order, so every earlier pose_safe and leg_lengths
        message has arrived once the sentinel's has.
        """
        self.configure(mode='filter', reference='commanded')
        self.reset()
        self.k += 1
        sec = STAMP0 + self.k
        self.sentinels.add((sec, 0))
        self.client.pub.publish(encode(HOME[0] + HOME[1], sec, 0, 'base',
                                       'rclpy'))
        deadline = time.monotonic() + 20.0
        while True:
            with self.lock:
                safe = any(deserialize_message(b, PoseStamped).header.stamp.sec
                           == sec for b in self.raw[-5:])
                legs = any(j.header.stamp.sec == sec for j in self.legs[-5:])
            if safe and legs:
                return
            assert time.monotonic() < deadline, 'the sentinel did not come'
            time.sleep(0.005)

    def verdict(self, record):
        """Return the ``{key: value}`` ~/status of a sent command."""
        with self.client.lock:
            got = [m for _, m in self.client.status
                   if (m.header.stamp.sec, m.header.stamp.nanosec)
                   == record['stamp']]
        assert len(got) == 1, got
        return status_values(got[0])

    # -- the judgment ------------------------------------------------------
    def check(self, holds_from_measured=True):
        """Judge every command of the stream; returns the problems found.

        ``holds_from_measured``: judge a hold under ``reference: measured``
        from the measured pose too (test_hold_from_measured_pose is the
        targeted test of that rule).
        """
        self.finish()
        problems, self.problems = self.problems, []
        with self.client.lock:
            statuses = {}
            for _, m in self.client.status:
                key = (m.header.stamp.sec, m.header.stamp.nanosec)
                statuses.setdefault(key, []).append(m)
        with self.lock:
            raw, self.raw_checked = self.raw[self.raw_checked:], len(self.raw)
            legs = list(self.legs)
        safe = {}
        order = []
        for b in raw:
            try:
                m = deserialize_message(b, PoseStamped)
            except Exception as e:  # noqa: BLE001 - that is the finding
                problems.append(f'pose_safe not decodable by rclpy: {e}')
                continue
            key = (m.header.stamp.sec, m.header.stamp.nanosec)
            safe.setdefault(key, []).append((b, m))
            order.append(key)
        lengths = {}
        for j in legs:
            lengths.setdefault((j.header.stamp.sec, j.header.stamp.nanosec),
                               []).append(list(j.position))
        judge = self.judge
        records, self.checked = self.records[self.checked:], len(self.records)
        previous = {}           # epoch -> values of the last forwarded pose
        sent = []
        counts = {}
        for r in records:
            key = r['stamp']
            where = f'command {key} {r["values"]} ({r["mode"]}, ' \
                    f'{r["on_reject"]}, {r["reference"]})'
            got = statuses.get(key, [])
            if len(got) != 1:
                problems.append(f'{where}: {len(got)} verdicts')
                continue
            values = status_values(got[0])
            verdict = values['verdict']
            counts[verdict] = counts.get(verdict, 0) + 1
            codes = values.get('codes', '').split(',')
            for c in {c.split(':')[0] for c in codes if c}:
                counts[f'{verdict}/{c}'] = counts.get(f'{verdict}/{c}', 0) + 1
            out = safe.get(key, [])
            prev = previous.get(r['epoch'])
            # the documented forwarding rules (docs/limits.md, safety.md)
            if verdict in ('pass', 'flag', 'escape', 'clamp'):
                expected = 1
            elif r['mode'] == 'flag_only' and verdict != 'reject_invalid':
                expected = 1
            elif {'invalid:no_measured', 'invalid:undecodable',
                  'invalid:internal'} & set(codes):
                expected = 0
            elif r['on_reject'] in ('hold', 'clamp') and prev is not None:
                # a hold; under reference: measured it may be refused as
                # a step from the measured pose
                expected = None if r['reference'] == 'measured' else 1
            else:
                expected = 0
            if expected is not None and len(out) != expected or len(out) > 1:
                problems.append(f'{where}: {verdict} {codes}, {len(out)} '
                                f'on pose_safe, expected {expected}')
                continue
            if not out:
                continue
            data, msg = out[0]
            v = decoded(msg)
            sent.append(key)
            if not all(map(math.isfinite, v)):
                problems.append(f'{where}: non-finite pose_safe {v}')
                continue
            held = verdict.startswith('reject') and (
                r['mode'] == 'filter' or verdict == 'reject_invalid')
            clamped = verdict == 'clamp'
            # ~/leg_lengths of the pose that went out, the command's stamp
            legs_out = lengths.get(key, [])
            mine = self.lengths(v[:3], v[3:])
            if len(legs_out) != 1 or not np.allclose(legs_out[0], mine,
                                                     rtol=0, atol=1e-9):
                problems.append(f'{where}: ~/leg_lengths {legs_out} for '
                                f'the pose {v} (legs {mine})')
            if held:
                if prev is None or not np.array_equal(v, prev):
                    problems.append(f'{where}: a hold sent {v}, the last '
                                    f'forwarded pose was {prev}')
            elif clamped:
                if (msg.header.frame_id != r['frame_id']
                        or data[:2] != (r['data'][:2]
                                        if r['encoding'] != 'rclpy'
                                        else b'\x00\x01')):
                    problems.append(f'{where}: clamp header {msg.header} '
                                    f'encapsulation {data[:2]!r}')
            elif data != r['data']:
                problems.append(f'{where}: {verdict} but the bytes out are '
                                'not the command')
            previous[r['epoch']] = v
            if r['mode'] != 'filter':
                continue
            if r['reference'] == 'measured':
                if r['truth'] is None:
                    problems.append(f'{where}: sent with no measurement')
                    continue
                start = r['truth'][0] + r['truth'][1]
            else:
                start = prev
            if held and not (r['reference'] == 'measured'
                             and holds_from_measured):
                continue
            t1, q1 = np.array(v[:3]), np.array(v[3:])
            viol, _ = judge.pose(t1, q1)
            if viol:
                problems.append(f'{where}: {verdict} sent {v}, which '
                                f'violates {viol}')
            if start is None:
                continue
            t0, q0 = np.array(start[:3]), np.array(start[3:])
            for p in judge.segment(t0, rodrigues(q0), t1, rodrigues(q1)):
                problems.append(f'{where}: {verdict} sent {v}: on the step '
                                f'from {tuple(start)}, {p}')
            if judge.step is not None and r['reference'] == 'commanded':
                dt = float(np.linalg.norm(t1 - t0))
                u0, u1 = (q / np.abs(q).max() for q in (q0, q1))
                c = abs(float(u0 @ u1)) / (np.linalg.norm(u0)
                                           * np.linalg.norm(u1))
                da = math.degrees(2 * math.acos(min(1.0, c)))
                if dt > judge.step['translation'] + TOL or \
                        da > judge.step['rotation'] + 1e-6:
                    problems.append(f'{where}: step {dt:.6g} m, {da:.6g} '
                                    'deg past the step limits')
            if clamped:
                if r['reference'] == 'measured':    # the node's start
                    if r['solved'] is None:
                        continue
                    t0 = np.array(r['solved'][:3])
                    q0 = np.array(r['solved'][3:])
                s = float(values['executable_fraction'])
                t_c = np.array(r['values'][:3])
                x_c = rodrigues(r['values'][3:])
                x0 = rodrigues(q0)
                if not 0.0 < s < 1.0 or not (
                        np.allclose(t1, t0 + s * (t_c - t0), rtol=0,
                                    atol=1e-8 * (1 + np.abs(t_c - t0).max()))
                        and np.allclose(rodrigues(q1), x0 + s * (x_c - x0),
                                        rtol=0, atol=1e-7 * (
                                            1 + np.abs(x_c - x0).max()))):
                    problems.append(f'{where}: clamped pose {v} is not at '
                                    f's = {s} of the step from {start}')
        sent = set(sent) | self.sentinels
        extra = [k for k in order if k not in sent and k[0] >= 0]
        if extra:
            problems.append(f'pose_safe for no command: {extra[:5]}')
        return problems, counts


@pytest.fixture(scope='class')
def tight(ros, tmp_path_factory):
    """Start a node with TIGHT limits, on_reject: clamp."""
    s = Session(tmp_path_factory.mktemp('tight'), geometry(TIGHT),
                {'on_reject': 'clamp'})
    yield s
    s.close()


@pytest.fixture(scope='class')
def wide(ros, tmp_path_factory):
    """Start a node with WIDE limits (the locus inside), on_reject: clamp."""
    s = Session(tmp_path_factory.mktemp('wide'), geometry(WIDE),
                {'on_reject': 'clamp', 'measured_timeout': 60.0})
    yield s
    s.close()


# -- command generators ------------------------------------------------------
INVALID = [
    (math.nan, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0),
    (0.0, 0.0, math.inf, 0.0, 0.0, 0.0, 1.0),
    (0.0, 0.0, 0.3, 0.0, 0.0, math.nan, 1.0),
    (0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0),
    (0.0, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0),          # a half turn
    (1e308, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0),
    (0.0, 0.0, 0.3, 1e308, 1e308, 0.0, 1e308),    # valid: 120 deg
    (0.0, 0.0, 0.3, 0.0, 0.0, -math.inf, math.inf),
]


def _hostile(rng, values):
    """Sometimes scale or negate the quaternion (the same rotation)."""
    r = rng.random()
    if r < 0.1:
        scale = 10.0 ** rng.uniform(-3, 3)
        return values[:3] + tuple(scale * c for c in values[3:])
    if r < 0.2:
        return values[:3] + tuple(-c for c in values[3:])
    return values


def _command(rng, values):
    encoding = ENCODINGS[rng.integers(len(ENCODINGS))]
    frame = 'base' if rng.random() < 0.9 else 'tool_\u00e9'
    return _hostile(rng, tuple(map(float, values))), encoding, frame


def tight_commands(rng, n):
    """Return walks, far jumps past the limits, pushes into them, invalids."""
    out = []
    last = HOME[0] + HOME[1]
    far = None
    while len(out) < n:
        r = rng.random()
        if r < 0.35:                    # a small step from the last command
            t = np.array(last[:3]) + rng.normal(scale=0.006, size=3)
            axis = rng.normal(size=3)
            a = math.radians(rng.uniform(0, 3))
            dq = np.concatenate([axis / np.linalg.norm(axis)
                                 * math.sin(a / 2), [math.cos(a / 2)]])
            q = quaternion_product(dq, np.array(last[3:])
                                   / np.linalg.norm(last[3:]))
            values = tuple(t) + tuple(q)
        elif r < 0.6:                   # far, often past some limit
            t = np.array(HOME[0]) + rng.uniform(-0.06, 0.06, size=3)
            axis = rng.normal(size=3)
            a = math.radians(rng.uniform(0, 28))
            q = np.concatenate([axis / np.linalg.norm(axis)
                                * math.sin(a / 2), [math.cos(a / 2)]])
            values = far = tuple(t) + tuple(q)
        elif r < 0.85 and far is not None:  # push on into the same limit
            values = far
        elif r < 0.93:
            values = INVALID[rng.integers(len(INVALID))]
            out.append(_command(rng, values))
            continue
        else:
            values = HOME[0] + HOME[1]
        last = tuple(map(float, values))
        out.append(_command(rng, values))
    return out


def wide_commands(rng, n, around):
    """Return twists about z on both sides of the Fichter locus (90 deg)."""
    out = []
    while len(out) < n:
        r = rng.random()
        if r < 0.1:
            out.append(_command(rng, INVALID[rng.integers(len(INVALID))]))
            continue
        if r < 0.5:
            deg = around + rng.normal(scale=25.0)
        elif r < 0.8:
            deg = rng.choice([-1.0, 1.0]) * rng.uniform(40.0, 150.0)
        else:
            deg = rng.uniform(-60.0, 60.0)
        t = (rng.normal(scale=0.02), rng.normal(scale=0.02),
             0.3 + rng.normal(scale=0.03))
        tilt = tuple(rng.normal(scale=0.05, size=2))
        p, q = twist(deg, position=t, tilt=tilt)
        out.append(_command(rng, p + q))
    return out


def _report(problems, counts):
    assert not problems, f'{len(problems)} problems ({counts}):\n' + \
        '\n'.join(problems[:25])


@pytest.mark.xdist_group('test_node_attack_tight')
class TestTight:
    """Limits without the locus: clamps into every limit."""

    def test_stream(self, tight):
        """Over 1000 hostile commands, every settings switch on the way."""
        rng = np.random.default_rng(9)
        settings = [{'on_reject': 'clamp'}, {'on_reject': 'hold'},
                    {'on_reject': 'clamp', 'mode': 'flag_only'},
                    {'mode': 'filter'}, {'on_reject': 'drop'},
                    {'on_reject': 'clamp'}]
        for k in range(18):
            if k % 3 == 0:
                tight.configure(**settings[(k // 3) % len(settings)])
            if rng.random() < 0.15:
                tight.reset()
            tight.send(tight_commands(rng, 24))
        problems, counts = tight.check()
        _report(problems, counts)
        # the stream did what it was meant to
        assert counts.get('clamp', 0) > 30, counts
        assert counts.get('reject_limits', 0) > 30, counts
        assert counts.get('pass', 0) > 20, counts
        for code in ('leg_length_max', 'base_joint_angle', 'position_max',
                     'position_min', 'rotation', 'step_translation',
                     'step_rotation'):
            assert counts.get(f'clamp/{code}'), (code, counts)

    def test_clamp_into_a_stroke_converges(self, tight):
        """Pushing on into a stroke: clamps edge closer, never past it."""
        tight.configure(on_reject='clamp', mode='filter', reference='commanded')
        tight.reset()
        tight.send([(HOME[0] + HOME[1], 'rclpy', 'base')])
        # up and sideways: only the stroke is past (leg 3 at 0.385 m), and
        # the first clamps are the step limit's (0.03 m)
        push = (0.039, 0.0, 0.329, 0.0, 0.0, 0.0, 1.0)
        batch = tight.send([(push, ENCODINGS[k % 5], 'base')
                            for k in range(60)])
        problems, counts = tight.check()
        _report(problems, counts)
        out = {}
        with tight.lock:
            for b in tight.raw:
                m = deserialize_message(b, PoseStamped)
                out[(m.header.stamp.sec, m.header.stamp.nanosec)] = \
                    decoded(m)
        poses = [out[r['stamp']] for r in batch if r['stamp'] in out]
        assert len(poses) == 60
        legs = [tight.lengths(v[:3], v[3:]).max() for v in poses]
        assert max(legs) < 0.37
        assert max(legs) > 0.37 - 1e-6, legs[-5:]      # slid to the edge
        assert np.all(np.diff(legs) >= 0), legs
        assert counts.get('clamp/step_translation'), counts
        assert counts.get('clamp/leg_length_max'), counts
        assert counts['clamp'] > 5, counts

    def test_clamp_after_reset(self, tight):
        """After ~/reset nothing is clamped: the first command stands alone."""
        tight.configure(on_reject='clamp', mode='filter')
        tight.send([(HOME[0] + HOME[1], 'rclpy', 'base')])
        tight.reset()
        far = (0.0, 0.0, 0.345, 0.0, 0.0, 0.0, 1.0)
        batch = tight.send([(far, b'\x00\x00', 'base'),
                            (HOME[0] + HOME[1], b'\x00\x00', 'base'),
                            (far, b'\x00\x00', 'base')])
        problems, counts = tight.check()
        _report(problems, counts)
        assert [tight.verdict(r)['verdict'] for r in batch] == [
            'reject_limits', 'pass', 'clamp']

    def test_flag_only_does_not_clamp(self, tight):
        """flag_only forwards the command as sent, with its rejection."""
        tight.configure(on_reject='clamp', mode='flag_only')
        try:
            tight.reset()
            cmds = [(HOME[0] + HOME[1], b'\x00\x00', 'base'),
                    ((0.0, 0.0, 0.345, 0.0, 0.0, 0.0, 1.0), b'\x00\x00',
                     'base'),
                    (INVALID[0], b'\x00\x00', 'base')]
            batch = tight.send(cmds)
            tight.configure(mode='filter')
            problems, counts = tight.check()
            _report(problems, counts)
            with tight.lock:
                out = {deserialize_message(b, PoseStamped).header.stamp.sec: b
                       for b in tight.raw}
            assert out[batch[1]['stamp'][0]] == batch[1]['data']
            # the invalid command under clamp: the flagged pose held
            held = deserialize_message(out[batch[2]['stamp'][0]], PoseStamped)
            assert decoded(held) == batch[1]['values']
        finally:
            tight.configure(mode='filter')

    def test_planted_faults(self, tight):
        """The stream's check finds faults planted in what the node sent."""
        tight.configure(on_reject='drop', mode='filter', reference='commanded')
        tight.reset()
        past = (0.039, 0.0, 0.329, 0.0, 0.0, 0.0, 1.0)       # past the stroke
        batch = tight.send([(HOME[0] + HOME[1], 'rclpy', 'base'),
                            ((0.0, 0.0, 0.301, 0.0, 0.0, 0.0, 1.0), 'rclpy',
                             'base'),
                            (past, 'rclpy', 'base')])
        tight.finish()
        with tight.lock:
            keys = [deserialize_message(b, PoseStamped).header.stamp
                    for b in tight.raw]
            at = [k for k, s in enumerate(keys)
                  if (s.sec, s.nanosec) == batch[1]['stamp']][0]
            # the second command's pose replaced by one past the stroke, the
            # third (rejected, dropped) sent all the same, and twice
            r = batch[1]
            tight.raw[at] = encode(past, *r['stamp'], 'base', 'rclpy')
            tight.raw += [batch[2]['data']] * 2
        with tight.client.lock:         # and a second verdict for the first
            tight.client.status.append(
                [m for m in tight.client.status
                 if (m[1].header.stamp.sec, m[1].header.stamp.nanosec)
                 == batch[0]['stamp']][0])
        problems, _ = tight.check()
        text = '\n'.join(problems)
        assert f"command {batch[0]['stamp']}" in text and '2 verdicts' in text
        assert 'not the command' in text and "['leg_length_max']" in text
        assert f"command {batch[2]['stamp']}" in text
        assert '2 on pose_safe, expected 0' in text

    def test_big_endian_clamp_decodes(self, tight):
        """A big-endian command clamped: rclpy reads the clamped pose."""
        tight.configure(on_reject='clamp', mode='filter', reference='commanded')
        tight.reset()
        cmds = [(HOME[0] + HOME[1], b'\x00\x00', 'base')]
        for enc in (b'\x00\x00', b'\x00\x06', b'\x00\x07', b'\x00\x01'):
            cmds.append(((0.03, -0.02, 0.29) + twist(25.0)[1], enc, 'base'))
            cmds.append((HOME[0] + HOME[1], enc, 'base'))
        batch = tight.send(cmds)
        problems, counts = tight.check()
        _report(problems, counts)
        with tight.lock:
            out = {}
            for b in tight.raw:
                m = deserialize_message(b, PoseStamped)
                out[(m.header.stamp.sec, m.header.stamp.nanosec)] = (b, m)
        for r in batch[1::2]:
            b, m = out[r['stamp']]
            assert b[:2] == r['encoding']
            v = decoded(m)
            # the reader's values are the writer's: unpack by hand too
            order = '>' if b[1] in (0, 6) else '<'
            assert struct.unpack(order + '7d', b[-56:]) == v
            viol, _ = tight.judge.pose(v[:3], v[3:])
            assert not viol and m.header.frame_id == 'base'
            assert v != r['values']
        assert counts.get('clamp') == 4, counts


# -- the measured pose ---------------------------------------------------------
def _fresh_pose(judge, rng, near):
    """Return a pose near ``near`` (values), inside WIDE, |det J_n| > 0.05."""
    for _ in range(50):
        t = np.array(near[:3]) + rng.normal(scale=0.003, size=3)
        axis = rng.normal(size=3)
        a = math.radians(rng.uniform(0, 1.5))
        dq = np.concatenate([axis / np.linalg.norm(axis) * math.sin(a / 2),
                             [math.cos(a / 2)]])
        q = quaternion_product(dq, np.array(near[3:])
                               / np.linalg.norm(near[3:]))
        viol, det = judge.pose(t, q)
        if not viol and abs(det) > 0.05:
            # and well inside: the measured pose is the start of a step
            # that must be within the limits from s = 0
            inner = judge.pose(t + [0, 0, 0.002], q)[0] + \
                judge.pose(t - [0, 0, 0.002], q)[0]
            if not inner:
                return tuple(map(float, t)), tuple(map(float, q))
    return None


@pytest.mark.xdist_group('test_node_attack_wide')
class TestWide:
    """The locus inside the limits: crossings, clamps, the measured pose."""

    def test_stream(self, wide):
        """Hundreds of commands on both sides of the locus, references mixed."""
        rng = np.random.default_rng(12)
        settings = [
            {'reference': 'commanded', 'on_reject': 'clamp'},
            {'reference': 'measured', 'on_reject': 'clamp'},
            {'reference': 'measured', 'on_reject': 'drop'},
            {'reference': 'commanded', 'on_reject': 'hold'},
            {'reference': 'measured', 'on_reject': 'clamp', 'mode': 'flag_only'},
            {'reference': 'commanded', 'mode': 'filter', 'on_reject': 'clamp'},
            {'reference': 'measured', 'on_reject': 'clamp'},
            {'reference': 'commanded', 'on_reject': 'drop'}]
        around = 60.0
        for k in range(24):
            if k % 3 == 0:
                wide.configure(**settings[(k // 3) % len(settings)])
            if rng.random() < 0.1:
                wide.reset()
            if wide.settings['reference'] == 'measured':
                with wide.lock:
                    last = wide.raw[-1] if wide.raw else None
                near = HOME[0] + HOME[1] if last is None else decoded(
                    deserialize_message(last, PoseStamped))
                pose = _fresh_pose(wide.judge, rng, near)
                # where the node's forward kinematics starts: the last
                # solved pose, or home (after ~/reset)
                start = wide.anchor or HOME
                if pose is not None and wide.judge.segment(
                        start[0], rodrigues(start[1]), pose[0],
                        rodrigues(pose[1])):
                    # the platform cannot get there without crossing the
                    # locus (test_measurement_across_the_locus does that)
                    # or leaving the limits on the way; across the locus
                    # the leg lengths are those of a pose on this side too
                    pose = None
                if pose is None:
                    pose = _fresh_pose(wide.judge, rng, start[0] + start[1])
                wide.move(pose)
            if rng.random() < 0.3:
                around = float(rng.choice([-100.0, -60.0, 60.0, 100.0]))
            wide.send(wide_commands(rng, 15, around))
        problems, counts = wide.check(holds_from_measured=False)
        _report(problems, counts)
        measured = [r for r in wide.records if r['reference'] == 'measured']
        assert len(measured) > 150
        # each with a fresh measured pose to step from (Session.move)
        fresh = [r for r in measured
                 if wide.verdict(r).get('codes') != 'invalid:no_measured']
        assert len(fresh) > 150, (len(fresh), len(measured))
        assert counts.get('clamp', 0) > 30, counts
        # the locus is met: rejected, or clamped short of it
        assert counts.get('reject_crossing', 0) + counts.get(
            'reject_band', 0) + counts.get('clamp/crossing', 0) > 15, counts
        assert counts.get('pass', 0) + counts.get('flag', 0) > 30, counts

    def test_clamp_toward_the_locus(self, wide):
        """Pushed across the Fichter locus: clamps stop outside the band."""
        wide.configure(reference='commanded', on_reject='clamp', mode='filter')
        wide.reset()
        cmds = [(twist(60.0)[0] + twist(60.0)[1], 'rclpy', 'base')]
        for k in range(40):
            p, q = twist(120.0 + k % 7, position=(0.002 * (k % 3), 0.0, 0.3),
                         tilt=(0.01 * (k % 5), 0.0))
            cmds.append((p + q, ENCODINGS[k % 5], 'base'))
        batch = wide.send(cmds)
        problems, counts = wide.check()
        _report(problems, counts)
        assert counts.get('clamp', 0) >= 1, counts
        with wide.lock:
            out = {}
            for b in wide.raw:
                m = deserialize_message(b, PoseStamped)
                out[(m.header.stamp.sec, m.header.stamp.nanosec)] = \
                    decoded(m)
        dets = [wide.judge.pose(out[r['stamp']][:3],
                                out[r['stamp']][3:])[1] for r in batch]
        # one side of the locus throughout, and outside the reject band
        assert max(dets) < -0.02, dets
        assert max(dets) > -0.03, dets          # slid up to the band

    def test_hold_storm(self, wide):
        """Invalid and rejected commands in every encoding: one verdict each."""
        rng = np.random.default_rng(3)
        wide.configure(reference='commanded', on_reject='clamp', mode='filter')
        wide.reset()
        wide.send([(twist(30.0)[0] + twist(30.0)[1], b'\x00\x00', 'base')])
        for k in range(8):
            wide.configure(on_reject=('clamp', 'hold')[k % 2],
                           mode=('filter', 'flag_only')[(k // 2) % 2])
            wide.send([_command(rng, INVALID[rng.integers(len(INVALID))])
                       for _ in range(120)])
        problems, counts = wide.check()
        _report(problems, counts)
        assert sum(n for v, n in counts.items() if '/' not in v) == 961, \
            counts
        assert counts['reject_invalid'] > 800, counts

    def test_joint_states(self, wide):
        """Hostile JointStates: refused, or solved to the lengths they name."""
        wide.configure(reference='commanded', on_reject='clamp', mode='filter')
        truth = twist(20.0, position=(0.01, -0.005, 0.3))
        lengths = [float(v) for v in wide.lengths(*truth)]
        names = [f'leg_{i}' for i in range(1, 7)]
        good = [  # (names, positions, lengths the pose must have)
            (names[::-1], lengths[::-1]),
            ([names[k] for k in (3, 0, 5, 1, 4, 2)] + ['gripper'],
             [lengths[k] for k in (3, 0, 5, 1, 4, 2)] + [0.5]),
            ([], lengths),
            (['a', 'b', 'c', 'd', 'e', 'f'], lengths)]
        bad = [
            (names, lengths[:5] + [math.nan]),
            ([], [math.inf] + lengths[1:]),
            (names, lengths[:5] + [-0.3]),
            ([], lengths + [0.3]),                      # 7 positions
            ([], lengths[:5]),
            (names[:5], lengths),                       # 5 names, 6 values
            (names + ['gripper'], lengths),             # 7 names, 6 values
            ([], []),
            (names, [0.26, 0.52, 0.26, 0.52, 0.26, 0.52]),  # no pose
            (names, [0.6] * 6),                         # past the strokes
            (names, [0.25] * 6)]
        failures = self._failures(wide)
        wide.measure(truth)
        k0 = wide.k
        for n, p in good + bad:
            wide.k += 2
            sec = STAMP0 + wide.k
            wide.lengths_pub.publish(wide.joint_state(sec - 1, n, p))
            # a good one after it: once its answer is here, so is the first's
            wide.lengths_pub.publish(wide.joint_state(sec, pose=truth))
            assert wide.echoed(sec) is not None
        for j, (n, p) in enumerate(good + bad):
            got = wide.echoed(STAMP0 + k0 + 2 * j + 1, timeout=0.0)
            if j < len(good):
                assert got is not None, (n, p)
                o, q = got.pose.position, got.pose.orientation
                assert np.allclose(wide.lengths((o.x, o.y, o.z),
                                                (q.x, q.y, q.z, q.w)),
                                   lengths, rtol=0, atol=1e-9)
                assert np.allclose([o.x, o.y, o.z], truth[0], atol=1e-8)
            else:
                assert got is None, (n, p, got)
        # each bad one was read and refused: counted as an FK failure
        self._failures(wide, at_least=failures + len(bad))

    @staticmethod
    def _failures(wide, at_least=0):
        """Return fk_failures of a /diagnostics sent after this call."""
        wide.client.clear()
        deadline = time.monotonic() + 10.0
        while True:
            with wide.client.lock:
                got = [status_values(m) for _, m in wide.client.diagnostics]
            for v in got:
                if int(v['fk_failures']) >= at_least:
                    return int(v['fk_failures'])
            assert time.monotonic() < deadline, got[-1:]
            time.sleep(0.02)

    def test_measurement_across_the_locus(self, wide):
        """A measurement across the locus: refused, or the true pose."""
        wide.configure(reference='commanded', on_reject='clamp', mode='filter')
        wide.reset()
        wide.send([(twist(60.0)[0] + twist(60.0)[1], 'rclpy', 'base')])
        assert wide.measure(twist(60.0))
        wide.configure(reference='measured')
        wide.measure(twist(120.0), tries=1)         # FK from 60 deg
        cmds = [(twist(a)[0] + twist(a)[1], 'rclpy', 'base')
                for a in (110.0, 80.0, 130.0, 95.0)] + \
            [(INVALID[0], 'rclpy', 'base')]
        wide.send(cmds)
        problems, counts = wide.check()
        _report(problems, counts)

    def test_stale_and_future_stamps(self, wide):
        """Freshness is the arrival's (README): any stamp, for the timeout."""
        wide.configure(reference='commanded', on_reject='drop', mode='filter')
        wide.reset()
        wide.send([(HOME[0] + HOME[1], 'rclpy', 'base')])
        wide.configure(reference='measured', measured_timeout=0.5)
        try:
            for sec in (1, 2_000_000_000):          # 1970, 2033
                wide.k += 1
                wide.lengths_pub.publish(wide.joint_state(sec + wide.k,
                                                          pose=HOME))
                assert wide.echoed(sec + wide.k) is not None
                wide.truth = HOME
                first = wide.send([(HOME[0] + HOME[1], 'rclpy', 'base')])
                time.sleep(0.55)           # past the timeout
                late = wide.send([(HOME[0] + HOME[1], 'rclpy', 'base')])
                assert wide.verdict(first[0])['verdict'] == 'pass'
                assert wide.verdict(late[0])['codes'] == \
                    'invalid:no_measured'
        finally:
            wide.configure(reference='commanded', measured_timeout=60.0)
        problems, counts = wide.check()
        _report(problems, counts)

    def test_hold_from_measured_pose(self, wide):
        """A hold must not cross the locus from where the platform is."""
        wide.configure(reference='commanded', on_reject='clamp', mode='filter')
        wide.reset()
        # the first command after a reset stands alone: 110 deg goes out
        wide.send([(twist(110.0)[0] + twist(110.0)[1], 'rclpy', 'base')])
        # the platform is measured at 60 deg, across the locus (90 deg)
        assert wide.measure(twist(60.0))
        wide.configure(reference='measured')
        wide.send([(INVALID[0], 'rclpy', 'base')])          # clamp: a hold
        wide.configure(on_reject='hold')
        wide.send([(twist(120.0)[0] + twist(120.0)[1], 'rclpy', 'base')])
        wide.configure(on_reject='clamp')
        problems, counts = wide.check(holds_from_measured=True)
        _report(problems, counts)

    def test_partial_names_are_not_read_in_order(self, wide):
        """Names without leg_6: refused, not leg_2's length as leg 1."""
        self._refused(wide, lambda names, lengths: (
            ['leg_2', 'leg_1', 'leg_4', 'leg_3', 'leg_6', 'wrist'],
            [lengths[k] for k in (1, 0, 3, 2, 5, 4)]))

    def test_duplicate_names_are_refused(self, wide):
        """A leg named twice with different lengths: refused."""
        self._refused(wide, lambda names, lengths: (
            names + ['leg_2', 'leg_4', 'leg_6'], lengths + [lengths[0]] * 3))

    def _refused(self, wide, build):
        wide.configure(reference='commanded', on_reject='drop', mode='filter')
        truth = twist(20.0)
        lengths = [float(v) for v in wide.lengths(*truth)]
        names = [f'leg_{i}' for i in range(1, 7)]
        assert wide.measure(truth)
        n, p = build(names, lengths)
        wide.k += 2
        sec = STAMP0 + wide.k
        wide.lengths_pub.publish(wide.joint_state(sec - 1, n, p))
        wide.lengths_pub.publish(wide.joint_state(sec, pose=truth))
        assert wide.echoed(sec) is not None
        got = wide.echoed(sec - 1, timeout=0.0)
        if got is not None:
            o, q = got.pose.position, got.pose.orientation
            mine = wide.lengths((o.x, o.y, o.z), (q.x, q.y, q.z, q.w))
            pytest.fail(f'{n} {p} solved to a pose with legs {mine}; '
                        f'the platform is at {truth} (legs {lengths})')


# -- the judge's own tests -------------------------------------------------------
def test_judge():
    """The judge against MATH.md's own form and known poses of the demo."""
    judge = Judge(geometry(TIGHT))
    rng = np.random.default_rng(5)
    for _ in range(20):
        t = np.array(HOME[0]) + rng.normal(scale=0.02, size=3)
        x = rng.normal(scale=0.3, size=3)
        rot = rodrigues_matrix(x)
        q = np.concatenate([x, [1.0]]) * rng.uniform(1e-3, 1e3)
        assert np.allclose(quaternion_matrix(q), rot, atol=1e-12)
        # det J with v_i = (P_i - t) x u_i (Eq. 6) over prod d_i L^3
        p = t + judge.plat @ rot.T
        u = p - judge.base
        d = np.linalg.norm(u, axis=1)
        det = np.linalg.det(np.vstack([u.T, np.cross(p - t, u).T])) / (
            np.prod(d) * judge.length ** 3)
        mine = judge.figures(t[None], rot[None])
        assert mine[3][0] == pytest.approx(det, rel=1e-9)
        assert np.allclose(mine[0][0], d)
    assert judge.pose(*HOME) == ([], pytest.approx(-3.7252, abs=1e-4))
    assert np.allclose(quaternion_matrix([1e308, 1e308, 0.0, 1e308]),
                       quaternion_matrix([1.0, 1.0, 0.0, 1.0]))
    # each limit, at a pose past it only
    for pose, code in (
            (((0.039, 0.0, 0.329), HOME[1]), 'leg_length_max'),
            (((0.0, 0.0, 0.24), HOME[1]), 'leg_length_min'),
            (((0.045, 0.0, 0.3), HOME[1]), 'position_max'),
            (((0.0, 0.0, 0.265), HOME[1]), 'position_min'),
            (twist(21.0), 'rotation')):
        assert code in judge.pose(*pose)[0], (pose, judge.pose(*pose))
    assert 'base_joint_angle' in judge.pose(*twist(21.0))[0]
    assert 'platform_joint_angle' in judge.pose(*twist(21.0))[0]
    # the Fichter twist: a step across 90 deg changes the sign, one short
    # of it does not; a step out of the limits and back is seen in between
    wide = Judge(geometry(WIDE))
    a, b, c = twist(60.0), twist(120.0), twist(85.0)
    assert any('det J' in p for p in wide.segment(
        a[0], rodrigues(a[1]), b[0], rodrigues(b[1])))
    assert not wide.segment(a[0], rodrigues(a[1]), c[0], rodrigues(c[1]))
    a = twist(-22.1, position=(0.021, -0.028, 0.244))
    b = twist(73.1, position=(-0.049, 0.007, 0.248))
    assert not wide.pose(*a)[0] and not wide.pose(*b)[0]
    problems = wide.segment(a[0], rodrigues(a[1]), b[0], rodrigues(b[1]))
    assert len(problems) == 1 and "['leg_length_min']" in problems[0], \
        problems
