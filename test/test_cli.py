"""The fpm-guard command line: every command and its error paths."""

import functools
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

from fpm_guard.cli import main
from fpm_guard.core import geometry_dir
from helpers import unit_quaternion_matrix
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
    # as given: under colcon test the installed package is on PYTHONPATH
    return dict(os.environ)


def _script():
    """Return the installed ``fpm-guard`` console script.

    Beside the interpreter (a venv), on PATH, or where an ament/colcon
    install puts it (``<prefix>/lib/fpm_guard``, setup.cfg).
    """
    import fpm_guard
    candidates = [Path(sys.executable).parent / 'fpm-guard']
    found = shutil.which('fpm-guard')
    if found:
        candidates.append(Path(found))
    for prefix in Path(fpm_guard.__file__).resolve().parents:
        candidates.append(prefix / 'lib' / 'fpm_guard' / 'fpm-guard')
    for c in candidates:
        if c.is_file():
            return str(c)
    pytest.fail('no fpm-guard console script installed (looked in '
                + ', '.join(map(str, candidates[:3])) + ', ...)')


def test_python_dash_m_runs_in_a_fresh_process(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'fpm_guard', 'info',
                           '--json'], capture_output=True, text=True,
                          cwd=tmp_path, env=_env(), timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['name'] == 'demo-hexapod'


