"""``fpm-guard locus``: a slice of the singularity locus (SVG, PNG, JSON).

The slice is the square ``|x|, |y| <= extent`` of positions at one height
``z`` and one orientation.  ``--svg`` draws the zero set of ``N`` (marching
squares, :func:`fpm_guard.core.locus.slice_segments`).  ``--png`` draws a
heat map of ``det J_n`` on the same grid, the same segments as the locus,
and with ``--overlay`` the region and witness of a ``certify --json`` or
``workspace --json`` result (matplotlib, imported only for ``--png``:
``pip install -r requirements-plot.txt``; the Agg backend, no display).
"""

import argparse
import io
import json
import math
import textwrap
import warnings
from xml.sax.saxutils import escape

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError
from fpm_guard.core.jacobian import det_normalized
from fpm_guard.core.locus import BLOCK
from fpm_guard.core.locus import RESOLUTION_LIMIT
import numpy as np

#: This command's lines of the ``--help`` limits.
LIMITS = f"""\
  locus            --resolution 2 to {RESOLUTION_LIMIT}, |--z| and --extent at
                   most 1e6 m, --overlay files at most 10,000,000 bytes"""

#: The one-line error when ``--png`` finds no matplotlib.
NO_MATPLOTLIB = '--png needs matplotlib (pip install -r requirements-plot.txt)'

#: Size of the ``--png`` picture: inches at :data:`PNG_DPI` (900 x 780 px).
PNG_INCHES = (9.0, 7.8)
PNG_DPI = 100

#: Characters per line of the legend's texts.
LEGEND_WIDTH = 110

#: Largest ``--overlay`` file, bytes.
OVERLAY_FILE_LIMIT = 10_000_000

#: An overlay's witness must have ``|det J_n|`` at most this for the
#: geometry drawn (``certify`` reports witnesses at 1e-9): more means the
#: overlay was made with another geometry.
WITNESS_CHECK = 1e-6

#: The slice's Rodrigues parameters count as inside a region's cube only
#: with this relative margin (their rounding is a few ulps).
SLICE_MARGIN = 1e-12


def register(command):
    """Add ``locus`` to the command line."""
    p = command('locus', 'slice of the singularity locus (SVG, PNG, JSON)')
    p.add_argument('--orientation', nargs=4, type=common.number,
                   default=[0.0, 0.0, 0.0, 1.0], metavar='Q',
                   help='qx qy qz qw of the slice (default: identity)')
    p.add_argument('--z', type=common.number, default=0.3,
                   help='height of the slice, metres, |z| <= 1e6 (default '
                   '0.3)')
    p.add_argument('--extent', type=common.number, default=0.3,
                   help='half-width of the square slice, metres, 0 to 1e6 '
                   '(default 0.3)')
    p.add_argument('--resolution', type=_resolution, default=201,
                   metavar='N', help=f'grid points per side, 2 to '
                   f'{RESOLUTION_LIMIT} (default 201)')
    p.add_argument('--svg', metavar='FILE', help='write a drawing')
    p.add_argument('--png', metavar='FILE', help='write a heat map of det '
                   'J_n with the locus (needs matplotlib: pip install -r '
                   'requirements-plot.txt)')
    p.add_argument('--overlay', metavar='FILE', help='with --png: draw the '
                   'region and the witness of a certify --json or workspace '
                   '--json result')
    p.set_defaults(func=cmd_locus)


#: ``|N|`` below this fraction of :attr:`Mechanism.polynomial_scale`
#: counts as zero in a locus slice (round-off, ``|det J_n|`` about 1e-12).
LOCUS_ZERO = 1e-12


def _resolution(text):
    text = text.strip()
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected an integer, got {common.brief(text)}') from None
    if not 2 <= value <= RESOLUTION_LIMIT:
        raise argparse.ArgumentTypeError(
            f'resolution must be >= 2 and <= {RESOLUTION_LIMIT}, got '
            f'{common.brief(text)}')
    return value


def _file_name(path):
    """``path`` for a message: as it is when printable, else quoted."""
    path = str(path)
    return path if path.isprintable() and len(path) <= 200 \
        else common.brief(path)


