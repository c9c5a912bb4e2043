"""The fpm-guard command line: every command and its error paths."""

import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

from fpm_guard.cli import main
from fpm_guard.core import geometry_dir
import numpy as np
import pytest


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_check_one_pose_json(capsys):
    code, out, err = run(capsys, 'check', '--pose', '0', '0', '0.3',
                         '0', '0', '0', '1', '--json')
    assert code == 0 and err == ''
    obj = json.loads(out)
    for key in ('det_j', 'det_normalized', 'distance', 'polynomial',
                'gradient', 'rodrigues', 'leg_lengths', 'mechanism_type',
                'rank', 'conditions', 'twist'):
        assert key in obj
    assert len(obj['gradient']) == 6 and len(obj['leg_lengths']) == 6
    assert obj['mechanism_type'] == '6-6' and obj['rank'] == 6
    assert obj['twist'] is None


def test_check_singular_pose_has_twist(capsys):
    h = np.sin(np.radians(45))
    code, out, _ = run(capsys, 'check', '--json', '--pose', '-1.2e-05', '0',
                       '0.3', '0', '0', str(h), str(h))
    obj = json.loads(out)
    assert code == 0 and obj['position'][0] == -1.2e-05
    assert obj['rank'] == 5 and len(obj['twist']) == 6


def test_check_text_output(capsys):
    code, out, _ = run(capsys, 'check', '--pose', '0', '0', '0.3', '0', '0',
                       '0', '1')
    assert code == 0 and 'det_normalized' in out and 'rank' in out


def test_check_poses_jsonl_and_csv(tmp_path, capsys):
    jl = tmp_path / 'poses.jsonl'
    jl.write_text('\n'.join(json.dumps({'position': [0, 0, z],
                                        'orientation': [0, 0, 0, 1]})
                            for z in (0.25, 0.3, 0.35)) + '\n')
    code, out, _ = run(capsys, 'check', '--poses', str(jl), '--json')
    lines = out.strip().splitlines()
    assert code == 0 and len(lines) == 3
    assert all(json.loads(ln)['rank'] == 6 for ln in lines)
    csv = tmp_path / 'poses.csv'
    csv.write_text('x,y,z,qx,qy,qz,qw\n0,0,0.3,0,0,0,1\n0.01,0,0.3,0,0,0.1,1\n')
    code, out, _ = run(capsys, 'check', '--poses', str(csv), '--json')
    assert code == 0 and len(out.strip().splitlines()) == 2


def test_segment_command(capsys):
    a = np.sin(np.radians(50)), np.cos(np.radians(50))
    code, out, _ = run(capsys, 'segment', '--json', '--from', '0', '0', '0.3',
                       '0', '0', '0', '1', '--to', '0', '0', '0.3', '0', '0',
                       str(a[0]), str(a[1]))
    obj = json.loads(out)
    assert code == 0 and len(obj['coefficients']) == 10
    assert len(obj['crossings']) == 1
    assert obj['crossings'][0] == pytest.approx(
        np.tan(np.radians(45)) / np.tan(np.radians(50)), abs=1e-9)
    assert obj['min_abs_det_normalized'] < 1e-9


def test_polynomial_command_reproduces_n(capsys):
    code, out, _ = run(capsys, 'polynomial', '--json')
    obj = json.loads(out)
    assert code == 0 and obj['count'] == len(obj['terms']) > 0
    assert obj['degrees'] == {'position': 3, 'rodrigues': 6, 'total': 9}
    t, x = np.array([0.01, -0.02, 0.3]), np.array([0.1, 0.05, -0.2])
    value = sum(term['coefficient'] * np.prod(
        np.concatenate([t, x]) ** np.array(term['exponents']))
        for term in obj['terms'])
    _, out, _ = run(capsys, 'check', '--json', '--pose', *map(str, t),
                    *map(str, np.append(x, 1.0)))
    assert value == pytest.approx(json.loads(out)['polynomial'], rel=1e-9)


