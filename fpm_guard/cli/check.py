"""``fpm-guard check``: evaluate one pose or a file of poses.

Poses are read in chunks and evaluated in batches
(:mod:`fpm_guard.core.batch`): the same figures as
:meth:`PoseEvaluation.as_dict` pose by pose (``det_j``,
``det_normalized``, ``polynomial``, ``polynomial_error`` and ``certain``
bit for bit; the gradient, the distance and the smallest singular value
to rounding), and the classification of :func:`classify` itself for every
pose that its batched screen cannot call plain (rank 6, no condition).

With limits in the geometry (``limits:``), every pose also gets
``limits``: the limits not proved at the pose, ``{code, value, bound}``
(:meth:`Limits.violations`; empty when the pose is inside every limit),
found in bulk where :meth:`Limits.clear_many` proves the pose inside.
Without limits the output is unchanged.
"""

from fpm_guard.cli import common
from fpm_guard.cli import poses as pose_files
from fpm_guard.cli import progress
from fpm_guard.cli.common import InputError

#: Poses evaluated together (bounds the memory of the classification).
CHUNK = 1 << 14

#: Every field of a pose, in output order (``line``: only with --poses).
FIELDS = ('line', 'position', 'orientation', 'det_j', 'det_normalized',
          'distance', 'polynomial', 'polynomial_error', 'certain',
          'gradient', 'rodrigues', 'leg_lengths', 'limits',
          'mechanism_type', 'rank', 'min_singular_value', 'conditions',
          'twist')

#: CSV columns of the fields that are vectors.
COLUMNS = {
    'position': ('x', 'y', 'z'),
    'orientation': ('qx', 'qy', 'qz', 'qw'),
    'gradient': tuple(f'dN_d{v}'
                      for v in ('t1', 't2', 't3', 'x1', 'x2', 'x3')),
    'rodrigues': ('x1', 'x2', 'x3'),
    'leg_lengths': tuple(f'leg_{i}' for i in range(1, 7)),
    'twist': ('twist_vx', 'twist_vy', 'twist_vz', 'twist_wx', 'twist_wy',
              'twist_wz'),
}


def register(command):
    """Add ``check`` to the command line."""
    p = command('check', 'evaluate poses')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--pose', nargs=7, type=common.number, metavar='V',
                   help=common.POSE_HELP)
    g.add_argument('--poses', metavar='FILE', help=pose_files.POSES_HELP)
    p.add_argument('--fields', metavar='LIST', type=_fields,
                   help='comma-separated fields to print (--json, --csv; '
                   'default all, limits only when the geometry has '
                   'limits): ' + ', '.join(FIELDS))
    p.add_argument('--csv', action='store_true',
                   help='print a CSV table (one row per pose, a header '
                   'first; vectors as one column per component)')
    progress.add_argument(p)
    p.set_defaults(func=cmd_check)


def _fields(text):
    import argparse
    names = [n.strip() for n in text.split(',') if n.strip()]
    bad = [n for n in names if n not in FIELDS]
    if bad or not names:
        raise argparse.ArgumentTypeError(
            f'unknown field {common.brief(bad[0]) if bad else "(none)"} '
            f'(fields: {", ".join(FIELDS)})')
    return [n for n in FIELDS if n in names]


def _dumps():
    """One line of strict JSON per dict: orjson when installed."""
    try:
        import orjson
    except ImportError:
        return common.json_line
    option = orjson.OPT_APPEND_NEWLINE

    def dumps(obj):
        return orjson.dumps(obj, option=option).decode()
    return dumps


def _limit_rows(limits, ev):
    """Return the violations of every pose of a chunk (lists of tuples).

    :meth:`Limits.clear_many` proves most poses inside at once (then
    :meth:`Limits.violations` finds nothing there either); the others are
    asked one by one.
    """
    import numpy as np
    out = [[] for _ in range(len(ev))]
    clear = limits.clear_many(ev.t, ev.x)
    for i in np.flatnonzero(~clear).tolist():
        out[i] = limits.violations(tuple(ev.t[i].tolist()),
                                   tuple(ev.x[i].tolist()))
    return out


#: Write the plain rows of ``--json`` and ``--csv`` from the chunk's
#: columns (:func:`_json_lines`, :func:`_csv_lines`); False: every row
#: from its own dict (the reference of the tests).
FAST_JSON = True

#: Fields that need the classification (:func:`batch.classify_screen`).
_CLASSIFIED = ('mechanism_type', 'rank', 'min_singular_value', 'conditions',
               'twist')


