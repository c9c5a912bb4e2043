"""Test configuration shared by every test.

Tests that start rclpy keep DDS traffic on loopback and in a domain of their
own: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a ``ROS_DOMAIN_ID`` in
1..101 derived from the pid (under pytest-xdist, from the run and the
worker's number), and ``ROS_LOG_DIR`` in a temporary folder.
These are set here, before any test module imports rclpy.

The tests that share one node are put in one ``xdist_group``
(:func:`pytest_collection_modifyitems`), as the hostile stream is: with
``--dist loadgroup`` (``make test``) each group runs on one worker.
"""

import os
from pathlib import Path
import sys
import tempfile

import pytest

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)
# Under pytest-xdist each worker gets a domain of its own: the run's pid
# plus the worker's number (distinct for up to 101 workers).
_worker = os.environ.get('PYTEST_XDIST_WORKER', '')
if _worker.startswith('gw'):
    _base = int(os.environ.get('FPM_GUARD_TEST_BASE', os.getppid()))
    os.environ['ROS_DOMAIN_ID'] = str(1 + (_base + int(_worker[2:])) % 101)
else:
    os.environ['ROS_DOMAIN_ID'] = str(1 + os.getpid() % 101)
os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='fpm_guard_log_'))
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

sys.path.insert(0, str(Path(__file__).resolve().parent))


def pytest_collection_modifyitems(config, items):
    """Put the tests on ``test_node.py``'s shared node in one xdist group.

    Its node is a module fixture: under xdist's default ``load``
    distribution each worker that gets one of these tests starts a node
    of its own; ``--dist loadgroup`` sends the group to one worker and
    spreads the rest as ``load`` does.
    """
    for item in items:
        module = getattr(item, 'module', None)
        if module is not None and module.__name__ == 'test_node' and (
                'shared' in item.fixturenames):
            item.add_marker(pytest.mark.xdist_group('test_node_shared'))
