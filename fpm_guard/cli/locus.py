"""``fpm-guard locus``: a slice of the singularity locus (SVG, JSON)."""

import argparse
from xml.sax.saxutils import escape

from fpm_guard.cli import common
from fpm_guard.cli.common import InputError
from fpm_guard.core.locus import RESOLUTION_LIMIT
import numpy as np

#: This command's lines of the ``--help`` limits.
LIMITS = f"""  locus            --resolution 2 to {RESOLUTION_LIMIT}, |--z| and --extent \
at most 1e6 m"""


def register(command):
    """Add ``locus`` to the command line."""
    p = command('locus', 'slice of the singularity locus (SVG, JSON)')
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


def cmd_locus(args, out):
    """Slice of the singularity locus at one orientation and height."""
    from fpm_guard.core.locus import slice_grid, slice_segments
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
        try:
            with open(args.svg, 'w', encoding='utf-8',
                      errors='backslashreplace') as f:
                f.write(svg(segments, args.extent, title, mech.base_points))
        except OSError as e:
            raise InputError(f'{args.svg}: cannot write: '
                             f'{e.strerror or e}') from None
        except ValueError as e:          # e.g. a NUL in the name
            raise InputError(f'{common.brief(args.svg)}: cannot write: {e}') \
                from None
    result = {'z': args.z, 'orientation': list(args.orientation),
              'extent': args.extent, 'resolution': args.resolution,
              'on_locus': on_locus,
              'count': int(len(segments)), 'segments': segments.tolist()}
    if args.json:
        out.write(common.json_line(result))
    elif on_locus:
        out.write(f'the whole slice z = {args.z:g} m, |x|, |y| <= '
                  f'{args.extent:g} m lies on det J = 0 (|N| <= {zero:.3g})'
                  + (f'; drawn in {args.svg}' if args.svg else '') + '\n')
    else:
        out.write(f'{len(segments)} segments of det J = 0 in the slice '
                  f'z = {args.z:g} m, |x|, |y| <= {args.extent:g} m'
                  + (f'; drawn in {args.svg}' if args.svg else '') + '\n')
    return 0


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
