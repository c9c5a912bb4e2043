"""Test configuration shared by every test.

Tests that start rclpy keep DDS traffic on loopback and in a domain of their
own: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a ``ROS_DOMAIN_ID`` in
1..101 that no other test process on this machine holds (:func:`_domain`),
and ``ROS_LOG_DIR`` in a temporary folder.  Fast DDS participants announce
themselves 30 times in their first 3 s instead of 5 in 0.5 s
(:data:`FASTDDS_PROFILE`, unless ``FASTRTPS_DEFAULT_PROFILES_FILE`` is
set): a client made just before its node starts would otherwise finish its
first announcements before the node listens, and the two would only meet
at the next periodic announcement, 3 s later (measured: every other node
start).  OpenBLAS runs one thread (``OPENBLAS_NUM_THREADS=1`` unless set,
as the CLI does): its threads spin between the small products of the
tests and of the nodes, doubling their CPU time (test_certify_attack:
8.7 s -> 4.6 s user, the same wall time alone) and taking it from the
other xdist workers.  These are set here, before any test module imports
numpy or rclpy, and the nodes the tests start inherit them.

The tests that share one node are put in one ``xdist_group``
(:func:`pytest_collection_modifyitems`), as the hostile stream is: with
``--dist loadgroup`` (``make test``) each group runs on one worker.

The test files run heaviest first: each run stores the seconds every file
took in pytest's cache (``.pytest_cache``), and the next run sorts the
files by them (:func:`pytest_collection_modifyitems`), so that the xdist
workers do not end the run waiting for one of them on a long test.  The
order within a file stays as written; a fresh clone runs in file order.

A shared ``ros`` fixture (module scope) initializes rclpy for the tests
that talk to a node.
"""

import fcntl
import os
from pathlib import Path
import sys
import tempfile

import pytest

#: A Fast DDS profile (XML) for the tests: more initial announcements.
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="fpm_guard_tests" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>30</count>
            <period><nanosec>100000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
"""

#: The open lock file of this process's domain (held until it exits).
_held = []


def _domain(first):
    """Return a ROS domain id in 1..101 that no other test process holds.

    Several test runs on one machine (xdist workers of other runs, other
    checkouts) would otherwise meet in one domain now and then, and their
    nodes of the same name answer each other's clients.  Tries ``first``
    and the ids after it for an exclusive lock on a file in the temporary
    folder; the lock goes with the process.  All held: ``first``.
    """
    folder = Path(tempfile.gettempdir())
    for k in range(101):
        domain = 1 + (first - 1 + k) % 101
        try:
            f = open(folder / f'fpm_guard_ros_domain_{domain}.lock', 'a')
        except OSError:
            return first                # no lock files here: as before
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held.append(f)
        return domain
    return first


os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)
# Under pytest-xdist each worker starts its search at the run's pid plus
# the worker's number (distinct for up to 101 workers).
_worker = os.environ.get('PYTEST_XDIST_WORKER', '')
if _worker.startswith('gw'):
    _base = int(os.environ.get('FPM_GUARD_TEST_BASE', os.getppid()))
    _first = 1 + (_base + int(_worker[2:])) % 101
else:
    _first = 1 + os.getpid() % 101
os.environ['ROS_DOMAIN_ID'] = str(_domain(_first))
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='fpm_guard_log_'))
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
if 'FASTRTPS_DEFAULT_PROFILES_FILE' not in os.environ:
    _profile = Path(tempfile.mkdtemp(prefix='fpm_guard_dds_')) / 'dds.xml'
    _profile.write_text(FASTDDS_PROFILE)
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(_profile)

sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(scope='module')
def ros():
    """Initialize rclpy in this process for the module's tests."""
    from fpm_guard.ros.client import ros_environment
    import rclpy
    ros_environment()
    rclpy.init()
    yield
    rclpy.try_shutdown()


#: Where the seconds of each test file are kept in pytest's cache.
DURATIONS_KEY = 'fpm_guard/file_seconds'
#: The seconds of each test file in this run (the controller's reports).
_seconds = {}


def pytest_collection_modifyitems(config, items):
    """Order the files heaviest first; group ``test_node``'s shared node.

    The files are sorted by the seconds they took in the last run (stable:
    the tests of a file stay together and in order; unknown files last).
    Every xdist worker reads the same cache, so all collect one order.

    The shared node of ``test_node.py`` is a module fixture: under xdist's
    default ``load`` distribution each worker that gets one of its tests
    starts a node of its own; ``--dist loadgroup`` sends the group to one
    worker and spreads the rest as ``load`` does.
    """
    cache = getattr(config, 'cache', None)
    last = cache.get(DURATIONS_KEY, {}) if cache is not None else {}
    if isinstance(last, dict) and last:
        items.sort(key=lambda item: -float(
            last.get(item.nodeid.split('::')[0], 0.0)))
    for item in items:
        module = getattr(item, 'module', None)
        if module is not None and module.__name__ == 'test_node' and (
                'shared' in item.fixturenames):
            item.add_marker(pytest.mark.xdist_group('test_node_shared'))


def pytest_runtest_logreport(report):
    """Add up the seconds of each test file (setup, call and teardown)."""
    path = report.nodeid.split('::')[0]
    _seconds[path] = _seconds.get(path, 0.0) + float(report.duration)


def pytest_sessionfinish(session):
    """Keep this run's seconds per file for the next run's order."""
    cache = getattr(session.config, 'cache', None)
    if cache is None or hasattr(session.config, 'workerinput') or (
            not _seconds):
        return
    last = cache.get(DURATIONS_KEY, {})
    merged = dict(last) if isinstance(last, dict) else {}
    merged.update({k: round(v, 3) for k, v in _seconds.items()})
    cache.set(DURATIONS_KEY, merged)
