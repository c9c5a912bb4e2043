"""``fpm-guard bag``: a recorded stream replayed through the guard logic.

The bag is written with rclpy's own CDR serializer inside a rosbag2
container (``rosbags``), and read back by the command with ``rosbags``'
deserializer: two implementations of the wire format.
"""

import json
import math
import re

from fpm_guard.cli import main
from fpm_guard.ros.client import pose_msg
from helpers import twist
import pytest
from rclpy.serialization import serialize_message

rosbags = pytest.importorskip('rosbags')


def _write_bag(path, poses, storage='sqlite3', frame='base'):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    plugin = {'sqlite3': StoragePlugin.SQLITE3,
              'mcap': StoragePlugin.MCAP}[storage]
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conn = writer.add_connection('/pose_cmd',
                                     'geometry_msgs/msg/PoseStamped',
                                     typestore=typestore)
        other = writer.add_connection('/other', 'std_msgs/msg/String',
                                      typestore=typestore)
        for k, (p, q) in enumerate(poses):
            msg = pose_msg(p, q, frame, 1000 + k)
            writer.write(conn, 1000 + k, serialize_message(msg))
        from std_msgs.msg import String
        writer.write(other, 5000, serialize_message(String(data='x')))


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_bag_replay_gives_the_guard_verdicts(tmp_path, capsys, storage):
    bag = tmp_path / 'run'
    _write_bag(bag, [twist(a) for a in (0, 60, 85, 90, 95, 80)], storage)
    code = main(['bag', str(bag), '--json'])
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    verdicts = [ln['verdict'] for ln in lines[:-1]]
    assert verdicts == ['pass', 'pass', 'flag', 'reject_band',
                        'reject_crossing', 'flag']
    summary = lines[-1]['summary']
    assert summary['messages'] == 6 and summary['rejected'] == 2
    assert code == 1
    assert lines[4]['crossing_s'] and 0 < lines[4]['crossing_s'][0] < 1


def test_bag_clear_run_and_options(tmp_path, capsys):
    bag = tmp_path / 'clear'
    _write_bag(bag, [twist(a) for a in range(0, 60, 5)])
    assert main(['bag', str(bag)]) == 0
    assert '12 messages on /pose_cmd: pass 12' in capsys.readouterr().out
    code = main(['bag', str(bag), '--expected-frame-id', 'world', '--json'])
    lines = capsys.readouterr().out.splitlines()
    assert code == 1 and json.loads(lines[-1])['summary']['counts'] == {
        'reject_invalid': 12}
    # the bands default to the node's for the metric: home passes with
    # every metric (0.02 of det_raw, about 2e-5 at home, would reject all)
    for metric in ('det_raw', 'distance'):
        assert main(['bag', str(bag), '--metric', metric]) == 0, metric
        assert 'pass 12' in capsys.readouterr().out


@pytest.mark.parametrize('argv,match', [
    (['--topic', '/nope'], r'no topic /nope \(topics: .*/pose_cmd'),
    (['--topic', '/other'], 'is std_msgs/msg/String, expected'),
    (['--warn-band', '0.001'], 'warn_band'),
])
def test_bag_errors(tmp_path, capsys, argv, match):
    bag = tmp_path / 'b'
    _write_bag(bag, [twist(0)])
    assert main(['bag', str(bag), *argv]) == 2
    assert re.search(match, capsys.readouterr().err)


def test_missing_bag(tmp_path, capsys):
    assert main(['bag', str(tmp_path / 'none')]) == 2
    err = capsys.readouterr().err
    assert err.startswith('fpm-guard: error:') and 'cannot read' in err


STREAM = [0, 60, 85, 90, 95, 80, 40, 100, 30]


@pytest.mark.parametrize('mode,on_reject', [('filter', 'drop'),
                                            ('filter', 'hold'),
                                            ('flag_only', 'drop'),
                                            ('flag_only', 'hold')])
def test_bag_replay_is_the_node_policy(tmp_path, capsys, mode, on_reject):
    """Each message's verdict and what goes out: a Guard stepped by hand."""
    from fpm_guard.core import Guard, GuardConfig, Mechanism
    poses = [twist(a) for a in STREAM]
    poses.insert(3, ((0.0, math.nan, 0.3), (0.0, 0.0, 0.0, 1.0)))
    bag = tmp_path / 'run'
    _write_bag(bag, poses)
    code = main(['bag', str(bag), '--json', '--mode', mode,
                 '--on-reject', on_reject])
    lines = [json.loads(ln) for ln in capsys.readouterr().out.splitlines()]
    guard = Guard(Mechanism.from_file(),
                  GuardConfig(mode=mode, on_reject=on_reject))
    expected = [guard.step(p, q, 'base') for p, q in poses]
    assert len(lines) == len(poses) + 1
    for line, v in zip(lines, expected):
        assert line['verdict'] == v.verdict
        assert line['action'] == ('drop' if v.forwarded is None else
                                  'hold' if v.held else 'forward')
        sent = line['forwarded']
        if v.forwarded is None:
            assert sent is None
        else:
            assert sent['orientation'] == list(v.forwarded[1])
            assert [x if x is not None else math.nan
                    for x in sent['position']] == pytest.approx(
                list(v.forwarded[0]), nan_ok=True)
    summary = lines[-1]['summary']
    assert summary['mode'] == mode and summary['on_reject'] == on_reject
    assert summary['rejected'] == sum(not v.accepted for v in expected) > 0
    assert code == 1                       # rejections, in either mode
    actions = [ln['action'] for ln in lines[:-1]]
    if mode == 'flag_only':          # every command that could be judged
        assert all(a == 'forward' for a, v in zip(actions, expected)
                   if v.evaluation is not None)
    elif on_reject == 'hold':
        assert 'hold' in actions and 'drop' not in actions
    else:
        assert 'drop' in actions and 'hold' not in actions
    assert lines[3]['verdict'] == 'reject_invalid'     # the NaN position


def test_bag_text_output_names_the_action(tmp_path, capsys):
    bag = tmp_path / 'run'
    _write_bag(bag, [twist(a) for a in (0, 90, 10)])
    assert main(['bag', str(bag), '--on-reject', 'hold']) == 1
    out = capsys.readouterr().out
    assert re.search(r'reject_\w+ +hold', out)
    assert 'filter: forwarded 2, held 1, dropped 0' in out
