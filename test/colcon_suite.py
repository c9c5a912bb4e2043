"""``make colcon-test``: the whole suite under ``colcon test``, as a workspace runs it.

Copies this tree into ``src/fpm_guard`` of a temporary workspace (without
``.venv``, ``.git`` and build output), runs ``colcon build``, then
``colcon test`` (pytest on one process, ``test_colcon.py`` deselected: it
would build a workspace inside this one) and ``colcon test-result
--verbose``, and prints the summary.  Exits 1 when a test failed or
errored or none ran (``colcon test`` itself exits 0 then).  colcon comes
from beside this interpreter (the Makefile's ``.venv``), or from ``PATH``.
"""

import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]


def main():
    """Build, test, summarize; returns the exit status."""
    here = Path(sys.executable).parent
    env = dict(os.environ)
    env['PATH'] = f'{here}{os.pathsep}{env.get("PATH", "")}'
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 101))
    with tempfile.TemporaryDirectory(prefix='fpm_guard_ws_') as ws:
        env.setdefault('ROS_LOG_DIR', os.path.join(ws, 'ros_log'))
        shutil.copytree(ROOT, Path(ws) / 'src' / 'fpm_guard',
                        ignore=shutil.ignore_patterns(
                            '.venv', '.git', 'build', 'install', 'log',
                            '__pycache__', '*.egg-info', '.pytest_cache'))
        start = time.monotonic()
        for step in (['build'],
                     ['test', '--pytest-args',
                      '--deselect=test/test_colcon.py']):
            proc = subprocess.run(['colcon', *step, '--base-paths', 'src'],
                                  cwd=ws, env=env, capture_output=True,
                                  text=True)
            if proc.returncode != 0:
                print(proc.stdout[-3000:] + proc.stderr[-3000:])
                print(f'colcon {step[0]} exited {proc.returncode}')
                return 1
        result = subprocess.run(
            ['colcon', 'test-result', '--test-result-base', 'build',
             '--verbose'], cwd=ws, env=env, capture_output=True, text=True)
        print(result.stdout[-4000:])
        seconds = time.monotonic() - start
    found = re.search(r'Summary: (\d+) tests, (\d+) errors, (\d+) failures',
                      result.stdout)
    if not found:
        print('colcon test-result printed no summary')
        return 1
    tests, errors, failures = map(int, found.groups())
    print(f'colcon build and test: {seconds:.0f} s')
    return 0 if tests and not errors and not failures else 1


if __name__ == '__main__':
    sys.exit(main())