def _write(path, data):
    """Write ``data`` (str or bytes); errors are one line."""
    try:
        if isinstance(data, bytes):
            with open(path, 'wb') as f:
                f.write(data)
        else:
            with open(path, 'w', encoding='utf-8',
                      errors='backslashreplace') as f:
                f.write(data)
    except OSError as e:
        raise InputError(f'{_file_name(path)}: cannot write: '
                         f'{e.strerror or e}') from None
    except ValueError as e:          # e.g. a NUL in the name
        raise InputError(f'{common.brief(path)}: cannot write: {e}') \
            from None


def cmd_locus(args, out):
    """Slice of the singularity locus at one orientation and height."""
    from fpm_guard.core.locus import slice_grid, slice_segments
    if args.overlay is not None and args.png is None:
        raise InputError('--overlay needs --png FILE (the picture it is '
                         'drawn on)')
    if args.png is not None:
        matplotlib_modules()              # fail before any work
    overlay = None if args.overlay is None else read_overlay(args.overlay)
    mech = common.load_mechanism(args)
    try:
        axis, values = slice_grid(mech, args.orientation, args.z,
                                  args.extent, args.resolution)
    except (ValueError, ArithmeticError) as e:
        raise InputError(str(e)) from None
    zero = LOCUS_ZERO * mech.polynomial_scale
    segments = slice_segments(axis, values, zero)
    on_locus = bool(np.all(np.abs(values) <= zero))
    if args.svg:
        title = (f'{mech.name}: det J = 0 at z = {args.z:g} m, q = '
                 + ' '.join(f'{v:g}' for v in args.orientation)
                 + (' (the whole slice)' if on_locus else ''))
        _write(args.svg, svg(segments, args.extent, title, mech.base_points))
    if args.png:
        if overlay is not None:
            check_overlay(overlay, mech, args.orientation, args.z, axis,
                          values, zero)
        det_n = det_normalized_grid(mech, args.orientation, args.z, axis,
                                    values)
        # Round-off counts as zero, as for the segments (a slice on the
        # locus is white, not noise at full colour).
        det_n[np.abs(values) <= zero] = 0.0
        figure, _ = draw(mech, args.orientation, args.z, axis, det_n,
                         segments, overlay=overlay, on_locus=on_locus)
        _write(args.png, png_bytes(figure))
    result = {'z': args.z, 'orientation': list(args.orientation),
              'extent': args.extent, 'resolution': args.resolution,
              'on_locus': on_locus,
              'count': int(len(segments)), 'segments': segments.tolist()}
    drawn = ' and '.join(f for f in (args.svg, args.png) if f)
    drawn = f'; drawn in {drawn}' if drawn else ''
    if args.json:
        out.write(common.json_line(result))
    elif on_locus:
        out.write(f'the whole slice z = {args.z:g} m, |x|, |y| <= '
                  f'{args.extent:g} m lies on det J = 0 (|N| <= {zero:.3g})'
                  f'{drawn}\n')
    else:
        out.write(f'{len(segments)} segments of det J = 0 in the slice '
                  f'z = {args.z:g} m, |x|, |y| <= {args.extent:g} m'
                  f'{drawn}\n')
    return 0


