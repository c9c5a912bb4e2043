"""Slices of the singularity locus for drawing (numpy only).

At a fixed orientation the locus ``N(t, x) = 0`` is a cubic surface in the
position (St-Onge and Gosselin); at a fixed height too it is a cubic curve
in ``(t1, t2)``.  :func:`slice_segments` samples ``N`` on a grid and traces
its zero set by marching squares; :func:`svg` draws it.
"""

import numpy as np


def slice_grid(mechanism, orientation, height, extent, resolution):
    """``N`` on a square grid of positions at one height and orientation.

    Parameters
    ----------
    mechanism : Mechanism
    orientation : array-like, shape (4,)
    height : float
        ``t3``, metres.
    extent : float
        Half-width of the square, metres, centred on ``t1 = t2 = 0``.
    resolution : int
        Grid points per side (>= 2).

    Returns
    -------
    (ndarray (r,), ndarray (r, r))
        The coordinates along each axis and ``N[j, i]`` at
        ``(axis[i], axis[j], height)``.
    """
    if resolution < 2:
        raise ValueError(f'resolution must be >= 2, got {resolution}')
    if not extent > 0:
        raise ValueError(f'extent must be > 0, got {extent}')
    x = mechanism.rodrigues(orientation)
    axis = np.linspace(-extent, extent, int(resolution))
    gx, gy = np.meshgrid(axis, axis)
    t = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, float(height))],
                 axis=1)
    values = mechanism.polynomial(t, np.broadcast_to(x, t.shape))
    return axis, values.reshape(gx.shape)


def _edge_point(p, q, fp, fq):
    w = fp / (fp - fq)
    return p + w * (q - p)


def slice_segments(axis, values):
    """Line segments of the zero set of a grid (marching squares).

    Parameters
    ----------
    axis : ndarray, shape (r,)
    values : ndarray, shape (r, r)
        From :func:`slice_grid`.

    Returns
    -------
    ndarray, shape (k, 2, 2)
        ``k`` segments ``[[x0, y0], [x1, y1]]``.  A grid value that is
        exactly zero counts as positive (so a tangency shows as nothing).
    """
    pos = values >= 0.0
    corner = pos[:-1, :-1].astype(int) + 2 * pos[:-1, 1:] + \
        4 * pos[1:, 1:] + 8 * pos[1:, :-1]
    cells = np.argwhere((corner != 0) & (corner != 15))
    segments = []
    for j, i in cells:
        x0, x1, y0, y1 = axis[i], axis[i + 1], axis[j], axis[j + 1]
        f = (values[j, i], values[j, i + 1], values[j + 1, i + 1],
             values[j + 1, i])
        c = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
        points = []
        for k in range(4):
            a, b = k, (k + 1) % 4
            if (f[a] >= 0.0) != (f[b] >= 0.0):
                points.append(_edge_point(np.array(c[a]), np.array(c[b]),
                                          f[a], f[b]))
        if len(points) == 2:
            segments.append(points)
        elif len(points) == 4:          # saddle: pair by the centre value
            if (sum(f) >= 0.0) == (f[0] >= 0.0):
                # corners 0 and 2 join through the centre: cut off 1 and 3
                segments += [[points[0], points[1]], [points[2], points[3]]]
            else:
                segments += [[points[3], points[0]], [points[1], points[2]]]
    return np.array(segments, dtype=float).reshape(-1, 2, 2)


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
               f' font-size="13">{title}</text>')
    out.append(f'<text x="{margin}" y="{size - 12}" font-family="sans-serif" '
               f'font-size="11">x, y in [-{extent:g}, {extent:g}] m; red: '
               'det J = 0; dashed: base joints</text>')
    out.append('</svg>')
    return '\n'.join(out) + '\n'