@pytest.mark.parametrize('module', ['fpm_guard.cli', 'fpm_guard.ros.start'])
def test_entry_points_run_one_blas_thread_unless_asked(module):
    """The command line and the node set OPENBLAS_NUM_THREADS before numpy."""
    code = (f'import {module}, os, sys; '
            "print(os.environ.get('OPENBLAS_NUM_THREADS'), "
            "'numpy' in sys.modules)")
    for given, want in ((None, '1'), ('2', '2')):
        env = _env()
        env.pop('OPENBLAS_NUM_THREADS', None)
        if given is not None:
            env['OPENBLAS_NUM_THREADS'] = given
        out = subprocess.run([sys.executable, '-c', code], env=env,
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        threads, numpy_loaded = out.stdout.split()
        assert threads == want
        if module == 'fpm_guard.ros.start':
            assert numpy_loaded == 'False'     # set before numpy loads


def test_installed_console_script():
    script = _script()
    proc = subprocess.run([script,
                           'check', '--pose', '0', '0', '0.3', '0', '0', '0',
                           '1', '--json'], capture_output=True, text=True,
                          env=_env(), timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['rank'] == 6
    bad = subprocess.run([script,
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


# -- limits in the geometry (issue 9): check, segment, trajectory ----------

#: Limits of the test geometries (the demo's joints, home 0.343 m legs).
CLI_LIMITS = {'leg_length': [0.30, 0.40], 'base_joint_angle': 40,
              'platform_joint_angle': 42,
              'position': {'min': [-0.02, -0.02, 0.28],
                           'max': [0.02, 0.02, 0.33]},
              'rotation': 20}


def _geometry(tmp_path, limits, name='g.yaml'):
    """Write the demo geometry with ``limits`` (None: no limits at all)."""
    text = (geometry_dir() / 'demo_hexapod.yaml').read_text()
    if '\nlimits:' in text:                  # the demo's own, dropped
        head, _, tail = text.partition('\nlimits:')
        rest = [ln for ln in tail.splitlines()[1:]
                if ln and not ln.startswith((' ', '#'))]
        text = head + '\n' + '\n'.join(rest) + '\n'
    if limits is not None:
        text += f'limits: {json.dumps(limits)}\n'
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@functools.lru_cache(maxsize=None)
def _demo_points():
    import yaml
    data = yaml.safe_load((geometry_dir() / 'demo_hexapod.yaml').read_text())
    return np.array(data['base_points']), np.array(data['platform_points'])


def _legs(t, q):
    """Leg vectors u_i = t + R a_i - B_i, R from the unit quaternion."""
    base, plat = _demo_points()
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    r = unit_quaternion_matrix((x, y, z, w))
    return np.asarray(t, dtype=float) + plat @ r.T - base, r, w


def _excess(t, q, limits):
    """Code -> (value, bound, how far past the bound), the test's formulas.

    Metres and degrees; the joint axes are the defaults (+z of the base,
    -z of the platform).
    """
    u, r, w = _legs(t, q)
    out = {}
    lo, hi = limits['leg_length']
    for i in range(6):
        d = float(np.linalg.norm(u[i]))
        out[f'leg_length_max:{i + 1}'] = (d, hi, d - hi)
        out[f'leg_length_min:{i + 1}'] = (d, lo, lo - d)
        for side, axis in (('base', np.array([0.0, 0.0, 1.0])),
                           ('platform', r @ [0.0, 0.0, -1.0])):
            v = u[i] if side == 'base' else -u[i]
            a = float(np.degrees(np.arccos(v @ axis / np.linalg.norm(v))))
            bound = limits[f'{side}_joint_angle']
            out[f'{side}_joint_angle:{i + 1}'] = (a, bound, a - bound)
    for k, axis in enumerate('xyz'):
        top, bottom = (limits['position']['max'][k],
                       limits['position']['min'][k])
        out[f'position_max:{axis}'] = (t[k], top, t[k] - top)
        out[f'position_min:{axis}'] = (t[k], bottom, bottom - t[k])
    angle = float(np.degrees(2 * np.arccos(min(1.0, abs(w)))))
    out['rotation'] = (angle, limits['rotation'], angle - limits['rotation'])
    return out


def _tilt(deg, axis=(1.0, 0.0, 0.0)):
    h = np.radians(deg) / 2
    return [float(v) for v in (*(np.sin(h) * np.asarray(axis)), np.cos(h))]


CHECK_POSES = [([0.0, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0]),        # home: inside
               ([0.0, 0.0, 0.345], [0.0, 0.0, 0.0, 1.0]),      # too high
               ([0.0, 0.0, 0.3], _tilt(25.0)),                 # tilted
               ([0.04, -0.03, 0.27], [0.0, 0.0, 0.0, 2.0]),    # off the box
               ([0.01, 0.0, 0.31], _tilt(35.0, (0, 0, 1)))]    # twisted


def test_check_gives_limits_and_leg_lengths(tmp_path, capsys):
    geometry = _geometry(tmp_path, CLI_LIMITS)
    path = tmp_path / 'p.csv'
    path.write_text(''.join(','.join(map(repr, [*t, *q])) + '\n'
                            for t, q in CHECK_POSES))
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--poses',
                       str(path), '--json')
    rows = [json.loads(ln) for ln in out.splitlines()]
    assert code == 0 and len(rows) == len(CHECK_POSES)
    seen = set()
    for (t, q), row in zip(CHECK_POSES, rows):
        u, _, _ = _legs(t, q)
        assert row['leg_lengths'] == pytest.approx(np.linalg.norm(u, axis=1),
                                                   abs=1e-12)
        want = {c: v for c, v in _excess(t, q, CLI_LIMITS).items()
                if v[2] > 0}
        assert all(abs(v[2]) > 1e-6 for v in _excess(t, q,
                                                     CLI_LIMITS).values())
        got = {d['code']: d for d in row['limits']}
        assert set(got) == set(want), (t, q)
        for c, (value, bound, _) in want.items():
            assert got[c]['value'] == pytest.approx(value, abs=1e-9)
            assert got[c]['bound'] == pytest.approx(bound, abs=1e-15)
            seen.add(c.partition(':')[0])
    assert rows[0]['limits'] == []
    assert {'leg_length_max', 'leg_length_min', 'position_max',
            'position_min', 'rotation', 'base_joint_angle',
            'platform_joint_angle'} <= seen
    # text: one line of limits per pose; --fields and --csv
    t, q = CHECK_POSES[1]
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--pose',
                       *map(str, t + q))
    line = next(ln for ln in out.splitlines() if ln.strip().startswith(
        'limits'))
    assert 'position_max:z 0.345 (bound 0.33)' in line
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--pose',
                       *map(str, CHECK_POSES[0][0] + CHECK_POSES[0][1]))
    assert any(ln.split() == ['limits', 'none'] for ln in out.splitlines())
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--poses',
                       str(path), '--json', '--fields', 'limits,line')
    assert [set(json.loads(ln)) for ln in out.splitlines()] == [
        {'line', 'limits'}] * len(CHECK_POSES)
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--poses',
                       str(path), '--csv', '--fields', 'leg_lengths,limits')
    table = out.splitlines()
    assert table[0] == ','.join([f'leg_{i}' for i in range(1, 7)]
                                + ['limits'])
    for (t, q), row in zip(CHECK_POSES, table[1:]):
        cells = row.split(',')
        u, _, _ = _legs(t, q)
        assert [float(c) for c in cells[:6]] == pytest.approx(
            np.linalg.norm(u, axis=1), abs=1e-12)
        want = {c for c, v in _excess(t, q, CLI_LIMITS).items() if v[2] > 0}
        assert set(filter(None, cells[6].split(';'))) == want