class _Figures:
    """The batched figures of a chunk, each computed only when asked.

    ``plain`` (rows whose classification is the plain one: rank 6, no
    condition, no twist) and ``sigma`` when a classified field is asked
    (else every row counts as plain: those fields are not printed);
    ``gradient`` and ``distance`` when either is asked; ``found`` (the
    violations of each row) with ``limits``.
    """

    def __init__(self, mech, ev, fields, limits):
        import numpy as np

        from fpm_guard.core import batch
        n = len(ev)
        self.found = _limit_rows(limits, ev) if limits is not None else None
        if any(f in fields for f in _CLASSIFIED):
            self.plain, self.sigma = batch.classify_screen(ev, np.arange(n))
        else:
            self.plain = np.ones(n, dtype=bool)
            self.sigma = np.full(n, np.nan)
        if 'gradient' in fields or 'distance' in fields:
            from fpm_guard.core.polynomial import distance
            _, grad = mech.polynomial.value_and_gradient(ev.t, ev.x)
            with np.errstate(all='ignore'):
                self.distance = distance(ev.polynomial, grad,
                                         mech.characteristic_length)
            self.gradient = grad
        else:
            self.gradient = np.full((n, 6), np.nan)
            self.distance = np.full(n, np.nan)


def _rows(mech, ev, lines, path, limits=None, fields=FIELDS, rows=None):
    """Yield the field dicts of a chunk's poses, in order.

    With ``limits`` (a :class:`Limits`), each dict gets ``limits``: the
    :class:`Violation` tuples at the pose.  The figures are those that
    ``fields`` needs (the others are NaN); ``rows``: ``(indices,
    figures)``, only those rows, with the chunk's :class:`_Figures`.
    """
    if rows is None:
        fig = _Figures(mech, ev, fields, limits)
        which = range(len(ev))
    else:
        which, fig = rows
    kind = mech.mechanism_type
    for i in which:
        if fig.plain[i]:
            row = {'position': ev.raw_t[i].tolist(),
                   'orientation': ev.q[i].tolist(),
                   'det_j': float(ev.det_j[i]),
                   'det_normalized': float(ev.det_normalized[i]),
                   'distance': float(fig.distance[i]),
                   'polynomial': float(ev.polynomial[i]),
                   'polynomial_error': float(ev.polynomial_error[i]),
                   'certain': bool(ev.certain[i]),
                   'gradient': fig.gradient[i].tolist(),
                   'rodrigues': ev.x[i].tolist(),
                   'leg_lengths': ev.lengths[i].tolist(),
                   'mechanism_type': kind, 'rank': 6,
                   'min_singular_value': float(fig.sigma[i]),
                   'conditions': [], 'twist': None}
        else:
            e = ev.pose_evaluation(i)
            try:
                row = e.as_dict()
            except (ValueError, ArithmeticError) as exc:
                where = '--pose' if lines is None else f'{path}:{lines[i]}'
                raise InputError(f'{where}: {exc}') from None
            row['polynomial_error'] = e.polynomial_error
            row['certain'] = e.certain
        if lines is not None:
            row['line'] = lines[i]
        if fig.found is not None:
            row['limits'] = fig.found[i]
        yield row


def _columns(mech, ev, lines, fig, fields):
    """Return the values of ``fields`` for the plain rows, one list each.

    What a plain row holds (rank 6, no condition, no twist, no limit
    found), per field: Python lists and floats (``tolist`` once per
    column), or a constant repeated.
    """
    from itertools import repeat
    n = len(ev)
    source = {'line': lambda: lines if lines is not None else [None] * n,
              'position': ev.raw_t.tolist, 'orientation': ev.q.tolist,
              'det_j': ev.det_j.tolist,
              'det_normalized': ev.det_normalized.tolist,
              'distance': fig.distance.tolist,
              'polynomial': ev.polynomial.tolist,
              'polynomial_error': ev.polynomial_error.tolist,
              'certain': ev.certain.tolist, 'gradient': fig.gradient.tolist,
              'rodrigues': ev.x.tolist, 'leg_lengths': ev.lengths.tolist,
              'min_singular_value': fig.sigma.tolist}
    constant = {'limits': [], 'mechanism_type': mech.mechanism_type,
                'rank': 6, 'conditions': [], 'twist': None}
    return [source[f]() if f in source else repeat(constant[f], n)
            for f in fields]


