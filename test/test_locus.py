"""Slices of the singularity locus (marching squares) and the CLI."""

import json

from fpm_guard.cli import main
from fpm_guard.core import Mechanism
from fpm_guard.core.locus import slice_grid
from fpm_guard.core.locus import slice_segments
import numpy as np
import pytest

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
