"""The package's layout: imports point one way (ros and cli -> core), no ROS in the core."""

import ast
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'fpm_guard'

#: Import prefixes that are ROS (or need a ROS install).
ROS = ('rclpy', 'rosidl', 'rcl_interfaces', 'ament_index_python', 'launch',
       'geometry_msgs', 'std_msgs', 'std_srvs', 'sensor_msgs',
       'diagnostic_msgs', 'visualization_msgs', 'builtin_interfaces')


def _imports(path):
    """Return every module name that ``path`` imports (at any depth)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def _starts(name, prefixes):
    return any(name == p or name.startswith(p + '.') for p in prefixes)


@pytest.mark.parametrize('sub,forbidden', [
    ('core', ROS + ('fpm_guard.cli', 'fpm_guard.ros', 'rosbags')),
    ('cli', ROS + ('fpm_guard.ros',)),
])
def test_imports_point_one_way(sub, forbidden):
    files = sorted((PACKAGE / sub).rglob('*.py'))
    assert len(files) >= 5
    bad = {f'{f.relative_to(ROOT)}: {name}' for f in files
           for name in _imports(f) if _starts(name, forbidden)}
    assert not bad, sorted(bad)


@pytest.mark.parametrize('sub,says', [
    ('core', 'no ros'), ('cli', 'no ros'), ('ros', 'only ros')])
def test_each_package_says_what_it_holds(sub, says):
    doc = ast.get_docstring(ast.parse(
        (PACKAGE / sub / '__init__.py').read_text()))
    assert says in ' '.join(doc.lower().split()), doc


def test_the_core_and_the_cli_load_no_ros():
    code = ('import sys, fpm_guard.core, fpm_guard.cli; '
            f'print(sorted(m for m in sys.modules if m.split(".")[0] in '
            f'{ROS!r}))')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == '[]'