def test_info_command(capsys):
    code, out, _ = run(capsys, 'info', '--json')
    obj = json.loads(out)
    assert code == 0 and obj['mechanism_type'] == '6-6'
    code, out, _ = run(capsys, 'info', '--geometry',
                       str(geometry_dir() / 'hexapod_6_4.yaml'), '--json')
    assert json.loads(out)['mechanism_type'] == '6-4'


@pytest.mark.parametrize('content,match', [
    (None, 'cannot read'),
    ('base_points: [[0, 0\n', r'bad\.yaml:\d+: invalid YAML'),
    ('base_points: [[0, 0, 0]]\nplatform_points: [[0, 0, 0]]\n',
     r'base_points: expected shape \(6, 3\)'),
    ('base_points: [[0.2, 0, 0], [0.1, 0, 0], [0, 0, 0], [-0.1, 0, 0], '
     '[-0.2, 0, 0], [0.3, 0, 0]]\nplatform_points: [[0.1, 0.1, 0], '
     '[-0.1, 0.1, 0], [0, -0.1, 0], [0.05, 0, 0], [-0.05, 0.02, 0], '
     '[0.02, 0.08, 0]]\nhome: {position: [0, 0, 0.3]}\n',
     'architecture singularity'),
])
def test_geometry_errors(tmp_path, capsys, content, match):
    f = tmp_path / 'bad.yaml'
    if content is not None:
        f.write_text(content)
    code, out, err = run(capsys, 'info', '--geometry', str(f))
    assert code == 2 and out == ''
    assert err.startswith('fpm-guard: error: ') and len(err.splitlines()) == 1
    assert __import__('re').search(match, err)


@pytest.mark.parametrize('content,match', [
    ('{"position": [0, 0, 0.3], "orientation": [0, 0, 0, 1]}\n{"position": '
     '[0, 0]}\n', r'poses\.txt:2: expected'),
    ('{"position": [0, 0, 0.3], "orientation": [0, 0, 0, 1]}\n{oops\n',
     r'poses\.txt:2: invalid JSON'),
    ('0,0,0.3,0,0,0,1\n0,0,0.3,0,0,1\n', r'poses\.txt:2: expected 7 numbers'),
    ('0,0,0.3,0,0,0,1\n0,0,0.3,0,0,0,0\n', r'poses\.txt:2: .*non-zero'),
    ('0,0,0.3,0,0,0,1\n0,0,0.3,0,0,1,0\n', r'poses\.txt:2: .*half turn'),
    ('0,0,0.3,0,0,0,1\n0,nan,0.3,0,0,0,1\n', r'poses\.txt:2: .*finite'),
])
def test_pose_file_errors(tmp_path, capsys, content, match):
    f = tmp_path / 'poses.txt'
    f.write_text(content)
    code, _, err = run(capsys, 'check', '--poses', str(f), '--json')
    assert code == 2 and len(err.splitlines()) == 1
    assert __import__('re').search(match, err)


def test_bad_command_line_pose(capsys):
    code, _, err = run(capsys, 'check', '--pose', '0', '0', '0.3', '0', '0',
                       '0', '0')
    assert code == 2 and 'non-zero' in err
    # argparse's errors too are one line and status 2 (no usage block)
    code, _, err = run(capsys, 'check', '--pose', '0', 'x', '0.3', '0', '0',
                       '0', '1')
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith('fpm-guard: error: fpm-guard check: argument '
                          "--pose: expected a number, got 'x'")


def _env():
    env = dict(os.environ)
    env.pop('PYTHONPATH', None)
    return env


def test_python_dash_m_runs_in_a_fresh_process(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'fpm_guard', 'info',
                           '--json'], capture_output=True, text=True,
                          cwd=tmp_path, env=_env(), timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['name'] == 'demo-hexapod'


