"""Hostile input for every command: one line, exit status 2, no traceback.

Every command (check, segment, trajectory, locus, bag, polynomial, info)
is fed malformed geometry files, pose files (CSV and JSON lines) and
arguments, explicit cases first (each pinned to its message), then
hypothesis-generated ones.  The contract checked on every run:

* exit status 0 or 1 for valid input, with nothing on stderr (numpy's
  RuntimeWarnings are turned into errors here, so that a warning a
  terminal would show fails the test), and strict JSON on stdout with
  ``--json``;
* exit status 2 for bad input, with exactly one line on stderr starting
  ``fpm-guard: error:``, and never the last-resort ``internal error``
  (every known class of bad input has a message of its own);
* never a ``Traceback``.

``cli.main`` runs in process; three cases go through ``python -m
fpm_guard`` to show that a real terminal sees no traceback either.  The
hypothesis tests are derandomized (the same examples every run);
``FPM_FUZZ_EXAMPLES=2000`` explores further with fresh ones.
"""

import contextlib
import io
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import warnings

from fpm_guard import cli
from fpm_guard.core import default_geometry_path
from fpm_guard.core import Mechanism
from hypothesis import given
from hypothesis import HealthCheck
from hypothesis import settings
from hypothesis import strategies as st
import pytest
import yaml

DEMO = default_geometry_path().read_text()
DEMO_DATA = yaml.safe_load(DEMO)
COMMANDS = ('check', 'segment', 'trajectory', 'locus', 'bag', 'polynomial',
            'info')
POSE = ['0', '0', '0.3', '0', '0', '0', '1']
POSE_2 = ['0.01', '0', '0.3', '0', '0', '0.2', '0.98']
ERROR = 'fpm-guard: error: '

_EXAMPLES = os.environ.get('FPM_FUZZ_EXAMPLES')


def fuzz(examples):
    """Hypothesis settings: bounded, no deadline, the same examples."""
    return settings(max_examples=int(_EXAMPLES or examples), deadline=None,
                    derandomize=not _EXAMPLES, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.data_too_large])


@pytest.fixture(scope='module')
def scratch():
    """Give a folder for the files of the whole module."""
    with tempfile.TemporaryDirectory(prefix='fpm_fuzz_') as d:
        yield Path(d)


@pytest.fixture(scope='module')
def demo_cached():
    """Load the bundled demo once (building a mechanism takes ~0.1 s).

    Only ``--geometry`` absent is served from the cache; any file given
    is loaded for real.
    """
    demo = Mechanism.from_file()
    load = Mechanism.from_file.__func__

    def from_file(cls, path=None):
        return demo if path is None else load(cls, path)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Mechanism, 'from_file', classmethod(from_file))
        yield demo