def _odd_rows(mech, ev, lines, path, limits, fields, fig):
    """Return the rows that are not plain: ``{row: dict}`` (see _rows)."""
    import numpy as np
    regular = fig.plain.copy()
    if fig.found is not None:
        regular &= np.array([not f for f in fig.found], dtype=bool)
    odd = np.flatnonzero(~regular).tolist()
    return dict(zip(odd, _rows(mech, ev, lines, path, limits, fields,
                               (odd, fig))))


def _json_lines(mech, ev, lines, path, limits, fields, dumps):
    """Return the JSON lines of a chunk, every pose in order (one str).

    The plain rows (plain classification, no limit found) are dicts
    built from the chunk's columns (:func:`_columns`), the others those
    of :func:`_rows`; orjson writes each.  The same bytes as one
    ``dumps`` of :func:`_rows`' dict per row (``test_cli_batch``
    compares).
    """
    import orjson
    if not len(ev):
        return ''
    fig = _Figures(mech, ev, fields, limits)
    odd = _odd_rows(mech, ev, lines, path, limits, fields, fig)
    for row in odd.values():
        if limits is not None:
            row['limits'] = common.violation_dicts(row['limits'])
    option = orjson.OPT_APPEND_NEWLINE
    dumps = orjson.dumps
    cols = _columns(mech, ev, lines, fig, fields)
    if list(fields) == list(FIELDS):
        (ln, t, q, dj, dn, di, po, pe, ce, gr, x, le, _, kind, _, sv, _,
         _) = cols
        kind = mech.mechanism_type
        rows = [{'line': a, 'position': b, 'orientation': c, 'det_j': d,
                 'det_normalized': e, 'distance': f, 'polynomial': g,
                 'polynomial_error': h, 'certain': i, 'gradient': j,
                 'rodrigues': k, 'leg_lengths': m, 'limits': [],
                 'mechanism_type': kind, 'rank': 6,
                 'min_singular_value': o, 'conditions': [], 'twist': None}
                for a, b, c, d, e, f, g, h, i, j, k, m, o in zip(
                    ln, t, q, dj, dn, di, po, pe, ce, gr, x, le, sv)]
    else:
        rows = [dict(zip(fields, v)) for v in zip(*cols)]
    for i, row in odd.items():
        rows[i] = {f: row[f] for f in fields}
    return b''.join([dumps(r, option=option) for r in rows]).decode()


def _csv_lines(mech, ev, lines, path, limits, fields):
    """Return the CSV rows of a chunk, every pose in order (one str).

    Column by column for the plain rows (``repr`` of each number, empty
    where not finite, as :func:`_csv_row`); the others by
    :func:`_csv_row` of :func:`_rows`' dict.  The same text as
    :func:`_csv_row` row by row (``test_cli_batch`` compares).
    """
    from itertools import repeat
    n = len(ev)
    if not n:
        return ''
    fig = _Figures(mech, ev, fields, limits)
    odd = _odd_rows(mech, ev, lines, path, limits, fields, fig)
    cells = []
    for f, col in zip(fields, _columns(mech, ev, lines, fig, fields)):
        width = len(COLUMNS.get(f, (f,)))
        if f == 'twist':
            cells += [repeat('', n) for _ in range(width)]
        elif f in ('limits', 'conditions'):
            cells.append(repeat('', n))
        elif f in ('mechanism_type', 'rank', 'line'):
            cells.append(list(map(_csv_cell, col)) if f == 'line'
                         else repeat(_csv_cell(next(iter(col))), n))
        elif f == 'certain':
            cells.append(['true' if v else 'false' for v in col])
        elif width == 1:
            cells.append(_reprs(col))
        else:
            cells += [_reprs(c) for c in zip(*col)]
    rows = [','.join(r) for r in zip(*cells)]
    for i, row in odd.items():
        rows[i] = _csv_row(row, fields)[:-1]
    return '\n'.join(rows) + '\n'


