"""Test configuration shared by every test.

Tests that start rclpy keep DDS traffic on loopback and in a domain of their
own: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a ``ROS_DOMAIN_ID`` in
1..101 derived from the pid (under pytest-xdist, from the run and the
worker's number), and ``ROS_LOG_DIR`` in a temporary folder.
These are set here, before any test module imports rclpy.
"""

import os
from pathlib import Path
import sys
import tempfile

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
