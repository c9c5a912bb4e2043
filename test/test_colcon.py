"""``colcon build`` installs a working ``guard``; ``colcon test`` runs pytest."""

import os
from pathlib import Path
import shutil
import subprocess
import sys

from fpm_guard.ros.client import stop_node
from helpers import twist
import pytest
import rclpy
from rosclient import SyncClient

ROOT = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).parent / 'colcon'


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    if not COLCON.exists():
        pytest.fail(f'colcon is not installed beside {sys.executable}')
    ws = tmp_path_factory.mktemp('ws')
    src = ws / 'src' / 'fpm_guard'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', '__pycache__',
        '*.egg-info', '.pytest_cache'))
    proc = subprocess.run([str(COLCON), 'build', '--base-paths', 'src'],
                          cwd=ws, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return ws


def test_colcon_build_installs_the_package(workspace):
    prefix = workspace / 'install' / 'fpm_guard'
    assert (prefix / 'lib' / 'fpm_guard' / 'guard').is_file()
    share = prefix / 'share' / 'fpm_guard'
    for name in ('package.xml', 'config/guard.yaml',
                 'config/geometry/demo_hexapod.yaml',
                 'config/geometry/hexapod_6_4.yaml',
                 'launch/guard.launch.py'):
        assert (share / name).is_file(), name
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'fpm_guard').is_file()


def test_installed_guard_runs_from_the_install(workspace):
    prefix = workspace / 'install' / 'fpm_guard'
    site = next(prefix.glob('lib/python3*/site-packages'))
    env = dict(os.environ)
    env['PYTHONPATH'] = str(site)
    env['AMENT_PREFIX_PATH'] = f'{prefix}{os.pathsep}{sys.prefix}'
    where = subprocess.run(
        [sys.executable, '-c', 'import fpm_guard, fpm_guard.core as c; '
         'print(fpm_guard.__file__); print(c.geometry_dir())'],
        env=env, cwd=workspace, capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    module, geometry = where.stdout.split()
    assert module.startswith(str(site))
    assert geometry.startswith(str(prefix))
    params = prefix / 'share' / 'fpm_guard' / 'config' / 'guard.yaml'
    proc = subprocess.Popen(
        [sys.executable, str(prefix / 'lib' / 'fpm_guard' / 'guard'),
         '--ros-args', '--params-file', str(params)],
        env=env, cwd=workspace, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    rclpy.init()
    client = SyncClient()
    try:
        client.wait_matched(proc=proc)
        client.send(*twist(90))
        [status] = client.wait_status(1)
        assert status.status[0].message == 'reject_band'
    finally:
        client.close()
        rclpy.try_shutdown()
        rc, _, err = stop_node(proc)
    assert rc == 0, err


def test_colcon_test_runs_the_suite_with_pytest(workspace):
    # a subset (the whole suite would run this test again, and it runs
    # in the suite already): colcon finds pytest through the package's
    # test extra, runs it against the install, and test-result counts the
    # tests.  test_cli holds the tests that depend on where the package
    # and its console script are installed.
    env = dict(os.environ)
    proc = subprocess.run(
        [str(COLCON), 'test', '--base-paths', 'src', '--pytest-args',
         'test/test_guard.py', 'test/test_cli.py', '-p', 'no:cacheprovider'],
        cwd=workspace, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = subprocess.run(
        [str(COLCON), 'test-result', '--test-result-base', 'build',
         '--verbose'], cwd=workspace, capture_output=True, text=True,
        timeout=60)
    summary = result.stdout.strip().splitlines()[-1]
    # "Summary: 49 tests, 0 errors, 0 failures, 0 skipped"
    assert result.returncode == 0, result.stdout + result.stderr
    tests, errors, failures = (int(summary.split()[k]) for k in (1, 3, 5))
    assert tests >= 30 and errors == 0 and failures == 0, result.stdout