def test_check_without_limits_is_as_before(tmp_path, capsys):
    geometry = _geometry(tmp_path, None)
    t, q = CHECK_POSES[1]
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--pose',
                       *map(str, t + q), '--json')
    assert code == 0 and 'limits' not in json.loads(out)
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--pose',
                       *map(str, t + q))
    assert 'limits' not in out
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--pose',
                       *map(str, t + q), '--csv')
    assert 'limits' not in out.splitlines()[0]
    # asked for: nothing is violated where there are no limits
    code, out, _ = run(capsys, 'check', '--geometry', geometry, '--pose',
                       *map(str, t + q), '--json', '--fields', 'limits')
    assert json.loads(out) == {'limits': []}


def _first_past(t0, t1, q0, q1, limits, hi=1.0, samples=257, code=None):
    """First s of the segment where the test's formulas find a limit past.

    Positions and (unnormalized) quaternions are interpolated: for the
    segments here (fixed orientation) that is the guard's segment.  With
    ``code``, that limit only.
    """
    def worst(s):
        t = (1 - s) * np.asarray(t0) + s * np.asarray(t1)
        q = (1 - s) * np.asarray(q0) + s * np.asarray(q1)
        return max(v[2] for c, v in _excess(t, q, limits).items()
                   if code in (None, c))
    s = np.linspace(0.0, hi, samples)
    bad = [v for v in s if worst(v) > 0]
    if not bad:
        return None
    lo, up = max(0.0, bad[0] - hi / (samples - 1)), bad[0]
    for _ in range(50):
        mid = 0.5 * (lo + up)
        lo, up = (lo, mid) if worst(mid) > 0 else (mid, up)
    return up


def test_segment_gives_limit_crossings_and_fraction(tmp_path, capsys):
    geometry = _geometry(tmp_path, CLI_LIMITS)
    home, one = [0.0, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0]
    top = [0.0, 0.0, 0.37]
    code, out, _ = run(capsys, 'segment', '--geometry', geometry, '--json',
                       '--from', *map(str, home + one),
                       '--to', *map(str, top + one))
    obj = json.loads(out)
    exact = _first_past(home, top, one, one, CLI_LIMITS)    # z = 0.33
    assert exact == pytest.approx(3 / 7, abs=1e-9)
    assert exact - 1e-9 <= obj['executable_fraction'] <= exact
    assert obj['stopped_by'] == 'position_max:z'
    codes = {c['code'] for c in obj['limit_crossings']}
    # the legs reach 0.40 further on, by the test's leg lengths
    assert codes == {'position_max:z'} | {
        f'leg_length_max:{i}' for i in range(1, 7)}
    for c in obj['limit_crossings']:
        want = _first_past(home, top, one, one, CLI_LIMITS, code=c['code'])
        assert want >= exact
        assert c['kind'] == 'exit' and c['s'] == pytest.approx(want,
                                                               abs=1e-9)
    # the stroke of leg 1 left and re-entered between admissible ends
    stroke = {'leg_length': [[0.31, 0.6]] + [[0.1, 0.6]] * 5}
    geometry = _geometry(tmp_path, stroke, 'stroke.yaml')
    base, plat = _demo_points()
    c = base[0] - plat[0]
    a, b = [c[0] + 0.05, c[1] - 0.1, 0.3], [c[0] - 0.05, c[1] + 0.1, 0.3]
    code, out, _ = run(capsys, 'segment', '--geometry', geometry, '--json',
                       '--from', *map(str, a + one), '--to', *map(str, b + one))
    obj = json.loads(out)
    # |u_1(s)|^2 = 0.09 + 0.0125 (1 - 2 s)^2, from the test's leg vectors
    for s in (0.0, 0.3, 0.5):
        u, _, _ = _legs((1 - s) * np.array(a) + s * np.array(b), one)
        assert u[0] @ u[0] == pytest.approx(0.09 + 0.0125 * (1 - 2 * s) ** 2)
    d = np.sqrt((0.31 ** 2 - 0.09) / 0.0125)
    assert [(x['code'], x['kind']) for x in obj['limit_crossings']] == [
        ('leg_length_min:1', 'exit'), ('leg_length_min:1', 'entry')]
    assert [x['s'] for x in obj['limit_crossings']] == pytest.approx(
        [(1 - d) / 2, (1 + d) / 2], abs=1e-9)
    assert obj['executable_fraction'] <= (1 - d) / 2
    code, out, _ = run(capsys, 'segment', '--geometry', geometry,
                       '--from', *map(str, a + one), '--to', *map(str, b + one))
    assert 'inside the limits: no' in out
    assert 'leg_length_min:1 exit at s = ' in out
    # without limits: as before
    geometry = _geometry(tmp_path, None, 'none.yaml')
    code, out, _ = run(capsys, 'segment', '--geometry', geometry, '--json',
                       '--from', *map(str, home + one),
                       '--to', *map(str, top + one))
    obj = json.loads(out)
    assert 'executable_fraction' not in obj and 'limit_crossings' not in obj


