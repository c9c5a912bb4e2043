"""The guard node in its own process over real rclpy and Fast DDS.

Most tests share one node per module (and xdist worker): ``shared``, in a
namespace of its own with its own ``/diagnostics`` (remapped), so that
the nodes other tests start meanwhile do not mix with it.  Before each
test (:func:`guard`) its parameters go back to their start-up values,
``~/reset`` makes it forget the last forwarded pose and a sentinel
command flushes what was in flight.  Tests of signals, start-up errors,
SIGKILL, params files, start-up parameters (QoS overrides, the read-only
``qos_depth``) and of the log start a node of their own (:func:`own`); two
run the node in this process (:func:`node_here`).

The nodes of their own are forked from a server that has imported
numpy, rclpy and the package (:mod:`forkserver`), but for the tests of
the start itself (signals during and after it), which run
``python -m fpm_guard.ros`` as users do.

No test sleeps for things to settle: :meth:`SyncClient.wait_ready` sends
commands until every topic has answered, and :meth:`SyncClient.sync`
publishes a sentinel command whose answers mark the end of everything
before it (so "nothing more came" is checked, not waited for).
"""

import fcntl
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

from forkserver import start_node
from fpm_guard.core.guard import Verdict
from fpm_guard.ros import wire
from fpm_guard.ros.client import pose_msg
from fpm_guard.ros.client import start_node as start_fresh_node
from fpm_guard.ros.client import status_values
from fpm_guard.ros.client import stop_node
from fpm_guard.ros.node import GuardNode
from geometry_msgs.msg import PoseStamped
from helpers import demo_figures
from helpers import twist
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rosclient import SyncClient

GENERIC = ((0.01, -0.005, 0.31), (0.0, 0.0, 0.0871557, 0.9961947))
GENERIC_VALUES = (*GENERIC[0], *GENERIC[1])
HOME = ((0.0, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0))
#: The demo hexapod's leg 4 has zero length at this pose.
ZERO_LEG = ((-0.01297600000000002, 0.16546399999999997, 0.0),
            (0.0, 0.0, 0.0, 1.0))
SHM = '/dev/shm'
REJECT, WARN = 'det_normalized.reject_band', 'det_normalized.warn_band'
#: The namespace of the shared node (its /diagnostics too).
NS = '/shared'
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE)


def bands(reject, warn, metric='det_normalized'):
    """Return one metric's two band parameters."""
    return {f'{metric}.reject_band': reject, f'{metric}.warn_band': warn}


#: A Fast DDS shared-memory segment and its lock ("_el": held while the
#: owner lives), as Fast DDS's own ``fastdds shm clean`` finds them.
SEGMENT = re.compile(r'^fastrtps_[0-9a-z]{16}$')


@pytest.fixture(scope='module')
def shared(ros, tmp_path_factory):
    """Start the module's node (default parameters) and its client.

    Its log goes to a file (a pipe nobody reads would fill up and block
    the node); at the end it must have exited 0 without a traceback.
    """
    log = tmp_path_factory.mktemp('shared') / 'node.log'
    with open(log, 'w') as err:
        proc = start_node(['-r', f'__ns:={NS}',
                           '-r', f'/diagnostics:={NS}/diagnostics'],
                          stdout=subprocess.DEVNULL, stderr=err)
    client = SyncClient(namespace=NS, diagnostics=f'{NS}/diagnostics')
    try:
        client.wait_ready(proc=proc)
        values = client.get_parameters(*client.list_parameters())
        yield SimpleNamespace(proc=proc, client=client, values=values)
    finally:
        client.close()
        rc, _, _ = stop_node(proc)
    text = log.read_text()
    assert rc == 0, text
    assert 'Traceback' not in text
    assert client.spin_errors == []


@pytest.fixture
def guard(shared):
    """Return the shared node's client, the node as after start-up.

    A factory: ``guard(**params)`` sets parameters (each must succeed)
    and returns the client.  Before the test: the parameters the last
    test changed go back, ``~/reset`` forgets the last forwarded pose, a
    sentinel flushes what was in flight, ``~/reset`` forgets the sentinel,
    and the client's queues are emptied.  The ``/diagnostics`` totals are
    cumulative (never reset).
    """
    c = shared.client
    assert shared.proc.poll() is None, 'the shared node has exited'
    now = c.get_parameters(*shared.values)
    changed = {k: v for k, v in shared.values.items() if now[k] != v}
    if changed:
        ok, reason = c.set_parameters_atomically(**changed)
        assert ok, (changed, reason)
    assert c.reset()[0]
    c.sync()
    assert c.reset()[0]
    c.clear()

    def configure(**params):
        if params:
            assert c.set_parameters(**params) == [(True, '')] * len(params)
        return c
    return configure


@pytest.fixture
def own(ros):
    """Start nodes for this test alone (a factory); each must exit 0.

    ``own(*ros_args, ready=True, **params)`` starts a node with ``-p``
    parameters and returns ``(proc, client)``, the client ready
    (:meth:`SyncClient.wait_ready`) unless ``ready`` is false.
    """
    started = []

    def make(*args, ready=True, **params):
        args = list(args)
        for k, v in params.items():
            v = str(v).lower() if isinstance(v, bool) else v
            args += ['-p', f'{k}:={v}']
        proc = start_node(args)
        client = SyncClient()
        started.append((proc, client))
        if ready:
            client.wait_ready(proc=proc)
        return proc, client
    yield make
    for proc, client in started:
        client.close()
        rc, _, err = stop_node(proc)
        assert rc == 0, err