def run(argv, codes=(0, 1, 2)):
    """Run ``cli.main`` in process; check the contract; return the result."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter('error', RuntimeWarning)
        code = cli.main(argv, out)
    out, err = out.getvalue(), err.getvalue()
    where = f'argv {argv!r}: status {code}, stderr {err!r}'
    assert code in codes, where
    assert 'Traceback' not in out and 'Traceback' not in err, where
    if code == 2:
        assert err.startswith(ERROR) and len(err.splitlines()) == 1, where
        assert err.endswith('\n') and 'internal error' not in err, where
    else:
        assert err == '', where
        if '--json' in argv:
            for line in out.splitlines():
                json.loads(line, parse_constant=_refuse)
    return code, out, err


def _refuse(name):
    raise AssertionError(f'non-strict JSON: {name}')


def _argv(command, geometry=None, poses=None):
    """Return a valid command line for ``command`` and its files."""
    argv = {'check': ['check', '--pose', *POSE],
            'segment': ['segment', '--from', *POSE, '--to', *POSE_2],
            'trajectory': ['trajectory', '--poses', str(poses)],
            'locus': ['locus', '--resolution', '5'],
            'bag': ['bag', '/nonexistent/bag'],
            'polynomial': ['polynomial'],
            'info': ['info']}[command]
    return argv + (['--geometry', str(geometry)] if geometry else [])


@pytest.fixture(scope='module')
def poses_ok(scratch):
    f = scratch / 'ok.csv'
    f.write_text('x,y,z,qx,qy,qz,qw\n0,0,0.3,0,0,0,1\n0,0,0.31,0,0,0.1,1\n')
    return f


def _demo(old, new):
    assert old in DEMO
    return DEMO.replace(old, new, 1)


BIG = '1' + '0' * 400
GEOMETRY_CASES = [
    # (file content, the message it must give)
    (_demo('demo-hexapod', 'd\xe9mo').encode('latin-1'),
     r'g\.yaml:5: not UTF-8 text \(byte 0xe9\)'),
    (b'\xff\xfe\x00\x01', r'g\.yaml:1: not UTF-8 text'),
    (_demo('units: m', 'units: [m]'),
     'units: expected one of m, cm, mm, got a list of 1 items'),
    (_demo('units: m', 'units: {m: 1}'), 'units: expected one of'),
    (_demo('units: m', 'units: km'), "units: expected one of .*got 'km'"),
    (_demo('characteristic_length: 0.15', 'characteristic_length: 1e-300'),
     r'characteristic_length: expected 1e-06 to 1e\+06 times the size'),
    (_demo('characteristic_length: 0.15', 'characteristic_length: 1.0e+300'),
     r'characteristic_length: expected 1e-06 to 1e\+06 times the size'),
    (_demo('characteristic_length: 0.15', 'characteristic_length: -1.0'),
     'characteristic_length: expected a positive number'),
    (_demo('characteristic_length: 0.15', 'characteristic_length: .nan'),
     'characteristic_length: expected a positive number'),
    (_demo('characteristic_length: 0.15', 'characteristic_length: yes'),
     'characteristic_length: expected a number, got True'),
    (_demo('characteristic_length: 0.15', 'characteristic_length: 2020-01-01'),
     'characteristic_length: expected a number, got datetime'),
    (_demo('characteristic_length: 0.15', f'characteristic_length: {BIG}'),
     'characteristic_length: number too large, got an integer of about 400'),
    (_demo('0.246202, -0.043412', f'{BIG}, -0.043412'),
     r'base_points\[0\]\[0\]: number too large'),
    (_demo('0.246202, -0.043412', '1.0e+150, -0.043412'),
     r'base_points: expected \|coordinate\| <= 1e\+06 m, got 1e\+150 m'),
    (_demo('0.096418, -0.114907', '-1.0e+7, -0.114907'),
     r'platform_points: expected \|coordinate\| <= 1e\+06 m'),
    (_demo('0.246202, -0.043412', '.inf, -0.043412'),
     'base_points: expected finite numbers'),
    (_demo('0.246202, -0.043412', 'true, -0.043412'),
     r'base_points\[0\]\[0\]: expected a number, got True'),
    (_demo('[0.246202, -0.043412, 0.000000]', '[1, 2]'),
     r'base_points: expected shape \(6, 3\) .*got row 1'),
    (_demo('[0.246202, -0.043412, 0.000000]', 'abc'),
     r'base_points: expected shape \(6, 3\)'),
    (_demo('position: [0.0, 0.0, 0.30]', f'position: [0.0, 0.0, {BIG}]'),
     r'home\.position\[2\]: number too large'),
    (_demo('position: [0.0, 0.0, 0.30]', 'position: [0.0, 0.0, 1.0e+9]'),
     r'home\.position: expected \|coordinate\| <= 1e\+06 m'),
    (_demo('position: [0.0, 0.0, 0.30]', 'position: 3'),
     r'home\.position: expected a list of 3 numbers, got 3'),
    (_demo('orientation: [0.0, 0.0, 0.0, 1.0]', f'orientation: [0, 0, 0, '
                                                f'{BIG}]'),
     r'home\.orientation\[3\]: number too large'),
    (_demo('orientation: [0.0, 0.0, 0.0, 1.0]', 'orientation: [0, 0, 0, 0]'),
     'non-zero orientation quaternion'),
    (_demo('  position: [0.0, 0.0, 0.30]', '  pos: [0.0, 0.0, 0.30]'),
     "home: unknown key 'pos'"),
    ('base_points: []\nplatform_points: []\nhome: 3\n',
     'home: expected a mapping'),
    (_demo('name: demo-hexapod', 'name: [1, 2]'),
     'name: expected a string, got a list of 2 items'),
    (_demo('name: demo-hexapod', 'name: "a\\nb"'),
     'name: expected printable text'),
    (_demo('name: demo-hexapod', 'name: ' + 'x' * 300),
     'name: expected printable text of at most 200'),
    (DEMO + '\n1: 2\n', 'unknown key 1'),
    (DEMO + '\n? [a]\n: 1\n', r'g\.yaml:\d+: invalid YAML: found unhashable'),
    ('base_points: ' + '[' * 5000 + ']' * 5000 + '\n',
     'invalid YAML: nested deeper than 32 levels'),
    ('base_points: ' + '1' * 5000 + '\n', 'invalid YAML: Exceeds the limit'),
    (DEMO + '#' * 1_000_001, 'larger than 1000000 bytes'),
    (DEMO + '\x00', 'invalid YAML: unacceptable character'),
    ('base_points: !!python/object:os.system [ls]\n', 'invalid YAML'),
    ('', 'expected a mapping with base_points'),
    ('- 1\n- 2\n', 'expected a mapping with base_points'),
    ('base_points: &a [[1, 2, 3], [1, 2, 3], [1, 2, 3], [1, 2, 3], '
     '[1, 2, 3], [1, 2, 3]]\nplatform_points: *a\n',
     'the joint centres lie within 0 m of their centroids'),
    ('base_points: ' + str([[1e-9 * i, 1e-9 * (i % 2), 0]
                            for i in range(6)]) +
     '\nplatform_points: ' + str([[1e-9 * i, 0, 0] for i in range(6)]),
     r'within [\d.e+-]+ m of their centroids, less than 1e-06 m'),
    # a billion laughs: aliases nine deep, refused without expanding them
    ('a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\n'
     + ''.join(f'{c}: &{c} [{", ".join([f"*{p}"] * 9)}]\n'
               for p, c in zip('abcdefgh', 'bcdefghi'))
     + 'base_points: [*i, *i, *i, *i, *i, *i]\nplatform_points: *i\n',
     "unknown key 'a'"),
    ('base_points: &i [' + ', '.join(['[0, 0, 0]'] * 6) + ']\n'
     'platform_points: [*i, *i, *i, *i, *i, *i]\n',
     r'platform_points: expected shape \(6, 3\) .*got row 1 a list of 6'),
]


@pytest.mark.parametrize('content,match', GEOMETRY_CASES)
def test_bad_geometry_files_every_command(scratch, poses_ok, content,
                                          match):
    f = scratch / 'g.yaml'
    f.write_bytes(content if isinstance(content, bytes) else
                  content.encode())
    messages = set()
    for command in COMMANDS:
        _, out, err = run(_argv(command, f, poses_ok), codes=(2,))
        assert re.search(match, err), err
        messages.add(err)
    assert len(messages) == 1            # the same message for every command


def test_geometry_that_is_not_a_file(scratch):
    for path, match in [(scratch, 'cannot read: Is a directory'),
                        (scratch / 'none.yaml', 'cannot read: No such file'),
                        ('/dev/zero', 'not a regular file'),
                        ('a\x00b', 'cannot read: embedded null byte')]:
        _, _, err = run(['info', '--geometry', str(path)], codes=(2,))
        assert re.search(match, err), err


def test_a_fifo_as_geometry_is_refused_at_once(scratch):
    """Opening a FIFO for reading would wait for a writer forever."""
    fifo = scratch / 'fifo.yaml'
    os.mkfifo(fifo)
    _, _, err = run(['info', '--geometry', str(fifo)], codes=(2,))
    assert 'not a regular file' in err


NOT_UTF8 = b'0,0,0.3,0,0,0,1\n\xe9,1\n'
POSE_CASES = [
    # (file content, the message it must give)
    (NOT_UTF8, r'p\.txt:2: not UTF-8 text \(byte 0xe9 at column 1\)'),
    (b'\xff\xfe0,0\n', r'p\.txt:1: not UTF-8 text'),
    ('{"position": ' + '[' * 40 + ']' * 40 + '}\n',
     r'p\.txt:1: JSON nested deeper than 16 levels'),
    ('{"position": ' + '[' * 40000 + '\n', r'p\.txt:1: JSON nested deeper'),
    ('{"position": "' + 'x' * 70000 + '"}\n',
     r'p\.txt:1: line longer than 65536 bytes'),
    ('a' * 200000 + '\n0,0,0.3,0,0,0,1\n', r'p\.txt:1: line longer than'),
    (f'{{"position": [0, 0, {BIG}], "orientation": [0, 0, 0, 1]}}\n',
     r'p\.txt:1: .*position: number too large'),
    ('{"position": [0, 0, ' + '1' * 5000 + '], "orientation": [0, 0, 0, 1]}\n',
     r'p\.txt:1: invalid JSON: Exceeds the limit'),
    ('{"position": "0.3", "orientation": [0, 0, 0, 1]}\n',
     r'p\.txt:1: expected \{"position".*position: expected a list of 3'),
    ('{"position": [0, 0, true], "orientation": [0, 0, 0, 1]}\n',
     r'p\.txt:1: .*position: expected a list of 3 numbers'),
    ('{"position": [0, 0, 0.3], "orientation": [0, 0, 0, 1]}\n[1, 2]\n',
     r'p\.txt:2: expected \{"position".*got a JSON list'),
    ('{"position": [0, 0, 0.3], "orientation": [0, 0, 0, 1]}\n{oops\n',
     r'p\.txt:2: invalid JSON'),
    ('{"position": [0, 0, NaN], "orientation": [0, 0, 0, 1]}\n',
     r'p\.txt:1: position: expected finite'),
    ('0,0,0.3,0,0,0,1\n0,0,1e300,0,0,0,1\n', r'p\.txt:2: position .* out of '
     'range'),
    ('0,0,0.3,0,0,0,1\n0,0,1e150,0,0,0,1\n', r'p\.txt:2: position .* out of '
     'range'),
    (f'0,0,{BIG},0,0,0,1\n', r'p\.txt:1: position: expected finite'),
    ('0.149784,0.071495,0,0,0,0,1\n',
     r'p\.txt:1: leg 1 has zero length at the commanded pose'),
    ('0,0,0.3,0,0,0,1\n0,0,0.3,0,0,0,1\x00\n',
     # Python 3.10's csv refuses a NUL itself, 3.11 reads it as text
     r'p\.txt:2: (expected 7 numbers .*\\x00|invalid CSV: line contains '
     r'NUL)'),
    ('0,0,0.3,0,0,0,1\n0,0,0.3,0,0,1e309,1\n',
     r'p\.txt:2: Expected a finite orientation'),
    ('0,0,0.3,0,0,0,1\n0,0,0.3,0,0,0,1e-320\n', r'p\.txt:2: .*non-zero'),
    ('0,0,0.3,0,0,0,1\n"0,0\n', r'p\.txt:2: expected 7 numbers'),
    ('0,0,0.3,0,0,0,1\n0,0,0.3,0,0,0,1\r0,0\n', r'p\.txt:2: invalid CSV'),
    ('x,y,z,qx,qy,qz,qw\nx,y,z,qx,qy,qz,qw\n', r'p\.txt:2: expected 7'),
    ('', r'p\.txt: no poses'),
    ('# only a comment\n\n', r'p\.txt: no poses'),
    ('x,y,z,qx,qy,qz,qw\n', r'p\.txt: no poses'),
]


@pytest.mark.parametrize('content,match', POSE_CASES)
@pytest.mark.parametrize('command', ['check', 'trajectory'])
def test_bad_pose_files(scratch, demo_cached, command, content, match):
    f = scratch / 'p.txt'
    f.write_bytes(content if isinstance(content, bytes) else
                  content.encode())
    _, _, err = run([command, '--poses', str(f), '--json'], codes=(2,))
    assert re.search(match, err), err


@pytest.mark.parametrize('content,count', [
    ('\ufeff0,0,0.3,0,0,0,1\n', 1),                       # byte-order mark
    ('# comment\nx,y,z,qx,qy,qz,qw\n0,0,0.3,0,0,0,1\n', 1),  # header after it
    ('# c\n{"position": [0, 0, 0.3], "orientation": [0, 0, 0, 1]}\n', 1),
    ('0,0,0.3,0,0,0,1\r\n0,0,0.31,0,0,0,1\r\n', 2),          # CRLF
])
def test_pose_file_variants_accepted(scratch, demo_cached, content, count):
    f = scratch / 'v.txt'
    f.write_bytes(content.encode())
    _, out, _ = run(['check', '--poses', str(f), '--json'], codes=(0,))
    assert len(out.splitlines()) == count


ARG_CASES = [
    (['locus', '--resolution', '20000'],
     r'--resolution: resolution must be >= 2 and <= 2001'),
    (['locus', '--resolution', '3000'], '<= 2001'),
    (['locus', '--resolution', '1'], 'resolution must be >= 2'),
    (['locus', '--resolution', '-5'], "got '-5'"),
    (['locus', '--resolution', '2.5'], 'expected an integer'),
    (['locus', '--resolution', BIG], 'resolution must be >= 2'),
    (['locus', '--resolution', '1' * 5000], 'expected an integer'),
    (['locus', '--extent', 'inf'], '--extent: expected a finite number'),
    (['locus', '--extent', '1e300'], r'extent must be <= 1e\+06 m'),
    (['locus', '--extent', '0'], 'extent must be > 0'),
    (['locus', '--z', 'nan'], '--z: expected a finite number'),
    (['locus', '--z', '-1e300'], 'height must be finite and within'),
    (['locus', '--orientation', '0', '0', '0', '0'], 'non-zero'),
    (['locus', '--orientation', '1', '0', '0', '0'], 'half turn'),
    (['locus', '--svg', '/nonexistent/dir/x.svg'], 'cannot write'),
    (['check', '--pose', '0', 'x', '0.3', '0', '0', '0', '1'],
     r"check: argument --pose: expected a number, got 'x'"),
    (['check', '--pose', '0', '0', '0.3'], 'expected 7 arguments'),
    (['check', '--pose', *POSE, '--poses', 'f'], 'not allowed with'),
    (['check'], 'one of the arguments --pose --poses is required'),
    (['check', '--pose', '0', '0', '1e300', '0', '0', '0', '1'],
     r'--pose: position .* out of range'),
    (['check', '--pose', '0', '0', BIG, '0', '0', '0', '1'],
     '--pose: expected a finite number'),
    (['check', '--pose', '0.149784', '0.071495', '0', '0', '0', '0', '1'],
     '--pose: leg 1 has zero length'),
    (['check', '--pose', '0', '0', '0.3', '0', '0', '0', '0'],
     '--pose: .*non-zero'),
    (['check', '--poses', '/nonexistent'], 'cannot read: No such file'),
    (['check', '--poses', '/'], 'cannot read: Is a directory'),
    (['check', '--poses', 'a\x00b'], 'cannot read: embedded null byte'),
    (['check', '--poses', '/dev/null'], 'no poses'),
    (['check', '--poses', 'a\udcffb'], r'a\\udcffb: cannot read'),
    (['segment', '--from', *POSE, '--to', '0', '0', '1e300', '0', '0', '0',
      '1'], '--to: position .* out of range'),
    (['segment', '--from', '0', '0', '0.3', '1', '0', '0', '0', '--to',
      *POSE], '--from: .*half turn'),
    (['segment', '--from', *POSE], 'the following arguments are required'),
    (['trajectory'], 'the following arguments are required: --poses'),
    (['polynomial', '--tolerance', 'nan'], 'expected a finite number'),
    (['polynomial', '--tolerance', '-1'], r'--tolerance must be in \[0, 1\)'),
    (['polynomial', '--tolerance', '2'], r'--tolerance must be in \[0, 1\)'),
    (['bag', '/nonexistent'], 'cannot read the bag'),
    (['bag', '/nonexistent', '--metric', 'x'], "invalid choice: 'x'"),
    (['bag', '/nonexistent', '--mode', 'x'], '--mode: invalid choice'),
    (['bag', '/nonexistent', '--on-reject', 'x'], '--on-reject: invalid'),
    (['bag', '/nonexistent', '--reject-band', 'nan'], 'expected a finite'),
    (['bag', '/nonexistent', '--warn-band', '0.001'], 'warn_band'),
    (['bag', '/nonexistent', '--leave-factor', '0.5'], 'leave_factor'),
    (['bag'], 'the following arguments are required: bag'),
    (['info', '--bogus'], 'unrecognized arguments: --bogus'),
    (['info', '--geometry'], 'expected one argument'),
    ([], 'the following arguments are required: COMMAND'),
    (['nope'], "invalid choice: 'nope'"),
    (['info', '\n\x85\u2028'], r'unrecognized arguments: \\n\\x85\\u2028'),
]


@pytest.mark.parametrize('argv,match', ARG_CASES)
def test_bad_arguments(demo_cached, argv, match):
    _, _, err = run(argv, codes=(2,))
    assert re.search(match, err), err


@pytest.mark.parametrize('command', COMMANDS)
def test_help_states_the_limits(command, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main([command, '--help'])
    out = capsys.readouterr().out
    assert exc.value.code == 0
    assert 'limits:' in out and '1,000,000 bytes' in out
    assert '65,536 bytes' in out and '2001' in out


def test_bag_files_that_are_not_bags(scratch, demo_cached):
    pytest.importorskip('rosbags')
    folder = scratch / 'fakebag'
    folder.mkdir()
    (folder / 'metadata.yaml').write_text('rosbag2_bagfile_information: [\n')
    junk = scratch / 'junk.mcap'
    junk.write_bytes(b'\x89MCAP0\r\n' + os.urandom(64))
    db = scratch / 'junk.db3'
    db.write_bytes(b'SQLite format 3\x00' + b'\x00' * 100)
    for path in (folder, junk, db, scratch / 'g.yaml'):
        _, _, err = run(['bag', str(path)], codes=(2,))
        assert 'cannot read the bag' in err, err


# -- hypothesis -----------------------------------------------------------
_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1.0, 1.0),
    st.integers(-10 ** 420, 10 ** 420),
    st.sampled_from([0, -0.0, 1e-300, 5e-324, 1e-7, 1e6, 1.0000001e6, 1e150,
                     10 ** 401, '1e-3', '.5', 'nan', 'inf', '0x1F']))
_scalars = st.one_of(_numbers, st.booleans(), st.none(),
                     st.text(st.characters(blacklist_categories=('Cs',)),
                             max_size=12),
                     st.sampled_from(['m', 'cm', 'mm', 'km', '', 'M']))
_values = st.recursive(
    _scalars, lambda inner: st.one_of(
        st.lists(inner, max_size=7),
        st.dictionaries(st.sampled_from(['position', 'orientation', 'x']),
                        inner, max_size=3)),
    max_leaves=24)
_rows = st.lists(st.lists(st.floats(-2.0, 2.0) | _numbers, min_size=3,
                          max_size=3), min_size=6, max_size=6)
_geometry_keys = ['name', 'units', 'base_points', 'platform_points', 'home',
                  'characteristic_length', 'home.position',
                  'home.orientation', 'extra']


@fuzz(60)
@given(changes=st.lists(st.tuples(st.sampled_from(_geometry_keys),
                                  _values | _rows), min_size=1, max_size=3),
       command=st.sampled_from(COMMANDS))
def test_fuzz_geometry_values(scratch, poses_ok, changes, command):
    data = json.loads(json.dumps(DEMO_DATA))
    for key, value in changes:
        if key.startswith('home.'):
            if isinstance(data.get('home'), dict):
                data['home'][key[5:]] = value
        else:
            data[key] = value
    f = scratch / 'fuzz.yaml'
    f.write_text(yaml.safe_dump(data))
    run(_argv(command, f, poses_ok))


@fuzz(40)
@given(edits=st.lists(st.tuples(st.integers(0, len(DEMO)),
                                st.binary(min_size=0, max_size=3),
                                st.integers(0, 3)), min_size=1, max_size=4))
def test_fuzz_geometry_bytes(scratch, edits):
    raw = bytearray(DEMO.encode())
    for at, insert, cut in edits:
        raw[at:at + cut] = insert
    f = scratch / 'bytes.yaml'
    f.write_bytes(bytes(raw))
    run(['info', '--geometry', str(f), '--json'])


_cell = st.one_of(
    st.floats(-1.0, 1.0).map(repr), _numbers.map(str),
    st.text(st.characters(blacklist_categories=('Cs',)), max_size=6))
_csv_line = st.lists(_cell, min_size=0, max_size=9).map(','.join)
_json_value = st.recursive(
    st.one_of(st.floats(-1.0, 1.0), _numbers.filter(
        lambda v: not isinstance(v, str)), st.booleans(), st.none(),
        st.text(max_size=4)),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(
        st.text(max_size=3), inner, max_size=3), max_leaves=20)
_json_line = st.fixed_dictionaries(
    {}, optional={'position': _json_value | st.lists(st.floats(-0.5, 0.5),
                                                     min_size=3, max_size=3),
                  'orientation': _json_value | st.lists(
                      st.floats(-1.0, 1.0), min_size=4, max_size=4)}).map(
    lambda d: json.dumps(d, allow_nan=True))
_good_line = st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05),
                       st.floats(0.2, 0.4), st.floats(-0.3, 0.3)).map(
    lambda v: f'{v[0]!r},{v[1]!r},{v[2]!r},0,0,{v[3]!r},1')


@fuzz(80)
@given(lines=st.lists(st.one_of(_good_line, _good_line, _csv_line,
                                _json_line, st.binary(max_size=12).map(
                                    lambda b: b.decode('latin-1'))),
                      min_size=0, max_size=6),
       command=st.sampled_from(['check', 'trajectory']),
       raw=st.booleans())
def test_fuzz_pose_files(scratch, demo_cached, lines, command, raw):
    f = scratch / 'fuzz_poses.txt'
    text = '\n'.join(lines) + '\n'
    f.write_bytes(text.encode('latin-1', 'replace') if raw else
                  text.encode('utf-8', 'surrogatepass'))
    run([command, '--poses', str(f), '--json'])


def _token_values(scratch):
    return st.one_of(
        st.sampled_from(['0', '0.3', '-0.1', '1', '1e-9', '-1.2e-05', 'nan',
                         'inf', '-inf', '1e300', BIG, 'x', '', '--', '-',
                         '3', '41', '2002', '0.5', 'det_raw', 'flag_only',
                         'hold', str(scratch / 'ok.csv'),
                         str(scratch / 'none.csv'), str(scratch)]),
        st.floats(-1.0, 1.0).map(repr),
        st.text(st.characters(blacklist_categories=('Cs',)), max_size=5))


_options = ['--pose', '--poses', '--from', '--to', '--orientation', '--z',
            '--extent', '--resolution', '--svg', '--topic', '--metric',
            '--mode', '--on-reject', '--reject-band', '--warn-band',
            '--leave-factor', '--no-segment', '--no-escape',
            '--expected-frame-id', '--verbose', '--tolerance', '--json',
            '--geometry']


@fuzz(120)
@given(data=st.data(), command=st.sampled_from(COMMANDS))
def test_fuzz_arguments(scratch, poses_ok, demo_cached, data, command):
    values = _token_values(scratch)
    tokens = [command]
    for _ in range(data.draw(st.integers(0, 6))):
        option = data.draw(st.sampled_from(_options))
        if option == '--svg':
            tokens += [option, str(scratch / 'fuzz.svg')]
        elif option == '--geometry':
            tokens += [option, data.draw(st.sampled_from(
                [str(scratch / 'none.yaml'), '/dev/null', str(scratch)]))]
        else:
            tokens += [option] + data.draw(st.lists(values, max_size=7))
    run(tokens)


@fuzz(30)
@given(pose=st.lists(st.one_of(st.floats(-0.1, 0.1), st.floats(0.2, 0.4),
                               st.floats(), _numbers),
                     min_size=14, max_size=14))
def test_fuzz_segment_and_check_poses(demo_cached, pose):
    text = [v if isinstance(v, str) else repr(v) for v in pose]
    run(['segment', '--from', *text[:7], '--to', *text[7:], '--json'])
    run(['check', '--pose', *text[:7], '--json'])


# -- a real terminal ------------------------------------------------------
def _env():
    env = dict(os.environ)
    env.pop('PYTHONPATH', None)
    return env


@pytest.mark.parametrize('name,content,argv', [
    ('g.yaml', _demo('demo-hexapod', 'd\xe9mo').encode('latin-1'),
     ['info', '--geometry', '{file}']),
    ('p.jsonl', ('{"position": ' + '[' * 50000 + '\n').encode(),
     ['check', '--poses', '{file}']),
    (None, None, ['locus', '--resolution', '20000']),
])
def test_no_traceback_reaches_a_terminal(tmp_path, name, content, argv):
    if name is not None:
        (tmp_path / name).write_bytes(content)
        argv = [a.format(file=tmp_path / name) for a in argv]
    proc = subprocess.run([sys.executable, '-m', 'fpm_guard', *argv],
                          capture_output=True, text=True, cwd=tmp_path,
                          env=_env(), timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(ERROR), proc.stderr
    assert len(proc.stderr.splitlines()) == 1, proc.stderr
    assert 'Traceback' not in proc.stderr + proc.stdout
