"""Slices of the singularity locus for drawing (numpy only).

At a fixed orientation the locus ``N(t, x) = 0`` is a cubic surface in the
position (St-Onge and Gosselin); at a fixed height too it is a cubic curve
in ``(t1, t2)``.  :func:`slice_segments` samples ``N`` on a grid and traces
its zero set by marching squares; ``fpm-guard locus --svg`` draws it.
"""

import numpy as np

#: Largest grid of :func:`slice_grid`, points per side: 2001 x 2001 values
#: are 32 MB, evaluated in blocks of :data:`BLOCK` points.
RESOLUTION_LIMIT = 2001

#: Grid points evaluated at once by :func:`slice_grid` (bounds its memory).
BLOCK = 1 << 16

#: Largest ``|height|`` and ``extent`` of a slice, metres (the geometry's
#: coordinate limit).
SLICE_LIMIT = 1e6


def slice_grid(mechanism, orientation, height, extent, resolution):
    """``N`` on a square grid of positions at one height and orientation.

    Parameters
    ----------
    mechanism : Mechanism
    orientation : array-like, shape (4,)
    height : float
        ``t3``, metres, ``|height| <=`` :data:`SLICE_LIMIT`.
    extent : float
        Half-width of the square, metres, centred on ``t1 = t2 = 0``;
        ``0 < extent <=`` :data:`SLICE_LIMIT`.
    resolution : int
        Grid points per side, 2 to :data:`RESOLUTION_LIMIT`.

    Returns
    -------
    (ndarray (r,), ndarray (r, r))
        The coordinates along each axis and ``N[j, i]`` at
        ``(axis[i], axis[j], height)``.

    Raises
    ------
    ValueError
        A bound above, or an orientation that is not a finite non-zero
        quaternion away from the half turn from home.
    """
    if isinstance(resolution, bool) or resolution != int(resolution):
        raise ValueError(f'resolution must be an integer, got {resolution!r}')
    resolution = int(resolution)
    if resolution < 2:
        raise ValueError(f'resolution must be >= 2, got {resolution}')
    if resolution > RESOLUTION_LIMIT:
        raise ValueError(f'resolution must be <= {RESOLUTION_LIMIT}, got '
                         f'{resolution}')
    extent, height = float(extent), float(height)
    if not extent > 0:
        raise ValueError(f'extent must be > 0, got {extent}')
    if not extent <= SLICE_LIMIT:
        raise ValueError(f'extent must be <= {SLICE_LIMIT:g} m, got {extent}')
    if not abs(height) <= SLICE_LIMIT:
        raise ValueError(f'height must be finite and within '
                         f'{SLICE_LIMIT:g} m, got {height}')
    x = mechanism.rodrigues(orientation)
    axis = np.linspace(-extent, extent, resolution)
    values = np.empty((resolution, resolution))
    rows = max(1, BLOCK // resolution)
    for j in range(0, resolution, rows):
        gx, gy = np.meshgrid(axis, axis[j:j + rows])
        t = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, height)],
                     axis=1)
        values[j:j + rows] = mechanism.polynomial(
            t, np.broadcast_to(x, t.shape)).reshape(gx.shape)
    return axis, values


def slice_segments(axis, values, tolerance=0.0):
    """Line segments of the zero set of a grid (marching squares).

    Parameters
    ----------
    axis : ndarray, shape (r,)
    values : ndarray, shape (r, r)
        From :func:`slice_grid`.
    tolerance : float
        Values with ``|N| <= tolerance`` count as zero: round-off where the
        slice lies on the locus draws nothing instead of noise.

    Returns
    -------
    ndarray, shape (k, 2, 2)
        ``k`` segments ``[[x0, y0], [x1, y1]]``, cell by cell (rows of
        ``values`` first).  A grid value that is zero counts as positive
        (so a tangency shows as nothing).
    """
    axis = np.asarray(axis, dtype=float)
    values = np.asarray(values, dtype=float)
    if tolerance > 0.0:
        values = np.where(np.abs(values) <= tolerance, 0.0, values)
    pos = values >= 0.0
    corner = pos[:-1, :-1].astype(int) + 2 * pos[:-1, 1:] + \
        4 * pos[1:, 1:] + 8 * pos[1:, :-1]
    j, i = np.nonzero((corner != 0) & (corner != 15))
    # Corners 0..3 of each cell: (x0, y0), (x1, y0), (x1, y1), (x0, y1).
    f = np.stack([values[j, i], values[j, i + 1], values[j + 1, i + 1],
                  values[j + 1, i]])
    cx = np.stack([axis[i], axis[i + 1], axis[i + 1], axis[i]])
    cy = np.stack([axis[j], axis[j], axis[j + 1], axis[j + 1]])
    a, b = np.arange(4), (np.arange(4) + 1) % 4      # edge k: corners a, b
    cross = (f[a] >= 0.0) != (f[b] >= 0.0)
    with np.errstate(divide='ignore', invalid='ignore'):
        w = f[a] / (f[a] - f[b])
    points = np.stack([cx[a] + w * (cx[b] - cx[a]),
                       cy[a] + w * (cy[b] - cy[a])], axis=-1)   # (4, n, 2)
    count = cross.sum(axis=0)
    cells = np.arange(len(i))
    first = np.argmax(cross, axis=0)
    last = 3 - np.argmax(cross[::-1], axis=0)
    one = np.stack([points[first, cells], points[last, cells]], axis=1)
    # Saddles (four crossings) pair by the centre value: when it has the
    # sign of corner 0, corners 0 and 2 join and the segments cut off 1, 3.
    joined = (f.sum(axis=0) >= 0.0) == (f[0] >= 0.0)
    p0, p1, p2, p3 = points
    s1 = np.where(joined[:, None, None], np.stack([p0, p1], axis=1),
                  np.stack([p3, p0], axis=1))
    s2 = np.where(joined[:, None, None], np.stack([p2, p3], axis=1),
                  np.stack([p1, p2], axis=1))
    saddle = count == 4
    pair = np.stack([np.where(saddle[:, None, None], s1, one), s2], axis=1)
    keep = np.stack([(count == 2) | saddle, saddle], axis=1)
    return pair[keep].reshape(-1, 2, 2)