def level(status):
    """Return the level of a DiagnosticStatus (a byte) as an int."""
    return ord(status.level) if isinstance(status.level, bytes) else int(
        status.level)


def verdicts(client, n):
    """Wait for ``n`` statuses (there must be no more); their values."""
    statuses = client.wait_status(n)
    assert len(statuses) == n
    return [status_values(s) for s in statuses]


def answers(client, **kwargs):
    """Sync: everything that came, and the ``{key: value}`` of each status."""
    got = client.sync(**kwargs)
    return got, [status_values(s) for s in got.status]


def wait_until(test, timeout=20.0, what='the condition'):
    """Poll ``test`` until it holds; fail after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not test():
        if time.monotonic() > deadline:
            pytest.fail(f'{what} did not hold within {timeout:.0f} s')
        time.sleep(0.01)


def totals(values):
    """Return the ``total_<verdict>`` counts of a ``/diagnostics`` summary."""
    return {k: int(v) for k, v in values.items() if k.startswith('total_')}


def test_generic_pose_passes_unchanged(guard):
    c = guard()
    sent = c.send(*GENERIC, frame_id='base_link', stamp_ns=1_234_567_890)
    got, [v] = answers(c)
    assert v['verdict'] == 'pass' and 'reason' not in v
    assert got.safe == [sent]       # header, frame, stamp and values
    [status] = got.status
    assert status.header.stamp == sent.header.stamp
    assert status.header.frame_id == 'base_link'
    assert level(status.status[0]) == 0 and status.status[0].message == 'pass'
    # the figures, against the test's own Jacobian and polynomial
    want = demo_figures(*GENERIC)
    for key in ('det_j', 'det_normalized', 'polynomial', 'distance'):
        assert float(v[key]) == pytest.approx(want[key], rel=1e-6), key
    assert float(v['metric']) == pytest.approx(abs(want['det_normalized']),
                                               rel=1e-6)
    gradient = [float(g) for g in v['gradient'].split(',')]
    assert len(gradient) == 6
    norm = np.linalg.norm(want['gradient'])
    assert norm > 0
    np.testing.assert_allclose(gradient, want['gradient'], rtol=1e-6,
                               atol=1e-6 * norm)
    assert got.margin == [pytest.approx(float(v['metric']), rel=1e-8)]


def test_margin_for_every_input(guard):
    c = guard()
    for angle in (0, 85, 90, 95):
        c.send(*twist(angle))
    c.send((math.nan, 0.0, 0.3), (0, 0, 0, 1))
    got, v = answers(c)
    assert len(v) == 5
    assert len(got.margin) == 5
    for value, status in zip(got.margin[:4], v[:4]):
        assert value == pytest.approx(float(status['metric']))
    assert math.isnan(got.margin[4])


def test_qos_is_overridable_from_parameters(guard, own):
    c = guard()
    best_effort = c.node.create_publisher(PoseStamped, 'pose_cmd',
                                          qos_profile_sensor_data)
    reliable = c.node.create_publisher(PoseStamped, 'pose_cmd', RELIABLE)
    try:
        # the reliable one, made together with it, sees the node's reader
        wait_until(lambda: reliable.get_subscription_count() >= 1,
                   what='the reliable publisher matching')
        # a reliable subscriber never matches a best-effort publisher
        assert best_effort.get_subscription_count() == 0
        best_effort.publish(pose_msg(*GENERIC, stamp_ns=7))
        got, _ = answers(c)
        assert got.status == [] and got.safe == []
    finally:
        c.node.destroy_publisher(best_effort)
        c.node.destroy_publisher(reliable)
    _, c2 = own(ready=False, **{
        'qos_overrides./pose_cmd.subscription.reliability': 'best_effort'})
    late = c2.node.create_publisher(PoseStamped, 'pose_cmd',
                                    qos_profile_sensor_data)
    wait_until(lambda: late.get_subscription_count() >= 1,
               what='the best-effort publisher matching')
    assert late.get_subscription_count() == 1

    def served():           # best effort: sent again until it is answered
        late.publish(pose_msg(*GENERIC, stamp_ns=8))
        return any(m.header.stamp.nanosec == 8 for m in c2.wait_status(0))
    wait_until(served, what='a best-effort command answered')


def test_near_singular_is_flagged_and_singular_dropped(guard):
    c = guard()
    c.send(*twist(85))
    c.send(*twist(90))
    got, v = answers(c)
    assert len(v) == 2
    assert v[0]['verdict'] == 'flag'
    assert v[1]['verdict'] == 'reject_band' and v[1]['reason']
    assert float(v[1]['metric']) < 1e-9
    assert [level(s.status[0]) for s in got.status] == [1, 2]
    assert len(got.safe) == 1


def test_hold_republishes_the_last_accepted_pose(guard):
    c = guard(on_reject='hold')
    first = c.send(*twist(80), stamp_ns=10)
    bad = c.send(*twist(90), stamp_ns=20)
    got, v = answers(c)
    assert [x['verdict'] for x in v] == ['pass', 'reject_band']
    assert len(got.safe) == 2
    assert got.safe[1].pose == first.pose
    assert got.safe[1].header.stamp == bad.header.stamp


def test_every_cdr_encoding_is_read_and_garbage_rejected(guard):
    # pose_cmd is taken serialized: the node reads each encoding itself,
    # forwards the very bytes, and gives undecodable bytes one verdict.
    c = guard()
    for k, enc in enumerate(sorted(wire.ENCAPSULATIONS)):
        c.pub.publish(wire.write_pose_stamped(k, 5, 'base', GENERIC_VALUES,
                                              enc))
    c.pub.publish(b'\x00\x01\x00\x00 not a pose')
    c.send(*GENERIC)
    got, v = answers(c)
    assert [x['verdict'] for x in v] == ['pass'] * 4 + ['reject_invalid',
                                                        'pass']
    assert len({x['metric'] for x in v[:4]}) == 1
    assert 'undecodable' in v[4]['reason']
    stamps = [s.header.stamp.sec for s in got.status]
    assert stamps[:5] == [0, 1, 2, 3, 0]
    assert [s.header.stamp.sec for s in got.safe[:4]] == [0, 1, 2, 3]
    assert len(got.safe) == 5


def test_hold_across_encodings(guard):
    # The held pose arrived big-endian, the rejected one little-endian:
    # the node cannot patch the stamp into the held bytes and builds it.
    c = guard(on_reject='hold')
    position, orientation = twist(80)
    c.pub.publish(wire.write_pose_stamped(
        3, 4, 'held', (*position, *orientation), b'\x00\x00'))
    bad = c.send(*twist(90), stamp_ns=20)
    got, v = answers(c)
    assert [x['verdict'] for x in v] == ['pass', 'reject_band']
    safe = got.safe
    assert len(safe) == 2
    assert safe[1].header.stamp == bad.header.stamp
    assert safe[1].header.frame_id == 'held'
    assert safe[1].pose == safe[0].pose
    assert safe[1].pose.position.z == position[2]


def test_segment_crossing_between_safe_poses_is_rejected(guard):
    c = guard()
    c.send(*twist(85))
    c.send(*twist(95))              # both outside the reject band
    got, v = answers(c)
    assert len(v) == 2
    assert v[1]['verdict'] == 'reject_crossing'
    assert float(v[1]['metric']) > 0.02
    assert 0.0 < float(v[1]['crossing_s']) < 1.0
    assert len(got.safe) == 1


def test_segment_check_can_be_disabled(guard):
    c = guard(check_segment=False)
    c.send(*twist(85))
    c.send(*twist(95))
    got, v = answers(c)
    assert [x['verdict'] for x in v] == ['flag', 'flag']
    assert len(got.safe) == 2


def test_escape_after_the_band_is_tightened(guard):
    c = guard()
    c.send(*twist(80))                                  # metric ~0.27
    assert verdicts(c, 1)[0]['verdict'] == 'pass'
    ok, reason = c.set_parameters_atomically(**bands(0.5, 1.0))
    assert ok, reason
    c.send(*twist(75))                  # ~0.44: inside, moving away
    c.send(*twist(77))                  # smaller than the last accepted
    v = verdicts(c, 3)
    assert v[1]['verdict'] == 'escape'
    assert v[2]['verdict'] == 'reject_band'
    ok, _ = c.set_parameters(allow_escape=False)[0]
    assert ok
    c.send(*twist(74))                  # moving away, but no escape now
    assert verdicts(c, 4)[3]['verdict'] == 'reject_band'
    got, v = answers(c)
    assert len(v) == 4 and len(got.safe) == 2


@pytest.mark.parametrize('pose,frame,match', [
    (((math.nan, 0.0, 0.3), (0, 0, 0, 1)), 'base', 'finite'),
    (((0.0, math.inf, 0.3), (0, 0, 0, 1)), 'base', 'finite'),
    (((0.0, 0.0, 0.3), (0, 0, 0, 0)), 'base', 'non-zero'),
    (((0.0, 0.0, 0.3), (0, 0, math.nan, 1)), 'base', 'finite'),
    (((0.0, 0.0, 0.3), (0, 0, 1, 0)), 'base', 'half turn'),
    ((GENERIC[0], GENERIC[1]), 'world', "frame 'world' is not the expected"),
])
def test_invalid_inputs_are_rejected_with_reasons(guard, pose, frame, match):
    c = guard(expected_frame_id='base')
    c.send(*pose, frame_id=frame)
    c.send(*GENERIC, frame_id='base')     # the node keeps working
    got, v = answers(c)
    assert len(v) == 2
    assert v[0]['verdict'] == 'reject_invalid'
    assert match in v[0]['reason']
    assert v[1]['verdict'] == 'pass'
    assert len(got.safe) == 1


def test_parameter_updates(guard):
    c = guard()
    c.send(*twist(80))
    assert verdicts(c, 1)[0]['verdict'] == 'pass'
    assert c.set_parameters(**{WARN: 0.3}) == [(True, '')]
    c.send(*twist(80))
    assert verdicts(c, 2)[1]['verdict'] == 'flag'
    ok, reason = c.set_parameters(**{WARN: 0.01})[0]
    assert not ok and 'warn_band' in reason and 'reject_band' in reason
    ok, reason = c.set_parameters(metric='volume')[0]
    assert not ok and 'metric must be one of' in reason
    ok, reason = c.set_parameters(**{REJECT: -1.0})[0]
    assert not ok and reason
    ok, reason = c.set_parameters(leave_factor=0.5)[0]
    assert not ok
    ok, reason = c.set_parameters(qos_depth=5)[0]
    assert not ok and 'read-only' in reason.lower()
    ok, reason = c.set_parameters_atomically(**bands(0.001, 0.001),
                                             mode='nope')
    assert not ok and 'mode' in reason
    c.send(*twist(80))                  # nothing changed: still flagged
    assert verdicts(c, 3)[2]['verdict'] == 'flag'
    assert c.set_parameters(metric='distance', **bands(0.005, 0.05,
                                                       'distance')) == [
        (True, '')] * 3
    c.send(*twist(80))                   # distance ~0.038 m: flag
    v = verdicts(c, 4)[3]
    assert v['verdict'] == 'flag' and float(v['metric']) == pytest.approx(
        float(v['distance']))


def test_flag_only_republishes_everything(guard):
    c = guard(mode='flag_only')
    c.send(*twist(80))
    c.send(*twist(90))
    assert len(c.wait_status(2)) == 2
    # the singular pose went out, so no step from it can be proved safe:
    # the sentinel would be refused (and still go out) without a reset
    assert c.reset()[0]
    got, v = answers(c)
    assert len(v) == 2
    assert v[1]['verdict'] == 'reject_band'
    assert len(got.safe) == 2


def test_hysteresis(guard):
    c = guard()
    for angle in (80, 85, 80, 75, 80):
        c.send(*twist(angle))
    _, v = answers(c)
    # 80 deg (0.27) is above warn 0.25 but below 0.25 x 1.2 = 0.3
    assert [x['verdict'] for x in v] == ['pass', 'flag', 'flag', 'pass',
                                         'pass']


def test_exactly_one_status_per_input_over_a_long_mixed_stream(own):
    # qos_depth is read-only: a node of its own, whose totals start with
    # the probes of wait_ready; the summary that shows the metric of its
    # last sentinel holds all of them
    _, c = own(qos_depth=1000)
    _, start = c.wait_diagnostics(
        lambda d: d.get('metric') == c.last_probe['metric'])
    before = totals(start)
    for i in range(600):
        k = i % 6
        if k == 0:
            pose = twist(90)
        elif k == 1:
            pose = ((math.nan, 0, 0.3), (0, 0, 0, 1))
        elif k == 2:
            pose = ((0, 0, 0.3), (0, 0, 0, 0))
        else:
            pose = twist(10 * (k - 3))
        c.send(*pose, frame_id='base', stamp_ns=i + 1)
        if i % 50 == 49:
            time.sleep(0.02)            # paced: ~/status keeps 100
    got = c.sync(timeout=60)
    statuses = got.status
    assert len(statuses) == 600
    stamps = [s.header.stamp.nanosec for s in statuses]
    assert sorted(stamps) == list(range(1, 601))
    values = [status_values(s)['verdict'] for s in statuses]
    accepted = {s.header.stamp.nanosec for s, v in zip(statuses, values)
                if v in ('pass', 'flag', 'escape')}
    assert {m.header.stamp.nanosec for m in got.safe} == accepted
    assert len(got.safe) == len(accepted) == 300
    # the sentinel (a pass) is the 601st command since ``start``
    want = sum(before.values()) + 601
    _, end = c.wait_diagnostics(
        lambda d: sum(totals(d).values()) == want)
    grown = {k: n - before.get(k, 0) for k, n in totals(end).items()}
    assert sum(grown.values()) == 601
    assert grown['total_reject_invalid'] == 200
    assert grown['total_reject_band'] == 100
    assert grown['total_pass'] + grown['total_flag'] + grown[
        'total_escape'] == 301


def test_diagnostics_summary(guard):
    c = guard()
    # a summary sent after the sentinel of guard(): the next ones count
    # this test's command only
    c.wait_diagnostics(lambda d: d.get('metric') == c.last_probe['metric'])
    c.clear()                           # (and those that came before it)
    c.send(*twist(85))
    [v] = verdicts(c, 1)
    assert v['verdict'] == 'flag'
    st, vals = c.wait_diagnostics(lambda d: d.get('metric') == v['metric'])
    assert vals['count_flag'] == '1'
    assert sum(int(n) for k, n in vals.items()
               if k.startswith('count_')) == 1
    assert level(st) == 1 and 'singularity guard' in st.name
    assert vals['mechanism'] == 'demo-hexapod'
    assert vals['mechanism_type'] == '6-6'
    assert float(vals['warn_band']) == 0.25
    assert float(vals['min_metric']) == pytest.approx(0.1216, abs=1e-3)
    assert vals['min_metric'] == v['metric']
    # a period without commands has no smallest metric: no min_metric
    # (it showed 'inf'), its counts 0, level OK
    st, idle = c.wait_diagnostics(lambda d: not any(
        int(n) for k, n in d.items() if k.startswith('count_')))
    assert 'min_metric' not in idle, idle
    assert st.message == 'no pose commands in the last period'
    assert level(st) == 0


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signals_end_the_node_cleanly(ros, sig):
    # as users start it: python -m fpm_guard.ros, its imports included
    proc = start_fresh_node()
    client = SyncClient()
    try:
        client.wait_ready(proc=proc)
    finally:
        client.close()
    rc, _, err = stop_node(proc, sig)
    assert rc == 0, err
    assert 'Traceback' not in err


@pytest.fixture(scope='module')
def bad_files(tmp_path_factory):
    """Geometry and parameter files that the node must refuse."""
    d = tmp_path_factory.mktemp('bad')
    (d / 'short.yaml').write_text('name: x\nbase_points: [[0, 0, 0]]\n')
    (d / 'broken.yaml').write_text('name: [unclosed\n')
    (d / 'binary.yaml').write_bytes(b'\xff\xfe\x00 not text')
    (d / 'a_directory.yaml').mkdir()
    (d / 'params.yaml').write_text(
        'fpm_guard:\n  ros__parameters:\n    det_normalized:\n'
        '      warn_band: [unclosed\n')
    return d


@pytest.mark.parametrize('args,match', [
    (['-p', 'geometry_file:=/nonexistent/geometry.yaml'], 'cannot read'),
    (['-p', 'det_normalized.warn_band:=0.001'], 'det_normalized.warn_band'),
    (['-p', 'metric:=volume'], 'metric must be one of'),
    # unreadable: tests run as root, who reads a chmod 000 file; a
    # directory and /proc/self/mem (EIO at offset 0) are unreadable to all
    (['-p', 'geometry_file:={d}/a_directory.yaml'], 'cannot read'),
    (['-p', 'geometry_file:=/proc/self/mem'], 'cannot read'),
    (['-p', 'geometry_file:={d}/short.yaml'], 'platform_points'),
    (['-p', 'geometry_file:={d}/broken.yaml'], 'invalid YAML'),
    (['-p', 'geometry_file:={d}/binary.yaml'], 'binary.yaml'),
    (['-p', 'qos_depth:=0'], 'qos_depth'),
    (['--params-file', '{d}/missing.yaml'], 'params file'),
    (['--params-file', '{d}/params.yaml'], 'params file'),
    (['--no-such-ros-argument'], 'unknown ROS arguments'),
])
def test_invalid_start_exits_1_with_one_line(ros, bad_files, args, match):
    proc = start_node([a.format(d=bad_files) for a in args])
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    lines = [ln for ln in err.splitlines() if ln.startswith('fpm_guard:')]
    assert len(lines) == 1 and match in lines[0], err
    assert 'Traceback' not in err


def _wait_loaded(proc, library, timeout=30.0):
    """Wait until the process has mapped a shared library (by name part).

    A fixed delay lands inside Python's own start-up on a loaded machine
    (site, the venv's re-exec), where no program can catch a signal; the
    maps tell when the node's own imports have begun.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            with open(f'/proc/{proc.pid}/maps') as f:
                if library in f.read():
                    return
        except OSError:
            pass
        time.sleep(0.001)
    pytest.fail(f'{library} never loaded')


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize('library', ['_multiarray_umath', '_rclpy_pybind11'])
def test_signal_during_start_up_exits_cleanly(ros, sig, library):
    # while the node imports numpy and rclpy (a few tenths of a second):
    # no traceback, status 0, as later
    proc = start_fresh_node()
    _wait_loaded(proc, library)
    rc, _, err = stop_node(proc, sig)
    assert rc == 0, err
    assert 'Traceback' not in err


#: A guard started with a finder in front that signals its own process
#: as the start-up imports ``sys.argv[2]`` and then writes ``survived``:
#: a handler that raised there would raise inside whatever extension's
#: initialisation imported the module, which turns it into an ImportError.
_SIGNAL_INSIDE_AN_IMPORT = """
import os, signal, sys
sig, name = getattr(signal, sys.argv[1]), sys.argv[2]
class Finder:
    @staticmethod
    def find_spec(fullname, path=None, target=None):
        if fullname == name:
            sys.meta_path.remove(Finder)
            os.kill(os.getpid(), sig)
            sys.stderr.write('survived\\n')
        return None
sys.meta_path.insert(0, Finder)
del sys.argv[1:]
from fpm_guard.ros.start import main
sys.exit(main())
"""


def _run_start(tmp_path, source, *args):
    """Run ``source`` (a script that ends in the guard's start) with ``args``.

    Returns the CompletedProcess (text output).
    """
    from fpm_guard.ros.client import ros_environment
    script = tmp_path / 'start_script.py'
    script.write_text(source)
    return subprocess.run([sys.executable, str(script), *args],
                          env=ros_environment(), capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize('name', ['numpy', 'rclpy._rclpy_pybind11'])
def test_a_signal_inside_an_import_is_noted_not_raised(ros, tmp_path, sig,
                                                       name):
    # deterministic, where test_signal_during_start_up_exits_cleanly
    # lands wherever the maps say: the handler of the start-up must not
    # raise, as an extension's init would report any exception as a
    # failed import (seen: 'numpy._core.multiarray failed to import')
    done = _run_start(tmp_path, _SIGNAL_INSIDE_AN_IMPORT, sig, name)
    assert done.returncode == 0, done.stderr
    assert done.stderr == 'survived\n'


#: A guard whose ``signal.signal`` signals the process right after the
#: start-up puts back a handler that raises (``sys.argv[1]``'s): the
#: moment between the imports and rclpy's handlers.
_SIGNAL_AS_THE_HANDLERS_RETURN = """
import os, signal, sys
sig = getattr(signal, sys.argv[1])
real = signal.signal
def signal_and_fire(signum, handler):
    old = real(signum, handler)
    if signum == sig and handler is not signal.SIG_DFL and getattr(
            handler, '__name__', '') in ('default_int_handler', '_interrupt'):
        os.kill(os.getpid(), sig)
    return old
signal.signal = signal_and_fire
del sys.argv[1:]
from fpm_guard.ros.start import main
sys.exit(main())
"""


@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
def test_a_signal_as_the_raising_handlers_return_exits_cleanly(ros, tmp_path,
                                                               sig):
    done = _run_start(tmp_path, _SIGNAL_AS_THE_HANDLERS_RETURN, sig)
    assert done.returncode == 0, done.stderr
    assert 'Traceback' not in done.stderr


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_right_after_start_up_exits_cleanly(ros, sig):
    proc = start_node()
    line = proc.stderr.readline()          # the node's start-up log line
    assert 'guarding demo-hexapod' in line
    rc, _, err = stop_node(proc, sig)
    assert rc == 0, err
    assert 'Traceback' not in err


def test_warnings_are_throttled_per_reason(ros):
    proc = start_node()
    client = SyncClient()
    try:
        client.wait_ready(proc=proc)
        for _ in range(20):
            client.send((math.nan, 0.0, 0.3), (0, 0, 0, 1))
            client.send(*twist(90))
        client.send((0.0, 0.0, 0.3), (0, 0, 0, 0))
        assert len(client.sync().status) == 41
    finally:
        client.close()
        rc, _, err = stop_node(proc)
    assert rc == 0, err
    warnings = [ln for ln in err.splitlines() if '[WARN]' in ln]
    assert sum('position: expected finite' in ln for ln in warnings) == 1
    assert sum('reject_band' in ln for ln in warnings) == 1
    assert sum('non-zero' in ln for ln in warnings) == 1


def test_an_empty_sample_stalls_its_writer_not_the_node(guard):
    """A 0-byte sample holds back its own writer's later samples only.

    Measured (Fast DDS, rclpy's ``publish(b'')`` on a reliable keep-last
    writer): the empty sample never reaches a reader in another process,
    and every reliable reader matched at the time -- the node, and a plain
    rclpy subscriber just the same -- gets none of that writer's later
    samples (in-order delivery waits for the missing one) until the empty
    sample leaves the writer's history, ``depth`` publishes later: then
    they all arrive at once.  The writer itself is not broken: a
    best-effort reader, or one matched after the empty sample, gets the
    later samples at once; inside one process (intra-process delivery)
    the empty sample arrives (``test_an_empty_sample_that_arrives_...``).
    So it is the sender's sample that stalls; the node serves every other
    writer meanwhile, and gives every input that reaches it one verdict.
    The test holds whether or not the stall happens.
    """
    c = guard()
    depth = 5
    a = c.node.create_publisher(PoseStamped, 'pose_cmd', QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE))
    try:
        _stall(c, a, depth)
    finally:
        c.node.destroy_publisher(a)


def _stall(c, a, depth):
    # a's samples reach the node both ways before the empty one: a probe
    # on a (stamp sec 4) until the latest one is answered
    sent = [0]

    def answered():
        sent[0] += 1
        n = sent[0]
        a.publish(wire.write_pose_stamped(4, n, 'base', GENERIC_VALUES))
        until = time.monotonic() + 0.25
        while time.monotonic() < until:
            if any(m.header.stamp.sec == 4 and m.header.stamp.nanosec == n
                   for m in c.wait_status(0)):
                return True
            time.sleep(0.01)
        return False
    wait_until(answered, what="a's probes answered")
    c.sync()                    # and all their answers have come and gone
    a.publish(b'')
    for k in range(3):
        a.publish(wire.write_pose_stamped(1, k, 'base', GENERIC_VALUES))
    for k in range(3):
        c.pub.publish(wire.write_pose_stamped(2, k, 'base', GENERIC_VALUES))
    # the other writer is served, stall or not
    wait_until(lambda: sum(m.header.stamp.sec == 2
                           for m in c.wait_status(0)) == 3,
               what="the other writer's commands answered")
    for k in range(3, 3 + depth):     # the empty sample leaves a's history
        a.publish(wire.write_pose_stamped(1, k, 'base', GENERIC_VALUES))
    # a sentinel on a (stamp sec 5): after it, nothing more of a's comes
    a.publish(wire.write_pose_stamped(5, 0, 'base', GENERIC_VALUES))
    wait_until(lambda: any(m.header.stamp.sec == 5
                           for m in c.wait_status(0)),
               what="a's sentinel answered")
    got = c.sync()              # and the same on c's own writer
    by_writer = {1: [], 2: [], 5: [], 'empty': []}
    for m in got.status:
        v = status_values(m)
        if 'undecodable message: 0 bytes' in v.get('reason', ''):
            by_writer['empty'].append(v['verdict'])
        else:
            by_writer[m.header.stamp.sec].append(
                (m.header.stamp.nanosec, v['verdict']))
    assert by_writer[2] == [(k, 'pass') for k in range(3)]
    assert by_writer[1] == [(k, 'pass') for k in range(3 + depth)]
    assert by_writer[5] == [(0, 'pass')]
    assert by_writer['empty'] in ([], ['reject_invalid'])
    assert len(got.safe) == 3 + 3 + depth + 1


@pytest.fixture
def node_here(ros):
    """Run the guard node in this process, spun in a thread."""
    node = GuardNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    yield node
    executor.shutdown()
    thread.join(timeout=10)
    node.destroy_node()


def test_an_empty_sample_that_arrives_is_rejected(node_here):
    # In one process Fast DDS delivers the empty sample (intra-process):
    # the node's own handling of 0-byte and truncated input.
    c = SyncClient()
    try:
        c.wait_ready()
        good = wire.write_pose_stamped(1, 2, 'base', GENERIC_VALUES)
        for data in (b'', good[:1], good[:4], good[:40], good[:-4], good):
            c.pub.publish(data)
        got, v = answers(c)
        assert [x['verdict'] for x in v] == ['reject_invalid'] * 5 + ['pass']
        sizes = [0, 1, 4, 40, 80]       # not padded within a process
        for x, size in zip(v, sizes):
            assert x['reason'].startswith(f'undecodable message: {size} ')
        assert len(got.safe) == 1
    finally:
        c.close()


def test_figures_that_cannot_be_formatted_still_give_one_status(node_here):
    # An earlier core passed z = 1e155 with an evaluation whose figures
    # raised OverflowError when read: the status went missing.  Whatever
    # the core hands over, each input gets its one ~/status.
    class Broken:
        @property
        def det_j(self):
            raise OverflowError('det_j out of range')

    def step(position, orientation, frame_id=None):
        return Verdict('pass', math.nan, evaluation=Broken(),
                       forwarded=(tuple(position), tuple(orientation)))
    c = SyncClient()
    try:
        c.wait_ready()
        node_here.guard.step = step
        c.send(*GENERIC)
        [v] = verdicts(c, 1)
        assert v['verdict'] == 'pass' and v['metric'] == 'nan'
        assert 'cannot report the figures (OverflowError)' in v['reason']
        assert level(c.wait_status(1)[0].status[0]) == 2
        del node_here.guard.step        # the sentinel needs the real one
        got = c.sync()
        assert len(got.status) == 1 and len(got.safe) == 1
    finally:
        c.close()


def test_edge_poses_on_a_fresh_node(guard):
    # First commands after ~/reset (as after start-up), so no segment
    # check runs before them: z = 1e155 (det J's terms overflow; an
    # earlier core passed it with a NaN metric) and a zero-length leg (a
    # division by zero in det_normalized)
    c = guard()
    c.send((0.0, 0.0, 1e155), (0, 0, 0, 1))
    c.send(*ZERO_LEG)
    c.send(*GENERIC)
    got, v = answers(c)
    assert len(v) == 3
    for x in v[:2]:
        assert x['verdict'].startswith('reject'), x
        assert 'internal error' not in x.get('reason', ''), x
    assert v[2]['verdict'] == 'pass'
    [safe] = got.safe
    assert safe.pose.position.z == GENERIC[0][2]


def shm_segments():
    try:
        return {n for n in os.listdir(SHM) if SEGMENT.match(n)}
    except FileNotFoundError:
        return set()


def remove_dead_segments(names):
    """Remove the segments among ``names`` whose owner is gone.

    As ``fastdds shm clean`` does: a segment's ``_el`` file is locked
    while its owner lives; one that can be locked belongs to no one.
    """
    removed = []
    for name in names:
        lock = os.path.join(SHM, name + '_el')
        try:
            with open(lock, 'rb') as f:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                for path in (os.path.join(SHM, name), lock):
                    os.remove(path)
                removed.append(name)
        except OSError:
            pass            # alive, or gone already
    return removed


def test_sigkill_mid_stream_then_a_new_node_serves(ros):
    """A node killed mid-stream; a new one on the same domain serves.

    SIGKILL leaves the node's Fast DDS files in /dev/shm (its segment
    and lock, its ports).  Measured: they do not get in the new node's
    way (Fast DDS finds the dead owner's lock free and takes the port
    over), and the client, still matched to the dead node until its lease
    runs out (20 s), serves the new one at once.  The dead node's segment
    is removed afterwards as ``fastdds shm clean`` would.
    """
    before = shm_segments()
    proc = start_node()
    client = SyncClient()
    new = None
    try:
        client.wait_ready(proc=proc)
        stop = threading.Event()

        def stream():
            while not stop.is_set():
                client.send(*GENERIC)
                time.sleep(0.001)
        sender = threading.Thread(target=stream)
        sender.start()
        try:
            assert len(client.wait_status(50)) >= 50
            proc.kill()
            proc.wait(timeout=10)
        finally:
            stop.set()
            sender.join()
        assert proc.returncode == -signal.SIGKILL
        left = shm_segments() - before
        new = start_node()
        client.wait_ready(proc=new)     # probes: the dead node answers none
        for k in range(20):
            client.send(*GENERIC, stamp_ns=k + 1)
        got = client.sync()
        assert sorted(s.header.stamp.nanosec for s in got.status) == list(
            range(1, 21))
        assert {status_values(s)['verdict'] for s in got.status} == {'pass'}
        assert len(got.safe) == 20
    finally:
        client.close()
        if new is not None:
            rc, _, err = stop_node(new)
            assert rc == 0, err
        stop_node(proc)
    remove_dead_segments(left)


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_signal_during_a_burst_exits_cleanly(ros, sig):
    proc = start_node(['-p', 'on_reject:=hold'])
    client = SyncClient()
    stop = threading.Event()
    good = wire.write_pose_stamped(1, 2, 'base', GENERIC_VALUES)
    singular = wire.write_pose_stamped(
        3, 4, 'base', (*twist(90)[0], *twist(90)[1]))

    def burst():
        for k in range(10**9):
            if stop.is_set():
                return
            client.pub.publish((good, singular, good[:30])[k % 3])
    sender = threading.Thread(target=burst)
    try:
        client.wait_ready(proc=proc)
        sender.start()
        # the node is deep in the burst (answering, the sender still
        # sending) when the signal comes
        assert len(client.wait_status(100)) >= 100
        rc, _, err = stop_node(proc, sig)
    finally:
        stop.set()
        if sender.is_alive():
            sender.join()
        client.close()
        stop_node(proc)
    assert rc == 0, err
    assert 'Traceback' not in err
    assert 'context is invalid' not in err      # no logging after shutdown


def test_a_consistent_set_of_bands_loads_in_any_order(guard):
    # one SetParameters request holding several parameters (what ``ros2
    # param load`` sends); rclpy sets them one at a time
    c = guard()
    raised = {REJECT: 0.3, WARN: 0.5}           # reject first: 0.3 > 0.25
    assert c.set_parameters(**raised) == [(True, '')] * 2
    lowered = {WARN: 0.015, REJECT: 0.01}       # warn first: 0.015 < 0.3
    assert c.set_parameters(**lowered) == [(True, '')] * 2
    ok, reason = c.set_parameters(**{WARN: 0.001})[0]      # alone: refused
    assert not ok and 'det_normalized.warn_band (0.001)' in reason
    both = c.set_parameters(**{REJECT: 0.2, WARN: 0.1})    # inconsistent
    assert [ok for ok, _ in both] == [False, True]
    assert c.get_parameters(REJECT, WARN) == {REJECT: 0.01, WARN: 0.1}
    c.send(*twist(80))                 # the bands now: 0.01 and 0.1
    v = verdicts(c, 1)[0]
    assert v['verdict'] == 'pass', v


def test_params_file_in_dump_order_loads(ros, tmp_path):
    # ``ros2 param dump`` writes keys alphabetically: reject before warn
    params = tmp_path / 'dump.yaml'
    params.write_text('/fpm_guard:\n  ros__parameters:\n'
                      '    det_normalized:\n      reject_band: 0.3\n'
                      '      warn_band: 0.5\n    metric: det_normalized\n')
    proc = start_node(['--params-file', str(params)])
    client = SyncClient()
    try:
        client.wait_ready(proc=proc)
        client.send(*twist(80))                        # metric ~0.27
        v = verdicts(client, 1)[0]
        assert v['verdict'] == 'reject_band' and '0.3' in v['reason']
    finally:
        client.close()
        rc, _, err = stop_node(proc)
    assert rc == 0, err


@pytest.mark.parametrize('metric', ['det_raw', 'distance', 'det_normalized'])
def test_switching_the_metric_alone_keeps_home_passing(guard, metric):
    c = guard()
    assert c.set_parameters(metric=metric) == [(True, '')]
    c.send(*HOME)
    c.send(*twist(89.8))             # near the Fichter twist: rejected
    _, v = answers(c)
    assert len(v) == 2
    assert v[0]['verdict'] == 'pass', v[0]
    assert float(v[0]['metric']) == pytest.approx(abs(float(
        v[0]['det_j' if metric == 'det_raw' else metric])))
    assert v[1]['verdict'].startswith('reject'), v[1]


def test_status_carries_reason_codes(guard):
    c = guard()
    c.send((math.nan, 0.0, 0.3), (0, 0, 0, 1))
    c.send(*twist(80))
    c.send(*twist(100))                          # crosses at 90 degrees
    c.send(*twist(89.9))
    _, v = answers(c)
    assert len(v) == 4
    assert v[0]['codes'] == 'invalid:non_finite'
    assert 'codes' not in v[1]
    assert v[2]['verdict'] == 'reject_crossing'
    assert v[2]['codes'] == 'crossing:crossing'
    assert v[3]['codes'].split(',')[0] == 'band'