# -- det J_n on the grid --------------------------------------------------
def det_normalized_grid(mechanism, orientation, height, axis, values):
    """``det J_n`` on a slice grid, from its ``N`` values.

    ``det J = N / (1 + x.x)^3`` (one orientation: ``R`` and ``x`` are
    shared by the whole slice), then
    :func:`fpm_guard.core.jacobian.det_normalized` with the leg lengths
    ``d_i = |t + R a_i - b_i|`` at each grid point, :data:`BLOCK` points
    at a time.

    Parameters
    ----------
    mechanism : Mechanism
    orientation : array-like, shape (4,)
    height : float
    axis, values : ndarray, shapes (r,) and (r, r)
        From :func:`fpm_guard.core.locus.slice_grid`: ``values[j, i]`` is
        ``N`` at ``(axis[i], axis[j], height)``.

    Returns
    -------
    ndarray, shape (r, r)
        ``det J_n[j, i]``; NaN where a leg has zero length.
    """
    x = mechanism.rodrigues(orientation)
    ox, oy, oz = (mechanism.platform_points @ mechanism.rotation(x).T
                  - mechanism.base_points).T                # R a_i - b_i
    axis = np.asarray(axis, dtype=float)
    det_j = np.asarray(values, dtype=float) / (1.0 + float(x @ x)) ** 3
    det_n = np.empty(det_j.shape)
    gx = axis[None, :, None]
    rows = max(1, BLOCK // len(axis))
    for j in range(0, len(axis), rows):
        gy = axis[j:j + rows, None, None]
        d = np.sqrt((gx + ox) ** 2 + (gy + oy) ** 2 + (height + oz) ** 2)
        with np.errstate(divide='ignore', invalid='ignore'):
            block = det_normalized(det_j[j:j + rows], d,
                                   mechanism.characteristic_length)
        block[np.any(d == 0.0, axis=-1)] = np.nan
        det_n[j:j + rows] = block
    return det_n


# -- the overlay: a certify or workspace result ---------------------------
def _overlay_error(name, text):
    return InputError(f'--overlay {name}: {text}')


def _reject_constant(text):
    raise ValueError(f'not strict JSON ({text})')


def read_overlay(path):
    """Read a ``certify --json`` or ``workspace --json`` result.

    Returns
    -------
    dict
        ``source`` (``'certify'`` or ``'workspace'``), ``result``,
        ``region`` (None or a dict of ``position_min``, ``position_max``,
        ``rodrigues_max``, ``rotation_max_deg``), ``certified`` (the region
        is), ``sign``, ``bound``, ``witness`` (None or a dict of
        ``position``, ``orientation``), ``witness_pair`` (None or two such
        dicts), ``note`` (where the witness lies), ``name`` (the file's
        name for messages).

    Raises
    ------
    InputError
        One line naming the file and the field.
    """
    name = _file_name(path)
    try:
        with open(path, 'rb') as f:
            data = f.read(OVERLAY_FILE_LIMIT + 1)
    except OSError as e:
        raise _overlay_error(name, f'cannot read: {e.strerror or e}') \
            from None
    except ValueError as e:
        raise _overlay_error(common.brief(path), f'cannot read: {e}') \
            from None
    if len(data) > OVERLAY_FILE_LIMIT:
        raise _overlay_error(name, f'more than {OVERLAY_FILE_LIMIT:,} bytes')
    try:
        text = data.decode('utf-8')
    except UnicodeDecodeError as e:
        raise _overlay_error(name, f'not UTF-8 (byte {e.start})') from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise _overlay_error(name, f'not JSON ({e.msg}, line {e.lineno} '
                             f'column {e.colno})') from None
    except RecursionError:
        raise _overlay_error(name, 'not JSON (nested too deeply)') from None
    except ValueError as e:
        raise _overlay_error(name, str(e)) from None
    if not isinstance(obj, dict):
        raise _overlay_error(name, 'expected the JSON object of fpm-guard '
                             f'certify --json or workspace --json, got '
                             f'{type(obj).__name__}')
    fields = _Fields(name)
    if 'certificate' in obj or 'half_width' in obj:
        overlay = _workspace(fields, obj)
    elif 'region' in obj:
        overlay = dict(_certify(fields, obj, ''), source='certify',
                       note='in the region')
    else:
        raise _overlay_error(name, 'neither region (certify --json) nor '
                             'certificate (workspace --json) in it')
    overlay['name'] = name
    return overlay


class _Fields:
    """Typed reads of an overlay's fields; errors name file and field."""

    def __init__(self, name):
        self.name = name

    def error(self, field, text):
        return _overlay_error(self.name, f'{field}: {text}')

    def get(self, obj, key, where, kind=None):
        if not isinstance(obj, dict):
            raise self.error(where.rstrip('.') or 'the file',
                             f'expected an object, got {_json_type(obj)}')
        if key not in obj:
            raise self.error(where + key, 'missing')
        value = obj[key]
        if kind is not None and not isinstance(value, kind):
            raise self.error(where + key, f'expected {kind.__name__}, got '
                             f'{_json_type(value)}')
        return value

    def number(self, value, field):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(field, f'expected a number, got '
                             f'{_json_type(value)}')
        try:
            value = float(value)
        except OverflowError:
            raise self.error(field, 'a number too large') from None
        if not math.isfinite(value):
            raise self.error(field, 'expected a finite number')
        return value

    def numbers(self, value, size, field):
        if not isinstance(value, list) or len(value) != size:
            raise self.error(field, f'expected {size} numbers, got '
                             f'{_json_type(value)}')
        return tuple(self.number(v, f'{field}[{k}]')
                     for k, v in enumerate(value))

    def pose(self, value, field):
        if not isinstance(value, dict):
            raise self.error(field, f'expected a pose object, got '
                             f'{_json_type(value)}')
        return {'position': self.numbers(
                    self.get(value, 'position', field + '.'), 3,
                    field + '.position'),
                'orientation': self.numbers(
                    self.get(value, 'orientation', field + '.'), 4,
                    field + '.orientation')}


def _json_type(value):
    if value is None:
        return 'null'
    if isinstance(value, bool):
        return 'a boolean'
    if isinstance(value, (int, float)):
        return 'a number'
    if isinstance(value, str):
        return f'the string {common.brief(value)}'
    if isinstance(value, list):
        return f'a list of {len(value)}'
    return 'an object'


_RESULTS = ('certified', 'singular', 'undecided')


def _certify(fields, obj, where):
    """Read one ``certify --json`` object (``where``: its fields' prefix)."""
    result = fields.get(obj, 'result', where, str)
    if result not in _RESULTS:
        raise fields.error(where + 'result', f'expected one of '
                           f'{", ".join(_RESULTS)}, got '
                           f'{common.brief(result)}')
    r = fields.get(obj, 'region', where, dict)
    at = where + 'region.'
    low = fields.numbers(fields.get(r, 'position_min', at), 3,
                         at + 'position_min')
    high = fields.numbers(fields.get(r, 'position_max', at), 3,
                          at + 'position_max')
    if not all(a <= b for a, b in zip(low, high)):
        raise fields.error(at + 'position_min', 'above position_max')
    rodrigues = fields.number(fields.get(r, 'rodrigues_max', at),
                              at + 'rodrigues_max')
    if not rodrigues > 0.0:
        raise fields.error(at + 'rodrigues_max', 'expected > 0')
    degrees = fields.number(fields.get(r, 'rotation_max_deg', at),
                            at + 'rotation_max_deg')
    out = {'result': result, 'certified': result == 'certified',
           'region': {'position_min': low, 'position_max': high,
                      'rodrigues_max': rodrigues,
                      'rotation_max_deg': degrees},
           'sign': None, 'bound': None, 'witness': None,
           'witness_pair': None}
    if out['certified']:
        sign = fields.get(obj, 'sign', where)
        if sign not in (1, -1) or isinstance(sign, bool):
            raise fields.error(where + 'sign', 'expected 1 or -1 for a '
                               'certified region')
        bound = fields.number(
            fields.get(obj, 'min_abs_det_normalized_bound', where),
            where + 'min_abs_det_normalized_bound')
        if not bound >= 0.0:
            raise fields.error(where + 'min_abs_det_normalized_bound',
                               'expected >= 0')
        out.update(sign=int(sign), bound=bound)
    witness = obj.get('witness')
    if witness is not None:
        out['witness'] = fields.pose(witness, where + 'witness')
    pair = obj.get('witness_pair')
    if pair is not None:
        if not isinstance(pair, list) or len(pair) != 2:
            raise fields.error(where + 'witness_pair', 'expected two poses, '
                               f'got {_json_type(pair)}')
        out['witness_pair'] = [
            fields.pose(p, f'{where}witness_pair[{k}]')
            for k, p in enumerate(pair)]
    if out['certified'] and (out['witness'] or out['witness_pair']):
        raise fields.error(where + 'witness', 'a certified region has no '
                           'witness')
    return out


def _workspace(fields, obj):
    """Read a ``workspace --json`` object."""
    half = fields.number(fields.get(obj, 'half_width', ''), 'half_width')
    certificate = fields.get(obj, 'certificate', '')
    limit = obj.get('limit')
    out = {'source': 'workspace', 'result': fields.get(obj, 'result', '',
                                                       str),
           'region': None, 'certified': False, 'sign': None, 'bound': None,
           'witness': None, 'witness_pair': None, 'note': 'in the region',
           'half_width': half}
    if certificate is not None:
        c = _certify(fields, certificate, 'certificate.')
        out.update({k: c[k] for k in ('region', 'certified', 'sign', 'bound',
                                      'witness', 'witness_pair')})
    if limit is not None and not (out['witness'] or out['witness_pair']):
        c = _certify(fields, limit, 'limit.')
        if c['witness'] or c['witness_pair']:
            width = obj.get('limit_half_width')
            width = (f'half-width {width:.4g} m' if isinstance(
                width, (int, float)) and not isinstance(width, bool)
                and math.isfinite(width) else 'the next cube')
            out.update(witness=c['witness'], witness_pair=c['witness_pair'],
                       note=f'in the next larger cube ({width})')
    return out


def _evaluate(mech, pose, name, field):
    """``det J_n`` at an overlay's pose; zero legs count as singular."""
    try:
        return mech.evaluate(pose['position'], pose['orientation'])
    except (ValueError, ArithmeticError) as e:
        if getattr(e, 'code', None) == 'zero_leg':
            return None
        raise _overlay_error(name, f'{field}: {e}') from None


def slice_in_region(mechanism, orientation, height, region):
    """Whether the slice's height and orientation lie in a region.

    The height is compared as it is (the grid uses it exactly and a
    certified box holds its ends); each Rodrigues component of the slice
    must lie within ``rodrigues_max`` by the relative margin
    :data:`SLICE_MARGIN` (their rounding is a few ulps), so a slice on the
    region's boundary in orientation counts as outside.
    """
    x = mechanism.rodrigues(orientation)
    low, high = region['position_min'][2], region['position_max'][2]
    return bool(low <= height <= high and np.all(
        np.abs(x) <= region['rodrigues_max'] * (1.0 - SLICE_MARGIN)))


def check_overlay(overlay, mechanism, orientation, height, axis, values,
                  zero):
    """Refuse an overlay that contradicts the geometry drawn.

    The JSON does not name its geometry.  A witness must be singular
    (``|det J_n| <=`` :data:`WITNESS_CHECK`, or a zero leg) and a witness
    pair of opposite signs for this geometry; a certified region that
    holds the slice must not contain a grid point whose ``N`` has the
    other sign beyond ``zero``.

    Raises
    ------
    InputError
        The overlay was made with another geometry (or edited).
    """
    name = overlay['name']
    hint = (f'for the geometry {mechanism.name}: was the overlay made with '
            'another --geometry?')
    if overlay['witness'] is not None:
        e = _evaluate(mechanism, overlay['witness'], name, 'witness')
        if e is not None and not abs(e.det_normalized) <= WITNESS_CHECK:
            raise _overlay_error(name, f'the witness is not singular '
                                 f'(det J_n = {e.det_normalized:.3g}) {hint}')
    if overlay['witness_pair'] is not None:
        signs = []
        for k, pose in enumerate(overlay['witness_pair']):
            e = _evaluate(mechanism, pose, name, f'witness_pair[{k}]')
            signs.append(0.0 if e is None or abs(e.det_normalized)
                         <= WITNESS_CHECK else math.copysign(
                             1.0, e.det_normalized))
        if signs[0] * signs[1] > 0.0:
            raise _overlay_error(name, 'the witness pair has one sign of '
                                 f'det J {hint}')
    region = overlay['region']
    if overlay['certified'] and slice_in_region(mechanism, orientation,
                                                height, region):
        (x0, y0, _), (x1, y1, _) = region['position_min'], \
            region['position_max']
        ix = (axis >= x0) & (axis <= x1)
        iy = (axis >= y0) & (axis <= y1)
        inside = values[np.ix_(iy, ix)]
        if np.any(inside * overlay['sign'] < -zero):
            raise _overlay_error(name, 'det J changes sign in the certified '
                                 f'region {hint}')


# -- the picture ----------------------------------------------------------
def matplotlib_modules():
    """Import matplotlib's pieces for the picture (Agg, no pyplot).

    Returns
    -------
    module
        ``matplotlib`` (its ``figure``, ``colors``, ``collections``,
        ``patches``, ``lines`` and ``ticker`` loaded).

    Raises
    ------
    InputError
        :data:`NO_MATPLOTLIB` when matplotlib cannot be imported.
    """
    try:
        import matplotlib
        import matplotlib.collections
        import matplotlib.colors
        import matplotlib.figure
        import matplotlib.lines
        import matplotlib.patches
        import matplotlib.ticker
    except ImportError:
        raise InputError(NO_MATPLOTLIB) from None
    return matplotlib


def _text(value, limit=60):
    """Text for the picture: printable, no mathtext, at most ``limit``."""
    text = ''.join(c if c.isprintable() else '?' for c in str(value))
    if len(text) > limit:
        text = text[:limit - 3] + '...'
    return text.replace('$', r'\$')


def _angle(x):
    """Rotation angle from home, degrees, of Rodrigues parameters."""
    return math.degrees(2.0 * math.atan(math.sqrt(float(np.dot(x, x)))))


def _ticks(top, count=4):
    """Colour-bar ticks: 0 and ``count`` a side, even on the asinh scale."""
    width = 0.1 * top
    u = np.linspace(0.0, math.asinh(top / width), count + 1)[1:]
    v = [float(f'{width * math.sinh(a):.2g}') for a in u]
    v[-1] = min(v[-1], float(f'{top:.2g}'), top)
    return [-a for a in v[::-1]] + [0.0] + v


def _inside_view(x0, x1, y0, y1, view):
    return x1 >= -view and x0 <= view and y1 >= -view and y0 <= view


def draw(mechanism, orientation, height, axis, det_n, segments,
         overlay=None, on_locus=False):
    """Draw the heat map of ``det J_n``, the locus and an overlay.

    Parameters
    ----------
    mechanism : Mechanism
    orientation : array-like, shape (4,)
    height : float
    axis : ndarray, shape (r,)
    det_n : ndarray, shape (r, r)
        From :func:`det_normalized_grid`: ``det_n[j, i]`` at
        ``(axis[i], axis[j])``.
    segments : ndarray, shape (k, 2, 2)
        The locus, from :func:`fpm_guard.core.locus.slice_segments`.
    overlay : dict, optional
        From :func:`read_overlay` (checked by :func:`check_overlay`).
    on_locus : bool
        The whole slice lies on the locus.

    Returns
    -------
    (matplotlib.figure.Figure, dict)
        The figure and its artists: ``axes``, ``image``, ``colorbar``,
        ``locus`` (a LineCollection), ``region`` (a Rectangle or None),
        ``witness`` (a Line2D or None), ``witness_pair`` (Line2D list or
        None), ``legend``, ``labels`` (the legend's texts, before they
        are wrapped into lines).
    """
    mpl = matplotlib_modules()
    axis = np.asarray(axis, dtype=float)
    extent = float(axis[-1])
    half = 0.5 * (axis[1] - axis[0])
    view = extent + half
    x = mechanism.rodrigues(orientation)
    figure = mpl.figure.Figure(figsize=PNG_INCHES, dpi=PNG_DPI,
                               layout='constrained')
    ax = figure.add_subplot()
    finite = np.abs(det_n[np.isfinite(det_n)])
    top = float(finite.max()) if finite.size else 0.0
    top = top if top > 0.0 else 1.0
    cmap = mpl.colormaps['RdBu_r'].with_extremes(bad='0.55')
    image = ax.imshow(det_n, origin='lower', cmap=cmap,
                      norm=mpl.colors.AsinhNorm(linear_width=0.1 * top,
                                                vmin=-top, vmax=top),
                      extent=(-view, view, -view, view),
                      interpolation='nearest', aspect='equal')
    colorbar = figure.colorbar(image, ax=ax, shrink=0.9, pad=0.02)
    colorbar.set_ticks(_ticks(top))
    colorbar.ax.yaxis.set_major_formatter(
        mpl.ticker.FormatStrFormatter('%.2g'))
    colorbar.ax.yaxis.set_minor_locator(mpl.ticker.NullLocator())
    colorbar.set_label('det J_n = det J / (d_1 ... d_6 L^3),  L = '
                       f'{mechanism.characteristic_length:g} m\n'
                       '(blue < 0 < red; asinh scale, linear near 0)')
    handles = []
    locus = mpl.collections.LineCollection(
        segments, colors='black', linewidths=1.8,
        label='det J = 0: the singularity locus'
        + (' (the whole slice)' if on_locus else '' if len(segments)
           else ' (none in this slice)'))
    ax.add_collection(locus)
    handles.append(locus)
    base = np.asarray(mechanism.base_points)
    seen = (np.abs(base[:, 0]) <= view) & (np.abs(base[:, 1]) <= view)
    joints, = ax.plot(base[:, 0], base[:, 1], linestyle='none', marker='^',
                      markersize=7, markerfacecolor='white',
                      markeredgecolor='0.2',
                      label='base joints (seen from above)'
                      + ('' if seen.any() else ': outside the square'))
    handles.append(joints)
    home = mechanism.home_position
    if abs(home[0]) <= view and abs(home[1]) <= view:
        mark, = ax.plot([home[0]], [home[1]], linestyle='none', marker='+',
                        markersize=12, markeredgewidth=1.5, color='0.1',
                        label=f'home position (its z = {home[2]:.4g} m)')
        handles.append(mark)
    artists = {'axes': ax, 'image': image, 'colorbar': colorbar,
               'locus': locus, 'region': None, 'witness': None,
               'witness_pair': None}
    if overlay is not None:
        handles += _draw_overlay(mpl, ax, mechanism, orientation, height,
                                 overlay, view, artists)
    ax.set_xlim(-view, view)
    ax.set_ylim(-view, view)
    ax.set_xlabel('x (m), base frame')
    ax.set_ylabel('y (m), base frame')
    q = ' '.join(f'{v:.4g}' for v in orientation)
    ax.set_title(f'{_text(mechanism.name)}: det J_n on the slice z = '
                 f'{height:.6g} m\norientation (qx qy qz qw) = ({q}), '
                 f'{_angle(x):.3g} deg from home', fontsize=11)
    labels = [h.get_label() for h in handles]
    for h in handles:
        h.set_label(textwrap.fill(h.get_label(), LEGEND_WIDTH,
                                  subsequent_indent='    '))
    legend = figure.legend(handles=handles, loc='outside lower center',
                           fontsize=9, ncols=1, frameon=False)
    artists['legend'] = legend
    artists['labels'] = labels
    return figure, artists


def _draw_overlay(mpl, ax, mechanism, orientation, height, overlay, view,
                  artists):
    """Draw an overlay's region and witness; return the legend handles."""
    handles = []
    region = overlay['region']
    what = ('workspace cube' if overlay['source'] == 'workspace'
            else 'region')
    if region is None:
        handles.append(mpl.patches.Patch(
            fill=False, edgecolor='none',
            label=f'workspace: no cube certified ({overlay["result"]})'))
    else:
        (x0, y0, z0), (x1, y1, z1) = region['position_min'], \
            region['position_max']
        span = (f'z {z0:.4g} to {z1:.4g} m, rotation up to '
                f'{region["rotation_max_deg"]:.3g} deg')
        if overlay['certified']:
            relation = '<' if overlay['sign'] < 0 else '>'
            label = (f'certified {what}: det J {relation} 0, |det J_n| >= '
                     f'{overlay["bound"]:.3g} ({span})')
            style = {'edgecolor': '#00a651', 'linestyle': '-'}
        else:
            label = (f'{what} NOT certified ({overlay["result"]}; {span})')
            style = {'edgecolor': '#ff8c00', 'linestyle': '--'}
        if not slice_in_region(mechanism, orientation, height, region):
            label += ': this slice is outside it (z or orientation), not drawn'
            handles.append(mpl.patches.Patch(fill=False, linewidth=2.5,
                                             label=label, **style))
        else:
            if not _inside_view(x0, x1, y0, y1, view):
                label += ': outside the drawn square'
            rect = mpl.patches.Rectangle((x0, y0), x1 - x0, y1 - y0,
                                         fill=False, linewidth=2.5,
                                         label=label, zorder=3, **style)
            ax.add_patch(rect)
            artists['region'] = rect
            handles.append(rect)
    marker = {'linestyle': 'none', 'markersize': 12,
              'markeredgecolor': 'black', 'zorder': 4}
    if overlay['witness'] is not None:
        w = overlay['witness']
        label = 'witness: det J = 0 ' + overlay['note'] + ', ' + \
            _where(mechanism, w, orientation, height, view)
        line, = ax.plot([w['position'][0]], [w['position'][1]], marker='X',
                        markerfacecolor='#ffd700', label=label, **marker)
        artists['witness'] = line
        handles.append(line)
    elif overlay['witness_pair'] is not None:
        lines = []
        for pose, sign, shape in zip(overlay['witness_pair'], ('>', '<'),
                                     ('^', 'v')):
            label = (f'det J {sign} 0 (proved) {overlay["note"]}, '
                     + _where(mechanism, pose, orientation, height, view))
            line, = ax.plot([pose['position'][0]], [pose['position'][1]],
                            marker=shape, markerfacecolor='#ffd700',
                            label=label, **marker)
            lines.append(line)
        artists['witness_pair'] = lines
        handles += lines
    return handles


def _where(mechanism, pose, orientation, height, view):
    """Where a pose lies with respect to the slice (legend text)."""
    t = pose['position']
    x = mechanism.rodrigues(pose['orientation'])
    same = (abs(t[2] - height) <= 1e-9 * max(1.0, abs(height))
            and np.allclose(x, mechanism.rodrigues(orientation), rtol=0.0,
                            atol=1e-9))
    text = f'z = {t[2]:.4g} m, {_angle(x):.3g} deg from home'
    text += (' (on this slice)' if same
             else ' (seen from above: not on this slice)')
    if not (abs(t[0]) <= view and abs(t[1]) <= view):
        text += ', outside the square'
    return text


def png_bytes(figure):
    """Render a figure of :func:`draw` as PNG bytes (Agg)."""
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')       # e.g. a glyph a font lacks
        figure.savefig(buffer, format='png', dpi=PNG_DPI)
    return buffer.getvalue()


def svg(segments, extent, title='', base_points=None, size=480):
    """Draw locus segments in the square ``[-extent, extent]`` as SVG.

    Parameters
    ----------
    segments : ndarray, shape (k, 2, 2)
    extent : float
    title : str
    base_points : array-like, shape (6, 3), optional
        Drawn as the base polygon, for scale.
    size : int
        Pixels per side.

    Returns
    -------
    str
    """
    margin = 40
    scale = (size - 2 * margin) / (2 * extent)

    def px(x, y):
        return (margin + (x + extent) * scale,
                size - margin - (y + extent) * scale)

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{size}" '
           f'height="{size}" viewBox="0 0 {size} {size}">',
           f'<rect width="{size}" height="{size}" fill="white"/>',
           f'<rect x="{margin}" y="{margin}" width="{size - 2 * margin}" '
           f'height="{size - 2 * margin}" fill="none" stroke="#888"/>']
    ox, oy = px(0.0, 0.0)
    out.append(f'<line x1="{margin}" y1="{oy:.1f}" x2="{size - margin}" '
               f'y2="{oy:.1f}" stroke="#ddd"/>')
    out.append(f'<line x1="{ox:.1f}" y1="{margin}" x2="{ox:.1f}" '
               f'y2="{size - margin}" stroke="#ddd"/>')
    if base_points is not None:
        pts = ' '.join('{:.1f},{:.1f}'.format(*px(b[0], b[1]))
                       for b in np.asarray(base_points))
        out.append(f'<polygon points="{pts}" fill="none" stroke="#36c" '
                   'stroke-dasharray="4 3"/>')
    for (a, b) in segments:
        (x1, y1), (x2, y2) = px(*a), px(*b)
        out.append(f'<line x1="{x1:.2f}" y1="{y1:.2f}" x2="{x2:.2f}" '
                   f'y2="{y2:.2f}" stroke="#c00" stroke-width="1.5"/>')
    out.append(f'<text x="{margin}" y="{margin - 12}" font-family="sans-serif"'
               f' font-size="13">{escape(title)}</text>')
    out.append(f'<text x="{margin}" y="{size - 12}" font-family="sans-serif" '
               f'font-size="11">x, y in [-{extent:g}, {extent:g}] m; red: '
               'det J = 0; dashed: base joints</text>')
    out.append('</svg>')
    return '\n'.join(out) + '\n'
