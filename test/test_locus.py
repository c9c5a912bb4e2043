"""Slices of the singularity locus (marching squares) and the CLI."""

import json
from pathlib import Path
import struct

from fpm_guard.cli import main
from fpm_guard.core import Mechanism
from fpm_guard.core.locus import slice_grid
from fpm_guard.core.locus import slice_segments
from helpers import unit_quaternion_matrix
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TILT = [0.3420201, 0.0, 0.0, 0.9396926]          # 40 deg about x


def test_segments_lie_on_the_locus():
    mech = Mechanism.from_file()
    axis, values = slice_grid(mech, TILT, 0.25, 0.3, 121)
    segments = slice_segments(axis, values)
    assert len(segments) > 20
    x = mech.rodrigues(TILT)
    points = segments.reshape(-1, 2)
    t = np.column_stack([points, np.full(len(points), 0.25)])
    on = np.abs(mech.polynomial(t, np.broadcast_to(x, t.shape)))
    assert np.max(on) < 1e-3 * np.max(np.abs(values))
    # and the exact det J agrees: a sign change across each segment
    mid = segments.mean(axis=1)
    normal = np.stack([-(segments[:, 1, 1] - segments[:, 0, 1]),
                       segments[:, 1, 0] - segments[:, 0, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    for m, n in zip(mid[::10], normal[::10]):
        a = mech.det([*(m + 0.01 * n), 0.25], TILT)
        b = mech.det([*(m - 0.01 * n), 0.25], TILT)
        assert a * b < 0


def test_slice_without_locus_is_empty():
    mech = Mechanism.from_file()
    axis, values = slice_grid(mech, [0, 0, 0, 1], 0.3, 0.1, 41)
    assert slice_segments(axis, values).shape == (0, 2, 2)


def test_saddle_cells_pair_by_the_centre():
    axis = np.array([0.0, 1.0])
    values = np.array([[1.0, -1.0], [-1.0, 1.0]])      # centre value 0: +
    segments = slice_segments(axis, values)
    assert segments.shape == (2, 2, 2)
    # corners 0 and 2 (positive) join: the segments cut off corners 1 and 3
    cut = sorted(tuple(np.round(s.mean(axis=0), 3)) for s in segments)
    assert cut == [(0.25, 0.75), (0.75, 0.25)]


def test_locus_command(tmp_path, capsys):
    out_svg = tmp_path / 'slice.svg'
    code = main(['locus', '--orientation', *map(str, TILT), '--z', '0.25',
                 '--resolution', '81', '--svg', str(out_svg), '--json'])
    obj = json.loads(capsys.readouterr().out)
    assert code == 0 and obj['count'] == len(obj['segments']) > 0
    text = out_svg.read_text()
    assert text.startswith('<svg') and text.count('<line') > obj['count']
    code = main(['locus', '--resolution', '1'])
    assert code == 2
    assert 'resolution must be >= 2' in capsys.readouterr().err


@pytest.mark.parametrize('extent', ['0', '-0.1'])
def test_locus_bad_extent(capsys, extent):
    assert main(['locus', '--extent', extent]) == 2
    assert 'extent must be > 0' in capsys.readouterr().err


# -- fpm-guard locus --png (issue 11, section 3) ---------------------------
def _own_det_n(mech, position, q):
    """``det J_n`` from the definition, written here (not the code's).

    Rows ``[u_i / d_i, (R a_i) x u_i / (d_i L)]`` with ``R`` from the unit
    quaternion ``(x, y, z, w)``, numpy's LU for the determinant.
    """
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    r = unit_quaternion_matrix((x, y, z, w))
    a = np.asarray(mech.platform_points) @ r.T
    u = np.asarray(position, dtype=float) + a - np.asarray(mech.base_points)
    d = np.linalg.norm(u, axis=1)[:, None]
    rows = np.hstack([u / d,
                      np.cross(a, u) / (d * mech.characteristic_length)])
    return float(np.linalg.det(rows))


def _png_size(data):
    """Width and height from the PNG signature and IHDR chunk."""
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    length, kind = struct.unpack('>I4s', data[8:16])
    assert kind == b'IHDR' and length == 13
    return struct.unpack('>II', data[16:24])


def _plain(label):
    """Undo the line breaks of a wrapped legend label."""
    return ' '.join(label.split())


def _cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(code, err, match):
    assert code == 2, err
    assert err.startswith('fpm-guard: error: ') and err.endswith('\n'), err
    assert len(err.splitlines()) == 1, err
    assert 'Traceback' not in err and 'internal error' not in err, err
    assert match in err, err


@pytest.fixture(scope='module')
def certified_json(tmp_path_factory):
    """Write a real ``certify --json`` result (certified, demo hexapod)."""
    import contextlib
    import io
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(['certify', '--position-min', '-0.04', '-0.03', '0.28',
                     '--position-max', '0.05', '0.02', '0.32',
                     '--rotation-max', '10', '--refine', '0', '--json'])
    assert code == 0
    path = tmp_path_factory.mktemp('overlay') / 'certified.json'
    path.write_text(out.getvalue())
    return path


@pytest.fixture(scope='module')
def singular_json(tmp_path_factory):
    """Write a real ``certify --json`` result with a witness."""
    import contextlib
    import io
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(['certify', '--position-min', '-0.2', '-0.2', '0.1',
                     '--position-max', '0.2', '0.2', '0.5',
                     '--rotation-max', '10', '--json'])
    assert code == 1
    path = tmp_path_factory.mktemp('overlay') / 'singular.json'
    path.write_text(out.getvalue())
    return path


def test_png_is_written_at_its_size(tmp_path, capsys):
    png = tmp_path / 'slice.png'
    svg_file = tmp_path / 'slice.svg'
    code, out, err = _cli(capsys, 'locus', '--orientation', *map(str, TILT),
                          '--z', '0.25', '--resolution', '41', '--png',
                          str(png), '--svg', str(svg_file), '--json')
    assert code == 0 and err == ''
    obj = json.loads(out)             # --json as before, --svg too
    assert set(obj) == {'z', 'orientation', 'extent', 'resolution',
                        'on_locus', 'count', 'segments'}
    assert obj['count'] > 0 and svg_file.read_text().startswith('<svg')
    data = png.read_bytes()
    assert _png_size(data) == (900, 780)
    from matplotlib.image import imread
    pixels = imread(str(png))
    assert pixels.shape[:2] == (780, 900)
    assert pixels[..., :3].std() > 0.1       # a picture, not a blank
    code, out, _ = _cli(capsys, 'locus', '--resolution', '11', '--png',
                        str(png))
    assert code == 0 and out.endswith(f'drawn in {png}\n')


@pytest.mark.parametrize('geometry,orientation,height', [
    (None, TILT, 0.25),
    ('test/data/irregular_hexapod.yaml', [0.05, -0.1, 0.2, 0.97], 0.28),
    ('config/geometry/hexapod_6_4.yaml', [0.0, 0.0, 0.0, 1.0], 0.3),
])
def test_det_normalized_grid_is_the_definition(geometry, orientation,
                                               height):
    from fpm_guard.cli.locus import det_normalized_grid
    mech = Mechanism.from_file(geometry and ROOT / geometry)
    axis, values = slice_grid(mech, orientation, height, 0.3, 31)
    det_n = det_normalized_grid(mech, orientation, height, axis, values)
    assert det_n.shape == (31, 31)
    rng = np.random.default_rng(11)
    top = np.max(np.abs(det_n))
    for j, i in rng.integers(0, 31, size=(40, 2)):
        own = _own_det_n(mech, [axis[i], axis[j], height], orientation)
        assert det_n[j, i] == pytest.approx(own, rel=1e-9, abs=1e-12 * top)
    corner = _own_det_n(mech, [axis[-1], axis[0], height], orientation)
    assert det_n[0, -1] == pytest.approx(corner, rel=1e-9, abs=1e-12 * top)


def test_det_normalized_grid_in_blocks_is_the_definition():
    # 300 points a side: the grid goes through det_normalized in blocks of
    # rows (BLOCK points each); points of every block, the rows at the
    # blocks' edges among them, against the test's own det J_n.
    from fpm_guard.cli.locus import det_normalized_grid
    from fpm_guard.core.locus import BLOCK
    mech = Mechanism.from_file()
    r = 300
    rows = BLOCK // r
    assert 1 < rows < r - 1                  # more than one block
    axis, values = slice_grid(mech, TILT, 0.25, 0.3, r)
    det_n = det_normalized_grid(mech, TILT, 0.25, axis, values)
    assert det_n.shape == (r, r) and np.all(np.isfinite(det_n))
    top = np.max(np.abs(det_n))
    rng = np.random.default_rng(12)
    picks = [(j, i) for j in (0, rows - 1, rows, r - 1)
             for i in rng.integers(0, r, 3)]
    picks += [tuple(p) for p in rng.integers(0, r, size=(10, 2))]
    for j, i in picks:
        own = _own_det_n(mech, [axis[i], axis[j], 0.25], TILT)
        assert det_n[j, i] == pytest.approx(own, rel=1e-9, abs=1e-12 * top)


def test_det_normalized_grid_is_nan_where_a_leg_has_zero_length():
    # A grid point where P_1 = B_1 (leg 1 of zero length): NaN there only.
    from fpm_guard.cli.locus import det_normalized_grid
    mech = Mechanism.from_file()
    q = [0.0, 0.0, 0.0, 1.0]
    # R a_1 - b_1 at the identity, read from the geometry (home is the
    # identity in the demo file)
    ox, oy, oz = np.asarray(mech.platform_points[0]) - np.asarray(
        mech.base_points[0])
    axis = np.array(sorted([-ox, -oy, 0.05, -0.05]))
    det_n = det_normalized_grid(mech, q, -oz, axis, np.ones((4, 4)))
    j, i = int(np.flatnonzero(axis == -oy)[0]), int(
        np.flatnonzero(axis == -ox)[0])
    assert np.isnan(det_n[j, i])
    assert np.sum(np.isnan(det_n)) == 1


def _drawn(mech, orientation, height, extent, resolution, overlay=None):
    from fpm_guard.cli.locus import check_overlay, det_normalized_grid
    from fpm_guard.cli.locus import draw, LOCUS_ZERO, png_bytes
    axis, values = slice_grid(mech, orientation, height, extent, resolution)
    zero = LOCUS_ZERO * mech.polynomial_scale
    segments = slice_segments(axis, values, zero)
    if overlay is not None:
        check_overlay(overlay, mech, orientation, height, axis, values, zero)
    det_n = det_normalized_grid(mech, orientation, height, axis, values)
    figure, artists = draw(mech, orientation, height, axis, det_n, segments,
                           overlay=overlay)
    return axis, segments, artists, png_bytes(figure)


def test_heat_map_pixels_show_the_definitions_det(tmp_path):
    mech = Mechanism.from_file()
    axis, segments, artists, data = _drawn(mech, TILT, 0.25, 0.3, 13)
    (tmp_path / 'p.png').write_bytes(data)
    from matplotlib.image import imread
    pixels = imread(str(tmp_path / 'p.png'))
    height = pixels.shape[0]
    image = artists['image']
    # centred on 0: white in the middle, blue below, red above
    assert image.norm(0.0) == pytest.approx(0.5)
    white, low, high = (np.array(image.cmap(v)[:3]) for v in (0.5, 0.0, 1.0))
    assert np.all(white > 0.9) and low[2] > low[0] and high[0] > high[2]
    assert image.norm(-image.norm.vmax) == pytest.approx(0.0)
    # the locus drawn is the zero set of the slice
    drawn = np.array(artists['locus'].get_segments())
    assert drawn.shape == segments.shape and np.allclose(drawn, segments)
    avoid = np.vstack([np.asarray(mech.base_points)[:, :2], [[0.0, 0.0]],
                       segments.reshape(-1, 2)])
    to_pixels = artists['axes'].transData
    checked, colours = 0, []
    for j in range(len(axis)):
        for i in range(len(axis)):
            p = np.array([axis[i], axis[j]])
            if np.min(np.linalg.norm(avoid - p, axis=1)) < 0.04:
                continue            # a marker or the locus line covers it
            own = _own_det_n(mech, [p[0], p[1], 0.25], TILT)
            assert image.get_array()[j, i] == pytest.approx(own, rel=1e-9)
            expected = np.array(image.cmap(image.norm(own))[:3])
            px, py = to_pixels.transform(p)
            got = pixels[height - 1 - int(py), int(px), :3]
            assert np.allclose(got, expected, atol=2.5 / 255), (p, own)
            checked += 1
            colours.append(tuple(np.round(expected, 2)))
    assert checked > 60 and len(set(colours)) > 20


def test_overlay_of_a_certified_region(certified_json, tmp_path, capsys):
    from fpm_guard.cli.locus import read_overlay
    result = json.loads(certified_json.read_text())
    overlay = read_overlay(certified_json)
    mech = Mechanism.from_file()
    _, _, artists, _ = _drawn(mech, [0.0, 0.0, 0.02, 1.0], 0.3, 0.3, 41,
                              overlay)
    rect = artists['region']
    low, high = result['region']['position_min'], \
        result['region']['position_max']
    assert rect.get_xy() == pytest.approx(low[:2])
    assert rect.get_width() == pytest.approx(high[0] - low[0])
    assert rect.get_height() == pytest.approx(high[1] - low[1])
    assert rect.get_fill() is False
    label = _plain(rect.get_label())
    bound = result['min_abs_det_normalized_bound']
    assert label.startswith('certified region: det J < 0')
    assert f'|det J_n| >= {bound:.3g}' in label
    assert label in artists['labels'] and artists['witness'] is None
    # the slice's own det J_n over the drawn rectangle: one sign, above the
    # bound (what the rectangle tells the designer)
    for x in np.linspace(low[0], high[0], 5):
        for y in np.linspace(low[1], high[1], 5):
            own = _own_det_n(mech, [x, y, 0.3], [0.0, 0.0, 0.02, 1.0])
            assert own * result['sign'] >= bound
    code, out, err = _cli(capsys, 'locus', '--resolution', '21', '--png',
                          str(tmp_path / 'o.png'), '--overlay',
                          str(certified_json))
    assert code == 0 and err == '' and _png_size(
        (tmp_path / 'o.png').read_bytes()) == (900, 780)


@pytest.mark.parametrize('orientation,height', [
    ([0.0, 0.0, 0.0, 1.0], 0.35),          # above the region
    ([0.0, 0.0, 0.1, 0.995], 0.3),         # 11.5 deg: beyond 10
])
def test_overlay_slice_outside_the_region(certified_json, orientation,
                                          height):
    from fpm_guard.cli.locus import read_overlay
    _, _, artists, _ = _drawn(Mechanism.from_file(), orientation, height,
                              0.3, 21, read_overlay(certified_json))
    assert artists['region'] is None
    labels = [t for t in artists['labels'] if t.startswith('certified')]
    assert len(labels) == 1 and 'this slice is outside it' in labels[0]


def test_overlay_of_a_singular_region_and_its_witness(singular_json):
    from fpm_guard.cli.locus import read_overlay
    result = json.loads(singular_json.read_text())
    witness = result['witness']
    mech = Mechanism.from_file()
    assert abs(_own_det_n(mech, witness['position'],
                          witness['orientation'])) <= 1e-8
    _, _, artists, _ = _drawn(mech, [0.0, 0.0, 0.0, 1.0], 0.3, 0.3, 21,
                              read_overlay(singular_json))
    rect = artists['region']
    assert rect.get_xy() == pytest.approx([-0.2, -0.2])
    assert rect.get_linestyle() == '--'
    assert 'NOT certified (singular' in _plain(rect.get_label())
    marker = artists['witness']
    assert np.allclose(marker.get_xydata(), [witness['position'][:2]])
    label = _plain(marker.get_label())
    assert label.startswith('witness: det J = 0 in the region')
    assert 'not on this slice' in label
    assert label in artists['labels']


def test_overlay_of_a_workspace_result(tmp_path, capsys):
    from fpm_guard.cli.locus import read_overlay
    code, out, _ = _cli(capsys, 'workspace', '--rotation-max', '10',
                        '--tolerance', '0.05', '--refine', '0', '--json')
    assert code == 0
    path = tmp_path / 'workspace.json'
    path.write_text(out)
    result = json.loads(out)
    half, centre = result['half_width'], result['center']
    overlay = read_overlay(path)
    _, _, artists, _ = _drawn(Mechanism.from_file(), [0.0, 0.0, 0.0, 1.0],
                              0.3, 0.3, 21, overlay)
    rect = artists['region']
    assert rect.get_xy() == pytest.approx(
        [centre[0] - half, centre[1] - half])
    assert rect.get_width() == pytest.approx(2 * half)
    assert _plain(rect.get_label()).startswith('certified workspace cube')
    witness = result['limit']['witness']
    assert np.allclose(artists['witness'].get_xydata(),
                       [witness['position'][:2]])
    label = _plain(artists['witness'].get_label())
    assert 'in the next larger cube' in label


def test_missing_matplotlib_is_one_line(tmp_path, capsys, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, 'matplotlib', None)
    png = tmp_path / 'x.png'
    code, out, err = _cli(capsys, 'locus', '--resolution', '5', '--png',
                          str(png))
    _one_line_error(code, err, '--png needs matplotlib (pip install -r '
                    'requirements-plot.txt)')
    assert not png.exists() and out == ''
    # without --png, nothing needs matplotlib
    code, out, err = _cli(capsys, 'locus', '--resolution', '5', '--json')
    assert code == 0 and err == '' and json.loads(out)['resolution'] == 5


def _edited(path, edit):
    obj = json.loads(path.read_text())
    edit(obj)
    return json.dumps(obj)


def _set(keys, value):
    def edit(obj):
        for k in keys[:-1]:
            obj = obj[k]
        obj[keys[-1]] = value
    return edit


@pytest.mark.parametrize('content,match', [
    (b'', 'not JSON (Expecting value, line 1 column 1)'),
    (b'{"result": ', 'not JSON'),
    (b'[1, 2]', 'expected the JSON object of fpm-guard certify --json'),
    (b'{"a": 1}', 'neither region (certify --json) nor certificate'),
    (b'\xff\xfe{}', 'not UTF-8 (byte 0)'),
    (b'[' * 100000, 'not JSON'),
    (b'{"result": "certified", "region": NaN}', 'not strict JSON (NaN)'),
    (b'{"result": "fine", "region": {}}', 'result: expected one of'),
    (b'{"result": "singular", "region": {}}', 'region.position_min: missing'),
    (b'{"result": "singular", "region": 3}',
     'region: expected dict, got a number'),
    (b'{"result": "singular", "region": {"position_min": [0, 0], '
     b'"position_max": [1, 1, 1]}}',
     'region.position_min: expected 3 numbers, got a list of 2'),
    (b'{"result": "singular", "region": {"position_min": [0, "a", 0], '
     b'"position_max": [1, 1, 1]}}',
     "region.position_min[1]: expected a number, got the string 'a'"),
    (b'{"result": "singular", "region": {"position_min": [0, 1e999, 0], '
     b'"position_max": [1, 1, 1]}}',
     'region.position_min[1]: expected a finite number'),
    (b'{"result": "singular", "region": {"position_min": [2, 0, 0], '
     b'"position_max": [1, 1, 1], "rodrigues_max": 0.1, '
     b'"rotation_max_deg": 10}}', 'region.position_min: above position_max'),
    (b'{"result": "singular", "region": {"position_min": [0, 0, 0], '
     b'"position_max": [1, 1, 1], "rodrigues_max": -0.1, '
     b'"rotation_max_deg": 10}}', 'region.rodrigues_max: expected > 0'),
    (b'{"half_width": true}', 'half_width: expected a number, got a boolean'),
    (b'{"half_width": 0.1}', 'certificate: missing'),
])
def test_bad_overlay_files_are_one_line(tmp_path, capsys, content, match):
    path = tmp_path / 'bad.json'
    path.write_bytes(content)
    png = tmp_path / 'x.png'
    code, _, err = _cli(capsys, 'locus', '--resolution', '5', '--png',
                        str(png), '--overlay', str(path))
    _one_line_error(code, err, match)
    assert err.startswith(f'fpm-guard: error: --overlay {path}: ')
    assert not png.exists()


@pytest.mark.parametrize('which,edit,match', [
    ('certified', _set(['sign'], 0), 'sign: expected 1 or -1'),
    ('certified', _set(['min_abs_det_normalized_bound'], None),
     'min_abs_det_normalized_bound: expected a number, got null'),
    ('certified', _set(['witness'], {'position': [0, 0, 0.3],
                                     'orientation': [0, 0, 0, 1]}),
     'a certified region has no witness'),
    ('singular', _set(['witness', 'orientation'], [0, 0, 0]),
     'witness.orientation: expected 4 numbers'),
    ('singular', _set(['witness', 'orientation'], [0, 0, 0, 0]),
     'witness: '),
    ('singular', _set(['witness'], [1, 2]),
     'witness: expected a pose object, got a list of 2'),
    ('singular', _set(['witness_pair'], [{}]),
     'witness_pair: expected two poses'),
    # made with another geometry (or edited): the witness is not singular
    ('singular', _set(['witness', 'position'], [0.0, 0.0, 0.3]),
     'the witness is not singular (det J_n = -3.'),
    # a certified region across the locus of the tilted slice
    ('certified', lambda obj: obj['region'].update(
        position_min=[-0.3, -0.3, 0.2], position_max=[0.3, 0.3, 0.3],
        rodrigues_max=0.5, rotation_max_deg=53.1),
     'det J changes sign in the certified region for the geometry '
     'demo-hexapod: was the overlay made with another --geometry?'),
])
def test_overlays_that_contradict_the_geometry(
        tmp_path, capsys, certified_json, singular_json, which, edit, match):
    source = certified_json if which == 'certified' else singular_json
    path = tmp_path / 'edited.json'
    path.write_text(_edited(source, edit))
    code, _, err = _cli(capsys, 'locus', '--orientation', *map(str, TILT),
                        '--z', '0.25', '--resolution', '21', '--png',
                        str(tmp_path / 'x.png'), '--overlay', str(path))
    _one_line_error(code, err, match)


def test_overlay_and_png_paths(tmp_path, capsys, certified_json):
    code, _, err = _cli(capsys, 'locus', '--overlay', str(certified_json))
    _one_line_error(code, err, '--overlay needs --png FILE')
    code, _, err = _cli(capsys, 'locus', '--resolution', '5', '--png',
                        str(tmp_path / 'x.png'), '--overlay',
                        str(tmp_path / 'missing.json'))
    _one_line_error(code, err, 'missing.json: cannot read: No such file')
    code, _, err = _cli(capsys, 'locus', '--resolution', '5', '--png',
                        str(tmp_path / 'x.png'), '--overlay', str(tmp_path))
    _one_line_error(code, err, 'cannot read: Is a directory')
    code, _, err = _cli(capsys, 'locus', '--resolution', '5', '--png',
                        '/nonexistent/dir/x.png')
    _one_line_error(code, err, '/nonexistent/dir/x.png: cannot write: No '
                    'such file or directory')
    code, _, err = _cli(capsys, 'locus', '--resolution', '5', '--png',
                        str(tmp_path))
    _one_line_error(code, err, 'cannot write: Is a directory')
    code, _, err = _cli(capsys, 'locus', '--resolution', '5', '--png',
                        'a\x00b.png')
    _one_line_error(code, err, 'cannot write')
    code, _, err = _cli(capsys, 'locus', '--resolution', '5', '--png',
                        str(tmp_path / 'x.png'), '--overlay', 'a\nb')
    _one_line_error(code, err, "--overlay 'a\\nb': cannot read")


def test_png_of_a_slice_on_the_locus_is_white(tmp_path, capsys):
    # The Fichter twist (90 deg about z): the whole slice is singular; its
    # round-off must not be drawn as a full-colour map.
    png = tmp_path / 'twist.png'
    code, out, err = _cli(capsys, 'locus', '--orientation', '0', '0',
                          '0.7071067811865476', '0.7071067811865476',
                          '--resolution', '41', '--png', str(png))
    assert code == 0 and err == '' and 'lies on det J = 0' in out
    from matplotlib.image import imread
    rgb = imread(str(png))[..., :3]
    strong = (np.abs(rgb[..., 0] - rgb[..., 2]) > 0.3)   # red or blue
    colourbar = rgb.shape[1] * 3 // 4                    # its column on
    assert not strong[:, :colourbar].any()
    assert strong[:, colourbar:].sum() > 1000            # the bar itself


def test_png_of_a_geometry_with_an_odd_name(tmp_path, capsys):
    text = (ROOT / 'config' / 'geometry' / 'demo_hexapod.yaml').read_text()
    odd = tmp_path / 'odd.yaml'
    odd.write_text(text.replace('name: demo-hexapod',
                                'name: "d$\\\\frac{a}{$ $x^2$ m\\u00f6 '
                                '\\u4e2d"'),
                   encoding='utf-8')
    png = tmp_path / 'odd.png'
    code, out, err = _cli(capsys, 'locus', '--geometry', str(odd),
                          '--resolution', '11', '--png', str(png))
    assert code == 0 and err == ''
    assert _png_size(png.read_bytes()) == (900, 780)
