"""``fpm-guard bag``: a recorded stream replayed through the guard logic.

The bag is written with rclpy's own CDR serializer inside a rosbag2
container (``rosbags``), and read back by the command with ``rosbags``'
deserializer: two implementations of the wire format.
"""

import json
import math

from fpm_guard.cli import main
from fpm_guard.client import pose_msg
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


def _twist(deg):
    h = math.radians(deg) / 2
    return (0.0, 0.0, 0.3), (0.0, 0.0, math.sin(h), math.cos(h))


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_bag_replay_gives_the_guard_verdicts(tmp_path, capsys, storage):
    bag = tmp_path / 'run'
    _write_bag(bag, [_twist(a) for a in (0, 60, 85, 90, 95, 80)], storage)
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
    _write_bag(bag, [_twist(a) for a in range(0, 60, 5)])
    assert main(['bag', str(bag)]) == 0
    assert '12 messages on /pose_cmd: pass 12' in capsys.readouterr().out
    code = main(['bag', str(bag), '--expected-frame-id', 'world', '--json'])
    lines = capsys.readouterr().out.splitlines()
    assert code == 1 and json.loads(lines[-1])['summary']['counts'] == {
        'reject_invalid': 12}


@pytest.mark.parametrize('argv,match', [
    (['--topic', '/nope'], r'no topic /nope \(topics: .*/pose_cmd'),
    (['--topic', '/other'], 'is std_msgs/msg/String, expected'),
    (['--warn-band', '0.001'], 'warn_band'),
])
def test_bag_errors(tmp_path, capsys, argv, match):
    bag = tmp_path / 'b'
    _write_bag(bag, [_twist(0)])
    assert main(['bag', str(bag), *argv]) == 2
    import re
    assert re.search(match, capsys.readouterr().err)


def test_missing_bag(tmp_path, capsys):
    assert main(['bag', str(tmp_path / 'none')]) == 2
    err = capsys.readouterr().err
    assert err.startswith('fpm-guard: error:') and 'cannot read' in err
