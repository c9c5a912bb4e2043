"""``launch/guard.launch.py`` declares its arguments and passes them on.

``launch`` and ``launch_ros`` are not on PyPI, so this test gives the file
stand-ins that record what it builds; the launch file itself runs in a
normal Jazzy install (README).  What is checked is the file's wiring:
every argument declared, and each used where the node takes it.
"""

import importlib.util
from pathlib import Path
import sys
import types

import pytest

LAUNCH = Path(__file__).resolve().parents[1] / 'launch' / 'guard.launch.py'


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _Config(_Recorded):
    def __eq__(self, other):
        return isinstance(other, _Config) and self.args == other.args

    def __hash__(self):
        return hash(self.args)


@pytest.fixture
def description(monkeypatch, tmp_path):
    modules = {
        'launch': {'LaunchDescription': _Recorded},
        'launch.actions': {'DeclareLaunchArgument': _Recorded},
        'launch.substitutions': {'LaunchConfiguration': _Config},
        'launch_ros': {},
        'launch_ros.actions': {'Node': _Recorded},
        'launch_ros.parameter_descriptions': {'ParameterValue': _Recorded},
        'ament_index_python': {},
        'ament_index_python.packages': {
            'get_package_share_directory': lambda name: str(tmp_path)},
    }
    for name, attrs in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('guard_launch', LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


def test_launch_arguments_reach_the_node(description):
    actions = description.args[0]
    declared = {a.args[0]: a.kwargs['default_value'] for a in actions
                if 'default_value' in a.kwargs}
    assert set(declared) == {'params_file', 'pose_cmd', 'pose_safe',
                             'leg_lengths_measured', 'namespace',
                             'node_name', 'use_sim_time', 'log_level'}
    assert declared['node_name'] == 'fpm_guard'
    assert declared['use_sim_time'] == 'false'
    [node] = [a for a in actions if 'executable' in a.kwargs]
    kw = node.kwargs

    def config(name):
        return _Config(name)

    assert kw['package'] == 'fpm_guard' and kw['executable'] == 'guard'
    assert kw['name'] == config('node_name')
    assert kw['namespace'] == config('namespace')
    params = kw['parameters']
    assert params[0] == config('params_file')
    sim = params[1]['use_sim_time']
    assert sim.args == (config('use_sim_time'),)
    assert sim.kwargs == {'value_type': bool}
    assert dict(kw['remappings']) == {
        'pose_cmd': config('pose_cmd'), 'pose_safe': config('pose_safe'),
        'leg_lengths_measured': config('leg_lengths_measured')}
    args = kw['arguments']
    assert args[:2] == ['--ros-args', '--log-level']
    assert args[2] == config('log_level')