def test_installed_console_script():
    script = Path(sys.executable).parent / 'fpm-guard'
    assert script.exists() or shutil.which('fpm-guard')
    proc = subprocess.run([str(script) if script.exists() else 'fpm-guard',
                           'check', '--pose', '0', '0', '0.3', '0', '0', '0',
                           '1', '--json'], capture_output=True, text=True,
                          env=_env(), timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['rank'] == 6
    bad = subprocess.run([str(script) if script.exists() else 'fpm-guard',
                          'info', '--geometry', '/nonexistent.yaml'],
                         capture_output=True, text=True, env=_env(),
                         timeout=60)
    assert bad.returncode == 2 and 'Traceback' not in bad.stderr


def test_trajectory_command(tmp_path, capsys):
    f = tmp_path / 'traj.csv'
    rows = ['x,y,z,qx,qy,qz,qw']
    for deg in (0, 30, 60, 100, 60):
        h = np.radians(deg) / 2
        rows.append(f'0,0,0.3,0,0,{np.sin(h)},{np.cos(h)}')
    f.write_text('\n'.join(rows) + '\n')
    code, out, _ = run(capsys, 'trajectory', '--poses', str(f), '--json')
    lines = [json.loads(ln) for ln in out.strip().splitlines()]
    assert code == 1                              # it crosses the locus
    segments, summary = lines[:-1], lines[-1]['summary']
    # only the segments that cross or touch are reported
    assert [s['segment'] for s in segments] == [2, 3]
    assert [len(s['crossings']) for s in segments] == [1, 1]
    assert segments[0]['lines'] == [4, 5]
    assert segments[0]['end']['orientation'][2] == pytest.approx(
        np.sin(np.radians(50)))
    assert summary['crossing_segments'] == 2 and summary['poses'] == 5
    f.write_text('\n'.join(rows[:4]) + '\n')       # 0, 30, 60 deg: clear
    code, out, _ = run(capsys, 'trajectory', '--poses', str(f))
    assert code == 0 and '0 cross det J = 0' in out
    f.write_text(rows[0] + '\n0,0,0.3,0,0,0,1\n0,0,0.3,0,0,0,0\n')
    code, _, err = run(capsys, 'trajectory', '--poses', str(f))
    assert code == 2 and 'traj.csv:3' in err


def test_locus_slice_on_the_locus_and_svg_escaping(tmp_path, capsys):
    # Fichter's singularity: a quarter turn about z is singular everywhere
    h = str(np.sin(np.radians(45)))
    code, out, _ = run(capsys, 'locus', '--orientation', '0', '0', h, h,
                       '--resolution', '21', '--json')
    obj = json.loads(out)
    assert code == 0 and obj['on_locus'] and obj['count'] == 0
    geometry = tmp_path / 'g.yaml'
    geometry.write_text((geometry_dir() / 'demo_hexapod.yaml').read_text()
                        .replace('name: demo-hexapod',
                                 'name: "</text><script>x</script>"'))
    drawing = tmp_path / 's.svg'
    code, out, _ = run(capsys, 'locus', '--geometry', str(geometry), '--svg',
                       str(drawing), '--resolution', '11')
    assert code == 0 and '<script>' not in drawing.read_text()
    assert '&lt;/text&gt;&lt;script&gt;' in drawing.read_text()


class _ClosedPipe:
    def write(self, text):
        raise BrokenPipeError(32, 'Broken pipe')


def test_broken_pipe_is_quiet(tmp_path, capsys):
    assert main(['info'], _ClosedPipe()) == 0
    assert capsys.readouterr().err == ''
    # through a real pipe: 100 kB of JSON into `head -c 10`
    proc = subprocess.run(
        f'"{sys.executable}" -m fpm_guard locus --resolution 801 '
        '--orientation 0.342 0 0 0.94 --z 0 --json | head -c 10',
        shell=True, capture_output=True, text=True, cwd=tmp_path,
        env=_env(), timeout=60)
    assert proc.stdout == '{"z": 0.0,' and proc.stderr == ''