def test_trajectory_reports_segments_leaving_the_limits(tmp_path, capsys):
    geometry = _geometry(tmp_path, CLI_LIMITS)
    n = 120
    z = 0.3 + 0.045 * np.sin(np.linspace(0.0, 2.0 * np.pi, n))
    one = [0.0, 0.0, 0.0, 1.0]
    poses = [([0.0, 0.0, float(v)], one) for v in z]
    path = tmp_path / 't.csv'
    path.write_text(''.join(','.join(map(repr, [*t, *q])) + '\n'
                            for t, q in poses))
    code, out, _ = run(capsys, 'trajectory', '--geometry', geometry,
                       '--poses', str(path), '--json')
    lines = [json.loads(ln) for ln in out.splitlines()]
    reported, summary = lines[:-1], lines[-1]['summary']
    outside = [max(v[2] for v in _excess(t, q, CLI_LIMITS).values()) > 0
               for t, q in poses]
    # a segment at a fixed orientation leaves the limits where an end
    # does (z is linear, the legs grow with it); none touches a bound
    want = [k for k in range(n - 1) if outside[k] or outside[k + 1]]
    assert [r['segment'] for r in reported] == want and len(want) > 10
    for r in reported:
        k = r['segment']
        (t0, _), (t1, _) = poses[k], poses[k + 1]
        first = _first_past(t0, t1, one, one, CLI_LIMITS, samples=33)
        assert first is not None
        assert first - 1e-9 <= r['executable_fraction'] <= first
        if first > 0:
            assert r['limit_crossings'][0]['kind'] == 'exit'
        assert r['status'] == 'clear' and r['lines'] == [k + 1, k + 2]
    assert summary['limit_segments'] == len(want)
    assert summary['limit_poses'] == sum(outside)
    assert summary['crossing_segments'] == 0 and code == 1
    code, out, _ = run(capsys, 'trajectory', '--geometry', geometry,
                       '--poses', str(path))
    assert 'executable' in out.splitlines()[0]
    assert f'{len(want)} leave the limits, {sum(outside)} poses outside' \
        in out
    # without limits: as before (nothing to report, exit 0)
    geometry = _geometry(tmp_path, None, 'none.yaml')
    code, out, _ = run(capsys, 'trajectory', '--geometry', geometry,
                       '--poses', str(path), '--json')
    lines = [json.loads(ln) for ln in out.splitlines()]
    assert code == 0 and len(lines) == 1
    assert set(lines[0]['summary']) == {
        'poses', 'segments', 'crossing_segments', 'singular_poses',
        'first_singular_line', 'min_abs_det_normalized'}
    code, out, _ = run(capsys, 'trajectory', '--geometry', geometry,
                       '--poses', str(path))
    assert 'executable' not in out and 'limits' not in out