def _text(where, result):
    out = [f'pose {where}: position {result["position"]}, '
           f'orientation {result["orientation"]}\n']
    for key in ('det_j', 'det_normalized', 'distance', 'polynomial'):
        out.append(f'  {key:<16}{common.fmt(result[key])}\n')
    for key in ('gradient', 'rodrigues', 'leg_lengths'):
        out.append(f'  {key:<16}' + ' '.join(common.fmt(v)
                                             for v in result[key]) + '\n')
    if 'limits' in result:
        out.append(f'  {"limits":<16}{common.limits_text(result["limits"])}'
                   '\n')
    out.append(f'  {"type":<16}{result["mechanism_type"]}\n'
               f'  {"rank":<16}{result["rank"]}\n'
               f'  {"certain":<16}{"yes" if result["certain"] else "no"}\n'
               f'  {"conditions":<16}'
               f'{", ".join(result["conditions"]) or "none"}\n')
    if result['twist'] is not None:
        out.append(f'  {"twist":<16}'
                   + ' '.join(common.fmt(v) for v in result['twist']) + '\n')
    return ''.join(out)


def _csv_header(fields):
    names = []
    for f in fields:
        names += COLUMNS.get(f, (f,))
    return ','.join(names) + '\n'


def _csv_cell(v):
    if v is None:
        return ''
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return repr(v) if v == v and abs(v) != float('inf') else ''
    return str(v)


def _reprs(values):
    """Return :func:`_csv_cell` of many floats (``v - v`` is 0 if finite)."""
    return [repr(v) if v - v == 0.0 else '' for v in values]


def _csv_row(row, fields):
    cells = []
    for f in fields:
        v = row[f]
        if f in COLUMNS:
            cells += [''] * len(COLUMNS[f]) if v is None else \
                [_csv_cell(c) for c in v]
        elif f == 'conditions':
            cells.append(';'.join(v))
        elif f == 'limits':
            cells.append(';'.join(x.code for x in v))
        else:
            cells.append(_csv_cell(v))
    return ','.join(cells) + '\n'


def cmd_check(args, out):
    """Evaluate one pose or a file of poses."""
    import numpy as np
    mech = common.load_mechanism(args)
    if args.pose is not None:
        p, q = common.pose(args.pose)
        chunks = [pose_files.PoseChunk(None, np.array([p]), np.array([q]))]
    else:
        chunks = pose_files.read_chunks(args.poses, CHUNK)
    limits = common.limits_of(mech)
    fields = list(args.fields or FIELDS)
    if args.pose is not None and 'line' in fields:
        fields.remove('line')
    if limits is None and not args.fields:
        fields.remove('limits')          # no limits: the output as before
    if 'limits' not in fields:
        limits = None
    elif limits is None:                 # asked for, and there are none
        from fpm_guard.core.limits import Limits
        limits = Limits(mech.base_points, mech.platform_points)
    if args.csv:
        out.write(_csv_header(fields))
    bar = progress.Bar(args)
    with common.no_cycle_collection():
        count = _write_chunks(args, out, mech, chunks, limits, fields, bar)
    bar.close()
    if not count:
        raise InputError(f'{args.poses}: no poses')
    return 0


def _write_chunks(args, out, mech, chunks, limits, fields, bar):
    """Write every chunk's output; return the number of poses."""
    from fpm_guard.core import batch
    dumps = _dumps()
    # preformatted rows where orjson is installed (FAST_JSON off: every
    # row as a dict, the reference of the tests)
    fast_json = FAST_JSON and dumps is not common.json_line
    count = 0
    for chunk in chunks:
        ev = batch.evaluate(mech, chunk.positions, chunk.orientations)
        lines = None if chunk.lines is None else chunk.lines.tolist()
        error = None
        if ev.errors:
            stop = min(ev.errors)
            where = '--pose' if lines is None else f'{args.poses}:{lines[stop]}'
            error = f'{where}: {ev.errors[stop]}'
            ev = batch.evaluate(mech, chunk.positions[:stop],
                                chunk.orientations[:stop])
        text = []
        if args.csv and FAST_JSON:
            text.append(_csv_lines(mech, ev, lines, args.poses, limits,
                                   fields))
        elif args.json and fast_json:
            text.append(_json_lines(mech, ev, lines, args.poses, limits,
                                    fields, dumps))
        asked = fields if args.json or args.csv else FIELDS
        for row in ([] if text else
                    _rows(mech, ev, lines, args.poses, limits, asked)):
            if args.csv:
                text.append(_csv_row(row, fields))
            elif args.json:
                if limits is not None:
                    row['limits'] = common.violation_dicts(row['limits'])
                text.append(dumps({f: row[f] for f in fields}))
            else:
                text.append(_text('--pose' if lines is None else
                                  f'{args.poses}:{row["line"]}', row))
        out.write(''.join(text))
        count += len(ev)
        if error is not None:
            raise InputError(error)
        bar.update(len(ev))
    return count
