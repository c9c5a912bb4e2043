"""The package's layout: imports point one way (ros and cli -> core), no ROS in the core."""

import ast
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'fpm_guard'

#: Top-level names of ROS packages (or packages that need a ROS install),
#: and the starts and ends of the names of ROS's many others.
ROS = ('rclpy', 'rpyutils', 'launch', 'ament_index_python', 'rosbag2_py',
       'builtin_interfaces', 'rcl_interfaces')
ROS_STARTS = ('rcl', 'rmw', 'rosidl', 'ament_', 'launch_', 'ros2', 'tf2',
              'rosbag2', 'message_filters')
ROS_ENDS = ('_msgs', '_srvs', '_interfaces')


def _is_ros(name):
    top = name.split('.')[0]
    return (top in ROS or top.startswith(ROS_STARTS)
            or top.endswith(ROS_ENDS))


def _imports(path, text=None):
    """Return every module name that ``path`` (or ``text`` as if it were ``path``) imports.

    ``from a import b`` gives ``a`` and ``a.b`` (``b`` may be a module);
    relative imports are resolved against ``path``'s package.
    """
    package = '.'.join(path.relative_to(ROOT).parent.parts)
    out = set()
    text = path.read_text() if text is None else text
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                parts = package.split('.')
                parts = parts[:len(parts) - node.level + 1]
                base = '.'.join(parts + ([base] if base else []))
            out.add(base)
            out.update(f'{base}.{a.name}' for a in node.names)
    return out


def _starts(name, prefixes):
    return any(name == p or name.startswith(p + '.') for p in prefixes)


@pytest.mark.parametrize('sub,forbidden', [
    ('core', ('fpm_guard.cli', 'fpm_guard.ros', 'rosbags')),
    ('cli', ('fpm_guard.ros',)),
])
def test_imports_point_one_way(sub, forbidden):
    files = sorted((PACKAGE / sub).rglob('*.py'))
    assert len(files) >= 5
    bad = {f'{f.relative_to(ROOT)}: {name}' for f in files
           for name in _imports(f)
           if _is_ros(name) or _starts(name, forbidden)}
    assert not bad, sorted(bad)


def test_the_scan_sees_what_it_must_refuse():
    # the scan itself: each of these would slip past a weaker one
    sample = PACKAGE / 'core' / '_layout_sample.py'
    names = _imports(sample, 'import rosidl_parser.definition\n'
                             'import rpyutils\n'
                             'from fpm_guard import ros\n'
                             'from .. import cli\n'
                             'from tf2_ros import Buffer\n'
                             'import nav_msgs.msg\n')
    assert {'rosidl_parser.definition', 'rpyutils', 'tf2_ros',
            'nav_msgs.msg'} <= {n for n in names if _is_ros(n)}
    assert _starts('fpm_guard.ros', ('fpm_guard.ros',))
    assert 'fpm_guard.ros' in names and 'fpm_guard.cli' in names
    assert not _is_ros('numpy') and not _is_ros('rosbags.highlevel')


@pytest.mark.parametrize('sub,says', [
    ('core', 'no ros'), ('cli', 'no ros'), ('ros', 'only ros')])
def test_each_package_says_what_it_holds(sub, says):
    doc = ast.get_docstring(ast.parse(
        (PACKAGE / sub / '__init__.py').read_text()))
    assert says in ' '.join(doc.lower().split()), doc


def test_the_core_and_the_cli_load_no_ros():
    code = ('import sys, fpm_guard.core, fpm_guard.cli; '
            'print("\\n".join(sorted(sys.modules)))')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    loaded = done.stdout.split()
    assert 'fpm_guard.core' in loaded
    bad = [m for m in loaded if _is_ros(m) or _starts(m, ('fpm_guard.ros',))]
    assert bad == []
